//! Whether a file can be read, judged before a reader opens it: what the spec's checks and the plant loaders share.

use std::path::Path;

/// Why `path` cannot be read as a file, if it cannot: it is missing, not a regular file (a directory, a FIFO that
/// would block the reader, a device), or not readable.
pub fn readable_file(path: &Path) -> Option<String> {
    let shown = path.display();
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) => return Some(format!("{shown}: {e}")),
    };
    if !meta.is_file() {
        return Some(format!("{shown} is not a regular file"));
    }
    std::fs::File::open(path).err().map(|e| format!("{shown}: {e}"))
}
