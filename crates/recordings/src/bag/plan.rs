//! Decoding plans: the requested field paths of one message type, compiled once into the few steps that reach them.
//!
//! A plan walks a serialized message in field order and stops after the last wanted value. What lies before a wanted
//! value is skipped without being read: fixed-size stretches by their size, strings and sequences by their length
//! prefixes. The same plan shape serves both wire formats; they differ in byte order and in alignment (ROS 1 packs
//! everything, CDR aligns each primitive to its size, counted from just after the 4-byte encapsulation header).

use std::collections::BTreeMap;

use super::msgdef::{Array, Base, Prim, Schema};

/// How a message's bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Wire {
    /// ROS 1 serialization: little-endian, packed.
    Ros1,
    /// CDR (XCDR1) behind a 4-byte encapsulation header that gives the byte order.
    Cdr,
}

/// Where a read value goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Dest {
    /// `Sink::values[i]`.
    Value(usize),
    /// `Sink::stamp_ns`: the message's header stamp.
    Stamp,
}

/// A path into a message, e.g. `arms[0].joints[2].angle`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct FieldPath(Vec<(String, Option<usize>)>);

impl FieldPath {
    pub(crate) fn parse(text: &str) -> Option<FieldPath> {
        let mut parts = Vec::new();
        for part in text.split('.') {
            let (name, index) = match part.split_once('[') {
                None => (part, None),
                Some((name, rest)) => {
                    let digits = rest.strip_suffix(']')?;
                    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
                        return None;
                    }
                    (name, Some(digits.parse().ok()?))
                }
            };
            if name.is_empty() || !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
                return None;
            }
            parts.push((name.to_string(), index));
        }
        Some(FieldPath(parts))
    }
}

/// Why a path does not lead to a number.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum PathError {
    /// No such field (or a malformed path, or an index on a non-array).
    NoField,
    /// The path ends at something that is not a number: `found` says what.
    NotNumeric(String),
    /// The definition expands to more decoding steps than [`MAX_STEPS`] (types used many times over, nested).
    TooLarge,
}

/// The most fields a plan may visit while it is compiled. Real messages use a few hundred; a definition that
/// reuses a type many times at every level of nesting expands exponentially, and is refused instead.
pub(crate) const MAX_STEPS: usize = 1 << 16;

/// The most paths [`numeric_paths`] lists in an error message.
const MAX_LISTED: usize = 400;

/// The steps from the message's start to one field, as field indices and array indices.
#[derive(Debug, Clone)]
struct Resolved {
    steps: Vec<(usize, Option<usize>)>,
    leaf: Prim,
}

fn element_name(schema: &Schema, base: &Base) -> String {
    match base {
        Base::Prim(p) => p.ros_name().to_string(),
        Base::String => "string".into(),
        Base::WString => "wstring".into(),
        Base::Msg(i) => schema.types[*i].name.clone(),
    }
}

fn resolve(schema: &Schema, path: &FieldPath) -> Result<Resolved, PathError> {
    let mut ty = 0;
    let mut steps = Vec::new();
    let last = path.0.len() - 1;
    for (depth, (name, index)) in path.0.iter().enumerate() {
        let t = &schema.types[ty];
        let (fi, field) = t.fields.iter().enumerate().find(|(_, f)| &f.name == name).ok_or(PathError::NoField)?;
        match (field.array, index) {
            (Array::Single, Some(_)) => return Err(PathError::NoField),
            (Array::Fixed(_) | Array::Seq, None) if depth == last => {
                let dims = if let Array::Fixed(n) = field.array { n.to_string() } else { String::new() };
                return Err(PathError::NotNumeric(format!(
                    "an array ({}[{dims}]); name one element, e.g. `{name}[0]`",
                    element_name(schema, &field.base)
                )));
            }
            (Array::Fixed(_) | Array::Seq, None) => return Err(PathError::NoField),
            _ => {}
        }
        steps.push((fi, *index));
        match (&field.base, depth == last) {
            (Base::Prim(p), true) => return Ok(Resolved { steps, leaf: *p }),
            (Base::Msg(i), false) => ty = *i,
            (Base::Msg(i), true) => {
                return Err(PathError::NotNumeric(format!("a message ({})", schema.types[*i].name)));
            }
            (Base::String | Base::WString, true) => return Err(PathError::NotNumeric("a string".into())),
            (_, false) => return Err(PathError::NoField),
        }
    }
    unreachable!("a path has at least one part")
}

/// Every numeric path of a message type, arrays written `name[i]`: what a user can ask for. The list stops at
/// [`MAX_LISTED`] paths, with `…` last, because a definition's paths can be exponentially many.
pub(crate) fn numeric_paths(schema: &Schema) -> Vec<String> {
    fn walk(schema: &Schema, ty: usize, prefix: &str, depth: usize, out: &mut Vec<String>) {
        if depth > 16 {
            return;
        }
        for f in &schema.types[ty].fields {
            if out.len() > MAX_LISTED {
                return;
            }
            let mut path = format!("{prefix}{}", f.name);
            if f.array != Array::Single {
                path.push_str("[i]");
            }
            match f.base {
                Base::Prim(_) => out.push(path),
                Base::Msg(i) => walk(schema, i, &format!("{path}."), depth + 1, out),
                Base::String | Base::WString => {}
            }
        }
    }
    let mut out = Vec::new();
    walk(schema, 0, "", 0, &mut out);
    if out.len() > MAX_LISTED {
        out.truncate(MAX_LISTED);
        out.push("…".into());
    }
    out
}

