//! `SpecSource`: the spec text plus `--set` overrides, turned into an `ExperimentSpec` with every error located.
//! serde stops at the first error; we remove the offending key and go again, so one run reports them all.

use std::path::{Path, PathBuf};

use serde_yaml::{Mapping, Value};

use super::check::{check, Problem};
use super::error::{Origin, SpecError, SpecErrors};
use super::experiment::ExperimentSpec;
use super::position::{IndexStop, Location, PositionIndex, MAX_DEPTH};
use super::tagged::{decode, dotted, join_path};

/// At most this many problems are reported from one spec.
const MAX_ERRORS: usize = 20;
/// Bound on deserialization passes (each fixes one problem or tries one placeholder).
const MAX_ATTEMPTS: usize = 200;
/// Bound on the text the passes deserialize in all, so that a large spec costs a few passes' time, not 200.
const PASS_BYTES: usize = 16 << 20;
/// The largest spec file read: the shipped specs are a few KB, and a long list (a reference's steps) a few hundred;
/// data belongs in the files a spec names. A cap keeps the parser's memory (about 100 bytes per YAML node) bounded.
pub const MAX_SPEC_BYTES: u64 = 4 << 20;
/// Stand-ins for missing fields, tried in order until one has the right type.
static PLACEHOLDERS: std::sync::LazyLock<[Value; 5]> = std::sync::LazyLock::new(|| {
    [
        Value::Number(1.into()),
        Value::String(String::new()),
        Value::Sequence(Vec::new()),
        Value::Mapping(Mapping::new()),
        Value::Bool(false),
    ]
});

/// A `--set PATH=VALUE` override; the value is parsed as YAML (`5`, `mse`, `[1, 2]`). A command-line flag that
/// duplicates a spec key (`moldy emulate --duration`) is an override too, so the key's own check judges it.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub raw: String,
    pub path: String,
    pub value: Value,
    /// The flag as the user gave it (`--duration -5`), when the override comes from one rather than `--set`.
    pub flag: Option<String>,
}

impl Override {
    /// The override a flag makes: `shown` is how messages name it (`--duration -5`).
    pub fn flag(shown: String, path: &str, value: Value) -> Self {
        let raw = format!("{path}={}", serde_yaml::to_string(&value).unwrap_or_default().trim_end());
        Self { raw, path: path.to_string(), value, flag: Some(shown) }
    }

    /// Where a value from this override came from, for messages.
    fn origin(&self) -> Origin {
        match &self.flag {
            Some(shown) => Origin::Flag(shown.clone()),
            None => Origin::Override(self.raw.clone()),
        }
    }

    /// An error applying this override: a flag's names the flag, a `--set`'s its argument.
    fn failed(&self, message: String) -> SpecError {
        match &self.flag {
            Some(_) => SpecError::Invalid { origin: self.origin(), field: self.path.clone(), message },
            None => SpecError::BadOverride { raw: self.raw.clone(), message },
        }
    }

    pub fn parse(raw: &str) -> Result<Self, SpecError> {
        let bad = |message: &str| SpecError::BadOverride { raw: raw.to_string(), message: message.to_string() };
        let (path, value) = raw.split_once('=').ok_or_else(|| bad("expected PATH=VALUE, e.g. train.epochs=5"))?;
        let path = path.trim();
        if path.is_empty() || path.split('.').any(str::is_empty) {
            return Err(bad("the path must be dot-separated keys, e.g. data.samples"));
        }
        let value: Value = serde_yaml::from_str(value).map_err(|e| bad(&format!("the value is not YAML: {e}")))?;
        Ok(Self { raw: raw.to_string(), path: path.to_string(), value, flag: None })
    }
}

/// The text of one spec file and the overrides applied on top of it.
#[derive(Debug, Clone)]
pub struct SpecSource {
    file: PathBuf,
    text: String,
    index: PositionIndex,
    overrides: Vec<Override>,
}

