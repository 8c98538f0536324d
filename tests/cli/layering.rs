//! The import direction of the library's layers, read from the source.
//!
//! From the top: `bin -> commands -> sim -> train | infer -> data | render ->
//! nn | raster -> ops -> gpu -> io -> vocab | limits -> error`. A module may
//! import any layer below its own; layers of one rank (`train` and `infer`,
//! `data` and `render`, `nn` and `raster`, `vocab` and `limits`) do not import
//! each other. Every `crate::X` path (in `use` lines, groups and inline paths)
//! and every `super::` chain that climbs to the crate root is mapped to its
//! layer; each upward or sideways edge fails with its file and line unless
//! [`ALLOWED`] lists it with a reason. Circles between the files of one layer
//! (A names B and B names A, through `super::` or `crate::<layer>::`) fail
//! unless [`CIRCLES`] lists them.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Layers and their rank (higher imports lower).
const LAYERS: &[(&str, u32)] = &[
    ("error", 0),
    ("vocab", 1),
    ("limits", 1),
    ("io", 2),
    ("gpu", 3),
    ("ops", 4),
    ("nn", 5),
    // The z-buffer of partial views runs on `gpu`; data renders views with it.
    ("raster", 5),
    ("data", 6),
    ("render", 6),
    ("train", 7),
    ("infer", 7),
    // Task success by physics runs inference on rebuilt scenes: it uses `infer`
    // and `data`, and only `commands` uses it.
    ("sim", 8),
    ("commands", 9),
    ("bin", 10),
];

/// Items of the crate root (`lib.rs` re-exports) and the layer defining them.
const ROOT_ITEMS: &[(&str, &str)] = &[("Error", "error"), ("Result", "error")];

/// Upward or sideways edges kept on purpose: (file, target layer, why).
const ALLOWED: &[(&str, &str, &str)] = &[(
    "src/infer/run.rs",
    "train",
    "inference loads a train::checkpoint::Checkpoint, which embeds the TrainConfig; moving both below infer would drag the training config into nn",
)];

/// File circles inside one layer kept on purpose: (layer, files sorted, why).
const CIRCLES: &[(&str, &[&str], &str)] = &[
    (
        "io",
        &["cloud", "pcd"],
        "cloud dispatches to the PCD reader, which fills cloud's PointCloud",
    ),
    (
        "data",
        &["config", "generate", "objects", "scene", "shard", "states"],
        "the generation pipeline and its config name each other's types; splitting it is a larger move",
    ),
    (
        "commands",
        &["bench", "bench_network"],
        "bench runs the network cases, which report in bench's BenchCase",
    ),
];

fn rank(layer: &str) -> Option<u32> {
    LAYERS.iter().find(|(l, _)| *l == layer).map(|&(_, r)| r)
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    Path,
    Open,
    Close,
    Comma,
    Semi,
    Dollar,
    Other,
}

