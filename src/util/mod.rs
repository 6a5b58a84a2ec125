//! The bottom layer, which imports nothing else of the crate: the process's malloc settings (`allocator`), the
//! machine's description (`machine`) and whether a file can be read (`files`); named random streams (`rng`),
//! content keys, sha256 and atomic writes (`hash`) and number formatting (`numbers`) come from the results crate,
//! which needs them below its database.

pub mod allocator;
pub mod files;
pub mod machine;

pub use moldy_results::util::{hash, numbers, rng};
