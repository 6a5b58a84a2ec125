//! The MCAP container, ROS 2's default bag format, read by a bounded reader of our own: channels, schemas and
//! message counts from the summary section at the end of the file, messages streamed from the data section, one
//! chunk in memory at a time (uncompressed, zstd or lz4). Every length read from the file is checked against the
//! bytes left in the file, record or chunk it lies in before anything is allocated for it, and a record that does
//! not read is an error naming its byte. (The `mcap` crate's readers allocate what a corrupt length asks for.)
//!
//! Channels with `cdr` encoding (ROS 2, schema encoding `ros2msg`) and `ros1` encoding (schema encoding `ros1msg`)
//! are decoded. A file without a summary section is still read; its requests are then checked as its channels
//! appear rather than before the first message.
//!
//! A record is an opcode byte, a `u64` length and that many bytes; strings and byte arrays inside are behind `u32`
//! lengths, a chunk's records behind a `u64` one.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::Arc;

use super::bounded::{self, u32_le, u64_le, Place};
use super::collect::{Collector, Decoder, Definition, Refused};
use super::msgdef::Dialect;
use super::plan::Wire;
use super::{describe_topics, BagError, FieldRequest, Series, TopicInfo};

const MAGIC: &[u8] = &[0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'];
const OP_FOOTER: u8 = 0x02;
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_STATISTICS: u8 = 0x0B;
const OP_DATA_END: u8 = 0x0F;
/// Opcode, length, and the footer's summary start, summary offset start and CRC.
const FOOTER_RECORD: u64 = 1 + 8 + 8 + 8 + 4;

struct SchemaInfo {
    name: String,
    encoding: String,
    data: Vec<u8>,
}

struct ChannelInfo {
    topic: String,
    message_encoding: String,
    schema: Option<Arc<SchemaInfo>>,
}

impl ChannelInfo {
    fn type_name(&self) -> &str {
        self.schema.as_ref().map_or("", |s| s.name.as_str())
    }
}

fn format(file: &Path, reason: impl Into<String>) -> BagError {
    BagError::Format { file: file.to_path_buf(), reason: reason.into() }
}

fn io(file: &Path) -> impl Fn(std::io::Error) -> BagError + '_ {
    move |source| BagError::Io { file: file.to_path_buf(), source }
}

/// Where one record starts, for its errors.
#[derive(Debug, Clone, Copy)]
struct Loc {
    place: Place,
    at: u64,
}

impl Loc {
    fn corrupt(self, file: &Path, expected: impl Into<String>) -> BagError {
        self.place.corrupt(file, self.at, expected)
    }
}

/// The fields of one record's body, read in order; each read checks that the body holds it.
struct Body<'a> {
    b: &'a [u8],
    pos: usize,
    what: &'static str,
}

impl<'a> Body<'a> {
    fn new(b: &'a [u8], what: &'static str) -> Self {
        Body { b, pos: 0, what }
    }

    fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], String> {
        let left = self.b.len() - self.pos;
        if n > left {
            return Err(format!(
                "{} whose {field} ({n} bytes) fits in the record's {} bytes, but only {left} are left at byte {} of it",
                self.what,
                self.b.len(),
                self.pos
            ));
        }
        self.pos += n;
        Ok(&self.b[self.pos - n..self.pos])
    }

    fn u16(&mut self, field: &str) -> Result<u16, String> {
        self.take(2, field).map(|b| u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self, field: &str) -> Result<u32, String> {
        self.take(4, field).map(u32_le)
    }

    fn u64(&mut self, field: &str) -> Result<u64, String> {
        self.take(8, field).map(u64_le)
    }

    /// A `u32`-length-prefixed byte string.
    fn bytes(&mut self, field: &str) -> Result<&'a [u8], String> {
        let n = self.u32(field)? as usize;
        self.take(n, field)
    }

    fn string(&mut self, field: &str) -> Result<String, String> {
        let b = self.bytes(field)?;
        String::from_utf8(b.to_vec()).map_err(|_| format!("{} whose {field} is UTF-8 text", self.what))
    }
}

/// Reads records from `r` between its position and `end`, checking each length against what is left.
struct Records<R> {
    r: R,
    pos: u64,
    end: u64,
    place: Place,
}

