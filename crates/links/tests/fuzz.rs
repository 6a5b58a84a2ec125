//! Fuzz tests of what a link decodes from the wire: the UDP datagram (`udp::decode`), CDR (`cdr::decode`, ROS 2 and
//! MCAP payloads), and the ROS 1 frames that roslibrust decodes into the link's message structs (`ros1::msg`). Each
//! reader gets three kinds of input: valid messages written here from generated values, by writers that follow the
//! formats' documentation rather than the crate's encoders (decoded, they must give those values back, bit for bit);
//! mutations of valid messages; and plain random bytes. No case may panic, hold more than a small multiple of its
//! input in memory, or hang. `MOLDY_FUZZ_CASES` sets every test's case count (`make test` runs the defaults).

use moldy_fuzzkit::proptest::collection::vec;
use moldy_fuzzkit::proptest::prelude::*;
use moldy_fuzzkit::{fuzz, mutations};
use moldy_links::{cdr, udp, Arrays, MsgType};

/// What a case may hold at once: the decoded values (at most the input's size in doubles), the names' `String`s
/// (24 bytes each, one per 4 input bytes at most), error messages, and the test's own bookkeeping.
fn bounded(input: usize) -> usize {
    64 * 1024 + 16 * input
}

/// f64s from arbitrary bits: every NaN payload, both zeros, subnormals and infinities.
fn doubles(max: usize) -> impl Strategy<Value = Vec<f64>> {
    vec(any::<u64>().prop_map(f64::from_bits), 0..max)
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

// ---- UDP ----------------------------------------------------------------------------------------------------

/// A datagram laid out from the table in `udp.rs`'s documentation (not by `udp::encode`).
fn datagram(kind: u8, seq: u64, stamp: f64, values: &[f64]) -> Vec<u8> {
    let mut d = b"MLDY".to_vec();
    d.extend([1, kind]);
    d.extend((values.len() as u16).to_le_bytes());
    d.extend(seq.to_le_bytes());
    d.extend(stamp.to_le_bytes());
    for v in values {
        d.extend(v.to_le_bytes());
    }
    d
}

/// Whether the documentation says `bytes` is a datagram of `kind` with `expected` values.
fn fits(bytes: &[u8], kind: u8, expected: usize) -> bool {
    bytes.len() >= 24
        && &bytes[..4] == b"MLDY"
        && bytes[4] == 1
        && bytes[5] == kind
        && usize::from(u16::from_le_bytes([bytes[6], bytes[7]])) == expected
        && bytes.len() == 24 + 8 * expected
}

/// Any input: decoded exactly when it fits, and then to the values its bytes hold; refused with a reason otherwise.
fn check_datagram(bytes: &[u8], kind: u8, expected: usize) -> Result<(), TestCaseError> {
    let got = udp::decode(bytes, kind, expected);
    prop_assert_eq!(got.is_ok(), fits(bytes, kind, expected), "{:?}", got);
    match got {
        Ok((seq, stamp, values)) => {
            let word = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
            prop_assert_eq!(seq, word(8));
            prop_assert_eq!(stamp.to_bits(), word(16));
            let want: Vec<u64> = (0..expected).map(|i| word(24 + 8 * i)).collect();
            prop_assert_eq!(bits(&values), want);
        }
        Err(reason) => prop_assert!(!reason.is_empty()),
    }
    Ok(())
}

fn kind() -> impl Strategy<Value = u8> {
    prop_oneof![Just(udp::STATE), Just(udp::COMMAND)]
}

#[test]
fn udp_datagrams_decode_to_the_values_written() {
    // Mostly a few values, as robots send; now and then close to the largest datagram.
    let values = prop_oneof![49 => doubles(48), 1 => doubles(udp::MAX_VALUES + 1)];
    let strategy = (kind(), any::<u64>(), any::<u64>().prop_map(f64::from_bits), values);
    fuzz(
        "udp_round_trip",
        200_000,
        strategy,
        |(_, _, _, v)| bounded(24 + 8 * v.len()),
        |(kind, seq, stamp, values)| {
            let bytes = datagram(*kind, *seq, *stamp, values);
            prop_assert_eq!(&udp::encode(*kind, *seq, *stamp, values), &bytes, "encode writes the documented layout");
            let (s, t, v) = udp::decode(&bytes, *kind, values.len()).map_err(TestCaseError::fail)?;
            prop_assert_eq!((s, t.to_bits(), bits(&v)), (*seq, stamp.to_bits(), bits(values)));
            let other = if *kind == udp::STATE { udp::COMMAND } else { udp::STATE };
            prop_assert!(udp::decode(&bytes, other, values.len()).is_err(), "the other kind is refused");
            prop_assert!(udp::decode(&bytes, *kind, values.len() + 1).is_err(), "another count is refused");
            Ok(())
        },
    );
}

/// Valid datagrams of a few shapes, for the mutations to start from.
fn datagram_fixtures() -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for n in [0usize, 1, 2, 3, 8, 40] {
        let values: Vec<f64> = (0..n).map(|i| i as f64 * 0.25 - 1.0).collect();
        out.push(datagram(udp::STATE, 7 + n as u64, 1.7e9, &values));
        out.push(datagram(udp::COMMAND, n as u64, 0.5, &values));
    }
    out
}

