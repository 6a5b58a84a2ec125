//! The ROS 1 bag container (format 2.0), read by a bounded reader of our own: connections and counts from the
//! index at the end of the file, messages from the chunks (uncompressed, bz2 or lz4), one chunk in memory at a
//! time. Every length read from the file is checked against the bytes left in the file or chunk before anything
//! is allocated for it, and a record that does not read is an error naming its byte.
//!
//! A record is a header (`u32` length, then `name=value` fields each behind a `u32` length, `op` among them) and a
//! data part (`u32` length, then the bytes).

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::{BufReader, Cursor, Read, Seek, SeekFrom};
use std::path::Path;

use super::bounded::{self, u32_le, u64_le, Place};
use super::collect::{Collector, Decoder, Definition};
use super::msgdef::Dialect;
use super::plan::Wire;
use super::{describe_topics, BagError, FieldRequest, Series, TopicInfo};

const MAGIC: &[u8] = b"#ROSBAG V2.0\n";
const OP_MESSAGE: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_INDEX_DATA: u8 = 0x04;
const OP_CHUNK: u8 = 0x05;
const OP_CHUNK_INFO: u8 = 0x06;
const OP_CONNECTION: u8 = 0x07;

struct Conn {
    id: u32,
    topic: String,
    type_name: String,
    definition: String,
}

struct Index {
    conns: Vec<Conn>,
    counts: HashMap<u32, u64>,
}

fn format(file: &Path, reason: impl Into<String>) -> BagError {
    BagError::Format { file: file.to_path_buf(), reason: reason.into() }
}

fn io(file: &Path) -> impl Fn(std::io::Error) -> BagError + '_ {
    move |source| BagError::Io { file: file.to_path_buf(), source }
}

/// A header's `name=value` fields, as bytes.
type Fields = Vec<(Vec<u8>, Vec<u8>)>;

/// One record's header fields; `at` is where the record starts in its stream.
struct Header {
    at: u64,
    op: u8,
    fields: Fields,
}

impl Header {
    fn get(&self, name: &str) -> Option<&[u8]> {
        self.fields.iter().find(|(n, _)| n == name.as_bytes()).map(|(_, v)| v.as_slice())
    }
}

/// The `name=value` fields of a header (or of a connection record's data, which has the same form).
fn fields(bytes: &[u8]) -> Result<Fields, String> {
    let mut out = Vec::new();
    let mut rest = bytes;
    while !rest.is_empty() {
        let Some(len) = rest.get(..4) else {
            return Err(format!("a field's 4-byte length, but the header has {} bytes left", rest.len()));
        };
        let n = u32_le(len) as usize;
        let Some(field) = rest.get(4..4 + n) else {
            return Err(format!(
                "a field of {n} bytes, as its length says, but the header has {} left",
                rest.len() - 4
            ));
        };
        let Some(eq) = field.iter().position(|&b| b == b'=') else {
            return Err("a header field `name=value`, but it has no `=`".into());
        };
        out.push((field[..eq].to_vec(), field[eq + 1..].to_vec()));
        rest = &rest[4 + n..];
    }
    Ok(out)
}

/// Reads records from `r` between its position and `end`, checking each length against what is left.
struct Records<R> {
    r: R,
    pos: u64,
    end: u64,
    place: Place,
    /// Where the record being read starts.
    record_at: u64,
}

impl<R: Read + Seek> Records<R> {
    fn corrupt(&self, file: &Path, at: u64, expected: impl Into<String>) -> BagError {
        self.place.corrupt(file, at, expected)
    }

    /// A `u32` length at the position, checked to fit in what is left after it. Its errors name the byte where
    /// the record starts (a data length missing at the very end of the file has no byte of its own).
    fn length(&mut self, file: &Path, what: &str) -> Result<usize, BagError> {
        let at = self.record_at;
        if self.end - self.pos < 4 {
            return Err(self.corrupt(
                file,
                at,
                format!("the 4-byte length of {what}, but {} bytes are left", self.end - self.pos),
            ));
        }
        let mut b = [0u8; 4];
        self.r.read_exact(&mut b).map_err(io(file))?;
        self.pos += 4;
        let n = u32_le(&b);
        let left = self.end - self.pos;
        if u64::from(n) > left {
            return Err(self.corrupt(
                file,
                at,
                format!("{what} of at most {left} bytes (what is left), but its length says {n}"),
            ));
        }
        Ok(n as usize)
    }

