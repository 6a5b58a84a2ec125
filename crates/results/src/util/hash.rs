//! Content hashes: sha256 of artifacts (recorded and checked on load) and content keys of jobs (a hash of exactly
//! what a job depends on, so a changed input means a new key and an unchanged one means nothing is redone), and the
//! atomic writes of the files they hash.

use sha2::{Digest, Sha256};

/// Lowercase hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Lowercase hex sha256 of the file at `path`.
pub fn sha256_file(path: &std::path::Path) -> std::io::Result<String> {
    Ok(sha256_hex(&std::fs::read(path)?))
}

/// A 16-hex-digit key of a serializable description (field order is fixed by the types, so it is stable).
pub fn content_key<T: serde::Serialize>(what: &T) -> String {
    let json = serde_json::to_vec(what).expect("job descriptions always serialize");
    sha256_hex(&json)[..16].to_string()
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename, so readers never see a
/// half-written file.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path.parent().unwrap_or(std::path::Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if written.is_err() {
        // A failed write (a full disk, a target that is a directory) leaves nothing behind, the temporary included.
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Whether a failed file operation on a path the user named is the path's fault (bad input) rather than the
/// machine's (a full disk, an I/O error).
pub fn path_at_fault(e: &std::io::Error) -> bool {
    use std::io::ErrorKind::*;
    matches!(
        e.kind(),
        NotFound
            | PermissionDenied
            | ReadOnlyFilesystem
            | NotADirectory
            | IsADirectory
            | AlreadyExists
            | InvalidInput
            | InvalidFilename
            | DirectoryNotEmpty
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_matches_the_standard_test_vector() {
        assert_eq!(sha256_hex(b"abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    }

    #[test]
    fn keys_change_with_content() {
        assert_eq!(content_key(&("a", 1)), content_key(&("a", 1)));
        assert_ne!(content_key(&("a", 1)), content_key(&("a", 2)));
        assert_eq!(content_key(&1).len(), 16);
    }

    #[test]
    fn a_failed_atomic_write_leaves_no_temp_file() {
        let tmp = crate::test_dir::TempDir::new("hash-fail");
        let target = tmp.0.join("out.csv");
        std::fs::create_dir(&target).unwrap();
        let err = write_atomic(&target, b"x").expect_err("a directory cannot be replaced by a file");
        assert_eq!(err.kind(), std::io::ErrorKind::IsADirectory, "{err}");
        let left: Vec<_> = std::fs::read_dir(&tmp.0).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, [std::ffi::OsString::from("out.csv")], "only the directory that was there");
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp_file() {
        let tmp = crate::test_dir::TempDir::new("hash");
        let dir = &tmp.0;
        let p = dir.join("x.bin");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(dir).unwrap().count(), 1);
    }
}
