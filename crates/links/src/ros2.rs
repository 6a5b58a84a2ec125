//! ROS 2 without a ROS 2 install: moldy joins the robot's DDS domain itself, through RustDDS (a maintained,
//! pure-Rust DDS/RTPS implementation), and speaks to its nodes as any ROS 2 node would. Nothing runs on the robot
//! but its own ROS 2 graph: no bridge, no router, no rosbridge server.
//!
//! ROS 2 maps a topic `/grub/state` of type `std_msgs/msg/Float64MultiArray` onto the DDS topic `rt/grub/state`
//! with the DDS type `std_msgs::msg::dds_::Float64MultiArray_`, and its payloads are plain CDR; [`crate::cdr`]
//! encodes and decodes those, so RustDDS only carries bytes here. The other end of the link is therefore every
//! DDS that ROS 2 ships (Fast DDS, Cyclone DDS, Connext), on the same `ROS_DOMAIN_ID`.
//!
//! QoS: the state reader is best-effort, which matches both reliable and best-effort (sensor-data) publishers;
//! the command writer is reliable, which matches subscribers of either kind. Both are volatile and keep only the
//! last few samples: a controller wants the newest state, a robot the newest command.
//!
//! "Reaching" the robot means discovering it: [`Ros2Controller::connect`] waits until a participant on the domain
//! publishes the state topic, [`Ros2Robot::connect`] until one subscribes to it, and either is
//! [`LinkError::Unreachable`] when none turns up in time. Waiting for a state blocks on the reader's readiness
//! (mio), never on a sleep.

use std::net::IpAddr;
use std::time::{Duration, Instant};

use rustdds::mio1::{Events, Interest, Poll, Token};
use rustdds::no_key::{DataReader, DataWriter, Decode, DefaultDecoder, DeserializerAdapter, SerializerAdapter};
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{DomainParticipant, DomainParticipantBuilder, QosPolicies, QosPolicyBuilder, ReadCondition};
use rustdds::{RepresentationIdentifier, Topic, TopicKind};

use crate::layout::{Arrays, MsgType, TopicLayout};
use crate::{cdr, unix_now, CommandMsg, ControllerLink, LinkError, RobotLink, StateMsg};

/// Where the robot's ROS 2 graph is and which topics carry its states and commands.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros2Config {
    /// The robot's `ROS_DOMAIN_ID` (0 unless the robot sets one).
    pub domain_id: u16,
    /// The topic moldy reads states from.
    pub state: TopicLayout,
    /// The topic moldy publishes commands on.
    pub command: TopicLayout,
    /// Only the local interfaces with these addresses take part in discovery and multicast (empty: all). On a
    /// robot reached over one network of several, naming it keeps discovery off the others; `127.0.0.1` alone
    /// keeps the link on this host (the emulator and the tests).
    pub interfaces: Vec<IpAddr>,
}

impl Ros2Config {
    /// A configuration on every interface.
    pub fn new(domain_id: u16, state: TopicLayout, command: TopicLayout) -> Self {
        Self { domain_id, state, command, interfaces: Vec::new() }
    }
}

/// The DDS topic name ROS 2 gives a topic: `rt` before its absolute name (`/grub/state` → `rt/grub/state`).
pub fn dds_topic(ros_topic: &str) -> String {
    format!("rt/{}", ros_topic.trim_start_matches('/'))
}

/// The DDS type name ROS 2 gives a message type (`std_msgs::msg::dds_::Float64MultiArray_`).
pub fn dds_type(msg: MsgType) -> &'static str {
    match msg {
        MsgType::Float64MultiArray => "std_msgs::msg::dds_::Float64MultiArray_",
        MsgType::JointState => "sensor_msgs::msg::dds_::JointState_",
    }
}

/// A payload as it travels: the whole CDR message, its 4-byte encapsulation header first, as [`cdr`] reads and
/// writes it. RustDDS splits the header off into a representation identifier; the adapters below put it back.
#[derive(Debug, Clone)]
pub struct CdrPayload(pub Vec<u8>);

/// Passes [`CdrPayload`]s through RustDDS untouched, so that decoding (and its errors) stay with the link, where a
/// payload that does not decode becomes a `Malformed` naming the topic instead of a sample dropped unseen.
pub struct Passthrough;