impl<R: Read + Seek> Records<R> {
    /// The next record's opcode and length, its body next in the stream; `None` at the end.
    fn next(&mut self, file: &Path) -> Result<Option<(Loc, u8, usize)>, BagError> {
        if self.pos >= self.end {
            return Ok(None);
        }
        let loc = Loc { place: self.place, at: self.pos };
        let left = self.end - self.pos;
        if left < 9 {
            return Err(loc.corrupt(file, format!("a record's opcode and 8-byte length, but {left} bytes are left")));
        }
        let mut head = [0u8; 9];
        self.r.read_exact(&mut head).map_err(io(file))?;
        self.pos += 9;
        let len = u64_le(&head[1..]);
        if len > left - 9 {
            let expected = format!(
                "a record (op {:#04x}) of at most {} bytes (what is left), but its length says {len}",
                head[0],
                left - 9
            );
            return Err(loc.corrupt(file, expected));
        }
        Ok(Some((loc, head[0], len as usize)))
    }

    fn body(&mut self, file: &Path, len: usize) -> Result<Vec<u8>, BagError> {
        let body = bounded::read_n(&mut self.r, len).map_err(io(file))?;
        self.pos += len as u64;
        Ok(body)
    }

    fn skip(&mut self, file: &Path, len: usize) -> Result<(), BagError> {
        self.r.seek(SeekFrom::Current(len as i64)).map_err(io(file))?;
        self.pos += len as u64;
        Ok(())
    }
}

/// What the footer says: where the summary section lies, if there is one.
struct Layout {
    /// The data section ends before this byte (the summary's start, or the footer's).
    data_end: u64,
    summary: Option<(u64, u64)>,
}

/// Checks the magic at both ends and reads the footer.
fn layout(file: &Path, f: &mut BufReader<File>) -> Result<Layout, BagError> {
    let len = f.get_ref().metadata().map_err(io(file))?.len();
    let mut magic = [0u8; 8];
    if f.read_exact(&mut magic).is_err() || magic != MAGIC {
        return Err(format(file, "is not an MCAP file (it does not start with the MCAP magic bytes)"));
    }
    let unfinished = || {
        format(
            file,
            "does not end with an MCAP footer: it is truncated, or its recorder did not finish it (`mcap recover` \
             repairs it)",
        )
    };
    let footer_at = len.checked_sub(FOOTER_RECORD + 8).filter(|&at| at >= 8).ok_or_else(unfinished)?;
    f.seek(SeekFrom::Start(footer_at)).map_err(io(file))?;
    let mut tail = [0u8; (FOOTER_RECORD + 8) as usize];
    f.read_exact(&mut tail).map_err(io(file))?;
    if tail[29..] != *MAGIC || tail[0] != OP_FOOTER || u64_le(&tail[1..9]) != 20 {
        return Err(unfinished());
    }
    let summary_start = u64_le(&tail[9..17]);
    let summary_offset_start = u64_le(&tail[17..25]);
    let footer = Loc { place: Place::File, at: footer_at };
    let summary = match summary_start {
        0 => None,
        start if start < 8 || start > footer_at => {
            return Err(footer.corrupt(file, format!("a summary start between byte 8 and the footer, found {start}")))
        }
        start => {
            // The summary offsets (an index of the summary) follow the summary; they are not needed here.
            let end = match summary_offset_start {
                0 => footer_at,
                o if (start..=footer_at).contains(&o) => o,
                o => {
                    return Err(footer
                        .corrupt(file, format!("a summary offset start between {start} and {footer_at}, found {o}")))
                }
            };
            Some((start, end))
        }
    };
    let data_end = summary.map_or(footer_at, |(start, _)| start);
    Ok(Layout { data_end, summary })
}

fn open(file: &Path) -> Result<(BufReader<File>, Layout), BagError> {
    let mut f = BufReader::new(File::open(file).map_err(io(file))?);
    let layout = layout(file, &mut f)?;
    Ok((f, layout))
}

/// The summary section's channels (with their schemas) and message counts.
#[derive(Default)]
struct Summary {
    channels: HashMap<u16, ChannelInfo>,
    counts: Option<HashMap<u16, u64>>,
}

