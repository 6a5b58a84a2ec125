//! What every integration-test binary shares: a scratch directory per test, and the real `moldy` executable run
//! in it (spec text in, exit code and output out).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A scratch directory for one test, removed when dropped.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new() -> Self {
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir =
            std::env::temp_dir().join(format!("moldy-cli-{}-{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst)));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.0.join(name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, text).unwrap();
        p
    }

    /// Every file under the scratch directory, to check that a rejected input wrote nothing.
    pub fn files(&self) -> Vec<PathBuf> {
        Self::files_under(&self.0)
    }

    pub fn files_under(dir: &Path) -> Vec<PathBuf> {
        fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
            for e in std::fs::read_dir(dir).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    walk(&p, out)
                } else {
                    out.push(p)
                }
            }
        }
        let mut v = Vec::new();
        if dir.exists() {
            walk(dir, &mut v);
        }
        v.sort();
        v
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub struct Run {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

pub fn moldy_in(dir: &Path, args: &[&str]) -> Run {
    let out: Output = Command::new(env!("CARGO_BIN_EXE_moldy"))
        .args(args)
        .current_dir(dir)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("moldy runs");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

pub fn moldy(args: &[&str]) -> Run {
    moldy_in(Path::new(env!("CARGO_MANIFEST_DIR")), args)
}

/// A valid grub spec with one more top-level section.
pub fn grub(section: &str) -> String {
    format!("name: x\nplant: {{kind: grub}}\ndata: {{source: simulate, samples: 100}}\n{section}\n")
}

/// A declared robot with `states` and `inputs` (YAML lists) read from a CSV, and `extra` lines under `data`.
pub fn robot(states: &str, inputs: &str, extra: &str) -> String {
    format!(
        "name: x\nplant: {{kind: robot, name: r, states: {states}, inputs: {inputs}}}\ndata:\n  source: recordings\n  files: [a.csv]\n  period: 0.1\n{extra}"
    )
}

pub const GOOD: &str = "name: demo\nplant:\n  kind: pendulum\ndata:\n  source: simulate\n  samples: 100\n";

/// Validates `spec` with extra args; returns the run after checking it was refused with exit 2 and wrote nothing.
pub fn refused(spec: &str, extra: &[&str]) -> Run {
    let dir = Scratch::new();
    dir.write("spec.yaml", spec);
    let before = dir.snapshot();
    let mut args = vec!["validate", "spec.yaml"];
    args.extend_from_slice(extra);
    let run = moldy_in(&dir.0, &args);
    assert_eq!(run.code, 2, "expected exit 2 for {spec:?}; stderr:\n{}", run.stderr);
    assert!(dir.snapshot() == before, "a rejected spec must leave the directory byte for byte as it was");
    run
}

impl Scratch {
    /// Every file under the scratch directory with its bytes: a refused input must leave them byte for byte.
    pub fn snapshot(&self) -> Vec<(PathBuf, Vec<u8>)> {
        self.files()
            .into_iter()
            .map(|p| {
                let bytes = std::fs::read(&p).unwrap();
                (p, bytes)
            })
            .collect()
    }
}