/// The wanted parts of one message type, merged from all paths so that a shared prefix is walked once.
#[derive(Debug, Default)]
struct Node {
    fields: BTreeMap<usize, FieldNode>,
}

#[derive(Debug, Default)]
struct FieldNode {
    /// For a single (non-array) field.
    whole: Option<Target>,
    /// For an array field: element index → the first requested value whose path goes through that element (named
    /// when the index is out of range), and what is wanted of it.
    elems: BTreeMap<usize, (usize, Target)>,
}

#[derive(Debug)]
enum Target {
    Leaf(Vec<Dest>),
    Struct(Node),
}

impl Node {
    fn insert(&mut self, steps: &[(usize, Option<usize>)], dest: Dest, value: usize) {
        let ((fi, index), rest) = steps.split_first().expect("a resolved path has steps");
        let fnode = self.fields.entry(*fi).or_default();
        let slot = match index {
            None => fnode.whole.get_or_insert_with(|| Target::empty(rest)),
            Some(i) => &mut fnode.elems.entry(*i).or_insert_with(|| (value, Target::empty(rest))).1,
        };
        match slot {
            Target::Leaf(dests) => dests.push(dest),
            Target::Struct(node) => node.insert(rest, dest, value),
        }
    }
}

impl Target {
    fn empty(rest: &[(usize, Option<usize>)]) -> Target {
        if rest.is_empty() {
            Target::Leaf(Vec::new())
        } else {
            Target::Struct(Node::default())
        }
    }
}

/// One step of a plan.
#[derive(Debug, Clone, PartialEq)]
enum Step {
    /// A stretch of fixed-size data: align to `align`, then pass `size` bytes.
    Skip {
        align: usize,
        size: usize,
    },
    /// A string: u32 length, then that many bytes.
    SkipString,
    /// A sequence of fixed-size elements: u32 count, then (when not empty) align and pass `count × size` bytes.
    SkipSeq {
        align: usize,
        size: usize,
    },
    /// A sequence whose elements need walking.
    SkipSeqOf(Box<[Step]>),
    /// A fixed array whose elements need walking.
    SkipFixedOf {
        n: usize,
        body: Box<[Step]>,
    },
    Read {
        prim: Prim,
        align: usize,
        dests: Box<[Dest]>,
    },
    /// An array some of whose elements are wanted.
    Array {
        fixed: Option<usize>,
        elem: Elem,
        picks: Box<[Pick]>,
        rest: bool,
    },
    /// A part the reader cannot pass over (a ROS 2 wstring); failing when reached keeps fields before it readable.
    Unsupported(&'static str),
}

#[derive(Debug, Clone, PartialEq)]
enum Elem {
    Prim {
        align: usize,
        size: usize,
    },
    /// Steps that pass over one element.
    Struct(Box<[Step]>),
}

#[derive(Debug, Clone, PartialEq)]
struct Pick {
    index: usize,
    /// The requested value whose path this is, for the error when the index is out of range.
    value: usize,
    then: PickThen,
}

#[derive(Debug, Clone, PartialEq)]
enum PickThen {
    Read { prim: Prim, dests: Box<[Dest]> },
    Struct(Box<[Step]>),
}

/// A compiled plan for one message type, one wire format, and one set of wanted paths.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Plan {
    wire: Wire,
    steps: Box<[Step]>,
}

/// What decoding one message found.
#[derive(Debug, Clone, Default)]
pub(crate) struct Sink {
    pub values: Vec<f64>,
    pub stamp_ns: i64,
}

/// Why a message could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Fault {
    /// The message ends before what its definition says comes next.
    Short {
        need: usize,
        len: usize,
    },
    /// Array index `index` past the end of an array of `len`; `value` is the requested value whose path it is.
    Index {
        value: usize,
        index: usize,
        len: usize,
    },
    Other(String),
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fault::Short { need, len } => {
                write!(f, "the message has {len} bytes, but its definition needs at least {need}")
            }
            Fault::Index { value, index, len } => {
                write!(f, "index {index} of value {value} is past the array's {len} elements")
            }
            Fault::Other(reason) => f.write_str(reason),
        }
    }
}

/// What compiling a plan needs to know: the wanted paths and where each value goes.
pub(crate) struct Wanted<'a> {
    /// `values[i]` is the path of `Sink::values[i]`.
    pub values: &'a [String],
    /// Also read `header.stamp` into `Sink::stamp_ns`.
    pub stamp: bool,
}

/// A wanted path that the schema cannot serve; `path` is as the user wrote it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Refusal {
    pub path: String,
    pub error: PathError,
}

pub(crate) const STAMP_PATH: &str = "header.stamp";