/// Tokens of Rust source with their 1-based lines; comments, string and char
/// literals are dropped, so a path quoted in a doc comment or a message is not
/// an import.
fn tokens(src: &str) -> Vec<(usize, Tok)> {
    let c: Vec<char> = src.chars().collect();
    let mut out = Vec::new();
    let (mut i, mut line) = (0, 1);
    let ident = |ch: char| ch.is_alphanumeric() || ch == '_';
    // Skips a string body from just after its opening quote; `hashes` closes a raw one.
    let skip_string = |i: &mut usize, line: &mut usize, raw: Option<usize>| {
        while *i < c.len() {
            match c[*i] {
                '\n' => *line += 1,
                '\\' if raw.is_none() => {
                    if c.get(*i + 1) == Some(&'\n') {
                        *line += 1;
                    }
                    *i += 1;
                }
                '"' => {
                    let n = raw.unwrap_or(0);
                    if (1..=n).all(|k| c.get(*i + k) == Some(&'#')) {
                        *i += 1 + n;
                        return;
                    }
                }
                _ => {}
            }
            *i += 1;
        }
    };
    while i < c.len() {
        let ch = c[i];
        let next = c.get(i + 1).copied();
        if ch == '\n' {
            line += 1;
            i += 1;
        } else if ch.is_whitespace() {
            i += 1;
        } else if ch == '/' && next == Some('/') {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if ch == '/' && next == Some('*') {
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    if c[i] == '\n' {
                        line += 1;
                    }
                    i += 1;
                }
            }
        } else if ch == '"' {
            i += 1;
            skip_string(&mut i, &mut line, None);
        } else if ch == '\'' {
            // A char literal ('x', '\n', '{'); anything else is a lifetime.
            if next == Some('\\') {
                i += 3;
                while i < c.len() && c[i] != '\'' {
                    i += 1;
                }
                i += 1;
            } else if c.get(i + 2) == Some(&'\'') {
                i += 3;
            } else {
                i += 1;
            }
        } else if ident(ch) {
            let start = i;
            while i < c.len() && ident(c[i]) {
                i += 1;
            }
            let word: String = c[start..i].iter().collect();
            // Raw and byte strings: r"..", r#".."#, b"..", br#".."#.
            let hashes = c[i..].iter().take_while(|&&h| h == '#').count();
            if (word == "r" || word == "br") && c.get(i + hashes) == Some(&'"') {
                i += hashes + 1;
                skip_string(&mut i, &mut line, Some(hashes));
            } else if word == "b" && c.get(i) == Some(&'"') {
                i += 1;
                skip_string(&mut i, &mut line, None);
            } else if word == "b" && c.get(i) == Some(&'\'') {
                // A byte literal: the char rule above skips it next.
            } else {
                out.push((line, Tok::Ident(word)));
            }
        } else {
            let tok = match ch {
                ':' if next == Some(':') => {
                    i += 1;
                    Tok::Path
                }
                '{' => Tok::Open,
                '}' => Tok::Close,
                ',' => Tok::Comma,
                ';' => Tok::Semi,
                '$' => Tok::Dollar,
                _ => Tok::Other,
            };
            out.push((line, tok));
            i += 1;
        }
    }
    out
}

/// Reads the path at `toks[*i..]` (segments separated by `::`, optionally ending
/// in a `{..}` group) and pushes every full path it names onto `out`.
fn read_path(
    toks: &[(usize, Tok)],
    i: &mut usize,
    prefix: Vec<String>,
    out: &mut Vec<Vec<String>>,
) {
    let mut path = prefix;
    loop {
        match toks.get(*i).map(|t| &t.1) {
            Some(Tok::Ident(s)) => {
                path.push(s.clone());
                *i += 1;
            }
            Some(Tok::Open) => {
                *i += 1;
                loop {
                    match toks.get(*i).map(|t| &t.1) {
                        Some(Tok::Close) => {
                            *i += 1;
                            return;
                        }
                        Some(Tok::Comma) => *i += 1,
                        None => return,
                        Some(Tok::Ident(_)) | Some(Tok::Open) => {
                            read_path(toks, i, path.clone(), out)
                        }
                        Some(_) => *i += 1,
                    }
                }
            }
            _ => break,
        }
        if toks.get(*i).map(|t| &t.1) == Some(&Tok::Path) {
            *i += 1;
        } else {
            break;
        }
    }
    out.push(path);
}

/// One reference to another module: the line and the path from the crate root.
#[derive(Debug, Clone, PartialEq)]
struct Reference {
    line: usize,
    path: Vec<String>,
}

