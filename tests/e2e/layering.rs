//! The layering rules of ARCHITECTURE.md, checked from the sources: which
//! crate may depend on which, no module import circles inside a crate, no
//! public `Result<_, String>`, and no oversized function.
//!
//! Each rule reads the files as text (manifests with `toml`, `use` lines
//! and function bodies by brace matching), so it runs in milliseconds and
//! needs no build of the crates it checks.

use e2e::{rust_files, workspace_root};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Checks a rule's offenders against the ones still known to break it:
/// a new offender fails, and so does a known one that no longer offends
/// (take it off the list, so the list only shrinks).
fn ratchet(rule: &str, found: Vec<String>, known: &[&str]) {
    let known: BTreeSet<&str> = known.iter().copied().collect();
    let found_set: BTreeSet<&str> = found.iter().map(String::as_str).collect();
    let new: Vec<&str> = found_set.difference(&known).copied().collect();
    let fixed: Vec<&str> = known.difference(&found_set).copied().collect();
    assert!(
        new.is_empty() && fixed.is_empty(),
        "{rule}:\nnew offenders (fix them):\n  {}\nknown offenders no longer found (remove them from the list):\n  {}",
        new.join("\n  "),
        fixed.join("\n  ")
    );
}

/// A workspace member: its package name, directory and path dependencies.
struct Member {
    name: String,
    dir: PathBuf,
    /// Normal dependencies: (package, optional).
    deps: Vec<(String, bool)>,
    dev_deps: Vec<String>,
    /// `[features]`: each feature and what it enables.
    features: BTreeMap<String, Vec<String>>,
    /// The whole manifest, for rules about other dependencies.
    manifest: toml::Table,
}

impl Member {
    /// The features that switch on the optional dependency `dep` by
    /// name (`dep:NAME`, or `NAME` itself, the older spelling).
    fn features_enabling(&self, dep: &str) -> Vec<&str> {
        let explicit = format!("dep:{dep}");
        self.features
            .iter()
            .filter(|(_, enables)| enables.iter().any(|e| *e == explicit || e == dep))
            .map(|(f, _)| f.as_str())
            .collect()
    }
}

fn members() -> Vec<Member> {
    let root = workspace_root();
    let ws: toml::Table =
        toml::from_str(&std::fs::read_to_string(root.join("Cargo.toml")).unwrap())
            .expect("workspace Cargo.toml parses");
    let list = ws["workspace"]["members"].as_array().expect("members");
    let mut out = Vec::new();
    for m in list {
        let dir = root.join(m.as_str().expect("member path"));
        let text = std::fs::read_to_string(dir.join("Cargo.toml")).expect("member manifest");
        let man: toml::Table = toml::from_str(&text).expect("member manifest parses");
        let name = man["package"]["name"]
            .as_str()
            .expect("package name")
            .to_string();
        // Workspace packages only: they are the ones with `path`.
        let path_deps = |key: &str| -> Vec<(String, bool)> {
            man.get(key)
                .and_then(|d| d.as_table())
                .map(|t| {
                    t.iter()
                        .filter_map(|(k, v)| {
                            let v = v.as_table()?;
                            v.get("path")?;
                            let optional =
                                v.get("optional").and_then(|o| o.as_bool()) == Some(true);
                            Some((k.clone(), optional))
                        })
                        .collect()
                })
                .unwrap_or_default()
        };
        let features = man
            .get("features")
            .and_then(|f| f.as_table())
            .map(|t| {
                t.iter()
                    .map(|(k, v)| {
                        let enables = v
                            .as_array()
                            .into_iter()
                            .flatten()
                            .filter_map(|e| e.as_str().map(String::from))
                            .collect();
                        (k.clone(), enables)
                    })
                    .collect()
            })
            .unwrap_or_default();
        out.push(Member {
            name,
            dir,
            deps: path_deps("dependencies"),
            dev_deps: path_deps("dev-dependencies")
                .into_iter()
                .map(|(n, _)| n)
                .collect(),
            features,
            manifest: man,
        });
    }
    out
}

