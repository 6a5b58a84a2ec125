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

mod mcap_bag;
mod msgdef;
mod plan;
mod ros1_bag;

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use msgdef::{Dialect, Schema};
use plan::{PathError, Plan, Sink, Wanted, Wire};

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
    pub topic: String,
    /// A path such as `data[3]`, `pose.position.x` or `arms[0].joints[2].angle`.
    pub field: String,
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
    pub t: Vec<f64>,
    pub v: Vec<f64>,
    /// Messages dropped because their stamp repeated the previous one (the first of them is kept).
    pub repeated: usize,
}

/// A topic of a file: its message type as the file names it (empty for an MCAP channel without schema) and how many
/// messages it has.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    pub topic: String,
    pub type_name: String,
    pub messages: u64,
}

/// Why a bag could not be read. Every message names the file, and where it applies the topic, the field and the
/// time in seconds. Times of messages that could not be decoded are receive times; the others are the stamps the
/// request asked for.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("cannot read {}: {source}", .file.display())]
    Io {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Not a bag, truncated, corrupt, or a variant this reader does not support.
    #[error("{}: {reason}", .file.display())]
    Format { file: PathBuf, reason: String },
    /// `available` lists the file's topics as `topic (type)`.
    #[error("{}: no topic `{topic}`; {}", .file.display(), topic_list(.available))]
    NoTopic { file: PathBuf, topic: String, available: Vec<String> },
    /// `available` lists the numeric field paths the type has, arrays written `name[i]`.
    #[error(
        "{}: topic `{topic}` ({type_name}) has no numeric field `{field}`; its numeric fields are {}",
        .file.display(), list(.available)
    )]
    NoField { file: PathBuf, topic: String, type_name: String, field: String, available: Vec<String> },
    #[error("{}: field `{field}` of topic `{topic}` is {found}, not a number", .file.display())]
    NotNumeric { file: PathBuf, topic: String, field: String, found: String },
    #[error(
        "{}: topic `{topic}`, message received at {time} s: `{field}` is out of range, the array has {len} elements",
        .file.display()
    )]
    IndexOutOfRange { file: PathBuf, topic: String, field: String, time: f64, len: usize },
    #[error("{}: topic `{topic}` ({}) has no message definition in the file", .file.display(), type_or_unknown(.type_name))]
    NoDefinition { file: PathBuf, topic: String, type_name: String },
    #[error("{}: topic `{topic}`: cannot use the definition of {}: {reason}", .file.display(), type_or_unknown(.type_name))]
    BadDefinition { file: PathBuf, topic: String, type_name: String, reason: String },
    /// A message that does not match its definition, e.g. shorter than the definition says.
    #[error("{}: topic `{topic}`, message received at {time} s: {reason}", .file.display())]
    Decode { file: PathBuf, topic: String, time: f64, reason: String },
    /// A topic's stamps went backwards: `time` < `previous`. (Equal stamps are dropped and counted in
    /// [`Series::repeated`].)
    #[error("{}: topic `{topic}`: {stamp} stamp {time} s comes before the previous one, {previous} s", .file.display())]
    Backwards { file: PathBuf, topic: String, stamp: Stamp, time: f64, previous: f64 },
    /// A NaN or infinite value.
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

/// The requests of one topic: what each of its messages must yield.
struct Group {
    topic: String,
    /// Distinct field paths; `Sink::values[i]` holds `values[i]`.
    values: Vec<String>,
    /// Some request is timed by header stamps.
    header_stamp: bool,
    outputs: Vec<Output>,
    /// At least one connection or channel carries the topic.
    matched: bool,
    sink: Sink,
}

/// One request's series under construction.
struct Output {
    request: usize,
    value: usize,
    stamp: Stamp,
    previous: Option<i64>,
}

/// How to decode one connection's (ROS 1) or channel's (MCAP) messages.
pub(crate) struct Decoder {
    group: usize,
    plan: Plan,
}

/// The source of one connection's message definition.
pub(crate) struct Definition<'a> {
    pub topic: &'a str,
    pub type_name: &'a str,
    pub text: &'a str,
    pub dialect: Dialect,
    pub wire: Wire,
}

/// What both containers share: the requests grouped by topic, the definitions compiled once, and the series that
/// decoded messages feed.
pub(crate) struct Collector<'a> {
    file: &'a Path,
    groups: Vec<Group>,
    series: Vec<Series>,
    schemas: HashMap<(String, String, Dialect), Schema>,
}