impl Plan {
    pub(crate) fn compile(schema: &Schema, wire: Wire, wanted: &Wanted<'_>) -> Result<Plan, Refusal> {
        let mut root = Node::default();
        let refuse = |path: &str, error| Refusal { path: path.to_string(), error };
        for (i, path) in wanted.values.iter().enumerate() {
            let parsed = FieldPath::parse(path).ok_or_else(|| refuse(path, PathError::NoField))?;
            let r = resolve(schema, &parsed).map_err(|e| refuse(path, e))?;
            root.insert(&r.steps, Dest::Value(i), i);
        }
        if wanted.stamp {
            let parsed = FieldPath::parse(STAMP_PATH).expect("a valid path");
            let r = resolve(schema, &parsed).map_err(|_| refuse(STAMP_PATH, PathError::NoField))?;
            // Only a time can time a series; a header.stamp of another type is as good as none.
            if !r.leaf.is_time() {
                return Err(refuse(STAMP_PATH, PathError::NoField));
            }
            root.insert(&r.steps, Dest::Stamp, usize::MAX);
        }
        let compiler = Compiler { schema, wire, visits: std::cell::Cell::new(0) };
        let mut steps = Vec::new();
        compiler.structure(0, &root, false, &mut steps);
        if compiler.over_budget() {
            let path = wanted.values.first().map_or(STAMP_PATH, |p| p.as_str());
            return Err(refuse(path, PathError::TooLarge));
        }
        Ok(Plan { wire, steps: steps.into() })
    }

    /// Decodes one message's wanted values into `sink`.
    pub(crate) fn decode(&self, data: &[u8], sink: &mut Sink) -> Result<(), Fault> {
        match self.wire {
            Wire::Ros1 => run::<Le>(&self.steps, &mut Cursor { data, pos: 0, prefix_align: 1 }, sink),
            Wire::Cdr => {
                let Some(header) = data.get(..4) else {
                    return Err(Fault::Short { need: 4, len: data.len() });
                };
                // Alignment counts from after the encapsulation header, so the body is its own buffer.
                let cursor = &mut Cursor { data: &data[4..], pos: 0, prefix_align: 4 };
                match (header[0], header[1]) {
                    (0, 1) => run::<Le>(&self.steps, cursor, sink),
                    (0, 0) => run::<Be>(&self.steps, cursor, sink),
                    (a, b) => Err(Fault::Other(format!(
                        "CDR encapsulation {a:#04x}{b:02x} is not supported; only plain CDR (XCDR1, 0x0000 or 0x0001)"
                    ))),
                }
                .map_err(|fault| match fault {
                    Fault::Short { need, len } => Fault::Short { need: need + 4, len: len + 4 },
                    other => other,
                })
            }
        }
    }
}

struct Compiler<'a> {
    schema: &'a Schema,
    wire: Wire,
    /// Fields visited so far; past [`MAX_STEPS`] the compiler stops descending and the plan is refused.
    visits: std::cell::Cell<usize>,
}

/// `pos` rounded up to a multiple of `align` (a power of two); sizes from a definition can be huge, so it
/// saturates rather than wraps (a saturated size never fits a message, which is the error it should give).
fn align_up(pos: usize, align: usize) -> usize {
    pos.saturating_add(align - 1) & !(align - 1)
}

/// Appends a fixed stretch, merged into the previous one where the layout allows: a stretch that starts aligned to
/// `A` lays out everything of alignment ≤ `A` at known offsets.
fn push_skip(out: &mut Vec<Step>, align: usize, size: usize) {
    if size == 0 {
        return;
    }
    if let Some(Step::Skip { align: a, size: s }) = out.last_mut() {
        if align <= *a {
            *s = align_up(*s, align).saturating_add(size);
            return;
        }
    }
    out.push(Step::Skip { align, size });
}

/// Fixed arrays of padded elements up to this length are laid out element by element (merged runs); longer ones
/// loop, so that a definition's `T[1000000000]` costs one step, not a billion.
const UNROLL: usize = 16;

