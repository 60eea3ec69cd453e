//! The folder layout is the data flow: every module of `src/` imports only the layers before
//! it (core → frontend | calib → config → tracker → mavlink | eval → flightlog → sitl | runtime |
//! doctor → cli), the estimator core uses no OpenCV and no clock. Read from the sources themselves, so a new
//! wrong-way import fails here.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Layer of each top-level module; a module may use its own layer's module and lower ranks.
const RANKS: [(&str, u32); 12] = [
    ("core", 0),
    ("frontend", 1),
    ("calib", 1),
    ("config", 2),
    ("tracker", 3),
    ("mavlink", 4),
    ("eval", 4),
    ("flightlog", 5),
    ("sitl", 6),
    ("doctor", 6),
    ("runtime", 6),
    ("cli", 7),
];

fn rank(m: &str) -> Option<u32> {
    RANKS.iter().find(|(n, _)| *n == m).map(|(_, r)| *r)
}

fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("src") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The top-level module a source file belongs to.
fn module_of(src: &Path, file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src).ok()?;
    let first = rel.components().next()?.as_os_str().to_str()?;
    Some(first.trim_end_matches(".rs").to_string())
}

/// Every `crate::X` a file names (in `use` lines and paths alike), outside comments.
fn crate_refs(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in text.lines() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            let after = &rest[i + "crate::".len()..];
            let name: String = after
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                out.push(name);
            }
            rest = after;
        }
        // `use super::…` stays inside the module by construction
    }
    out
}

#[test]
fn no_module_imports_a_higher_layer() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut all = Vec::new();
    files(&src, &mut all);
    let mut bad: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut checked = 0;
    for f in &all {
        let Some(m) = module_of(&src, f) else {
            continue;
        };
        let Some(own) = rank(&m) else { continue };
        checked += 1;
        let text = std::fs::read_to_string(f).expect("read");
        for r in crate_refs(&text) {
            let Some(theirs) = rank(&r) else { continue };
            if r != m && theirs >= own {
                bad.entry(format!("{}", f.display()))
                    .or_default()
                    .push(format!("{m} (layer {own}) uses {r} (layer {theirs})"));
            }
        }
        if m == "core" {
            for (what, pat) in [
                ("OpenCV", "opencv"),
                ("a clock", "Instant::now"),
                ("a clock", "monotonic_us"),
            ] {
                if text.contains(pat) {
                    bad.entry(format!("{}", f.display()))
                        .or_default()
                        .push(format!("the estimator core uses {what} ({pat})"));
                }
            }
        }
    }
    assert!(checked > 40, "only {checked} files checked: layout moved?");
    assert!(bad.is_empty(), "wrong-way imports:\n{bad:#?}");
}

#[test]
fn every_top_level_module_has_a_layer() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let lib = std::fs::read_to_string(src.join("lib.rs")).expect("lib.rs");
    for line in lib.lines().filter(|l| l.starts_with("pub mod ")) {
        let m = line
            .trim_start_matches("pub mod ")
            .trim_end_matches(';')
            .trim();
        assert!(
            rank(m).is_some(),
            "module {m} has no layer in tests/layers.rs"
        );
    }
}