/// The encodings a reader takes in. XCDR2 is let through too: ROS 2 never writes it, and [`cdr::decode`] then says
/// so, instead of RustDDS discarding the sample silently.
const ENCODINGS: [RepresentationIdentifier; 4] = [
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::CDR_BE,
    RepresentationIdentifier::CDR2_LE,
    RepresentationIdentifier::CDR2_BE,
];

impl DeserializerAdapter<CdrPayload> for Passthrough {
    type Error = std::convert::Infallible;
    type Decoded = CdrPayload;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &ENCODINGS
    }

    fn transform_decoded(decoded: CdrPayload) -> CdrPayload {
        decoded
    }
}

/// The decoder of [`Passthrough`]: copies the bytes behind their encapsulation header.
#[derive(Clone, Copy)]
pub struct Copy4;

impl Decode<'_, CdrPayload> for Copy4 {
    type Error = std::convert::Infallible;

    fn decode_bytes(self, input: &[u8], encoding: RepresentationIdentifier) -> Result<CdrPayload, Self::Error> {
        let mut bytes = Vec::with_capacity(4 + input.len());
        bytes.extend_from_slice(&encoding.to_bytes());
        bytes.extend_from_slice(&[0, 0]);
        bytes.extend_from_slice(input);
        Ok(CdrPayload(bytes))
    }
}

impl DefaultDecoder<CdrPayload> for Passthrough {
    type Decoder = Copy4;
    const DECODER: Copy4 = Copy4;
}

impl SerializerAdapter<CdrPayload> for Passthrough {
    type Error = std::convert::Infallible;

    fn output_encoding() -> RepresentationIdentifier {
        // cdr::encode writes little-endian plain CDR.
        RepresentationIdentifier::CDR_LE
    }

    fn to_bytes(value: &CdrPayload) -> Result<rustdds::bytes::Bytes, Self::Error> {
        Ok(rustdds::bytes::Bytes::copy_from_slice(value.0.get(4..).unwrap_or_default()))
    }
}

type Reader = DataReader<CdrPayload, Passthrough>;
type Writer = DataWriter<CdrPayload, Passthrough>;

/// How many samples one `take` asks for; a reader keeps no more than [`DEPTH`] anyway.
const TAKE: usize = 64;
/// Samples kept per reader and writer: enough that a burst between two control ticks is counted, few enough that
/// nothing stale piles up.
const DEPTH: i32 = 16;
/// How often discovery is looked at while connecting (once, before the loop runs: not a control path).
const DISCOVERY_POLL: Duration = Duration::from_millis(5);

fn reader_qos() -> QosPolicies {
    QosPolicyBuilder::new()
        .reliability(Reliability::BestEffort)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: DEPTH })
        .build()
}

fn writer_qos() -> QosPolicies {
    QosPolicyBuilder::new()
        .reliability(Reliability::Reliable { max_blocking_time: rustdds::Duration::from_millis(1) })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: DEPTH })
        .build()
}

/// One end of the link: the participant, a reader of one topic and a writer of the other.
struct Endpoint {
    // Kept for as long as the link lives: dropping it stops RustDDS's event loop.
    participant: DomainParticipant,
    reader: Reader,
    writer: Writer,
    poll: Poll,
    events: Events,
    domain_id: u16,
    /// The layouts of what this end reads and writes.
    inbound: TopicLayout,
    outbound: TopicLayout,
    received: u64,
}

/// What is waited for while connecting: the other end's endpoint on the state topic.
#[derive(Clone, Copy)]
enum Peer {
    Publisher,
    Subscriber,
}

