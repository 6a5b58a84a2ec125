//! Fuzz tests of the bag readers: the ROS 1 bag reader and the MCAP reader on mutations of real bags (the reader
//! fixtures written by `rosbags`, and uncompressed bags written here so that mutations reach the records rather than
//! only the compressed bytes), and the message-definition parser (with the plans compiled from it and the decoding
//! they do) on mutated real definitions and on generated ones: random types, deep chains and types reused many
//! times at every level. Each case is a file on disk read through the public API (`topics` and `read_fields`).
//!
//! No case may panic, abort, hang, or hold more than a small multiple of its input in memory; an error must name the
//! file, and a corrupt record's byte must lie in the file. `MOLDY_FUZZ_CASES` sets every test's case count (the
//! defaults take about 15 s in all in a debug build).

use std::cell::Cell;
use std::path::{Path, PathBuf};

use moldy_fuzzkit::proptest::collection::vec;
use moldy_fuzzkit::proptest::prelude::*;
use moldy_fuzzkit::proptest::strategy::Union;
use moldy_fuzzkit::{fuzz, mutations};
use moldy_recordings::bag::{read_fields, topics, BagError, FieldRequest, Stamp};

/// What a case may hold at once: the file's records and one decompressed chunk (the fixtures' chunks are up to
/// 16 KiB compressed and decompress to a few times that), the series read (a few doubles per input byte at most),
/// the plan compiled from a definition (its step budget caps it at a few MiB, whatever the definition's size),
/// error messages and bookkeeping.
fn bounded(input: usize) -> usize {
    16 * 1024 * 1024 + 64 * input
}

fn readers_fixture(name: &str) -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/readers").join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A scratch file per test (the tests run in parallel threads), removed when the test ends.
struct Scratch(PathBuf);

