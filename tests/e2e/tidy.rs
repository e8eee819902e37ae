//! Source hygiene checked under `cargo test`: every library module opens
//! with a `//!` doc line, and no placeholder macros are left in product code.

use e2e::{rust_files, workspace_root};

fn product_sources() -> Vec<std::path::PathBuf> {
    let root = workspace_root();
    let mut files = Vec::new();
    for top in ["crates", "hardware-sims"] {
        let Ok(entries) = std::fs::read_dir(root.join(top)) else {
            continue;
        };
        for krate in entries.flatten() {
            files.extend(rust_files(&krate.path().join("src")));
        }
    }
    files
}

#[test]
fn every_module_starts_with_a_doc_line() {
    let files = product_sources();
    assert!(files.len() > 10, "found only {} source files", files.len());
    let offenders: Vec<String> = files
        .iter()
        .filter(|f| {
            let text = std::fs::read_to_string(f).unwrap_or_default();
            let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
            !first.starts_with("//!")
        })
        .map(|f| f.display().to_string())
        .collect();
    assert!(
        offenders.is_empty(),
        "modules without a leading //! line:\n{}",
        offenders.join("\n")
    );
}

#[test]
fn no_placeholders_in_product_code() {
    let needles = [concat!("todo", "!("), concat!("unimplemented", "!(")];
    let mut offenders = Vec::new();
    for f in product_sources() {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        for (i, line) in text.lines().enumerate() {
            if needles.iter().any(|n| line.contains(n)) {
                offenders.push(format!("{}:{}", f.display(), i + 1));
            }
        }
    }
    assert!(
        offenders.is_empty(),
        "placeholders left in:\n{}",
        offenders.join("\n")
    );
}