#[test]
fn udp_mutated_datagrams_are_decoded_exactly_when_they_fit() {
    fuzz(
        "udp_mutated",
        200_000,
        (mutations(datagram_fixtures()), kind(), 0usize..42),
        |(bytes, _, _)| bounded(bytes.len()),
        |(bytes, kind, expected)| check_datagram(bytes, *kind, *expected),
    );
}

#[test]
fn udp_random_bytes_are_decoded_exactly_when_they_fit() {
    // Plain bytes, and bytes behind a header that passes the magic, version and kind checks with a random count.
    let header = (kind(), any::<u16>()).prop_map(|(k, n)| {
        let mut h = b"MLDY".to_vec();
        h.extend([1, k]);
        h.extend(n.to_le_bytes());
        h
    });
    let bytes = prop_oneof![
        vec(any::<u8>(), 0..128),
        (header, vec(any::<u8>(), 0..160)).prop_map(|(mut h, tail)| {
            h.extend(tail);
            h
        }),
    ];
    fuzz(
        "udp_random",
        200_000,
        (bytes, kind(), 0usize..20),
        |(bytes, _, _)| bounded(bytes.len()),
        |(bytes, kind, expected)| check_datagram(bytes, *kind, *expected),
    );
}

// ---- CDR ----------------------------------------------------------------------------------------------------

/// A CDR writer from the format's rules (XCDR1: a 4-byte encapsulation header, then each primitive aligned to its
/// size counted from the header's end), in either byte order.
struct Cdr {
    buf: Vec<u8>,
    big: bool,
    /// Write the empty string as length 0, as some writers do, rather than as the NUL alone.
    empty_as_zero: bool,
}

impl Cdr {
    fn new(big: bool, options: [u8; 2], empty_as_zero: bool) -> Self {
        Self { buf: vec![0x00, if big { 0x00 } else { 0x01 }, options[0], options[1]], big, empty_as_zero }
    }

