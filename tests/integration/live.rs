//! Live control through the command line: `moldy emulate` (or a stand-in robot) behind the link, `moldy live` on
//! the other side, each test on its own loopback ports and in its own scratch directory. The PID and NEMPC over
//! UDP and ROS 1, the watchdog, SIGTERM, a vanished robot, and the sessions recorded as MCAP.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::*;

/// Two distinct free loopback UDP ports (bound together, then let go): moldy's and the robot's.
fn free_ports() -> (u16, u16) {
    let bind = || std::net::UdpSocket::bind("127.0.0.1:0").expect("a free port");
    let (a, b) = (bind(), bind());
    let port = |s: &std::net::UdpSocket| s.local_addr().expect("bound").port();
    (port(&a), port(&b))
}

/// `moldy live` (`live` args) in `dir` with `moldy emulate` (`emulate` args) started 0.3 s after it: the emulated
/// pendulum falls under the safe zero torque from the moment it starts, so live control waits for it rather than
/// the other way round, however slowly either binary starts. The live run, and the emulator.
fn live_against_emulator(
    dir: &Path,
    live: &[&str],
    emulate: &[&str],
    envs: &[(&str, String)],
    limit: std::time::Duration,
) -> (Run, Killed) {
    std::thread::scope(|scope| {
        let run = scope.spawn(|| moldy_within(dir, live, envs, limit));
        std::thread::sleep(seconds(0.3));
        let emulator = spawn_moldy(dir, "emulator.log", emulate, envs);
        (run.join().unwrap(), emulator)
    })
}

/// A UDP link: moldy listens on `listen`, the robot on `robot`.
fn udp_link(listen: u16, robot: u16) -> String {
    format!("{{kind: udp, listen: \"127.0.0.1:{listen}\", robot: \"127.0.0.1:{robot}\"}}")
}

/// The upright pendulum held at 0 by a fixed PID for 2 s at 50 Hz over `link`, with short holds; `live_extra` adds
/// lines under `live:` (indented two spaces).
fn live_spec(link: &str, live_extra: &str) -> String {
    format!(
        "name: livependulum\nplant: {{kind: pendulum}}\ndata: {{source: simulate, samples: 100}}\ncontrol:\n  \
         rate: 50\n  duration: 2\n  states: [theta]\n  reference: {{kind: steps, points: [[0.0]], hold: 2.0}}\n  \
         pid: {{tune: false, kp: 20, ki: 0, kd: 2}}\nlive:\n  link: {link}\n  connect_timeout: 5\n  \
         stale_periods: 10\n  hold_start: 0.2\n  hold_end: 0.2\n{live_extra}"
    )
}

/// An empty results database under `dir/out`, as a study leaves it: live trials are recorded into an existing one.
fn empty_results(dir: &Path) {
    moldy::store::Store::open(dir.join("out/moldy.sqlite")).expect("a new results database");
}

/// The one MCAP file of live sessions under `dir/out/live`.
fn live_mcap(dir: &Path) -> PathBuf {
    let files = Scratch::files_under(&dir.join("out/live"));
    assert_eq!(files.len(), 1, "one session file: {files:?}");
    assert_eq!(files[0].extension().and_then(|e| e.to_str()), Some("mcap"), "{files:?}");
    files[0].clone()
}

/// A number in `line` after `before`, up to the next space or comma.
fn number_after(line: &str, before: &str) -> f64 {
    let rest = line.split(before).nth(1).unwrap_or_else(|| panic!("no `{before}` in `{line}`"));
    let text: String = rest.chars().take_while(|c| c.is_ascii_digit() || matches!(c, '.' | '-')).collect();
    text.parse().unwrap_or_else(|_| panic!("no number after `{before}` in `{line}`"))
}

/// The line of `text` that starts with `start`.
fn line_starting<'a>(text: &'a str, start: &str) -> &'a str {
    text.lines().find(|l| l.starts_with(start)).unwrap_or_else(|| panic!("no line starting `{start}` in:\n{text}"))
}

/// Reads a bare `.mcap` with rosbags' AnyReader, decoding every message: per topic, its count and its messages'
/// lengths of `data`.
const ROSBAGS_COUNT: &str = r#"
import sys
from pathlib import Path
from rosbags.highlevel import AnyReader

topics = {}
with AnyReader([Path(sys.argv[1])]) as reader:
    for c, t, raw in reader.messages():
        m = reader.deserialize(raw, c.msgtype)
        count, lengths = topics.setdefault(c.topic, [0, set()])
        topics[c.topic][0] += 1
        lengths.add(len(m.data))
