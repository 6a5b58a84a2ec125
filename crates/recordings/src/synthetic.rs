//! Synthetic recordings for benchmarks and size tests: a minimal ROS 1 bag writer (format 2.0, uncompressed
//! chunks) and an MCAP one, each writing the same three topics (`/imu` Float64MultiArray, `/joints` JointState,
//! `/cmd` Float64) at 100 Hz. Not a general writer: fixtures of the readers come from `rosbags`, never from here.
use std::io::Write;
use std::path::Path;

fn field(out: &mut Vec<u8>, name: &str, value: &[u8]) {
    out.extend_from_slice(&((name.len() + 1 + value.len()) as u32).to_le_bytes());
    out.extend_from_slice(name.as_bytes());
    out.push(b'=');
    out.extend_from_slice(value);
}

fn record(out: &mut Vec<u8>, header: &[u8], data: &[u8]) {
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out.extend_from_slice(data);
}

fn time(ns: u64) -> [u8; 8] {
    let mut b = [0u8; 8];
    b[..4].copy_from_slice(&((ns / 1_000_000_000) as u32).to_le_bytes());
    b[4..].copy_from_slice(&((ns % 1_000_000_000) as u32).to_le_bytes());
    b
}

const TOPICS: [(&str, &str, &str); 3] = [
    ("/imu", "std_msgs/Float64MultiArray", "std_msgs/MultiArrayLayout layout\nfloat64[] data\n================================================================================\nMSG: std_msgs/MultiArrayLayout\nstd_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n================================================================================\nMSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n"),
    ("/joints", "sensor_msgs/JointState", "Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n================================================================================\nMSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"),
    ("/cmd", "std_msgs/Float64", "float64 data\n"),
];

fn connection(out: &mut Vec<u8>, id: u32) {
    let (topic, ty, def) = TOPICS[id as usize];
    let mut h = Vec::new();
    field(&mut h, "op", &[7]);
    field(&mut h, "conn", &id.to_le_bytes());
    field(&mut h, "topic", topic.as_bytes());
    let mut d = Vec::new();
    field(&mut d, "topic", topic.as_bytes());
    field(&mut d, "type", ty.as_bytes());
    field(&mut d, "md5sum", b"00000000000000000000000000000000");
    field(&mut d, "message_definition", def.as_bytes());
    record(out, &h, &d);
}

fn payload(id: u32, k: u64, ns: u64) -> Vec<u8> {
    let mut p = Vec::new();
    let f = |p: &mut Vec<u8>, v: f64| p.extend_from_slice(&v.to_le_bytes());
    match id {
        0 => {
            p.extend_from_slice(&1u32.to_le_bytes());
            p.extend_from_slice(&1u32.to_le_bytes());
            p.push(b'x');
            p.extend_from_slice(&3u32.to_le_bytes());
            p.extend_from_slice(&3u32.to_le_bytes());
            p.extend_from_slice(&0u32.to_le_bytes());
            p.extend_from_slice(&3u32.to_le_bytes());
            for j in 0..3 {
                f(&mut p, k as f64 + j as f64);
            }
        }
        1 => {
            p.extend_from_slice(&(k as u32).to_le_bytes());
            p.extend_from_slice(&time(ns - 1_000_000));
            p.extend_from_slice(&4u32.to_le_bytes());
            p.extend_from_slice(b"base");
            p.extend_from_slice(&2u32.to_le_bytes());
            for name in ["j0", "j1"] {
                p.extend_from_slice(&2u32.to_le_bytes());
                p.extend_from_slice(name.as_bytes());
            }
            for _ in 0..3 {
                p.extend_from_slice(&2u32.to_le_bytes());
                f(&mut p, k as f64);
                f(&mut p, -(k as f64));
            }
        }
        _ => f(&mut p, k as f64 * 0.5),
    }
    p
}

