//! Embeds libtorch's and MuJoCo's library directories as RUNPATH so `moldy` and the test binaries run without
//! LD_LIBRARY_PATH, and keeps libtorch_cuda linked into `moldy`, the tests and the examples even though no symbol of
//! ours references it (as-needed linking would drop it, and with it every CUDA kernel). Records the git revision the
//! build came from (with `-dirty` when tracked files differ from it), which every run stores in
//! `runs.git_revision`.

use std::path::PathBuf;

fn main() {
    git_revision();
    mujoco_runpath();
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    let Some(dir) = std::env::var_os("DEP_TCH_LIBTORCH_LIB") else {
        println!("cargo:warning=torch-sys did not report its library directory; binaries will need LD_LIBRARY_PATH");
        return;
    };
    let dir = PathBuf::from(dir);
    let dir = dir.canonicalize().unwrap_or(dir);
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
    println!("cargo:rustc-env=MOLDY_LIBTORCH_LIB={}", dir.display());
    println!("cargo:rustc-env=MOLDY_LIBTORCH_VERSION={}", libtorch_version(&dir));
    if dir.join("libtorch_cuda.so").exists() {
        // Every target but moldy-dashboard, which links no libtorch (and should load none): the integration tests
        // and examples may run the CUDA paths. The library's own unit tests get no per-target flag from cargo;
        // they run on the CPU.
        let flag = "-Wl,--push-state,--no-as-needed,-ltorch_cuda,--pop-state";
        for target in ["bin=moldy", "tests", "examples"] {
            println!("cargo:rustc-link-arg-{target}={flag}");
        }
    }
}

/// Embeds the directory of the MuJoCo library that mujoco-rs links (`MUJOCO_DYNAMIC_LINK_DIR`, where `make setup`
/// points a `libmujoco.so` at the wheel's `libmujoco.so.3.17.0`) as RUNPATH: the loader looks the library up by
/// its SONAME, which the wheel's own directory holds.
fn mujoco_runpath() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") else {
        println!("cargo:warning=MUJOCO_DYNAMIC_LINK_DIR is not set; binaries will need LD_LIBRARY_PATH for MuJoCo");
        return;
    };
    let lib = PathBuf::from(dir).join("libmujoco.so");
    let Some(real) = lib.canonicalize().ok().and_then(|p| p.parent().map(PathBuf::from)) else {
        println!("cargo:warning={} is missing; run `make setup`", lib.display());
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", real.display());
}

/// The version libtorch was built as: `version.py` in a PyTorch wheel, `build-version` in a libtorch zip.
fn libtorch_version(lib_dir: &std::path::Path) -> String {
    let root = lib_dir.parent().unwrap_or(lib_dir);
    if let Ok(text) = std::fs::read_to_string(root.join("version.py")) {
        for line in text.lines() {
            if let Some(v) = line.strip_prefix("__version__ = ") {
                return v.trim().trim_matches(|c| c == '\'' || c == '"').to_string();
            }
        }
    }
    std::fs::read_to_string(root.join("build-version")).map_or_else(|_| "unknown".to_string(), |v| v.trim().to_string())
}

/// Sets MOLDY_GIT_REVISION to the checkout's commit, `-dirty` appended when the sources it is built from differ
/// from it; nothing outside a git checkout (a source tarball), where the column stays empty.
fn git_revision() {
    // What the revision is built from, watched so that editing it reruns this script.
    const SOURCES: [&str; 5] = ["src", "crates", "Cargo.toml", "Cargo.lock", "build.rs"];
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            // Reading the status must not rewrite the index: that would look like a change and rebuild again.
            .env("GIT_OPTIONAL_LOCKS", "0")
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    for path in SOURCES {
        println!("cargo:rerun-if-changed={path}");
    }
    let Some(commit) = git(&["rev-parse", "HEAD"]).filter(|c| !c.is_empty()) else { return };
    // A new commit moves HEAD or its branch (a loose ref, or packed-refs after a gc); staging changes the index.
    // Only paths that exist are named: cargo reruns a script on every build for a missing one.
    let branch = git(&["symbolic-ref", "-q", "HEAD"]);
    for name in ["HEAD", "index", "packed-refs"].into_iter().map(str::to_string).chain(branch) {
        if let Some(path) = git(&["rev-parse", "--git-path", &name]) {
            if std::path::Path::new(&path).exists() {
                println!("cargo:rerun-if-changed={path}");
            }
        }
    }
    let mut status = vec!["status", "--porcelain", "--untracked-files=no", "--"];
    status.extend(SOURCES);
    let dirty = git(&status).is_some_and(|s| !s.is_empty());
    println!("cargo:rustc-env=MOLDY_GIT_REVISION={commit}{}", if dirty { "-dirty" } else { "" });
}