for topic, (count, lengths) in sorted(topics.items()):
    print(topic, count, *sorted(lengths))
"#;

/// Per topic of an MCAP file, as the Python `rosbags` package reads it: its message count and the lengths of its
/// arrays; or why rosbags cannot be run here.
fn rosbags_counts(mcap: &Path) -> Result<Vec<String>, String> {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    let probe = Command::new(&python).args(["-c", "import rosbags.highlevel"]).output();
    match probe {
        Err(e) => return Err(format!("cannot run {}: {e}", python.display())),
        Ok(o) if !o.status.success() => {
            return Err(format!("{} has no rosbags: {}", python.display(), String::from_utf8_lossy(&o.stderr).trim()))
        }
        Ok(_) => {}
    }
    let out = Command::new(&python).args(["-c", ROSBAGS_COUNT]).arg(mcap).output().expect("python runs");
    assert!(out.status.success(), "rosbags cannot read {}: {}", mcap.display(), String::from_utf8_lossy(&out.stderr));
    Ok(String::from_utf8_lossy(&out.stdout).lines().map(str::to_string).collect())
}

#[test]
fn live_pid_over_udp_controls_the_emulated_pendulum_and_records_the_session() {
    const TEST: &str = "live::live_pid_over_udp_controls_the_emulated_pendulum_and_records_the_session";
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    dir.write("spec.yaml", &live_spec(&udp_link(listen, robot), ""));
    empty_results(&dir.0);
    let start = std::time::Instant::now();
    let live = ["live", "spec.yaml", "--pid", "--results", "out"];
    let emulate = ["emulate", "spec.yaml", "--duration", "12"];
    let (run, _emulator) = live_against_emulator(&dir.0, &live, &emulate, &[], seconds(30.0));
    let log = std::fs::read_to_string(dir.0.join("emulator.log")).unwrap();
    assert_eq!(run.code, 0, "{}\n{}\nemulator:\n{log}", run.stdout, run.stderr);
    assert!(start.elapsed() < seconds(12.0), "2.4 s of holds and control took {:?}", start.elapsed());
    // The report: periods and misses, the IAE of a pendulum held near upright from 0.1 rad, the latency.
    let head = line_starting(&run.stdout, "pid over udp 127.0.0.1:");
    assert!(head.contains(&format!("127.0.0.1:{listen} ⇄ 127.0.0.1:{robot}: 100 periods at 50 Hz")), "{head}");
    let misses = number_after(head, "50 Hz, ");
    assert!(misses <= 5.0, "a PID solves in microseconds, yet {misses} of 100 deadlines were missed: {head}");
    let iae = number_after(line_starting(&run.stdout, "IAE "), "IAE ");
    // Σ|θ| over the 100 periods: about 1.2 as θ settles from 0.1 rad (more on a loaded machine); a fallen pendulum
    // scores hundreds.
    assert!(iae.is_finite() && iae > 0.1 && iae < 10.0, "IAE {iae}:\n{}", run.stdout);
    let latency = line_starting(&run.stdout, "latency state → command: p50 ");
    let p99 = number_after(latency, "p99 ");
    assert!(p99 < 40.0, "the PID's command within two 20 ms periods of its state: {latency}");
    assert!(!run.stdout.contains("STOPPED"), "{}", run.stdout);
    // Recorded: one live PID trial and nothing else; the session file under out/live.
    let iae_rows = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(iae_rows.code, 0, "{}", iae_rows.stderr);
    let rows: Vec<&str> = iae_rows.stdout.lines().skip(1).collect();
    assert_eq!(rows.len(), 1, "{}", iae_rows.stdout);
    let cells: Vec<&str> = rows[0].split(',').collect();
    assert_eq!(&cells[..5], ["live pid", "", "", "1", "0"], "method, level, models, n, fail: {}", rows[0]);
    let table = moldy_in(&dir.0, &["query", "iae", "--results", "out"]);
    assert_eq!(table.code, 0, "{}", table.stderr);
    // Piped, the table is never wrapped: the trial's row is one line, its method whole at the start.
    assert!(table.stdout.lines().any(|l| l.starts_with("live pid ")), "{}", table.stdout);
    assert_eq!(db(&dir.0, "SELECT kind, state FROM jobs"), ["live,done"]);
    assert_eq!(db(&dir.0, "SELECT controller, state, steps FROM control_trials"), ["pid,ok,100"]);
    assert_eq!(db(&dir.0, "SELECT name, row_count FROM trajectories ORDER BY name"), ["live,101", "tracking,101"]);
    let mcap = live_mcap(&dir.0);
    let recorded = line_starting(&run.stdout, "recorded: out/live/");
    assert!(recorded.ends_with("(404 messages)"), "4 topics × 101 ticks: {recorded}");
    assert!(run.stdout.contains("recorded: job `live/pid/"), "{}", run.stdout);
    // moldy's own reader: each topic once per tick; the pendulum stayed up, the commands within the torque bounds.
    let topics: Vec<(String, u64)> = moldy_recordings::bag::topics(&mcap)
        .unwrap()
        .into_iter()
        .map(|t| {
            assert_eq!(t.type_name, "std_msgs/msg/Float64MultiArray", "{t:?}");
            (t.topic, t.messages)
        })
        .collect();
    let expected: Vec<(String, u64)> =
        ["/moldy/command", "/moldy/reference", "/moldy/state", "/moldy/timing"].map(|t| (t.to_string(), 101)).to_vec();
    assert_eq!(topics, expected);
    use moldy_recordings::bag::FieldRequest;
    let series = moldy_recordings::bag::read_fields(
        &mcap,
        &[FieldRequest::new("/moldy/state", "data[1]"), FieldRequest::new("/moldy/command", "data[0]")],
    )
    .unwrap();
    assert_eq!(series[0].v.len(), 101);
    // The emulated pendulum starts at 0.1 rad, and falls a little under the safe zero torque of the start's hold.
    assert!((0.1..0.3).contains(&series[0].v[0]), "{:?}", &series[0].v[..3]);
    assert!(series[0].v.iter().all(|theta| theta.abs() < 0.5), "upright throughout: {:?}", series[0].v);
    assert!(series[1].v.iter().all(|u| (-2.0..=2.0).contains(u)), "{:?}", series[1].v);
    assert!(series[1].v.iter().any(|u| *u != 0.0), "the PID acted: {:?}", series[1].v);
    // And a third party's reader, rosbags, sees the same.
    match rosbags_counts(&mcap) {
        Ok(counts) => assert_eq!(
            counts,
            ["/moldy/command 101 1", "/moldy/reference 101 1", "/moldy/state 101 2", "/moldy/timing 101 4"],
            "rosbags' reading of {}",
            mcap.display()
        ),
        Err(reason) => skipped(TEST, &reason),
    }
}

