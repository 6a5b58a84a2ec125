//! Turning decoded messages into series: the requests grouped by topic, each connection's definition compiled into
//! a plan once, and the checks on every value kept (stamps never going backwards, repeats dropped, values finite).
//! Both containers feed it the same way: a decoder per connection first, then every message in file order.

use std::collections::HashMap;
use std::path::Path;

use super::msgdef::{self, Dialect, Schema};
use super::plan::{self, PathError, Plan, Sink, Wanted, Wire};
use super::{BagError, FieldRequest, Series, Stamp};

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
pub(super) struct Decoder {
    group: usize,
    plan: Plan,
}

/// The source of one connection's message definition.
pub(super) struct Definition<'a> {
    pub topic: &'a str,
    pub type_name: &'a str,
    pub text: &'a str,
    pub dialect: Dialect,
    pub wire: Wire,
}

/// What both containers share: the requests grouped by topic, the definitions compiled once, and the series that
/// decoded messages feed.
pub(super) struct Collector<'a> {
    file: &'a Path,
    groups: Vec<Group>,
    series: Vec<Series>,
    schemas: HashMap<(String, String, Dialect), Schema>,
}

impl<'a> Collector<'a> {
    pub(super) fn new(file: &'a Path, requests: &[FieldRequest]) -> Collector<'a> {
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
    pub(super) fn wants(&self, topic: &str) -> bool {
        self.groups.iter().any(|g| g.topic == topic)
    }

    /// Nothing was requested.
    pub(super) fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    /// The error for a connection of a requested topic that cannot be decoded at all.
    pub(super) fn refuse(&self, topic: &str, type_name: &str, reason: Refused) -> BagError {
        let (file, topic, type_name) = (self.file.to_path_buf(), topic.to_string(), type_name.to_string());
        match reason {
            Refused::NoDefinition => BagError::NoDefinition { file, topic, type_name },
            Refused::Unsupported(reason) => BagError::BadDefinition { file, topic, type_name, reason },
        }
    }

    /// The decoder for a connection of a requested topic (`None` when no request wants it), after checking that its
    /// definition parses and serves every requested field.
    pub(super) fn decoder(&mut self, def: &Definition<'_>) -> Result<Option<Decoder>, BagError> {
        let Some(g) = self.groups.iter().position(|g| g.topic == def.topic) else {
            return Ok(None);
        };
        let key = (def.type_name.to_string(), def.text.to_string(), def.dialect);
        if !self.schemas.contains_key(&key) {
            let schema =
                msgdef::parse(def.type_name, def.text, def.dialect).map_err(|reason| BagError::BadDefinition {
                    file: self.file.to_path_buf(),
                    topic: def.topic.to_string(),
                    type_name: def.type_name.to_string(),
                    reason,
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
                PathError::TooLarge => BagError::BadDefinition {
                    file,
                    topic,
                    type_name: def.type_name.to_string(),
                    reason: format!(
                        "the definition expands to more than {} fields to decode (types reused many times over at \
                         every level)",
                        plan::MAX_STEPS
                    ),
                },
            }
        })?;
        group.matched = true;
        Ok(Some(Decoder { group: g, plan }))
    }

    /// Fails on the first requested topic that no connection carries.
    pub(super) fn check_topics(&self, available: &[String]) -> Result<(), BagError> {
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
    pub(super) fn message(&mut self, decoder: &Decoder, receive_ns: i64, data: &[u8]) -> Result<(), BagError> {
        let group = &mut self.groups[decoder.group];
        if let Err(fault) = decoder.plan.decode(data, &mut group.sink) {
            let (file, topic, time) = (self.file.to_path_buf(), group.topic.clone(), plan::seconds(receive_ns));
            return Err(match fault {
                plan::Fault::Index { value, index, len } => {
                    BagError::IndexOutOfRange { file, topic, field: group.values[value].clone(), time, index, len }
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
            let seconds = plan::seconds(t);
            if series.t.last().is_some_and(|&last| seconds <= last) {
                // Distinct nanoseconds that one f64 second cannot tell apart (about 0.2 µs at today's epoch):
                // the series' times must increase strictly, or resampling would divide by a zero step.
                out.previous = Some(t);
                series.repeated += 1;
                continue;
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
            series.t.push(seconds);
            series.v.push(v);
        }
        Ok(())
    }

    pub(super) fn finish(self) -> Vec<Series> {
        self.series
    }
}

/// Why a requested topic's connection cannot be decoded before its definition is even parsed.
pub(super) enum Refused {
    NoDefinition,
    Unsupported(String),
}