    /// The next record's header, or `None` at the end; its data is read next by [`Records::data`] or passed over by
    /// [`Records::skip_data`].
    fn header(&mut self, file: &Path) -> Result<Option<Header>, BagError> {
        if self.pos >= self.end {
            return Ok(None);
        }
        let at = self.pos;
        self.record_at = at;
        let n = self.length(file, "a record header")?;
        let bytes = bounded::read_n(&mut self.r, n).map_err(io(file))?;
        self.pos += n as u64;
        let fields = fields(&bytes).map_err(|e| self.corrupt(file, at, e))?;
        let header = Header { at, op: 0, fields };
        let op = match header.get("op") {
            Some(&[op]) => op,
            _ => return Err(self.corrupt(file, at, "a record header with a one-byte `op` field")),
        };
        Ok(Some(Header { op, ..header }))
    }

    fn data(&mut self, file: &Path) -> Result<Vec<u8>, BagError> {
        let n = self.length(file, "a record's data")?;
        let data = bounded::read_n(&mut self.r, n).map_err(io(file))?;
        self.pos += n as u64;
        Ok(data)
    }

    fn skip_data(&mut self, file: &Path) -> Result<(), BagError> {
        let n = self.length(file, "a record's data")?;
        self.r.seek(SeekFrom::Current(n as i64)).map_err(io(file))?;
        self.pos += n as u64;
        Ok(())
    }

    /// A header field that must be there, `len` bytes long when `len` is given.
    fn field<'h>(&self, file: &Path, h: &'h Header, name: &str, len: Option<usize>) -> Result<&'h [u8], BagError> {
        match (h.get(name), len) {
            (Some(v), Some(n)) if v.len() == n => Ok(v),
            (Some(v), None) => Ok(v),
            _ => {
                let size = len.map_or(String::new(), |n| format!(" of {n} bytes"));
                Err(self.corrupt(
                    file,
                    h.at,
                    format!("a field `{name}`{size} in the header of a record of op {:#04x}", h.op),
                ))
            }
        }
    }
}

/// Opens the file and reads the bag header: the records that follow it, up to the index, and the index's start.
fn open(file: &Path) -> Result<(Records<BufReader<File>>, u64), BagError> {
    let f = File::open(file).map_err(io(file))?;
    let len = f.metadata().map_err(io(file))?.len();
    let mut r = BufReader::new(f);
    let mut head = Vec::with_capacity(MAGIC.len());
    (&mut r).take(MAGIC.len() as u64).read_to_end(&mut head).map_err(io(file))?;
    if head != MAGIC {
        if let Some(version) = head.strip_prefix(b"#ROSBAG V") {
            let version: String = version.iter().take_while(|&&b| b != b'\n').map(|&b| b as char).collect();
            return Err(format(file, format!("is a ROS bag of version {version}; only version 2.0 is supported")));
        }
        return Err(format(file, "is not a ROS 1 bag (it does not start with `#ROSBAG V2.0`)"));
    }
    let mut records = Records { r, pos: MAGIC.len() as u64, end: len, place: Place::File, record_at: 0 };
    let truncated = || format(file, format!("is truncated: its {len} bytes end inside the bag header"));
    let header = match records.header(file) {
        Ok(Some(h)) => h,
        Ok(None) | Err(BagError::Corrupt { .. }) => return Err(truncated()),
        Err(e) => return Err(e),
    };
    if header.op != OP_BAG_HEADER {
        return Err(records.corrupt(file, header.at, format!("the bag header (op 0x03), found op {:#04x}", header.op)));
    }
    let index_pos = u64_le(records.field(file, &header, "index_pos", Some(8))?);
    // The header's data part is padding that reserves room for rewriting the header.
    records.skip_data(file).map_err(|_| truncated())?;
    let records_start = records.pos;
    match index_pos {
        0 => Err(format(file, "has no index: the recording did not finish (`rosbag reindex` rebuilds it)")),
        pos if pos > len => Err(format(
            file,
            format!(
                "is truncated: its index should start at byte {pos}, but the file has {len} bytes (`rosbag reindex` \
                 recovers the complete chunks)"
            ),
        )),
        pos if pos < records_start => {
            Err(format(file, format!("is corrupt: its index position {pos} lies inside the header")))
        }
        pos => {
            records.end = pos;
            Ok((records, pos))
        }
    }
}