fn schema_record(body: &[u8]) -> Result<(u16, SchemaInfo), String> {
    let mut b = Body::new(body, "a schema record");
    let id = b.u16("id")?;
    let name = b.string("name")?;
    let encoding = b.string("encoding")?;
    let data = b.bytes("data")?.to_vec();
    Ok((id, SchemaInfo { name, encoding, data }))
}

fn channel_record(body: &[u8]) -> Result<(u16, u16, String, String), String> {
    let mut b = Body::new(body, "a channel record");
    let id = b.u16("id")?;
    let schema = b.u16("schema id")?;
    let topic = b.string("topic")?;
    let encoding = b.string("message encoding")?;
    // The metadata map that follows is not needed.
    Ok((id, schema, topic, encoding))
}

fn statistics_record(body: &[u8]) -> Result<HashMap<u16, u64>, String> {
    let mut b = Body::new(body, "a statistics record");
    // Message, schema, channel, attachment, metadata and chunk counts; message start and end times.
    b.take(8 + 2 + 4 + 4 + 4 + 4 + 8 + 8, "counts and times")?;
    let map = b.bytes("channel message counts")?;
    if map.len() % 10 != 0 {
        return Err(format!(
            "a statistics record whose channel message counts are 10-byte entries, found {} bytes",
            map.len()
        ));
    }
    Ok(map.chunks_exact(10).map(|e| (u16::from_le_bytes([e[0], e[1]]), u64_le(&e[2..]))).collect())
}

/// Schema and channel records, wherever they lie: the summary lists them all, the data section as they come.
#[derive(Default)]
struct Discovered {
    schemas: HashMap<u16, Arc<SchemaInfo>>,
}

impl Discovered {
    /// The channel a schema or channel record defines, if `data` is a channel record.
    fn record(
        &mut self,
        file: &Path,
        loc: Loc,
        opcode: u8,
        data: &[u8],
    ) -> Result<Option<(u16, ChannelInfo)>, BagError> {
        match opcode {
            OP_SCHEMA => {
                let (id, info) = schema_record(data).map_err(|e| loc.corrupt(file, e))?;
                self.schemas.entry(id).or_insert_with(|| Arc::new(info));
                Ok(None)
            }
            OP_CHANNEL => {
                let (id, schema_id, topic, message_encoding) =
                    channel_record(data).map_err(|e| loc.corrupt(file, e))?;
                let schema = self.schemas.get(&schema_id).cloned();
                Ok(Some((id, ChannelInfo { topic, message_encoding, schema })))
            }
            _ => Ok(None),
        }
    }
}

fn summary(file: &Path) -> Result<Summary, BagError> {
    let (mut f, layout) = open(file)?;
    let Some((start, end)) = layout.summary else { return Ok(Summary::default()) };
    f.seek(SeekFrom::Start(start)).map_err(io(file))?;
    let mut records = Records { r: f, pos: start, end, place: Place::File };
    let mut out = Summary::default();
    let mut discovered = Discovered::default();
    while let Some((loc, opcode, len)) = records.next(file)? {
        match opcode {
            OP_SCHEMA | OP_CHANNEL => {
                let body = records.body(file, len)?;
                if let Some((id, c)) = discovered.record(file, loc, opcode, &body)? {
                    out.channels.entry(id).or_insert(c);
                }
            }
            OP_STATISTICS => {
                let body = records.body(file, len)?;
                out.counts = Some(statistics_record(&body).map_err(|e| loc.corrupt(file, e))?);
            }
            // Chunk indexes, attachment and metadata indexes: not needed here.
            _ => records.skip(file, len)?,
        }
    }
    Ok(out)
}

