//! ROS 2's wire format for the link message types: CDR (XCDR1, as ROS 2's DDS layers put it in topics and bags) of
//! `std_msgs/msg/Float64MultiArray` and `sensor_msgs/msg/JointState`, to and from the message-neutral [`Arrays`].
//!
//! A payload opens with a 4-byte encapsulation header (`00 01` little-endian CDR, `00 00` big-endian, then two
//! option bytes); every primitive after it is aligned to its own size, counted from the end of that header. Strings
//! are a `uint32` byte count that includes a closing NUL, then the bytes and the NUL; sequences are a `uint32`
//! element count, then the elements. [`encode`] writes little-endian; [`decode`] reads either byte order.
//!
//! What `Arrays` has no place for is written empty and skipped on reading: a Float64MultiArray's layout (its
//! dimensions and `data_offset`: `data` comes back as sent, offset elements included) and a JointState's
//! `frame_id`. The header stamp travels as `f64` seconds, so stamps near today's Unix time keep about a quarter of a
//! microsecond.

use crate::layout::{Arrays, MsgType};

/// The encapsulation header of little-endian plain CDR: representation `CDR_LE`, no options.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The message definition as ROS 2 bag writers store it in an MCAP schema (encoding `ros2msg`): the type's own
/// fields, then each type it uses after a separator line and a `MSG: pkg/Type` line.
pub fn definition(msg: MsgType) -> &'static str {
    match msg {
        MsgType::Float64MultiArray => FLOAT64_MULTI_ARRAY,
        MsgType::JointState => JOINT_STATE,
    }
}

const FLOAT64_MULTI_ARRAY: &str = "\
std_msgs/MultiArrayLayout layout
float64[] data
================================================================================
MSG: std_msgs/MultiArrayLayout
std_msgs/MultiArrayDimension[] dim
uint32 data_offset
================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
";

const JOINT_STATE: &str = "\
std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
";

/// The CDR payload of `a` as a message of type `msg`, header included. Only the arrays of that type are written
/// (`data` for a Float64MultiArray; the stamp, names, `position`, `velocity` and `effort` for a JointState).
pub fn encode(msg: MsgType, a: &Arrays) -> Vec<u8> {
    let mut w = Writer::default();
    match msg {
        MsgType::Float64MultiArray => {
            w.u32(0); // no layout dimensions
            w.u32(0); // data_offset
            w.f64s(&a.data);
        }
        MsgType::JointState => {
            let (sec, nanosec) = split_stamp(a.stamp.unwrap_or(0.0));
            w.u32(sec as u32); // int32 on the wire, two's complement; never negative here
            w.u32(nanosec);
            w.string(""); // frame_id
            w.u32(len32(a.names.len()));
            for name in &a.names {
                w.string(name);
            }
            w.f64s(&a.position);
            w.f64s(&a.velocity);
            w.f64s(&a.effort);
        }
    }
    w.buf
}

/// Whole seconds and nanoseconds of a stamp. ROS times cannot be negative and their seconds are an `int32`, so a
/// stamp out of that range (or NaN) is clamped into it rather than wrapped into a wrong time.
fn split_stamp(stamp: f64) -> (i32, u32) {
    const LATEST: (i32, u32) = (i32::MAX, 999_999_999);
    if stamp.is_nan() || stamp <= 0.0 {
        return (0, 0);
    }
    // 2^31 s: the first stamp past the latest ROS time (the latest itself is no f64).
    if stamp >= f64::from(i32::MAX) + 1.0 {
        return LATEST;
    }
    let sec = stamp.floor();
    // The fraction is exact in f64 (a difference of nearby values); rounding it may carry into the seconds.
    let nanos = ((stamp - sec) * 1e9).round() as u32;
    match (sec as i32, nanos) {
        (i32::MAX, 1_000_000_000) => LATEST,
        (sec, 1_000_000_000) => (sec + 1, 0),
        split => split,
    }
}

