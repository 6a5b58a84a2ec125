//! The ROS 1 link against a real ROS 1 graph: a `rosmaster` of each test's own on a free port, and rospy as the
//! robot (`tests/data/ros1_robot.py`), or the link's own robot side. States arrive and the newest wins, stamps and
//! names cross as ROS 1 lays them out, a malformed state or a publisher of the wrong type is reported, an
//! unreachable master within the connect timeout, and the round trip a control period pays is measured. Without
//! ROS 1 and rospy each test says so loudly (stderr and `$MOLDY_SKIP_LOG`), and fails where CI is set.
#![cfg(feature = "ros1")]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use moldy_kernels::isa::testing::skipped;
use moldy_links::ros1::{msg, Ros1Config, Ros1Controller, Ros1Robot};
use moldy_links::{unix_now, ControllerLink, LinkError, RobotLink, StateMsg, TopicLayout};

/// The Debian build with rospy; the `python3` on PATH may be another one without it.
const PYTHON: &str = "/usr/bin/python3";
const ROBOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/ros1_robot.py");
/// The product's promise: an unreachable master is reported within this.
const CONNECT: Duration = Duration::from_secs(5);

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
    let robot = Rospy::start(&master, &["--state-topic", "/r1/state", "--width", "3", "--count", "5", "--rate", "200"]);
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
    let robot = Rospy::start(&master, &["--state-topic", "/r2/joints", "--state-type", "jointstate", "--count", "1"]);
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
    moldy_links::sleep_until(at);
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
