//! Checks of the crate's shape, read from the sources the way `grep` would, so that a slip fails `cargo test`:
//! every import points down the documented layers (`LAYERS`, drawn in `docs/architecture.md`), no two modules of
//! any folder import each other (directly or around a loop), and one concept has one type (no two public types
//! share a name).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Module name → the sibling modules its code (tests left out) names.
type Graph = BTreeMap<String, BTreeSet<String>>;

/// The crate's layers, from the bottom: a module's code may name only modules of lower layers, so peers of one
/// layer import none of each other. `docs/architecture.md` draws the same list; change both together. The results
/// crate (`moldy_results`, re-exported as `store`, `stats`, `figures` and `serve`) lies below all of them.
const LAYERS: &[&[&str]] = &[
    &["util"],
    &["plant", "tune"],
    &["spec"],
    &["data"],
    &["model"],
    &["control", "cluster"],
    &["error"],
    &["pipeline"],
    &["live"],
    &["cli", "bench"],
];

/// The results crate's layers (`crates/results/src`), from the bottom, checked alike.
const RESULTS_LAYERS: &[&[&str]] = &[&["util"], &["stats"], &["store"], &["figures"], &["cli", "serve"]];

/// Modules compiled for tests only, which no layer holds.
const TEST_ONLY: &[&str] = &["layering", "test_dir"];

/// The layer of module `m` among `layers`, counted from the bottom.
fn layer(m: &str, layers: &[&[&str]]) -> Option<usize> {
    layers.iter().position(|l| l.contains(&m))
}

/// The edges of `graph` that do not point down `layers` (`from`, `to`), or the first module with no layer.
fn upward_edges(graph: &Graph, layers: &[&[&str]]) -> Result<Vec<(String, String)>, String> {
    let mut up = Vec::new();
    for (from, tos) in graph {
        let a = layer(from, layers).ok_or_else(|| from.clone())?;
        // A test-only file (`tests.rs`, a test kit) may name a test-only module such as `test_dir`.
        for to in tos.iter().filter(|to| !TEST_ONLY.contains(&to.as_str())) {
            let b = layer(to, layers).ok_or_else(|| to.clone())?;
            if b >= a {
                up.push((from.clone(), to.clone()));
            }
        }
    }
    Ok(up)
}

/// The code of a file without its comments and its test modules (`#[cfg(test)] mod … { … }` or `mod …;`).
fn code(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let text: String = text.lines().map(|l| l.split("//").next().unwrap_or_default()).collect::<Vec<_>>().join("\n");
    let mut out = String::new();
    let mut rest = text.as_str();
    while let Some(at) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..at]);
        let after = &rest[at + "#[cfg(test)]".len()..];
        if !after.trim_start().starts_with("mod ") {
            // A test-only item other than a module (a field, a function) is kept: an edge too many, never one missed.
            out.push_str("#[cfg(test)]");
            rest = after;
            continue;
        }
        // Skip the module: to its `;`, or to the brace that closes its body.
        let (mut depth, mut end) = (0usize, after.len());
        for (k, c) in after.char_indices() {
            match c {
                ';' if depth == 0 => {
                    end = k + 1;
                    break;
                }
                '{' => depth += 1,
                '}' => {
                    depth = depth.saturating_sub(1);
                    if depth == 0 {
                        end = k + 1;
                        break;
                    }
                }
                _ => {}
            }
        }
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

/// Every path `prefix::a::b…` in `text`, as its segments after the prefix.
fn paths_after<'a>(text: &'a str, prefix: &'a str) -> impl Iterator<Item = Vec<String>> + 'a {
    text.match_indices(prefix).filter_map(move |(i, _)| {
        // A longer path that merely ends in the prefix (`a::crate::`) is not one.
        if text[..i].ends_with(|c: char| c.is_ascii_alphanumeric() || c == '_' || c == ':') {
            return None;
        }
        let rest = &text[i + prefix.len()..];
        let path: String = rest.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == ':').collect();
        let segments: Vec<String> = path.split("::").filter(|s| !s.is_empty()).map(str::to_string).collect();
        (!segments.is_empty()).then_some(segments)
    })
}

/// The files of `dir` (recursively) by module path relative to `dir`, e.g. `store/lookup`. The top `bin` folder is
/// left out: each of its files is a crate of its own.
fn files(dir: &Path, prefix: &str, out: &mut Vec<(String, PathBuf)>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir).into_iter().flatten().flatten().map(|e| e.path()).collect();
    entries.sort();
    for path in entries {
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_string();
        if path.is_dir() && prefix.is_empty() && stem == "bin" {
            continue;
        }
        if path.is_dir() {
            files(&path, &format!("{prefix}{stem}/"), out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push((format!("{prefix}{stem}"), path));
        }
    }
}

