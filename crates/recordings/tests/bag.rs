//! The bag readers against files written by an independent writer, the Python package `rosbags`
//! (`tests/data/make-reader-bags.py`). The expected values are recomputed here from the same formulas.

use std::path::{Path, PathBuf};

use moldy_recordings::bag::{read_fields, topics, BagError, FieldRequest, Series, Stamp, TopicInfo};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/readers").join(name)
}

// --- What make-reader-bags.py wrote, as functions of the message index k (mirrors the script) --------------------
const T0: i64 = 1_700_000_000 * 1_000_000_000;
const N_ARRAY: i64 = 200;
const N_JOINTS: i64 = 200;
const N_ARM: i64 = 60;

fn t_array(k: i64) -> i64 {
    T0 + k * 10_000_000
}
fn t_joints(k: i64) -> i64 {
    T0 + 3_000_000 + k * 10_000_000
}
fn stamp_joints(k: i64) -> i64 {
    t_joints(if k == 5 { 4 } else { k }) - 2_000_123
}
fn t_arm(k: i64) -> i64 {
    T0 + 5_000_000 + k * 20_000_000
}
fn stamp_arm(k: i64) -> i64 {
    t_arm(k) - 1_000_000
}

/// Seconds from nanoseconds, whole seconds apart so that the nanoseconds survive in f64.
fn secs(ns: i64) -> f64 {
    (ns / 1_000_000_000) as f64 + (ns % 1_000_000_000) as f64 * 1e-9
}

fn req(topic: &str, field: &str) -> FieldRequest {
    FieldRequest::new(topic, field)
}

fn read(name: &str, requests: &[FieldRequest]) -> Vec<Series> {
    read_fields(&fixture(name), requests).unwrap_or_else(|e| panic!("{e}"))
}

fn err(name: &str, requests: &[FieldRequest]) -> BagError {
    match read_fields(&fixture(name), requests) {
        Ok(_) => panic!("{name}: {requests:?} should fail"),
        Err(e) => e,
    }
}

fn assert_series(s: &Series, t: impl Fn(i64) -> i64, v: impl Fn(i64) -> f64, ks: impl Iterator<Item = i64>) {
    let ks: Vec<i64> = ks.collect();
    let want_t: Vec<f64> = ks.iter().map(|&k| secs(t(k))).collect();
    let want_v: Vec<f64> = ks.iter().map(|&k| v(k)).collect();
    assert_eq!(s.t, want_t);
    assert_eq!(s.v, want_v);
}

/// The fields asked of both good bags; the ROS 1 bag also has `header.seq`.
fn good_requests() -> Vec<FieldRequest> {
    vec![
        req("/array", "data[0]"),
        req("/array", "data[3]"),
        req("/joint_states", "position[1]"),
        req("/joint_states", "velocity[2]"),
        req("/joint_states", "position[2]").with_stamp(Stamp::Header),
        req("/joint_states", "header.stamp"),
        req("/arm", "mode"),
        req("/arm", "joints[0].angle"),
        req("/arm", "joints[0].limits[1]"),
        req("/arm", "pressure[2]"),
        req("/arm", "count"),
        req("/arm", "gain"),
        req("/arm", "segments[1].length"),
        req("/arm", "segments[1].pressure_2"),
        req("/arm", "segments[0].id"),
        req("/arm", "ticks"),
        req("/arm", "ok").with_stamp(Stamp::Header),
    ]
}

fn check_good(series: &[Series]) {
    let arm = 0..N_ARM;
    let kf = |k: i64| k as f64;
    assert_series(&series[0], t_array, |k| kf(k) * 0.5, 0..N_ARRAY);
    assert_series(&series[1], t_array, |k| kf(k) * 0.5 + 3.0, 0..N_ARRAY);
    assert_series(&series[2], t_joints, |k| kf(k) * 0.25 + 1.0, 0..N_JOINTS);
    assert_series(&series[3], t_joints, |k| kf(k) * 0.125, 0..N_JOINTS);
    // Header stamps: message 5 repeats message 4's stamp, so it is dropped and counted.
    assert_series(&series[4], stamp_joints, |k| kf(k) * 0.25 + 2.0, (0..N_JOINTS).filter(|&k| k != 5));
    assert_eq!(series[4].repeated, 1);
    assert_eq!(series[2].repeated, 0);
    assert_series(&series[5], t_joints, |k| secs(stamp_joints(k)), 0..N_JOINTS);
    assert_series(&series[6], t_arm, |k| (k % 3) as f64, arm.clone());
    assert_series(&series[7], t_arm, kf, arm.clone());
    assert_series(&series[8], t_arm, |_| 0.0, arm.clone());
    assert_series(&series[9], t_arm, |k| kf(k) * 0.5 + 2.0, arm.clone());
    assert_series(&series[10], t_arm, |k| kf(k) - 30.0, arm.clone());
    assert_series(&series[11], t_arm, |k| kf(k) * 1.5, arm.clone());
    assert_series(&series[12], t_arm, |k| kf(k) / 4.0 + 1.0, arm.clone());
    assert_series(&series[13], t_arm, |k| kf(k) * 0.25, arm.clone());
    assert_series(&series[14], t_arm, |_| 0.0, arm.clone());
    assert_series(&series[15], t_arm, |k| (k * 1_000_000_000_000 - 7) as f64, arm.clone());
    assert_series(&series[16], stamp_arm, |k| f64::from(k % 2 == 0), arm);
}

