//! The ROS 1 bag container (format 2.0): connections and counts from the index at the end of the file, messages
//! from the chunks, read with the `rosbag` crate (which also decompresses bz2 and lz4 chunks).

use std::collections::HashMap;
use std::fs::File;
use std::io::Read;
use std::path::Path;

use rosbag::record_types::Connection;
use rosbag::{ChunkRecord, IndexRecord, MessageRecord, RosBag};

use super::collect::{Collector, Decoder, Definition};
use super::msgdef::Dialect;
use super::plan::Wire;
use super::{describe_topics, BagError, FieldRequest, Series, TopicInfo};

const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

struct Conn {
    id: u32,
    topic: String,
    type_name: String,
    definition: String,
}

impl Conn {
    fn of(c: &Connection<'_>) -> Conn {
        Conn {
            id: c.id,
            topic: c.topic.to_string(),
            type_name: c.tp.to_string(),
            definition: c.message_definition.to_string(),
        }
    }
}

struct Index {
    conns: Vec<Conn>,
    counts: HashMap<u32, u64>,
}

fn format(file: &Path, reason: impl Into<String>) -> BagError {
    BagError::Format { file: file.to_path_buf(), reason: reason.into() }
}

/// Checks the bag header before `rosbag` sees the file: that crate indexes the file by the header's `index_pos`
/// without bounds checks, so a truncated or unfinished bag must be caught here.
fn check_header(file: &Path) -> Result<(), BagError> {
    let io = |source| BagError::Io { file: file.to_path_buf(), source };
    let mut f = File::open(file).map_err(io)?;
    let len = f.metadata().map_err(io)?.len();
    let mut head = Vec::with_capacity(8192);
    (&mut f).take(8192).read_to_end(&mut head).map_err(io)?;
    if !head.starts_with(MAGIC) {
        if let Some(version) = head.strip_prefix(b"#ROSBAG V") {
            let version: String = version.iter().take_while(|&&b| b != b'\n').map(|&b| b as char).collect();
            return Err(format(file, format!("is a ROS bag of version {version}; only version 2.0 is supported")));
        }
        return Err(format(file, "is not a ROS 1 bag (it does not start with `#ROSBAG V2.0`)"));
    }
    let u32_at = |at: usize| head.get(at..at + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
    let truncated = || format(file, format!("is truncated: its {len} bytes end inside the bag header"));
    let header_len = u32_at(MAGIC.len()).ok_or_else(truncated)?;
    let header_start = MAGIC.len() + 4;
    let header = head.get(header_start..header_start + header_len).ok_or_else(truncated)?;
    let data_len = u32_at(header_start + header_len).ok_or_else(truncated)?;
    let records_start = (header_start + header_len + 4 + data_len) as u64;
    let mut index_pos = None;
    let mut rest = header;
    while rest.len() >= 4 {
        let n = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        let Some(field) = rest.get(4..4 + n) else { break };
        if let Some(value) = field.strip_prefix(b"index_pos=") {
            index_pos = value.try_into().ok().map(u64::from_le_bytes);
        }
        rest = &rest[4 + n..];
    }
    match index_pos {
        None => Err(format(file, "has a bag header without `index_pos`")),
        Some(0) => Err(format(file, "has no index: the recording did not finish (`rosbag reindex` rebuilds it)")),
        Some(pos) if pos > len => Err(format(
            file,
            format!(
                "is truncated: its index should start at byte {pos}, but the file has {len} bytes (`rosbag reindex` \
                 recovers the complete chunks)"
            ),
        )),
        Some(pos) if pos < records_start => {
            Err(format(file, format!("is corrupt: its index position {pos} lies inside the header")))
        }
        Some(_) => Ok(()),
    }
}

fn open(file: &Path) -> Result<RosBag, BagError> {
    check_header(file)?;
    RosBag::new(file).map_err(|source| match source.kind() {
        std::io::ErrorKind::InvalidData => format(file, format!("is not a readable ROS 1 bag: {source}")),
        _ => BagError::Io { file: file.to_path_buf(), source },
    })
}

fn index(file: &Path, bag: &RosBag) -> Result<Index, BagError> {
    let mut index = Index { conns: Vec::new(), counts: HashMap::new() };
    for record in bag.index_records() {
        match record.map_err(|e| format(file, format!("has a corrupt index: {e}")))? {
            IndexRecord::Connection(c) => index.conns.push(Conn::of(&c)),
            IndexRecord::ChunkInfo(info) => {
                for entry in info.entries() {
                    *index.counts.entry(entry.conn_id).or_default() += u64::from(entry.count);
                }
            }
            IndexRecord::IndexData(_) => {}
        }
    }
    Ok(index)
}

pub(super) fn topics(file: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let bag = open(file)?;
    let index = index(file, &bag)?;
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

pub(super) fn read_fields(file: &Path, requests: &[FieldRequest]) -> Result<Vec<Series>, BagError> {
    let bag = open(file)?;
    let index = index(file, &bag)?;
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
    let mut known: std::collections::HashSet<u32> = index.conns.iter().map(|c| c.id).collect();
    let corrupt = |e: rosbag::Error| format(file, format!("is corrupt: {e}"));
    for record in bag.chunk_records() {
        let ChunkRecord::Chunk(chunk) = record.map_err(corrupt)? else { continue };
        for record in chunk.messages() {
            match record.map_err(corrupt)? {
                MessageRecord::MessageData(m) => {
                    if let Some(d) = decoders.get(&m.conn_id) {
                        collector.message(d, m.time as i64, m.data)?;
                    }
                }
                // Connections are repeated inside the chunks; one the index lacks is still usable.
                MessageRecord::Connection(c) => {
                    if known.insert(c.id) {
                        if let Some(d) = decoder(&mut collector, &Conn::of(&c))? {
                            decoders.insert(c.id, d);
                        }
                    }
                }
            }
        }
    }
    Ok(collector.finish())
}