impl<'a> Collector<'a> {
    pub(crate) fn new(file: &'a Path, requests: &[FieldRequest]) -> Collector<'a> {
        let mut groups: Vec<Group> = Vec::new();
        for (request, r) in requests.iter().enumerate() {
            let g = match groups.iter().position(|g| g.topic == r.topic) {
                Some(g) => g,
                None => {
                    groups.push(Group {
                        topic: r.topic.clone(),
                        values: Vec::new(),
                        header_stamp: false,
                        outputs: Vec::new(),
                        matched: false,
                        sink: Sink::default(),
                    });
                    groups.len() - 1
                }
            };
            let group = &mut groups[g];
            let value = match group.values.iter().position(|v| *v == r.field) {
                Some(v) => v,
                None => {
                    group.values.push(r.field.clone());
                    group.values.len() - 1
                }
            };
            group.header_stamp |= r.stamp == Stamp::Header;
            group.outputs.push(Output { request, value, stamp: r.stamp, previous: None });
        }
        for group in &mut groups {
            group.sink.values = vec![0.0; group.values.len()];
        }
        Collector { file, groups, series: vec![Series::default(); requests.len()], schemas: HashMap::new() }
    }

    /// Whether any request wants this topic.
    pub(crate) fn wants(&self, topic: &str) -> bool {
        self.groups.iter().any(|g| g.topic == topic)
    }

    /// Nothing was requested.
    pub(crate) fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    /// The error for a connection of a requested topic that cannot be decoded at all.
    pub(crate) fn refuse(&self, topic: &str, type_name: &str, reason: Refused) -> BagError {
        let (file, topic, type_name) = (self.file.to_path_buf(), topic.to_string(), type_name.to_string());
        match reason {
            Refused::NoDefinition => BagError::NoDefinition { file, topic, type_name },
            Refused::Unsupported(reason) => BagError::BadDefinition { file, topic, type_name, reason },
        }
    }

    /// The decoder for a connection of a requested topic (`None` when no request wants it), after checking that its
    /// definition parses and serves every requested field.
    pub(crate) fn decoder(&mut self, def: &Definition<'_>) -> Result<Option<Decoder>, BagError> {
        let Some(g) = self.groups.iter().position(|g| g.topic == def.topic) else {
            return Ok(None);
        };
        let key = (def.type_name.to_string(), def.text.to_string(), def.dialect);
        if !self.schemas.contains_key(&key) {
            let schema = msgdef::parse(def.type_name, def.text, def.dialect).map_err(|reason| {
                BagError::BadDefinition {
                    file: self.file.to_path_buf(),
                    topic: def.topic.to_string(),
                    type_name: def.type_name.to_string(),
                    reason,
                }
            })?;
            self.schemas.insert(key.clone(), schema);
        }
        let schema = &self.schemas[&key];
        let group = &mut self.groups[g];
        let wanted = Wanted { values: &group.values, stamp: group.header_stamp };
        let plan = Plan::compile(schema, def.wire, &wanted).map_err(|refusal| {
            let (file, topic, field) = (self.file.to_path_buf(), def.topic.to_string(), refusal.path);
            match refusal.error {
                PathError::NoField => BagError::NoField {
                    file,
                    topic,
                    type_name: def.type_name.to_string(),
                    field,
                    available: plan::numeric_paths(schema),
                },
                PathError::NotNumeric(found) => BagError::NotNumeric { file, topic, field, found },
            }
        })?;
        group.matched = true;
        Ok(Some(Decoder { group: g, plan }))
    }

    /// Fails on the first requested topic that no connection carries.
    pub(crate) fn check_topics(&self, available: &[String]) -> Result<(), BagError> {
        match self.groups.iter().find(|g| !g.matched) {
            Some(g) => Err(BagError::NoTopic {
                file: self.file.to_path_buf(),
                topic: g.topic.clone(),
                available: available.to_vec(),
            }),
            None => Ok(()),
        }
    }

    /// Decodes one message and appends its values to the series of the requests on its topic.
    pub(crate) fn message(&mut self, decoder: &Decoder, receive_ns: i64, data: &[u8]) -> Result<(), BagError> {
        let group = &mut self.groups[decoder.group];
        if let Err(fault) = decoder.plan.decode(data, &mut group.sink) {
            let (file, topic, time) = (self.file.to_path_buf(), group.topic.clone(), plan::seconds(receive_ns));
            return Err(match fault {
                plan::Fault::Index { value, len } => {
                    BagError::IndexOutOfRange { file, topic, field: group.values[value].clone(), time, len }
                }
                fault => BagError::Decode { file, topic, time, reason: fault.to_string() },
            });
        }
        for out in &mut group.outputs {
            let t = match out.stamp {
                Stamp::Receive => receive_ns,
                Stamp::Header => group.sink.stamp_ns,
            };
            let series = &mut self.series[out.request];
            if let Some(previous) = out.previous {
                if t < previous {
                    return Err(BagError::Backwards {
                        file: self.file.to_path_buf(),
                        topic: group.topic.clone(),
                        stamp: out.stamp,
                        time: plan::seconds(t),
                        previous: plan::seconds(previous),
                    });
                }
                if t == previous {
                    series.repeated += 1;
                    continue;
                }
            }
            let v = group.sink.values[out.value];
            if !v.is_finite() {
                return Err(BagError::NotFinite {
                    file: self.file.to_path_buf(),
                    topic: group.topic.clone(),
                    field: group.values[out.value].clone(),
                    time: plan::seconds(t),
                    value: v,
                });
            }
            out.previous = Some(t);
            series.t.push(plan::seconds(t));
            series.v.push(v);
        }
        Ok(())
    }

    pub(crate) fn finish(self) -> Vec<Series> {
        self.series
    }
}

/// Why a requested topic's connection cannot be decoded before its definition is even parsed.
pub(crate) enum Refused {
    NoDefinition,
    Unsupported(String),
}

/// `topic (type)` for the lists in errors, each pair once.
pub(crate) fn describe_topics<'t>(pairs: impl Iterator<Item = (&'t str, &'t str)>) -> Vec<String> {
    let mut out: Vec<String> = pairs.map(|(topic, ty)| format!("{topic} ({})", type_or_unknown(ty))).collect();
    out.sort();
    out.dedup();
    out
}