#[test]
fn ros1_bag_values_match_what_rosbags_wrote() {
    let mut requests = good_requests();
    requests.push(req("/joint_states", "header.seq"));
    let series = read("ros1.bag", &requests);
    check_good(&series);
    assert_series(&series[series.len() - 1], t_joints, |k| k as f64, 0..N_JOINTS);
}

#[test]
fn ros2_mcap_values_match_what_rosbags_wrote() {
    check_good(&read("ros2.mcap", &good_requests()));
}

#[test]
fn ros1_and_ros2_bags_give_the_same_series() {
    let requests = good_requests();
    assert_eq!(read("ros1.bag", &requests), read("ros2.mcap", &requests));
}

#[test]
fn ros1_encoding_and_big_endian_cdr_inside_mcap() {
    let arm: Vec<FieldRequest> = good_requests().into_iter().filter(|r| r.topic == "/arm").collect();
    let from_bag = read("ros1.bag", &arm);
    assert_eq!(read("ros1-in-mcap.mcap", &arm), from_bag);
    let be: Vec<FieldRequest> = arm.iter().map(|r| FieldRequest { topic: "/arm_be".into(), ..r.clone() }).collect();
    assert_eq!(read("ros1-in-mcap.mcap", &be), from_bag);
    let joints = [req("/joint_states", "position[1]"), req("/joint_states", "header.seq")];
    assert_eq!(read("ros1-in-mcap.mcap", &joints), read("ros1.bag", &joints));
}

#[test]
fn header_and_receive_stamps_differ_by_what_the_writer_put_in() {
    let s = read("ros2.mcap", &[req("/arm", "gain"), req("/arm", "gain").with_stamp(Stamp::Header)]);
    assert_eq!(s[0].v, s[1].v);
    for (receive, header) in s[0].t.iter().zip(&s[1].t) {
        assert!((receive - header - 1e-3).abs() < 1e-6, "{receive} - {header}");
    }
}

#[test]
fn requests_come_back_in_order_with_duplicates() {
    let requests = [req("/arm", "gain"), req("/array", "data[1]"), req("/arm", "gain")];
    let s = read("ros1.bag", &requests);
    assert_eq!(s.len(), 3);
    assert_eq!(s[0], s[2]);
    assert_eq!(s[1].v[2], 2.0);
    assert!(read("ros1.bag", &[]).is_empty());
}

#[test]
fn topics_list_types_and_counts() {
    let want = |arm: &str, array: &str, joints: &str| {
        vec![
            TopicInfo { topic: "/arm".into(), type_name: arm.into(), messages: N_ARM as u64 },
            TopicInfo { topic: "/array".into(), type_name: array.into(), messages: N_ARRAY as u64 },
            TopicInfo { topic: "/joint_states".into(), type_name: joints.into(), messages: N_JOINTS as u64 },
        ]
    };
    assert_eq!(
        topics(&fixture("ros1.bag")).unwrap(),
        want("rad_msgs/BellowsArmState", "std_msgs/Float64MultiArray", "sensor_msgs/JointState")
    );
    assert_eq!(
        topics(&fixture("ros2.mcap")).unwrap(),
        want("rad_msgs/msg/BellowsArmState", "std_msgs/msg/Float64MultiArray", "sensor_msgs/msg/JointState")
    );
    // Without a summary section the counts come from reading the messages.
    let hand = topics(&fixture("ros1-in-mcap.mcap")).unwrap();
    let counts: Vec<(&str, u64)> = hand.iter().map(|t| (t.topic.as_str(), t.messages)).collect();
    assert_eq!(counts, [("/arm", N_ARM as u64), ("/arm_be", N_ARM as u64), ("/joint_states", N_JOINTS as u64)]);
}