    fn pad(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    fn u32(&mut self, v: u32) {
        self.pad(4);
        self.buf.extend(if self.big { v.to_be_bytes() } else { v.to_le_bytes() });
    }

    fn f64(&mut self, v: f64) {
        self.pad(8);
        self.buf.extend(if self.big { v.to_be_bytes() } else { v.to_le_bytes() });
    }

    fn string(&mut self, s: &str) {
        if s.is_empty() && self.empty_as_zero {
            return self.u32(0);
        }
        self.u32(s.len() as u32 + 1);
        self.buf.extend(s.as_bytes());
        self.buf.push(0);
    }

    fn f64s(&mut self, v: &[f64]) {
        self.u32(v.len() as u32);
        for &x in v {
            self.f64(x);
        }
    }
}

/// A `std_msgs/MultiArrayDimension`.
type Dim = (String, u32, u32);

/// Everything a message of either type carries on the wire, `Arrays` has a place for or not.
#[derive(Debug, Clone)]
struct Wire {
    dims: Vec<Dim>,
    data_offset: u32,
    data: Vec<f64>,
    sec: u32,
    nanosec: u32,
    frame_id: String,
    names: Vec<String>,
    position: Vec<f64>,
    velocity: Vec<f64>,
    effort: Vec<f64>,
}

fn text() -> impl Strategy<Value = String> {
    prop_oneof![Just(String::new()), "[a-z_0-9]{1,12}", any::<String>()]
}

fn wire() -> impl Strategy<Value = Wire> {
    let dims = vec((text(), any::<u32>(), any::<u32>()), 0..3);
    let array = (dims, any::<u32>(), doubles(24));
    let joints = (any::<u32>(), any::<u32>(), text(), vec(text(), 0..5), doubles(8), doubles(8), doubles(8));
    (array, joints).prop_map(
        |((dims, data_offset, data), (sec, nanosec, frame_id, names, position, velocity, effort))| Wire {
            dims,
            data_offset,
            data,
            sec,
            nanosec,
            frame_id,
            names,
            position,
            velocity,
            effort,
        },
    )
}

impl Wire {
    fn cdr(&self, msg: MsgType, big: bool, options: [u8; 2], empty_as_zero: bool) -> Vec<u8> {
        let mut w = Cdr::new(big, options, empty_as_zero);
        match msg {
            MsgType::Float64MultiArray => {
                w.u32(self.dims.len() as u32);
                for (label, size, stride) in &self.dims {
                    w.string(label);
                    w.u32(*size);
                    w.u32(*stride);
                }
                w.u32(self.data_offset);
                w.f64s(&self.data);
            }
            MsgType::JointState => {
                w.u32(self.sec);
                w.u32(self.nanosec);
                w.string(&self.frame_id);
                w.u32(self.names.len() as u32);
                for n in &self.names {
                    w.string(n);
                }
                w.f64s(&self.position);
                w.f64s(&self.velocity);
                w.f64s(&self.effort);
            }
        }
        w.buf
    }