impl Compiler<'_> {
    /// Counts one visited field; false once the budget is spent, and then the caller stops descending.
    fn visit(&self) -> bool {
        self.visits.set(self.visits.get().saturating_add(1));
        !self.over_budget()
    }

    fn over_budget(&self) -> bool {
        self.visits.get() > MAX_STEPS
    }

    fn align(&self, prim: Prim) -> usize {
        match self.wire {
            Wire::Ros1 => 1,
            Wire::Cdr => prim.cdr_align(),
        }
    }

    /// Steps for the wanted parts of message type `ty`. With `to_end`, they also pass over the rest of it, because
    /// something after it is wanted.
    fn structure(&self, ty: usize, node: &Node, to_end: bool, out: &mut Vec<Step>) {
        let fields = &self.schema.types[ty].fields;
        let end = if to_end { fields.len() } else { node.fields.keys().next_back().map_or(0, |&i| i + 1) };
        for (i, field) in fields.iter().enumerate().take(end) {
            if !self.visit() {
                return;
            }
            let Some(fnode) = node.fields.get(&i) else {
                self.skip_field(&field.base, field.array, out);
                continue;
            };
            let field_to_end = to_end || i + 1 < end;
            match (field.array, &fnode.whole) {
                (Array::Single, Some(Target::Leaf(dests))) => {
                    let Base::Prim(prim) = field.base else { unreachable!("resolved to a primitive") };
                    out.push(Step::Read { prim, align: self.align(prim), dests: dests.clone().into() });
                }
                (Array::Single, Some(Target::Struct(sub))) => {
                    let Base::Msg(sub_ty) = field.base else { unreachable!("resolved to a message") };
                    self.structure(sub_ty, sub, field_to_end, out);
                }
                (Array::Fixed(_) | Array::Seq, _) => {
                    let fixed = if let Array::Fixed(n) = field.array { Some(n) } else { None };
                    out.push(self.array(&field.base, fixed, fnode, field_to_end));
                }
                (Array::Single, None) => unreachable!("a single field is wanted whole"),
            }
        }
    }

    fn array(&self, base: &Base, fixed: Option<usize>, fnode: &FieldNode, rest: bool) -> Step {
        let elem = match base {
            Base::Prim(p) => Elem::Prim { align: self.align(*p), size: p.size() },
            Base::Msg(ty) => {
                let mut body = Vec::new();
                self.skip_type(*ty, &mut body);
                Elem::Struct(body.into())
            }
            Base::String | Base::WString => unreachable!("strings are not wanted"),
        };
        let count = fnode.elems.len();
        let picks = fnode
            .elems
            .iter()
            .enumerate()
            .map(|(k, (&index, (value, target)))| {
                let then = match (target, base) {
                    (Target::Leaf(dests), Base::Prim(prim)) => {
                        PickThen::Read { prim: *prim, dests: dests.clone().into() }
                    }
                    (Target::Struct(node), Base::Msg(ty)) => {
                        let mut steps = Vec::new();
                        self.structure(*ty, node, rest || k + 1 < count, &mut steps);
                        PickThen::Struct(steps.into())
                    }
                    _ => unreachable!("targets match their field's type"),
                };
                Pick { index, value: *value, then }
            })
            .collect();
        Step::Array { fixed, elem, picks, rest }
    }

    /// Steps that pass over one field without reading it.
    fn skip_field(&self, base: &Base, array: Array, out: &mut Vec<Step>) {
        let mut one = Vec::new();
        self.skip_base(base, &mut one);
        match array {
            Array::Single => {
                for step in one {
                    match step {
                        Step::Skip { align, size } => push_skip(out, align, size),
                        other => out.push(other),
                    }
                }
            }
            // An empty array (or one of empty elements) takes no bytes; leaving it out also keeps every loop body
            // consuming bytes, so no loop can spin without reaching the message's end.
            Array::Fixed(0) => {}
            Array::Fixed(n) => match fixed_stretch(&one) {
                // Elements of a single aligned stretch sit back to back when their size is a multiple of it.
                Some((align, size)) if size % align == 0 => push_skip(out, align, n.saturating_mul(size)),
                None if one.is_empty() => {}
                _ => {
                    if n <= UNROLL && one.iter().all(|s| matches!(s, Step::Skip { .. })) {
                        // Fixed but with inner padding: lay the elements out one after another, merging runs.
                        for _ in 0..n {
                            for step in &one {
                                if let Step::Skip { align, size } = step {
                                    push_skip(out, *align, *size);
                                }
                            }
                        }
                    } else {
                        out.push(Step::SkipFixedOf { n, body: one.into() });
                    }
                }
            },
            Array::Seq => match fixed_stretch(&one) {
                Some((align, size)) if size % align == 0 => out.push(Step::SkipSeq { align, size }),
                None if one.is_empty() => out.push(Step::SkipSeq { align: 1, size: 0 }),
                _ => out.push(Step::SkipSeqOf(one.into())),
            },
        }
    }

    fn skip_base(&self, base: &Base, out: &mut Vec<Step>) {
        match base {
            Base::Prim(p) => push_skip(out, self.align(*p), p.size()),
            Base::String => out.push(Step::SkipString),
            Base::WString => out.push(Step::Unsupported("a wstring field, which this reader cannot pass over")),
            Base::Msg(ty) => self.skip_type(*ty, out),
        }
    }

    fn skip_type(&self, ty: usize, out: &mut Vec<Step>) {
        for field in &self.schema.types[ty].fields {
            if !self.visit() {
                return;
            }
            self.skip_field(&field.base, field.array, out);
        }
    }
}

/// The one fixed stretch that `steps` consist of, if they are one.
fn fixed_stretch(steps: &[Step]) -> Option<(usize, usize)> {
    match steps {
        [Step::Skip { align, size }] => Some((*align, *size)),
        _ => None,
    }
}

/// Byte order of the wire.
trait Endian {
    fn u16(b: [u8; 2]) -> u16;
    fn u32(b: [u8; 4]) -> u32;
    fn u64(b: [u8; 8]) -> u64;
}

struct Le;
struct Be;

impl Endian for Le {
    fn u16(b: [u8; 2]) -> u16 {
        u16::from_le_bytes(b)
    }
    fn u32(b: [u8; 4]) -> u32 {
        u32::from_le_bytes(b)
    }
    fn u64(b: [u8; 8]) -> u64 {
        u64::from_le_bytes(b)
    }
}

