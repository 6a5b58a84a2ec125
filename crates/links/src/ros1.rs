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
    use super::*;
    use std::io::{BufRead, BufReader, Read, Write};
    use std::net::{TcpListener, TcpStream};
    use std::process::{Child, Command, Stdio};
    use std::sync::{mpsc, OnceLock};

    /// The Debian build with rospy; the `python3` on PATH may be another one without it.
    const PYTHON: &str = "/usr/bin/python3";
    const ROBOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/ros1_robot.py");
    /// The product's promise: an unreachable master is reported within this.
    const CONNECT: Duration = Duration::from_secs(5);

    use moldy_kernels::isa::testing::skipped;

    /// roslibrust takes the address it advertises from the environment only (ROS_HOSTNAME, then ROS_IP): set
    /// loopback once, before any test's node starts, so the tests do not depend on this machine's host name.
    fn loopback_env() {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            std::env::set_var("ROS_HOSTNAME", "127.0.0.1");
            std::env::set_var("ROS_IP", "127.0.0.1");
        });
    }

    /// Why ROS 1 cannot be tested here, if it cannot.
    fn missing() -> Option<String> {
        static WHY: OnceLock<Option<String>> = OnceLock::new();
        WHY.get_or_init(|| {
            let on_path = std::env::var_os("PATH")
                .map(|p| std::env::split_paths(&p).any(|d| d.join("rosmaster").is_file()))
                .unwrap_or(false);
            if !on_path {
                return Some("no `rosmaster` on PATH (install ROS 1: roscore/rosmaster)".into());
            }
            let rospy = Command::new(PYTHON)
                .args(["-c", "import rospy, std_msgs.msg, sensor_msgs.msg"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status();
            match rospy {
                Ok(s) if s.success() => None,
                Ok(_) => Some(format!("{PYTHON} cannot import rospy, std_msgs and sensor_msgs")),
                Err(e) => Some(format!("cannot run {PYTHON}: {e}")),
            }
        })
        .clone()
    }

    /// True when ROS 1 and rospy are here; otherwise a loud skip, or a failure where CI is set.
    fn ros1_here(test: &str) -> bool {
        loopback_env();
        match missing() {
            None => true,
            Some(reason) if std::env::var_os("CI").is_some() => panic!("{test}: {reason}; CI is set, so it must run"),
            Some(reason) => {
                skipped(test, &reason);
                false
            }
        }
    }

    fn free_port() -> u16 {
        TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port()
    }

    /// Where a test's ROS 1 children keep their logs: one folder per master, removed with it.
    fn ros_home(port: u16) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("moldy-ros1-test-{port}"))
    }

    /// The environment a ROS 1 child needs: the master, loopback only, and logs out of the home directory.
    fn ros_env(cmd: &mut Command, port: u16) -> &mut Command {
        let home = ros_home(port);
        cmd.env("ROS_MASTER_URI", format!("http://127.0.0.1:{port}"))
            .env("ROS_IP", "127.0.0.1")
            .env("ROS_HOSTNAME", "127.0.0.1")
            .env("ROS_HOME", &home)
            .env("ROS_LOG_DIR", &home)
    }

    /// A master of the test's own on a free port, killed when the test ends however it ends.
    struct Master {
        child: Child,
        port: u16,
    }

    impl Master {
        fn start() -> Self {
            let port = free_port();
            let child = ros_env(&mut Command::new("rosmaster"), port)
                .args(["--core", "-p", &port.to_string()])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("rosmaster starts");
            let master = Self { child, port };
            let deadline = Instant::now() + Duration::from_secs(15);
            while !master.answers() {
                assert!(Instant::now() < deadline, "rosmaster on port {port} does not answer within 15 s");
                std::thread::sleep(Duration::from_millis(50));
            }
            master
        }

        fn uri(&self) -> String {
            format!("http://127.0.0.1:{}", self.port)
        }

        /// Whether the master answers an XML-RPC `getPid` with success.
        fn answers(&self) -> bool {
            let body = "<?xml version=\"1.0\"?><methodCall><methodName>getPid</methodName><params>\
                        <param><value><string>/probe</string></value></param></params></methodCall>";
            let ask = || -> std::io::Result<String> {
                let addr = std::net::SocketAddr::from(([127, 0, 0, 1], self.port));
                let mut s = TcpStream::connect_timeout(&addr, Duration::from_millis(200))?;
                s.set_read_timeout(Some(Duration::from_millis(500)))?;
                write!(s, "POST / HTTP/1.0\r\nContent-Type: text/xml\r\nContent-Length: {}\r\n\r\n{body}", body.len())?;
                let mut answer = String::new();
                s.read_to_string(&mut answer)?;
                Ok(answer)
            };
            ask().map(|a| a.contains("<int>1</int>")).unwrap_or(false)
        }
    }

    impl Drop for Master {
        fn drop(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
            // The test's children were declared after the master and are gone by now; their logs go with it.
            let _ = std::fs::remove_dir_all(ros_home(self.port));
        }
    }

    /// The rospy stand-in, its stdout's JSON lines on a channel, killed when the test ends.
    struct Rospy {
        child: Child,
        lines: mpsc::Receiver<serde_json::Value>,
        stderr: Arc<Mutex<String>>,
    }

    impl Rospy {
        fn start(master: &Master, args: &[&str]) -> Self {
            let mut child = ros_env(&mut Command::new(PYTHON), master.port)
                .arg(ROBOT)
                .args(args)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("the rospy stand-in starts");
            let (tx, lines) = mpsc::channel();
            let out = child.stdout.take().expect("stdout");
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines().map_while(Result::ok) {
                    let v = serde_json::from_str(&line).unwrap_or_else(|e| panic!("not JSON: {line}: {e}"));
                    if tx.send(v).is_err() {
                        return;
                    }
                }
            });
            let stderr = Arc::new(Mutex::new(String::new()));
            let (err, sink) = (child.stderr.take().expect("stderr"), stderr.clone());
            std::thread::spawn(move || {
                for line in BufReader::new(err).lines().map_while(Result::ok) {
                    let mut s = sink.lock().unwrap_or_else(|p| p.into_inner());
                    s.push_str(&line);
                    s.push('\n');
                }
            });
            Self { child, lines, stderr }
        }

        /// The next report of kind `event`, within `within`.
        fn expect(&self, event: &str, within: Duration) -> serde_json::Value {
            let deadline = Instant::now() + within;
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match self.lines.recv_timeout(left) {
                    Ok(v) if v["event"] == event => return v,
                    Ok(v) if v["event"] == "timeout" => panic!("rospy gave up: {v}\n{}", self.stderr()),
                    Ok(_) => {}
                    Err(_) => panic!("no `{event}` from rospy within {within:?}; its stderr:\n{}", self.stderr()),
                }
            }
        }

        fn stderr(&self) -> String {
            self.stderr.lock().unwrap_or_else(|p| p.into_inner()).clone()
        }
    }

    impl Drop for Rospy {
        fn drop(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    fn names(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("j{i}")).collect()
    }

    fn layout(topic: &str, msg: &str, fields: &[&str], header_stamp: bool) -> TopicLayout {
        let fields: Vec<String> = fields.iter().map(|f| f.to_string()).collect();
        TopicLayout::new(topic, msg, &fields, &names(fields.len()), header_stamp).expect("layout")
    }

    fn config(master: &Master, node: &str, state: TopicLayout, command: TopicLayout) -> Ros1Config {
        Ros1Config { master: master.uri(), node: node.into(), state, command }
    }

    /// The next state within `within`, failing the test on an error or on none.
    fn state_within(link: &mut dyn ControllerLink, within: Duration) -> StateMsg {
        link.next_state(within).expect("no link error").unwrap_or_else(|| panic!("no state within {within:?}"))
    }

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

    #[test]
    fn md5_sums_match_what_rospy_reports() {
        if !ros1_here("ros1::md5_sums_match_what_rospy_reports") {
            return;
        }
        let out = Command::new(PYTHON).args([ROBOT, "--md5"]).output().expect("runs");
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON line");
        assert_eq!(v["std_msgs/Float64MultiArray"], msg::FLOAT64_MULTI_ARRAY_MD5);
        assert_eq!(v["sensor_msgs/JointState"], msg::JOINT_STATE_MD5);
    }

    #[test]
    fn an_unreachable_master_is_reported_within_5_s_naming_it() {
        loopback_env();
        // Nobody on the port (refused at once), and a listener that never answers (only the timeout ends it).
        let silent = TcpListener::bind("127.0.0.1:0").expect("bind");
        let uris = [format!("http://127.0.0.1:{}", free_port()), format!("http://{}", silent.local_addr().unwrap())];
        for uri in uris {
            let cfg = Ros1Config {
                master: uri.clone(),
                node: "moldy_unreachable".into(),
                state: TopicLayout::data_array("/s", &names(1)),
                command: TopicLayout::data_array("/c", &names(1)),
            };
            let t0 = Instant::now();
            match Ros1Controller::connect(&cfg, CONNECT) {
                Err(LinkError::Unreachable { what, reason }) => {
                    assert!(what.contains(&uri), "{what}");
                    assert!(!reason.is_empty());
                }
                Err(other) => panic!("{uri}: expected Unreachable, got {other:?}"),
                Ok(_) => panic!("{uri}: connected to no master"),
            }
            let took = t0.elapsed();
            assert!(took < CONNECT + Duration::from_millis(500), "{uri}: took {took:?}");
        }
    }

    #[test]
    fn rospy_float64multiarray_states_arrive_and_the_newest_wins() {
        if !ros1_here("ros1::rospy_float64multiarray_states_arrive_and_the_newest_wins") {
            return;
        }
        let master = Master::start();
        let cfg = config(
            &master,
            "moldy_newest",
            layout("/r1/state", "std_msgs/Float64MultiArray", &["data[1]", "data[0]"], false),
            TopicLayout::data_array("/r1/cmd", &names(1)),
        );
        let mut ctl = Ros1Controller::connect(&cfg, CONNECT).expect("connects");
        assert_eq!(ctl.next_state(Duration::from_millis(50)).expect("no error"), None);
        let robot =
            Rospy::start(&master, &["--state-topic", "/r1/state", "--width", "3", "--count", "5", "--rate", "200"]);
        robot.expect("ready", Duration::from_secs(15));
        robot.expect("published", Duration::from_secs(10));
        // All five have arrived once the fifth is in the slot: wait for it, then the slot holds only it.
        let deadline = Instant::now() + Duration::from_secs(2);
        let s = loop {
            std::thread::sleep(Duration::from_millis(100));
            let s = state_within(&mut ctl, Duration::from_secs(1));
            if s.seq == 5 || Instant::now() > deadline {
                break s;
            }
        };
        // State 4 is 40, 41, 42; the layout takes data[1] then data[0].
        assert_eq!((s.seq, s.values.clone()), (5, vec![41.0, 40.0]));
        assert!((s.stamp - unix_now()).abs() < 5.0, "a Float64MultiArray is stamped on receipt: {}", s.stamp);
        assert_eq!(ctl.next_state(Duration::from_millis(50)).expect("no error"), None, "older states were dropped");
    }

    #[test]
    fn a_jointstate_state_carries_its_header_stamp() {
        if !ros1_here("ros1::a_jointstate_state_carries_its_header_stamp") {
            return;
        }
        let master = Master::start();
        let state = layout("/r2/joints", "sensor_msgs/JointState", &["position[1]", "velocity[0]"], true);
        let cfg = config(&master, "moldy_joints", state, TopicLayout::data_array("/r2/cmd", &names(1)));
        let mut ctl = Ros1Controller::connect(&cfg, CONNECT).expect("connects");
        let robot =
            Rospy::start(&master, &["--state-topic", "/r2/joints", "--state-type", "jointstate", "--count", "1"]);
        robot.expect("ready", Duration::from_secs(15));
        let s = state_within(&mut ctl, Duration::from_secs(5));
        assert_eq!(s.values, vec![1.0, -0.0]);
        assert_eq!(s.stamp, 1000.25);
    }

    #[test]
    fn a_state_too_short_for_the_layout_is_malformed_naming_topic_and_field() {
        if !ros1_here("ros1::a_state_too_short_for_the_layout_is_malformed_naming_topic_and_field") {
            return;
        }
        let master = Master::start();
        let state = layout("/r3/state", "std_msgs/Float64MultiArray", &["data[0]", "data[1]", "data[2]"], false);
        let cfg = config(&master, "moldy_short", state, TopicLayout::data_array("/r3/cmd", &names(1)));
        let mut ctl = Ros1Controller::connect(&cfg, CONNECT).expect("connects");
        let robot = Rospy::start(&master, &["--state-topic", "/r3/state", "--width", "2", "--count", "1"]);
        robot.expect("ready", Duration::from_secs(15));
        match ctl.next_state(Duration::from_secs(5)) {
            Err(LinkError::Malformed { where_, reason }) => {
                assert_eq!(where_, "topic /r3/state field data[2]");
                assert!(reason.contains("has 2 values"), "{reason}");
            }
            other => panic!("expected Malformed, got {other:?}"),
        }
    }

    #[test]
    fn a_publisher_of_the_wrong_type_is_reported_once_and_delivers_nothing() {
        if !ros1_here("ros1::a_publisher_of_the_wrong_type_is_reported_once_and_delivers_nothing") {
            return;
        }
        let master = Master::start();
        let cfg = config(
            &master,
            "moldy_wrong",
            TopicLayout::data_array("/r4/state", &names(2)),
            TopicLayout::data_array("/r4/cmd", &names(1)),
        );
        let mut ctl = Ros1Controller::connect(&cfg, CONNECT).expect("connects");
        let robot = Rospy::start(
            &master,
            &["--state-topic", "/r4/state", "--state-type", "string", "--no-wait", "--count", "100", "--rate", "50"],
        );
        robot.expect("ready", Duration::from_secs(15));
        match ctl.next_state(Duration::from_secs(5)) {
            Err(LinkError::Malformed { where_, reason }) => {
                assert_eq!(where_, "topic /r4/state");
                assert!(reason.contains("std_msgs/String"), "{reason}");
                assert!(reason.contains("std_msgs/Float64MultiArray"), "{reason}");
            }
            other => panic!("expected Malformed for the wrong type, got {other:?}"),
        }
        // ROS 1 refuses the connection: while the String publisher keeps publishing, no state arrives, and the
        // mismatch is not reported again.
        let until = Instant::now() + Duration::from_millis(1500);
        while Instant::now() < until {
            assert_eq!(ctl.next_state(Duration::from_millis(250)).expect("reported once"), None);
        }
    }

    #[test]
    fn commands_reach_rospy_as_float64multiarray() {
        if !ros1_here("ros1::commands_reach_rospy_as_float64multiarray") {
            return;
        }
        let master = Master::start();
        let command = layout("/r5/cmd", "std_msgs/Float64MultiArray", &["data[2]", "data[0]"], false);
        let cfg = config(&master, "moldy_cmd", TopicLayout::data_array("/r5/state", &names(1)), command);
        let mut ctl = Ros1Controller::connect(&cfg, CONNECT).expect("connects");
        let robot = Rospy::start(&master, &["--command-topic", "/r5/cmd"]);
        robot.expect("ready", Duration::from_secs(15));
        let c = send_until_echoed(&mut ctl, &robot, 12.5, &[1.5, -2.25]);
        assert_eq!(c["type"], "std_msgs/Float64MultiArray");
        assert_eq!(c["data"], serde_json::json!([-2.25, 0.0, 1.5]));
        assert_eq!(c["dims"], 0);
    }

    #[test]
    fn commands_reach_rospy_as_jointstate_with_names_and_header_stamp() {
        if !ros1_here("ros1::commands_reach_rospy_as_jointstate_with_names_and_header_stamp") {
            return;
        }
        let master = Master::start();
        let command = layout("/r6/cmd", "sensor_msgs/JointState", &["effort[1]", "position[0]"], false);
        let cfg = config(&master, "moldy_jcmd", TopicLayout::data_array("/r6/state", &names(1)), command);
        let mut ctl = Ros1Controller::connect(&cfg, CONNECT).expect("connects");
        let robot = Rospy::start(&master, &["--command-topic", "/r6/cmd", "--command-type", "jointstate"]);
        robot.expect("ready", Duration::from_secs(15));
        let c = send_until_echoed(&mut ctl, &robot, 1234.5, &[3.0, 4.0]);
        assert_eq!(c["type"], "sensor_msgs/JointState");
        assert_eq!(c["name"], serde_json::json!(["j0", "j1"]));
        assert_eq!(c["position"], serde_json::json!([4.0, 0.0]));
        assert_eq!(c["effort"], serde_json::json!([0.0, 3.0]));
        assert_eq!(c["velocity"], serde_json::json!([]));
        assert_eq!((c["secs"].as_u64(), c["nsecs"].as_u64()), (Some(1234), Some(500_000_000)));
    }

    /// Sends one command every 20 ms until rospy reports one (its subscription may not be wired the instant
    /// it says ready), at most 100 times.
    fn send_until_echoed(ctl: &mut Ros1Controller, robot: &Rospy, stamp: f64, values: &[f64]) -> serde_json::Value {
        for _ in 0..100 {
            ctl.send_command(stamp, values).expect("sends");
            if let Ok(v) = robot.lines.recv_timeout(Duration::from_millis(20)) {
                if v["event"] == "command" {
                    return v;
                }
            }
        }
        panic!("rospy reported no command within 100 sends; its stderr:\n{}", robot.stderr());
    }

    /// Round-trip times of `n` commands, each answered by a state carrying its value, paced at 100 Hz.
    fn round_trips(ctl: &mut Ros1Controller, mut answer: impl FnMut(), n: usize) -> Vec<Duration> {
        let mut rtts = Vec::with_capacity(n);
        let mut k = 0.0;
        let deadline = Instant::now() + Duration::from_secs(20);
        while rtts.len() < n && Instant::now() < deadline {
            k += 1.0;
            let t0 = Instant::now();
            ctl.send_command(0.0, &[k]).expect("sends");
            let until = t0 + Duration::from_millis(500);
            while Instant::now() < until {
                answer();
                match ctl.next_state(Duration::from_millis(1)).expect("no error") {
                    Some(s) if s.values == [k] => {
                        rtts.push(t0.elapsed());
                        break;
                    }
                    _ => {}
                }
            }
            sleep_until_next(t0 + Duration::from_millis(10));
        }
        rtts
    }

    fn sleep_until_next(at: Instant) {
        crate::sleep_until(at);
    }

    fn report(what: &str, rtts: &mut [Duration]) -> Duration {
        rtts.sort();
        let at = |q: f64| rtts[((rtts.len() - 1) as f64 * q) as usize];
        eprintln!(
            "{what}: {} round trips, median {:?}, p90 {:?}, p99 {:?}, max {:?}",
            rtts.len(),
            at(0.5),
            at(0.9),
            at(0.99),
            rtts[rtts.len() - 1]
        );
        at(0.5)
    }

    #[test]
    fn robot_and_controller_meet_through_the_master() {
        if !ros1_here("ros1::robot_and_controller_meet_through_the_master") {
            return;
        }
        let master = Master::start();
        let state = layout("/r7/joints", "sensor_msgs/JointState", &["position[0]"], true);
        let command = TopicLayout::data_array("/r7/cmd", &names(1));
        let mut ctl = Ros1Controller::connect(&config(&master, "moldy_ctl", state.clone(), command.clone()), CONNECT)
            .expect("controller");
        let mut robot = Ros1Robot::connect(&config(&master, "moldy_emulator", state, command), CONNECT).expect("robot");
        assert_eq!(robot.latest_command().expect("nothing yet"), None);
        // Publishers drop messages until a subscriber is connected: repeat until the first arrives, bounded.
        let mut got = None;
        for _ in 0..200 {
            robot.send_state(77.5, &[0.125]).expect("sends");
            got = ctl.next_state(Duration::from_millis(20)).expect("no error");
            if got.is_some() {
                break;
            }
        }
        let s = got.expect("a state within 4 s");
        assert_eq!((s.stamp, s.values), (77.5, vec![0.125]));
        let mut c = None;
        for _ in 0..200 {
            ctl.send_command(78.0, &[-1.0]).expect("sends");
            std::thread::sleep(Duration::from_millis(20));
            c = robot.latest_command().expect("no error");
            if c.is_some() {
                break;
            }
        }
        let c = c.expect("a command within 4 s");
        assert_eq!(c.values, vec![-1.0]);
        assert!((c.stamp - unix_now()).abs() < 5.0, "a Float64MultiArray command is stamped on receipt");
        // The round trip the control loop sees: command out, the emulator answers with a state carrying it.
        let mut rtts = round_trips(
            &mut ctl,
            || {
                if let Ok(Some(c)) = robot.latest_command() {
                    robot.send_state(c.stamp, &c.values).expect("sends");
                }
            },
            200,
        );
        assert!(rtts.len() >= 190, "{} of 200 round trips completed", rtts.len());
        let median = report("ros1 Ros1Robot ⇄ Ros1Controller", &mut rtts);
        assert!(median < Duration::from_millis(50), "median round trip {median:?}");
    }

    #[test]
    fn round_trip_through_rospy_is_measured() {
        if !ros1_here("ros1::round_trip_through_rospy_is_measured") {
            return;
        }
        let master = Master::start();
        let cfg = config(
            &master,
            "moldy_rtt",
            TopicLayout::data_array("/r8/state", &names(1)),
            TopicLayout::data_array("/r8/cmd", &names(1)),
        );
        let mut ctl = Ros1Controller::connect(&cfg, CONNECT).expect("connects");
        let robot = Rospy::start(&master, &["--state-topic", "/r8/state", "--command-topic", "/r8/cmd", "--echo"]);
        robot.expect("ready", Duration::from_secs(15));
        // Wire-up: rospy's subscription may lag its `ready` by a moment.
        let _ = round_trips(&mut ctl, || {}, 5);
        let mut rtts = round_trips(&mut ctl, || {}, 200);
        assert!(rtts.len() >= 190, "{} of 200 round trips completed; rospy:\n{}", rtts.len(), robot.stderr());
        let median = report("ros1 rospy echo ⇄ Ros1Controller", &mut rtts);
        assert!(median < Duration::from_millis(50), "median round trip {median:?}");
    }
}
