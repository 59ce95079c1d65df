//! The library's modules form one-way layers (docs/architecture.md §7): a module may
//! use modules of its own layer or of layers below it, never above. This
//! test reads the sources and fails on any `crate::<module>` path that
//! points up, and on a top-level module that is not in the table (so that a
//! new module is placed in a layer deliberately). Unit tests (`#[cfg(test)]`
//! modules and `tests.rs` files) may use the simulator above them and are
//! not checked.

use std::fs;
use std::path::{Path, PathBuf};

/// The layers from the bottom, and the top-level modules in each.
const LAYERS: &[&[&str]] = &[
    &["error", "finding", "numeric"],
    &["samples"],
    &["model"],
    &["solve"],
    &["calibrate"],
    &["csv"],
    &["format"],
    &["reference"],
    &["evaluate", "request"],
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

/// The text of a source file without its `#[cfg(test)]` modules (an
/// inline one starts at a `#[cfg(test)]` line at the start of a line and
/// runs to the end of the file in this code base; `#[cfg(test)] mod
/// tests;` declares one in its own file) and without comments.
fn production_code(text: &str) -> String {
    let mut code = String::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let t = line.trim_start();
        if line.starts_with("#[cfg(test)]") {
            let next = lines.peek().map(|l| l.trim_start()).unwrap_or("");
            // `#[cfg(test)] mod tests;` declares a test file: skip the
            // declaration, not the rest of this file.
            if next.contains("mod ") && next.trim_end().ends_with(';') {
                lines.next();
                continue;
            }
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
        // `tests.rs` files are `#[cfg(test)]` modules, like inline ones.
        if module == "lib" || file.file_name().is_some_and(|n| n == "tests.rs") {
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

/// A source file's module path from `src`: `a/b.rs` and `a/b/mod.rs` are
/// `["a", "b"]`; `lib.rs` is `[]`.
fn module_of(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().unwrap_or_default();
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" && stem != "lib" {
        parts.push(stem.to_string());
    }
    parts
}

/// The paths of a use tree starting at `text` (after `crate::`, `super::`
/// etc.): `a::b::{c, d::{e, f}}` gives `a::b::c`, `a::b::d::e`,
/// `a::b::d::f`, each as its segments.
fn use_tree(text: &str) -> Vec<Vec<String>> {
    fn ident(s: &str) -> (&str, &str) {
        let end = s
            .find(|c: char| !(c.is_alphanumeric() || c == '_'))
            .unwrap_or(s.len());
        (&s[..end], &s[end..])
    }
    fn tree(mut s: &str, prefix: &[String], out: &mut Vec<Vec<String>>) -> usize {
        let start = s.len();
        let mut path = prefix.to_vec();
        loop {
            s = s.trim_start();
            if let Some(group) = s.strip_prefix('{') {
                let mut rest = group;
                loop {
                    let used = tree(rest, &path, out);
                    rest = rest[used..].trim_start();
                    match rest.strip_prefix(',') {
                        Some(r) if !r.trim_start().starts_with('}') => rest = r,
                        Some(r) => rest = r.trim_start(),
                        None => {}
                    }
                    if let Some(r) = rest.strip_prefix('}') {
                        return start - r.len();
                    }
                    if rest.is_empty() || used == 0 {
                        return start - rest.len();
                    }
                }
            }
            let (name, rest) = ident(s);
            if name.is_empty() {
                break;
            }
            if name != "self" {
                path.push(name.to_string());
            }
            s = rest;
            match s.strip_prefix("::") {
                Some(r) => s = r,
                None => break,
            }
        }
        if path.len() > prefix.len() || !path.is_empty() {
            out.push(path);
        }
        start - s.len()
    }
    let mut out = Vec::new();
    tree(text, &[], &mut out);
    out
}

/// The modules (of `modules`, the module paths of the source files) that
/// the production code of the file of module `own` uses: the file
/// holding each item named by a `crate::`, `super::` or `self::` path, by
/// a path through one of `own`'s child modules, or by a relative `use`.
fn file_edges(own: &[String], code: &str, modules: &[Vec<String>]) -> Vec<Vec<String>> {
    let is_module = |p: &[String]| modules.iter().any(|m| m == p);
    let mut found = Vec::new();
    let bytes = code.as_bytes();
    let mut i = 0;
    while i < code.len() {
        let rest = &code[i..];
        let prev = code[..i].chars().next_back();
        let at_start =
            !prev.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':' || c == '$');
        let (name, after) = {
            let end = rest
                .find(|c: char| !(c.is_alphanumeric() || c == '_'))
                .unwrap_or(rest.len());
            (&rest[..end], &rest[end..])
        };
        if !at_start || name.is_empty() || !after.starts_with("::") {
            i += name.len().max(1);
            while i < code.len() && !code.is_char_boundary(i) {
                i += 1;
            }
            continue;
        }
        let base: Option<Vec<String>> = match name {
            "crate" => Some(Vec::new()),
            "self" => Some(own.to_vec()),
            "super" => Some(own[..own.len().saturating_sub(1)].to_vec()),
            child => {
                let mut p = own.to_vec();
                p.push(child.to_string());
                is_module(&p).then_some(own.to_vec())
            }
        };
        let Some(mut base) = base else {
            i += name.len();
            continue;
        };
        let mut tail = if matches!(name, "crate" | "self" | "super") {
            &after[2..]
        } else {
            rest
        };
        // `super::super::x`.
        while let Some(r) = tail.strip_prefix("super::") {
            base.pop();
            tail = r;
        }
        for path in use_tree(tail) {
            let mut full = base.clone();
            full.extend(path);
            // The deepest module file on the path holds the item.
            while !full.is_empty() && !is_module(&full) {
                full.pop();
            }
            if !full.is_empty() && full != own {
                found.push(full);
            }
        }
        i += name.len() + 2;
        let _ = bytes;
    }
    found.sort();
    found.dedup();
    found
}

/// The cycles of the graph `edges` (node → nodes it uses): every strongly
/// connected component of more than one node, each as one cycle through it.
fn cycles(nodes: &[Vec<String>], edges: &[Vec<usize>]) -> Vec<Vec<usize>> {
    // Tarjan's algorithm, iterative only in spirit: the graph is small.
    struct State<'e> {
        edges: &'e [Vec<usize>],
        index: Vec<Option<usize>>,
        low: Vec<usize>,
        on: Vec<bool>,
        stack: Vec<usize>,
        next: usize,
        out: Vec<Vec<usize>>,
    }
    fn visit(s: &mut State<'_>, v: usize) {
        s.index[v] = Some(s.next);
        s.low[v] = s.next;
        s.next += 1;
        s.stack.push(v);
        s.on[v] = true;
        for &w in &s.edges[v] {
            match s.index[w] {
                None => {
                    visit(s, w);
                    s.low[v] = s.low[v].min(s.low[w]);
                }
                Some(iw) if s.on[w] => s.low[v] = s.low[v].min(iw),
                _ => {}
            }
        }
        if Some(s.low[v]) == s.index[v] {
            let mut scc = Vec::new();
            loop {
                let w = s.stack.pop().expect("on the stack");
                s.on[w] = false;
                scc.push(w);
                if w == v {
                    break;
                }
            }
            if scc.len() > 1 {
                s.out.push(scc);
            }
        }
    }
    let n = nodes.len();
    let mut s = State {
        edges,
        index: vec![None; n],
        low: vec![0; n],
        on: vec![false; n],
        stack: Vec::new(),
        next: 0,
        out: Vec::new(),
    };
    for v in 0..n {
        if s.index[v].is_none() {
            visit(&mut s, v);
        }
    }
    // One cycle through each component: a shortest path back to its first
    // node, by breadth-first search inside it.
    s.out
        .into_iter()
        .map(|scc| {
            let first = scc[0];
            let mut from = vec![usize::MAX; n];
            let mut queue = std::collections::VecDeque::from([first]);
            'search: while let Some(v) = queue.pop_front() {
                for &w in &edges[v] {
                    if !scc.contains(&w) {
                        continue;
                    }
                    if w == first {
                        from[first] = v;
                        break 'search;
                    }
                    if from[w] == usize::MAX {
                        from[w] = v;
                        queue.push_back(w);
                    }
                }
            }
            let mut cycle = vec![first];
            let mut v = from[first];
            while v != first && v != usize::MAX {
                cycle.push(v);
                v = from[v];
            }
            cycle.reverse();
            cycle
        })
        .collect()
}