/// Every crate the normal (non-dev) dependencies of `start` reach, optional
/// ones included.
fn reach(members: &[Member], start: &str) -> BTreeSet<String> {
    let by_name: BTreeMap<&str, &Member> = members.iter().map(|m| (m.name.as_str(), m)).collect();
    let mut seen = BTreeSet::new();
    let mut stack = vec![start.to_string()];
    while let Some(n) = stack.pop() {
        if let Some(m) = by_name.get(n.as_str()) {
            for (d, _) in &m.deps {
                if seen.insert(d.clone()) {
                    stack.push(d.clone());
                }
            }
        }
    }
    seen
}

fn is_simulator(m: &Member) -> bool {
    m.dir
        .parent()
        .and_then(|p| p.file_name())
        .is_some_and(|n| n == "hardware-sims")
}

/// Library crates (under `crates/`) reach a simulator crate only through an
/// optional dependency that a named feature switches on (`dep:NAME`), so
/// the product's own build can leave it out.
#[test]
fn product_crates_reach_simulators_only_through_features() {
    let ms = members();
    let sims: BTreeSet<&str> = ms
        .iter()
        .filter(|m| is_simulator(m))
        .map(|m| m.name.as_str())
        .collect();
    assert!(
        sims.contains("vlab"),
        "the virtual lab is a workspace member: {sims:?}"
    );
    let mut offenders = Vec::new();
    for m in ms.iter().filter(|m| {
        m.dir
            .parent()
            .and_then(|p| p.file_name())
            .is_some_and(|n| n == "crates")
    }) {
        for (d, optional) in &m.deps {
            if !sims.contains(d.as_str()) {
                continue;
            }
            if !optional {
                offenders.push(format!("{} -> {d}", m.name));
            } else if m.features_enabling(d).is_empty() {
                offenders.push(format!(
                    "{} -> {d} (optional, but no feature names dep:{d})",
                    m.name
                ));
            }
        }
    }
    ratchet(
        "product crates with a required simulator dependency (make it optional behind a feature)",
        offenders,
        KNOWN_SIMULATOR_DEPENDENCIES,
    );
}

#[test]
fn an_optional_dependency_counts_only_behind_a_named_feature() {
    let m = Member {
        name: "x".into(),
        dir: PathBuf::new(),
        deps: vec![("vlab".into(), true), ("ptpip-sim".into(), true)],
        dev_deps: Vec::new(),
        features: [
            ("sim".to_string(), vec!["dep:vlab".to_string()]),
            ("old".to_string(), vec!["vlab".to_string()]),
            ("other".to_string(), vec!["rig/sim".to_string()]),
        ]
        .into_iter()
        .collect(),
        manifest: toml::Table::new(),
    };
    assert_eq!(m.features_enabling("vlab"), ["old", "sim"]);
    assert!(m.features_enabling("ptpip-sim").is_empty());
}

/// The dependencies of a crate's commands (argument parsing, error
/// reports, log set-up) stay out of its library: each is optional, behind
/// a feature its binaries require (`cli`, on by default); and a library
/// that depends on a workspace crate with such a feature leaves it off
/// (`default-features = false`), so the library's users never link them.
#[test]
fn command_line_dependencies_stay_out_of_libraries() {
    const CLI: [&str; 3] = ["clap", "anyhow", "tracing-subscriber"];
    let ms = members();
    let default_cli: BTreeSet<&str> = ms
        .iter()
        .filter(|m| {
            m.features
                .get("default")
                .is_some_and(|d| d.iter().any(|f| f == "cli"))
        })
        .map(|m| m.name.as_str())
        .collect();
    assert!(default_cli.contains("hdr"), "{default_cli:?}");
    let mut offenders = Vec::new();
    for m in ms.iter().filter(|m| m.dir.join("src/lib.rs").exists()) {
        let Some(deps) = m.manifest.get("dependencies").and_then(|d| d.as_table()) else {
            continue;
        };
        for (dep, spec) in deps {
            let table = spec.as_table();
            let flag = |key: &str| table.and_then(|t| t.get(key)).and_then(|v| v.as_bool());
            if CLI.contains(&dep.as_str()) {
                if flag("optional") != Some(true) || m.features_enabling(dep).is_empty() {
                    offenders.push(format!("{} -> {dep}", m.name));
                }
            } else if default_cli.contains(dep.as_str()) && flag("default-features") != Some(false)
            {
                offenders.push(format!("{} -> {dep} (with its `cli` feature)", m.name));
            }
        }
    }
    ratchet(
        "libraries that link command-line dependencies",
        offenders,
        KNOWN_CLI_IN_LIBRARIES,
    );
}