/// Every `crate::..` path (also `$crate::`) and every `super::` chain of a file,
/// resolved against `module` (the file's path below the crate root, e.g.
/// `["data", "scene"]`), inline `mod x { .. }` blocks included.
fn references(src: &str, module: &[String]) -> Vec<Reference> {
    let toks = tokens(src);
    let mut out = Vec::new();
    let mut inline: Vec<(String, usize)> = Vec::new();
    let mut depth = 0usize;
    let mut i = 0;
    let ident = |k: usize| match toks.get(k) {
        Some((_, Tok::Ident(s))) => Some(s.as_str()),
        _ => None,
    };
    let is = |k: usize, t: Tok| toks.get(k).map(|x| &x.1) == Some(&t);
    while i < toks.len() {
        let line = toks[i].0;
        match &toks[i].1 {
            Tok::Open => depth += 1,
            Tok::Close => {
                depth = depth.saturating_sub(1);
                if inline.last().is_some_and(|(_, d)| *d == depth) {
                    inline.pop();
                }
            }
            Tok::Ident(w) if w == "mod" => {
                if let (Some(name), true) = (ident(i + 1), is(i + 2, Tok::Open)) {
                    inline.push((name.to_string(), depth));
                    depth += 1;
                    i += 3;
                    continue;
                }
            }
            Tok::Ident(w) if (w == "crate" || w == "super") && is(i + 1, Tok::Path) => {
                // Only the start of a path: not `a::super`.
                let after_path = i > 0 && is(i - 1, Tok::Path);
                if !after_path {
                    let mut here: Vec<String> = module.to_vec();
                    here.extend(inline.iter().map(|(n, _)| n.clone()));
                    let mut base = Vec::new();
                    let mut ok = true;
                    if w == "crate" {
                        i += 2;
                    } else {
                        while ident(i) == Some("super") && is(i + 1, Tok::Path) {
                            ok &= here.pop().is_some();
                            i += 2;
                        }
                        base = here;
                    }
                    let mut paths = Vec::new();
                    read_path(&toks, &mut i, base, &mut paths);
                    if ok {
                        out.extend(paths.into_iter().map(|path| Reference { line, path }));
                    }
                    continue;
                }
            }
            _ => {}
        }
        i += 1;
    }
    out
}

/// The layer a crate-root path lands in, or `None` for an unknown root item.
fn target_layer(path: &[String]) -> Option<&str> {
    let first = path.first()?.as_str();
    if rank(first).is_some() {
        return Some(LAYERS.iter().find(|(l, _)| *l == first)?.0);
    }
    ROOT_ITEMS
        .iter()
        .find(|(i, _)| *i == first)
        .map(|&(_, l)| l)
}

/// Why an edge from `from` to `to` breaks the layering, if it does.
fn violation(from: &str, to: &str) -> Option<String> {
    let (a, b) = (rank(from)?, rank(to)?);
    if from == to || b < a {
        return None;
    }
    Some(if a == b {
        format!("{from} and {to} are peers and must not import each other")
    } else {
        format!("{from} sits below {to}")
    })
}

/// Problems with the references of one file (`rel` relative to the repository,
/// `layer` its layer), skipping the allowed edges.
fn check_file(
    rel: &str,
    layer: &str,
    refs: &[Reference],
    allowed: &[(&str, &str, &str)],
) -> Vec<String> {
    let mut problems = Vec::new();
    for r in refs {
        let shown = format!("crate::{}", r.path.join("::"));
        match target_layer(&r.path) {
            None if r.path.is_empty() => {}
            None => problems.push(format!(
                "{rel}:{}: `{shown}` names `{}`, which is no layer: add it to LAYERS or ROOT_ITEMS of tests/layering.rs",
                r.line, r.path[0]
            )),
            Some(to) => {
                if let Some(why) = violation(layer, to) {
                    if !allowed.iter().any(|(f, t, _)| *f == rel && *t == to) {
                        problems.push(format!(
                            "{rel}:{}: {layer} imports {to} (`{shown}`): {why}; move the item down or list the edge in ALLOWED with a reason",
                            r.line
                        ));
                    }
                }
            }
        }
    }
    problems
}

/// The library's source files with their layer and module path, files in
/// folders below a layer's folder (`src/nn/model/sa.rs`) included.
fn sources(root: &Path) -> Vec<(PathBuf, String, Vec<String>)> {
    fn walk(dir: &Path, module: &[String], files: &mut Vec<(PathBuf, String, Vec<String>)>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for path in entries {
            let stem = path.file_stem().unwrap().to_string_lossy().to_string();
            let mut inner = module.to_vec();
            if path.is_dir() {
                inner.push(stem);
                walk(&path, &inner, files);
            } else if path.extension().is_some_and(|e| e == "rs") {
                if stem != "mod" {
                    inner.push(stem);
                }
                files.push((path, module[0].clone(), inner));
            }
        }
    }
    let mut files = Vec::new();
    for entry in std::fs::read_dir(root.join("src")).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        if path.is_dir() {
            walk(&path, std::slice::from_ref(&name), &mut files);
        } else if path.extension().is_some_and(|e| e == "rs") && name != "lib" {
            files.push((path, name.clone(), vec![name]));
        }
    }
    files.sort();
    files
}