fn len32(n: usize) -> u32 {
    u32::try_from(n).expect("a sequence longer than 2^32 elements cannot be a CDR message")
}

/// A message of type `msg` from its CDR payload (header included), in either byte order. `Err` says what is wrong
/// and where: a payload shorter than its content, an encapsulation other than plain CDR, a count no payload of this
/// size could hold, a string without its NUL or not UTF-8. Bytes after the message (padding) are ignored.
pub fn decode(msg: MsgType, bytes: &[u8]) -> Result<Arrays, String> {
    let mut r = Reader::new(bytes)?;
    let mut out = Arrays::default();
    match msg {
        MsgType::Float64MultiArray => {
            let dims = r.count("layout.dim", 12)?;
            for i in 0..dims {
                r.string(&format!("layout.dim[{i}].label"))?;
                r.u32(&format!("layout.dim[{i}].size"))?;
                r.u32(&format!("layout.dim[{i}].stride"))?;
            }
            r.u32("layout.data_offset")?;
            out.data = r.f64s("data")?;
        }
        MsgType::JointState => {
            let sec = r.u32("header.stamp.sec")? as i32;
            let nanosec = r.u32("header.stamp.nanosec")?;
            out.stamp = Some(f64::from(sec) + f64::from(nanosec) * 1e-9);
            r.string("header.frame_id")?;
            let names = r.count("name", 4)?;
            out.names = (0..names).map(|i| r.string(&format!("name[{i}]"))).collect::<Result<_, _>>()?;
            out.position = r.f64s("position")?;
            out.velocity = r.f64s("velocity")?;
            out.effort = r.f64s("effort")?;
        }
    }
    Ok(out)
}

/// Appends aligned little-endian values after the encapsulation header.
struct Writer {
    buf: Vec<u8>,
}

impl Default for Writer {
    fn default() -> Self {
        Self { buf: CDR_LE.to_vec() }
    }
}

impl Writer {
    fn align(&mut self, n: usize) {
        let at = self.buf.len() - CDR_LE.len();
        self.buf.resize(self.buf.len() + (n - at % n) % n, 0);
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn string(&mut self, s: &str) {
        self.u32(len32(s.len() + 1));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    fn f64s(&mut self, values: &[f64]) {
        self.u32(len32(values.len()));
        // An empty sequence has no double to align, so it gets no padding either.
        if !values.is_empty() {
            self.align(8);
        }
        for v in values {
            self.buf.extend_from_slice(&v.to_le_bytes());
        }
    }
}

/// Reads aligned values after the encapsulation header, in the byte order it names.
struct Reader<'b> {
    body: &'b [u8],
    at: usize,
    little: bool,
}

impl<'b> Reader<'b> {
    fn new(bytes: &'b [u8]) -> Result<Self, String> {
        let Some((header, body)) = bytes.split_first_chunk::<4>() else {
            return Err(format!("truncated: {} bytes, shorter than the 4-byte encapsulation header", bytes.len()));
        };
        let little = match [header[0], header[1]] {
            [0x00, 0x00] => false,
            [0x00, 0x01] => true,
            [a, b] => {
                return Err(format!(
                    "bad encapsulation {a:02x} {b:02x}: only plain CDR (00 00 big-endian, 00 01 little-endian) is \
                     decoded, not parameter lists or XCDR2"
                ))
            }
        };
        Ok(Self { body, at: 0, little })
    }

    fn take<const N: usize>(&mut self, field: &str) -> Result<[u8; N], String> {
        // CDR aligns every primitive to its size; the padding bytes need not be there at the very end.
        let start = self.at.next_multiple_of(N);
        match self.body.get(start..start + N) {
            Some(b) => {
                self.at = start + N;
                Ok(b.try_into().expect("a slice of N bytes"))
            }
            None => Err(self.truncated(field, start + N)),
        }
    }

    fn truncated(&self, field: &str, needed: usize) -> String {
        format!(
            "truncated at `{field}`: it needs the payload to reach byte {} after the header, which has {} bytes",
            needed,
            self.body.len()
        )
    }