/// A dev-dependency never points up: no crate's tests use a crate that
/// itself depends on the crate under test.
#[test]
fn no_dev_dependency_points_upwards() {
    let ms = members();
    let mut offenders = Vec::new();
    for m in &ms {
        for d in &m.dev_deps {
            if reach(&ms, d).contains(&m.name) {
                offenders.push(format!(
                    "{} dev-depends on {d}, which depends on {}",
                    m.name, m.name
                ));
            }
        }
    }
    assert!(
        offenders.is_empty(),
        "upward dev-dependencies:\n{}",
        offenders.join("\n")
    );
}

/// Module path of a source file under `src` (`a/b.rs` and `a/b/mod.rs` are
/// `a::b`; `lib.rs`, `main.rs` and `bin/*.rs` are crate roots, named by file).
fn module_of(src: &Path, file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src).ok()?;
    let parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    if parts.first().is_some_and(|p| p == "bin") {
        return None;
    }
    let mut path: Vec<String> = parts.clone();
    let last = path.pop()?;
    let stem = last.trim_end_matches(".rs");
    if path.is_empty() && (stem == "lib" || stem == "main") {
        return Some(String::new());
    }
    if stem != "mod" {
        path.push(stem.to_string());
    }
    Some(path.join("::"))
}

/// The paths named by the `use` statements of `text` (multi-line and
/// grouped ones flattened), test modules left out.
fn use_paths(text: &str) -> Vec<String> {
    let code = without_test_modules(text);
    let mut out = Vec::new();
    let mut rest = code.as_str();
    while let Some(i) = rest.find("use ") {
        let before = &rest[..i];
        let at_line_start = before.rsplit('\n').next().is_some_and(|l| {
            let l = l.trim();
            l.is_empty() || l == "pub" || l.starts_with("pub(")
        });
        rest = &rest[i + 4..];
        if !at_line_start {
            continue;
        }
        let Some(end) = rest.find(';') else { break };
        let stmt: String = rest[..end].chars().filter(|c| !c.is_whitespace()).collect();
        expand_use(&stmt, String::new(), &mut out);
        rest = &rest[end..];
    }
    out
}

/// The `crate::` paths written out in full in the code of `text` (outside
/// `use` lines, comments and test modules), e.g. `crate::a::f(x)` gives
/// `crate::a::f`: a module reached by full path is imported as surely as
/// by a `use` line.
fn full_path_references(text: &str) -> Vec<String> {
    let code = without_test_modules(text);
    let mut out = Vec::new();
    for line in code.lines() {
        let line = line.split("//").next().unwrap_or("");
        let trimmed = line.trim_start();
        if trimmed.starts_with("use ")
            || trimmed.starts_with("pub use ")
            || (trimmed.starts_with("pub(") && trimmed.contains(" use "))
        {
            continue;
        }
        let mut rest = line;
        while let Some(i) = rest.find("crate::") {
            let before = rest[..i].chars().next_back();
            let after = &rest[i..];
            rest = &rest[i + "crate::".len()..];
            // `$crate::` in macros and `some_crate::` are other paths.
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '$') {
                continue;
            }
            let path: String = after
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                .collect();
            out.push(path.trim_end_matches(':').to_string());
        }
    }
    out
}

