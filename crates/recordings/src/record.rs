//! Recording a session as a ROS 2 bag: one MCAP file of CDR messages (`std_msgs/msg/Float64MultiArray`,
//! `sensor_msgs/msg/JointState`) that Foxglove, the `rosbags` package and this crate's own [`crate::bag`] reader
//! open as it is (the tests check the last two). Moldy records every live control session and every data-collection run
//! with it: states, commands and references, each on its own topic.
//!
//! The file follows the MCAP ROS 2 profile (header profile `ros2`, message encoding `cdr`, schema encoding
//! `ros2msg` with the full concatenated definition), in zstd-compressed chunks with the summary and indexes a
//! seeking reader needs. No rosbag2 directory or `metadata.yaml` is written: those readers open a bare `.mcap`
//! (rosbags asks only for the `ros2` profile), and a single file is what one atomic rename can publish.
//!
//! Until [`SessionWriter::finish`] the file is `<path>.partial`; finishing syncs it and renames it to `<path>`, so a
//! file under the real name is always complete. A writer dropped without `finish` (an error, a panic) still closes
//! its `.partial` into a readable MCAP but leaves it under that name; after a crash the `.partial` holds every chunk
//! written before it (`mcap recover` salvages them).

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use moldy_links::{cdr, Arrays, MsgType};

/// Why a session could not be recorded. Every variant names the file being written (the real name, not the
/// `.partial`).
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Creating, writing, syncing or renaming the file failed at the file system.
    #[error("cannot record {}: {what}: {source}", .path.display())]
    Io {
        path: PathBuf,
        /// The step that failed, e.g. `creating its .partial file`.
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer refused a record (on an I/O failure underneath, its source says so).
    #[error("cannot record {}: {what}: {source}", .path.display())]
    Mcap {
        path: PathBuf,
        what: String,
        #[source]
        source: mcap::McapError,
    },
    /// The path does not end in `.mcap`, the extension every reader of ROS 2 bags picks the format by.
    #[error("cannot record {}: a session is recorded as an MCAP file, so its name must end in `.mcap`", .path.display())]
    NotMcap { path: PathBuf },
    /// A topic added a second time with another message type.
    #[error("cannot record {}: topic `{topic}` is already recorded as {existing}, not {requested}", .path.display())]
    TopicType { path: PathBuf, topic: String, existing: &'static str, requested: &'static str },
    /// A [`TopicId`] that another writer handed out.
    #[error("cannot record {}: topic id {id} belongs to another session writer", .path.display())]
    ForeignTopic { path: PathBuf, id: u16 },
}

/// A topic of one [`SessionWriter`], as [`SessionWriter::add_topic`] returned it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TopicId {
    /// Which writer handed it out: an id from another writer is refused rather than misfiled.
    writer: u64,
    index: u16,
}

/// What a finished session holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// The finished file.
    pub path: PathBuf,
    /// Every topic in the order added, with its message count (zero for a topic that never got a message).
    pub topics: Vec<TopicSummary>,
    /// The earliest and latest log time, ns, or `None` for a session without messages.
    pub log_time_ns: Option<(u64, u64)>,
}

impl Summary {
    /// Messages on all topics together.
    pub fn messages(&self) -> u64 {
        self.topics.iter().map(|t| t.messages).sum()
    }
}

/// One topic of a finished session.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicSummary {
    pub topic: String,
    pub msg: MsgType,
    pub messages: u64,
}

struct Topic {
    name: String,
    msg: MsgType,
    channel: u16,
    messages: u64,
}

/// Writes one session's messages into an MCAP file; see the module documentation for the format and the
/// `.partial` file.
pub struct SessionWriter {
    path: PathBuf,
    partial: PathBuf,
    id: u64,
    mcap: mcap::Writer<BufWriter<File>>,
    topics: Vec<Topic>,
    log_time_ns: Option<(u64, u64)>,
}

/// Tells writers apart for [`TopicId`].
static WRITERS: AtomicU64 = AtomicU64::new(0);