    /// What `cdr::decode` must give: the arrays, and the stamp as ROS 2 defines it (`int32` seconds).
    fn arrays(&self, msg: MsgType) -> Arrays {
        match msg {
            MsgType::Float64MultiArray => Arrays { data: self.data.clone(), ..Default::default() },
            MsgType::JointState => Arrays {
                stamp: Some(f64::from(self.sec as i32) + f64::from(self.nanosec) * 1e-9),
                names: self.names.clone(),
                position: self.position.clone(),
                velocity: self.velocity.clone(),
                effort: self.effort.clone(),
                ..Default::default()
            },
        }
    }
}

/// The arrays' every bit, the stamp's included (decoded twice from one message, they are the same bits).
fn arrays_bits(a: &Arrays) -> (Option<u64>, Vec<String>, [Vec<u64>; 4]) {
    (a.stamp.map(f64::to_bits), a.names.clone(), [&a.data, &a.position, &a.velocity, &a.effort].map(|v| bits(v)))
}

fn msg_type() -> impl Strategy<Value = MsgType> {
    prop_oneof![Just(MsgType::Float64MultiArray), Just(MsgType::JointState)]
}

#[test]
fn cdr_messages_decode_to_the_values_written() {
    fuzz(
        "cdr_round_trip",
        50_000,
        (wire(), msg_type(), any::<bool>(), any::<[u8; 2]>(), any::<bool>()),
        |(w, ..)| bounded(1024 + 64 * (w.data.len() + w.names.len() + 3 * 8)),
        |(w, msg, big, options, empty_as_zero)| {
            let bytes = w.cdr(*msg, *big, *options, *empty_as_zero);
            let got = cdr::decode(*msg, &bytes).map_err(TestCaseError::fail)?;
            prop_assert_eq!(arrays_bits(&got), arrays_bits(&w.arrays(*msg)));
            // The crate's encoder writes this layout too, little-endian, with what `Arrays` has no place for empty.
            let plain = Wire { dims: Vec::new(), data_offset: 0, frame_id: String::new(), ..w.clone() };
            let arrays = plain.arrays(*msg);
            let stamp_ok = plain.sec <= i32::MAX as u32 && plain.nanosec < 1_000_000_000;
            if *msg == MsgType::Float64MultiArray || stamp_ok {
                // (A stamp's f64 seconds split back into the same integers: `encode` is then byte for byte.)
                let ours = cdr::encode(*msg, &arrays);
                let back = cdr::decode(*msg, &ours).map_err(TestCaseError::fail)?;
                prop_assert_eq!(&back.names, &arrays.names);
                prop_assert_eq!(
                    [&back.data, &back.position, &back.velocity, &back.effort].map(|v| bits(v)),
                    [&arrays.data, &arrays.position, &arrays.velocity, &arrays.effort].map(|v| bits(v))
                );
                if let (Some(a), Some(b)) = (arrays.stamp, back.stamp) {
                    prop_assert!((a - b).abs() <= 1e-9 + 4.0 * f64::EPSILON * a.abs(), "stamp {} came back {}", a, b);
                }
            }
            Ok(())
        },
    );
}

/// Decodes `bytes` as `msg` in memory bounded by its size; a decoded message re-encodes to the same arrays.
fn check_cdr(msg: MsgType, bytes: &[u8]) -> Result<(), TestCaseError> {
    match cdr::decode(msg, bytes) {
        Ok(a) => {
            let values = a.data.len() + a.position.len() + a.velocity.len() + a.effort.len();
            prop_assert!(8 * values <= bytes.len(), "{} doubles out of {} bytes", values, bytes.len());
            prop_assert!(4 * a.names.len() <= bytes.len(), "{} names out of {} bytes", a.names.len(), bytes.len());
            let back = cdr::decode(msg, &cdr::encode(msg, &a)).map_err(TestCaseError::fail)?;
            // The stamp is clamped into ROS time on encoding; everything else comes back bit for bit.
            let (_, names, arrays) = arrays_bits(&a);
            let (_, names_back, arrays_back) = arrays_bits(&back);
            prop_assert_eq!((names, arrays), (names_back, arrays_back));
        }
        Err(reason) => prop_assert!(!reason.is_empty()),
    }
    Ok(())
}

/// The fixtures `tests/data/make-cdr-fixtures.py` wrote with `rosbags`, with their types.
fn cdr_fixtures() -> Vec<(MsgType, Vec<u8>)> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/cdr");
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{dir}: {e}"))
        .map(|e| e.expect("a directory entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "cdr"))
        .collect();
    // Sorted: the same fixtures in the same order draw the same cases every run.
    paths.sort();
    let out: Vec<(MsgType, Vec<u8>)> = paths
        .into_iter()
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            let msg = if name.starts_with("joints") { MsgType::JointState } else { MsgType::Float64MultiArray };
            (msg, std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        })
        .collect();
    assert!(out.len() >= 10, "{} CDR fixtures in {dir}", out.len());
    out
}

#[test]
fn cdr_mutated_messages_never_crash_the_decoder() {
    let fixtures = cdr_fixtures();
    let of = |msg: MsgType| fixtures.iter().filter(|(m, _)| *m == msg).map(|(_, b)| b.clone()).collect::<Vec<_>>();
    // A mutated message is decoded as its own type and as the other one.
    let strategy = prop_oneof![
        (Just(MsgType::Float64MultiArray), mutations(of(MsgType::Float64MultiArray))),
        (Just(MsgType::JointState), mutations(of(MsgType::JointState))),
    ];
    fuzz(
        "cdr_mutated",
        200_000,
        (strategy, any::<bool>()),
        |((_, bytes), _)| bounded(bytes.len()),
        |((msg, bytes), swap)| {
            let other = if *msg == MsgType::JointState { MsgType::Float64MultiArray } else { MsgType::JointState };
            check_cdr(if *swap { other } else { *msg }, bytes)
        },
    );
}

#[test]
fn cdr_random_bytes_never_crash_the_decoder() {
    // Behind a valid encapsulation header (either order) mostly, so that the body is read at all.
    let header = prop_oneof![4 => Just([0u8, 1]), 4 => Just([0u8, 0]), 1 => any::<[u8; 2]>()];
    let bytes = (header, any::<[u8; 2]>(), vec(any::<u8>(), 0..200)).prop_map(|(h, o, body)| {
        let mut b = vec![h[0], h[1], o[0], o[1]];
        b.extend(body);
        b
    });
    let bytes = prop_oneof![9 => bytes, 1 => vec(any::<u8>(), 0..8)];
    fuzz("cdr_random", 200_000, (msg_type(), bytes), |(_, b)| bounded(b.len()), |(msg, bytes)| check_cdr(*msg, bytes));
}

// ---- ROS 1 --------------------------------------------------------------------------------------------------

#[cfg(feature = "ros1")]
mod ros1 {
    //! The ROS 1 link hands each frame TCPROS delivers to `roslibrust_serde_rosmsg::from_slice` (inside
    //! roslibrust's subscriber): a frame is a `u32` body length, then the body, and TCPROS reads exactly that many
    //! bytes before decoding, so the length a frame here declares is always its body's (a frame whose prefix lies
    //! cannot reach the decoder).