impl Scratch {
    fn new(test: &str, ext: &str) -> Scratch {
        Scratch(std::env::temp_dir().join(format!("moldy-fuzz-{}-{test}.{ext}", std::process::id())))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn req(topic: &str, field: &str) -> FieldRequest {
    FieldRequest::new(topic, field)
}

/// How the cases of one test ended, printed with its counts (a fuzz test whose cases all fail at the first byte
/// would test little).
#[derive(Default)]
struct Tally {
    read: Cell<u32>,
    corrupt: Cell<u32>,
    refused: Cell<u32>,
}

impl Tally {
    fn count(&self, outcome: &Result<Vec<moldy_recordings::bag::Series>, BagError>) {
        let cell = match outcome {
            Ok(_) => &self.read,
            Err(BagError::Corrupt { .. }) => &self.corrupt,
            Err(_) => &self.refused,
        };
        cell.set(cell.get() + 1);
    }

    fn print(&self, test: &str) {
        let (read, corrupt, refused) = (self.read.get(), self.corrupt.get(), self.refused.get());
        eprintln!("fuzz {test}: {read} read, {corrupt} refused as corrupt at a byte, {refused} refused otherwise");
    }
}

/// Reads `bytes` as the file `scratch` both ways; any result is fine but a panic, an error that does not name the
/// file, or a corrupt record placed outside it.
fn check_read(scratch: &Scratch, tally: &Tally, bytes: &[u8], requests: &[FieldRequest]) -> Result<(), TestCaseError> {
    std::fs::write(&scratch.0, bytes).expect("the scratch file is writable");
    let name = scratch.0.display().to_string();
    let check = |e: &BagError| -> Result<(), TestCaseError> {
        let message = e.to_string();
        prop_assert!(message.contains(&name), "the error does not name the file: {message}");
        prop_assert!(!matches!(e, BagError::Io { .. }), "a readable file gave an I/O error: {message}");
        if let BagError::Corrupt { offset, .. } = e {
            prop_assert!(
                *offset < bytes.len() as u64,
                "a corrupt record at byte {offset} of {}: {message}",
                bytes.len()
            );
        }
        Ok(())
    };
    if let Err(e) = topics(&scratch.0) {
        check(&e)?;
    }
    let outcome = read_fields(&scratch.0, requests);
    tally.count(&outcome);
    match outcome {
        Ok(series) => {
            prop_assert_eq!(series.len(), requests.len());
            for s in &series {
                prop_assert!(s.t.len() == s.v.len() && s.v.iter().all(|v| v.is_finite()));
                prop_assert!(s.t.windows(2).all(|w| w[0] < w[1]), "stamps not increasing");
            }
        }
        Err(e) => check(&e)?,
    }
    Ok(())
}

/// Mutations of each fixture, tagged with the fixture's index so that the case knows what to ask of it.
fn tagged(fixtures: &[Vec<u8>]) -> impl Strategy<Value = (usize, Vec<u8>)> {
    let arms: Vec<_> = fixtures
        .iter()
        .enumerate()
        .map(|(k, f)| mutations(vec![f.clone()]).prop_map(move |bytes| (k, bytes)).boxed())
        .collect();
    Union::new(arms)
}

fn max_len(fixtures: &[Vec<u8>]) -> usize {
    fixtures.iter().map(Vec::len).max().unwrap_or(0)
}

// ---- ROS 1 bags -------------------------------------------------------------------------------------------------

/// What the reader fixtures and the synthetic bag carry, asked of each.
fn ros1_requests() -> Vec<Vec<FieldRequest>> {
    vec![
        vec![
            req("/array", "data[3]"),
            req("/joint_states", "position[1]").with_stamp(Stamp::Header),
            req("/arm", "joints[0].limits[1]"),
            req("/arm", "segments[1].pressure_2"),
        ],
        vec![req("/x", "data")],
        vec![req("/imu", "data[2]"), req("/joints", "velocity[0]").with_stamp(Stamp::Header), req("/cmd", "data")],
    ]
}

#[test]
fn ros1_bag_reader_on_mutated_bags() {
    let synthetic = Scratch::new("ros1-synthetic", "bag");
    moldy_recordings::synthetic::write_ros1(&synthetic.0, 12);
    // ros1.bag has lz4 chunks; the synthetic bag's chunks are uncompressed, so edits land in its records.
    let fixtures =
        vec![readers_fixture("ros1.bag"), readers_fixture("backwards.bag"), std::fs::read(&synthetic.0).unwrap()];
    let requests = ros1_requests();
    let scratch = Scratch::new("ros1", "bag");
    let tally = Tally::default();
    let limit = bounded(max_len(&fixtures) + 4096);
    fuzz(
        "ros1_bag_reader",
        1500,
        tagged(&fixtures),
        move |_| limit,
        |(k, bytes)| check_read(&scratch, &tally, bytes, &requests[*k]),
    );
    tally.print("ros1_bag_reader");
}

/// The fuzzer's find: a synthetic bag whose edited stamps are distinct nanoseconds that round to one f64 second
/// (`tests/data/corrupt/stamps-one-rounding-apart.bag`, its shrunk input); the series read must still increase.
#[test]
fn stamps_that_round_to_one_second_are_read_as_repeated() {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/corrupt/stamps-one-rounding-apart.bag"))
        .unwrap();
    let scratch = Scratch::new("ros1-rounding", "bag");
    let requests = &ros1_requests()[2];
    check_read(&scratch, &Tally::default(), &bytes, requests).unwrap();
    let series = read_fields(&scratch.0, requests).expect("the bag reads");
    assert!(series.iter().any(|s| s.repeated > 0), "the stamps one rounding apart are counted as repeated");
}

// ---- MCAP -------------------------------------------------------------------------------------------------------

/// ros2.mcap rewritten with uncompressed chunks of about 2 KiB (and its summary), so that edits land in records.
fn uncompressed_mcap() -> Vec<u8> {
    let source = readers_fixture("ros2.mcap");
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new().compression(None).chunk_size(Some(2048)).create(&mut out).unwrap();
    for m in mcap::MessageStream::new(&source).unwrap() {
        w.write(&m.unwrap()).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    out.into_inner()
}

fn mcap_requests() -> Vec<Vec<FieldRequest>> {
    let ros2 = vec![
        req("/array", "data[3]"),
        req("/joint_states", "position[1]").with_stamp(Stamp::Header),
        req("/arm", "joints[0].limits[1]"),
        req("/arm", "segments[1].pressure_2"),
    ];
    vec![
        ros2.clone(),
        ros2,
        vec![req("/arm_be", "joints[0].angle"), req("/arm", "gain")],
        vec![req("/x", "data")],
        vec![req("/short", "a")],
    ]
}

#[test]
fn mcap_reader_on_mutated_bags() {
    let fixtures = vec![
        readers_fixture("ros2.mcap"),
        uncompressed_mcap(),
        readers_fixture("ros1-in-mcap.mcap"),
        readers_fixture("nan.mcap"),
        readers_fixture("problems.mcap"),
    ];
    let requests = mcap_requests();
    let scratch = Scratch::new("mcap", "mcap");
    let tally = Tally::default();
    let limit = bounded(max_len(&fixtures) + 4096);
    fuzz(
        "mcap_reader",
        1500,
        tagged(&fixtures),
        move |_| limit,
        |(k, bytes)| check_read(&scratch, &tally, bytes, &requests[*k]),
    );
    tally.print("mcap_reader");
}

// ---- Message definitions ----------------------------------------------------------------------------------------

fn record(out: &mut Vec<u8>, op: u8, body: &[u8]) {
    out.push(op);
    out.extend((body.len() as u64).to_le_bytes());
    out.extend(body);
}

fn string(out: &mut Vec<u8>, s: &[u8]) {
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s);
}

/// An unchunked MCAP file without summary, laid out from the MCAP specification: one schema, one channel `/t`, the
/// payloads as its messages 1 ms apart, data end, footer.
fn mcap_with(type_name: &str, ros1: bool, definition: &[u8], payloads: &[Vec<u8>]) -> Vec<u8> {
    let magic = b"\x89MCAP0\r\n";
    let mut f = magic.to_vec();
    let mut header = Vec::new();
    string(&mut header, b"ros2");
    string(&mut header, b"fuzz");
    record(&mut f, 0x01, &header);
    let mut schema = 1u16.to_le_bytes().to_vec();
    string(&mut schema, type_name.as_bytes());
    string(&mut schema, if ros1 { b"ros1msg" } else { b"ros2msg" });
    string(&mut schema, definition);
    record(&mut f, 0x03, &schema);
    let mut channel = [1u16.to_le_bytes(), 1u16.to_le_bytes()].concat();
    string(&mut channel, b"/t");
    string(&mut channel, if ros1 { b"ros1" } else { b"cdr" });
    channel.extend(0u32.to_le_bytes());
    record(&mut f, 0x04, &channel);
    for (k, payload) in payloads.iter().enumerate() {
        let mut m = 1u16.to_le_bytes().to_vec();
        m.extend((k as u32).to_le_bytes());
        let t = 1_700_000_000_000_000_000u64 + k as u64 * 1_000_000;
        m.extend(t.to_le_bytes());
        m.extend(t.to_le_bytes());
        m.extend(payload);
        record(&mut f, 0x05, &m);
    }
    record(&mut f, 0x0F, &0u32.to_le_bytes());
    record(&mut f, 0x02, &[0u8; 20]);
    f.extend(magic);
    f
}

/// A real definition with a few of its messages and fields to ask of it.
#[derive(Debug, Clone)]
struct RealType {
    type_name: String,
    ros1: bool,
    definition: Vec<u8>,
    payloads: Vec<Vec<u8>>,
    fields: Vec<&'static str>,
}

/// The schemas of the MCAP reader fixtures (ROS 2 and ROS 1 definitions) with their first messages.
fn real_types() -> Vec<RealType> {
    let fields = |topic: &str| -> Vec<&'static str> {
        match topic {
            "/array" => vec!["data[0]", "layout.data_offset", "data[3]"],
            "/joint_states" => vec!["position[1]", "header.stamp", "velocity[2]"],
            _ => vec!["joints[0].angle", "segments[1].length", "pressure[2]", "gain"],
        }
    };
    let mut out: Vec<RealType> = Vec::new();
    for name in ["ros2.mcap", "ros1-in-mcap.mcap"] {
        let bytes = readers_fixture(name);
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().expect("the fixtures' channels have schemas");
            let ros1 = m.channel.message_encoding == "ros1";
            match out.iter_mut().find(|t| t.type_name == schema.name && t.ros1 == ros1) {
                Some(t) if t.payloads.len() < 4 => t.payloads.push(m.data.to_vec()),
                Some(_) => {}
                None => out.push(RealType {
                    type_name: schema.name.clone(),
                    ros1,
                    definition: schema.data.to_vec(),
                    payloads: vec![m.data.to_vec()],
                    fields: fields(&m.channel.topic),
                }),
            }
        }
    }
    out
}

