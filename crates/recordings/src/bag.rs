//! Named numeric fields of topics, read out of ROS 1 bags (`.bag`) and ROS 2 MCAP bags (`.mcap`) as time series.
//!
//! Any message type is decoded from the definition the file itself carries, so a lab's custom messages
//! (`rad_msgs/BellowsArmState`) work without generated code. A field is named by a path: dots into nested messages,
//! `[i]` into arrays, e.g. `position[1]`, `pose.position.x` or `arms[0].joints[2].angle`; it must end at a number
//! (bool, integers, floats, or a time or duration, read as seconds).
//!
//! [`read_fields`] reads every requested field in one pass over the file. Before it decodes a message it checks each
//! request against the file's topics and types, so a misspelt name fails at once, with the names the file has.
//! Each topic's definition is compiled once into a plan that walks only as far into a message as the wanted fields
//! lie (`plan`), for both wire formats: ROS 1 serialization and CDR.

mod bounded;
mod collect;
mod mcap_bag;
mod msgdef;
mod plan;
mod ros1_bag;

use std::fmt;
use std::path::{Path, PathBuf};

/// Where a signal's time stamps come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Stamp {
    /// When the recorder received the message: a ROS 1 bag's record time, an MCAP message's `log_time`.
    #[default]
    Receive,
    /// The message's own `header.stamp`, set by its publisher (e.g. when a sensor sampled).
    Header,
}

impl fmt::Display for Stamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Stamp::Receive => "receive",
            Stamp::Header => "header",
        })
    }
}

/// One field to read: a topic, a path into its messages, and which stamps to time it by.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldRequest {
    /// The topic as recorded, e.g. `/joint_states`.
    pub topic: String,
    /// A path such as `data[3]`, `pose.position.x` or `arms[0].joints[2].angle`.
    pub field: String,
    /// Which stamps become the series' times.
    pub stamp: Stamp,
}

impl FieldRequest {
    /// A request timed by receive stamps.
    pub fn new(topic: &str, field: &str) -> FieldRequest {
        FieldRequest { topic: topic.to_string(), field: field.to_string(), stamp: Stamp::Receive }
    }

    /// The same request timed by `stamp`.
    pub fn with_stamp(mut self, stamp: Stamp) -> FieldRequest {
        self.stamp = stamp;
        self
    }
}

/// One requested field over time: seconds (as recorded, e.g. Unix time) and values, in file order per topic.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Stamps in seconds, strictly increasing.
    pub t: Vec<f64>,
    /// The field's value at each stamp, as f64 (times and durations in seconds, bools as 0 or 1).
    pub v: Vec<f64>,
    /// Messages dropped because their stamp repeated the previous one (the first of them is kept).
    pub repeated: usize,
}

/// A topic of a file, with its type and how many messages it has.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    /// The topic as recorded.
    pub topic: String,
    /// The message type as the file names it (`pkg/Type` in ROS 1 bags, `pkg/msg/Type` in ROS 2 ones); empty for an
    /// MCAP channel without a schema.
    pub type_name: String,
    /// Messages on the topic, all connections or channels together.
    pub messages: u64,
}

