//! Message definitions as bags carry them: the `.msg` text of a type followed by the text of every type it uses, each
//! after a line of `=` and a `MSG: pkg/Type` line. ROS 1 bags store it in each connection, ROS 2 MCAP bags in each
//! schema. Parsing it is what lets a reader decode a lab's own message types without generated code.

use std::collections::HashMap;

/// The deepest nesting of message types a definition may have. ROS messages nest a handful of levels; the limit
/// keeps the recursive resolver (and the plans compiled from it) off the end of the stack on a hostile file.
pub(crate) const MAX_DEPTH: usize = 64;

/// Which ROS wrote the definition: the two differ in what a few type names mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum Dialect {
    Ros1,
    Ros2,
}

/// A fixed-size value on the wire. `Time`, `Duration` and `SecNanosec` are read as seconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Prim {
    Bool,
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
    /// ROS 1 `time`: uint32 seconds, uint32 nanoseconds.
    Time,
    /// ROS 1 `duration`: int32 seconds, int32 nanoseconds.
    Duration,
    /// ROS 2 `builtin_interfaces/Time` and `Duration`: int32 seconds, uint32 nanoseconds.
    SecNanosec,
}

impl Prim {
    /// Bytes on the wire.
    pub(crate) fn size(self) -> usize {
        match self {
            Prim::Bool | Prim::I8 | Prim::U8 => 1,
            Prim::I16 | Prim::U16 => 2,
            Prim::I32 | Prim::U32 | Prim::F32 => 4,
            Prim::I64 | Prim::U64 | Prim::F64 | Prim::Time | Prim::Duration | Prim::SecNanosec => 8,
        }
    }

    /// CDR alignment: a primitive's own size, except that the two-part times align as their 4-byte halves.
    pub(crate) fn cdr_align(self) -> usize {
        match self {
            Prim::Time | Prim::Duration | Prim::SecNanosec => 4,
            p => p.size(),
        }
    }

    /// The name a definition gives the type.
    pub(crate) fn ros_name(self) -> &'static str {
        match self {
            Prim::Bool => "bool",
            Prim::I8 => "int8",
            Prim::U8 => "uint8",
            Prim::I16 => "int16",
            Prim::U16 => "uint16",
            Prim::I32 => "int32",
            Prim::U32 => "uint32",
            Prim::I64 => "int64",
            Prim::U64 => "uint64",
            Prim::F32 => "float32",
            Prim::F64 => "float64",
            Prim::Time => "time",
            Prim::Duration => "duration",
            Prim::SecNanosec => "builtin_interfaces/Time",
        }
    }

    /// A time stamp, usable as a series' time axis.
    pub(crate) fn is_time(self) -> bool {
        matches!(self, Prim::Time | Prim::SecNanosec)
    }
}

/// What one element of a field is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Base {
    Prim(Prim),
    String,
    /// ROS 2 only; neither readable nor skippable, because DDS implementations disagree on its width.
    WString,
    /// Index into [`Schema::types`].
    Msg(usize),
}

/// Whether a field is one element, a fixed array `T[N]`, or a sequence `T[]` / `T[<=N]` (same wire form).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Array {
    Single,
    Fixed(usize),
    Seq,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Field {
    pub name: String,
    pub base: Base,
    pub array: Array,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct MsgType {
    /// `pkg/Type`, the `msg/` infix of ROS 2 names removed.
    pub name: String,
    pub fields: Vec<Field>,
}

/// A parsed definition: the message type and every type reachable from it, all names resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Schema {
    pub dialect: Dialect,
    /// `types[0]` is the message type itself.
    pub types: Vec<MsgType>,
}

/// `pkg/msg/Type` → `pkg/Type`; other names unchanged.
pub(crate) fn normalize_type(name: &str) -> String {
    let name = name.trim();
    match name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, "msg", ty] => format!("{pkg}/{ty}"),
        _ => name.to_string(),
    }
}

fn primitive(name: &str, dialect: Dialect) -> Option<Base> {
    let prim = match name {
        "bool" => Prim::Bool,
        "int8" => Prim::I8,
        "uint8" => Prim::U8,
        "int16" => Prim::I16,
        "uint16" => Prim::U16,
        "int32" => Prim::I32,
        "uint32" => Prim::U32,
        "int64" => Prim::I64,
        "uint64" => Prim::U64,
        "float32" => Prim::F32,
        "float64" => Prim::F64,
        // ROS 1 `byte` is a deprecated int8; ROS 2 `byte` is an octet (unsigned). `char` is uint8 in both.
        "byte" if dialect == Dialect::Ros1 => Prim::I8,
        "byte" | "char" => Prim::U8,
        "time" => Prim::Time,
        "duration" => Prim::Duration,
        "string" => return Some(Base::String),
        "wstring" if dialect == Dialect::Ros2 => return Some(Base::WString),
        _ => {
            // Bounded strings, `string<=10`.
            let (head, bound) = name.split_once("<=")?;
            bound.parse::<usize>().ok()?;
            return match head {
                "string" => Some(Base::String),
                "wstring" if dialect == Dialect::Ros2 => Some(Base::WString),
                _ => None,
            };
        }
    };
    Some(Base::Prim(prim))
}