fn requests_of(fields: &[&str], stamp: bool) -> Vec<FieldRequest> {
    let mut r: Vec<FieldRequest> = fields.iter().map(|f| req("/t", f)).collect();
    if stamp {
        r.push(req("/t", fields[0]).with_stamp(Stamp::Header));
    }
    r
}

/// `bytes` with every byte that is not printable ASCII or a newline replaced by a character definitions use.
fn definition_text(bytes: &[u8]) -> Vec<u8> {
    const ALPHABET: &[u8] = b" \n\n#=[]<=/_.09azAZ-MSG:=====";
    bytes
        .iter()
        .map(|&b| if b == b'\n' || (0x20..0x7f).contains(&b) { b } else { ALPHABET[usize::from(b) % ALPHABET.len()] })
        .collect()
}

#[test]
fn message_definitions_mutated() {
    let types = real_types();
    assert!(types.len() >= 4, "the fixtures' schemas: {}", types.len());
    let texts: Vec<Vec<u8>> = types.iter().map(|t| t.definition.clone()).collect();
    let scratch = Scratch::new("msgdef-mutated", "mcap");
    let tally = Tally::default();
    let limit = bounded(max_len(&texts) + 64 * 1024);
    fuzz(
        "message_definitions_mutated",
        2000,
        (tagged(&texts), any::<bool>(), any::<bool>()),
        move |_| limit,
        |((k, text), stamp, as_text)| {
            let t = &types[*k];
            // Raw bytes mostly stop at the UTF-8 check; as text, the edits reach the parser.
            let text = if *as_text { definition_text(text) } else { text.clone() };
            let file = mcap_with(&t.type_name, t.ros1, &text, &t.payloads);
            // Float64MultiArray has no header to time it by.
            let stamp = *stamp && !t.type_name.contains("Float64MultiArray");
            check_read(&scratch, &tally, &file, &requests_of(&t.fields, stamp))
        },
    );
    tally.print("message_definitions_mutated");
}

