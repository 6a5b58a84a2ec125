//! Parts of one answer worked out side by side on the cores, each with a database reader of its own: a connection
//! serves one thread at a time, and opening a reader costs far less than the tables and figures it reads.

use rayon::prelude::*;

use super::error::PageError;
use crate::store::Store;

/// `part(reader, item)` for each of `items`, in parallel, each on a new read-only connection to `store`'s file;
/// the results in `items`' order.
pub(super) fn each_with_reader<I: Sync, T: Send>(
    store: &Store,
    items: &[I],
    part: impl Fn(&Store, &I) -> Result<T, PageError> + Sync,
) -> Vec<Result<T, PageError>> {
    let db = store.file();
    items.par_iter().map(|item| part(&Store::open_read_only(db)?, item)).collect()
}