/// A connection record (its header read, its data next in `records`).
fn connection<R: Read + Seek>(file: &Path, records: &mut Records<R>, h: &Header) -> Result<Conn, BagError> {
    let id = u32_le(records.field(file, h, "conn", Some(4))?);
    let storage_topic = String::from_utf8_lossy(records.field(file, h, "topic", None)?).into_owned();
    let data_at = records.pos;
    let data = records.data(file)?;
    let fields = fields(&data).map_err(|e| records.corrupt(file, data_at, format!("{e} (in a connection's data)")))?;
    let text = |name: &str| {
        fields.iter().find(|(n, _)| n == name.as_bytes()).map(|(_, v)| String::from_utf8_lossy(v).into_owned())
    };
    let type_name =
        text("type").ok_or_else(|| records.corrupt(file, h.at, "a connection's data with a `type` field"))?;
    Ok(Conn {
        id,
        // The subscriber's topic, which is what a user asks for; the storage topic where the data has none.
        topic: text("topic").unwrap_or(storage_topic),
        type_name,
        definition: text("message_definition").unwrap_or_default(),
    })
}

fn index(file: &Path) -> Result<Index, BagError> {
    let (records, index_pos) = open(file)?;
    let len = records.r.get_ref().metadata().map_err(io(file))?.len();
    let mut r = records.r;
    r.seek(SeekFrom::Start(index_pos)).map_err(io(file))?;
    let mut records = Records { r, pos: index_pos, end: len, place: Place::File, record_at: index_pos };
    let mut index = Index { conns: Vec::new(), counts: HashMap::new() };
    while let Some(h) = records.header(file)? {
        match h.op {
            OP_CONNECTION => index.conns.push(connection(file, &mut records, &h)?),
            OP_CHUNK_INFO => {
                let data_at = records.pos;
                let data = records.data(file)?;
                let count = u32_le(records.field(file, &h, "count", Some(4))?) as usize;
                if data.len() / 8 < count {
                    let expected = format!(
                        "{count} entries of 8 bytes, as its `count` says, in a chunk info's {} bytes",
                        data.len()
                    );
                    return Err(records.corrupt(file, data_at, expected));
                }
                for entry in data.chunks_exact(8).take(count) {
                    *index.counts.entry(u32_le(&entry[..4])).or_default() += u64::from(u32_le(&entry[4..]));
                }
            }
            _ => records.skip_data(file)?,
        }
    }
    Ok(index)
}

pub(super) fn topics(file: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let index = index(file)?;
    let mut topics: Vec<TopicInfo> = Vec::new();
    for c in &index.conns {
        let messages = index.counts.get(&c.id).copied().unwrap_or(0);
        match topics.iter_mut().find(|t| t.topic == c.topic && t.type_name == c.type_name) {
            // One topic may have several connections (one per publisher).
            Some(t) => t.messages += messages,
            None => topics.push(TopicInfo { topic: c.topic.clone(), type_name: c.type_name.clone(), messages }),
        }
    }
    Ok(topics)
}

fn decoder(collector: &mut Collector<'_>, c: &Conn) -> Result<Option<Decoder>, BagError> {
    collector.decoder(&Definition {
        topic: &c.topic,
        type_name: &c.type_name,
        text: &c.definition,
        dialect: Dialect::Ros1,
        wire: Wire::Ros1,
    })
}

