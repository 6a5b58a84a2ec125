//! Native ROS 1: a node of its own on the robot's master, talking TCPROS to the robot's nodes. The controller
//! subscribes to the state topic and publishes commands; the robot side (the emulator) does the opposite. Both
//! ride on `roslibrust_ros1`, whose API is async on tokio: each link runs its own small runtime on background
//! threads, keeps only the newest message in a slot behind a mutex and a condition variable, and so hands the
//! control loop a blocking API that never touches async.
//!
//! What the library decides for us, and what it means here:
//! - The node's XML-RPC server and publishers bind 0.0.0.0; the address it advertises follows ROS's rule:
//!   `ROS_HOSTNAME`, else `ROS_IP`, else the machine's host name. The robot must be able to resolve that name.
//! - It sets no TCP_NODELAY on its sockets and asks publishers for none (`tcp_nodelay=0` in its header), and
//!   offers no way to change either; a robot whose publisher sets it itself (rospy's and roscpp's
//!   `tcp_nodelay` option) avoids Nagle's delay on the states it sends.
//! - A publisher of another type on a subscribed topic refuses the connection (its MD5 sum differs) and the
//!   library only logs that, then retries with a growing back-off. The link therefore asks the master for the
//!   topic's type twice a second and reports a mismatch as [`LinkError::Malformed`] once, naming the topic and
//!   both types; after that the watchdog sees no state (stale), as ROS delivers none.

use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use roslibrust_common::{GraphProvider, RosMessageType};
use roslibrust_ros1::{NodeError, NodeHandle, Publisher, Subscriber};

use crate::layout::{Arrays, MsgType, TopicLayout};
use crate::{unix_now, CommandMsg, ControllerLink, LinkError, RobotLink, StateMsg};

/// The two ROS 1 messages a link reads and writes, laid out field for field as ROS 1 serializes them, with the
/// MD5 sums and full definitions (comments dropped) that ROS 1 checks and records.
pub mod msg {
    use roslibrust_common::{MessageDescriptor, RosMessageType};
    use serde::{Deserialize, Serialize};

    /// ROS 2's type hash: unused by ROS 1, whose descriptor still has a slot for it.
    const NO_ROS2_HASH: &[u8; 32] = &[0; 32];

    /// `std_msgs/MultiArrayDimension`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct MultiArrayDimension {
        pub label: String,
        pub size: u32,
        pub stride: u32,
    }

    /// `std_msgs/MultiArrayLayout`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct MultiArrayLayout {
        pub dim: Vec<MultiArrayDimension>,
        pub data_offset: u32,
    }

    /// `std_msgs/Float64MultiArray`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct Float64MultiArray {
        pub layout: MultiArrayLayout,
        pub data: Vec<f64>,
    }

    /// ROS 1's `time`: seconds and nanoseconds since the epoch.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
    pub struct Time {
        pub secs: u32,
        pub nsecs: u32,
    }

    impl Time {
        /// The nearest `time` to `s` seconds; negative and too-late stamps clamp to the range ROS 1 can carry.
        pub fn from_secs(s: f64) -> Self {
            let s = if s.is_finite() { s.clamp(0.0, u32::MAX as f64) } else { 0.0 };
            let mut secs = s.floor();
            let mut nsecs = ((s - secs) * 1e9).round();
            if nsecs >= 1e9 {
                secs += 1.0;
                nsecs -= 1e9;
            }
            Self { secs: secs.min(u32::MAX as f64) as u32, nsecs: nsecs as u32 }
        }

        pub fn as_secs(self) -> f64 {
            self.secs as f64 + self.nsecs as f64 * 1e-9
        }
    }

    /// `std_msgs/Header`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct Header {
        pub seq: u32,
        pub stamp: Time,
        pub frame_id: String,
    }

    /// `sensor_msgs/JointState`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct JointState {
        pub header: Header,
        pub name: Vec<String>,
        pub position: Vec<f64>,
        pub velocity: Vec<f64>,
        pub effort: Vec<f64>,
    }

    pub const FLOAT64_MULTI_ARRAY_MD5: &str = "4b7d974086d4060e7db4613a7e6c3ba4";
    pub const FLOAT64_MULTI_ARRAY_DEFINITION: &str = "MultiArrayLayout  layout
float64[]         data

================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset

================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
";

    pub const JOINT_STATE_MD5: &str = "3066dcd76a6cfaef579bd0f34173e9fd";
    pub const JOINT_STATE_DEFINITION: &str = "Header header

string[] name
float64[] position
float64[] velocity
float64[] effort

================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id
";

    impl RosMessageType for Float64MultiArray {
        const DESCRIPTION: MessageDescriptor = MessageDescriptor::new::<Self>(
            "std_msgs/Float64MultiArray",
            FLOAT64_MULTI_ARRAY_MD5,
            FLOAT64_MULTI_ARRAY_DEFINITION,
            "std_msgs/msg/Float64MultiArray",
            NO_ROS2_HASH,
        );
    }

    impl RosMessageType for JointState {
        const DESCRIPTION: MessageDescriptor = MessageDescriptor::new::<Self>(
            "sensor_msgs/JointState",
            JOINT_STATE_MD5,
            JOINT_STATE_DEFINITION,
            "sensor_msgs/msg/JointState",
            NO_ROS2_HASH,
        );
    }
}

use msg::{Float64MultiArray, Header, JointState, Time};

/// Where the link's node joins the ROS graph, and the two topics.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros1Config {
    /// The master's URI, `http://127.0.0.1:11311`.
    pub master: String,
    /// This node's name (made global: `moldy` is `/moldy`); two nodes of one name evict each other.
    pub node: String,
    /// Robot → controller.
    pub state: TopicLayout,
    /// Controller → robot.
    pub command: TopicLayout,
}

/// Messages the library may hold for a reader that is behind: the reader task drains them as they come, so this
/// only absorbs a burst; the slot keeps the newest anyway.
const QUEUE: usize = 8;
/// How often the link asks the master for the subscribed topic's type: a type mismatch shows within this.
const TYPE_CHECK: Duration = Duration::from_millis(500);
/// How long a closing link waits for its background threads.
const SHUTDOWN: Duration = Duration::from_millis(200);

/// A ROS 1 message the link converts to and from [`Arrays`], moving the arrays rather than copying them.
trait Wire: RosMessageType {
    fn into_arrays(self) -> Arrays;
    fn from_arrays(arrays: Arrays, seq: u32) -> Self;
}

impl Wire for Float64MultiArray {
    fn into_arrays(self) -> Arrays {
        Arrays { data: self.data, ..Default::default() }
    }

    fn from_arrays(arrays: Arrays, _seq: u32) -> Self {
        Self { layout: Default::default(), data: arrays.data }
    }
}

impl Wire for JointState {
    fn into_arrays(self) -> Arrays {
        Arrays {
            stamp: Some(self.header.stamp.as_secs()),
            names: self.name,
            data: Vec::new(),
            position: self.position,
            velocity: self.velocity,
            effort: self.effort,
        }
    }

    fn from_arrays(arrays: Arrays, seq: u32) -> Self {
        Self {
            header: Header { seq, stamp: Time::from_secs(arrays.stamp.unwrap_or(0.0)), frame_id: String::new() },
            name: arrays.names,
            position: arrays.position,
            velocity: arrays.velocity,
            effort: arrays.effort,
        }
    }
}

/// A message as the reader task took it off the wire.
struct Received {
    arrays: Arrays,
    received: Instant,
    /// The receive time as Unix seconds: the stamp of a message that carries none.
    unix: f64,
}

#[derive(Default)]
struct Slot {
    newest: Option<Received>,
    /// Messages received so far (the `seq` of a state).
    count: u64,
    /// An error to hand the caller once: a message that did not decode, or a publisher of the wrong type.
    error: Option<LinkError>,
    /// Set when the subscription is gone for good: every later call reports it.
    lost: Option<String>,
}

/// The newest message of one subscription, shared between its reader task and the caller's thread.
#[derive(Default)]
struct Inbox {
    slot: Mutex<Slot>,
    ready: Condvar,
}

impl Inbox {
    fn lock(&self) -> std::sync::MutexGuard<'_, Slot> {
        // A reader task that panicked holding the lock leaves a slot that is still consistent: keep using it.
        self.slot.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn put(&self, message: Received) {
        let mut slot = self.lock();
        slot.count += 1;
        slot.newest = Some(message);
        drop(slot);
        self.ready.notify_all();
    }