/// Flattens `a::{b, c::{d, e}}` into `a::b`, `a::c::d`, `a::c::e`.
fn expand_use(stmt: &str, prefix: String, out: &mut Vec<String>) {
    match stmt.find('{') {
        None => out.push(format!("{prefix}{stmt}")),
        Some(open) => {
            let head = &stmt[..open];
            let inner = &stmt[open + 1..stmt.rfind('}').unwrap_or(stmt.len())];
            let mut depth = 0;
            let mut start = 0;
            let bytes = inner.as_bytes();
            for (i, &b) in bytes.iter().enumerate() {
                match b {
                    b'{' => depth += 1,
                    b'}' => depth -= 1,
                    b',' if depth == 0 => {
                        if i > start {
                            expand_use(&inner[start..i], format!("{prefix}{head}"), out);
                        }
                        start = i + 1;
                    }
                    _ => {}
                }
            }
            if inner.len() > start {
                expand_use(&inner[start..], format!("{prefix}{head}"), out);
            }
        }
    }
}

/// `text` without `#[cfg(test)]` items (their braces matched).
fn without_test_modules(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..i]);
        let after = &rest[i..];
        match item_end(after) {
            Some(end) => rest = &after[end..],
            None => return out,
        }
    }
    out.push_str(rest);
    out
}

/// Byte offset just past the item starting in `text` (through its
/// matching `}` or its `;`, whichever comes first at depth 0; a `;` inside
/// brackets, as in `[u32; 2]`, ends nothing).
fn item_end(text: &str) -> Option<usize> {
    let mut depth = 0usize;
    let mut nest = 0i32;
    let mut opened = false;
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    if b[i] == b'\\' {
                        i += 1;
                    }
                    i += 1;
                }
            }
            b'\'' if b.get(i + 2) == Some(&b'\'') || (b.get(i + 1) == Some(&b'\\')) => {
                // A char literal: skip it (lifetimes have no closing quote).
                i += 1;
                while i < b.len() && b[i] != b'\'' {
                    if b[i] == b'\\' {
                        i += 1;
                    }
                    i += 1;
                }
            }
            b'{' => {
                depth += 1;
                opened = true;
            }
            b'}' => {
                depth = depth.saturating_sub(1);
                if opened && depth == 0 {
                    return Some(i + 1);
                }
            }
            b'(' | b'[' => nest += 1,
            b')' | b']' => nest -= 1,
            b';' if !opened && depth == 0 && nest <= 0 => return Some(i + 1),
            _ => {}
        }
        i += 1;
    }
    None
}

/// The strongly connected components of more than one module.
fn cycles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    // Kosaraju on a small graph: reachability sets are enough.
    let nodes: Vec<&String> = edges.keys().collect();
    let reach_from = |s: &String| -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut stack = vec![s.clone()];
        while let Some(n) = stack.pop() {
            for t in edges.get(&n).into_iter().flatten() {
                if seen.insert(t.clone()) {
                    stack.push(t.clone());
                }
            }
        }
        seen
    };
    let reach: BTreeMap<&String, BTreeSet<String>> =
        nodes.iter().map(|n| (*n, reach_from(n))).collect();
    let mut done = BTreeSet::new();
    let mut out = Vec::new();
    for n in &nodes {
        if done.contains(*n) {
            continue;
        }
        let comp: Vec<String> = nodes
            .iter()
            .filter(|m| reach[*n].contains(**m) && reach[**m].contains(*n))
            .map(|m| m.to_string())
            .collect();
        for m in &comp {
            done.insert(m.clone());
        }
        if comp.len() > 1 {
            out.push(comp);
        }
    }
    out
}