    use super::*;
    use moldy_links::ros1::msg::{Float64MultiArray, Header, JointState, MultiArrayDimension, MultiArrayLayout, Time};

    /// ROS 1's serialization from its documentation: little-endian, unaligned; a string is a `u32` byte count and
    /// the bytes (no NUL); an array a `u32` element count and the elements; `time` two `u32`s.
    #[derive(Default)]
    struct Ros1(Vec<u8>);

    impl Ros1 {
        fn u32(&mut self, v: u32) {
            self.0.extend(v.to_le_bytes());
        }
        fn string(&mut self, s: &str) {
            self.u32(s.len() as u32);
            self.0.extend(s.as_bytes());
        }
        fn f64s(&mut self, v: &[f64]) {
            self.u32(v.len() as u32);
            for x in v {
                self.0.extend(x.to_le_bytes());
            }
        }
    }

    /// The frame TCPROS delivers: the body's length, then the body.
    fn frame(body: &[u8]) -> Vec<u8> {
        let mut f = (body.len() as u32).to_le_bytes().to_vec();
        f.extend(body);
        f
    }

    fn body(w: &Wire, msg: MsgType, seq: u32) -> Vec<u8> {
        let mut b = Ros1::default();
        match msg {
            MsgType::Float64MultiArray => {
                b.u32(w.dims.len() as u32);
                for (label, size, stride) in &w.dims {
                    b.string(label);
                    b.u32(*size);
                    b.u32(*stride);
                }
                b.u32(w.data_offset);
                b.f64s(&w.data);
            }
            MsgType::JointState => {
                b.u32(seq);
                b.u32(w.sec);
                b.u32(w.nanosec);
                b.string(&w.frame_id);
                b.u32(w.names.len() as u32);
                for n in &w.names {
                    b.string(n);
                }
                b.f64s(&w.position);
                b.f64s(&w.velocity);
                b.f64s(&w.effort);
            }
        }
        b.0
    }

    /// A decoded message, its floats as bits (NaN is not equal to itself).
    #[derive(Debug, PartialEq)]
    enum Decoded {
        Array { dims: Vec<Dim>, data_offset: u32, data: Vec<u64> },
        Joints { seq: u32, stamp: (u32, u32), frame_id: String, names: Vec<String>, arrays: [Vec<u64>; 3] },
    }

    fn decode(msg: MsgType, frame: &[u8]) -> Result<Decoded, String> {
        let err = |e: roslibrust_serde_rosmsg::Error| e.to_string();
        Ok(match msg {
            MsgType::Float64MultiArray => {
                let m: Float64MultiArray = roslibrust_serde_rosmsg::from_slice(frame).map_err(err)?;
                let MultiArrayLayout { dim, data_offset } = m.layout;
                let dims = dim.into_iter().map(|MultiArrayDimension { label, size, stride }| (label, size, stride));
                Decoded::Array { dims: dims.collect(), data_offset, data: bits(&m.data) }
            }
            MsgType::JointState => {
                let m: JointState = roslibrust_serde_rosmsg::from_slice(frame).map_err(err)?;
                let Header { seq, stamp: Time { secs, nsecs }, frame_id } = m.header;
                let arrays = [bits(&m.position), bits(&m.velocity), bits(&m.effort)];
                Decoded::Joints { seq, stamp: (secs, nsecs), frame_id, names: m.name, arrays }
            }
        })
    }

