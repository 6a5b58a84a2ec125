//! Internally tagged enums (`plant: {kind: grub, …}`) deserialized so that errors inside a variant keep their field
//! path. serde's derived tagged enums buffer the variant and lose both path and location; here the variant is
//! deserialized through `serde_path_to_error` and its inner path travels inside the error message to the loader.

use serde::de::DeserializeOwned;

/// Separates an inner field path from the message inside a custom serde error.
const MARK: char = '\u{1f}';

/// Encodes `inner_path` (relative to the enum's own path) and `message` into one serde error message.
pub(crate) fn encode(inner_path: &str, message: &str) -> String {
    format!("{MARK}{inner_path}{MARK}{message}")
}

/// Splits a message made by [`encode`] into (inner path, message); plain messages have an empty inner path.
pub(crate) fn decode(message: &str) -> (String, String) {
    let mut parts = message.splitn(3, MARK);
    match (parts.next(), parts.next(), parts.next()) {
        (Some(""), Some(path), Some(rest)) => (path.to_string(), rest.to_string()),
        _ => (String::new(), message.to_string()),
    }
}

/// Joins dotted paths, skipping empty parts.
pub(crate) fn join_path(a: &str, b: &str) -> String {
    match (a.is_empty(), b.is_empty()) {
        (true, _) => b.to_string(),
        (_, true) => a.to_string(),
        _ => format!("{a}.{b}"),
    }
}

/// Dotted path of a `serde_path_to_error` path (`data.generator.kind`, `q.0`).
pub(crate) fn dotted(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let parts: Vec<String> = path
        .iter()
        .filter_map(|seg| match seg {
            Segment::Seq { index } => Some(index.to_string()),
            Segment::Map { key } => Some(key.clone()),
            Segment::Enum { variant } => Some(variant.clone()),
            Segment::Unknown => None,
        })
        .collect();
    parts.join(".")
}

/// Deserializes one variant's body; on error returns an [`encode`]d message carrying the path inside the variant.
pub(crate) fn variant<T: DeserializeOwned>(body: serde_yaml::Value) -> Result<T, String> {
    serde_path_to_error::deserialize(body).map_err(|err| {
        let outer = dotted(err.path());
        let (inner, message) = decode(&err.into_inner().to_string());
        encode(&join_path(&outer, &inner), &message)
    })
}

/// Implements `Deserialize` for an enum tagged by `$tag`, each variant wrapping one struct.
macro_rules! tagged_enum {
    ($ty:ident, $tag:literal, { $($name:literal => $variant:ident($inner:ty)),+ $(,)? }) => {
        impl<'de> serde::Deserialize<'de> for $ty {
            fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                use serde::de::Error as _;
                let mut body = serde_yaml::Mapping::deserialize(deserializer)?;
                let tag = body.remove($tag).ok_or_else(|| D::Error::missing_field($tag))?;
                let allowed: &[&str] = &[$($name),+];
                let Some(tag) = tag.as_str().map(str::to_owned) else {
                    return Err(D::Error::custom($crate::spec::tagged::encode(
                        $tag,
                        &format!("expected a string, one of {}", allowed.join(", ")),
                    )));
                };
                let body = serde_yaml::Value::Mapping(body);
                let result = match tag.as_str() {
                    $($name => $crate::spec::tagged::variant::<$inner>(body).map($ty::$variant),)+
                    other => Err($crate::spec::tagged::encode(
                        $tag,
                        &format!("unknown variant `{other}`, expected one of {}",
                            allowed.iter().map(|a| format!("`{a}`")).collect::<Vec<_>>().join(", ")),
                    )),
                };
                result.map_err(D::Error::custom)
            }
        }
    };
}
pub(crate) use tagged_enum;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_decode_round_trip_and_plain_messages() {
        let m = encode("a.b", "bad value");
        assert_eq!(decode(&m), ("a.b".to_string(), "bad value".to_string()));
        assert_eq!(decode("plain"), (String::new(), "plain".to_string()));
        assert_eq!(join_path("", "x"), "x");
        assert_eq!(join_path("x", ""), "x");
        assert_eq!(join_path("x", "y"), "x.y");
    }
}