/// The uncompressed records of the chunk whose header `h` was just read, and where they lie.
fn chunk<R: Read + Seek>(file: &Path, records: &mut Records<R>, h: &Header) -> Result<(Vec<u8>, Place), BagError> {
    let compression = records.field(file, h, "compression", None)?.to_vec();
    let size = u32_le(records.field(file, h, "size", Some(4))?);
    let data_at = records.pos + 4;
    let data = records.data(file)?;
    let decompress = |decoded: Result<Vec<u8>, String>| decoded.map_err(|e| records.corrupt(file, h.at, e));
    let place = Place::Compressed { chunk_at: h.at };
    match compression.as_slice() {
        b"none" if data.len() == size as usize => Ok((data, Place::Stored { data_at })),
        b"none" => Err(records.corrupt(
            file,
            h.at,
            format!("an uncompressed chunk of {size} bytes, as its `size` says, but it holds {}", data.len()),
        )),
        b"bz2" => Ok((
            decompress(bounded::decompress(bzip2::read::BzDecoder::new(&data[..]), data.len(), size.into()))?,
            place,
        )),
        b"lz4" => {
            let decoder =
                lz4::Decoder::new(&data[..]).map_err(|e| records.corrupt(file, h.at, format!("an lz4 frame ({e})")))?;
            Ok((decompress(bounded::decompress(decoder, data.len(), size.into()))?, place))
        }
        other => Err(records.corrupt(
            file,
            h.at,
            format!("a chunk compressed as `none`, `bz2` or `lz4`, found `{}`", String::from_utf8_lossy(other)),
        )),
    }
}

pub(super) fn read_fields(file: &Path, requests: &[FieldRequest]) -> Result<Vec<Series>, BagError> {
    let index = index(file)?;
    let mut collector = Collector::new(file, requests);
    let mut decoders: HashMap<u32, Decoder> = HashMap::new();
    for c in &index.conns {
        if let Some(d) = decoder(&mut collector, c)? {
            decoders.insert(c.id, d);
        }
    }
    let available = describe_topics(index.conns.iter().map(|c| (c.topic.as_str(), c.type_name.as_str())));
    collector.check_topics(&available)?;
    if collector.is_empty() {
        return Ok(collector.finish());
    }
    let mut known: HashSet<u32> = index.conns.iter().map(|c| c.id).collect();
    let (mut records, _) = open(file)?;
    while let Some(h) = records.header(file)? {
        match h.op {
            OP_CHUNK => {
                let (data, place) = chunk(file, &mut records, &h)?;
                let end = data.len() as u64;
                let mut inner = Records { r: Cursor::new(&data[..]), pos: 0, end, place, record_at: 0 };
                while let Some(m) = inner.header(file)? {
                    match m.op {
                        OP_MESSAGE => {
                            let conn = u32_le(inner.field(file, &m, "conn", Some(4))?);
                            let time = inner.field(file, &m, "time", Some(8))?;
                            let receive_ns =
                                i64::from(u32_le(&time[..4])) * 1_000_000_000 + i64::from(u32_le(&time[4..]));
                            let payload = inner.data(file)?;
                            if let Some(d) = decoders.get(&conn) {
                                collector.message(d, receive_ns, &payload)?;
                            }
                        }
                        // Connections are repeated inside the chunks; one the index lacks is still usable.
                        OP_CONNECTION => {
                            let c = connection(file, &mut inner, &m)?;
                            if known.insert(c.id) {
                                if let Some(d) = decoder(&mut collector, &c)? {
                                    decoders.insert(c.id, d);
                                }
                            }
                        }
                        op => {
                            let expected = format!(
                                "a message or connection record (op 0x02 or 0x07) in a chunk, found op {op:#04x}"
                            );
                            return Err(inner.corrupt(file, m.at, expected));
                        }
                    }
                }
            }
            OP_INDEX_DATA | OP_CONNECTION => records.skip_data(file)?,
            op => {
                let expected = format!("a chunk or index data record (op 0x05 or 0x04), found op {op:#04x}");
                return Err(records.corrupt(file, h.at, expected));
            }
        }
    }
    Ok(collector.finish())
}