/// One field as written, its type not yet resolved.
struct RawField {
    name: String,
    base: String,
    array: Array,
}

struct RawType {
    fields: Vec<RawField>,
}

/// Splits a `T[…]` type into `T` and its array kind.
fn parse_array(token: &str, line: usize) -> Result<(&str, Array), String> {
    let Some(open) = token.find('[') else {
        return Ok((token, Array::Single));
    };
    let inner =
        token[open + 1..].strip_suffix(']').ok_or_else(|| format!("line {line}: cannot read the type `{token}`"))?;
    let array = if inner.is_empty() || inner.starts_with("<=") {
        Array::Seq
    } else {
        Array::Fixed(inner.parse().map_err(|_| format!("line {line}: cannot read the array size in `{token}`"))?)
    };
    Ok((&token[..open], array))
}

/// Reads the fields of one type's text. Comments, constants (`int32 X=5`) and ROS 2 default values (`int32 x 5`)
/// are not fields and are passed over.
fn parse_block(text: &str, first_line: usize) -> Result<RawType, String> {
    let mut fields = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let number = first_line + i;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (token, rest) = line.split_once(char::is_whitespace).unwrap_or((line, ""));
        let rest = rest.trim_start();
        let name_len = rest.find(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).unwrap_or(rest.len());
        let (name, after) = rest.split_at(name_len);
        if name.is_empty() {
            return Err(format!("line {number}: `{line}` is not a field"));
        }
        if after.trim_start().starts_with('=') {
            continue; // a constant
        }
        let (base, array) = parse_array(token, number)?;
        fields.push(RawField { name: name.to_string(), base: base.to_string(), array });
    }
    Ok(RawType { fields })
}

fn is_separator(line: &str) -> bool {
    let line = line.trim();
    line.len() >= 3 && line.bytes().all(|b| b == b'=')
}

/// Definitions the file may leave out because every ROS installation has them.
fn builtin_text(name: &str, dialect: Dialect) -> Option<&'static str> {
    match (name, dialect) {
        ("std_msgs/Header", Dialect::Ros1) => Some("uint32 seq\ntime stamp\nstring frame_id\n"),
        ("std_msgs/Header", Dialect::Ros2) => Some("builtin_interfaces/Time stamp\nstring frame_id\n"),
        _ => None,
    }
}

/// Parses `text`, the definition of `type_name` with the definitions of the types it uses.
pub(crate) fn parse(type_name: &str, text: &str, dialect: Dialect) -> Result<Schema, String> {
    let root = normalize_type(type_name);
    if text.trim().is_empty() {
        return Err("the definition is empty".into());
    }
    // Blocks: the type itself first, then one per `MSG:` header.
    let mut blocks: Vec<(String, String, usize)> = vec![(root.clone(), String::new(), 1)];
    let mut lines = text.lines().enumerate().peekable();
    while let Some((i, line)) = lines.next() {
        if is_separator(line) {
            // The header line follows, perhaps after blank lines.
            while lines.peek().is_some_and(|(_, l)| l.trim().is_empty()) {
                lines.next();
            }
            let Some((j, header)) = lines.next() else { break };
            let header = header.trim();
            if let Some(name) = header.strip_prefix("MSG:") {
                blocks.push((normalize_type(name), String::new(), j + 2));
            } else if header.starts_with("IDL:") {
                return Err("the definition is IDL, which this reader does not parse (only .msg text)".into());
            } else {
                return Err(format!(
                    "line {}: expected `MSG: pkg/Type` after a separator line, found `{header}`",
                    j + 1
                ));
            }
            continue;
        }
        let block = blocks.last_mut().expect("the root block");
        if block.1.is_empty() {
            block.2 = i + 1;
        }
        block.1.push_str(line);
        block.1.push('\n');
    }
    let mut raw: HashMap<String, (RawType, usize)> = HashMap::new();
    for (name, body, line) in blocks {
        let parsed = parse_block(&body, line)?;
        // A writer may repeat a type; the first text wins, as ROS tools do.
        raw.entry(name).or_insert((parsed, line));
    }
    Resolver { dialect, raw, index: HashMap::new(), types: Vec::new() }.finish(&root)
}

struct Resolver {
    dialect: Dialect,
    raw: HashMap<String, (RawType, usize)>,
    index: HashMap<String, usize>,
    types: Vec<MsgType>,
}