/// One field of a generated type: its element type, array suffix and name.
#[derive(Debug, Clone)]
struct GenField {
    base: String,
    array: String,
    name: String,
}

/// A generated definition: its text, requests into it, and message payloads.
#[derive(Debug, Clone)]
struct GenDef {
    ros1: bool,
    text: String,
    paths: Vec<String>,
    payloads: Vec<Vec<u8>>,
}

const PRIMS: &[&str] = &[
    "bool",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "float32",
    "float64",
    "byte",
    "char",
    "time",
    "duration",
    "string",
    "string<=5",
    "wstring",
    "Header",
    "builtin_interfaces/Time",
    "builtin_interfaces/Duration",
];

fn array_suffix() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => Just(String::new()),
        2 => Just("[]".to_string()),
        1 => Just("[<=3]".to_string()),
        2 => (0usize..5).prop_map(|n| format!("[{n}]")),
        1 => prop_oneof![Just(1_000_000u64), Just(u64::from(u32::MAX)), Just(u64::MAX)].prop_map(|n| format!("[{n}]")),
        1 => Just("[x]".to_string()),
    ]
}

/// A field of type `k` of `n` types, under an array suffix: a primitive, a later generated type, or now and then
/// any generated type (so that cycles and self-references come up) or one the file does not define.
fn gen_field(k: usize, n: usize) -> impl Strategy<Value = GenField> {
    let later = match k + 1 < n {
        true => (k + 1..n).prop_map(|j| format!("T{j}")).boxed(),
        false => Just("float64".to_string()).boxed(),
    };
    let base = prop_oneof![
        6 => prop::sample::select(PRIMS).prop_map(str::to_string),
        3 => later,
        1 => (0..n).prop_map(|j| format!("pkg/msg/T{j}")),
        1 => Just("nope/Missing".to_string()),
    ];
    (base, array_suffix(), 0usize..6).prop_map(|(base, array, name)| GenField { base, array, name: format!("f{name}") })
}