/// Sets of files of one layer that reach each other by their references.
fn circles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    let reach = |from: &str| {
        let mut seen = BTreeSet::new();
        let mut todo = vec![from.to_string()];
        while let Some(x) = todo.pop() {
            for y in edges.get(&x).into_iter().flatten() {
                if seen.insert(y.clone()) {
                    todo.push(y.clone());
                }
            }
        }
        seen
    };
    let mut found: BTreeSet<Vec<String>> = BTreeSet::new();
    for a in edges.keys() {
        let from_a = reach(a);
        if from_a.contains(a) {
            let circle: Vec<String> = from_a
                .iter()
                .filter(|b| reach(b).contains(a))
                .cloned()
                .collect();
            found.insert(circle);
        }
    }
    found.into_iter().collect()
}

#[test]
fn no_module_imports_a_layer_above_its_own() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut problems = Vec::new();
    let mut used_allowances = BTreeSet::new();
    let mut seen_layers = BTreeSet::new();
    for (file, layer, module) in sources(root) {
        let rel = file
            .strip_prefix(root)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        let src = std::fs::read_to_string(&file).unwrap();
        if rank(&layer).is_none() {
            problems.push(format!(
                "{rel}: layer `{layer}` is not in LAYERS of tests/layering.rs"
            ));
            continue;
        }
        seen_layers.insert(layer.clone());
        let refs = references(&src, &module);
        problems.extend(check_file(&rel, &layer, &refs, ALLOWED));
        for r in &refs {
            if let Some(to) = target_layer(&r.path) {
                if violation(&layer, to).is_some() {
                    used_allowances.insert((rel.clone(), to.to_string()));
                }
            }
        }
    }
    for (file, to, _) in ALLOWED {
        if !used_allowances.contains(&(file.to_string(), to.to_string())) {
            problems.push(format!(
                "ALLOWED lists {file} -> {to}, which the code no longer imports: remove it"
            ));
        }
    }
    assert!(
        seen_layers.len() > 10,
        "found only {seen_layers:?} under src/"
    );
    assert!(problems.is_empty(), "layering:\n{}", problems.join("\n"));
}

#[test]
fn no_new_file_circles_inside_a_layer() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut by_layer: BTreeMap<String, BTreeMap<String, BTreeSet<String>>> = BTreeMap::new();
    let files = sources(root);
    let names: BTreeSet<(String, String)> = files
        .iter()
        .filter(|(_, _, m)| m.len() == 2)
        .map(|(_, l, m)| (l.clone(), m[1].clone()))
        .collect();
    for (file, layer, module) in &files {
        // mod.rs declares and re-exports every file of its layer.
        if module.len() != 2 {
            continue;
        }
        let src = std::fs::read_to_string(file).unwrap();
        let edges = by_layer.entry(layer.clone()).or_default();
        let from = edges.entry(module[1].clone()).or_default();
        for r in references(&src, module) {
            if r.path.len() >= 2
                && r.path[0] == *layer
                && r.path[1] != module[1]
                && names.contains(&(layer.clone(), r.path[1].clone()))
            {
                from.insert(r.path[1].clone());
            }
        }
    }
    let mut problems = Vec::new();
    let mut found = BTreeSet::new();
    for (layer, edges) in &by_layer {
        for circle in circles(edges) {
            found.insert((layer.clone(), circle.clone()));
            if !CIRCLES
                .iter()
                .any(|(l, files, _)| l == layer && files.iter().eq(circle.iter()))
            {
                problems.push(format!(
                    "src/{layer}/: files {circle:?} import each other; move the shared item into one of them or below, or list the circle in CIRCLES with a reason"
                ));
            }
        }
    }
    for (layer, files, _) in CIRCLES {
        let circle: Vec<String> = files.iter().map(|s| s.to_string()).collect();
        if !found.contains(&(layer.to_string(), circle)) {
            problems.push(format!(
                "CIRCLES lists src/{layer}/ {files:?}, which is no longer a circle: remove it"
            ));
        }
    }
    assert!(
        problems.is_empty(),
        "file circles:\n{}",
        problems.join("\n")
    );
}