/// The import graph of one crate's library modules: an edge `a -> b` for
/// each `use crate::b::..` or `use super::..` in module `a`, and each full
/// path `crate::b::..` in its code, that names an item of module `b` (the
/// longest module prefix of the path).
fn import_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let files = rust_files(src);
    let modules: BTreeMap<String, PathBuf> = files
        .iter()
        .filter_map(|f| Some((module_of(src, f)?, f.clone())))
        .collect();
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (m, f) in &modules {
        let text = std::fs::read_to_string(f).unwrap_or_default();
        for p in use_paths(&text)
            .into_iter()
            .chain(full_path_references(&text))
        {
            let segs: Vec<&str> = p.split("::").collect();
            let mut abs: Vec<String> = match segs.first() {
                Some(&"crate") => Vec::new(),
                Some(&"super") => {
                    let mut here: Vec<String> = m
                        .split("::")
                        .filter(|s| !s.is_empty())
                        .map(String::from)
                        .collect();
                    let mut i = 0;
                    while segs.get(i) == Some(&"super") {
                        // `super` of `a::b` (a/b.rs or a/b/mod.rs) is `a`.
                        here.pop();
                        i += 1;
                    }
                    here.extend(segs[i..].iter().map(|s| s.to_string()));
                    let target = longest_module(&modules, &here);
                    if &target != m {
                        edges.entry(m.clone()).or_default().insert(target);
                    }
                    continue;
                }
                Some(&"self") => m
                    .split("::")
                    .filter(|s| !s.is_empty())
                    .map(String::from)
                    .collect(),
                _ => continue,
            };
            abs.extend(segs[1..].iter().map(|s| s.to_string()));
            let target = longest_module(&modules, &abs);
            edges.entry(m.clone()).or_default();
            if &target != m && !target.starts_with(&format!("{m}::")) && !(m.is_empty()) {
                edges.entry(m.clone()).or_default().insert(target);
            }
        }
    }
    edges
}

/// The longest prefix of `path` that is a module (the crate root at worst).
fn longest_module(modules: &BTreeMap<String, PathBuf>, path: &[String]) -> String {
    for n in (0..=path.len()).rev() {
        let cand = path[..n].join("::");
        if modules.contains_key(&cand) {
            return cand;
        }
    }
    String::new()
}

fn crate_sources() -> Vec<(String, PathBuf)> {
    members()
        .into_iter()
        .filter(|m| m.name != "e2e")
        .map(|m| (m.name, m.dir.join("src")))
        .collect()
}

#[test]
fn module_graph_reader_sees_circles_and_groups() {
    let mut out = Vec::new();
    expand_use("crate::a::{b,c::{D,e::F},self}", String::new(), &mut out);
    assert_eq!(
        out,
        [
            "crate::a::b",
            "crate::a::c::D",
            "crate::a::c::e::F",
            "crate::a::self"
        ]
    );
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (a, b) in [("x", "y"), ("y", "z"), ("z", "x"), ("w", "x")] {
        g.entry(a.into()).or_default().insert(b.into());
    }
    g.entry("w".into()).or_default();
    assert_eq!(
        cycles(&g),
        vec![vec!["x".to_string(), "y".into(), "z".into()]]
    );
    let text = "use crate::a::B;\n#[cfg(test)]\nmod tests {\n    use crate::c::D;\n}\npub use crate::e::{F, G};\n";
    assert_eq!(
        use_paths(text),
        ["crate::a::B", "crate::e::F", "crate::e::G"]
    );
    let text = "//! See [`crate::docs`].\nuse crate::a::B;\nfn f() {\n    let x = crate::b::c(1) + $crate::m::n + my_crate::z::w; // crate::note\n    crate::d::E::new()\n}\n#[cfg(test)]\nmod tests {\n    fn t() { crate::t::u(); }\n}\n";
    assert_eq!(
        full_path_references(text),
        ["crate::b::c", "crate::d::E::new"]
    );
}

