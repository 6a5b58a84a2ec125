//! What a spec names on disk, checked before anything runs: the path components moldy derives from it (the
//! experiment's figures directory) must be names the filesystem accepts, and every file a run will read (its data,
//! recordings, reference, the checkpoints it starts from) must exist as a regular file that can be opened. Paths
//! are relative to the spec file's directory, as the stages resolve them.

use std::path::Path;

use super::control::ReferenceSpec;
use super::data::DataSpec;
use super::experiment::ExperimentSpec;
use super::problems::{Problem, Problems};

/// The longest file name (one path component) Linux filesystems take, in bytes (`NAME_MAX`).
pub const NAME_MAX: usize = 255;

/// Why `name` cannot be one component of a path, if it cannot.
pub fn path_component(name: &str) -> Option<String> {
    if name.is_empty() || name == "." || name == ".." {
        Some(format!("`{name}` cannot name a file or directory"))
    } else if name.contains(['/', '\0']) {
        Some("a file name cannot hold `/` or a NUL byte".into())
    } else if name.len() > NAME_MAX {
        Some(format!("{} bytes long; a file name takes at most {NAME_MAX}", name.len()))
    } else {
        None
    }
}

pub use crate::util::files::readable_file;

/// Problems with the files `spec` names for a run to read, resolved against `spec_dir`; empty when each exists and
/// opens. Glob patterns of recordings are expanded (and judged) by the data stage's own lister, which the caller
/// runs; a literal recording path is judged here.
pub fn check_inputs(spec: &ExperimentSpec, spec_dir: &Path) -> Vec<Problem> {
    let mut c = Problems::default();
    let mut file = |field: &str, name: &str| {
        if let Some(reason) = readable_file(&spec_dir.join(name)) {
            c.fail(field, reason);
        }
    };
    match &spec.data {
        DataSpec::File(f) if !f.path.trim().is_empty() => file("data.path", &f.path),
        DataSpec::Recordings(r) => {
            for (i, name) in r.files.iter().enumerate() {
                if !name.contains(['*', '?', '[']) && !name.trim().is_empty() {
                    file(&format!("data.files.{i}"), name);
                }
            }
        }
        _ => {}
    }
    // A robot without a simulator runs no control trials, so its reference is never read.
    if let (ReferenceSpec::File(r), None) = (&spec.control.reference, spec.plant.no_simulator()) {
        if !r.path.trim().is_empty() {
            file("control.reference.path", &r.path);
        }
    }
    if let Some(p) = spec.train.start_from.as_ref().and_then(|s| s.checkpoint.as_ref()) {
        let path = spec_dir.join(p);
        if path.is_dir() {
            if let Some(reason) = checkpoint_dir(&path) {
                c.fail("train.start_from.checkpoint", reason);
            }
        } else if !p.trim().is_empty() {
            file("train.start_from.checkpoint", p);
        }
    }
    c.0.into_iter().map(|(field, message)| Problem { field, message }).collect()
}

/// Why the directory `dir` holds no checkpoint a run can read, if it does not: every `.safetensors` in it is read.
fn checkpoint_dir(dir: &Path) -> Option<String> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => return Some(format!("{}: {e}", dir.display())),
    };
    let mut any = false;
    for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
        if path.extension().is_some_and(|e| e == "safetensors") {
            if let Some(reason) = readable_file(&path) {
                return Some(reason);
            }
            any = true;
        }
    }
    (!any).then(|| format!("{} holds no .safetensors checkpoint", dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::SpecSource;

    #[test]
    fn path_components_are_what_the_filesystem_takes() {
        assert_eq!(path_component("loss_study"), None);
        assert_eq!(path_component(&"a".repeat(255)), None);
        assert_eq!(path_component(&"a".repeat(256)).unwrap(), "256 bytes long; a file name takes at most 255");
        // Bytes, not characters: 128 two-byte letters are 256 bytes.
        assert!(path_component(&"é".repeat(128)).unwrap().starts_with("256 bytes"));
        assert!(path_component("a/b").unwrap().contains('/'));
        assert!(path_component("a\0b").unwrap().contains("NUL"));
        assert!(path_component("..").is_some() && path_component("").is_some());
    }

    #[test]
    fn input_files_must_exist_as_readable_regular_files() {
        let tmp = crate::test_dir::TempDir::new("spec-files");
        let dir = tmp.0.clone();
        std::fs::create_dir_all(dir.join("ckpt")).unwrap();
        std::fs::write(dir.join("ref.csv"), "time,theta\n0,0\n").unwrap();
        let spec = |control: &str, start: &str| -> ExperimentSpec {
            let text = format!(
                "name: t\nplant: {{kind: pendulum}}\ndata: {{source: simulate, samples: 100}}\ncontrol: {{reference: \
                 {control}}}\ntrain: {{start_from: {start}}}\n"
            );
            SpecSource::from_text(Path::new("t.yaml"), text).parse().unwrap()
        };
        let fields =
            |s: &ExperimentSpec| -> Vec<String> { check_inputs(s, &dir).into_iter().map(|p| p.field).collect() };
        assert!(fields(&spec("{kind: file, path: ref.csv}", "null")).is_empty());
        let missing = check_inputs(&spec("{kind: file, path: nope.csv}", "{checkpoint: ckpt}"), &dir);
        assert_eq!(
            missing.iter().map(|p| p.field.as_str()).collect::<Vec<_>>(),
            ["control.reference.path", "train.start_from.checkpoint"]
        );
        assert!(missing[0].message.contains("nope.csv") && missing[0].message.contains("No such file"), "{missing:?}");
        assert!(missing[1].message.ends_with("holds no .safetensors checkpoint"), "{missing:?}");
        // A directory where a file belongs is refused, not read.
        let as_dir = check_inputs(&spec("{kind: file, path: ckpt}", "{checkpoint: ref.csv}"), &dir);
        assert_eq!(as_dir.len(), 1, "{as_dir:?}");
        assert!(as_dir[0].message.ends_with("is not a regular file"), "{as_dir:?}");
        std::fs::write(dir.join("ckpt/m.safetensors"), b"x").unwrap();
        assert!(fields(&spec("{kind: file, path: ref.csv}", "{checkpoint: ckpt}")).is_empty());
    }
}
