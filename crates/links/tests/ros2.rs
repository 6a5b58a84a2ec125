//! The ROS 2 link over native DDS against Cyclone DDS (the stand-in robot `tests/data/ros2_dds_robot.py`, run by
//! the project's venv or `$MOLDY_PYTHON`), and against the link's own robot side: states arrive and the newest
//! wins, header stamps and names cross as ROS 2 lays them out, a short state is malformed naming topic and field,
//! commands reach the robot, and a robot that is not there is reported within the connect timeout. Each test runs
//! on a DDS domain of its own. Without Cyclone DDS a test says so loudly (stderr and `$MOLDY_SKIP_LOG`), and fails
//! where CI is set.
#![cfg(feature = "ros2")]

use std::io::{BufRead, BufReader, Write};
use std::net::IpAddr;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};
use std::sync::{mpsc, OnceLock};
use std::time::{Duration, Instant};

use moldy_kernels::isa::testing::skipped;
use moldy_links::ros2::{Ros2Config, Ros2Controller, Ros2Robot};
use moldy_links::{unix_now, ControllerLink, LinkError, MsgType, RobotLink, StateMsg, TopicLayout};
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