#[test]
fn live_stops_with_the_safe_command_when_the_emulator_goes_away_and_records_a_failed_trial() {
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    // Six seconds of control asked for, the robot gone after about two; the watchdog allows 3 periods (60 ms).
    let spec = live_spec(&udp_link(listen, robot), "")
        .replace("stale_periods: 10", "stale_periods: 3")
        .replace("duration: 2\n", "duration: 6\n");
    dir.write("spec.yaml", &spec);
    empty_results(&dir.0);
    // moldy live waits for the robot first, so that the emulator's 2.5 s all fall in its session.
    let live = ["live", "spec.yaml", "--pid", "--results", "out"];
    let emulate = ["emulate", "spec.yaml", "--duration", "2.5"];
    let (run, mut emulator) = live_against_emulator(&dir.0, &live, &emulate, &[], seconds(30.0));
    let log = std::fs::read_to_string(dir.0.join("emulator.log")).unwrap();
    assert_eq!(run.code, 1, "{}\n{}\nemulator:\n{log}", run.stdout, run.stderr);
    assert_eq!(emulator.wait_for(seconds(5.0)), Some(0), "{log}");
    let stopped = line_starting(&run.stdout, "STOPPED at period ");
    assert!(
        stopped.contains("stale state: none fresh for") && stopped.contains("the safe command was sent"),
        "{stopped}"
    );
    let period = number_after(stopped, "STOPPED at period ");
    assert!((20.0..290.0).contains(&period), "stopped while the 300 periods ran, at {period}");
    // Recorded as a failed trial of the live job, the reason with it, and the session written up to the stop.
    let rows = db(
        &dir.0,
        "SELECT j.kind, j.state, c.controller, c.state, c.error FROM control_trials c JOIN jobs j ON j.key = c.job_key",
    );
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert!(rows[0].starts_with("live,done,pid,failed,") && rows[0].contains("stale state"), "{rows:?}");
    let iae = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(iae.code, 0, "{}", iae.stderr);
    let row = line_starting(&iae.stdout, "live pid,");
    assert!(row.starts_with("live pid,,,0,1,"), "no successful trial, one failed: {row}");
    let states = moldy_recordings::bag::topics(&live_mcap(&dir.0)).unwrap();
    assert!(
        states.iter().all(|t| t.messages as f64 == period + 1.0),
        "one message per tick up to the stop: {states:?}"
    );
}