    fn fail(&self, error: LinkError) {
        self.lock().error = Some(error);
        self.ready.notify_all();
    }

    fn lose(&self, reason: String) {
        self.lock().lost = Some(reason);
        self.ready.notify_all();
    }

    /// The newest message since the last call and the count so far, waiting up to `wait` for one; a pending error
    /// comes first, the message stays for the next call.
    fn take(&self, wait: Duration, what: &str) -> Result<Option<(Received, u64)>, LinkError> {
        let deadline = Instant::now() + wait;
        let mut slot = self.lock();
        loop {
            if let Some(error) = slot.error.take() {
                return Err(error);
            }
            if let Some(reason) = &slot.lost {
                return Err(LinkError::Lost { what: what.to_string(), reason: reason.clone() });
            }
            if let Some(message) = slot.newest.take() {
                return Ok(Some((message, slot.count)));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            slot = self.ready.wait_timeout(slot, deadline - now).unwrap_or_else(|p| p.into_inner()).0;
        }
    }
}

/// The publisher of one topic, of whichever type its layout names.
enum Outlet {
    Multi(Publisher<Float64MultiArray>),
    Joint(Publisher<JointState>),
}

/// A subscription's type, for the reader task.
enum Inlet {
    Multi(Subscriber<Float64MultiArray>),
    Joint(Subscriber<JointState>),
}

/// A global ROS name: ROS resolves a relative one against the node's namespace, which is `/` here.
fn global(name: &str) -> String {
    if name.starts_with('/') {
        name.to_string()
    } else {
        format!("/{name}")
    }
}

/// One node on the master with its runtime, one publication and one subscription.
struct Node {
    master: String,
    /// Declared in drop order: tasks, then the ROS handles, then the runtime that runs them.
    tasks: Vec<tokio::task::JoinHandle<()>>,
    outlet: Option<Outlet>,
    handle: Option<NodeHandle>,
    runtime: Option<tokio::runtime::Runtime>,
    inbox: Arc<Inbox>,
    /// The subscribed topic, global.
    inbound: String,
    /// The published topic, global.
    outbound: String,
    sent: u32,
}

impl Node {
    /// Joins the master as `config.node`, publishing `publish` and subscribing to `subscribe`, within `timeout`.
    fn start(
        config: &Ros1Config,
        publish: &TopicLayout,
        subscribe: &TopicLayout,
        timeout: Duration,
    ) -> Result<Self, LinkError> {
        let master = config.master.clone();
        let unreachable = |reason: String| LinkError::Unreachable { what: format!("ROS 1 master {master}"), reason };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            // The node's XML-RPC server and the topics' sockets share two workers: enough for two topics.
            .worker_threads(2)
            .thread_name("moldy-ros1")
            .enable_all()
            .build()
            .map_err(|e| unreachable(format!("cannot start the ROS 1 runtime: {e}")))?;
        let outbound = global(&publish.topic);
        let inbound = global(&subscribe.topic);
        // The timer must be made inside the runtime, hence the outer `async`.
        let joined = runtime.block_on(async {
            tokio::time::timeout(timeout, async {
                let handle = NodeHandle::new(&config.master, &config.node).await?;
                let outlet = match publish.msg_type {
                    MsgType::Float64MultiArray => Outlet::Multi(handle.advertise(&outbound, QUEUE, false).await?),
                    MsgType::JointState => Outlet::Joint(handle.advertise(&outbound, QUEUE, false).await?),
                };
                let inlet = match subscribe.msg_type {
                    MsgType::Float64MultiArray => Inlet::Multi(handle.subscribe(&inbound, QUEUE).await?),
                    MsgType::JointState => Inlet::Joint(handle.subscribe(&inbound, QUEUE).await?),
                };
                Ok::<_, NodeError>((handle, outlet, inlet))
            })
            .await
        });
        let (handle, outlet, inlet) = match joined {
            Ok(Ok(joined)) => joined,
            Ok(Err(e)) => return Err(unreachable(e.to_string())),
            Err(_) => return Err(unreachable(format!("no answer within {:.1} s", timeout.as_secs_f64()))),
        };
        let inbox = Arc::new(Inbox::default());
        let reader = match inlet {
            Inlet::Multi(s) => runtime.spawn(read(s, inbox.clone(), inbound.clone())),
            Inlet::Joint(s) => runtime.spawn(read(s, inbox.clone(), inbound.clone())),
        };
        let watcher = runtime.spawn(watch_type(handle.clone(), inbox.clone(), inbound.clone(), subscribe.msg_type));
        let tasks = vec![reader, watcher];
        Ok(Self {
            master: config.master.clone(),
            tasks,
            outlet: Some(outlet),
            handle: Some(handle),
            runtime: Some(runtime),
            inbox,
            inbound,
            outbound,
            sent: 0,
        })
    }

