//! Test support: a fresh directory per test (the `tempfile` crate's, under the system's temp dir), removed when the
//! test ends, passing or not, so that test runs leave nothing behind.

use std::path::PathBuf;

/// A test's directory: `.0` is its path; the `tempfile::TempDir` beside it removes the directory when dropped.
pub struct TempDir(pub PathBuf, #[allow(dead_code)] tempfile::TempDir);

impl TempDir {
    /// A new directory `moldy-{tag}-XXXXXX`.
    pub fn new(tag: &str) -> TempDir {
        let dir = tempfile::Builder::new().prefix(&format!("moldy-{tag}-")).tempdir().expect("a test directory");
        TempDir(dir.path().to_path_buf(), dir)
    }

    /// Writes `bytes` to the file `name` in the directory; its path.
    pub fn write(&self, name: &str, bytes: impl AsRef<[u8]>) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    }
}