impl Endian for Be {
    fn u16(b: [u8; 2]) -> u16 {
        u16::from_be_bytes(b)
    }
    fn u32(b: [u8; 4]) -> u32 {
        u32::from_be_bytes(b)
    }
    fn u64(b: [u8; 8]) -> u64 {
        u64::from_be_bytes(b)
    }
}

struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
    /// Alignment of length prefixes: 4 in CDR, 1 in ROS 1.
    prefix_align: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, align: usize, n: usize) -> Result<&'a [u8], Fault> {
        let start = align_up(self.pos, align);
        let end = start.checked_add(n).filter(|&e| e <= self.data.len());
        let end = end.ok_or(Fault::Short { need: start.saturating_add(n), len: self.data.len() })?;
        self.pos = end;
        Ok(&self.data[start..end])
    }

    fn skip(&mut self, align: usize, n: usize) -> Result<(), Fault> {
        self.take(align, n).map(|_| ())
    }

    fn count<E: Endian>(&mut self) -> Result<usize, Fault> {
        let b = self.take(self.prefix_align, 4)?;
        Ok(E::u32([b[0], b[1], b[2], b[3]]) as usize)
    }
}

/// Seconds and nanoseconds as one count of nanoseconds.
fn nanos(sec: i64, nsec: i64) -> i64 {
    sec * 1_000_000_000 + nsec
}

/// Nanoseconds as seconds, the whole seconds converted apart so that Unix times keep their sub-microsecond digits.
pub(crate) fn seconds(ns: i64) -> f64 {
    ns.div_euclid(1_000_000_000) as f64 + ns.rem_euclid(1_000_000_000) as f64 * 1e-9
}

/// A primitive's value as f64, and as nanoseconds when it is a time.
fn read<E: Endian>(c: &mut Cursor<'_>, prim: Prim, align: usize) -> Result<(f64, i64), Fault> {
    let b = c.take(align, prim.size())?;
    let b2 = || [b[0], b[1]];
    let b4 = |o: usize| [b[o], b[o + 1], b[o + 2], b[o + 3]];
    let b8 = || [b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]];
    let time = |ns: i64| Ok((seconds(ns), ns));
    let v = match prim {
        Prim::Bool | Prim::U8 => f64::from(b[0]),
        Prim::I8 => f64::from(b[0] as i8),
        Prim::U16 => f64::from(E::u16(b2())),
        Prim::I16 => f64::from(E::u16(b2()) as i16),
        Prim::U32 => f64::from(E::u32(b4(0))),
        Prim::I32 => f64::from(E::u32(b4(0)) as i32),
        Prim::U64 => E::u64(b8()) as f64,
        Prim::I64 => E::u64(b8()) as i64 as f64,
        Prim::F32 => f64::from(f32::from_bits(E::u32(b4(0)))),
        Prim::F64 => f64::from_bits(E::u64(b8())),
        Prim::Time => return time(nanos(i64::from(E::u32(b4(0))), i64::from(E::u32(b4(4))))),
        Prim::Duration => {
            return time(nanos(i64::from(E::u32(b4(0)) as i32), i64::from(E::u32(b4(4)) as i32)));
        }
        Prim::SecNanosec => return time(nanos(i64::from(E::u32(b4(0)) as i32), i64::from(E::u32(b4(4))))),
    };
    Ok((v, 0))
}

fn store(sink: &mut Sink, dests: &[Dest], value: (f64, i64)) {
    for dest in dests {
        match dest {
            Dest::Value(i) => sink.values[*i] = value.0,
            Dest::Stamp => sink.stamp_ns = value.1,
        }
    }
}

fn run<E: Endian>(steps: &[Step], c: &mut Cursor<'_>, sink: &mut Sink) -> Result<(), Fault> {
    for step in steps {
        match step {
            Step::Skip { align, size } => c.skip(*align, *size)?,
            Step::SkipString => {
                let n = c.count::<E>()?;
                c.skip(1, n)?;
            }
            Step::SkipSeq { align, size } => {
                let n = c.count::<E>()?;
                if n > 0 {
                    c.skip(*align, n.checked_mul(*size).ok_or(Fault::Short { need: usize::MAX, len: c.data.len() })?)?;
                }
            }
            Step::SkipSeqOf(body) => {
                let n = c.count::<E>()?;
                for _ in 0..n {
                    run::<E>(body, c, sink)?;
                }
            }
            Step::SkipFixedOf { n, body } => {
                for _ in 0..*n {
                    run::<E>(body, c, sink)?;
                }
            }
            Step::Read { prim, align, dests } => {
                let value = read::<E>(c, *prim, *align)?;
                store(sink, dests, value);
            }
            Step::Array { fixed, elem, picks, rest } => {
                let len = match fixed {
                    Some(n) => *n,
                    None => c.count::<E>()?,
                };
                let mut at = 0;
                for pick in picks.iter() {
                    if pick.index >= len {
                        return Err(Fault::Index { value: pick.value, index: pick.index, len });
                    }
                    skip_elements::<E>(elem, pick.index - at, c, sink)?;
                    match (&pick.then, elem) {
                        (PickThen::Read { prim, dests }, Elem::Prim { align, .. }) => {
                            let value = read::<E>(c, *prim, *align)?;
                            store(sink, dests, value);
                        }
                        (PickThen::Struct(steps), _) => run::<E>(steps, c, sink)?,
                        _ => unreachable!("picks match their elements"),
                    }
                    at = pick.index + 1;
                }
                if *rest {
                    skip_elements::<E>(elem, len - at, c, sink)?;
                }
            }
            Step::Unsupported(what) => return Err(Fault::Other(format!("the message has {what}"))),
        }
    }
    Ok(())
}