impl SessionWriter {
    /// Starts a session to be published as `path` (which must end in `.mcap`) by [`Self::finish`]; meanwhile it is
    /// written to `<path>.partial`, which is replaced if a previous run left one. A file already at `path` is
    /// replaced only when the new session finishes.
    pub fn create(path: &Path) -> Result<Self, RecordError> {
        if path.extension().is_none_or(|e| e != "mcap") {
            return Err(RecordError::NotMcap { path: path.to_path_buf() });
        }
        let mut partial = path.as_os_str().to_owned();
        partial.push(".partial");
        let partial = PathBuf::from(partial);
        let file = File::create(&partial).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            what: "creating its .partial file",
            source,
        })?;
        // rosbags refuses an MCAP file whose header names another profile than `ros2`.
        let options =
            mcap::WriteOptions::new().profile("ros2").library(concat!("moldy-recordings ", env!("CARGO_PKG_VERSION")));
        let mcap = options.create(BufWriter::new(file)).map_err(|source| RecordError::Mcap {
            path: path.to_path_buf(),
            what: "writing the file header".into(),
            source,
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            partial,
            id: WRITERS.fetch_add(1, Ordering::Relaxed),
            mcap,
            topics: Vec::new(),
            log_time_ns: None,
        })
    }

    /// Adds a topic (a ROS name such as `/moldy/state`) whose messages are of type `msg`. Adding it again with
    /// the same type returns the same id; with another type it is an error, since one topic has one type in ROS.
    pub fn add_topic(&mut self, topic: &str, msg: MsgType) -> Result<TopicId, RecordError> {
        if let Some(index) = self.topics.iter().position(|t| t.name == topic) {
            let existing = self.topics[index].msg;
            if existing != msg {
                return Err(RecordError::TopicType {
                    path: self.path.clone(),
                    topic: topic.to_string(),
                    existing: existing.ros2_name(),
                    requested: msg.ros2_name(),
                });
            }
            return Ok(self.topic_id(index));
        }
        let mcap_error = |what: String| {
            let path = self.path.clone();
            move |source| RecordError::Mcap { path, what, source }
        };
        // The mcap writer hands back the existing id for a schema it already has.
        let schema = self
            .mcap
            .add_schema(msg.ros2_name(), "ros2msg", cdr::definition(msg).as_bytes())
            .map_err(mcap_error(format!("adding the schema of {}", msg.ros2_name())))?;
        let channel = self
            .mcap
            .add_channel(schema, topic, "cdr", &Default::default())
            .map_err(mcap_error(format!("adding topic `{topic}`")))?;
        self.topics.push(Topic { name: topic.to_string(), msg, channel, messages: 0 });
        Ok(self.topic_id(self.topics.len() - 1))
    }

    fn topic_id(&self, index: usize) -> TopicId {
        // The mcap writer numbers channels with a u16, so a writer never has more topics than that.
        TopicId { writer: self.id, index: index as u16 }
    }

    /// Writes one message on `topic`: `message`'s arrays as the topic's type (see [`cdr::encode`] for which arrays
    /// that is), logged at `log_time_ns` (when it was recorded) and published at `publish_time_ns` (when its sender
    /// sent it), both ns since the Unix epoch. Times need not increase: readers sort by the index.
    pub fn write(
        &mut self,
        topic: TopicId,
        log_time_ns: u64,
        publish_time_ns: u64,
        message: &Arrays,
    ) -> Result<(), RecordError> {
        let t = match self.topics.get_mut(usize::from(topic.index)) {
            Some(t) if topic.writer == self.id => t,
            _ => return Err(RecordError::ForeignTopic { path: self.path.clone(), id: topic.index }),
        };
        let header = mcap::records::MessageHeader {
            channel_id: t.channel,
            // The per-topic count, as rosbag2 numbers messages; MCAP's field is 32 bits and may wrap.
            sequence: t.messages as u32,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.mcap.write_to_known_channel(&header, &cdr::encode(t.msg, message)).map_err(|source| {
            RecordError::Mcap { path: self.path.clone(), what: format!("writing a message on `{}`", t.name), source }
        })?;
        t.messages += 1;
        self.log_time_ns = Some(match self.log_time_ns {
            None => (log_time_ns, log_time_ns),
            Some((first, last)) => (first.min(log_time_ns), last.max(log_time_ns)),
        });
        Ok(())
    }

    /// Closes the file (the last chunk, the summary and indexes, the footer), syncs it to disk and renames it from
    /// `<path>.partial` to `<path>`.
    pub fn finish(mut self) -> Result<Summary, RecordError> {
        let path = self.path.clone();
        let io = |what: &'static str| {
            let path = path.clone();
            move |source| RecordError::Io { path, what, source }
        };
        self.mcap.finish().map_err(|source| RecordError::Mcap {
            path: path.clone(),
            what: "writing the summary section".into(),
            source,
        })?;
        let file = self.mcap.into_inner().into_inner().map_err(|e| e.into_error()).map_err(io("flushing it"))?;
        // Synced before the rename: otherwise a power cut could leave the real name on a file still unwritten.
        file.sync_all().map_err(io("syncing it to disk"))?;
        drop(file);
        std::fs::rename(&self.partial, &path).map_err(io("renaming its .partial file to it"))?;
        // The rename itself lives in the directory, which needs its own sync to survive a power cut.
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            File::open(dir).and_then(|d| d.sync_all()).map_err(io("syncing its directory"))?;
        }
        Ok(Summary {
            path: path.clone(),
            topics: self
                .topics
                .into_iter()
                .map(|t| TopicSummary { topic: t.name, msg: t.msg, messages: t.messages })
                .collect(),
            log_time_ns: self.log_time_ns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bag::{read_fields, topics, FieldRequest, Stamp, TopicInfo};

    /// The session the tests record, every value a function of the message index k.
    const T0: u64 = 1_700_000_000_000_000_000;
    const N_STATE: u64 = 12_000;
    const N_JOINTS: u64 = 3_000;

    fn t_state(k: u64) -> u64 {
        T0 + k * 1_000_000
    }
    fn t_command(k: u64) -> u64 {
        t_state(k) + 250_000
    }
    fn t_joints(k: u64) -> u64 {
        T0 + k * 4_000_000 + 7
    }
    /// A 1/64 s grid, exact in f64 at today's Unix time, so that the stamp survives `Arrays`' seconds.
    fn stamp_joints(k: u64) -> u64 {
        T0 + k * 15_625_000
    }
    fn state(k: u64) -> Vec<f64> {
        (0..6).map(|j| k as f64 * 0.001 + j as f64 - 2.5).collect()
    }
    fn command(k: u64) -> Vec<f64> {
        vec![(k as f64 * 0.01).sin(), -(k as f64)]
    }
    fn joint_names() -> Vec<String> {
        vec!["shoulder".into(), "elbow_pitch".into(), "wrist".into()]
    }
    fn joints(k: u64) -> Arrays {
        Arrays {
            stamp: Some(seconds(stamp_joints(k))),
            names: joint_names(),
            position: vec![k as f64, 0.5, -0.5],
            velocity: vec![],
            effort: vec![1.0, 2.0, k as f64 * -0.125],
            ..Default::default()
        }
    }

    /// Seconds as the bag reader computes them from nanoseconds.
    fn seconds(ns: u64) -> f64 {
        (ns / 1_000_000_000) as f64 + (ns % 1_000_000_000) as f64 * 1e-9
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("moldy-record-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("a scratch directory");
        dir
    }

    /// Records the test session at `path`, interleaving topics as a control loop would; the references topic gets
    /// no message.
    fn record(path: &Path) -> Summary {
        let mut w = SessionWriter::create(path).expect("create");
        let s = w.add_topic("/moldy/state", MsgType::Float64MultiArray).expect("state");
        let c = w.add_topic("/moldy/command", MsgType::Float64MultiArray).expect("command");
        let j = w.add_topic("/joint_states", MsgType::JointState).expect("joints");
        w.add_topic("/moldy/reference", MsgType::Float64MultiArray).expect("reference");
        assert_eq!(w.add_topic("/moldy/state", MsgType::Float64MultiArray).expect("again"), s);
        for k in 0..N_STATE {
            let data = |values| Arrays { data: values, ..Default::default() };
            w.write(s, t_state(k), t_state(k) - 100, &data(state(k))).expect("write state");
            w.write(c, t_command(k), t_command(k) - 50, &data(command(k))).expect("write command");
            if k % 4 == 0 {
                w.write(j, t_joints(k / 4), stamp_joints(k / 4), &joints(k / 4)).expect("write joints");
            }
        }
        assert!(path.with_extension("mcap.partial").exists() && !path.exists(), "only the .partial until finish");
        w.finish().expect("finish")
    }

    #[test]
    fn the_bag_reader_reads_back_values_and_times() {
        let dir = scratch("readback");
        let path = dir.join("session.mcap");
        let summary = record(&path);
        assert!(path.exists() && !path.with_extension("mcap.partial").exists());
        let counts: Vec<(&str, MsgType, u64)> =
            summary.topics.iter().map(|t| (t.topic.as_str(), t.msg, t.messages)).collect();
        assert_eq!(
            counts,
            [
                ("/moldy/state", MsgType::Float64MultiArray, N_STATE),
                ("/moldy/command", MsgType::Float64MultiArray, N_STATE),
                ("/joint_states", MsgType::JointState, N_JOINTS),
                ("/moldy/reference", MsgType::Float64MultiArray, 0),
            ]
        );
        assert_eq!(summary.messages(), 2 * N_STATE + N_JOINTS);
        assert_eq!(summary.log_time_ns, Some((t_state(0), t_command(N_STATE - 1))));
        assert_eq!(summary.path, path);

        let info = |topic: &str, ty: &str, messages| TopicInfo { topic: topic.into(), type_name: ty.into(), messages };
        assert_eq!(
            topics(&path).expect("topics"),
            [
                info("/joint_states", "sensor_msgs/msg/JointState", N_JOINTS),
                info("/moldy/command", "std_msgs/msg/Float64MultiArray", N_STATE),
                info("/moldy/reference", "std_msgs/msg/Float64MultiArray", 0),
                info("/moldy/state", "std_msgs/msg/Float64MultiArray", N_STATE),
            ]
        );

        let requests = [
            FieldRequest::new("/moldy/state", "data[0]"),
            FieldRequest::new("/moldy/state", "data[5]"),
            FieldRequest::new("/moldy/command", "data[0]"),
            FieldRequest::new("/joint_states", "position[0]"),
            FieldRequest::new("/joint_states", "effort[2]").with_stamp(Stamp::Header),
        ];
        let series = read_fields(&path, &requests).expect("read");
        let ks = |n: u64| 0..n;
        assert_eq!(series[0].t, ks(N_STATE).map(|k| seconds(t_state(k))).collect::<Vec<_>>());
        assert_eq!(series[0].v, ks(N_STATE).map(|k| state(k)[0]).collect::<Vec<_>>());
        assert_eq!(series[1].v, ks(N_STATE).map(|k| state(k)[5]).collect::<Vec<_>>());
        assert_eq!(series[2].t, ks(N_STATE).map(|k| seconds(t_command(k))).collect::<Vec<_>>());
        assert_eq!(series[2].v, ks(N_STATE).map(|k| command(k)[0]).collect::<Vec<_>>());
        assert_eq!(series[3].t, ks(N_JOINTS).map(|k| seconds(t_joints(k))).collect::<Vec<_>>());
        assert_eq!(series[3].v, ks(N_JOINTS).map(|k| k as f64).collect::<Vec<_>>());
        assert_eq!(series[4].t, ks(N_JOINTS).map(|k| seconds(stamp_joints(k))).collect::<Vec<_>>());
        assert_eq!(series[4].v, ks(N_JOINTS).map(|k| k as f64 * -0.125).collect::<Vec<_>>());

        // What the bag reader does not show, straight from the MCAP records: profile, compression, chunking,
        // publish times, sequence numbers, the exact payloads.
        let bytes = std::fs::read(&path).expect("read the file");
        let mcap_summary = mcap::Summary::read(&bytes).expect("summary").expect("a summary section");
        assert!(mcap_summary.chunk_indexes.len() > 1, "a session this long spans chunks");
        assert!(mcap_summary.chunk_indexes.iter().all(|c| c.compression == "zstd"));
        let mut seen = [0u64; 3];
        for m in mcap::MessageStream::new(&bytes).expect("stream") {
            let m = m.expect("a message");
            assert_eq!(m.channel.message_encoding, "cdr");
            let schema = m.channel.schema.as_ref().expect("a schema");
            assert_eq!(schema.encoding, "ros2msg");
            let msg = MsgType::parse(&schema.name).expect("a link type");
            assert_eq!(&schema.data[..], cdr::definition(msg).as_bytes());
            let (i, want_publish, want) = match m.channel.topic.as_str() {
                "/moldy/state" => (0, t_state(seen[0]) - 100, Arrays { data: state(seen[0]), ..Default::default() }),
                "/moldy/command" => {
                    (1, t_command(seen[1]) - 50, Arrays { data: command(seen[1]), ..Default::default() })
                }
                "/joint_states" => (2, stamp_joints(seen[2]), joints(seen[2])),
                other => panic!("a message on {other}"),
            };
            assert_eq!(m.sequence as u64, seen[i]);
            assert_eq!(m.publish_time, want_publish);
            assert_eq!(cdr::decode(msg, &m.data).expect("decodes"), want);
            seen[i] += 1;
        }
        assert_eq!(seen, [N_STATE, N_STATE, N_JOINTS]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The Python interpreter with `rosbags`, or why there is none: `$MOLDY_VENV`, else the repository's `.venv`.
    fn rosbags_python() -> Result<PathBuf, String> {
        let venv = std::env::var_os("MOLDY_VENV")
            .map(PathBuf::from)
            .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv"));
        let python = venv.join("bin/python");
        let probe = std::process::Command::new(&python).args(["-c", "import rosbags.highlevel"]).output();
        match probe {
            Err(e) => Err(format!("cannot run {}: {e} (scripts/setup-libtorch.sh creates the venv)", python.display())),
            Ok(out) if !out.status.success() => Err(format!(
                "{} has no rosbags (pip install rosbags): {}",
                python.display(),
                String::from_utf8_lossy(&out.stderr).trim()
            )),
            Ok(_) => Ok(python),
        }
    }

    /// A third-party check that cannot run fails under CI and says so loudly elsewhere.
    fn skipped(test: &str, reason: &str) {
        assert!(std::env::var_os("CI").is_none(), "SKIPPED {test}: {reason} (CI is set: the check must run)");
        moldy_kernels::isa::testing::skipped(test, reason);
    }

    /// Reads a bare `.mcap` with rosbags' AnyReader (it needs no rosbag2 directory or metadata.yaml, only the
    /// `ros2` profile) and prints topics, counts and every message as JSON.
    const ROSBAGS_READ: &str = r#"
import json, sys
from pathlib import Path
from rosbags.highlevel import AnyReader

out = {'topics': {}, 'messages': {}}
with AnyReader([Path(sys.argv[1])]) as reader:
    for c in reader.connections:
        out['topics'][c.topic] = {'type': c.msgtype, 'count': c.msgcount, 'encoding': c.ext.serialization_format}
    for c, t, raw in reader.messages():
        m = reader.deserialize(raw, c.msgtype)
        if c.msgtype == 'sensor_msgs/msg/JointState':
            row = [t, m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, list(m.name),
                   m.position.tolist(), m.velocity.tolist(), m.effort.tolist()]
        else:
            row = [t, [[d.label, d.size, d.stride] for d in m.layout.dim], m.layout.data_offset, m.data.tolist()]
        out['messages'].setdefault(c.topic, []).append(row)
json.dump(out, sys.stdout)
"#;

    #[test]
    fn rosbags_reads_the_session_as_written() {
        const TEST: &str = "record::tests::rosbags_reads_the_session_as_written";
        let python = match rosbags_python() {
            Ok(p) => p,
            Err(reason) => return skipped(TEST, &reason),
        };
        let dir = scratch("rosbags");
        let path = dir.join("session.mcap");
        record(&path);
        let out = std::process::Command::new(&python).args(["-c", ROSBAGS_READ]).arg(&path).output().expect("runs");
        assert!(out.status.success(), "rosbags failed: {}", String::from_utf8_lossy(&out.stderr));
        let got: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");

        let topic = |ty: &str, n: u64| serde_json::json!({"type": ty, "count": n, "encoding": "cdr"});
        assert_eq!(
            got["topics"],
            serde_json::json!({
                "/moldy/state": topic("std_msgs/msg/Float64MultiArray", N_STATE),
                "/moldy/command": topic("std_msgs/msg/Float64MultiArray", N_STATE),
                "/moldy/reference": topic("std_msgs/msg/Float64MultiArray", 0),
                "/joint_states": topic("sensor_msgs/msg/JointState", N_JOINTS),
            })
        );
        let rows = |t: &str| got["messages"][t].as_array().unwrap_or_else(|| panic!("no messages on {t}")).clone();
        let array_rows = |t: fn(u64) -> u64, v: fn(u64) -> Vec<f64>, n| {
            (0..n).map(|k| serde_json::json!([t(k), [], 0, v(k)])).collect::<Vec<_>>()
        };
        assert_eq!(rows("/moldy/state"), array_rows(t_state, state, N_STATE));
        assert_eq!(rows("/moldy/command"), array_rows(t_command, command, N_STATE));
        let joint_rows: Vec<serde_json::Value> = (0..N_JOINTS)
            .map(|k| {
                let (stamp, j) = (stamp_joints(k), joints(k));
                serde_json::json!([
                    t_joints(k),
                    stamp / 1_000_000_000,
                    stamp % 1_000_000_000,
                    "",
                    joint_names(),
                    j.position,
                    j.velocity,
                    j.effort
                ])
            })
            .collect();
        assert_eq!(rows("/joint_states"), joint_rows);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_dropped_writer_leaves_only_its_partial_file_complete() {
        let dir = scratch("dropped");
        let path = dir.join("crashed.mcap");
        let partial = dir.join("crashed.mcap.partial");
        {
            let mut w = SessionWriter::create(&path).expect("create");
            let s = w.add_topic("/moldy/state", MsgType::Float64MultiArray).expect("topic");
            for k in 0..10 {
                w.write(s, t_state(k), t_state(k), &Arrays { data: state(k), ..Default::default() }).expect("write");
            }
            // Dropped here without finish, as an error or a panic would.
        }
        assert!(!path.exists(), "nothing under the real name");
        // The mcap writer closes the file on drop, so the .partial is readable under an .mcap name.
        let salvaged = dir.join("salvaged.mcap");
        std::fs::rename(&partial, &salvaged).expect("rename");
        let series = read_fields(&salvaged, &[FieldRequest::new("/moldy/state", "data[1]")]).expect("readable");
        assert_eq!(series[0].v, (0..10).map(|k| state(k)[1]).collect::<Vec<_>>());

        // A later session at the same path replaces a stale .partial and then the finished file.
        std::fs::write(&partial, b"stale").expect("stale partial");
        std::fs::write(&path, b"old session").expect("old session");
        let summary = SessionWriter::create(&path).expect("create").finish().expect("finish");
        assert_eq!(summary.messages(), 0);
        assert_eq!(summary.log_time_ns, None);
        assert!(!partial.exists());
        assert_eq!(topics(&path).expect("an empty, valid session"), []);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn errors_name_the_file_and_what_went_wrong() {
        let dir = scratch("errors");
        let path = dir.join("s.mcap");
        match SessionWriter::create(&dir.join("s.bag")) {
            Err(e @ RecordError::NotMcap { .. }) => assert!(e.to_string().contains("s.bag: a session is recorded")),
            other => panic!("{:?}", other.map(|_| ())),
        }
        match SessionWriter::create(&dir.join("missing/s.mcap")) {
            Err(e @ RecordError::Io { .. }) => {
                let text = e.to_string();
                assert!(text.contains("missing/s.mcap: creating its .partial file: "), "{text}");
                assert!(std::error::Error::source(&e).is_some(), "the io error is its source");
            }
            other => panic!("{:?}", other.map(|_| ())),
        }
        let mut a = SessionWriter::create(&path).expect("create");
        let mut b = SessionWriter::create(&dir.join("t.mcap")).expect("create");
        a.add_topic("/x", MsgType::Float64MultiArray).expect("topic");
        let e = a.add_topic("/x", MsgType::JointState).expect_err("another type");
        assert!(
            e.to_string().ends_with(
                "s.mcap: topic `/x` is already recorded as std_msgs/msg/Float64MultiArray, not sensor_msgs/msg/JointState"
            ),
            "{e}"
        );
        let foreign = b.add_topic("/y", MsgType::JointState).expect("topic");
        let e = a.write(foreign, 1, 1, &Arrays::default()).expect_err("foreign id");
        assert!(matches!(e, RecordError::ForeignTopic { .. }), "{e}");
        drop((a, b));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
