//! A plain HTTP/1.1 client over a TCP stream, for the servers these tests talk to (`moldy serve`, ChromeDriver):
//! one request per connection (`Connection: close`), the answer read to its end, a chunked body decoded.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

/// Each request's limit: a figure of the tiny study is drawn, and a browser's page loaded, in well under it.
pub const REQUEST_LIMIT: Duration = Duration::from_secs(60);

/// An answer: status code, headers (lowercased names) and body.
pub struct Answer {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: String,
}

impl Answer {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_str())
    }
}

/// Sends `request` (the whole text) to `addr` and reads the answer: to the end its `Content-Length` or chunked
/// encoding says (a server may keep the connection open past it, as ChromeDriver does), else to the end of the
/// stream (the request says `Connection: close`).
pub fn exchange(addr: SocketAddr, request: &str) -> Vec<u8> {
    let mut stream = TcpStream::connect_timeout(&addr, REQUEST_LIMIT).expect("the server accepts");
    stream.set_read_timeout(Some(REQUEST_LIMIT)).unwrap();
    stream.set_write_timeout(Some(REQUEST_LIMIT)).unwrap();
    stream.write_all(request.as_bytes()).unwrap();
    let mut bytes = Vec::new();
    let mut buffer = [0u8; 64 * 1024];
    loop {
        match stream.read(&mut buffer) {
            Ok(0) | Err(_) => break,
            Ok(n) => bytes.extend_from_slice(&buffer[..n]),
        }
        if complete(&bytes) {
            break;
        }
    }
    bytes
}

/// Whether `bytes` hold a whole answer by its own framing (a length, or a chunked body's last chunk).
fn complete(bytes: &[u8]) -> bool {
    let Some(split) = bytes.windows(4).position(|w| w == b"\r\n\r\n") else { return false };
    let head = String::from_utf8_lossy(&bytes[..split]).to_ascii_lowercase();
    let body = bytes.len() - split - 4;
    if let Some(length) = head.lines().find_map(|l| l.strip_prefix("content-length:")) {
        return length.trim().parse::<usize>().is_ok_and(|n| body >= n);
    }
    head.contains("transfer-encoding: chunked") && bytes.ends_with(b"0\r\n\r\n")
}

/// `GET target` over HTTP/1.1.
pub fn get(addr: SocketAddr, target: &str) -> Answer {
    send(addr, "GET", target, None)
}

/// `method target` with a JSON `body`, if any.
pub fn send(addr: SocketAddr, method: &str, target: &str, body: Option<&str>) -> Answer {
    let content =
        body.map_or(String::new(), |b| format!("Content-Type: application/json\r\nContent-Length: {}\r\n", b.len()));
    let request = format!(
        "{method} {target} HTTP/1.1\r\nHost: {addr}\r\n{content}Connection: close\r\n\r\n{}",
        body.unwrap_or_default()
    );
    let bytes = exchange(addr, &request);
    parse_answer(&bytes)
        .unwrap_or_else(|| panic!("{method} {target}: no HTTP answer: {:?}", String::from_utf8_lossy(&bytes)))
}

pub fn parse_answer(bytes: &[u8]) -> Option<Answer> {
    let split = bytes.windows(4).position(|w| w == b"\r\n\r\n")?;
    let head = std::str::from_utf8(&bytes[..split]).ok()?;
    let mut lines = head.split("\r\n");
    let status = lines.next()?.split(' ').nth(1)?.parse().ok()?;
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let raw = &bytes[split + 4..];
    let chunked = headers.iter().any(|(n, v)| n == "transfer-encoding" && v.contains("chunked"));
    let body = if chunked { dechunk(raw)? } else { raw.to_vec() };
    Some(Answer { status, headers, body: String::from_utf8(body).ok()? })
}

/// A chunked body's bytes (RFC 9112 §7.1: hex size, CRLF, data, CRLF; a zero size ends it).
fn dechunk(mut raw: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    for _ in 0..1_000_000 {
        let line_end = raw.windows(2).position(|w| w == b"\r\n")?;
        let size_text = std::str::from_utf8(&raw[..line_end]).ok()?;
        let size = usize::from_str_radix(size_text.split(';').next()?.trim(), 16).ok()?;
        raw = &raw[line_end + 2..];
        if size == 0 {
            return Some(out);
        }
        out.extend_from_slice(raw.get(..size)?);
        raw = raw.get(size + 2..)?;
    }
    None
}