#[test]
fn a_rosbag2_directory_reads_as_its_mcap_file() {
    let dir = std::env::temp_dir().join(format!("moldy-bag-dir-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(fixture("ros2.mcap"), dir.join("run_0.mcap")).unwrap();
    let requests = [req("/array", "data[2]")];
    let got = read_fields(&dir, &requests).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(got, read("ros2.mcap", &requests));
}

/// Every error variant, from a file that provokes it: (file, requests, variant check, message parts).
#[test]
fn errors_name_file_topic_field_and_time() {
    let not_a_bag = std::env::temp_dir().join(format!("moldy-not-a-bag-{}.bag", std::process::id()));
    std::fs::write(&not_a_bag, b"hello, not a bag").unwrap();
    let not_mcap = std::env::temp_dir().join(format!("moldy-not-mcap-{}.mcap", std::process::id()));
    std::fs::write(&not_mcap, b"#ROSBAG V2.0\n").unwrap();
    type Check = fn(&BagError) -> bool;
    let t_arm0 = secs(t_arm(0)).to_string();
    let t_back = secs(T0 + 2_500_000_000).to_string();
    let t_prev = secs(T0 + 3_000_000_000).to_string();
    let t_nan = secs(T0 + 300_000_000).to_string();
    let t_short = secs(T0).to_string();
    let cases: Vec<(PathBuf, Vec<FieldRequest>, Check, Vec<&str>)> = vec![
        (fixture("missing.bag"), vec![req("/x", "data")], |e| matches!(e, BagError::Io { .. }), vec!["missing.bag"]),
        (fixture("make-reader-bags.py"), vec![], |e| matches!(e, BagError::Format { .. }), vec![".bag", ".mcap"]),
        (not_a_bag.clone(), vec![], |e| matches!(e, BagError::Format { .. }), vec!["not a ROS 1 bag"]),
        (not_mcap.clone(), vec![], |e| matches!(e, BagError::Format { .. }), vec!["not an MCAP file"]),
        (
            fixture("truncated.bag"),
            vec![req("/arm", "gain")],
            |e| matches!(e, BagError::Format { .. }),
            vec!["truncated.bag", "is truncated"],
        ),
        (
            fixture("truncated.mcap"),
            vec![req("/arm", "gain")],
            |e| matches!(e, BagError::Format { .. }),
            vec!["truncated.mcap", "truncated"],
        ),
        (
            fixture("ros1.bag"),
            vec![req("/arm", "gain"), req("/nope", "data[0]")],
            |e| matches!(e, BagError::NoTopic { topic, .. } if topic == "/nope"),
            vec!["ros1.bag", "/nope", "/arm (rad_msgs/BellowsArmState)", "/joint_states (sensor_msgs/JointState)"],
        ),
        (
            fixture("ros2.mcap"),
            vec![req("/nope", "data[0]")],
            |e| matches!(e, BagError::NoTopic { .. }),
            vec!["ros2.mcap", "/nope", "/array (std_msgs/msg/Float64MultiArray)"],
        ),
        (
            fixture("ros1-in-mcap.mcap"),
            vec![req("/nope", "data[0]")],
            |e| matches!(e, BagError::NoTopic { .. }),
            vec!["/nope", "/arm_be (rad_msgs/msg/BellowsArmState)"],
        ),
        (
            fixture("ros1.bag"),
            vec![req("/joint_states", "pos[0]")],
            |e| matches!(e, BagError::NoField { type_name, .. } if type_name == "sensor_msgs/JointState"),
            vec!["ros1.bag", "/joint_states", "pos[0]", "header.seq", "header.stamp", "position[i]", "effort[i]"],
        ),
        (
            fixture("ros2.mcap"),
            vec![req("/arm", "joints[0].angel")],
            |e| matches!(e, BagError::NoField { .. }),
            vec!["joints[0].angel", "joints[i].angle", "joints[i].limits[i]", "segments[i].pressure_1", "raw[i]"],
        ),
        (
            fixture("ros2.mcap"),
            vec![req("/array", "data")],
            |e| matches!(e, BagError::NotNumeric { .. }),
            vec!["ros2.mcap", "/array", "`data`", "array", "data[0]"],
        ),
        (
            fixture("ros1.bag"),
            vec![req("/joint_states", "header.frame_id")],
            |e| matches!(e, BagError::NotNumeric { .. }),
            vec!["header.frame_id", "a string"],
        ),
        (
            fixture("ros1.bag"),
            vec![req("/arm", "segments[0]")],
            |e| matches!(e, BagError::NotNumeric { .. }),
            vec!["segments[0]", "a message (rad_msgs/Segment)"],
        ),
        (
            fixture("ros2.mcap"),
            vec![req("/arm", "raw[0]")],
            |e| matches!(e, BagError::IndexOutOfRange { len: 0, .. }),
            vec!["ros2.mcap", "/arm", "raw[0]", &t_arm0, "0 elements"],
        ),
        (
            fixture("ros1.bag"),
            vec![req("/arm", "pressure[3]")],
            |e| matches!(e, BagError::IndexOutOfRange { len: 3, .. }),
            vec!["pressure[3]", "3 elements"],
        ),
        (
            fixture("problems.mcap"),
            vec![req("/raw", "data")],
            |e| matches!(e, BagError::NoDefinition { .. }),
            vec!["problems.mcap", "/raw", "no message definition"],
        ),
        (
            fixture("problems.mcap"),
            vec![req("/empty", "data")],
            |e| matches!(e, BagError::NoDefinition { type_name, .. } if type_name == "std_msgs/msg/Float64"),
            vec!["/empty", "std_msgs/msg/Float64"],
        ),
        (
            fixture("problems.mcap"),
            vec![req("/broken", "x")],
            |e| matches!(e, BagError::BadDefinition { .. }),
            vec!["/broken", "rad_msgs/msg/Broken", "rad_msgs/Missing"],
        ),
        (
            fixture("problems.mcap"),
            vec![req("/json", "data")],
            |e| matches!(e, BagError::BadDefinition { .. }),
            vec!["/json", "json"],
        ),
        (
            fixture("problems.mcap"),
            vec![req("/short", "b")],
            |e| matches!(e, BagError::Decode { .. }),
            vec!["problems.mcap", "/short", &t_short, "has 12 bytes", "at least 20"],
        ),
        (
            fixture("backwards.bag"),
            vec![req("/x", "data")],
            |e| matches!(e, BagError::Backwards { .. }),
            vec!["backwards.bag", "/x", "receive stamp", &t_back, &t_prev],
        ),
        (
            fixture("nan.mcap"),
            vec![req("/x", "data")],
            |e| matches!(e, BagError::NotFinite { .. }),
            vec!["nan.mcap", "/x", "`data`", "NaN", &t_nan],
        ),
        (
            fixture("ros2.mcap"),
            vec![req("/array", "data[0]").with_stamp(Stamp::Header)],
            |e| matches!(e, BagError::NoField { field, .. } if field == "header.stamp"),
            vec!["/array", "header.stamp", "layout.dim[i].size"],
        ),
    ];
    for (file, requests, check, parts) in cases {
        let e = match read_fields(&file, &requests) {
            Ok(_) => panic!("{}: {requests:?} should fail", file.display()),
            Err(e) => e,
        };
        let message = e.to_string();
        assert!(check(&e), "{}: unexpected error {e:?}", file.display());
        for part in parts {
            assert!(message.contains(part), "{message:?} should contain {part:?}");
        }
    }
    std::fs::remove_file(not_a_bag).unwrap();
    std::fs::remove_file(not_mcap).unwrap();
}

#[test]
fn the_readable_parts_of_a_bad_file_still_read() {
    // Topics next to the bad ones decode; fields before a message's missing part decode.
    let s = read("problems.mcap", &[req("/short", "a")]);
    assert_eq!(s[0].v, [0.5, 1.5, 2.5]);
    let s = read("backwards.bag", &[]);
    assert!(s.is_empty());
    // Backwards stops at the offending message; the repeat before it was dropped first.
    match err("backwards.bag", &[req("/x", "data")]) {
        BagError::Backwards { time, previous, .. } => {
            assert_eq!((time, previous), (secs(T0 + 2_500_000_000), secs(T0 + 3_000_000_000)))
        }
        e => panic!("{e}"),
    }
}

#[test]
fn topics_of_bad_files() {
    assert!(matches!(topics(&fixture("truncated.bag")), Err(BagError::Format { .. })));
    let problems = topics(&fixture("problems.mcap")).unwrap();
    let names: Vec<(&str, &str)> = problems.iter().map(|t| (t.topic.as_str(), t.type_name.as_str())).collect();
    assert_eq!(
        names,
        [
            ("/broken", "rad_msgs/msg/Broken"),
            ("/empty", "std_msgs/msg/Float64"),
            ("/json", ""),
            ("/raw", ""),
            ("/short", "test_msgs/msg/Pair")
        ]
    );
}

/// A large synthetic ROS 1 bag, written here in the bag format (uncompressed chunks of ~1 MiB), read untimed: the
/// lead times it. `cargo test --release -p moldy-recordings -- --ignored --nocapture many_messages`
#[test]
#[ignore]
fn many_messages() {
    let path = std::env::temp_dir().join(format!("moldy-many-{}.bag", std::process::id()));
    let n = moldy_recordings::synthetic::write_ros1(&path, 180_000);
    let requests = [
        req("/imu", "data[0]"),
        req("/imu", "data[2]"),
        req("/joints", "position[1]"),
        req("/joints", "velocity[0]").with_stamp(Stamp::Header),
        req("/cmd", "data"),
    ];
    let start = std::time::Instant::now();
    let series = read_fields(&path, &requests).unwrap();
    eprintln!("ROS 1 bag, {n} messages over 3 topics: {:?}", start.elapsed());
    assert_eq!(series[0].v.len(), 180_000);
    assert_eq!(series[4].v.len(), 180_000);
    std::fs::remove_file(&path).unwrap();

    let path = std::env::temp_dir().join(format!("moldy-many-{}.mcap", std::process::id()));
    let n = moldy_recordings::synthetic::write_mcap(&path, 180_000);
    let start = std::time::Instant::now();
    let mcap = read_fields(&path, &requests).unwrap();
    eprintln!("MCAP bag (zstd), {n} messages over 3 topics: {:?}", start.elapsed());
    std::fs::remove_file(&path).unwrap();
    assert_eq!(mcap, series);
}

fn corrupt_fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/corrupt").join(name)
}

/// The corrupt files of `tests/data/corrupt` (see its `make-corrupt.py`): each is refused with the file, the byte
/// where the bad record starts, and what should have been there; the file's readable part before it still reads.
#[test]
fn corrupt_records_are_refused_at_their_byte() {
    let expect = |name: &str, requests: &[FieldRequest], at: u64, parts: &[&str]| {
        let file = corrupt_fixture(name);
        let e = read_fields(&file, requests).expect_err(name);
        let message = e.to_string();
        match e {
            BagError::Corrupt { offset, .. } => assert_eq!(offset, at, "{message}"),
            e => panic!("{name}: not a corrupt-record error: {e:?}"),
        }
        for part in [name, &format!("corrupt at byte {at}: expected")].into_iter().chain(parts.iter().copied()) {
            assert!(message.contains(part), "{message:?} should contain {part:?}");
        }
    };
    // The message index after the chunk, overwritten: its length is what the overwrite put there, 5980780305270618535,
    // and what is left is the data section after the record's 9-byte opcode and length, up to the summary's start
    // (the footer's first field, 37 bytes from the end).
    let bytes = std::fs::read(corrupt_fixture("overwritten.mcap")).unwrap();
    let footer = &bytes[bytes.len() - 37..];
    let summary_start = u64::from_le_bytes(footer[9..17].try_into().unwrap());
    let left = (summary_start - 11225 - 9).to_string();
    expect("overwritten.mcap", &[req("/array", "data[0]")], 11225, &["of at most", &left, "5980780305270618535"]);
    // The first chunk record starts at its header's length, 8 bytes before its `op` field's text (after the field's
    // own length); it declares 4 GiB uncompressed.
    let bytes = std::fs::read(corrupt_fixture("huge-chunk.bag")).unwrap();
    let op = bytes.windows(4).position(|w| w == b"op=\x05").unwrap() as u64;
    expect("huge-chunk.bag", &[req("/arm", "gain")], op - 8, &["at most 268435456 bytes uncompressed", "4294967295"]);
    // Found by the fuzz test: a file that ends where the last record's data length should be is refused at the
    // record's first byte (the last record of the index, 34225, as make-corrupt.py prints), not at the file's end.
    expect(
        "header-at-end.bag",
        &[req("/arm", "gain")],
        34225,
        &["the 4-byte length of a record's data, but 0 bytes are left"],
    );
}

#[test]
fn an_index_out_of_range_is_the_one_asked_for() {
    // `pressure` has 3 elements; asking for [0], [1] and [9] must blame [9], not the first path through the field.
    let requests = [req("/arm", "pressure[0]"), req("/arm", "pressure[9]"), req("/arm", "pressure[1]")];
    for name in ["ros1.bag", "ros2.mcap"] {
        match err(name, &requests) {
            BagError::IndexOutOfRange { field, index, len, .. } => {
                assert_eq!((field.as_str(), index, len), ("pressure[9]", 9, 3), "{name}")
            }
            e => panic!("{name}: {e}"),
        }
    }
    // Nested: the element of the outer array that is asked for, through the inner index that is out of range.
    let requests = [req("/arm", "joints[0].limits[0]"), req("/arm", "joints[0].limits[7]")];
    let e = err("ros2.mcap", &requests);
    let message = e.to_string();
    assert!(message.contains("`joints[0].limits[7]` is out of range: index 7"), "{message}");
}