/// No crate's modules import each other in a circle: each module can be
/// understood from the ones below it.
#[test]
fn no_module_import_circles() {
    let mut report = Vec::new();
    let crates = crate_sources();
    assert!(crates.len() >= 10, "found {} crates", crates.len());
    for (name, src) in crates {
        for c in cycles(&import_graph(&src)) {
            report.push(format!("{name}: {}", c.join(" <-> ")));
        }
    }
    ratchet("module import circles", report, KNOWN_CIRCLES);
}

/// Function signatures of `text` outside test modules, each joined on one
/// line, with the line number of `fn` and the body's line count.
fn functions(text: &str) -> Vec<(usize, String, usize)> {
    let code = without_test_modules_keep_lines(text);
    let mut out = Vec::new();
    let mut offset = 0;
    for line in code.split_inclusive('\n') {
        let t = line.trim_start();
        let is_fn = [
            "fn ",
            "pub fn ",
            "pub(crate) fn ",
            "pub(super) fn ",
            "async fn ",
            "pub async fn ",
            "const fn ",
            "pub const fn ",
            "unsafe fn ",
            "pub unsafe fn ",
        ]
        .iter()
        .any(|p| t.starts_with(p));
        if is_fn {
            let rest = &code[offset..];
            let sig_end = signature_end(rest);
            let sig: String = rest[..sig_end]
                .split_whitespace()
                .collect::<Vec<_>>()
                .join(" ");
            let lines = if rest.as_bytes().get(sig_end) == Some(&b'{') {
                item_end(rest).map_or(0, |e| rest[..e].lines().count())
            } else {
                0
            };
            let line_no = code[..offset].lines().count() + 1;
            out.push((line_no, sig, lines));
        }
        offset += line.len();
    }
    out
}

/// Where a signature starting `text` ends: its body's `{` or its `;`,
/// outside brackets (`[u32; 2]` and `(u8, u8)` are part of it).
fn signature_end(text: &str) -> usize {
    let mut depth = 0i32;
    for (i, c) in text.char_indices() {
        match c {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            '{' | ';' if depth <= 0 => return i,
            _ => {}
        }
    }
    text.len()
}

/// Like [`without_test_modules`], keeping line numbers (test items blanked).
fn without_test_modules_keep_lines(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..i]);
        let after = &rest[i..];
        let end = item_end(after).unwrap_or(after.len());
        out.extend(
            after[..end]
                .chars()
                .map(|c| if c == '\n' { '\n' } else { ' ' }),
        );
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

fn product_files() -> Vec<(String, PathBuf)> {
    let mut out = Vec::new();
    for (name, src) in crate_sources() {
        for f in rust_files(&src) {
            out.push((name.clone(), f));
        }
    }
    out
}

#[test]
fn function_reader_measures_bodies_and_joins_signatures() {
    let text = "pub fn a(\n    x: u8,\n) -> Result<(), String> {\n    let s = \"}\";\n    x\n}\n#[cfg(test)]\nmod tests {\n    fn t() {}\n}\nfn b();\n";
    let f = functions(text);
    assert_eq!(f.len(), 2, "{f:?}");
    assert_eq!(
        f[0],
        (1, "pub fn a( x: u8, ) -> Result<(), String>".to_string(), 6)
    );
    assert_eq!(f[1].0, 11);
    assert!(returns_string_error(&f[0].1));
    assert!(!returns_string_error("pub fn c() -> Result<String, Error>"));
    // An array type's `;` is part of the signature.
    let f = functions("pub fn d(t: [u32; 2]) -> Result<(), String> {\n    t\n}\n");
    assert_eq!(f[0].2, 3, "{f:?}");
    assert!(returns_string_error(&f[0].1), "{f:?}");
}

/// Prints where a long function is and its length (shown with a failure).
fn tracing_line(f: &Path, line: usize, lines: usize) {
    println!("{}:{line}: {lines} lines", relative(f));
}

/// A file's path from the workspace root.
fn relative(f: &Path) -> String {
    f.strip_prefix(workspace_root())
        .unwrap_or(f)
        .display()
        .to_string()
}