impl SpecSource {
    /// Reads a spec file: a regular file of at most [`MAX_SPEC_BYTES`] of UTF-8 text.
    pub fn read(file: &Path) -> Result<Self, SpecError> {
        use std::io::Read as _;
        let refuse = |reason: String| SpecError::Read { file: file.to_path_buf(), reason };
        // Judged before opening: opening a FIFO for reading waits for a writer, and a device may never end.
        let meta = std::fs::metadata(file).map_err(|e| refuse(e.to_string()))?;
        if !meta.is_file() {
            return Err(refuse(format!("it is {}, not a regular file", file_kind(&meta.file_type()))));
        }
        if meta.len() > MAX_SPEC_BYTES {
            return Err(too_big(file, meta.len()));
        }
        let mut bytes = Vec::with_capacity(meta.len() as usize);
        let opened = std::fs::File::open(file).map_err(|e| refuse(e.to_string()))?;
        // A file that grows while read is still cut just past the cap, and refused.
        opened.take(MAX_SPEC_BYTES + 1).read_to_end(&mut bytes).map_err(|e| refuse(e.to_string()))?;
        Self::from_bytes(file, bytes)
    }

    /// A spec from the bytes of `file`: at most [`MAX_SPEC_BYTES`] of UTF-8 text.
    pub fn from_bytes(file: &Path, bytes: Vec<u8>) -> Result<Self, SpecError> {
        if bytes.len() as u64 > MAX_SPEC_BYTES {
            return Err(too_big(file, bytes.len() as u64));
        }
        let text = String::from_utf8(bytes).map_err(|e| {
            let at = e.utf8_error().valid_up_to();
            let bytes = e.as_bytes();
            SpecError::Invalid {
                origin: Origin::File { file: file.to_path_buf(), location: Location::of_offset(bytes, at) },
                field: String::new(),
                message: format!(
                    "the spec is not UTF-8 text: byte {at} (0x{:02x}) cannot start a character here",
                    bytes[at]
                ),
            }
        })?;
        Ok(Self::from_text(file, text))
    }

    pub fn from_text(file: &Path, text: String) -> Self {
        let index = PositionIndex::build(&text);
        Self { file: file.to_path_buf(), text, index, overrides: Vec::new() }
    }

    pub fn with_overrides(mut self, overrides: Vec<Override>) -> Self {
        self.overrides = overrides;
        self
    }

    pub fn file(&self) -> &Path {
        &self.file
    }

    pub fn text(&self) -> &str {
        &self.text
    }

    pub fn overrides(&self) -> &[Override] {
        &self.overrides
    }

    /// Parses and checks the spec, reporting every problem found.
    pub fn load(&self) -> Result<ExperimentSpec, SpecErrors> {
        let mut spec = self.parse()?;
        let problems = self.checked(&mut spec);
        if problems.is_empty() {
            return Ok(spec);
        }
        // A problem the file alone does not have is the overrides' doing, even when it names another key (a
        // `--set` horizon that makes the population's memory too large): it names the override, not the file.
        let file_alone = match self.overrides.is_empty() {
            true => None,
            false => self.without_overrides().parse().ok().map(|mut s| self.checked(&mut s)),
        };
        let errors = problems.into_iter().map(|p| {
            let mut e = self.error_at(&p.field, with_allowed(&p.message));
            let theirs =
                file_alone.as_ref().is_some_and(|f| !f.iter().any(|q| q.field == p.field && q.message == p.message));
            if let (true, SpecError::Invalid { origin: origin @ Origin::File { .. }, .. }) = (theirs, &mut e) {
                if let Some(o) = self.closest_override(&p.field) {
                    *origin = o.origin();
                }
            }
            e
        });
        Err(SpecErrors(errors.collect()))
    }

    /// The problems of `spec`, once the files its plant names (a MuJoCo model) are loaded, relative to the spec
    /// file; only those files' problems when they cannot be loaded, as every other check would judge a robot that
    /// is not there.
    fn checked(&self, spec: &mut ExperimentSpec) -> Vec<Problem> {
        let dir = self.file.parent().unwrap_or(Path::new("."));
        let problems = spec.plant.load(dir);
        if problems.is_empty() {
            check(spec)
        } else {
            problems
        }
    }

    /// The same file without the overrides.
    fn without_overrides(&self) -> SpecSource {
        SpecSource { overrides: Vec::new(), ..self.clone() }
    }

    /// The override whose path shares the most leading keys with `field` (the last one given, on a tie).
    fn closest_override(&self, field: &str) -> Option<&Override> {
        let shared = |o: &Override| segments(&o.path).zip(segments(field)).take_while(|(a, b)| a == b).count();
        self.overrides.iter().max_by_key(|o| shared(o))
    }