impl Endpoint {
    fn open(config: &Ros2Config, inbound: &TopicLayout, outbound: &TopicLayout) -> Result<Self, LinkError> {
        let domain = config.domain_id;
        let unreachable =
            |what: String| move |e: rustdds::dds::CreateError| LinkError::Unreachable { what, reason: e.to_string() };
        let mut builder = DomainParticipantBuilder::new(domain);
        if !config.interfaces.is_empty() {
            builder = builder.with_only_networks(config.interfaces.iter().copied());
        }
        let participant = builder.build().map_err(unreachable(format!("ROS 2 DDS domain {domain}")))?;
        let topic = |layout: &TopicLayout| -> Result<Topic, LinkError> {
            participant
                .create_topic(
                    dds_topic(&layout.topic),
                    dds_type(layout.msg_type).to_string(),
                    &reader_qos(),
                    TopicKind::NoKey,
                )
                .map_err(unreachable(format!("ROS 2 topic {} (domain {domain})", layout.topic)))
        };
        let (in_topic, out_topic) = (topic(inbound)?, topic(outbound)?);
        let subscriber = participant
            .create_subscriber(&reader_qos())
            .map_err(unreachable(format!("a ROS 2 subscriber (domain {domain})")))?;
        let mut reader = subscriber
            .create_datareader_no_key::<CdrPayload, Passthrough>(&in_topic, Some(reader_qos()))
            .map_err(unreachable(format!("a reader of ROS 2 topic {} (domain {domain})", inbound.topic)))?;
        let publisher = participant
            .create_publisher(&writer_qos())
            .map_err(unreachable(format!("a ROS 2 publisher (domain {domain})")))?;
        let writer = publisher
            .create_datawriter_no_key::<CdrPayload, Passthrough>(&out_topic, Some(writer_qos()))
            .map_err(unreachable(format!("a writer of ROS 2 topic {} (domain {domain})", outbound.topic)))?;
        let poll =
            Poll::new().map_err(|e| LinkError::Unreachable { what: "an event poll".into(), reason: e.to_string() })?;
        poll.registry()
            .register(&mut reader, Token(0), Interest::READABLE)
            .map_err(|e| LinkError::Unreachable { what: "an event poll".into(), reason: e.to_string() })?;
        Ok(Self {
            participant,
            reader,
            writer,
            poll,
            events: Events::with_capacity(8),
            domain_id: domain,
            inbound: inbound.clone(),
            outbound: outbound.clone(),
            received: 0,
        })
    }

    /// Waits up to `timeout` until another participant has the `peer` endpoint of the state topic `state`.
    fn discover(&self, peer: Peer, state: &TopicLayout, timeout: Duration) -> Result<(), LinkError> {
        let name = dds_topic(&state.topic);
        let deadline = Instant::now() + timeout;
        loop {
            let found = match peer {
                Peer::Publisher => {
                    self.participant.discovered_writers().iter().any(|w| w.publication_topic_data.topic_name == name)
                }
                Peer::Subscriber => {
                    self.participant.discovered_readers().iter().any(|r| r.subscription_topic_data.topic_name == name)
                }
            };
            if found {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                let (what, who) = match peer {
                    Peer::Publisher => ("a publisher", "the robot"),
                    Peer::Subscriber => ("a subscriber", "moldy's controller"),
                };
                return Err(LinkError::Unreachable {
                    what: format!("{what} of ROS 2 topic {} (DDS domain {})", state.topic, self.domain_id),
                    reason: format!(
                        "none discovered within {:.1} s: is {who} running, on ROS_DOMAIN_ID {}, on a network this \
                         host shares (DDS discovery needs multicast, or both on one host)?",
                        timeout.as_secs_f64(),
                        self.domain_id
                    ),
                });
            }
            std::thread::sleep(DISCOVERY_POLL.min(deadline - now));
        }
    }

    fn lost(&self, reason: impl ToString) -> LinkError {
        LinkError::Lost {
            what: format!("ROS 2 topic {} (domain {})", self.inbound.topic, self.domain_id),
            reason: reason.to_string(),
        }
    }

    /// The newest payload taken since the last call, waiting up to `wait` for one; older ones are counted and
    /// dropped.
    fn take_newest(&mut self, wait: Duration) -> Result<Option<(CdrPayload, Instant)>, LinkError> {
        let deadline = Instant::now() + wait;
        loop {
            let mut newest = None;
            loop {
                let samples = self.reader.take(TAKE, ReadCondition::not_read()).map_err(|e| self.lost(e))?;
                let full = samples.len() == TAKE;
                self.received += samples.len() as u64;
                if let Some(last) = samples.into_iter().last() {
                    newest = Some((last.into_value(), Instant::now()));
                }
                if !full {
                    break;
                }
            }
            if newest.is_some() {
                return Ok(newest);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            // A spurious or stale wake-up only costs one more empty take.
            match self.poll.poll(&mut self.events, Some(deadline - now)) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.lost(e)),
            }
        }
    }

    /// The message in a payload of the inbound topic; one that does not decode is `Malformed`, naming the topic.
    fn decode(&self, payload: &CdrPayload) -> Result<Arrays, LinkError> {
        cdr::decode(self.inbound.msg_type, &payload.0).map_err(|reason| LinkError::Malformed {
            where_: format!("topic {} ({})", self.inbound.topic, self.inbound.msg_type.ros2_name()),
            reason,
        })
    }

    fn publish(&self, stamp: f64, values: &[f64]) -> Result<(), LinkError> {
        let payload = CdrPayload(cdr::encode(self.outbound.msg_type, &self.outbound.fill(values, stamp)));
        self.writer.write(payload, None).map_err(|e| LinkError::Lost {
            what: format!("ROS 2 topic {} (domain {})", self.outbound.topic, self.domain_id),
            reason: e.to_string(),
        })
    }

    fn describe(&self, direction: &str) -> String {
        format!("ros2 domain {} {} {direction} {}", self.domain_id, self.inbound.topic, self.outbound.topic)
    }
}