    fn publish(&mut self, arrays: Arrays) -> Result<(), LinkError> {
        let (Some(outlet), Some(runtime)) = (&self.outlet, &self.runtime) else {
            return Err(LinkError::Lost { what: format!("ros1 {}", self.outbound), reason: "closed".into() });
        };
        self.sent = self.sent.wrapping_add(1);
        // `publish` only serializes and queues for the sockets' tasks: it completes without waiting on the network.
        let queued = match outlet {
            Outlet::Multi(p) => runtime.block_on(p.publish(&Float64MultiArray::from_arrays(arrays, self.sent))),
            Outlet::Joint(p) => runtime.block_on(p.publish(&JointState::from_arrays(arrays, self.sent))),
        };
        queued.map_err(|e| LinkError::Lost {
            what: format!("ros1 {} on {}", self.outbound, self.master),
            reason: e.to_string(),
        })
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
        if let Some(runtime) = self.runtime.take() {
            // The library unregisters from the master as its handles drop, by tasks on this runtime.
            let outlet = self.outlet.take();
            let handle = self.handle.take();
            runtime.block_on(async move {
                drop(outlet);
                drop(handle);
                tokio::task::yield_now().await;
            });
            runtime.shutdown_timeout(SHUTDOWN);
        }
    }
}

/// Takes each message of `subscriber` into `inbox` until the subscription ends.
async fn read<M: Wire>(mut subscriber: Subscriber<M>, inbox: Arc<Inbox>, topic: String) {
    loop {
        match subscriber.next().await {
            Some(Ok(message)) => {
                let received = Instant::now();
                inbox.put(Received { arrays: message.into_arrays(), received, unix: unix_now() });
            }
            Some(Err(e)) => {
                // The library keeps its error type private: its two kinds are a message that does not decode, and
                // older messages dropped for newer ones (a lag), which costs a link that wants the newest nothing.
                let reason = e.to_string();
                if reason.starts_with("serde_rosmsg") {
                    inbox.fail(LinkError::Malformed {
                        where_: format!("topic {topic}"),
                        reason: format!("a message does not decode as {}: {reason}", M::DESCRIPTION.ros_type_name),
                    });
                }
            }
            None => {
                inbox.lose("the subscription closed".into());
                return;
            }
        }
    }
}

/// Asks the master for `topic`'s type every [`TYPE_CHECK`] and reports, once per change, a type other than the
/// one this link reads: ROS 1 refuses those publishers' connections, and the library only logs the refusal.
async fn watch_type(handle: NodeHandle, inbox: Arc<Inbox>, topic: String, expected: MsgType) {
    let mut reported: Option<String> = None;
    let mut tick = tokio::time::interval(TYPE_CHECK);
    loop {
        tick.tick().await;
        // A master that does not answer now says nothing about the topic: the connections to publishers stand.
        let Ok(topics) = handle.list_topics().await else { continue };
        let Some(found) = topics.into_iter().find(|t| t.name == topic) else { continue };
        if found.type_name == expected.ros1_name() || found.type_name == "*" {
            reported = None;
        } else if reported.as_deref() != Some(found.type_name.as_str()) {
            inbox.fail(LinkError::Malformed {
                where_: format!("topic {topic}"),
                reason: format!(
                    "published as {}, but this link reads {}: ROS 1 refuses the connection (their MD5 sums differ), \
                     so no message from that publisher arrives",
                    found.type_name,
                    expected.ros1_name()
                ),
            });
            reported = Some(found.type_name);
        }
    }
}

/// moldy's side: states in on `state.topic`, commands out on `command.topic`.
pub struct Ros1Controller {
    node: Node,
    state: TopicLayout,
    command: TopicLayout,
}

impl Ros1Controller {
    /// Joins the master within `timeout`; a master that does not answer is [`LinkError::Unreachable`] naming it.
    pub fn connect(config: &Ros1Config, timeout: Duration) -> Result<Self, LinkError> {
        let node = Node::start(config, &config.command, &config.state, timeout)?;
        Ok(Self { node, state: config.state.clone(), command: config.command.clone() })
    }
}

impl ControllerLink for Ros1Controller {
    fn describe(&self) -> String {
        format!("ros1 {} ⇄ {} on {}", self.node.inbound, self.node.outbound, self.node.master)
    }