    fn expected(w: &Wire, msg: MsgType, seq: u32) -> Decoded {
        match msg {
            MsgType::Float64MultiArray => {
                Decoded::Array { dims: w.dims.clone(), data_offset: w.data_offset, data: bits(&w.data) }
            }
            MsgType::JointState => Decoded::Joints {
                seq,
                stamp: (w.sec, w.nanosec),
                frame_id: w.frame_id.clone(),
                names: w.names.clone(),
                arrays: [bits(&w.position), bits(&w.velocity), bits(&w.effort)],
            },
        }
    }

    /// serde preallocates a sequence up to 1 MiB from its declared count before reading it (its `cautious` size
    /// hint), for each of a message's arrays: a constant on top of the input's multiple.
    fn bounded_ros1(input: usize) -> usize {
        bounded(input) + 5 * (1 << 20)
    }

    #[test]
    fn ros1_frames_decode_to_the_values_written() {
        fuzz(
            "ros1_round_trip",
            50_000,
            (wire(), msg_type(), any::<u32>()),
            |(w, ..)| bounded_ros1(1024 + 64 * (w.data.len() + w.names.len() + 3 * 8)),
            |(w, msg, seq)| {
                let frame = frame(&body(w, *msg, *seq));
                prop_assert_eq!(decode(*msg, &frame).map_err(TestCaseError::fail)?, expected(w, *msg, *seq));
                Ok(())
            },
        );
    }

    fn check_frame(msg: MsgType, frame: &[u8]) -> Result<(), TestCaseError> {
        match decode(msg, frame) {
            Ok(Decoded::Array { data, dims, .. }) => {
                prop_assert!(8 * data.len() + 12 * dims.len() <= frame.len(), "more decoded than the frame holds")
            }
            Ok(Decoded::Joints { names, arrays, .. }) => {
                let doubles: usize = arrays.iter().map(Vec::len).sum();
                prop_assert!(8 * doubles + 4 * names.len() <= frame.len(), "more decoded than the frame holds")
            }
            Err(reason) => prop_assert!(!reason.is_empty()),
        }
        Ok(())
    }

    #[test]
    fn ros1_mutated_frames_never_crash_the_decoder() {
        let w = Wire {
            dims: vec![("rows".into(), 2, 6), ("cols".into(), 3, 3)],
            data_offset: 1,
            data: vec![0.5, -1.0, 2.0, f64::NAN, 0.0, 1e300],
            sec: 1_700_000_000,
            nanosec: 250_000_000,
            frame_id: "base".into(),
            names: vec!["shoulder".into(), "elbow".into(), String::new()],
            position: vec![0.1, 0.2, 0.3],
            velocity: vec![],
            effort: vec![-1.0, 1.0, 0.0],
        };
        let empty = Wire { dims: vec![], data: vec![], names: vec![], position: vec![], effort: vec![], ..w.clone() };
        let bodies: Vec<Vec<u8>> = [&w, &empty]
            .iter()
            .flat_map(|w| [body(w, MsgType::Float64MultiArray, 0), body(w, MsgType::JointState, 9)])
            .collect();
        fuzz(
            "ros1_mutated",
            100_000,
            (mutations(bodies), msg_type()),
            |(b, _)| bounded_ros1(b.len()),
            |(b, msg)| check_frame(*msg, &frame(b)),
        );
    }

    #[test]
    fn ros1_random_frames_never_crash_the_decoder() {
        fuzz(
            "ros1_random",
            100_000,
            (vec(any::<u8>(), 0..200), msg_type()),
            |(b, _)| bounded_ros1(b.len()),
            |(b, msg)| check_frame(*msg, &frame(b)),
        );
    }
}