impl Resolver {
    fn finish(mut self, root: &str) -> Result<Schema, String> {
        self.resolve(root, &mut Vec::new())?;
        Ok(Schema { dialect: self.dialect, types: self.types })
    }

    /// The full name a type token means inside a type of package `pkg`.
    fn full_name(&self, token: &str, pkg: &str) -> String {
        if token.contains('/') {
            normalize_type(token)
        } else if token == "Header" {
            "std_msgs/Header".to_string()
        } else {
            format!("{pkg}/{token}")
        }
    }

    /// Index of type `name` in `types`, resolving it and the types it uses first.
    fn resolve(&mut self, name: &str, stack: &mut Vec<String>) -> Result<usize, String> {
        if let Some(&index) = self.index.get(name) {
            return Ok(index);
        }
        if stack.iter().any(|s| s == name) {
            return Err(format!("type {name} contains itself"));
        }
        if stack.len() >= MAX_DEPTH {
            return Err(format!("types nest more than {MAX_DEPTH} levels deep (at {name})"));
        }
        if !self.raw.contains_key(name) {
            let text = builtin_text(name, self.dialect).ok_or_else(|| {
                let user = stack.last().map_or(String::new(), |s| format!("{s} uses "));
                format!("{user}{name}, whose definition the file does not carry")
            })?;
            let parsed = parse_block(text, 1).expect("built-in definitions parse");
            self.raw.insert(name.to_string(), (parsed, 1));
        }
        let pkg = name.split('/').next().unwrap_or_default().to_string();
        let (raw_fields, _) = self.raw.remove(name).expect("checked above");
        stack.push(name.to_string());
        let mut fields = Vec::with_capacity(raw_fields.fields.len());
        for f in &raw_fields.fields {
            let base = match primitive(&f.base, self.dialect) {
                Some(base) => base,
                None => {
                    let full = self.full_name(&f.base, &pkg);
                    // Fixed builtins of every ROS 2 installation: read them as seconds, whatever the text says.
                    if full == "builtin_interfaces/Time" || full == "builtin_interfaces/Duration" {
                        Base::Prim(Prim::SecNanosec)
                    } else {
                        Base::Msg(self.resolve(&full, stack)?)
                    }
                }
            };
            fields.push(Field { name: f.name.clone(), base, array: f.array });
        }
        stack.pop();
        // ROS 2 serializes an empty message as one placeholder byte (rosidl adds this member).
        if fields.is_empty() && self.dialect == Dialect::Ros2 {
            fields.push(Field {
                name: "structure_needs_at_least_one_member".into(),
                base: Base::Prim(Prim::U8),
                array: Array::Single,
            });
        }
        let index = self.types.len();
        self.types.push(MsgType { name: name.to_string(), fields });
        self.index.insert(name.to_string(), index);
        // The root must be types[0]: it is resolved first but pushed last, so move it.
        if stack.is_empty() && index != 0 {
            self.types.swap(0, index);
            let remap = |i: usize| {
                if i == index {
                    0
                } else if i == 0 {
                    index
                } else {
                    i
                }
            };
            for ty in &mut self.types {
                for f in &mut ty.fields {
                    if let Base::Msg(i) = &mut f.base {
                        *i = remap(*i);
                    }
                }
            }
            for v in self.index.values_mut() {
                *v = remap(*v);
            }
            return Ok(0);
        }
        Ok(index)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field<'a>(schema: &'a Schema, ty: &str, name: &str) -> &'a Field {
        let t = schema.types.iter().find(|t| t.name == ty).unwrap_or_else(|| panic!("no type {ty}"));
        t.fields.iter().find(|f| f.name == name).unwrap_or_else(|| panic!("no field {name}"))
    }

    fn msg_name(schema: &Schema, base: &Base) -> String {
        match base {
            Base::Msg(i) => schema.types[*i].name.clone(),
            other => panic!("{other:?} is not a message"),
        }
    }

    #[test]
    fn ros1_definition_with_comments_constants_and_nested_types() {
        let text = "\
# A comment line
Header header
uint8 MODE_IDLE=0      # a constant
string NAME = some # text, still the constant's value
int32 X=5
Joint[] joints  # unqualified: same package
float32[3] pressure
byte b
char c
time t
duration d
string<=8 bounded
================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id

================================================================================
MSG: rad_msgs/Joint
float64 angle
";
        let s = parse("rad_msgs/BellowsArmState", text, Dialect::Ros1).unwrap();
        assert_eq!(s.types[0].name, "rad_msgs/BellowsArmState");
        let names: Vec<_> = s.types[0].fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["header", "joints", "pressure", "b", "c", "t", "d", "bounded"]);
        assert_eq!(msg_name(&s, &field(&s, "rad_msgs/BellowsArmState", "header").base), "std_msgs/Header");
        let joints = field(&s, "rad_msgs/BellowsArmState", "joints");
        assert_eq!(msg_name(&s, &joints.base), "rad_msgs/Joint");
        assert_eq!(joints.array, Array::Seq);
        let pressure = field(&s, "rad_msgs/BellowsArmState", "pressure");
        assert_eq!((pressure.base.clone(), pressure.array), (Base::Prim(Prim::F32), Array::Fixed(3)));
        assert_eq!(field(&s, "rad_msgs/BellowsArmState", "b").base, Base::Prim(Prim::I8));
        assert_eq!(field(&s, "rad_msgs/BellowsArmState", "c").base, Base::Prim(Prim::U8));
        assert_eq!(field(&s, "rad_msgs/BellowsArmState", "t").base, Base::Prim(Prim::Time));
        assert_eq!(field(&s, "rad_msgs/BellowsArmState", "d").base, Base::Prim(Prim::Duration));
        assert_eq!(field(&s, "rad_msgs/BellowsArmState", "bounded").base, Base::String);
        assert_eq!(field(&s, "std_msgs/Header", "stamp").base, Base::Prim(Prim::Time));
    }

    #[test]
    fn ros2_definition_with_defaults_bounds_and_msg_infix() {
        let text = "\
std_msgs/Header header
int16 count -7
string name \"has # inside\"
int32[] a [1, 2]
float64[<=4] bounded
rad_msgs/msg/Joint[2] pair
byte octet
std_msgs/Empty nothing
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: rad_msgs/msg/Joint
builtin_interfaces/msg/Duration age
================================================================================
MSG: std_msgs/Empty
";
        let s = parse("rad_msgs/msg/Arm", text, Dialect::Ros2).unwrap();
        assert_eq!(s.types[0].name, "rad_msgs/Arm");
        let names: Vec<_> = s.types[0].fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["header", "count", "name", "a", "bounded", "pair", "octet", "nothing"]);
        assert_eq!(field(&s, "rad_msgs/Arm", "bounded").array, Array::Seq);
        assert_eq!(field(&s, "rad_msgs/Arm", "pair").array, Array::Fixed(2));
        assert_eq!(msg_name(&s, &field(&s, "rad_msgs/Arm", "pair").base), "rad_msgs/Joint");
        assert_eq!(field(&s, "rad_msgs/Arm", "octet").base, Base::Prim(Prim::U8));
        assert_eq!(field(&s, "std_msgs/Header", "stamp").base, Base::Prim(Prim::SecNanosec));
        assert_eq!(field(&s, "rad_msgs/Joint", "age").base, Base::Prim(Prim::SecNanosec));
        // An empty ROS 2 message still takes one byte on the wire.
        assert_eq!(field(&s, "std_msgs/Empty", "structure_needs_at_least_one_member").base, Base::Prim(Prim::U8));
    }

    #[test]
    fn header_may_be_left_out_but_other_types_may_not() {
        let s = parse("a/B", "Header header\nfloat64 x\n", Dialect::Ros1).unwrap();
        assert_eq!(field(&s, "std_msgs/Header", "seq").base, Base::Prim(Prim::U32));
        let err = parse("a/B", "float64 x\nother/Missing m\n", Dialect::Ros2).unwrap_err();
        assert_eq!(err, "a/B uses other/Missing, whose definition the file does not carry");
    }

    #[test]
    fn bad_definitions_are_refused_with_the_line() {
        assert_eq!(parse("a/B", "float64\n", Dialect::Ros1).unwrap_err(), "line 1: `float64` is not a field");
        assert_eq!(
            parse("a/B", "float64 x\nint32[x] y\n", Dialect::Ros1).unwrap_err(),
            "line 2: cannot read the array size in `int32[x]`"
        );
        assert_eq!(parse("a/B", "  \n", Dialect::Ros1).unwrap_err(), "the definition is empty");
        let cyclic = "a/C c\n====\nMSG: a/C\na/B b\n";
        assert_eq!(parse("a/B", cyclic, Dialect::Ros1).unwrap_err(), "type a/B contains itself");
        let idl =
            "================================================================================\nIDL: a/B\nmodule a {};";
        assert!(parse("a/B", idl, Dialect::Ros2).unwrap_err().contains("IDL"));
    }

    #[test]
    fn root_is_first_and_references_stay_right_after_reordering() {
        let text = "a/C c\nfloat64 x\n====\nMSG: a/C\na/D d\n====\nMSG: a/D\nint8 y\n";
        let s = parse("a/B", text, Dialect::Ros1).unwrap();
        assert_eq!(s.types[0].name, "a/B");
        assert_eq!(msg_name(&s, &s.types[0].fields[0].base), "a/C");
        assert_eq!(msg_name(&s, &field(&s, "a/C", "d").base), "a/D");
    }
}