/// The Python that runs the stand-in robot (only the standard library).
fn python() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    [PathBuf::from("/usr/bin/python3"), venv].into_iter().find(|p| p.is_file()).unwrap_or_else(|| "python3".into())
}

#[test]
fn the_watchdog_stops_a_silent_a_wild_and_a_malformed_robot_and_leaves_it_the_safe_command() {
    // The stand-in sends [θ̇, θ] = [0, 0.05] every 10 ms and misbehaves after 20 commands (the 10 of the hold, then
    // 10 periods of control). The safe command, 0.5 N·m, is one the PID never sends for θ = 0.05.
    let cases: &[(&str, &[&str])] = &[
        ("silence", &["stale state: none fresh for", "(the watchdog allows 3 periods)"]),
        ("bounds", &["state `theta` = 5 is out of its bounds [-3.14159", "(with the margin)"]),
        ("length", &["link: state datagram from 127.0.0.1:", "carries 1 values, the spec declares 2"]),
    ];
    for (fault, expected) in cases {
        let dir = Scratch::new();
        let (listen, robot) = free_ports();
        let spec = live_spec(&udp_link(listen, robot), "  safe_command: [0.5]\n")
            .replace("stale_periods: 10", "stale_periods: 3")
            .replace("duration: 2\n", "duration: 4\n");
        dir.write("spec.yaml", &spec);
        empty_results(&dir.0);
        let commands = dir.0.join("commands.csv");
        let mut stand_in = Killed(
            Command::new(python())
                .arg(fixture("udp_robot.py"))
                .args(["--bind", &robot.to_string(), "--controller", &listen.to_string(), "--state", "0", "0.05"])
                .args(["--fault", fault, "--commands"])
                .arg(&commands)
                .args(["--linger", "0.8", "--limit", "20"])
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("the stand-in starts"),
        );
        let run = moldy_within(&dir.0, &["live", "spec.yaml", "--pid", "--results", "out"], &[], seconds(30.0));
        assert_eq!(run.code, 1, "{fault}: {}\n{}", run.stdout, run.stderr);
        let stopped = line_starting(&run.stdout, "STOPPED at period ");
        for e in *expected {
            assert!(stopped.contains(e), "{fault}: expected {e:?} in {stopped}");
        }
        assert!(stopped.ends_with("; the safe command was sent"), "{fault}: {stopped}");
        // Stopped at once: the fault came 10 periods into control (of 200).
        let period = number_after(stopped, "STOPPED at period ");
        assert!((8.0..=40.0).contains(&period), "{fault}: {stopped}");
        let code = stand_in.wait_for(seconds(10.0));
        let stderr = stand_in.0.stderr.take().map(|mut e| {
            let mut s = String::new();
            std::io::Read::read_to_string(&mut e, &mut s).unwrap();
            s
        });
        assert_eq!(code, Some(0), "{fault}: the stand-in: {stderr:?}");
        let received: Vec<Vec<f64>> = std::fs::read_to_string(&commands)
            .unwrap()
            .lines()
            .map(|l| l.split(',').map(|v| v.parse().expect("a command value")).collect())
            .collect();
        assert!(received.iter().all(|c| c.len() == 1), "{fault}: {received:?}");
        let values: Vec<f64> = received.iter().map(|c| c[0]).collect();
        // The hold's safe commands, the PID's (−kp θ = −1 N·m), and after the stop the safe command to the end.
        assert_eq!(values[..10], [0.5; 10], "{fault}: the start's hold: {values:?}");
        assert!(values.iter().any(|&u| (u + 1.0).abs() < 0.1), "{fault}: the PID acted: {values:?}");
        let last_pid = values.iter().rposition(|&u| u != 0.5).unwrap();
        assert!(values[last_pid + 1..].len() >= 10, "{fault}: the end's hold: {values:?}");
        assert_eq!(values.last(), Some(&0.5), "{fault}: the robot's last command is the safe one: {values:?}");
        let error = db(&dir.0, "SELECT state, error FROM control_trials");
        assert!(error.len() == 1 && error[0].starts_with("failed,") && error[0].contains(expected[0]), "{error:?}");
    }
}

