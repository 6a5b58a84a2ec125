//! The MCAP container, ROS 2's default bag format, read with Foxglove's `mcap` crate: channels, schemas and message
//! counts from the summary section at the end of the file, messages streamed from the data section (chunks
//! decompressed on the way) without loading the file into memory.
//!
//! Channels with `cdr` encoding (ROS 2, schema encoding `ros2msg`) and `ros1` encoding (schema encoding `ros1msg`)
//! are decoded. A file without a summary section is still read; its requests are then checked as its channels
//! appear rather than before the first message.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::Path;
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use mcap::McapError;

use super::collect::{Collector, Decoder, Definition, Refused};
use super::msgdef::Dialect;
use super::plan::Wire;
use super::{describe_topics, BagError, FieldRequest, Series, TopicInfo};

const MAGIC: &[u8] = &[0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'];
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_DATA_END: u8 = 0x0F;
/// Bytes read from the file at a time while streaming.
const BLOCK: usize = 1 << 20;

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

fn mcap_error(file: &Path, e: McapError) -> BagError {
    match e {
        McapError::Io(source) => BagError::Io { file: file.to_path_buf(), source },
        McapError::UnexpectedEof => format(file, "is truncated: it ends inside a record"),
        McapError::BadMagic | McapError::BadFooter => format(
            file,
            "does not end with an MCAP footer: it is truncated, or its recorder did not finish it (`mcap recover` \
             repairs it)",
        ),
        McapError::UnsupportedCompression(c) => format(file, format!("uses chunk compression `{c}`, not supported")),
        e => format(file, format!("is corrupt: {e}")),
    }
}

/// The summary section, after checking that the file is an MCAP file at all.
fn summary(file: &Path) -> Result<Option<mcap::Summary>, BagError> {
    let f = File::open(file).map_err(io(file))?;
    let len = f.metadata().map_err(io(file))?.len();
    let mut f = BufReader::new(f);
    let mut magic = [0u8; 8];
    if f.read_exact(&mut magic).is_err() || magic != MAGIC {
        return Err(format(file, "is not an MCAP file (it does not start with the MCAP magic bytes)"));
    }
    let mut reader = SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(len));
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| mcap_error(file, e))? {
            SummaryReadEvent::ReadRequest(n) => {
                let got = f.read(reader.insert(n)).map_err(io(file))?;
                reader.notify_read(got);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = f.seek(to).map_err(io(file))?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

/// Channels by id, as the summary lists them.
fn summary_channels(summary: &mcap::Summary) -> HashMap<u16, ChannelInfo> {
    let mut schemas: HashMap<u16, Arc<SchemaInfo>> = HashMap::new();
    summary
        .channels
        .iter()
        .map(|(&id, c)| {
            let schema = c.schema.as_ref().map(|s| {
                schemas
                    .entry(s.id)
                    .or_insert_with(|| {
                        Arc::new(SchemaInfo {
                            name: s.name.clone(),
                            encoding: s.encoding.clone(),
                            data: s.data.to_vec(),
                        })
                    })
                    .clone()
            });
            (id, ChannelInfo { topic: c.topic.clone(), message_encoding: c.message_encoding.clone(), schema })
        })
        .collect()
}

/// Streams the data section's records through `on_record`, up to the data end record.
fn scan(file: &Path, mut on_record: impl FnMut(u8, &[u8]) -> Result<(), BagError>) -> Result<(), BagError> {
    let mut f = File::open(file).map_err(io(file))?;
    let mut reader = LinearReader::new_with_options(LinearReaderOptions::default().with_validate_chunk_crcs(true));
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| mcap_error(file, e))? {
            LinearReadEvent::ReadRequest(n) => {
                let got = f.read(reader.insert(n.max(BLOCK))).map_err(io(file))?;
                reader.notify_read(got);
            }
            LinearReadEvent::Record { opcode: OP_DATA_END, .. } => break,
            LinearReadEvent::Record { opcode, data } => on_record(opcode, data)?,
        }
    }
    Ok(())
}

/// Schema and channel records of the data section, for files whose summary does not list the channels.
#[derive(Default)]
struct Discovered {
    schemas: HashMap<u16, Arc<SchemaInfo>>,
}

impl Discovered {
    /// The channel a schema or channel record defines, if `data` is a channel record.
    fn record(&mut self, file: &Path, opcode: u8, data: &[u8]) -> Result<Option<(u16, ChannelInfo)>, BagError> {
        let parsed = || mcap::parse_record(opcode, data).map_err(|e| mcap_error(file, e));
        match opcode {
            OP_SCHEMA => {
                if let Record::Schema { header, data } = parsed()? {
                    let info = SchemaInfo { name: header.name, encoding: header.encoding, data: data.into_owned() };
                    self.schemas.entry(header.id).or_insert_with(|| Arc::new(info));
                }
                Ok(None)
            }
            OP_CHANNEL => {
                let Record::Channel(c) = parsed()? else { return Ok(None) };
                let schema = self.schemas.get(&c.schema_id).cloned();
                Ok(Some((c.id, ChannelInfo { topic: c.topic, message_encoding: c.message_encoding, schema })))
            }
            _ => Ok(None),
        }
    }
}

/// A message record's channel id, log time and payload.
fn message(data: &[u8]) -> Option<(u16, u64, &[u8])> {
    let channel = u16::from_le_bytes(data.get(0..2)?.try_into().ok()?);
    let log_time = u64::from_le_bytes(data.get(6..14)?.try_into().ok()?);
    Some((channel, log_time, data.get(22..)?))
}

pub(super) fn topics(file: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let summary = summary(file)?;
    let mut channels = summary.as_ref().map(summary_channels).unwrap_or_default();
    let stats = summary.as_ref().and_then(|s| s.stats.as_ref());
    let counts: HashMap<u16, u64> = match stats {
        Some(stats) if !channels.is_empty() => stats.channel_message_counts.clone().into_iter().collect(),
        _ => {
            // No summary to trust: count by reading.
            let mut counts = HashMap::new();
            let mut discovered = Discovered::default();
            scan(file, |opcode, data| {
                if opcode == OP_MESSAGE {
                    let (channel, _, _) =
                        message(data).ok_or_else(|| format(file, "has a malformed message record"))?;
                    *counts.entry(channel).or_insert(0) += 1;
                } else if let Some((id, c)) = discovered.record(file, opcode, data)? {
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
    let summary = summary(file)?;
    let mut collector = Collector::new(file, requests);
    let mut channels = summary.as_ref().map(summary_channels).unwrap_or_default();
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
    scan(file, |opcode, data| {
        if opcode == OP_MESSAGE {
            let (channel, log_time, payload) =
                message(data).ok_or_else(|| format(file, "has a malformed message record"))?;
            if let Some(d) = decoders.get(&channel) {
                collector.message(d, log_time as i64, payload)?;
            }
        } else if let Some((id, c)) = discovered.record(file, opcode, data)? {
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