fn skip_elements<E: Endian>(elem: &Elem, n: usize, c: &mut Cursor<'_>, sink: &mut Sink) -> Result<(), Fault> {
    if n == 0 {
        return Ok(());
    }
    match elem {
        Elem::Prim { align, size } => {
            let bytes = n.checked_mul(*size).ok_or(Fault::Short { need: usize::MAX, len: c.data.len() })?;
            c.skip(*align, bytes)
        }
        // Elements that take no bytes: nothing to pass, and no reason to loop `n` (perhaps billions of) times.
        Elem::Struct(body) if body.is_empty() => Ok(()),
        Elem::Struct(body) => {
            for _ in 0..n {
                run::<E>(body, c, sink)?;
            }
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::msgdef::{parse, Dialect};
    use super::*;

    /// Serializes values by the format rules, independently of the decoder: ROS 1 packs little-endian; CDR puts a
    /// 4-byte encapsulation header first and aligns each primitive to its size, counted from after that header.
    /// Padding is 0xEE so that a misaligned read shows.
    struct Bytes {
        buf: Vec<u8>,
        cdr: bool,
        be: bool,
    }

    impl Bytes {
        fn ros1() -> Bytes {
            Bytes { buf: Vec::new(), cdr: false, be: false }
        }
        fn cdr(be: bool) -> Bytes {
            Bytes { buf: vec![0, u8::from(!be), 0, 0], cdr: true, be }
        }
        fn put(&mut self, le: &[u8]) -> &mut Bytes {
            if self.cdr {
                while !(self.buf.len() - 4).is_multiple_of(le.len()) {
                    self.buf.push(0xEE);
                }
            }
            if self.be {
                self.buf.extend(le.iter().rev());
            } else {
                self.buf.extend_from_slice(le);
            }
            self
        }
        fn u8(&mut self, v: u8) -> &mut Bytes {
            self.put(&[v])
        }
        fn i8(&mut self, v: i8) -> &mut Bytes {
            self.put(&v.to_le_bytes())
        }
        fn i16(&mut self, v: i16) -> &mut Bytes {
            self.put(&v.to_le_bytes())
        }
        fn u16(&mut self, v: u16) -> &mut Bytes {
            self.put(&v.to_le_bytes())
        }
        fn u32(&mut self, v: u32) -> &mut Bytes {
            self.put(&v.to_le_bytes())
        }
        fn i32(&mut self, v: i32) -> &mut Bytes {
            self.put(&v.to_le_bytes())
        }
        fn i64(&mut self, v: i64) -> &mut Bytes {
            self.put(&v.to_le_bytes())
        }
        fn f32(&mut self, v: f32) -> &mut Bytes {
            self.put(&v.to_le_bytes())
        }
        fn f64(&mut self, v: f64) -> &mut Bytes {
            self.put(&v.to_le_bytes())
        }
        /// ROS 1: u32 length + bytes. CDR: u32 length counting a NUL, bytes, NUL.
        fn string(&mut self, s: &str) -> &mut Bytes {
            self.u32((s.len() + usize::from(self.cdr)) as u32);
            self.buf.extend_from_slice(s.as_bytes());
            if self.cdr {
                self.buf.push(0);
            }
            self
        }
    }

    fn decode(schema: &Schema, wire: Wire, fields: &[&str], stamp: bool, data: &[u8]) -> Result<Sink, Fault> {
        let values: Vec<String> = fields.iter().map(|f| f.to_string()).collect();
        let plan = Plan::compile(schema, wire, &Wanted { values: &values, stamp }).expect("the paths resolve");
        let mut sink = Sink { values: vec![f64::NAN; values.len()], stamp_ns: 0 };
        plan.decode(data, &mut sink).map(|()| sink)
    }

    const ROS1_DEF: &str = "\
Header header
uint8 a
string s
float64[] xs
int16[2] fixed
Point p
Point[] ps
duration d
int8 neg
bool flag
uint64 big
================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id
================================================================================
MSG: geometry_msgs/Point
float32 x
float32 y
";

    #[test]
    fn ros1_values_are_packed_little_endian() {
        let schema = parse("geometry_msgs/Thing", ROS1_DEF, Dialect::Ros1).unwrap();
        let mut b = Bytes::ros1();
        b.u32(7).u32(1_700_000_000).u32(250_000_000).string("base"); // header
        b.u8(200).string("hello");
        b.u32(3).f64(1.5).f64(-2.5).f64(4.0);
        b.i16(-3).i16(9);
        b.f32(0.25).f32(0.5);
        b.u32(2).f32(1.0).f32(2.0).f32(3.0).f32(4.0);
        b.i32(-2).i32(-500_000_000);
        b.i8(-100).u8(1);
        b.put(&(1u64 << 40).to_le_bytes());
        let fields = [
            "header.seq",
            "a",
            "xs[2]",
            "fixed[1]",
            "p.y",
            "ps[1].x",
            "d",
            "neg",
            "flag",
            "big",
            "header.stamp",
            "xs[0]",
        ];
        let sink = decode(&schema, Wire::Ros1, &fields, true, &b.buf).unwrap();
        assert_eq!(
            sink.values,
            [7.0, 200.0, 4.0, 9.0, 0.5, 3.0, -2.5, -100.0, 1.0, (1u64 << 40) as f64, 1_700_000_000.25, 1.5]
        );
        assert_eq!(sink.stamp_ns, 1_700_000_000_250_000_000);
    }

    const CDR_DEF: &str = "\
uint8 a
string s
float64 x
uint8 b
Inner[] inners
int64 big
uint16[] shorts
Inner[2] pair
float32 f
float64 after
std_msgs/Empty nothing
uint8 last
================================================================================
MSG: pkg/Inner
uint8 tag
float64 v
================================================================================
MSG: std_msgs/Empty
";

    fn cdr_message(be: bool, s: &str, shorts: &[u16]) -> Vec<u8> {
        let mut b = Bytes::cdr(be);
        b.u8(1).string(s).f64(2.5).u8(3);
        b.u32(2).u8(10).f64(10.5).u8(11).f64(11.5);
        b.i64(-(1 << 50));
        b.u32(shorts.len() as u32);
        for &v in shorts {
            b.u16(v);
        }
        b.u8(20).f64(20.5).u8(21).f64(21.5);
        b.f32(-0.75).f64(99.0);
        b.u8(0); // the empty message's placeholder byte
        b.u8(42);
        b.buf
    }

    #[test]
    fn cdr_aligns_each_primitive_whatever_the_string_before_it() {
        let schema = parse("pkg/Outer", CDR_DEF, Dialect::Ros2).unwrap();
        let fields =
            ["x", "b", "inners[1].v", "inners[0].tag", "big", "pair[1].v", "pair[0].tag", "f", "after", "last"];
        let want = [2.5, 3.0, 11.5, 10.0, -(1i64 << 50) as f64, 21.5, 20.0, -0.75, 99.0, 42.0];
        for be in [false, true] {
            // Strings of every length modulo 8 shift everything after them to every phase.
            for s in ["", "a", "ab", "abc", "abcd", "abcde", "abcdef", "abcdefg"] {
                for shorts in [&[][..], &[5], &[5, 6, 7]] {
                    let data = cdr_message(be, s, shorts);
                    let sink = decode(&schema, Wire::Cdr, &fields, false, &data).unwrap();
                    assert_eq!(sink.values, want, "be {be}, string {s:?}, shorts {shorts:?}");
                }
            }
        }
    }

    #[test]
    fn cdr_offsets_worked_by_hand() {
        let schema = parse("a/B", "uint8 a\nfloat64 x\nstring s\nint32 y\n", Dialect::Ros2).unwrap();
        // a at 0, padding 1..8, x at 8..16, length 3 at 16..20, "hi\0" at 20..23, padding 23, y at 24..28.
        let mut data = vec![0x00, 0x01, 0x00, 0x00, 5, 0xEE, 0xEE, 0xEE, 0xEE, 0xEE, 0xEE, 0xEE];
        data.extend_from_slice(&1.25f64.to_le_bytes());
        data.extend_from_slice(&[3, 0, 0, 0, b'h', b'i', 0, 0xEE]);
        data.extend_from_slice(&(-9i32).to_le_bytes());
        let sink = decode(&schema, Wire::Cdr, &["a", "x", "y"], false, &data).unwrap();
        assert_eq!(sink.values, [5.0, 1.25, -9.0]);
    }

    #[test]
    fn ros2_times_are_seconds() {
        let def = "std_msgs/Header header\nbuiltin_interfaces/Duration age\n";
        let schema = parse("a/B", def, Dialect::Ros2).unwrap();
        let mut b = Bytes::cdr(false);
        b.i32(1_700_000_000).u32(5).string("map").i32(-1).u32(500_000_000);
        let sink = decode(&schema, Wire::Cdr, &["age", "header.stamp"], true, &b.buf).unwrap();
        // 5 ns is below what f64 resolves at Unix times; the stamp keeps it in nanoseconds.
        assert_eq!(sink.values, [-0.5, 1.7e9]);
        assert_eq!(sink.stamp_ns, 1_700_000_000_000_000_005);
    }

    #[test]
    fn fixed_stretches_are_skipped_in_one_step() {
        let schema = parse("a/B", "float64 a\nint32 b\nuint8 c\nfloat64 d\n", Dialect::Ros2).unwrap();
        let values = ["d".to_string()];
        let wanted = Wanted { values: &values, stamp: false };
        let ros1 = Plan::compile(&schema, Wire::Ros1, &wanted).unwrap();
        let read = Step::Read { prim: Prim::F64, align: 1, dests: vec![Dest::Value(0)].into() };
        assert_eq!(*ros1.steps, [Step::Skip { align: 1, size: 13 }, read]);
        let cdr = Plan::compile(&schema, Wire::Cdr, &wanted).unwrap();
        let read = Step::Read { prim: Prim::F64, align: 8, dests: vec![Dest::Value(0)].into() };
        assert_eq!(*cdr.steps, [Step::Skip { align: 8, size: 13 }, read]);
    }

    #[test]
    fn decoding_stops_after_the_last_wanted_field() {
        let schema = parse("a/B", "float64 a\nstring s\nfloat64[] tail\n", Dialect::Ros1).unwrap();
        // Only `a` is there: the rest is never looked at.
        let sink = decode(&schema, Wire::Ros1, &["a"], false, &3.0f64.to_le_bytes()).unwrap();
        assert_eq!(sink.values, [3.0]);
        let fault = decode(&schema, Wire::Ros1, &["tail[0]"], false, &3.0f64.to_le_bytes()).unwrap_err();
        assert_eq!(fault, Fault::Short { need: 12, len: 8 });
    }

    #[test]
    fn faults_say_what_is_wrong() {
        let schema = parse("a/B", "float64[] xs\nfloat64 y\n", Dialect::Ros2).unwrap();
        let mut b = Bytes::cdr(false);
        b.u32(2).f64(1.0).f64(2.0).f64(3.0);
        assert_eq!(
            decode(&schema, Wire::Cdr, &["xs[2]"], false, &b.buf).unwrap_err(),
            Fault::Index { value: 0, index: 2, len: 2 }
        );
        assert_eq!(decode(&schema, Wire::Cdr, &["y", "xs[1]"], false, &b.buf).unwrap().values, [3.0, 2.0]);
        // A count larger than the message.
        let mut b = Bytes::cdr(false);
        b.u32(1_000_000).f64(1.0);
        let fault = decode(&schema, Wire::Cdr, &["y"], false, &b.buf).unwrap_err();
        assert!(matches!(fault, Fault::Short { len: 20, .. }), "{fault:?}");
        assert_eq!(decode(&schema, Wire::Cdr, &["y"], false, &[0, 1]).unwrap_err(), Fault::Short { need: 4, len: 2 });
        let xcdr2 = [0x00, 0x07, 0, 0, 0, 0, 0, 0];
        let Fault::Other(reason) = decode(&schema, Wire::Cdr, &["y"], false, &xcdr2).unwrap_err() else { panic!() };
        assert!(reason.contains("0x0007") && reason.contains("XCDR1"), "{reason}");
    }

    #[test]
    fn paths_resolve_to_numbers_or_say_why_not() {
        let schema = parse("geometry_msgs/Thing", ROS1_DEF, Dialect::Ros1).unwrap();
        let resolve_str = |p: &str| FieldPath::parse(p).ok_or(PathError::NoField).and_then(|p| resolve(&schema, &p));
        assert!(resolve_str("ps[3].y").is_ok());
        for bad in ["nope", "a[0]", "p.z", "ps.x", "header.stamp.sec", "xs[-1]", "xs[]", "", "a.", "s.x"] {
            assert_eq!(resolve_str(bad).unwrap_err(), PathError::NoField, "{bad}");
        }
        let not_numeric = |p: &str| match resolve_str(p).unwrap_err() {
            PathError::NotNumeric(found) => found,
            e => panic!("{p}: {e:?}"),
        };
        assert_eq!(not_numeric("s"), "a string");
        assert_eq!(not_numeric("p"), "a message (geometry_msgs/Point)");
        assert_eq!(not_numeric("xs"), "an array (float64[]); name one element, e.g. `xs[0]`");
        assert_eq!(not_numeric("fixed"), "an array (int16[2]); name one element, e.g. `fixed[0]`");
        assert_eq!(
            numeric_paths(&schema),
            [
                "header.seq",
                "header.stamp",
                "a",
                "xs[i]",
                "fixed[i]",
                "p.x",
                "p.y",
                "ps[i].x",
                "ps[i].y",
                "d",
                "neg",
                "flag",
                "big"
            ]
        );
    }

    #[test]
    fn fields_before_a_wstring_read_and_fields_after_it_fail_when_reached() {
        let schema = parse("a/B", "float64 x\nwstring w\nfloat64 y\n", Dialect::Ros2).unwrap();
        let mut b = Bytes::cdr(false);
        b.f64(1.5).u32(0).f64(2.5);
        assert_eq!(decode(&schema, Wire::Cdr, &["x"], false, &b.buf).unwrap().values, [1.5]);
        let Fault::Other(reason) = decode(&schema, Wire::Cdr, &["y"], false, &b.buf).unwrap_err() else { panic!() };
        assert!(reason.contains("wstring"), "{reason}");
    }

    #[test]
    fn seconds_keep_nanoseconds_of_unix_times() {
        let base = seconds(1_700_000_000_000_000_000);
        assert_eq!(base, 1.7e9);
        // f64 resolves 0.24 µs at 1.7e9 s; converting the nanoseconds apart keeps that much.
        assert!((seconds(1_700_000_000_000_001_000) - base - 1e-6).abs() < 2.4e-7);
        assert_eq!(seconds(-500_000_000), -0.5);
    }
}