    /// Deserializes the spec without the cross-field checks.
    ///
    /// To report more than the first problem, each bad key is removed and each missing one gets a placeholder
    /// (tried as a number, string, list, mapping, boolean until its type fits), and deserialization goes again.
    /// Errors under a placeholder are its own doing and are not reported.
    pub fn parse(&self) -> Result<ExperimentSpec, SpecErrors> {
        let mut value = self.document()?;
        let mut errors = Vec::new();
        let mut removed = Vec::<String>::new();
        let mut placeholders = Vec::<(String, usize)>::new();
        let attempts = MAX_ATTEMPTS.min((PASS_BYTES / self.text.len().max(1)).max(4));
        let mut last = String::new();
        for _ in 0..attempts {
            let err = match serde_path_to_error::deserialize::<_, ExperimentSpec>(value.clone()) {
                Ok(spec) if errors.is_empty() => return Ok(spec),
                Ok(_) => break,
                Err(err) => err,
            };
            let outer = dotted(err.path());
            let (inner, message) = decode(&err.into_inner().to_string());
            let path = join_path(&outer, &inner);
            last = message.clone();
            let under = |p: &str, q: &str| p == q || p.starts_with(&format!("{q}."));
            if let Some(name) = backticked(&message, "missing field `") {
                let field = join_path(&path, name);
                let own_doing = removed.contains(&field) || placeholders.iter().any(|(p, _)| under(&field, p));
                if !own_doing {
                    let origin = self.origin(&field, self.index.nearest_key(&path));
                    errors.push(SpecError::Invalid {
                        origin,
                        field: field.clone(),
                        message: "missing required field".into(),
                    });
                }
                if set(&mut value, &field, PLACEHOLDERS[0].clone()).is_err() {
                    break;
                }
                placeholders.push((field, 0));
            } else if let Some(slot) = placeholders.iter_mut().rev().find(|(p, _)| under(&path, p)) {
                slot.1 += 1;
                let (p, i) = slot.clone();
                match PLACEHOLDERS.get(i) {
                    Some(next) if set(&mut value, &p, next.clone()).is_ok() => {}
                    _ => break,
                }
            } else if let Some(name) = backticked(&message, "unknown field `") {
                let field = if path.rsplit('.').next() == Some(name) { path.clone() } else { join_path(&path, name) };
                errors.push(self.error_key(&field, with_allowed(&message)));
                if !remove(&mut value, &field) {
                    break;
                }
            } else {
                errors.push(self.error_at(&path, with_allowed(&message)));
                removed.push(path.clone());
                if path.is_empty() || !remove(&mut value, &path) {
                    break;
                }
            }
            if errors.len() >= MAX_ERRORS {
                break;
            }
        }
        if errors.is_empty() {
            // Every pass went to placeholders: say what serde said last rather than nothing.
            errors.push(SpecError::Invalid {
                origin: Origin::File { file: self.file.clone(), location: Location::START },
                field: String::new(),
                message: format!("the spec could not be read as a whole: {}", with_allowed(&last)),
            });
        }
        errors.sort_by_key(|e| match e {
            SpecError::Invalid { origin: Origin::File { location, .. }, .. } => (location.line, location.column),
            _ => (0, 0),
        });
        Err(SpecErrors(errors))
    }

    /// An error about the value at `field`, located where that value (or its nearest ancestor) is written.
    pub fn error_at(&self, field: &str, message: String) -> SpecError {
        let loc = self.index.value(field).unwrap_or_else(|| self.index.nearest_key(field));
        SpecError::Invalid { origin: self.origin(field, loc), field: field.to_string(), message }
    }

    fn error_key(&self, field: &str, message: String) -> SpecError {
        let loc = self.index.key(field).unwrap_or_else(|| self.index.nearest_key(field));
        SpecError::Invalid { origin: self.origin(field, loc), field: field.to_string(), message }
    }

    fn origin(&self, field: &str, location: Location) -> Origin {
        let from_override = self.overrides.iter().rev().find(|o| {
            field == o.path || field.starts_with(&format!("{}.", o.path)) || o.path.starts_with(&format!("{field}."))
        });
        match from_override {
            Some(o) => o.origin(),
            None => Origin::File { file: self.file.clone(), location },
        }
    }

