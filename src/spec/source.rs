//! `SpecSource`: the spec text plus `--set` overrides, turned into an `ExperimentSpec` with every error located.
//! serde stops at the first error; we remove the offending key and go again, so one run reports them all.

use std::path::{Path, PathBuf};

use serde_yaml::{Mapping, Value};

use super::check::check;
use super::error::{Origin, SpecError, SpecErrors};
use super::experiment::ExperimentSpec;
use super::position::{Location, PositionIndex};
use super::tagged::{decode, dotted, join_path};

/// At most this many problems are reported from one spec.
const MAX_ERRORS: usize = 20;
/// Bound on deserialization passes (each fixes one problem or tries one placeholder).
const MAX_ATTEMPTS: usize = 200;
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

/// A `--set PATH=VALUE` override; the value is parsed as YAML (`5`, `mse`, `[1, 2]`).
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub raw: String,
    pub path: String,
    pub value: Value,
}

impl Override {
    pub fn parse(raw: &str) -> Result<Self, SpecError> {
        let bad = |message: &str| SpecError::BadOverride { raw: raw.to_string(), message: message.to_string() };
        let (path, value) = raw.split_once('=').ok_or_else(|| bad("expected PATH=VALUE, e.g. train.epochs=5"))?;
        let path = path.trim();
        if path.is_empty() || path.split('.').any(str::is_empty) {
            return Err(bad("the path must be dot-separated keys, e.g. data.samples"));
        }
        let value: Value = serde_yaml::from_str(value).map_err(|e| bad(&format!("the value is not YAML: {e}")))?;
        Ok(Self { raw: raw.to_string(), path: path.to_string(), value })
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
    pub fn read(file: &Path) -> Result<Self, SpecError> {
        let text = std::fs::read_to_string(file)
            .map_err(|e| SpecError::Read { file: file.to_path_buf(), reason: e.to_string() })?;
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
        let spec = self.parse()?;
        let problems = check(&spec);
        if problems.is_empty() {
            Ok(spec)
        } else {
            Err(SpecErrors(problems.into_iter().map(|p| self.error_at(&p.field, with_allowed(&p.message))).collect()))
        }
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
        for _ in 0..MAX_ATTEMPTS {
            let err = match serde_path_to_error::deserialize::<_, ExperimentSpec>(value.clone()) {
                Ok(spec) if errors.is_empty() => return Ok(spec),
                Ok(_) => break,
                Err(err) => err,
            };
            let outer = dotted(err.path());
            let (inner, message) = decode(&err.into_inner().to_string());
            let path = join_path(&outer, &inner);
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
            Some(o) => Origin::Override(o.raw.clone()),
            None => Origin::File { file: self.file.clone(), location },
        }
    }

    /// The YAML document with the overrides applied.
    fn document(&self) -> Result<Value, SpecErrors> {
        let mut value: Value = serde_yaml::from_str(&self.text).map_err(|e| {
            let location = e
                .location()
                .map_or(Location { line: 1, column: 1 }, |l| Location { line: l.line(), column: l.column() });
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
            set(&mut value, &o.path, o.value.clone())
                .map_err(|message| SpecError::BadOverride { raw: o.raw.clone(), message })?;
        }
        Ok(value)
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
                let slot = part
                    .parse::<usize>()
                    .ok()
                    .and_then(|ix| seq.get_mut(ix))
                    .ok_or_else(|| format!("`{part}` is not an index of this list (it has {len} items)"))?;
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
        assert!(set(&mut doc, "q.7", Value::Null).unwrap_err().contains("not an index"));
        assert!(set(&mut doc, "data.dt.x", Value::Null).unwrap_err().contains("`data.dt` is not a mapping"));
        assert!(Override::parse("no-equals").is_err());
        assert!(Override::parse("a..b=1").is_err());
    }
}
