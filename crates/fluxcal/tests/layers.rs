//! The library's modules form one-way layers (DESIGN.md §7): a module may
//! use modules of its own layer or of layers below it, never above. This
//! test reads the sources and fails on any `crate::<module>` path that
//! points up, and on a top-level module that is not in the table (so that a
//! new module is placed in a layer deliberately). Unit tests (`#[cfg(test)]`
//! modules) may use the simulator above them and are not checked.

use std::fs;
use std::path::{Path, PathBuf};

/// The layers from the bottom, and the top-level modules in each.
const LAYERS: &[&[&str]] = &[
    &["error", "numeric"],
    &["samples"],
    &["model"],
    &["solve"],
    &["calibrate"],
    &["csv"],
    &["format"],
    &["reference"],
    &["report"],
    &["sim"],
];

/// Names defined in `lib.rs` itself that any layer may use.
const ROOT_HELPERS: &[&str] = &["internal"];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The text of a source file without its `#[cfg(test)]` modules (they
/// start at a `#[cfg(test)]` line at the start of a line and run to the end
/// of the file in this code base) and without comments.
fn production_code(text: &str) -> String {
    let mut code = String::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let t = line.trim_start();
        if line.starts_with("#[cfg(test)]") {
            let next = lines.peek().map(|l| l.trim_start()).unwrap_or("");
            if next.contains("mod ") {
                break;
            }
        }
        if t.starts_with("//") {
            continue;
        }
        code.push_str(line);
        code.push('\n');
    }
    code
}

/// Every module named by a `crate::name` path in `code`, including those in
/// grouped imports `crate::{a, b::c}`.
fn crate_paths(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        let preceded_by_ident = rest[..i]
            .chars()
            .next_back()
            .is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':');
        if !preceded_by_ident {
            if let Some(group) = after.strip_prefix('{') {
                let end = group.find('}').unwrap_or(group.len());
                for item in group[..end].split(',') {
                    let name: String = item
                        .trim()
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    if !name.is_empty() {
                        out.push(name);
                    }
                }
            } else {
                let name: String = after
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                out.push(name);
            }
        }
        rest = after;
    }
    out
}

#[test]
fn modules_use_only_their_own_layer_and_those_below() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    files.sort();
    let mut problems = Vec::new();
    for file in &files {
        let rel = file.strip_prefix(&src).unwrap();
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" {
            continue;
        }
        let Some(own) = layer_of(&module) else {
            problems.push(format!(
                "{}: top-level module '{module}' is in no layer of tests/layers.rs",
                rel.display()
            ));
            continue;
        };
        let code = production_code(&fs::read_to_string(file).unwrap());
        for used in crate_paths(&code) {
            // Re-exports at the crate root (`crate::Error`, `crate::Params`)
            // are names, not modules: they are checked where they are defined.
            if used.chars().next().is_some_and(|c| c.is_uppercase()) {
                continue;
            }
            // The crate root's own helper `crate::internal!` (the
            // visibility of the items reached through `fluxcal::internals`).
            if ROOT_HELPERS.contains(&used.as_str()) {
                continue;
            }
            match layer_of(&used) {
                Some(l) if l > own => problems.push(format!(
                    "{}: module '{module}' (layer {own}) uses crate::{used} (layer {l}), a layer above it",
                    rel.display()
                )),
                None => problems.push(format!(
                    "{}: uses crate::{used}, which is in no layer",
                    rel.display()
                )),
                _ => {}
            }
        }
    }
    assert!(
        problems.is_empty(),
        "layer violations:\n{}",
        problems.join("\n")
    );
}

#[test]
fn the_checker_sees_upward_paths() {
    let code = "use crate::model::Params;\nuse crate::{sim::simulate, csv};\nfn f() { crate::report::plot::x(); }\n#[cfg(test)]\nmod tests { use crate::sim; }\n";
    let found = crate_paths(&production_code(code));
    assert_eq!(found, ["model", "sim", "csv", "report"]);
}

/// The modules in a "Code map" row's first cell: the backticked
/// names before the `|` that ends it.
fn row_modules(row: &str) -> Vec<String> {
    let cell = row.trim_start_matches('|').split('|').next().unwrap_or("");
    cell.split('`')
        .skip(1)
        .step_by(2)
        .map(String::from)
        .collect()
}

/// The "Code map" of docs/architecture.md names every top-level module of the library,
/// one per line, in the order of the layers (bottom first), and the tree
/// holds exactly those modules.
#[test]
fn readme_code_map_matches_the_layers_and_the_tree() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = fs::read_to_string(root.join("../../docs/architecture.md")).unwrap();
    let map = readme
        .split("\n## Code map\n")
        .nth(1)
        .expect("docs/architecture.md has a Code map section");
    let rows: Vec<&str> = map
        .lines()
        .skip_while(|l| !l.starts_with("| module"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .collect();
    let listed: Vec<String> = rows.iter().flat_map(|r| row_modules(r)).collect();
    let per_row: Vec<usize> = rows.iter().map(|r| row_modules(r).len()).collect();
    let layered: Vec<String> = LAYERS
        .iter()
        .flat_map(|l| l.iter().map(|m| m.to_string()))
        .collect();
    assert_eq!(listed, layered, "Code map rows: {rows:#?}");
    assert!(
        per_row.iter().all(|&n| n == 1),
        "one module per line: {rows:#?}"
    );

    let mut tree: Vec<String> = fs::read_dir(root.join("src"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter_map(|p| {
            let name = p.file_stem()?.to_str()?.to_string();
            (p.is_dir() || p.extension().is_some_and(|e| e == "rs")).then_some(name)
        })
        .filter(|n| n != "lib")
        .collect();
    tree.sort();
    let mut sorted = layered.clone();
    sorted.sort();
    assert_eq!(tree, sorted, "the modules in src/ and in the layers");
}

#[test]
fn a_code_map_row_names_its_modules() {
    assert_eq!(
        row_modules("| `error` | the error type, `Error` |"),
        ["error"]
    );
    assert_eq!(
        row_modules("| `error`, `numeric` | sums |"),
        ["error", "numeric"]
    );
}