/// The function's name in a joined signature.
fn fn_name(sig: &str) -> &str {
    let after = sig.split_once("fn ").map_or(sig, |(_, r)| r);
    let end = after.find(['(', '<']).unwrap_or(after.len());
    after[..end].trim()
}

/// Whether a signature returns `Result<_, String>`.
fn returns_string_error(sig: &str) -> bool {
    let Some(ret) = sig.rsplit_once("->").map(|(_, r)| r.replace(' ', "")) else {
        return false;
    };
    ret.starts_with("Result<") && ret.ends_with(",String>")
}

/// The first and last lines of each `pub trait` block (its methods are
/// public API whatever their own visibility says).
fn public_trait_lines(text: &str) -> Vec<(usize, usize)> {
    let code = without_test_modules_keep_lines(text);
    let mut out = Vec::new();
    let mut offset = 0;
    for line in code.split_inclusive('\n') {
        if line.trim_start().starts_with("pub trait ") {
            let rest = &code[offset..];
            let end = item_end(rest).unwrap_or(rest.len());
            let first = code[..offset].lines().count() + 1;
            out.push((first, first + rest[..end].lines().count().saturating_sub(1)));
        }
        offset += line.len();
    }
    out
}

#[test]
fn a_public_traits_methods_count_as_public() {
    let text = "pub trait T {\n    fn a(&self) -> Result<(), String>;\n}\ntrait U {\n    fn b(&self) -> Result<(), String>;\n}\n";
    assert_eq!(public_trait_lines(text), vec![(1, 3)]);
}

/// Public functions report errors as typed values a caller can match, not
/// as strings.
#[test]
fn no_public_function_returns_a_string_error() {
    let mut offenders = Vec::new();
    for (name, f) in product_files() {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        let traits = public_trait_lines(&text);
        for (line, sig, _) in functions(&text) {
            let in_public_trait = traits.iter().any(|&(a, b)| line > a && line <= b);
            if (sig.starts_with("pub fn") || in_public_trait) && returns_string_error(&sig) {
                offenders.push(format!("{name}: {} {}", relative(&f), fn_name(&sig)));
            }
        }
    }
    ratchet(
        "public functions returning Result<_, String>",
        offenders,
        KNOWN_STRING_ERRORS,
    );
}

/// Most lines a non-test function may have.
const MAX_FUNCTION_LINES: usize = 120;

/// No non-test function is longer than [`MAX_FUNCTION_LINES`].
#[test]
fn no_function_over_the_line_limit() {
    let mut offenders = Vec::new();
    for (name, f) in product_files() {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        for (line, sig, lines) in functions(&text) {
            if lines > MAX_FUNCTION_LINES {
                tracing_line(&f, line, lines);
                offenders.push(format!("{name}: {} {}", relative(&f), fn_name(&sig)));
            }
        }
    }
    ratchet(
        &format!("functions over {MAX_FUNCTION_LINES} lines"),
        offenders,
        KNOWN_LONG_FUNCTIONS,
    );
}

// The offenders still known, each rule's list only shrinking: what is left
// of the layering work (ARCHITECTURE.md, "Layering rules").

/// Product crates that still link the virtual lab unconditionally.
const KNOWN_SIMULATOR_DEPENDENCIES: &[&str] = &[];

/// Module import circles still to be cut.
const KNOWN_CIRCLES: &[&str] = &[];

/// Public functions still returning `Result<_, String>`.
const KNOWN_STRING_ERRORS: &[&str] = &[];

/// Libraries that still link command-line dependencies. The daemon's
/// library sets up its own logging (`rigd::logs`: text or JSON for
/// journald, and the ring of lines `rigctl logs` reads), with its format
/// as a command-line value; its commands are the library's only users.
const KNOWN_CLI_IN_LIBRARIES: &[&str] = &[
    "rigd -> anyhow",
    "rigd -> clap",
    "rigd -> tracing-subscriber",
];

/// Functions still over [`MAX_FUNCTION_LINES`].
const KNOWN_LONG_FUNCTIONS: &[&str] = &[];