    fn next_state(&mut self, wait: Duration) -> Result<Option<StateMsg>, LinkError> {
        let what = format!("ros1 {}", self.node.inbound);
        let Some((message, seq)) = self.node.inbox.take(wait, &what)? else { return Ok(None) };
        let values = self.state.extract(&message.arrays)?;
        let stamp = match (self.state.header_stamp, message.arrays.stamp) {
            (true, Some(stamp)) => stamp,
            _ => message.unix,
        };
        Ok(Some(StateMsg { seq, stamp, received: message.received, values }))
    }

    fn send_command(&mut self, stamp: f64, values: &[f64]) -> Result<(), LinkError> {
        let arrays = self.command.fill(values, stamp);
        self.node.publish(arrays)
    }
}

/// The robot's side (the emulator): states out on `state.topic`, commands in on `command.topic`.
pub struct Ros1Robot {
    node: Node,
    state: TopicLayout,
    command: TopicLayout,
}

impl Ros1Robot {
    /// Joins the master within `timeout`; a master that does not answer is [`LinkError::Unreachable`] naming it.
    pub fn connect(config: &Ros1Config, timeout: Duration) -> Result<Self, LinkError> {
        let node = Node::start(config, &config.state, &config.command, timeout)?;
        Ok(Self { node, state: config.state.clone(), command: config.command.clone() })
    }
}

impl RobotLink for Ros1Robot {
    fn describe(&self) -> String {
        format!("ros1 {} ⇄ {} on {}", self.node.outbound, self.node.inbound, self.node.master)
    }

    /// The newest command; a JointState command's stamp is its header stamp (the controller sets it), a
    /// Float64MultiArray's the receive time.
    fn latest_command(&mut self) -> Result<Option<CommandMsg>, LinkError> {
        let what = format!("ros1 {}", self.node.inbound);
        let Some((message, _)) = self.node.inbox.take(Duration::ZERO, &what)? else { return Ok(None) };
        let values = self.command.extract(&message.arrays)?;
        let stamp = message.arrays.stamp.unwrap_or(message.unix);
        Ok(Some(CommandMsg { stamp, received: message.received, values }))
    }

    fn send_state(&mut self, stamp: f64, values: &[f64]) -> Result<(), LinkError> {
        let arrays = self.state.fill(values, stamp);
        self.node.publish(arrays)
    }
}

#[cfg(test)]
mod tests {
    //! The messages' own definitions; the link against a real master and rospy is tested in `tests/ros1.rs`.
    use super::*;

    #[test]
    fn md5_sums_follow_from_the_definitions_by_the_ros1_algorithm() {
        for (name, definition, md5) in [
            ("std_msgs/Float64MultiArray", msg::FLOAT64_MULTI_ARRAY_DEFINITION, msg::FLOAT64_MULTI_ARRAY_MD5),
            ("sensor_msgs/JointState", msg::JOINT_STATE_DEFINITION, msg::JOINT_STATE_MD5),
        ] {
            let computed = roslibrust_common::md5sum::from_message_definition(name, definition).expect("parses");
            assert_eq!(computed, md5, "{name}");
        }
        assert_eq!(Float64MultiArray::DESCRIPTION.md5sum, msg::FLOAT64_MULTI_ARRAY_MD5);
        assert_eq!(JointState::DESCRIPTION.ros_type_name, MsgType::JointState.ros1_name());
    }

    #[test]
    fn stamps_split_into_seconds_and_nanoseconds() {
        assert_eq!(Time::from_secs(1004.25), Time { secs: 1004, nsecs: 250_000_000 });
        assert_eq!(Time::from_secs(1.999_999_999_9), Time { secs: 2, nsecs: 0 });
        assert_eq!(Time::from_secs(-3.0), Time::default());
        assert_eq!(Time { secs: 7, nsecs: 500_000_000 }.as_secs(), 7.5);
    }
}