/// moldy's side: states in from `config.state`, commands out on `config.command`.
pub struct Ros2Controller {
    end: Endpoint,
}

impl Ros2Controller {
    /// Joins the domain and waits up to `timeout` until the robot's state publisher is discovered;
    /// `Unreachable` if it is not.
    pub fn connect(config: &Ros2Config, timeout: Duration) -> Result<Self, LinkError> {
        let end = Endpoint::open(config, &config.state, &config.command)?;
        end.discover(Peer::Publisher, &config.state, timeout)?;
        Ok(Self { end })
    }
}

impl ControllerLink for Ros2Controller {
    fn describe(&self) -> String {
        self.end.describe("⇄")
    }

    fn next_state(&mut self, wait: Duration) -> Result<Option<StateMsg>, LinkError> {
        let Some((payload, received)) = self.end.take_newest(wait)? else {
            return Ok(None);
        };
        let arrival = unix_now();
        let message = self.end.decode(&payload)?;
        let layout = &self.end.inbound;
        let values = layout.extract(&message)?;
        let stamp = if layout.header_stamp { message.stamp.unwrap_or(arrival) } else { arrival };
        Ok(Some(StateMsg { seq: self.end.received, stamp, received, values }))
    }

    fn send_command(&mut self, stamp: f64, values: &[f64]) -> Result<(), LinkError> {
        self.end.publish(stamp, values)
    }
}

/// The robot's side (the emulator, or a test's stand-in): commands in from `config.command`, states out on
/// `config.state`.
pub struct Ros2Robot {
    end: Endpoint,
}

impl Ros2Robot {
    /// Joins the domain and waits up to `timeout` until a subscriber of the state topic (moldy's controller) is
    /// discovered; `Unreachable` if it is not. A zero `timeout` does not wait: the robot publishes regardless.
    pub fn connect(config: &Ros2Config, timeout: Duration) -> Result<Self, LinkError> {
        let end = Endpoint::open(config, &config.command, &config.state)?;
        if !timeout.is_zero() {
            end.discover(Peer::Subscriber, &config.state, timeout)?;
        }
        Ok(Self { end })
    }
}

impl RobotLink for Ros2Robot {
    fn describe(&self) -> String {
        self.end.describe("⇄")
    }

    fn latest_command(&mut self) -> Result<Option<CommandMsg>, LinkError> {
        let Some((payload, received)) = self.end.take_newest(Duration::ZERO)? else {
            return Ok(None);
        };
        let arrival = unix_now();
        let message = self.end.decode(&payload)?;
        let values = self.end.inbound.extract(&message)?;
        // A JointState command carries moldy's stamp in its header; a Float64MultiArray has none to carry.
        Ok(Some(CommandMsg { stamp: message.stamp.unwrap_or(arrival), received, values }))
    }