/// A chunk's records, uncompressed and checked against its CRC, and where they lie.
fn chunk(file: &Path, loc: Loc, body: &[u8], body_at: u64) -> Result<(Vec<u8>, Place), BagError> {
    let corrupt = |e: String| loc.corrupt(file, e);
    let mut b = Body::new(body, "a chunk record");
    b.take(16, "start and end times").map_err(corrupt)?;
    let size = b.u64("uncompressed size").map_err(corrupt)?;
    let crc = b.u32("uncompressed CRC").map_err(corrupt)?;
    let compression = b.string("compression").map_err(corrupt)?;
    let n = b.u64("records' length").map_err(corrupt)?;
    let left = (body.len() - b.pos) as u64;
    if n > left {
        return Err(corrupt(format!(
            "a chunk whose records ({n} bytes, as their length says) fit in the {left} bytes left of it"
        )));
    }
    let data_at = body_at + b.pos as u64;
    let data = b.take(n as usize, "records").map_err(corrupt)?;
    let (records, place) = match compression.as_str() {
        "" if n == size => (data.to_vec(), Place::Stored { data_at }),
        "" => return Err(corrupt(format!("an uncompressed chunk of {size} bytes, as it declares, but it holds {n}"))),
        "zstd" => {
            let mut decoder =
                zstd::stream::read::Decoder::with_buffer(data).map_err(|e| corrupt(format!("zstd data ({e})")))?;
            // The decoder's window is memory of its own: no more than the chunk needs, with room for the window of
            // a writer that did not know the chunk's size (8 MiB covers zstd's levels up to 19).
            let window = (64 - size.leading_zeros()).clamp(23, 27);
            decoder.window_log_max(window).map_err(|e| corrupt(format!("zstd data ({e})")))?;
            (bounded::decompress(decoder, data.len(), size).map_err(corrupt)?, Place::Compressed { chunk_at: loc.at })
        }
        "lz4" => {
            let decoder = lz4::Decoder::new(data).map_err(|e| corrupt(format!("an lz4 frame ({e})")))?;
            (bounded::decompress(decoder, data.len(), size).map_err(corrupt)?, Place::Compressed { chunk_at: loc.at })
        }
        other => {
            return Err(format(file, format!("uses chunk compression `{other}`, not supported (at byte {})", loc.at)))
        }
    };
    if crc != 0 {
        let got = crc32fast::hash(&records);
        if got != crc {
            return Err(corrupt(format!(
                "a chunk whose records have the CRC {crc:#010x} it declares, but they have {got:#010x}"
            )));
        }
    }
    Ok((records, place))
}

/// Streams the data section's records, those inside chunks included, through `on_record`, up to the data end
/// record.
fn scan(file: &Path, mut on_record: impl FnMut(Loc, u8, &[u8]) -> Result<(), BagError>) -> Result<(), BagError> {
    let (f, layout) = open(file)?;
    let mut records = Records { r: f, pos: 8, end: layout.data_end, place: Place::File };
    records.r.seek(SeekFrom::Start(8)).map_err(io(file))?;
    while let Some((loc, opcode, len)) = records.next(file)? {
        match opcode {
            OP_DATA_END => return Ok(()),
            OP_CHUNK => {
                let body = records.body(file, len)?;
                let (data, place) = chunk(file, loc, &body, loc.at + 9)?;
                drop(body);
                let end = data.len() as u64;
                let mut inner = Records { r: std::io::Cursor::new(&data[..]), pos: 0, end, place };
                while let Some((loc, opcode, len)) = inner.next(file)? {
                    let start = inner.pos as usize;
                    inner.skip(file, len)?;
                    on_record(loc, opcode, &data[start..start + len])?;
                }
            }
            OP_SCHEMA | OP_CHANNEL | OP_MESSAGE => {
                let body = records.body(file, len)?;
                on_record(loc, opcode, &body)?;
            }
            // The header, message indexes, attachments, metadata: not needed.
            _ => records.skip(file, len)?,
        }
    }
    Err(format(
        file,
        format!("is truncated: its data section ends at byte {} without a data end record", layout.data_end),
    ))
}

/// A message record's channel id, log time and payload.
fn message<'d>(file: &Path, loc: Loc, data: &'d [u8]) -> Result<(u16, u64, &'d [u8]), BagError> {
    if data.len() < 22 {
        return Err(loc.corrupt(file, format!("a message record of at least 22 bytes, found {}", data.len())));
    }
    Ok((u16::from_le_bytes([data[0], data[1]]), u64_le(&data[6..14]), &data[22..]))
}

