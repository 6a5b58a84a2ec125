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
    //! The DDS names, the payload adapter and the decoder of one endpoint (an internal); the link against Cyclone
    //! DDS and its own robot side is tested in `tests/ros2.rs`.
    use super::*;
    use std::sync::atomic::{AtomicU16, Ordering};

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
