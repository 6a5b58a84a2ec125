//! The command line itself: usage errors and `--help`, `--version`, `doctor`, `MOLDY_ISA`, the binary's RUNPATH,
//! `bench`, `schema`, `init`, a database from a newer moldy, and what `--results` and `--db` do on each
//! subcommand.

use std::path::Path;
use std::process::Command;

use crate::common::*;

#[test]
fn bad_cli_usage_exits_2_and_help_shows_examples() {
    assert_eq!(moldy(&["frobnicate"]).code, 2);
    assert_eq!(moldy(&["run", "experiments/quickstart.yaml", "--device", "tpu"]).code, 2);
    let bench = moldy(&["bench", "trian"]);
    assert_eq!(bench.code, 2);
    assert!(
        bench.stderr.contains("`trian`") && bench.stderr.contains("data, train, nempc, deep, study"),
        "{}",
        bench.stderr
    );
    let help = moldy(&["run", "--help"]);
    assert_eq!(help.code, 0);
    assert!(help.stdout.contains("Examples:") && help.stdout.contains("--set"), "{}", help.stdout);
    let version = moldy(&["--version"]);
    assert_eq!(version.stdout.trim(), format!("moldy {}", env!("CARGO_PKG_VERSION")));
}

/// The bench's plumbing, not its speed: every row of `bench study --quick` is there with finite ratios.
#[test]
fn bench_study_prints_its_rows_with_finite_ratios() {
    let run = moldy(&["bench", "study", "--quick"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    for row in ["study: train 4 tanh seeds", "study: nempc 12 → 128 → 8", "study: nempc 12 → 128 → 128 → 8"] {
        let line =
            run.stdout.lines().find(|l| l.starts_with(row)).unwrap_or_else(|| panic!("no `{row}`:\n{}", run.stdout));
        let ratio: f64 = line
            .split("; ")
            .nth(1)
            .and_then(|r| r.split('×').next())
            .and_then(|r| r.parse().ok())
            .unwrap_or_else(|| panic!("no ratio in `{line}`"));
        assert!(ratio.is_finite() && ratio > 0.0, "{line}");
    }
    assert_eq!(run.stdout.lines().filter(|l| l.starts_with("  baseline:")).count(), 5, "{}", run.stdout);
}

#[test]
fn figures_of_a_missing_database_are_refused() {
    // Figures of an experiment that was never run: bad input, nothing drawn.
    let dir = Scratch::new();
    let run = moldy_in(&dir.0, &["figures", "--results", "out", "--experiment", "nope"]);
    assert_eq!(run.code, 2, "{}", run.stderr);
}

#[test]
fn doctor_runs_without_ld_library_path_and_reports_libtorch() {
    let run = moldy(&["doctor"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains("libtorch       2.11.0"), "{}", run.stdout);
    assert!(run.stdout.contains("cuda linked    yes") || !run.stdout.contains("cu1"), "{}", run.stdout);
    assert!(run.stdout.contains("sqlite         3."), "{}", run.stdout);
}

#[test]
fn moldy_isa_caps_the_kernels_and_an_unknown_level_is_bad_input() {
    let capped = |level: &str| {
        let out =
            moldy_command(Path::new(env!("CARGO_MANIFEST_DIR")), &["doctor"]).env("MOLDY_ISA", level).output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, stdout, stderr) = capped("avx2");
    assert_eq!(code, Some(0), "{stderr}");
    let line = stdout.lines().find(|l| l.starts_with("kernels use")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(!line.split('(').next().unwrap().contains("avx512"), "AVX-512 in use under MOLDY_ISA=avx2: {line}");
    assert!(line.contains("capped by MOLDY_ISA=avx2"), "{line}");
    if moldy::kernels::isa::Cpu::detect().avx2_fma {
        assert!(line.starts_with("kernels use    avx2 path; "), "{line}");
    }
    let (code, stdout, stderr) = capped("portable");
    assert_eq!(code, Some(0), "{stderr}");
    assert!(stdout.contains("kernels use    portable path; none (CPU has: "), "{stdout}");
    let (code, stdout, stderr) = capped("avx3");
    assert_eq!(code, Some(2), "{stdout}{stderr}");
    assert!(stderr.contains("MOLDY_ISA=\"avx3\" names no instruction-set level"), "{stderr}");
    assert!(stdout.is_empty(), "{stdout}");
}

#[test]
fn binary_carries_libtorch_and_mujoco_runpath() {
    let out = Command::new("readelf").args(["-d", env!("CARGO_BIN_EXE_moldy")]).output();
    let Ok(out) = out else {
        eprintln!("readelf not installed; skipping the RUNPATH check");
        return;
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let runpath = text.lines().find(|l| l.contains("(RUNPATH)")).unwrap_or_else(|| panic!("no RUNPATH:\n{text}"));
    let dirs: Vec<&str> = runpath.split('[').nth(1).unwrap().trim_end_matches(']').split(':').collect();
    // The library each is looked up by: libtorch's own name, and MuJoCo's SONAME.
    for lib in ["libtorch_cpu.so", "libmujoco.so.3.17.0"] {
        assert!(dirs.iter().any(|d| Path::new(d).join(lib).exists()), "no RUNPATH directory {dirs:?} holds {lib}");
    }
}

/// `--results` and `--db` on each subcommand that takes them do what `--help` says; the others refuse them.
#[test]
fn results_and_db_flags_do_what_help_says_on_every_subcommand() {
    let dir = Scratch::new();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let small = "study.levels=[mse] study.sources=[uniform] train.seeds=1 train.epochs=2 data.samples=600 \
                 control.duration=0.4 figures=[]";
    let with = |head: &[&str]| -> Vec<String> {
        let sets = small.split_whitespace().flat_map(|s| ["--set", s]);
        head.iter().copied().chain(sets).map(str::to_string).collect()
    };
    let run = |args: Vec<String>| moldy_in(&dir.0, &args.iter().map(String::as_str).collect::<Vec<_>>());
    // run: the database goes to --db, everything else under --results.
    let r = run(with(&["run", spec, "--device", "cpu", "--results", "out", "--db", "elsewhere/my.sqlite"]));
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert!(dir.0.join("elsewhere/my.sqlite").is_file());
    assert!(!dir.0.join("out/moldy.sqlite").exists(), "--db was ignored");
    assert!(dir.0.join("out/models").is_dir() && dir.0.join("out/datasets").is_dir());
    // The run records the commit this binary was built from, as git itself names it.
    let head = Command::new("git").args(["rev-parse", "HEAD"]).current_dir(env!("CARGO_MANIFEST_DIR")).output();
    match head.ok().filter(|o| o.status.success()) {
        Some(o) => {
            let commit = String::from_utf8_lossy(&o.stdout).trim().to_string();
            let conn = rusqlite::Connection::open(dir.0.join("elsewhere/my.sqlite")).unwrap();
            let recorded: String = conn.query_row("SELECT git_revision FROM runs", [], |r| r.get(0)).unwrap();
            assert!(recorded == commit || recorded == format!("{commit}-dirty"), "{recorded} vs HEAD {commit}");
        }
        None => {
            moldy::kernels::isa::testing::skipped("commands::git revision check", "the sources are not a git checkout")
        }
    }
    // query, status and figures read the database --db names; without it they look in --results.
    let q = moldy_in(&dir.0, &["query", "runs", "--results", "out", "--db", "elsewhere/my.sqlite", "--format", "csv"]);
    assert_eq!(q.code, 0, "{}", q.stderr);
    assert!(q.stdout.contains("quickstart"), "{}", q.stdout);
    let db = ["--db", "elsewhere/my.sqlite"];
    let q = moldy_in(&dir.0, &[&["query", "models", "--format", "json"][..], &db].concat());
    assert_eq!(q.code, 0, "{}", q.stderr);
    let models: serde_json::Value = serde_json::from_str(&q.stdout).expect("--format json prints JSON");
    assert_eq!(models.as_array().map(Vec::len), Some(1), "{}", q.stdout);
    let q = moldy_in(&dir.0, &[&["query", "runs", "--experiment", "nope"][..], &db].concat());
    assert_eq!(q.code, 2, "{}", q.stderr);
    assert!(q.stderr.contains("no such experiment (recorded: quickstart)"), "{}", q.stderr);
    let q = moldy_in(&dir.0, &["query", "runs", "--results", "out"]);
    assert_eq!(q.code, 2, "{}", q.stderr);
    assert!(q.stderr.contains("out/moldy.sqlite: no such file"), "{}", q.stderr);
    let st = moldy_in(&dir.0, &["status", "--db", "elsewhere/my.sqlite"]);
    assert_eq!(st.code, 0, "{}", st.stderr);
    assert!(st.stdout.contains("quickstart"), "{}", st.stdout);
    let f = moldy_in(&dir.0, &["figures", "open_loop", "--db", "elsewhere/my.sqlite", "--results", "out"]);
    assert_eq!(f.code, 0, "{}", f.stderr);
    assert!(dir.0.join("out/figures/quickstart").is_dir(), "figures go under --results");
    // data writes its dataset under --results; data and train write no database, so they refuse --db.
    let d = run(with(&["data", spec, "--results", "data-out"]));
    assert_eq!(d.code, 0, "{}", d.stderr);
    assert!(dir.0.join("data-out/datasets").is_dir());
    for command in ["data", "train"] {
        let before = dir.files();
        let r = run(with(&[command, spec, "--results", "x", "--db", "x.sqlite"]));
        assert_eq!(r.code, 2, "{command}: {}", r.stderr);
        assert!(r.stderr.contains(&format!("`moldy {command}` writes no results database")), "{}", r.stderr);
        assert_eq!(dir.files(), before, "{command} --db wrote files");
    }
    // control takes no results directory, and says so as a usage error.
    let c = moldy_in(&dir.0, &["control", spec, "--model", "m.safetensors", "--results", "out"]);
    assert_eq!(c.code, 2, "{}", c.stderr);
    assert!(c.stderr.contains("unexpected argument '--results'"), "{}", c.stderr);
    // A results path that is a file is bad input, and the file is left alone.
    dir.write("taken", "mine");
    for command in ["run", "data", "train"] {
        let r = run(with(&[command, spec, "--results", "taken"]));
        assert_eq!(r.code, 2, "{command}: {}", r.stderr);
        assert!(r.stderr.contains("use results directory taken: it exists and is not a directory"), "{}", r.stderr);
        assert_eq!(std::fs::read_to_string(dir.0.join("taken")).unwrap(), "mine");
    }
    // A database file that is not SQLite is named once, as bad input.
    dir.write("bad/moldy.sqlite", &"not a database ".repeat(300));
    let q = moldy_in(&dir.0, &["query", "runs", "--results", "bad"]);
    assert_eq!(q.code, 2, "{}", q.stderr);
    assert_eq!(q.stderr.matches("bad/moldy.sqlite").count(), 1, "{}", q.stderr);
    assert!(q.stderr.contains("not an SQLite database"), "{}", q.stderr);
    let before = dir.files();
    let r = run(with(&["run", spec, "--device", "cpu", "--results", "bad"]));
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert_eq!(dir.files(), before, "a run refused for its database wrote files");
    // Two runs sharing a database through --db exclude each other, whatever their results directories.
    let held = std::fs::File::create(dir.0.join("elsewhere/moldy.lock")).unwrap();
    held.try_lock().unwrap();
    let r = run(with(&["run", spec, "--device", "cpu", "--results", "out-2", "--db", "elsewhere/my.sqlite"]));
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("elsewhere/moldy.lock is held by"), "{}", r.stderr);
    drop(held);
}

#[test]
fn schema_command_prints_the_committed_schema() {
    let run = moldy(&["schema"]);
    assert_eq!(run.code, 0);
    let committed =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/schemas/experiment.schema.json")).unwrap();
    assert_eq!(run.stdout, committed);
}

#[test]
fn a_database_from_a_newer_moldy_is_refused_and_left_untouched() {
    let dir = Scratch::new();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let args = ["run", spec, "--device", "cpu", "--results", "out", "--set", "tune.trials=3", "--set", "train.seeds=1"];
    assert_eq!(moldy_in(&dir.0, &args).code, 0);
    let db = dir.0.join("out/moldy.sqlite");
    rusqlite::Connection::open(&db).unwrap().pragma_update(None, "user_version", 99).unwrap();
    let before = std::fs::read(&db).unwrap();
    for run in [moldy_in(&dir.0, &args), moldy_in(&dir.0, &["query", "iae", "--results", "out"])] {
        assert_eq!(run.code, 2, "{}", run.stderr);
        assert!(run.stderr.contains("schema version 99, newer than this moldy's"), "{}", run.stderr);
    }
    assert_eq!(std::fs::read(&db).unwrap(), before);
}

#[test]
fn init_writes_a_template_that_validates_and_never_overwrites() {
    let dir = Scratch::new();
    let run = moldy_in(&dir.0, &["init", "demo"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains("wrote demo.yaml"), "{}", run.stdout);
    let text = std::fs::read_to_string(dir.0.join("demo.yaml")).unwrap();
    assert!(text.contains("name: demo\n") && text.contains("# "), "{text}");
    let valid = moldy_in(&dir.0, &["validate", "demo.yaml"]);
    assert_eq!(valid.code, 0, "{}", valid.stderr);
    assert!(valid.stdout.contains("experiment `demo`"), "{}", valid.stdout);

    let again = moldy_in(&dir.0, &["init", "demo"]);
    assert_eq!(again.code, 2);
    assert!(again.stderr.contains("write demo.yaml: the file exists"), "{}", again.stderr);
    assert_eq!(std::fs::read_to_string(dir.0.join("demo.yaml")).unwrap(), text, "overwritten");

    let other = moldy_in(&dir.0, &["init", "other", "--out", "spec.yaml"]);
    assert_eq!(other.code, 0, "{}", other.stderr);
    assert!(std::fs::read_to_string(dir.0.join("spec.yaml")).unwrap().contains("name: other\n"));
    let bad = moldy_in(&dir.0, &["init", "bad name"]);
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("name: `bad name` must be"), "{}", bad.stderr);
    assert!(!dir.0.join("bad name.yaml").exists());
}

/// The dashboard's bench end to end, not its speed: the paper-size database is written, every page is timed
/// through a real `moldy serve`, and its memory is read from the system.
#[test]
fn bench_serve_times_every_page_over_the_paper_size_database() {
    let run = moldy(&["bench", "serve", "--quick"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let rows: Vec<&str> = run.stdout.lines().filter(|l| l.starts_with("serve: ")).collect();
    assert_eq!(rows.len(), 11, "a first load, nine pages and the memory:\n{}", run.stdout);
    assert!(rows[0].contains("10 configurations, 200 models, 3000 tuning trials with 56480 epochs"), "{}", rows[0]);
    for row in &rows[..10] {
        let median = row.split_whitespace().find_map(|t| t.strip_suffix("ms")).and_then(|t| t.parse::<f64>().ok());
        assert!(median.is_some_and(|m| m > 0.0 && m.is_finite()), "no time in `{row}`");
        assert!(row.contains(" kB; "), "{row}");
    }
    assert!(rows[10].starts_with("serve: peak memory") && rows[10].contains("MB peak RSS"), "{}", rows[10]);
    assert!(
        rows[10].contains("(moldy-dashboard)"),
        "`moldy serve` did not become the dashboard's binary: {}",
        rows[10]
    );
}