    fn send_state(&mut self, stamp: f64, values: &[f64]) -> Result<(), LinkError> {
        self.end.publish(stamp, values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader, Write};
    use std::process::{Child, ChildStdin, Command, Stdio};
    use std::sync::atomic::{AtomicU16, Ordering};
    use std::sync::{mpsc, OnceLock};

    use serde_json::{json, Value};

    const ROBOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/ros2_dds_robot.py");
    /// The product's promise: a robot that is not there is reported within this.
    const CONNECT: Duration = Duration::from_secs(5);
    /// How long any one report of the stand-in is waited for.
    const REPORT: Duration = Duration::from_secs(15);

    /// The project's venv, or the python that `MOLDY_PYTHON` names.
    fn python() -> String {
        std::env::var("MOLDY_PYTHON")
            .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../../.venv/bin/python").to_string())
    }

    use moldy_kernels::isa::testing::skipped;

    /// True when the python with Cyclone DDS is here; otherwise a loud skip, or a failure where CI is set.
    fn cyclone_here(test: &str) -> bool {
        static WHY: OnceLock<Option<String>> = OnceLock::new();
        let why = WHY.get_or_init(|| {
            let py = python();
            match Command::new(&py)
                .args(["-c", "import cyclonedds.domain"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
            {
                Ok(s) if s.success() => None,
                Ok(_) => Some(format!("{py} cannot import cyclonedds (pip install cyclonedds)")),
                Err(e) => Some(format!("cannot run {py}: {e}")),
            }
        });
        match why {
            None => true,
            Some(reason) if std::env::var_os("CI").is_some() => panic!("{test}: {reason}; CI is set, so it must run"),
            Some(reason) => {
                skipped(test, reason);
                false
            }
        }
    }

    /// A DDS domain of this test's own, so that parallel tests (and other runs on this host) do not hear each
    /// other: its well-known unicast discovery port must be free. Domains 150..230 keep clear of ROS's default 0.
    fn own_domain() -> u16 {
        static NEXT: AtomicU16 = AtomicU16::new(0);
        let start = (std::process::id() % 40) as u16 * 2;
        for _ in 0..80 {
            let domain = 150 + (start + NEXT.fetch_add(1, Ordering::Relaxed)) % 80;
            let port = 7400 + 250 * domain + 10;
            if std::net::UdpSocket::bind(("127.0.0.1", port)).is_ok() {
                return domain;
            }
        }
        panic!("no free DDS domain in 150..230");
    }

    fn layout(topic: &str, msg: &str, fields: &[&str], header_stamp: bool) -> TopicLayout {
        let fields: Vec<String> = fields.iter().map(|f| f.to_string()).collect();
        let names: Vec<String> = (0..fields.len()).map(|i| format!("j{i}")).collect();
        TopicLayout::new(topic, msg, &fields, &names, header_stamp).expect("layout")
    }

    fn config(domain: u16, state: TopicLayout, command: TopicLayout) -> Ros2Config {
        // This host only: discovery and data stay on loopback.
        Ros2Config { interfaces: vec![IpAddr::from([127, 0, 0, 1])], ..Ros2Config::new(domain, state, command) }
    }

    /// The Cyclone DDS stand-in for a robot, killed when the test ends however it ends.
    struct Robot {
        child: Child,
        stdin: ChildStdin,
        reports: mpsc::Receiver<Value>,
    }

    impl Robot {
        fn start(domain: u16) -> Self {
            let mut child = Command::new(python())
                .arg(ROBOT)
                .arg(domain.to_string())
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .stderr(Stdio::inherit())
                .spawn()
                .expect("start the Cyclone DDS stand-in");
            let stdin = child.stdin.take().expect("stdin");
            let stdout = child.stdout.take().expect("stdout");
            let (tx, reports) = mpsc::channel();
            std::thread::spawn(move || {
                for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                    let value = serde_json::from_str(&line).unwrap_or_else(|_| json!({ "unparsed": line }));
                    if tx.send(value).is_err() {
                        break;
                    }
                }
            });
            let mut robot = Self { child, stdin, reports };
            robot.expect(|r| r.get("ready").is_some(), "ready");
            robot
        }

        fn send(&mut self, request: Value) {
            writeln!(self.stdin, "{request}").and_then(|_| self.stdin.flush()).expect("write to the stand-in");
        }

        /// The next report that `want` accepts (others are passed over), within [`REPORT`].
        fn expect(&mut self, want: impl Fn(&Value) -> bool, what: &str) -> Value {
            let deadline = Instant::now() + REPORT;
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match self.reports.recv_timeout(left) {
                    Ok(r) if r.get("error").is_some() => panic!("the stand-in failed waiting for {what}: {r}"),
                    Ok(r) if want(&r) => return r,
                    Ok(_) => continue,
                    Err(e) => panic!("no {what} from the stand-in within {REPORT:?}: {e}"),
                }
            }
        }

        /// Publishes `messages` on `topic` (the stand-in waits for moldy's reader to match first).
        fn publish(&mut self, topic: &str, msg: MsgType, messages: Vec<Value>) {
            let n = messages.len();
            self.send(json!({ "op": "publish", "topic": topic, "type": msg.ros2_name(), "messages": messages }));
            self.expect(|r| r["published"] == json!(n), "published");
        }
    }

    impl Drop for Robot {
        fn drop(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    /// Waits (bounded) for a state, which the stand-in has already written.
    fn state(ctl: &mut Ros2Controller) -> StateMsg {
        ctl.next_state(Duration::from_secs(5)).expect("a state that fits").expect("a state within 5 s")
    }

    #[test]
    fn names_follow_ros2s_dds_mapping() {
        assert_eq!(dds_topic("/grub/state"), "rt/grub/state");
        assert_eq!(dds_topic("grub/state"), "rt/grub/state");
        assert_eq!(dds_type(MsgType::Float64MultiArray), "std_msgs::msg::dds_::Float64MultiArray_");
        assert_eq!(dds_type(MsgType::JointState), "sensor_msgs::msg::dds_::JointState_");
    }

    #[test]
    fn the_passthrough_adapter_restores_the_encapsulation_header() {
        let bytes = cdr::encode(MsgType::Float64MultiArray, &Arrays { data: vec![1.0, 2.0], ..Default::default() });
        let wire = <Passthrough as SerializerAdapter<CdrPayload>>::to_bytes(&CdrPayload(bytes.clone())).expect("ok");
        assert_eq!(&wire[..], &bytes[4..]);
        let back = Copy4.decode_bytes(&wire, RepresentationIdentifier::CDR_LE).expect("ok");
        assert_eq!(back.0, bytes);
    }

    #[test]
    fn states_from_cyclone_dds_arrive_with_the_newest_winning() {
        if !cyclone_here("states_from_cyclone_dds_arrive_with_the_newest_winning") {
            return;
        }
        let domain = own_domain();
        let mut robot = Robot::start(domain);
        let state_layout = layout("/grub/state", "std_msgs/msg/Float64MultiArray", &["data[2]", "data[0]"], false);
        let cmd = layout("/grub/cmd", "std_msgs/msg/Float64MultiArray", &["data[0]"], false);
        // The stand-in's writer exists once it publishes: until then nothing publishes the state topic.
        robot.send(json!({ "op": "publish", "topic": "/grub/state", "type": "std_msgs/msg/Float64MultiArray",
                           "messages": [{ "data": [1.0, 2.0, 3.0] }] }));
        let mut ctl = Ros2Controller::connect(&config(domain, state_layout, cmd), CONNECT).expect("discovered");
        robot.expect(|r| r["published"] == json!(1), "published");
        let before = unix_now();
        let first = state(&mut ctl);
        assert_eq!(first.values, vec![3.0, 1.0]);
        assert!((first.stamp - before).abs() < 5.0, "a receive-time stamp, got {}", first.stamp);
        let burst = (1..=3).map(|k| json!({ "data": [k as f64, 0.0, -(k as f64)] })).collect();
        robot.publish("/grub/state", MsgType::Float64MultiArray, burst);
        // On loopback none is lost: all three are here within this, pending, not waited for.
        std::thread::sleep(Duration::from_millis(300));
        let newest = state(&mut ctl);
        assert_eq!(newest.values, vec![-3.0, 3.0], "the newest of the burst");
        assert_eq!(newest.seq, first.seq + 3, "all three were received, two dropped as older");
        assert_eq!(ctl.next_state(Duration::from_millis(50)).expect("ok"), None, "nothing newer pending");
        assert!(ctl.describe().contains("/grub/state"), "{}", ctl.describe());
    }

    #[test]
    fn a_joint_state_carries_its_header_stamp_and_a_short_one_is_malformed_naming_topic_and_field() {
        let test = "a_joint_state_carries_its_header_stamp_and_a_short_one_is_malformed_naming_topic_and_field";
        if !cyclone_here(test) {
            return;
        }
        let domain = own_domain();
        let mut robot = Robot::start(domain);
        let state_layout = layout("/joints", "sensor_msgs/msg/JointState", &["position[1]", "velocity[0]"], true);
        let cmd = layout("/grub/cmd", "std_msgs/msg/Float64MultiArray", &["data[0]"], false);
        let joint = |stamp: f64, position: Vec<f64>| json!({ "stamp": stamp, "name": ["a", "b"], "position": position, "velocity": [7.5], "effort": [] });
        robot.send(json!({ "op": "publish", "topic": "/joints", "type": "sensor_msgs/msg/JointState",
                           "messages": [joint(1234.5, vec![0.25, -0.5])] }));
        let mut ctl = Ros2Controller::connect(&config(domain, state_layout, cmd), CONNECT).expect("discovered");
        robot.expect(|r| r["published"] == json!(1), "published");
        let s = state(&mut ctl);
        assert_eq!((s.values.clone(), s.stamp), (vec![-0.5, 7.5], 1234.5));
        robot.publish("/joints", MsgType::JointState, vec![joint(1235.0, vec![0.25])]);
        match ctl.next_state(Duration::from_secs(5)) {
            Err(LinkError::Malformed { where_, reason }) => {
                assert_eq!(where_, "topic /joints field position[1]");
                assert!(reason.contains("has 1 values"), "{reason}");
            }
            other => panic!("expected a malformed state, got {other:?}"),
        }
        // The link goes on after a malformed message.
        robot.publish("/joints", MsgType::JointState, vec![joint(1236.0, vec![0.0, 4.0])]);
        assert_eq!(state(&mut ctl).values, vec![4.0, 7.5]);
    }

    /// Commands of `cmd`'s type reach the stand-in, which decodes them with Cyclone DDS and reports them.
    fn commands_reach_cyclone(test: &str, cmd: TopicLayout, check: impl Fn(&Value)) {
        if !cyclone_here(test) {
            return;
        }
        let domain = own_domain();
        let mut robot = Robot::start(domain);
        robot.send(json!({ "op": "subscribe", "topic": cmd.topic, "type": cmd.msg_type.ros2_name() }));
        robot.expect(|r| r.get("subscribed").is_some(), "subscribed");
        let state_layout = layout("/grub/state", "std_msgs/msg/Float64MultiArray", &["data[0]"], false);
        robot.send(json!({ "op": "publish", "topic": "/grub/state", "type": "std_msgs/msg/Float64MultiArray",
                           "messages": [{ "data": [0.0] }] }));
        let mut ctl = Ros2Controller::connect(&config(domain, state_layout, cmd.clone()), CONNECT).expect("found");
        robot.expect(|r| r["published"] == json!(1), "published");
        // Discovery of moldy's writer by the stand-in's reader may lag the other direction: resend until heard.
        let deadline = Instant::now() + Duration::from_secs(10);
        let heard = loop {
            ctl.send_command(42.25, &[1.5, -2.5]).expect("send");
            match robot.reports.recv_timeout(Duration::from_millis(50)) {
                Ok(r) if r["topic"] == json!(cmd.topic) => break r,
                Ok(_) | Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(e) => panic!("the stand-in went away: {e}"),
            }
            assert!(Instant::now() < deadline, "no command reached the stand-in within 10 s");
        };
        check(&heard);
    }

    #[test]
    fn float64_multi_array_commands_reach_cyclone_dds() {
        let cmd = layout("/grub/cmd", "std_msgs/msg/Float64MultiArray", &["data[1]", "data[0]"], false);
        commands_reach_cyclone("float64_multi_array_commands_reach_cyclone_dds", cmd, |r| {
            assert_eq!(r["data"], json!([-2.5, 1.5]), "{r}");
        });
    }

    #[test]
    fn joint_state_commands_reach_cyclone_dds() {
        let cmd = layout("/arm/cmd", "sensor_msgs/msg/JointState", &["effort[0]", "effort[1]"], false);
        commands_reach_cyclone("joint_state_commands_reach_cyclone_dds", cmd, |r| {
            assert_eq!(r["effort"], json!([1.5, -2.5]), "{r}");
            assert_eq!(r["name"], json!(["j0", "j1"]), "{r}");
            assert_eq!(r["position"], json!([]), "{r}");
            assert_eq!(r["stamp"], json!(42.25), "{r}");
        });
    }

    #[test]
    fn a_robot_that_is_not_there_is_unreachable_within_the_timeout() {
        let domain = own_domain();
        let state_layout = layout("/grub/state", "std_msgs/msg/Float64MultiArray", &["data[0]"], false);
        let cmd = layout("/grub/cmd", "std_msgs/msg/Float64MultiArray", &["data[0]"], false);
        let started = Instant::now();
        match Ros2Controller::connect(&config(domain, state_layout, cmd), Duration::from_secs(2)) {
            Err(LinkError::Unreachable { what, reason }) => {
                assert!(what.contains("publisher of ROS 2 topic /grub/state"), "{what}");
                assert!(reason.contains(&format!("ROS_DOMAIN_ID {domain}")), "{reason}");
            }
            other => panic!("expected unreachable, got {:?}", other.map(|c| c.describe())),
        }
        assert!(started.elapsed() < CONNECT, "took {:?}", started.elapsed());
    }

    #[test]
    fn the_robot_side_and_the_controller_side_talk_to_each_other() {
        let domain = own_domain();
        let state_layout = layout("/emu/joints", "sensor_msgs/msg/JointState", &["position[0]", "velocity[0]"], true);
        let cmd = layout("/emu/cmd", "std_msgs/msg/Float64MultiArray", &["data[0]"], false);
        let cfg = config(domain, state_layout, cmd);
        let mut robot = Ros2Robot::connect(&cfg, Duration::ZERO).expect("the robot side opens without a controller");
        let mut ctl = Ros2Controller::connect(&cfg, CONNECT).expect("the robot side is discovered");
        // The writer learns of the reader a moment after the reader learns of the writer: publish until heard.
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut stamp = 100.0;
        let s = loop {
            stamp += 0.01;
            robot.send_state(stamp, &[0.5, -1.0]).expect("send");
            if let Some(s) = ctl.next_state(Duration::from_millis(20)).expect("fits") {
                break s;
            }
            assert!(Instant::now() < deadline, "no state within 10 s");
        };
        assert_eq!(s.values, vec![0.5, -1.0]);
        assert!((s.stamp - stamp).abs() < 0.05, "header stamp {} vs sent {stamp}", s.stamp);
        assert_eq!(robot.latest_command().expect("ok"), None);
        let c = loop {
            ctl.send_command(7.0, &[0.125]).expect("send");
            std::thread::sleep(Duration::from_millis(10));
            if let Some(c) = robot.latest_command().expect("fits") {
                break c;
            }
            assert!(Instant::now() < deadline, "no command within 10 s");
        };
        assert_eq!(c.values, vec![0.125]);
        // A Float64MultiArray carries no stamp: the robot side stamps it on arrival.
        assert!((c.stamp - unix_now()).abs() < 5.0, "{}", c.stamp);

        // Round trips once both know each other: what a control tick pays.
        let mut worst = Duration::ZERO;
        let mut total = Duration::ZERO;
        let rounds = 50;
        for k in 0..rounds {
            while ctl.next_state(Duration::ZERO).expect("ok").is_some() {}
            let sent = Instant::now();
            robot.send_state(200.0 + k as f64, &[k as f64, 0.0]).expect("send");
            let got = ctl.next_state(Duration::from_secs(1)).expect("fits").expect("a state within 1 s");
            let dt = got.received.saturating_duration_since(sent);
            assert_eq!(got.values[0], k as f64);
            worst = worst.max(dt);
            total += dt;
        }
        eprintln!("ros2 dds loopback state latency: mean {:?}, worst {worst:?} over {rounds}", total / rounds);
    }

    #[test]
    fn a_payload_that_does_not_decode_is_malformed_naming_the_topic() {
        let domain = own_domain();
        let state_layout = layout("/grub/state", "std_msgs/msg/Float64MultiArray", &["data[0]"], false);
        let cmd = layout("/grub/cmd", "std_msgs/msg/Float64MultiArray", &["data[0]"], false);
        let end =
            Endpoint::open(&config(domain, state_layout.clone(), cmd.clone()), &state_layout, &cmd).expect("open");
        match end.decode(&CdrPayload(vec![0, 1, 0, 0, 9])) {
            Err(LinkError::Malformed { where_, .. }) => {
                assert_eq!(where_, "topic /grub/state (std_msgs/msg/Float64MultiArray)")
            }
            other => panic!("expected malformed, got {other:?}"),
        }
    }
}