fn render(types: &[Vec<GenField>], extras: &[String]) -> String {
    let mut text = String::new();
    for (k, fields) in types.iter().enumerate() {
        if k > 0 {
            text.push_str(&format!("{}\nMSG: pkg/T{k}\n", "=".repeat(80)));
        }
        for (i, f) in fields.iter().enumerate() {
            text.push_str(&format!("{}{} {}\n", f.base, f.array, f.name));
            if let Some(extra) = extras.get(i) {
                text.push_str(extra);
                text.push('\n');
            }
        }
    }
    text
}

/// Random types: up to 6, each with up to 8 fields, with comments, constants and defaults among them.
fn random_def() -> impl Strategy<Value = (Vec<Vec<GenField>>, Vec<String>)> {
    (1usize..7).prop_flat_map(|n| {
        let extras = vec(
            prop_oneof![
                Just("# a comment".to_string()),
                Just("int32 X=5".to_string()),
                Just("string S = a # b".to_string()),
                Just("int16 d -7".to_string()),
                Just("".to_string()),
            ],
            0..3,
        );
        let types: Vec<_> = (0..n).map(|k| vec(gen_field(k, n), 0..8)).collect();
        (types, extras)
    })
}

fn field(base: &str, name: &str) -> GenField {
    GenField { base: base.into(), array: String::new(), name: name.into() }
}

/// A chain of `depth` types, each holding the next.
fn chain(depth: usize) -> Vec<Vec<GenField>> {
    (0..depth)
        .map(|k| {
            let next = if k + 1 < depth { format!("T{}", k + 1) } else { "float64".into() };
            vec![field("string", "f0"), field(&next, "f1")]
        })
        .collect()
}

/// Levels of types each holding `width` of the next, with strings between: `width^levels` fields to pass over.
fn dag(levels: usize, width: usize) -> Vec<Vec<GenField>> {
    (0..levels)
        .map(|k| {
            let base = if k + 1 < levels { format!("T{}", k + 1) } else { "uint8".into() };
            let mut fields = vec![field("string", "s")];
            fields.extend((0..width).map(|i| field(&base, &format!("f{i}"))));
            fields.push(field("float64", "z"));
            fields
        })
        .collect()
}

/// Chains deeper than the parser's nesting limit, sometimes.
fn chain_def() -> impl Strategy<Value = (Vec<Vec<GenField>>, Vec<String>)> {
    (1usize..160).prop_map(|depth| (chain(depth), Vec::new()))
}

/// Reused types past the plan's step budget, sometimes.
fn dag_def() -> impl Strategy<Value = (Vec<Vec<GenField>>, Vec<String>)> {
    (1usize..40, 2usize..5).prop_map(|(levels, width)| (dag(levels, width), Vec::new()))
}