/// Why a bag could not be read. Every message names the file (`file`), and where it applies the topic (`topic`), the
/// field (`field`, as requested) and the time (`time`, seconds). Times of messages that could not be decoded are
/// receive times; the others are the stamps the request asked for.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file could not be opened or read; `source` says why.
    #[error("cannot read {}", .file.display())]
    Io {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Not a bag, truncated, or a variant this reader does not support; `reason` says which.
    #[error("{}: {reason}", .file.display())]
    Format { file: PathBuf, reason: String },
    /// A record or chunk that does not read as the format says: `offset` is the byte of the file where it starts
    /// (for a record inside a compressed chunk, the chunk's byte), `expected` what should have been there.
    #[error("{}: corrupt at byte {offset}: expected {expected}", .file.display())]
    Corrupt { file: PathBuf, offset: u64, expected: String },
    /// A requested topic the file does not have; `available` lists the file's topics as `topic (type)`.
    #[error("{}: no topic `{topic}`; {}", .file.display(), topic_list(.available))]
    NoTopic { file: PathBuf, topic: String, available: Vec<String> },
    /// A requested field the type does not have; `available` lists the type's numeric field paths, arrays written
    /// `name[i]`. A header-stamped request whose type has no time `header.stamp` fails so too.
    #[error(
        "{}: topic `{topic}` ({type_name}) has no numeric field `{field}`; its numeric fields are {}",
        .file.display(), list(.available)
    )]
    NoField { file: PathBuf, topic: String, type_name: String, field: String, available: Vec<String> },
    /// A requested field that is not a number; `found` says what it is, e.g. `a string`.
    #[error("{}: field `{field}` of topic `{topic}` is not a number but {found}", .file.display())]
    NotNumeric { file: PathBuf, topic: String, field: String, found: String },
    /// An array index past the end of the array in a message: `field` is the requested path, `index` the index in it
    /// that is out of range, `len` the array's length there.
    #[error(
        "{}: topic `{topic}`, message received at {time} s: `{field}` is out of range: index {index}, but the array \
         has {len} elements",
        .file.display()
    )]
    IndexOutOfRange { file: PathBuf, topic: String, field: String, time: f64, index: usize, len: usize },
    /// A requested topic whose type the file does not define (an MCAP channel without schema, or an empty one).
    #[error("{}: topic `{topic}` ({}) has no message definition in the file", .file.display(), type_or_unknown(.type_name))]
    NoDefinition { file: PathBuf, topic: String, type_name: String },
    /// A requested topic whose definition does not parse, or whose encoding this reader does not decode.
    #[error("{}: topic `{topic}` ({}) cannot be decoded: {reason}", .file.display(), type_or_unknown(.type_name))]
    BadDefinition { file: PathBuf, topic: String, type_name: String, reason: String },
    /// A message that does not match its definition, e.g. shorter than the definition says.
    #[error("{}: topic `{topic}`, message received at {time} s: {reason}", .file.display())]
    Decode { file: PathBuf, topic: String, time: f64, reason: String },
    /// A topic's `stamp` stamps went backwards: `time` < `previous`. (Equal stamps are dropped and counted in
    /// [`Series::repeated`].)
    #[error("{}: topic `{topic}`: {stamp} stamp {time} s comes before the previous one, {previous} s", .file.display())]
    Backwards { file: PathBuf, topic: String, stamp: Stamp, time: f64, previous: f64 },
    /// A NaN or infinite `value`.
    #[error("{}: topic `{topic}`: field `{field}` is {value} at {time} s", .file.display())]
    NotFinite { file: PathBuf, topic: String, field: String, time: f64, value: f64 },
}

fn list(items: &[String]) -> String {
    if items.is_empty() {
        "none".into()
    } else {
        items.join(", ")
    }
}

fn topic_list(items: &[String]) -> String {
    if items.is_empty() {
        "the file has no topics".into()
    } else {
        format!("the file has {}", items.join(", "))
    }
}

fn type_or_unknown(name: &str) -> &str {
    if name.is_empty() {
        "type unknown"
    } else {
        name
    }
}

/// Reads every requested field in one pass over the file; the format comes from the extension (`.bag` → ROS 1,
/// `.mcap` → MCAP). A rosbag2 directory holding one `.mcap` file is read as that file. `Series` come back in the
/// order of `requests`.
pub fn read_fields(path: &Path, requests: &[FieldRequest]) -> Result<Vec<Series>, BagError> {
    match Container::of(path)? {
        Container::Ros1(file) => ros1_bag::read_fields(&file, requests),
        Container::Mcap(file) => mcap_bag::read_fields(&file, requests),
    }
}

/// Topics with their types and message counts, sorted by topic.
pub fn topics(path: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let mut topics = match Container::of(path)? {
        Container::Ros1(file) => ros1_bag::topics(&file)?,
        Container::Mcap(file) => mcap_bag::topics(&file)?,
    };
    topics.sort_by(|a, b| (&a.topic, &a.type_name).cmp(&(&b.topic, &b.type_name)));
    Ok(topics)
}

enum Container {
    Ros1(PathBuf),
    Mcap(PathBuf),
}

impl Container {
    fn of(path: &Path) -> Result<Container, BagError> {
        let format = |reason: String| BagError::Format { file: path.to_path_buf(), reason };
        if path.is_dir() {
            // rosbag2 writes a directory: metadata.yaml and the storage file.
            let entries = std::fs::read_dir(path).map_err(|source| BagError::Io { file: path.into(), source })?;
            let mut mcaps: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
                .collect();
            return match mcaps.len() {
                1 => Ok(Container::Mcap(mcaps.remove(0))),
                0 => Err(format("is a directory without an .mcap file".into())),
                n => Err(format(format!("is a directory with {n} .mcap files; read each of them"))),
            };
        }
        match path.extension().and_then(|e| e.to_str()) {
            Some("bag") => Ok(Container::Ros1(path.to_path_buf())),
            Some("mcap") => Ok(Container::Mcap(path.to_path_buf())),
            _ => Err(format("is neither a ROS 1 bag (.bag) nor an MCAP bag (.mcap)".into())),
        }
    }
}

/// `topic (type)` for the lists in errors, each pair once.
pub(crate) fn describe_topics<'t>(pairs: impl Iterator<Item = (&'t str, &'t str)>) -> Vec<String> {
    let mut out: Vec<String> = pairs.map(|(topic, ty)| format!("{topic} ({})", type_or_unknown(ty))).collect();
    out.sort();
    out.dedup();
    out
}