/// The import cycles between the files `(module path, source)`, each as
/// the modules along it.
fn file_cycles(files: &[(Vec<String>, String)]) -> Vec<String> {
    let modules: Vec<Vec<String>> = files.iter().map(|(m, _)| m.clone()).collect();
    let edges: Vec<Vec<usize>> = files
        .iter()
        .map(|(own, text)| {
            file_edges(own, &production_code(text), &modules)
                .iter()
                .filter_map(|m| modules.iter().position(|x| x == m))
                .collect()
        })
        .collect();
    cycles(&modules, &edges)
        .into_iter()
        .map(|c| {
            let mut names: Vec<String> = c.iter().map(|&v| modules[v].join("::")).collect();
            names.push(names[0].clone());
            names.join(" -> ")
        })
        .collect()
}

/// No two files of the library import each other, directly or through
/// others, in any module's subtree (a file `a/b.rs` may use `a/c.rs` or
/// `a/mod.rs`, but then neither may use it back): each folder is a tree of
/// files, each using only those below it. Test modules (`tests.rs` and
/// `#[cfg(test)]` modules) are not checked.
#[test]
fn no_import_cycle_between_the_files_of_any_module() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut paths = Vec::new();
    sources(&src, &mut paths);
    paths.sort();
    let files: Vec<(Vec<String>, String)> = paths
        .iter()
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n != "tests.rs" && n != "lib.rs")
        })
        .map(|p| {
            (
                module_of(p.strip_prefix(&src).unwrap()),
                fs::read_to_string(p).unwrap(),
            )
        })
        .collect();
    assert!(files.len() > 40, "{} source files found", files.len());
    let found = file_cycles(&files);
    let new: Vec<&String> = found
        .iter()
        .filter(|c| !KNOWN_CYCLES.contains(&c.as_str()))
        .collect();
    assert!(new.is_empty(), "import cycles:\n{}", found.join("\n"));
    // The list only shrinks: a cycle broken is taken off it.
    let gone: Vec<&&str> = KNOWN_CYCLES
        .iter()
        .filter(|c| !found.iter().any(|f| f == *c))
        .collect();
    assert!(
        gone.is_empty(),
        "no longer cycles, strike them from KNOWN_CYCLES: {gone:?}"
    );
}