/// A cycle of `graph`, if it has one.
fn cycle(graph: &Graph) -> Option<Vec<String>> {
    fn visit(n: &str, g: &Graph, state: &mut BTreeMap<String, u8>, path: &mut Vec<String>) -> Option<Vec<String>> {
        match state.get(n) {
            Some(1) => return Some(path[path.iter().position(|p| p == n)?..].to_vec()),
            Some(2) => return None,
            _ => {}
        }
        state.insert(n.to_string(), 1);
        path.push(n.to_string());
        for m in g.get(n).into_iter().flatten() {
            if let Some(c) = visit(m, g, state, path) {
                return Some(c);
            }
        }
        path.pop();
        state.insert(n.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    graph.keys().find_map(|n| visit(n, graph, &mut state, &mut Vec::new()))
}

/// For the crate and each of its folders, the graph of that folder's direct children (files and subfolders):
/// an edge where a child's code names another child, by `crate::…`, `super::…` or `self::…` paths.
fn graphs(src: &Path) -> Vec<(String, Graph)> {
    let mut all = Vec::new();
    files(src, "", &mut all);
    // Module paths: `store/mod` is `store`, `lib` and `main` are the crate root.
    let module = |file: &str| -> Vec<String> {
        let mut m: Vec<String> = file.split('/').map(str::to_string).collect();
        if matches!(m.last().map(String::as_str), Some("mod" | "lib" | "main")) {
            m.pop();
        }
        m
    };
    let mut edges: Vec<(Vec<String>, Vec<String>)> = Vec::new();
    for (file, path) in &all {
        let text = code(path);
        let me = module(file);
        // `super` of a file `a/b.rs` is `a`; of `a/mod.rs` (module `a`) it is the crate.
        let parent: Vec<String> = me[..me.len().saturating_sub(1)].to_vec();
        for p in paths_after(&text, "crate::") {
            edges.push((me.clone(), p));
        }
        for p in paths_after(&text, "super::") {
            let mut base = parent.clone();
            let mut rest = p.as_slice();
            while rest.first().is_some_and(|s| s == "super") {
                base.pop();
                rest = &rest[1..];
            }
            base.extend_from_slice(rest);
            edges.push((me.clone(), base));
        }
        for p in paths_after(&text, "self::") {
            edges.push((me.clone(), me.iter().cloned().chain(p).collect()));
        }
    }
    let modules: BTreeSet<Vec<String>> = all.iter().map(|(f, _)| module(f)).collect();
    let folders: BTreeSet<Vec<String>> =
        modules.iter().flat_map(|m| (0..m.len()).map(move |k| m[..k].to_vec())).collect();
    let mut out = Vec::new();
    for folder in folders {
        let child =
            |m: &[String]| (m.len() > folder.len() && m[..folder.len()] == folder[..]).then(|| m[folder.len()].clone());
        let mut graph = Graph::new();
        for (from, to) in &edges {
            let (Some(a), Some(b)) = (child(from), child(to)) else { continue };
            // `crate::Error` is the root's `error` module; only names of real modules count.
            let b = if folder.is_empty() && b == "Error" { "error".to_string() } else { b };
            let mut target = folder.clone();
            target.push(b.clone());
            if a != b && modules.iter().any(|m| m.starts_with(&target)) {
                graph.entry(a).or_default().insert(b);
            }
        }
        out.push((if folder.is_empty() { "the crate".to_string() } else { folder.join("::") }, graph));
    }
    out
}

/// The public (`pub`, `pub(crate)`, `pub(super)`) structs, enums and traits of every file, with the files.
fn public_types(src: &Path) -> BTreeMap<String, Vec<String>> {
    let mut all = Vec::new();
    files(src, "", &mut all);
    let mut types: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (file, path) in &all {
        for line in code(path).lines() {
            let Some(rest) = line.trim_start().strip_prefix("pub") else { continue };
            let rest = rest.strip_prefix("(crate)").or_else(|| rest.strip_prefix("(super)")).unwrap_or(rest);
            let mut words = rest.split_whitespace();
            if let (Some("struct" | "enum" | "trait"), Some(name)) = (words.next(), words.next()) {
                let name: String = name.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
                types.entry(name).or_default().push(file.clone());
            }
        }
    }
    types
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sources of this crate and of the results crate below it.
    fn sources() -> [PathBuf; 2] {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        [root.join("src"), root.join("crates/results/src")]
    }

    #[test]
    fn no_two_public_types_share_a_name() {
        // Across both crates: this one re-exports the results crate's modules, so a type of the same name in each
        // would be two concepts under one name.
        let mut types: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for src in sources() {
            for (name, files) in public_types(&src) {
                types.entry(name).or_default().extend(files);
            }
        }
        assert!(types.contains_key("Study") && types.contains_key("Plan"), "types were not found");
        assert!(types.contains_key("Store") && types.contains_key("Dashboard"), "the results crate's were not found");
        let twins: Vec<_> = types.iter().filter(|(_, files)| files.len() > 1).collect();
        assert!(twins.is_empty(), "one concept, one type: {twins:?}");
    }

    #[test]
    fn no_module_imports_one_that_imports_it_back() {
        for src in sources() {
            let graphs = graphs(&src);
            assert!(graphs[0].1.len() > 3, "the crate's modules were not found under {}", src.display());
            for (scope, graph) in &graphs {
                assert_eq!(cycle(graph), None, "an import cycle among the modules of {scope} ({})", src.display());
            }
        }
        let graphs = graphs(&sources()[0]);
        assert!(graphs.iter().any(|(scope, g)| scope == "pipeline" && g.len() > 5), "{graphs:?}");
    }

    /// Checks that every import of the crate at `src` points down `layers`, and that `layers` names its modules.
    fn check_layers(src: &Path, layers: &[&[&str]]) -> Graph {
        let mut modules = Vec::new();
        files(src, "", &mut modules);
        let top: BTreeSet<String> =
            modules.iter().filter_map(|(m, _)| m.split('/').next().map(str::to_string)).collect();
        for m in top.iter().filter(|m| !matches!(m.as_str(), "lib" | "main" | "mod")) {
            assert!(
                layer(m, layers).is_some() || TEST_ONLY.contains(&m.as_str()),
                "module `{m}` of {} is in no layer",
                src.display()
            );
        }
        for name in layers.iter().flat_map(|l| l.iter()) {
            assert!(top.contains(*name), "the layers name `{name}`, which is no module of {}", src.display());
        }
        let graphs = graphs(src);
        let (scope, crate_graph) = &graphs[0];
        assert_eq!(scope, "the crate");
        assert_eq!(upward_edges(crate_graph, layers), Ok(Vec::new()), "imports against the layers (from, to)");
        crate_graph.clone()
    }

    #[test]
    fn every_import_points_down_the_layers() {
        let [moldy, results] = sources();
        let graph = check_layers(&moldy, LAYERS);
        assert!(graph.get("pipeline").is_some_and(|to| to.contains("model")), "{graph:?}");
        let graph = check_layers(&results, RESULTS_LAYERS);
        assert!(graph.get("figures").is_some_and(|to| to.contains("store")), "{graph:?}");
    }

    #[test]
    fn the_layer_check_finds_an_upward_edge() {
        let mut g = Graph::new();
        g.entry("pipeline".into()).or_default().insert("model".into());
        g.entry("spec".into()).or_default().insert("plant".into());
        assert_eq!(upward_edges(&g, LAYERS), Ok(Vec::new()));
        g.entry("spec".into()).or_default().insert("data".into());
        g.entry("tune".into()).or_default().insert("plant".into());
        let up = [("spec".to_string(), "data".to_string()), ("tune".to_string(), "plant".to_string())];
        assert_eq!(upward_edges(&g, LAYERS), Ok(up.to_vec()), "an edge up, and one between peers of a layer");
        g.entry("nowhere".into()).or_default().insert("util".into());
        assert_eq!(upward_edges(&g, LAYERS), Err("nowhere".to_string()));
    }

    #[test]
    fn only_test_modules_and_comments_are_left_out() {
        let dir = crate::test_dir::TempDir::new("layering");
        let file = dir.0.join("a.rs");
        let text = "use crate::b; // crate::c\n#[cfg(test)]\nmod t;\n\
                    #[cfg(test)]\nmod tests { fn f() { if x { crate::d } } }\n\
                    struct S { #[cfg(test)] f: crate::e }\nuse crate::g;\n";
        std::fs::write(&file, text).unwrap();
        let names: Vec<Vec<String>> = paths_after(&code(&file), "crate::").collect();
        assert_eq!(names, [vec!["b".to_string()], vec!["e".to_string()], vec!["g".to_string()]]);
    }

    #[test]
    fn the_check_finds_a_cycle_where_there_is_one() {
        let mut g = Graph::new();
        g.entry("a".into()).or_default().insert("b".into());
        g.entry("b".into()).or_default().insert("c".into());
        assert_eq!(cycle(&g), None);
        g.entry("c".into()).or_default().insert("a".into());
        assert_eq!(cycle(&g), Some(vec!["a".to_string(), "b".to_string(), "c".to_string()]));
    }
}