#[test]
fn live_with_no_robot_is_bad_input_within_the_connect_timeout_and_records_nothing() {
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    dir.write(
        "spec.yaml",
        &live_spec(&udp_link(listen, robot), "").replace("connect_timeout: 5", "connect_timeout: 1"),
    );
    empty_results(&dir.0);
    let before = dir.files();
    // Timed from the link's opening (moldy logs it), so that a slow start of the binary does not count.
    let mut live = spawn_moldy(&dir.0, "live.log", &["live", "spec.yaml", "--pid", "--results", "out"], &[]);
    let log = || std::fs::read_to_string(dir.0.join("live.log")).unwrap();
    let deadline = std::time::Instant::now() + seconds(20.0);
    while !log().contains("live: the PID on pendulum over udp") && live.0.try_wait().unwrap().is_none() {
        assert!(std::time::Instant::now() < deadline, "moldy live did not start: {}", log());
        std::thread::sleep(seconds(0.02));
    }
    let opened = std::time::Instant::now();
    assert_eq!(live.wait_for(seconds(20.0)), Some(2), "{}", log());
    let took = opened.elapsed();
    assert!(took < seconds(1.0 + 3.0), "the connect timeout is 1 s, moldy took {took:?}");
    let text = log();
    let link = format!("no state from the robot over udp 127.0.0.1:{listen} ⇄ 127.0.0.1:{robot} within 1 s");
    assert!(text.contains(&link), "{text}");
    assert!(text.contains("is the robot, or `moldy emulate`, running?"), "{text}");
    assert!(!dir.0.join("out/live").exists(), "no session file");
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs"), ["0"]);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM runs"), ["0"]);
    // Nothing written beside SQLite's own -wal and -shm files of a read.
    let side = |p: &PathBuf| p.to_string_lossy().ends_with("-wal") || p.to_string_lossy().ends_with("-shm");
    let log_file = dir.0.join("live.log");
    let after: Vec<PathBuf> = dir.files().into_iter().filter(|p| !side(p) && *p != log_file).collect();
    assert_eq!(after, before, "nothing written");
    // What to drive must be said; an unknown schedule file is refused before the link opens.
    let run = moldy_within(&dir.0, &["live", "spec.yaml", "--results", "out"], &[], seconds(20.0));
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("say what to drive: --configuration LEVEL/SOURCE"), "{}", run.stderr);
    let run =
        moldy_within(&dir.0, &["live", "spec.yaml", "--schedule", "nope.csv", "--out", "s.mcap"], &[], seconds(20.0));
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("nope.csv"), "{}", run.stderr);
    assert!(!dir.0.join("s.mcap").exists() && !dir.0.join("out/live").exists());
}