fn module(path: &[&str]) -> Vec<String> {
    path.iter().map(|s| s.to_string()).collect()
}

fn paths(src: &str, at: &[&str]) -> Vec<String> {
    references(src, &module(at))
        .into_iter()
        .map(|r| format!("{}:{}", r.line, r.path.join("::")))
        .collect()
}

#[test]
fn parser_reads_groups_inline_paths_and_super_chains() {
    let src = "use crate::{Error, data::{mesh::Mesh, scene}};\n\
               fn f() { let x = crate::infer::run(1); }\n\
               mod cpu {\n    fn g() { super::super::tensor::cpu::copy(); }\n}\n\
               use super::pairs::Pair;\n";
    assert_eq!(
        paths(src, &["ops", "group"]),
        [
            "1:Error",
            "1:data::mesh::Mesh",
            "1:data::scene",
            "2:infer::run",
            "4:ops::tensor::cpu::copy",
            "6:ops::pairs::Pair",
        ]
    );
    // mod.rs sits one level higher: its `super` is the crate root.
    assert_eq!(paths("use super::gpu::Gpu;", &["data"]), ["1:gpu::Gpu"]);
    // Comments, strings (raw ones too), chars and `pub(crate)` name no module.
    let quiet = "// use crate::train::X;\n/* crate::infer::Y */ let s = \"crate::sim::Z\";\n\
                 let r = r#\"crate::commands::W\"#; let c = '{'; pub(crate) fn h<'a>() {}\n";
    assert!(
        paths(quiet, &["io", "ply"]).is_empty(),
        "{:?}",
        paths(quiet, &["io", "ply"])
    );
    // `$crate` in a macro is a crate path too.
    assert_eq!(paths("$crate::train::X", &["nn", "model"]), ["1:train::X"]);
}

#[test]
fn checker_names_file_line_and_the_upward_edge() {
    let src = "use crate::gpu::Gpu;\nuse crate::nn::Model;\nuse crate::Error;\nuse crate::train::TrainConfig;\n";
    let refs = references(src, &module(&["ops", "mlp"]));
    let problems = check_file("src/ops/mlp.rs", "ops", &refs, &[]);
    assert_eq!(problems.len(), 2, "{problems:?}");
    assert!(
        problems[0].starts_with("src/ops/mlp.rs:2: ops imports nn (`crate::nn::Model`)"),
        "{}",
        problems[0]
    );
    assert!(
        problems[1].starts_with("src/ops/mlp.rs:4: ops imports train"),
        "{}",
        problems[1]
    );
    // Peers fail too, and an allowance silences exactly its file and layer.
    let peer = references("use crate::render::draw;", &module(&["data", "views"]));
    let p = check_file("src/data/views.rs", "data", &peer, &[]);
    assert!(
        p.len() == 1 && p[0].contains("data and render are peers"),
        "{p:?}"
    );
    assert!(check_file(
        "src/data/views.rs",
        "data",
        &peer,
        &[("src/data/views.rs", "render", "test")]
    )
    .is_empty());
    assert_eq!(
        check_file(
            "src/data/scan.rs",
            "data",
            &peer,
            &[("src/data/views.rs", "render", "test")]
        )
        .len(),
        1
    );
    // A bottom module importing anything above it fails; an unknown root item is named.
    let p = check_file(
        "src/error.rs",
        "error",
        &references("crate::io::ply::PlyError", &module(&["error"])),
        &[],
    );
    assert!(p.len() == 1 && p[0].contains("error imports io"), "{p:?}");
    let p = check_file(
        "src/gpu/mod.rs",
        "gpu",
        &references("use crate::helpers::X;", &module(&["gpu"])),
        &[],
    );
    assert!(
        p.len() == 1 && p[0].contains("`helpers`, which is no layer"),
        "{p:?}"
    );
}

#[test]
fn circles_are_found_and_chains_are_not() {
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut add = |a: &str, b: &str| {
        edges.entry(a.into()).or_default().insert(b.into());
    };
    add("a", "b");
    add("b", "c");
    add("c", "a");
    add("c", "d");
    add("e", "d");
    assert_eq!(circles(&edges), [module(&["a", "b", "c"])]);
}