/// The cycles between a folder's `mod.rs` and one of its files that the
/// splits of model/, reference/, format/, report/ and sim/ left (each file
/// uses an item its parent defines while the parent re-exports it). Each is
/// to be broken by moving the shared item into a file of its own; no other
/// cycle is allowed.
const KNOWN_CYCLES: &[&str] = &[
    "model::params -> model::alignment -> model::params",
    "model::covariate -> model::drift -> model::covariate",
    "reference -> reference::wmm -> reference",
    "format::file -> format::fitted -> format::file",
    "format::export::code -> format::export -> format::export::code",
    "report::plot -> report::plot::quality -> report::plot",
    "report -> report::models -> report",
    "sim::simulate -> sim::simulate::turntable -> sim::simulate",
];

#[test]
fn the_file_checker_finds_cycles_through_any_path_form() {
    let file = |m: &str, text: &str| {
        let module: Vec<String> = m.split("::").map(String::from).collect();
        (module, text.to_string())
    };
    let tree = |x: &str, y: &str, z: &str| {
        vec![
            file("a", "pub mod x;\nmod y;\npub use x::X;\n"),
            file("a::x", x),
            file("a::y", y),
            file("a::z", z),
            file("b", "use crate::a::X;\n"),
        ]
    };
    // A tree: x uses y, y uses z, z nothing; b through the facade.
    let ok = tree(
        "use super::y::Y;\n",
        "use crate::a::{z::{self, Z}};\n",
        "#[cfg(test)]\nmod tests { use crate::a::x; }\n",
    );
    assert_eq!(file_cycles(&ok), Vec::<String>::new());
    // z back to x by an inline path.
    let bad = tree(
        "use super::y::Y;\n",
        "use crate::a::{z::{self, Z}};\n",
        "fn f() { super::x::g(); }\n",
    );
    assert_eq!(file_cycles(&bad), ["a::x -> a::y -> a::z -> a::x"]);
    // Code after a test module's declaration is checked.
    let declared = vec![
        file("a", "#[cfg(test)]\nmod tests;\nuse crate::a::x::X;\n"),
        file("a::x", "use crate::a::Y;\n"),
    ];
    assert_eq!(file_cycles(&declared), ["a -> a::x -> a"]);
    // A child through its parent's re-export: x -> a (facade) -> x.
    let facade = tree("use crate::a::X;\n", "", "");
    assert_eq!(file_cycles(&facade), ["a -> a::x -> a"]);
    // Two files naming each other in grouped imports.
    let grouped = tree("use crate::{a::y::{Y, W}};\n", "use crate::a::x::*;\n", "");
    assert_eq!(file_cycles(&grouped), ["a::x -> a::y -> a::x"]);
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