#[test]
fn live_planners_run_a_studied_configuration_beside_its_simulated_trials() {
    let dir = Scratch::new();
    let small = ["study.levels=[mse]", "study.sources=[uniform]", "train.seeds=1", "data.samples=2000"];
    let mut args = tiny_study(&[]);
    for set in small.iter().chain(&["control.duration=0.4", "figures=[]"]) {
        args.extend(["--set", set]);
    }
    let study = moldy_in(&dir.0, &args);
    assert_eq!(study.code, 0, "{}\n{}", study.stdout, study.stderr);
    let simulated = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(simulated.code, 0, "{}", simulated.stderr);
    // The configuration as `moldy query iae` names it: level/source.
    let row = line_starting(&simulated.stdout, "nempc/uniform,");
    let configuration = format!("{}/uniform", row.split(',').nth(1).unwrap());
    assert_eq!(configuration, "loss=mse/uniform");
    // The same experiment, live: a small NEMPC (64 × 10 steps) that meets 50 Hz, over its own ports.
    let (listen, robot) = free_ports();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let live_section = format!(
        "live={{link: {}, hold_start: 0.2, hold_end: 0.2, stale_periods: 10, connect_timeout: 5}}",
        udp_link(listen, robot)
    );
    let mut sets = vec!["--set".to_string(), live_section];
    for set in ["control.duration=2", "control.nempc.population=64", "control.nempc.parents=32"] {
        sets.extend(["--set".to_string(), set.to_string()]);
    }
    for set in ["control.nempc.strangers=8", "control.nempc.horizon=10"] {
        sets.extend(["--set".to_string(), set.to_string()]);
    }
    let with = |head: &[&str]| -> Vec<String> { head.iter().map(|s| s.to_string()).chain(sets.clone()).collect() };
    let emulate = with(&["emulate", spec, "--duration", "15"]);
    let emulate: Vec<&str> = emulate.iter().map(String::as_str).collect();
    let live = with(&["live", spec, "--configuration", &configuration, "--results", "out", "--device", "cpu"]);
    let live: Vec<&str> = live.iter().map(String::as_str).collect();
    let (run, _emulator) = live_against_emulator(&dir.0, &live, &emulate, &[], seconds(40.0));
    let log = std::fs::read_to_string(dir.0.join("emulator.log")).unwrap();
    assert_eq!(run.code, 0, "{}\n{}\nemulator:\n{log}", run.stdout, run.stderr);
    let head = line_starting(&run.stdout, "nempc-learned over udp 127.0.0.1:");
    assert!(head.contains("100 periods at 50 Hz"), "{head}");
    let iae = number_after(line_starting(&run.stdout, "IAE "), "IAE ");
    assert!(iae.is_finite(), "{}", run.stdout);
    assert!(run.stdout.contains("recorded: job `live/nempc-learned/"), "{}", run.stdout);
    // The live trial is a row of its own, with its model; the simulated rows are all still there.
    let both = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(both.code, 0, "{}", both.stderr);
    let live_row = line_starting(&both.stdout, "live nempc/uniform,");
    assert!(live_row.starts_with("live nempc/uniform,loss=mse,1,1,0,"), "{live_row}");
    for line in simulated.stdout.lines() {
        assert!(both.stdout.lines().any(|l| l == line), "`{line}` is gone from:\n{}", both.stdout);
    }
    assert_eq!(both.stdout.lines().count(), simulated.stdout.lines().count() + 1, "{}", both.stdout);
    assert_eq!(
        sql(
            &dir.0,
            "SELECT c.state, m.level FROM control_trials c JOIN jobs j ON j.key = c.job_key \
             JOIN models m ON m.id = c.model_id WHERE j.kind = 'live'"
        ),
        ["ok,loss=mse"]
    );
    // MPPI and CEM drive the same configuration's model live, each over fresh ports against a fresh emulator,
    // with the same delay compensation and deadline policy; each trial is recorded under its own controller.
    let planners = [
        ("mppi", ["control.mppi.samples=64", "control.mppi.horizon=10", "control.mppi.temperature=0.01"]),
        ("cem", ["control.cem.population=64", "control.cem.elites=8", "control.cem.keep_elites=2"]),
    ];
    for (controller, settings) in planners {
        let (listen, robot) = free_ports();
        let link = format!(
            "live={{link: {}, hold_start: 0.2, hold_end: 0.2, stale_periods: 10, connect_timeout: 5}}",
            udp_link(listen, robot)
        );
        let mut own: Vec<String> = vec!["--set".into(), link, "--set".into(), "control.duration=2".into()];
        for set in settings {
            own.extend(["--set".to_string(), set.to_string()]);
        }
        let emulate: Vec<String> =
            ["emulate", spec, "--duration", "15"].map(String::from).into_iter().chain(own.clone()).collect();
        let emulate: Vec<&str> = emulate.iter().map(String::as_str).collect();
        let head = ["live", spec, "--configuration", &configuration, "--controller", controller, "--results", "out"];
        let live: Vec<String> =
            head.iter().map(|s| s.to_string()).chain(["--device".into(), "cpu".into()]).chain(own).collect();
        let live: Vec<&str> = live.iter().map(String::as_str).collect();
        let (run, _emulator) = live_against_emulator(&dir.0, &live, &emulate, &[], seconds(40.0));
        assert_eq!(run.code, 0, "{controller}: {}\n{}", run.stdout, run.stderr);
        let head = line_starting(&run.stdout, &format!("{controller}-learned over udp 127.0.0.1:"));
        assert!(head.contains("100 periods at 50 Hz"), "{head}");
        assert!(number_after(line_starting(&run.stdout, "IAE "), "IAE ").is_finite(), "{}", run.stdout);
        assert!(run.stdout.contains(&format!("recorded: job `live/{controller}-learned/")), "{}", run.stdout);
    }
    let rows = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    for row in ["live mppi/uniform,loss=mse,1,1,0,", "live cem/uniform,loss=mse,1,1,0,"] {
        assert!(rows.stdout.lines().any(|l| l.starts_with(row)), "{row} missing from\n{}", rows.stdout);
    }
    assert_eq!(
        sql(&dir.0, "SELECT c.controller FROM control_trials c JOIN jobs j ON j.key = c.job_key WHERE j.kind = 'live' ORDER BY c.id"),
        ["nempc", "mppi", "cem"]
    );
    // A configuration the study does not have: bad input, and no session is started or written.
    let files = Scratch::files_under(&dir.0.join("out/live"));
    let mut nope = live.clone();
    let at = nope.iter().position(|a| *a == configuration.as_str()).unwrap();
    nope[at] = "nope/uniform";
    let run = moldy_within(&dir.0, &nope, &[], seconds(20.0));
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(
        run.stderr.contains("experiment `quickstart` has no usable model of configuration `nope/uniform`"),
        "{}",
        run.stderr
    );
    assert_eq!(Scratch::files_under(&dir.0.join("out/live")), files);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM jobs WHERE kind = 'live'"), ["3"]);
}

