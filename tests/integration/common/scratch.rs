//! A scratch directory per test (the `tempfile` crate's, under the system's temp dir), removed when the test ends,
//! passing or not; and what a test checks in it: its files, and everything in it before and after a refusal.

use std::path::{Path, PathBuf};

/// A scratch directory for one test: `.0` is its path; the `tempfile::TempDir` beside it removes the directory
/// when dropped.
pub struct Scratch(pub PathBuf, #[allow(dead_code)] tempfile::TempDir);

impl Scratch {
    pub fn new() -> Self {
        let dir = tempfile::Builder::new().prefix("moldy-test-").tempdir().expect("a scratch directory");
        Scratch(dir.path().to_path_buf(), dir)
    }

    /// Writes `text` to `name` (its folders made as needed); its path.
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.0.join(name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, text).unwrap();
        p
    }

    /// Every file under the scratch directory, to check that a rejected input wrote nothing.
    pub fn files(&self) -> Vec<PathBuf> {
        Self::files_under(&self.0)
    }

    pub fn files_under(dir: &Path) -> Vec<PathBuf> {
        fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
            for e in std::fs::read_dir(dir).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    walk(&p, out)
                } else {
                    out.push(p)
                }
            }
        }
        let mut v = Vec::new();
        if dir.exists() {
            walk(dir, &mut v);
        }
        v.sort();
        v
    }

    /// Every entry under the scratch directory, sorted: a regular file with its bytes, a directory or anything else
    /// (a FIFO is never opened) by its name alone. A refused input must leave it as it was: no file changed, none
    /// and no directory made.
    pub fn snapshot(&self) -> Vec<(PathBuf, Option<Vec<u8>>)> {
        let mut out = Vec::new();
        let mut todo = vec![self.0.clone()];
        while let Some(dir) = todo.pop() {
            for e in std::fs::read_dir(&dir).unwrap() {
                let e = e.unwrap();
                let (p, kind) = (e.path(), e.file_type().unwrap());
                if kind.is_dir() {
                    todo.push(p.clone());
                }
                let bytes = kind.is_file().then(|| std::fs::read(&p).unwrap());
                out.push((p, bytes));
            }
        }
        out.sort();
        out
    }
}