    /// The YAML document with the overrides applied.
    fn document(&self) -> Result<Value, SpecErrors> {
        // The index has read the text with bounded depth; serde_yaml reads it only if it is shallow enough.
        let at = |location: Location| Origin::File { file: self.file.clone(), location };
        if let Some(IndexStop::TooDeep(location)) = self.index.stop() {
            return Err(SpecError::Invalid {
                origin: at(*location),
                field: String::new(),
                message: format!(
                    "malformed YAML: lists and mappings nested more than {MAX_DEPTH} deep (a spec needs fewer than 10)"
                ),
            }
            .into());
        }
        let duplicates = self.index.duplicates();
        if !duplicates.is_empty() {
            let errors = duplicates.iter().map(|d| SpecError::Invalid {
                origin: at(d.at),
                field: d.path.clone(),
                message: format!("duplicate key (first written at line {} column {})", d.first.line, d.first.column),
            });
            return Err(SpecErrors(errors.collect()));
        }
        let mut value: Value = serde_yaml::from_str(&self.text).map_err(|e| {
            let location = e.location().map_or(Location::START, |l| Location { line: l.line(), column: l.column() });
            // At the end of a text without a final newline serde_yaml names the line after the last: the end it is.
            let end = Location::of_offset(self.text.as_bytes(), self.text.len());
            let location = if location.line > end.line { end } else { location };
            let message = e.to_string();
            let message = message.split(" at line ").next().unwrap_or(&message).to_string();
            SpecError::Invalid {
                origin: Origin::File { file: self.file.clone(), location },
                field: String::new(),
                message: format!("malformed YAML: {message}"),
            }
        })?;
        if value.is_null() {
            value = Value::Mapping(Mapping::new());
        }
        if !value.is_mapping() {
            return Err(self.error_at("", "the spec must be a mapping of keys (name, plant, data, …)".into()).into());
        }
        for o in &self.overrides {
            write_default_list(&mut value, &o.path)
                .and_then(|()| set(&mut value, &o.path, o.value.clone()))
                .map_err(|message| o.failed(message))?;
        }
        Ok(value)
    }
}

fn too_big(file: &Path, size: u64) -> SpecError {
    SpecError::Read {
        file: file.to_path_buf(),
        reason: format!(
            "it is {size} bytes, more than the {} MiB a spec may be (put long data in a CSV file the spec names)",
            MAX_SPEC_BYTES >> 20
        ),
    }
}

/// What a file that is not a regular file is, for the message.
fn file_kind(kind: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt as _;
        if kind.is_fifo() {
            return "a FIFO (named pipe)";
        }
        if kind.is_socket() {
            return "a socket";
        }
        if kind.is_block_device() || kind.is_char_device() {
            return "a device";
        }
    }
    if kind.is_dir() {
        "a directory"
    } else {
        "something other than a file"
    }
}

/// The name inside the first backticks after `prefix`, if the message starts with it.
fn backticked<'a>(message: &'a str, prefix: &str) -> Option<&'a str> {
    let rest = message.strip_prefix(prefix)?;
    rest.split('`').next()
}

/// Rewrites serde's "…, expected one of `a`, `b`" into "… (allowed: a, b)".
fn with_allowed(message: &str) -> String {
    for sep in [", expected one of ", ", expected "] {
        if let Some((head, list)) = message.split_once(sep) {
            if !list.starts_with('`') {
                continue;
            }
            let names = list.replace(" or ", ", ").replace('`', "");
            return format!("{head} (allowed: {names})");
        }
    }
    if let Some((head, _)) = message.split_once(", there are no fields") {
        return format!("{head} (this section takes no fields)");
    }
    message.to_string()
}

fn segments(path: &str) -> impl Iterator<Item = &str> {
    path.split('.').filter(|s| !s.is_empty())
}