/// Whether the ROS 1 master on `port` answers an XML-RPC `getPid`.
fn master_answers(port: u16) -> bool {
    use std::io::{Read, Write};
    let body = "<?xml version=\"1.0\"?><methodCall><methodName>getPid</methodName><params>\
                <param><value><string>/probe</string></value></param></params></methodCall>";
    let ask = || -> std::io::Result<String> {
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
        let mut s = std::net::TcpStream::connect_timeout(&addr, seconds(0.2))?;
        s.set_read_timeout(Some(seconds(0.5)))?;
        write!(s, "POST / HTTP/1.0\r\nContent-Type: text/xml\r\nContent-Length: {}\r\n\r\n{body}", body.len())?;
        let mut answer = String::new();
        s.read_to_string(&mut answer)?;
        Ok(answer)
    };
    ask().is_ok_and(|a| a.contains("<int>1</int>"))
}

#[test]
fn live_pid_over_ros1_controls_the_emulated_pendulum_through_a_real_master() {
    const TEST: &str = "live::live_pid_over_ros1_controls_the_emulated_pendulum_through_a_real_master";
    let on_path =
        std::env::var_os("PATH").is_some_and(|p| std::env::split_paths(&p).any(|d| d.join("rosmaster").is_file()));
    if !on_path {
        return skipped(TEST, "no `rosmaster` on PATH (install ROS 1's ros-core)");
    }
    let dir = Scratch::new();
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port();
    let master = format!("http://127.0.0.1:{port}");
    let home = dir.0.join("ros").to_string_lossy().into_owned();
    // Loopback only, the master the spec names, and ROS's logs in the scratch directory.
    let env: Vec<(&str, String)> = vec![
        ("ROS_MASTER_URI", master.clone()),
        ("ROS_IP", "127.0.0.1".into()),
        ("ROS_HOSTNAME", "127.0.0.1".into()),
        ("ROS_HOME", home.clone()),
        ("ROS_LOG_DIR", home),
    ];
    let _master = Killed(
        Command::new("rosmaster")
            .args(["--core", "-p", &port.to_string()])
            .envs(env.iter().map(|(k, v)| (k, v)))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("rosmaster starts"),
    );
    let deadline = std::time::Instant::now() + seconds(15.0);
    while !master_answers(port) {
        assert!(std::time::Instant::now() < deadline, "rosmaster on port {port} does not answer within 15 s");
        std::thread::sleep(seconds(0.05));
    }
    let link = format!(
        "{{kind: ros1, master: \"{master}\", node: /moldy_cli, state: {{topic: /pendulum/state}}, command: {{topic: \
         /pendulum/command}}}}"
    );
    dir.write("spec.yaml", &live_spec(&link, "").replace("connect_timeout: 5", "connect_timeout: 8"));
    empty_results(&dir.0);
    let live = ["live", "spec.yaml", "--pid", "--results", "out"];
    let emulate = ["emulate", "spec.yaml", "--duration", "20"];
    let (run, _emulator) = live_against_emulator(&dir.0, &live, &emulate, &env, seconds(40.0));
    let log = std::fs::read_to_string(dir.0.join("emulator.log")).unwrap();
    assert_eq!(run.code, 0, "{}\n{}\nemulator:\n{log}", run.stdout, run.stderr);
    let head = line_starting(&run.stdout, "pid over ros1 ");
    assert!(head.contains("100 periods at 50 Hz"), "{head}");
    let iae = number_after(line_starting(&run.stdout, "IAE "), "IAE ");
    assert!(iae.is_finite() && iae > 0.1 && iae < 10.0, "upright throughout: IAE {iae}\n{}", run.stdout);
    assert_eq!(
        db(&dir.0, "SELECT j.kind, c.controller, c.state FROM control_trials c JOIN jobs j ON j.key = c.job_key"),
        ["live,pid,ok"]
    );
    let settings = db(&dir.0, "SELECT json_extract(settings, '$.link') FROM control_trials");
    assert!(settings[0].starts_with("ros1 "), "{settings:?}");
    let iae_rows = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert!(line_starting(&iae_rows.stdout, "live pid,").starts_with("live pid,,,1,0,"), "{}", iae_rows.stdout);
    let topics = moldy_recordings::bag::topics(&live_mcap(&dir.0)).unwrap();
    assert!(topics.iter().all(|t| t.messages == 101), "{topics:?}");
}