/// Writes `per_topic` messages on each of 3 topics; returns the message count.
pub fn write_ros1(path: &Path, per_topic: u64) -> u64 {
    let t0 = 1_700_000_000_000_000_000u64;
    let mut file = b"#ROSBAG V2.0\n".to_vec();
    let header_at = file.len();
    let mut chunk = Vec::new();
    let mut chunk_infos: Vec<(u64, u64, u64, [u32; 3])> = Vec::new();
    let mut counts = [0u32; 3];
    let (mut start, mut end) = (u64::MAX, 0);
    // Bag header placeholder, padded to 4096 bytes as rosbag does.
    let placeholder = bag_header(0, 3, 0);
    file.extend_from_slice(&placeholder);
    let flush = |file: &mut Vec<u8>,
                 chunk: &mut Vec<u8>,
                 infos: &mut Vec<(u64, u64, u64, [u32; 3])>,
                 counts: &mut [u32; 3],
                 start: &mut u64,
                 end: &mut u64| {
        let pos = file.len() as u64;
        let mut h = Vec::new();
        field(&mut h, "op", &[5]);
        field(&mut h, "compression", b"none");
        field(&mut h, "size", &(chunk.len() as u32).to_le_bytes());
        record(file, &h, chunk);
        infos.push((pos, *start, *end, *counts));
        chunk.clear();
        *counts = [0; 3];
        (*start, *end) = (u64::MAX, 0);
    };
    for id in 0..3 {
        connection(&mut chunk, id);
    }
    for k in 0..per_topic {
        for id in 0..3u32 {
            let ns = t0 + k * 10_000_000 + u64::from(id) * 1_000_000;
            let mut h = Vec::new();
            field(&mut h, "op", &[2]);
            field(&mut h, "conn", &id.to_le_bytes());
            field(&mut h, "time", &time(ns));
            record(&mut chunk, &h, &payload(id, k, ns));
            counts[id as usize] += 1;
            start = start.min(ns);
            end = end.max(ns);
        }
        if chunk.len() > 1 << 20 {
            flush(&mut file, &mut chunk, &mut chunk_infos, &mut counts, &mut start, &mut end);
        }
    }
    if !chunk.is_empty() {
        flush(&mut file, &mut chunk, &mut chunk_infos, &mut counts, &mut start, &mut end);
    }
    let index_pos = file.len() as u64;
    for id in 0..3 {
        connection(&mut file, id);
    }
    for (pos, start, end, counts) in &chunk_infos {
        let mut h = Vec::new();
        field(&mut h, "op", &[6]);
        field(&mut h, "ver", &1u32.to_le_bytes());
        field(&mut h, "chunk_pos", &pos.to_le_bytes());
        field(&mut h, "start_time", &time(*start));
        field(&mut h, "end_time", &time(*end));
        field(&mut h, "count", &3u32.to_le_bytes());
        let mut d = Vec::new();
        for (id, c) in counts.iter().enumerate() {
            d.extend_from_slice(&(id as u32).to_le_bytes());
            d.extend_from_slice(&c.to_le_bytes());
        }
        record(&mut file, &h, &d);
    }
    let header = bag_header(index_pos, 3, chunk_infos.len() as u32);
    file[header_at..header_at + header.len()].copy_from_slice(&header);
    std::fs::File::create(path).unwrap().write_all(&file).unwrap();
    per_topic * 3
}

/// The same messages as CDR in an MCAP file, written by the `mcap` crate (zstd chunks).
pub fn write_mcap(path: &Path, per_topic: u64) -> u64 {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::Writer::new(file).unwrap();
    let defs = [
        ("std_msgs/msg/Float64MultiArray", TOPICS[0].2),
        ("sensor_msgs/msg/JointState", "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"),
        ("std_msgs/msg/Float64", TOPICS[2].2),
    ];
    let mut channels = Vec::new();
    for (i, (ty, def)) in defs.iter().enumerate() {
        let schema = w.add_schema(ty, "ros2msg", def.as_bytes()).unwrap();
        channels.push(w.add_channel(schema, TOPICS[i].0, "cdr", &Default::default()).unwrap());
    }
    let t0 = 1_700_000_000_000_000_000u64;
    for k in 0..per_topic {
        for id in 0..3u32 {
            let ns = t0 + k * 10_000_000 + u64::from(id) * 1_000_000;
            let header = mcap::records::MessageHeader {
                channel_id: channels[id as usize],
                sequence: k as u32,
                log_time: ns,
                publish_time: ns,
            };
            w.write_to_known_channel(&header, &cdr_payload(id, k, ns)).unwrap();
        }
    }
    w.finish().unwrap();
    per_topic * 3
}

fn cdr_payload(id: u32, k: u64, ns: u64) -> Vec<u8> {
    // Offsets counted from after the 4-byte header; every value below lands aligned by construction.
    let mut p = vec![0, 1, 0, 0];
    let f = |p: &mut Vec<u8>, v: f64| p.extend_from_slice(&v.to_le_bytes());
    let u = |p: &mut Vec<u8>, v: u32| p.extend_from_slice(&v.to_le_bytes());
    match id {
        0 => {
            u(&mut p, 1); // one dimension
            u(&mut p, 2);
            p.extend_from_slice(b"x\0\0\0"); // "x" + NUL, padded to 4
            u(&mut p, 3);
            u(&mut p, 3);
            u(&mut p, 0); // data_offset
            u(&mut p, 3); // data count at offset 24; data at 32 after padding
            u(&mut p, 0xEEEE_EEEE);
            for j in 0..3 {
                f(&mut p, k as f64 + j as f64);
            }
        }
        1 => {
            let stamp = ns - 1_000_000;
            u(&mut p, (stamp / 1_000_000_000) as u32);
            u(&mut p, (stamp % 1_000_000_000) as u32);
            u(&mut p, 5);
            p.extend_from_slice(b"base\0\0\0\0"); // to offset 20
            u(&mut p, 2);
            for name in ["j0", "j1"] {
                u(&mut p, 3);
                p.extend_from_slice(name.as_bytes());
                p.extend_from_slice(b"\0\0"); // NUL and padding
            }
            // offset 40: three sequences of two float64
            for _ in 0..3 {
                u(&mut p, 2);
                u(&mut p, 0xEEEE_EEEE);
                f(&mut p, k as f64);
                f(&mut p, -(k as f64));
            }
        }
        _ => f(&mut p, k as f64 * 0.5),
    }
    p
}

fn bag_header(index_pos: u64, conns: u32, chunks: u32) -> Vec<u8> {
    let mut h = Vec::new();
    field(&mut h, "op", &[3]);
    field(&mut h, "index_pos", &index_pos.to_le_bytes());
    field(&mut h, "conn_count", &conns.to_le_bytes());
    field(&mut h, "chunk_count", &chunks.to_le_bytes());
    let mut out = Vec::new();
    let pad = 4096 - 4 - h.len() - 4;
    record(&mut out, &h, &vec![b' '; pad]);
    out
}