/// Writes `value` at `path`, creating mappings on the way; a sequence is indexed by a number.
fn set(root: &mut Value, path: &str, value: Value) -> Result<(), String> {
    let parts: Vec<&str> = segments(path).collect();
    let mut node = root;
    for (i, part) in parts.iter().enumerate() {
        let last = i + 1 == parts.len();
        node = match node {
            Value::Mapping(map) => {
                let key = Value::String(part.to_string());
                if last {
                    map.insert(key, value);
                    return Ok(());
                }
                map.entry(key).or_insert_with(|| Value::Mapping(Mapping::new()))
            }
            Value::Sequence(seq) => {
                let len = seq.len();
                let list = parts[..i].join(".");
                let slot = match part.parse::<usize>() {
                    Ok(ix) => seq.get_mut(ix).ok_or_else(|| {
                        format!("item {ix} is out of range: `{list}` has {len} items (numbered from 0)")
                    })?,
                    Err(_) => return Err(format!("`{list}` is a list: `{part}` is not an index of it")),
                };
                if last {
                    *slot = value;
                    return Ok(());
                }
                slot
            }
            _ => return Err(format!("`{}` is not a mapping", parts[..i].join("."))),
        };
    }
    Ok(())
}

/// An index into a list the file leaves at its default (`control.nempc.q.5`) sets an item of the list the spec
/// would have: that list is written into `doc` first, so the index sets its item or is out of range. Elsewhere
/// (`data.signals.NAME` names a mapping's key, not an index) `set` makes mappings as before.
fn write_default_list(doc: &mut Value, path: &str) -> Result<(), String> {
    let parts: Vec<&str> = segments(path).collect();
    let mut node = &*doc;
    let mut missing = None;
    for (i, part) in parts.iter().enumerate() {
        node = match node {
            Value::Mapping(map) => match map.get(*part) {
                Some(v) => v,
                None => {
                    missing = Some(i);
                    break;
                }
            },
            _ => return Ok(()),
        };
    }
    let Some(first_missing) = missing else { return Ok(()) };
    // The first key from the missing one on that is followed by an index names the list.
    let Some(i) = (first_missing..parts.len() - 1).find(|&k| parts[k + 1].parse::<usize>().is_ok()) else {
        return Ok(());
    };
    let index = parts[i + 1];
    let list = parts[..=i].join(".");
    let effective = serde_path_to_error::deserialize::<_, ExperimentSpec>(doc.clone())
        .ok()
        .and_then(|spec| serde_yaml::to_value(spec).ok())
        .and_then(|full| parts[..=i].iter().try_fold(full, |v, p| v.get(*p).cloned()));
    match effective {
        Some(Value::Sequence(items)) if items.is_empty() => Err(format!(
            "item {index} is out of range: `{list}` is not in the file and its default is an empty list; set it whole \
             (`{list}=[…]`)"
        )),
        Some(items @ Value::Sequence(_)) => set(doc, &list, items),
        // A spec that does not deserialize yet has no defaults to read: the override goes in as written, and the
        // deserializer judges it.
        _ => Ok(()),
    }
}