#[test]
fn sigterm_stops_live_control_like_the_watchdog() {
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    dir.write("spec.yaml", &live_spec(&udp_link(listen, robot), "").replace("duration: 2\n", "duration: 20\n"));
    empty_results(&dir.0);
    // As `live_against_emulator` does it: the robot after moldy.
    let mut live = spawn_moldy(&dir.0, "live.log", &["live", "spec.yaml", "--pid", "--results", "out"], &[]);
    std::thread::sleep(seconds(0.3));
    let _emulator = spawn_moldy(&dir.0, "emulator.log", &["emulate", "spec.yaml", "--duration", "30"], &[]);
    let log = || std::fs::read_to_string(dir.0.join("live.log")).unwrap();
    let deadline = std::time::Instant::now() + seconds(15.0);
    while !log().contains("live: the PID on pendulum over udp") {
        assert!(std::time::Instant::now() < deadline, "moldy live did not start: {}", log());
        std::thread::sleep(seconds(0.05));
    }
    // Past the start's hold, well before the 20 s of control end.
    std::thread::sleep(seconds(1.5));
    send_signal(live.0.id(), "TERM");
    assert_eq!(live.wait_for(seconds(10.0)), Some(1), "{}", log());
    let text = log();
    let stopped = line_starting(&text, "STOPPED at period ");
    assert!(stopped.contains(": interrupted (Ctrl-C or SIGTERM); the safe command was sent"), "{stopped}");
    let rows = db(&dir.0, "SELECT state, error FROM control_trials");
    let period = number_after(stopped, "STOPPED at period ");
    let error = format!("failed,step {period}: interrupted (Ctrl-C or SIGTERM)");
    assert_eq!(rows, [error]);
    live_mcap(&dir.0);
}

#[test]
fn a_live_schedule_session_is_written_to_out_only() {
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    dir.write("spec.yaml", &live_spec(&udp_link(listen, robot), ""));
    // Half a second of a small torque at the control period; no results database anywhere.
    let rows: String =
        (0..25).map(|k| format!("{:.2},{}\n", k as f64 * 0.02, if k < 10 { 0.2 } else { -0.2 })).collect();
    dir.write("cmds.csv", &format!("time,torque\n{rows}"));
    let live = ["live", "spec.yaml", "--schedule", "cmds.csv", "--out", "bags/collect.mcap"];
    let emulate = ["emulate", "spec.yaml", "--duration", "10"];
    let (run, _emulator) = live_against_emulator(&dir.0, &live, &emulate, &[], seconds(30.0));
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    assert!(run.stdout.contains("schedule over udp") && run.stdout.contains("25 periods at 50 Hz"), "{}", run.stdout);
    assert!(!run.stdout.contains("recorded: job"), "{}", run.stdout);
    let names: Vec<String> =
        dir.files().iter().map(|p| p.strip_prefix(&dir.0).unwrap().display().to_string()).collect();
    assert_eq!(names, ["bags/collect.mcap", "cmds.csv", "emulator.log", "spec.yaml"]);
    use moldy_recordings::bag::FieldRequest;
    let command = moldy_recordings::bag::read_fields(
        &dir.0.join("bags/collect.mcap"),
        &[FieldRequest::new("/moldy/command", "data[0]")],
    )
    .unwrap();
    // One command per period, the schedule's, its last row held at the final tick.
    assert_eq!(command[0].v.len(), 26);
    assert_eq!(command[0].v[..10], [0.2; 10]);
    assert_eq!(command[0].v[10..], [-0.2; 16]);
}