/// A path of up to 4 parts, each a field name that may exist, perhaps with an index (sometimes far out).
fn gen_path() -> impl Strategy<Value = String> {
    let part = (
        prop_oneof![(0usize..6).prop_map(|i| format!("f{i}")), Just("z".to_string()), Just("s".to_string())],
        prop_oneof![3 => Just(None), 2 => (0usize..4).prop_map(Some), 1 => Just(Some(usize::MAX))],
    )
        .prop_map(|(name, index)| match index {
            Some(i) => format!("{name}[{i}]"),
            None => name,
        });
    vec(part, 1..5).prop_map(|parts| parts.join("."))
}

/// A path that exists in `types`, walked from the root by `choices`: a field of each type in turn, an element of
/// each array, into the next type while the field is one of the generated types.
fn walk(types: &[Vec<GenField>], choices: &[u32]) -> String {
    let mut k = 0;
    let mut parts = Vec::new();
    for &c in choices {
        let Some(f) = types[k].get(c as usize % types[k].len().max(1)) else { break };
        parts.push(match f.array.is_empty() {
            true => f.name.clone(),
            false => format!("{}[{}]", f.name, c % 3),
        });
        let target = f.base.strip_prefix("pkg/msg/T").or_else(|| f.base.strip_prefix('T'));
        match target.and_then(|j| j.parse::<usize>().ok()) {
            Some(j) if j < types.len() => k = j,
            _ => break,
        }
    }
    if parts.is_empty() {
        "f0".into()
    } else {
        parts.join(".")
    }
}

fn gen_def() -> impl Strategy<Value = GenDef> {
    let shape = prop_oneof![4 => random_def(), 1 => chain_def(), 1 => dag_def()];
    let walks = vec(vec(any::<u32>(), 1..6), 0..3);
    (shape, any::<bool>(), vec(gen_path(), 0..2), walks, vec(vec(any::<u8>(), 0..200), 1..4)).prop_map(
        |((types, extras), ros1, mut paths, walks, mut payloads)| {
            paths.extend(walks.iter().map(|choices| walk(&types, choices)));
            if paths.is_empty() {
                paths.push(walk(&types, &[0]));
            }
            // A CDR payload starts with its encapsulation header; keep most of them plain little-endian CDR.
            if !ros1 {
                for p in payloads.iter_mut().step_by(2) {
                    p.splice(0..p.len().min(4), [0, 1, 0, 0]);
                }
            }
            GenDef { ros1, text: render(&types, &extras), paths, payloads }
        },
    )
}

#[test]
fn message_definitions_generated() {
    let scratch = Scratch::new("msgdef-generated", "mcap");
    let tally = Tally::default();
    let limit = |d: &GenDef| bounded(d.text.len() + 64 * 1024);
    fuzz("message_definitions_generated", 2000, gen_def(), limit, |d| {
        let file = mcap_with("pkg/msg/T0", d.ros1, d.text.as_bytes(), &d.payloads);
        let fields: Vec<&str> = d.paths.iter().map(String::as_str).collect();
        check_read(&scratch, &tally, &file, &requests_of(&fields, d.paths.len() > 3))
    });
    tally.print("message_definitions_generated");
}

/// The plan budget and nesting limit are what the generated shapes above run into; here each once, exactly.
#[test]
fn definitions_too_deep_or_too_wide_are_refused_by_name() {
    let scratch = Scratch::new("msgdef-limits", "mcap");
    // 2^17 fields of T16 to pass over before `z`: over the budget of 65536, as 2^16 + 1 visits would be.
    let cases = [(chain(100), "nest more than 64 levels"), (dag(17, 2), "expands to more than 65536 fields")];
    for (types, part) in cases {
        let file = mcap_with("pkg/msg/T0", false, render(&types, &[]).as_bytes(), &[vec![0, 1, 0, 0]]);
        std::fs::write(&scratch.0, file).unwrap();
        let e = read_fields(&scratch.0, &[req("/t", "z")]).expect_err(part);
        assert!(matches!(e, BagError::BadDefinition { .. }), "{e:?}");
        assert!(e.to_string().contains(part), "{e}");
    }
}