pub(super) fn topics(file: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let summary = summary(file)?;
    let mut channels = summary.channels;
    let counts: HashMap<u16, u64> = match summary.counts {
        Some(counts) if !channels.is_empty() => counts,
        _ => {
            // No summary to trust: count by reading.
            let mut counts = HashMap::new();
            let mut discovered = Discovered::default();
            scan(file, |loc, opcode, data| {
                if opcode == OP_MESSAGE {
                    let (channel, _, _) = message(file, loc, data)?;
                    *counts.entry(channel).or_insert(0) += 1;
                } else if let Some((id, c)) = discovered.record(file, loc, opcode, data)? {
                    channels.entry(id).or_insert(c);
                }
                Ok(())
            })?;
            counts
        }
    };
    let mut topics: Vec<TopicInfo> = Vec::new();
    for (id, c) in &channels {
        let messages = counts.get(id).copied().unwrap_or(0);
        match topics.iter_mut().find(|t| t.topic == c.topic && t.type_name == c.type_name()) {
            Some(t) => t.messages += messages,
            None => topics.push(TopicInfo { topic: c.topic.clone(), type_name: c.type_name().to_string(), messages }),
        }
    }
    Ok(topics)
}

/// The decoder for a channel, if a request wants its topic; an error if it wants it but cannot have it.
fn decoder(collector: &mut Collector<'_>, c: &ChannelInfo) -> Result<Option<Decoder>, BagError> {
    if !collector.wants(&c.topic) {
        return Ok(None);
    }
    let type_name = c.type_name();
    let refuse = |reason| collector.refuse(&c.topic, type_name, reason);
    let (dialect, wire, schema_encoding) = match c.message_encoding.as_str() {
        "cdr" => (Dialect::Ros2, Wire::Cdr, "ros2msg"),
        "ros1" => (Dialect::Ros1, Wire::Ros1, "ros1msg"),
        other => {
            return Err(refuse(Refused::Unsupported(format!(
                "its messages are encoded as `{other}`; this reader decodes `cdr` (ROS 2) and `ros1`"
            ))))
        }
    };
    let Some(schema) = c.schema.as_ref().filter(|s| !s.data.is_empty()) else {
        return Err(refuse(Refused::NoDefinition));
    };
    if schema.encoding != schema_encoding {
        return Err(refuse(Refused::Unsupported(format!(
            "its schema encoding is `{}`; `{}` messages need `{schema_encoding}` (ROS 2 IDL schemas are not parsed)",
            schema.encoding, c.message_encoding
        ))));
    }
    let Ok(text) = std::str::from_utf8(&schema.data) else {
        return Err(refuse(Refused::Unsupported("the schema is not UTF-8 text".into())));
    };
    collector.decoder(&Definition { topic: &c.topic, type_name, text, dialect, wire })
}

pub(super) fn read_fields(file: &Path, requests: &[FieldRequest]) -> Result<Vec<Series>, BagError> {
    let mut channels = summary(file)?.channels;
    let mut collector = Collector::new(file, requests);
    let mut decoders: HashMap<u16, Decoder> = HashMap::new();
    for (&id, c) in &channels {
        if let Some(d) = decoder(&mut collector, c)? {
            decoders.insert(id, d);
        }
    }
    let available = |channels: &HashMap<u16, ChannelInfo>| {
        describe_topics(channels.values().map(|c| (c.topic.as_str(), c.type_name())))
    };
    // With the channels known up front, a missing topic fails before any message is read.
    if !channels.is_empty() {
        collector.check_topics(&available(&channels))?;
    }
    if collector.is_empty() {
        return Ok(collector.finish());
    }
    let mut discovered = Discovered::default();
    scan(file, |loc, opcode, data| {
        if opcode == OP_MESSAGE {
            let (channel, log_time, payload) = message(file, loc, data)?;
            if let Some(d) = decoders.get(&channel) {
                collector.message(d, log_time as i64, payload)?;
            }
        } else if let Some((id, c)) = discovered.record(file, loc, opcode, data)? {
            if let std::collections::hash_map::Entry::Vacant(slot) = channels.entry(id) {
                if let Some(d) = decoder(&mut collector, &c)? {
                    decoders.insert(id, d);
                }
                slot.insert(c);
            }
        }
        Ok(())
    })?;
    collector.check_topics(&available(&channels))?;
    Ok(collector.finish())
}