    fn u32(&mut self, field: &str) -> Result<u32, String> {
        let b = self.take::<4>(field)?;
        Ok(if self.little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) })
    }

    fn f64(&mut self, field: &str) -> Result<f64, String> {
        let b = self.take::<8>(field)?;
        Ok(if self.little { f64::from_le_bytes(b) } else { f64::from_be_bytes(b) })
    }

    /// A sequence's element count, refused when even `min_size` bytes per element would run past the payload: a
    /// corrupt count must not make the caller reserve gigabytes.
    fn count(&mut self, field: &str, min_size: usize) -> Result<usize, String> {
        let n = self.u32(field)? as usize;
        let left = self.body.len() - self.at;
        if n.saturating_mul(min_size) > left {
            return Err(format!(
                "absurd length at `{field}`: {n} elements of at least {min_size} bytes each, but only {left} bytes \
                 remain"
            ));
        }
        Ok(n)
    }

    fn string(&mut self, field: &str) -> Result<String, String> {
        let n = self.count(field, 1)?;
        let bytes = &self.body[self.at..self.at + n];
        self.at += n;
        // Some writers send an empty string as length 0 rather than 1 (the NUL alone): both mean "".
        let text = match bytes.split_last() {
            None => &[][..],
            Some((0, text)) => text,
            Some(_) => return Err(format!("`{field}`: the string of {n} bytes does not end with a NUL")),
        };
        String::from_utf8(text.to_vec()).map_err(|e| format!("`{field}`: the string is not UTF-8 ({e})"))
    }

    fn f64s(&mut self, field: &str) -> Result<Vec<f64>, String> {
        let n = self.count(field, 8)?;
        (0..n).map(|i| self.f64(&format!("{field}[{i}]"))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fixtures `tests/data/make-cdr-fixtures.py` wrote with `rosbags`, by name.
    fn fixture(name: &str) -> Vec<u8> {
        let path = format!("{}/tests/data/cdr/{name}.cdr", env!("CARGO_MANIFEST_DIR"));
        std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
    }

    /// What the fixture script says each fixture holds: `messages.json`, parsed by the small reader below (this
    /// crate has no JSON dependency, and the fixture's shape is fixed).
    fn listing() -> Vec<json::Value> {
        let path = format!("{}/tests/data/cdr/messages.json", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let root = json::parse(&text).unwrap_or_else(|e| panic!("{path}: {e}"));
        root.get("messages").array().to_vec()
    }

    fn expected(m: &json::Value) -> (MsgType, Arrays) {
        let floats = |key: &str| m.get(key).array().iter().map(|v| v.number()).collect::<Vec<f64>>();
        let msg = MsgType::parse(m.get("type").string()).expect("a link type");
        let arrays = match msg {
            MsgType::Float64MultiArray => Arrays { data: floats("data"), ..Default::default() },
            MsgType::JointState => Arrays {
                stamp: Some(m.get("sec").number() + m.get("nanosec").number() * 1e-9),
                names: m.get("names").array().iter().map(|v| v.string().to_string()).collect(),
                position: floats("position"),
                velocity: floats("velocity"),
                effort: floats("effort"),
                ..Default::default()
            },
        };
        (msg, arrays)
    }

    /// Equal, with -0.0 told from 0.0: a codec must not lose a sign bit.
    fn assert_same(got: &Arrays, want: &Arrays, name: &str) {
        assert_eq!(got, want, "{name}");
        let bits = |a: &Arrays| {
            [&a.data, &a.position, &a.velocity, &a.effort].map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
        };
        assert_eq!(bits(got), bits(want), "{name}: sign bits");
    }

    #[test]
    fn decodes_what_rosbags_serialized() {
        let all = listing();
        assert!(all.len() >= 10, "the listing has {} fixtures", all.len());
        for m in &all {
            let name = m.get("name").string();
            let (msg, want) = expected(m);
            let got = decode(msg, &fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_same(&got, &want, name);
        }
    }

    #[test]
    fn encodes_the_bytes_rosbags_serialized() {
        let mut exact = 0;
        for m in listing().iter().filter(|m| m.get("exact").boolean()) {
            let name = m.get("name").string();
            let (msg, arrays) = expected(m);
            assert_eq!(encode(msg, &arrays), fixture(name), "{name}");
            exact += 1;
        }
        assert!(exact >= 7, "only {exact} fixtures are compared byte for byte");
    }

    #[test]
    fn round_trips_through_its_own_encoding() {
        let cases = [
            (MsgType::Float64MultiArray, Arrays::default()),
            (
                MsgType::Float64MultiArray,
                Arrays { data: vec![f64::NAN, f64::INFINITY, -0.0, 1.0], ..Default::default() },
            ),
            (MsgType::JointState, Arrays { stamp: Some(0.0), ..Default::default() }),
            (
                MsgType::JointState,
                Arrays {
                    stamp: Some(1_700_000_000.5),
                    names: vec!["a".into(), String::new(), "abcdefg".into()],
                    position: vec![1.0, 2.0, 3.0],
                    velocity: vec![],
                    effort: vec![-1.0, -2.0, -3.0],
                    ..Default::default()
                },
            ),
        ];
        for (msg, a) in cases {
            let bytes = encode(msg, &a);
            assert_eq!(bytes[..4], CDR_LE);
            let back = decode(msg, &bytes).unwrap_or_else(|e| panic!("{a:?}: {e}"));
            let bits = |a: &Arrays| {
                (
                    a.stamp,
                    a.names.clone(),
                    [&a.data, &a.position, &a.velocity, &a.effort]
                        .map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>()),
                )
            };
            assert_eq!(bits(&back), bits(&a));
        }
    }

    #[test]
    fn stamps_split_into_seconds_and_nanoseconds_and_clamp_into_ros_time() {
        assert_eq!(split_stamp(12.345678901), (12, 345_678_901));
        assert_eq!(split_stamp(1_700_000_000.25), (1_700_000_000, 250_000_000));
        // Rounding to the nanosecond carries into the seconds instead of writing 1e9 nanoseconds.
        assert_eq!(split_stamp(4.999_999_999_9), (5, 0));
        assert_eq!(split_stamp(-3.0), (0, 0));
        assert_eq!(split_stamp(f64::NAN), (0, 0));
        assert_eq!(split_stamp(1e12), (i32::MAX, 999_999_999));
        assert_eq!(split_stamp(f64::from(i32::MAX) + 0.5), (i32::MAX, 500_000_000));
        assert_eq!(split_stamp(f64::INFINITY), (i32::MAX, 999_999_999));
        // A stamp-less JointState is sent at time zero.
        let bytes = encode(MsgType::JointState, &Arrays::default());
        assert_eq!(decode(MsgType::JointState, &bytes).expect("decodes").stamp, Some(0.0));
    }

    #[test]
    fn ignores_the_other_type_s_arrays() {
        let a = Arrays {
            stamp: Some(1.0),
            names: vec!["j".into()],
            data: vec![1.0],
            position: vec![2.0],
            ..Default::default()
        };
        let array = decode(MsgType::Float64MultiArray, &encode(MsgType::Float64MultiArray, &a)).expect("decodes");
        assert_eq!(array, Arrays { data: vec![1.0], ..Default::default() });
        let joints = decode(MsgType::JointState, &encode(MsgType::JointState, &a)).expect("decodes");
        assert_eq!(
            joints,
            Arrays { stamp: Some(1.0), names: vec!["j".into()], position: vec![2.0], ..Default::default() }
        );
    }

    #[test]
    fn says_what_is_wrong_with_a_bad_payload() {
        let good = fixture("joints-odd-names");
        let err = |msg, bytes: &[u8]| decode(msg, bytes).expect_err("must fail");
        assert!(
            err(MsgType::JointState, &good[..3]).starts_with("truncated: 3 bytes"),
            "{}",
            err(MsgType::JointState, &good[..3])
        );
        // Every cut of a valid payload fails, and none panics.
        for cut in 4..good.len() {
            let e = err(MsgType::JointState, &good[..cut]);
            assert!(e.starts_with("truncated at `") || e.starts_with("absurd length"), "cut at {cut}: {e}");
        }
        // The fifth name's length lies at 56..60 after the header.
        let e = err(MsgType::JointState, &good[..4 + 58]);
        assert!(e.starts_with("truncated at `name[4]`: it needs the payload to reach byte 60"), "{e}");
        let e = err(MsgType::JointState, &good[..4 + 100]);
        assert!(e.starts_with("absurd length at `position`: 5 elements of at least 8 bytes each, but only 28"), "{e}");
        let mut xcdr2 = good.clone();
        xcdr2[1] = 0x07;
        assert!(err(MsgType::JointState, &xcdr2).starts_with("bad encapsulation 00 07"));
        // A name count of 2^32 - 1 in a 160-byte payload.
        let mut huge = good.clone();
        huge[4 + 16..4 + 20].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = err(MsgType::JointState, &huge);
        assert!(e.starts_with("absurd length at `name`: 4294967295 elements"), "{e}");
        let mut no_nul = good.clone();
        no_nul[4 + 12] = b'x'; // frame_id "" is the NUL alone
        assert!(err(MsgType::JointState, &no_nul)
            .contains("`header.frame_id`: the string of 1 bytes does not end with a NUL"));
        let mut latin1 = fixture("joints-utf8");
        let at = latin1.windows(2).position(|w| w == "ä".as_bytes()).expect("the name is there");
        latin1[at] = 0xE4;
        assert!(err(MsgType::JointState, &latin1).contains("`name[0]`: the string is not UTF-8"));
    }

    #[test]
    fn definitions_are_the_schema_texts_rosbags_generates() {
        for msg in [MsgType::Float64MultiArray, MsgType::JointState] {
            let name = msg.ros2_name().replace('/', ".");
            let path = format!("{}/tests/data/cdr/{name}.ros2msg", env!("CARGO_MANIFEST_DIR"));
            let want = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
            assert_eq!(definition(msg), want, "{name}");
        }
    }

    #[test]
    fn definitions_name_every_type_they_use() {
        for msg in [MsgType::Float64MultiArray, MsgType::JointState] {
            let text = definition(msg);
            let sections: Vec<&str> = text
                .split("================================================================================\n")
                .collect();
            for used in text.lines().filter_map(|l| l.split_once(' ').map(|(ty, _)| ty.trim_end_matches("[]"))) {
                if used.contains('/') {
                    assert!(sections.iter().any(|s| s.starts_with(&format!("MSG: {used}\n"))), "{used} in {msg:?}");
                }
            }
        }
    }

    /// Just enough JSON for `messages.json`: objects, arrays, strings (with `\"`, `\\` and `\uXXXX` escapes),
    /// numbers, booleans.
    mod json {
        #[derive(Debug, Clone, PartialEq)]
        pub enum Value {
            Object(Vec<(String, Value)>),
            Array(Vec<Value>),
            String(String),
            Number(f64),
            Bool(bool),
        }

        impl Value {
            pub fn get(&self, key: &str) -> &Value {
                match self {
                    Value::Object(fields) => {
                        &fields.iter().find(|(k, _)| k == key).unwrap_or_else(|| panic!("no key {key}")).1
                    }
                    other => panic!("{other:?} is not an object"),
                }
            }
            pub fn array(&self) -> &[Value] {
                match self {
                    Value::Array(items) => items,
                    other => panic!("{other:?} is not an array"),
                }
            }
            pub fn string(&self) -> &str {
                match self {
                    Value::String(s) => s,
                    other => panic!("{other:?} is not a string"),
                }
            }
            pub fn number(&self) -> f64 {
                match self {
                    Value::Number(x) => *x,
                    other => panic!("{other:?} is not a number"),
                }
            }
            pub fn boolean(&self) -> bool {
                match self {
                    Value::Bool(b) => *b,
                    other => panic!("{other:?} is not a boolean"),
                }
            }
        }

        pub fn parse(text: &str) -> Result<Value, String> {
            let mut p = Parser { s: text.as_bytes(), at: 0 };
            let v = p.value()?;
            p.space();
            if p.at != p.s.len() {
                return Err(format!("trailing text at byte {}", p.at));
            }
            Ok(v)
        }

        struct Parser<'s> {
            s: &'s [u8],
            at: usize,
        }

        impl Parser<'_> {
            fn space(&mut self) {
                while self.s.get(self.at).is_some_and(|c| c.is_ascii_whitespace()) {
                    self.at += 1;
                }
            }

            fn peek(&mut self) -> Result<u8, String> {
                self.space();
                self.s.get(self.at).copied().ok_or_else(|| "unexpected end".to_string())
            }

            fn expect(&mut self, c: u8) -> Result<(), String> {
                if self.peek()? != c {
                    return Err(format!("expected `{}` at byte {}", c as char, self.at));
                }
                self.at += 1;
                Ok(())
            }

            fn value(&mut self) -> Result<Value, String> {
                match self.peek()? {
                    b'{' => {
                        self.at += 1;
                        let mut fields = Vec::new();
                        while self.peek()? != b'}' {
                            if !fields.is_empty() {
                                self.expect(b',')?;
                            }
                            let Value::String(key) = self.value()? else { return Err("a key must be a string".into()) };
                            self.expect(b':')?;
                            fields.push((key, self.value()?));
                        }
                        self.at += 1;
                        Ok(Value::Object(fields))
                    }
                    b'[' => {
                        self.at += 1;
                        let mut items = Vec::new();
                        while self.peek()? != b']' {
                            if !items.is_empty() {
                                self.expect(b',')?;
                            }
                            items.push(self.value()?);
                        }
                        self.at += 1;
                        Ok(Value::Array(items))
                    }
                    b'"' => self.string().map(Value::String),
                    b't' | b'f' => {
                        let word = if self.s[self.at..].starts_with(b"true") { "true" } else { "false" };
                        if !self.s[self.at..].starts_with(word.as_bytes()) {
                            return Err(format!("bad literal at byte {}", self.at));
                        }
                        self.at += word.len();
                        Ok(Value::Bool(word == "true"))
                    }
                    _ => {
                        let start = self.at;
                        while self.s.get(self.at).is_some_and(|c| b"+-.0123456789eE".contains(c)) {
                            self.at += 1;
                        }
                        let text = std::str::from_utf8(&self.s[start..self.at]).expect("ASCII");
                        text.parse().map(Value::Number).map_err(|e| format!("bad number `{text}` at byte {start}: {e}"))
                    }
                }
            }

            fn string(&mut self) -> Result<String, String> {
                self.at += 1; // the opening quote
                let mut out = Vec::new();
                loop {
                    let c = *self.s.get(self.at).ok_or("unterminated string")?;
                    self.at += 1;
                    match c {
                        b'"' => return String::from_utf8(out).map_err(|e| e.to_string()),
                        b'\\' => {
                            let e = *self.s.get(self.at).ok_or("unterminated escape")?;
                            self.at += 1;
                            match e {
                                b'u' => {
                                    let hex = std::str::from_utf8(self.s.get(self.at..self.at + 4).ok_or("short \\u")?)
                                        .map_err(|e| e.to_string())?;
                                    let code = u32::from_str_radix(hex, 16).map_err(|e| e.to_string())?;
                                    let ch = char::from_u32(code).ok_or("a surrogate escape")?;
                                    out.extend_from_slice(ch.encode_utf8(&mut [0; 4]).as_bytes());
                                    self.at += 4;
                                }
                                b'n' => out.push(b'\n'),
                                b't' => out.push(b'\t'),
                                other => out.push(other),
                            }
                        }
                        other => out.push(other),
                    }
                }
            }
        }
    }
}
