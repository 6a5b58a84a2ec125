//! Minimal NumPy `.npy` (format 1.0) reading and writing for 2-D little-endian float arrays, so datasets open with
//! `numpy.load` and recorded data can come from numpy.

/// A 2-D array read from a `.npy` file, widened to f64.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

/// Encodes a row-major `rows × cols` f32 array as `.npy` bytes.
pub fn encode_f32(rows: usize, cols: usize, data: &[f32]) -> Vec<u8> {
    assert_eq!(data.len(), rows * cols, "npy shape does not match the data");
    encode("<f4", rows, cols, data.iter().flat_map(|v| v.to_le_bytes()))
}

/// Encodes a row-major `rows × cols` f64 array as `.npy` bytes.
pub fn encode_f64(rows: usize, cols: usize, data: &[f64]) -> Vec<u8> {
    assert_eq!(data.len(), rows * cols, "npy shape does not match the data");
    encode("<f8", rows, cols, data.iter().flat_map(|v| v.to_le_bytes()))
}

fn encode(descr: &str, rows: usize, cols: usize, body: impl Iterator<Item = u8>) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // Magic (6) + version (2) + length (2) + header + '\n' is padded to a multiple of 64 bytes.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend(body);
    out
}

/// Decodes `.npy` bytes holding a 2-D (or 1-D, read as one column) C-ordered `<f4`, `<f8`, `<i4` or `<i8` array.
pub fn decode(bytes: &[u8]) -> Result<NpyArray, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (bad magic bytes)".into());
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
        v => return Err(format!("unsupported .npy format version {v}")),
    };
    let header = bytes.get(start..start + header_len).ok_or("truncated .npy header")?;
    let header = std::str::from_utf8(header).map_err(|_| "the .npy header is not text")?;
    let descr = field(header, "descr").ok_or("the .npy header has no 'descr'")?;
    if field(header, "fortran_order").is_some_and(|f| f.starts_with("True")) {
        return Err("Fortran-ordered .npy arrays are not supported (save with np.ascontiguousarray)".into());
    }
    let shape = field(header, "shape").ok_or("the .npy header has no 'shape'")?;
    let dims: Vec<usize> = shape
        .trim_start_matches('(')
        .trim_end_matches(')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| format!("bad .npy shape {shape}")))
        .collect::<Result<_, _>>()?;
    let (rows, cols) = match dims.as_slice() {
        [r] => (*r, 1),
        [r, c] => (*r, *c),
        _ => return Err(format!("expected a 2-D array, the .npy shape is {dims:?}")),
    };
    let body = &bytes[start + header_len..];
    let (width, read): (usize, fn(&[u8]) -> f64) = match descr {
        "<f4" => (4, |b| f32::from_le_bytes(b.try_into().unwrap()) as f64),
        "<f8" => (8, |b| f64::from_le_bytes(b.try_into().unwrap())),
        "<i4" => (4, |b| i32::from_le_bytes(b.try_into().unwrap()) as f64),
        "<i8" => (8, |b| i64::from_le_bytes(b.try_into().unwrap()) as f64),
        other => return Err(format!("unsupported .npy dtype {other} (use float32 or float64)")),
    };
    let n = rows * cols;
    if body.len() < n * width {
        return Err(format!(
            "truncated .npy data: shape ({rows}, {cols}) needs {} bytes, found {}",
            n * width,
            body.len()
        ));
    }
    let data = body[..n * width].chunks_exact(width).map(read).collect();
    Ok(NpyArray { rows, cols, data })
}

/// The value of `'key': value` in a .npy header dict: a quoted string without its quotes, a tuple with its
/// parentheses, or a bare word.
fn field<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let pat = format!("'{key}':");
    let rest = header[header.find(&pat)? + pat.len()..].trim_start();
    let end = match rest.chars().next()? {
        q @ ('\'' | '"') => return rest[1..].split(q).next(),
        '(' => rest.find(')')? + 1,
        _ => rest.find([',', '}']).unwrap_or(rest.len()),
    };
    Some(rest[..end].trim())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_header_alignment() {
        let data: Vec<f32> = (0..12).map(|i| i as f32 * 0.5 - 2.0).collect();
        let bytes = encode_f32(4, 3, &data);
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        let back = decode(&bytes).unwrap();
        assert_eq!((back.rows, back.cols), (4, 3));
        assert_eq!(back.data, data.iter().map(|&v| v as f64).collect::<Vec<_>>());
    }

    #[test]
    fn rejects_garbage_truncation_and_3d() {
        assert!(decode(b"hello world!").unwrap_err().contains("magic"));
        let bytes = encode_f32(4, 3, &[0.0; 12]);
        assert!(decode(&bytes[..bytes.len() - 4]).unwrap_err().contains("truncated"));
        let header = "{'descr': '<f4', 'fortran_order': False, 'shape': (1, 1, 1), }\n";
        let mut three_d = b"\x93NUMPY\x01\x00".to_vec();
        three_d.extend_from_slice(&(header.len() as u16).to_le_bytes());
        three_d.extend_from_slice(header.as_bytes());
        three_d.extend_from_slice(&1.0f32.to_le_bytes());
        assert!(decode(&three_d).unwrap_err().contains("2-D"));
    }
}