/// Removes the mapping entry at `path`; false when there is nothing removable (a list item, the root).
fn remove(root: &mut Value, path: &str) -> bool {
    let parts: Vec<&str> = segments(path).collect();
    let Some((last, parents)) = parts.split_last() else { return false };
    let mut node = root;
    for part in parents {
        node = match node {
            Value::Mapping(map) => match map.get_mut(*part) {
                Some(v) => v,
                None => return false,
            },
            _ => return false,
        };
    }
    match node {
        Value::Mapping(map) => map.remove(*last).is_some(),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn allowed_lists_are_rewritten() {
        assert_eq!(
            with_allowed("unknown variant `x`, expected one of `a`, `b`, `c`"),
            "unknown variant `x` (allowed: a, b, c)"
        );
        assert_eq!(with_allowed("unknown field `x`, expected `a` or `b`"), "unknown field `x` (allowed: a, b)");
        assert_eq!(
            with_allowed("invalid type: string \"a\", expected f64"),
            "invalid type: string \"a\", expected f64"
        );
    }

    #[test]
    fn overrides_parse_as_yaml_and_set_nested_paths() {
        let o = Override::parse("data.samples=2000").unwrap();
        assert_eq!(o.path, "data.samples");
        assert_eq!(o.value, Value::Number(2000.into()));
        let mut doc: Value = serde_yaml::from_str("data: {dt: 0.1}\nq: [1, 2]").unwrap();
        set(&mut doc, &o.path, o.value).unwrap();
        set(&mut doc, "q.1", Value::Number(5.into())).unwrap();
        set(&mut doc, "new.deep", Value::Bool(true)).unwrap();
        assert_eq!(
            doc,
            serde_yaml::from_str::<Value>("data: {dt: 0.1, samples: 2000}\nq: [1, 5]\nnew: {deep: true}").unwrap()
        );
        assert_eq!(
            set(&mut doc, "q.7", Value::Null).unwrap_err(),
            "item 7 is out of range: `q` has 2 items (numbered from 0)"
        );
        assert!(set(&mut doc, "data.dt.x", Value::Null).unwrap_err().contains("`data.dt` is not a mapping"));
        assert!(Override::parse("no-equals").is_err());
        assert!(Override::parse("a..b=1").is_err());
    }

    fn errors(text: &str, sets: &[&str]) -> Vec<String> {
        let overrides = sets.iter().map(|raw| Override::parse(raw).unwrap()).collect();
        let source = SpecSource::from_text(Path::new("t.yaml"), text.to_string()).with_overrides(overrides);
        source.load().unwrap_err().0.iter().map(ToString::to_string).collect()
    }

    const PENDULUM: &str = "name: x\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100}\n";

    #[test]
    fn the_text_is_judged_before_serde_yaml_reads_it() {
        let deep = format!("{PENDULUM}train: {}", "[".repeat(10_000));
        assert_eq!(
            errors(&deep, &[]),
            ["t.yaml:4:263: malformed YAML: lists and mappings nested more than 64 deep (a spec needs fewer than 10)"]
        );
        assert_eq!(
            errors(&format!("{PENDULUM}data: {{}}\nname: y\n"), &[]),
            [
                "t.yaml:4:1: data: duplicate key (first written at line 3 column 1)",
                "t.yaml:5:1: name: duplicate key (first written at line 1 column 1)"
            ]
        );
        let bytes = b"name: x\nplant: \xc3(\n".to_vec();
        let err = SpecSource::from_bytes(Path::new("t.yaml"), bytes).unwrap_err().to_string();
        assert_eq!(err, "t.yaml:2:8: the spec is not UTF-8 text: byte 15 (0xc3) cannot start a character here");
        let big = vec![b' '; MAX_SPEC_BYTES as usize + 1];
        assert!(SpecSource::from_bytes(Path::new("t.yaml"), big)
            .unwrap_err()
            .to_string()
            .contains("more than the 4 MiB"));
    }

    #[test]
    fn an_index_into_a_default_list_sets_its_item() {
        // `control.baselines` defaults to [pid, analytical]: the list is written, then its item set.
        let mut doc: Value = serde_yaml::from_str(PENDULUM).unwrap();
        write_default_list(&mut doc, "control.baselines.0").unwrap();
        assert_eq!(doc["control"]["baselines"], serde_yaml::from_str::<Value>("[pid, analytical]").unwrap());
        assert_eq!(
            errors(PENDULUM, &["control.baselines.0=analytical"]),
            ["--set control.baselines.0=analytical: control.baselines: `analytical` is listed twice"]
        );
        assert_eq!(
            errors(PENDULUM, &["control.baselines.2=pid"]),
            ["parse --set control.baselines.2=pid: item 2 is out of range: `control.baselines` has 2 items (numbered \
              from 0)"]
        );
        assert!(errors(PENDULUM, &["control.nempc.q.5=1"])[0].contains("its default is an empty list"));
        // A mapping's keys are still keys, numbers or not.
        let mut doc: Value = serde_yaml::from_str(PENDULUM).unwrap();
        write_default_list(&mut doc, "data.signals.0.topic").unwrap();
        assert_eq!(doc, serde_yaml::from_str::<Value>(PENDULUM).unwrap());
    }

    #[test]
    fn a_problem_only_an_override_makes_names_it() {
        let spec = format!("{PENDULUM}schedule: {{hold_max: 1}}\ntrain: {{epochs: 0}}\n");
        let mut found = errors(&spec, &["schedule.hold_min=3"]);
        found.sort();
        assert_eq!(
            found,
            [
                "--set schedule.hold_min=3: schedule.hold_max: cannot be less than `hold_min` (1 < 3)",
                "t.yaml:5:17: train.epochs: must be at least 1, got 0"
            ]
        );
        let flag = Override::flag("--duration -5".into(), "emulator.duration", Value::Number((-5.0).into()));
        let source = SpecSource::from_text(Path::new("t.yaml"), PENDULUM.to_string()).with_overrides(vec![flag]);
        assert_eq!(
            source.load().unwrap_err().to_string(),
            "--duration -5: emulator.duration: must be zero or positive, got -5"
        );
    }
}
