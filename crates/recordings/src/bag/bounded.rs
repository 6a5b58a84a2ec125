//! What the two container readers share to stay bounded by the file they read: where a record lies (so that a
//! corrupt one is reported at its byte), reading a stretch whose length was checked against the bytes left, and
//! decompressing a chunk into no more than it declares. A length read from a file is never trusted for an
//! allocation before it is checked against what remains of the file or chunk it lies in.

use std::io::Read;
use std::path::Path;

use super::BagError;

/// The largest uncompressed chunk either reader accepts (256 MiB). Recorders write chunks of a few MiB (rosbag's
/// default is 768 KiB, MCAP's 4 MiB); a larger claim is corruption, and taking it at its word could exhaust memory.
pub(super) const MAX_CHUNK: u64 = 1 << 28;

/// How much uncompressed room a chunk gets before its data shows it needs more: compressed robot data rarely
/// shrinks by more than this, so a chunk that claims more than it holds does not get its claim allocated.
const EXPECTED_RATIO: usize = 16;

/// Where a stream of records lies in the file, so that a corrupt record's error names a byte of the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Place {
    /// The file itself: offsets in the stream are offsets in the file.
    File,
    /// An uncompressed chunk whose records begin at byte `data_at` of the file.
    Stored { data_at: u64 },
    /// A compressed chunk whose record begins at byte `chunk_at` of the file.
    Compressed { chunk_at: u64 },
}

impl Place {
    /// The error for a record at byte `at` of this stream that is not what `expected` says.
    pub(super) fn corrupt(self, file: &Path, at: u64, expected: impl Into<String>) -> BagError {
        let expected = expected.into();
        let (offset, expected) = match self {
            Place::File => (at, expected),
            Place::Stored { data_at } => (data_at.saturating_add(at), expected),
            Place::Compressed { chunk_at } => {
                (chunk_at, format!("{expected} (at byte {at} of the compressed chunk's records, uncompressed)"))
            }
        };
        BagError::Corrupt { file: file.to_path_buf(), offset, expected }
    }
}

/// Exactly `n` bytes from `r`; the caller has checked that `n` fits in what is left of the file.
pub(super) fn read_n(r: &mut impl Read, n: usize) -> std::io::Result<Vec<u8>> {
    let mut buf = vec![0u8; n];
    r.read_exact(&mut buf)?;
    Ok(buf)
}

/// Decompresses a chunk of `compressed_len` bytes that declares `size` uncompressed bytes. The buffer grows with
/// what the data actually yields (never past `size + 1`), so a false claim costs nothing; an `Err` says what was
/// expected, for the chunk's [`Place::corrupt`].
pub(super) fn decompress(decoder: impl Read, compressed_len: usize, size: u64) -> Result<Vec<u8>, String> {
    if size > MAX_CHUNK {
        return Err(format!("a chunk of at most {MAX_CHUNK} bytes uncompressed, but it declares {size}"));
    }
    let size = size as usize;
    let mut out = Vec::with_capacity(size.min(compressed_len.saturating_mul(EXPECTED_RATIO).saturating_add(4096)));
    match decoder.take(size as u64 + 1).read_to_end(&mut out) {
        Ok(n) if n == size => Ok(out),
        Ok(n) if n > size => Err(format!("a chunk of {size} bytes uncompressed, as it declares, but it holds more")),
        Ok(n) => Err(format!("a chunk of {size} bytes uncompressed, as it declares, but it holds {n}")),
        Err(e) => Err(format!("compressed data that decompresses ({e})")),
    }
}

pub(super) fn u32_le(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

pub(super) fn u64_le(b: &[u8]) -> u64 {
    u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chunk_yields_exactly_what_it_declares() {
        let data = vec![7u8; 1000];
        assert_eq!(decompress(&data[..], 1000, 1000).unwrap(), data);
        let short = decompress(&data[..], 1000, 1001).unwrap_err();
        assert!(short.contains("declares, but it holds 1000"), "{short}");
        let long = decompress(&data[..], 1000, 999).unwrap_err();
        assert!(long.contains("holds more"), "{long}");
        let huge = decompress(&data[..], 1000, u64::MAX).unwrap_err();
        assert!(huge.contains(&format!("at most {MAX_CHUNK}")), "{huge}");
    }

    #[test]
    fn errors_name_a_byte_of_the_file() {
        let file = Path::new("x.bag");
        let offset = |e: BagError| match e {
            BagError::Corrupt { offset, expected, .. } => (offset, expected),
            e => panic!("{e}"),
        };
        assert_eq!(offset(Place::File.corrupt(file, 12, "a")), (12, "a".into()));
        assert_eq!(offset(Place::Stored { data_at: 100 }.corrupt(file, 12, "a")), (112, "a".into()));
        let (at, why) = offset(Place::Compressed { chunk_at: 100 }.corrupt(file, 12, "a"));
        assert_eq!(at, 100);
        assert!(why.contains("at byte 12 of the compressed chunk"), "{why}");
    }
}
