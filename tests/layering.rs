//! Data flows one way: reads the `src/` tree and fails when a module of a
//! lower layer names a higher one, or when the files of one layer import
//! each other in a cycle.
//!
//! The layers, lowest first ([`LAYERS`]): `error`; `random`; `kernels`; `scene`;
//! `io`; `nets`; `crossing`; `eval`; `ros2`; `cli`. A file may name (by
//! `use crate::X`, a `crate::X::` path, a `use` relative to its own module
//! or, in the command line, a `streetcross::X` path, outside comments and
//! strings) only its own layer and those before it. `lib.rs` and `main.rs`, which declare the layers, are exempt.
//!
//! Cycles are checked between the files of every layer ([`CYCLE_CHECKED`]).
//! A name re-exported by a module (`pub use parallel::ThreadPool`
//! in `kernels/mod.rs`) counts as the module that defines it, so naming
//! `crate::kernels::ThreadPool` is an edge to `kernels/parallel.rs`.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

/// The layers, lowest first: each may use only itself and those before it.
const LAYERS: [&str; 10] = [
    "error", "random", "kernels", "scene", "io", "nets", "crossing", "eval", "ros2", "cli",
];

/// The layers whose files must not import each other in a cycle: all.
const CYCLE_CHECKED: [&str; 10] = LAYERS;

/// One source file: its module path (`["io", "weights"]`) and its code
/// with comments, strings and character literals blanked.
struct SourceFile {
    path: PathBuf,
    module: Vec<String>,
    code: String,
}

fn src_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// Every `.rs` file under `dir`, sorted.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// The module path of a file below `src/` (`io/mod.rs` is `io`).
fn module_of(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().unwrap();
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" {
        parts.push(stem.to_owned());
    }
    parts
}

/// `text` with every comment, string literal and character literal
/// replaced by spaces (newlines kept), so that only code is searched.
fn strip(text: &str) -> String {
    let b: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let blank = |out: &mut String, c: char| out.push(if c == '\n' { '\n' } else { ' ' });
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        let next = b.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < b.len() && b[i] != '\n' {
                blank(&mut out, b[i]);
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0;
            while i < b.len() {
                if b[i] == '/' && b.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if b[i] == '*' && b.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    blank(&mut out, b[i]);
                    i += 1;
                }
            }
        } else if c == 'r'
            && (next == Some('"') || next == Some('#'))
            && !b[..i]
                .last()
                .is_some_and(|p| p.is_alphanumeric() || *p == '_')
        {
            // A raw string r"..." or r#"..."#.
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            let closed = |k: usize| b[k] == '"' && (1..=hashes).all(|h| b.get(k + h) == Some(&'#'));
            while j < b.len() && !closed(j) {
                j += 1;
            }
            let end = (j + 1 + hashes).min(b.len());
            for &ch in &b[i..end] {
                blank(&mut out, ch);
            }
            i = end;
        } else if c == '"' {
            blank(&mut out, c);
            i += 1;
            while i < b.len() && b[i] != '"' {
                if b[i] == '\\' {
                    blank(&mut out, b[i]);
                    i += 1;
                }
                if i < b.len() {
                    blank(&mut out, b[i]);
                    i += 1;
                }
            }
            if i < b.len() {
                blank(&mut out, b[i]);
                i += 1;
            }
        } else if c == '\'' {
            // A character literal ('x', '\n', '\u{..}'), else a lifetime.
            let end = if next == Some('\\') {
                (i + 3..b.len()).find(|&k| b[k] == '\'')
            } else if b.get(i + 2) == Some(&'\'') {
                Some(i + 2)
            } else {
                None
            };
            match end {
                Some(e) => {
                    for &ch in &b[i..=e] {
                        blank(&mut out, ch);
                    }
                    i = e + 1;
                }
                None => {
                    out.push(c);
                    i += 1;
                }
            }
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

fn read_tree() -> Vec<SourceFile> {
    let src = src_dir();
    let mut paths = Vec::new();
    rust_files(&src, &mut paths);
    paths
        .into_iter()
        .map(|path| {
            let rel = path.strip_prefix(&src).unwrap().to_path_buf();
            let text = fs::read_to_string(&path).unwrap();
            SourceFile {
                module: module_of(&rel),
                code: strip(&text),
                path: rel,
            }
        })
        .collect()
}

/// The paths a `use` tree names, expanded: `a::{b, c::{d, e}}` gives
/// `a::b`, `a::c::d` and `a::c::e` (`self` in a group is its prefix).
fn expand_use(tree: &str) -> Vec<Vec<String>> {
    let tree: String = tree
        .chars()
        .map(|c| if c.is_whitespace() { ' ' } else { c })
        .collect();
    let mut out = Vec::new();
    expand_into(&tree, &mut Vec::new(), &mut out);
    out
}

fn expand_into(tree: &str, prefix: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    if let Some(open) = tree.find('{') {
        let head = &tree[..open];
        let body = &tree[open + 1..tree.rfind('}').unwrap_or(tree.len())];
        let segs: Vec<String> = head
            .split("::")
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(String::from)
            .collect();
        let n = prefix.len();
        prefix.extend(segs);
        // Split the body on top-level commas.
        let (mut depth, mut start) = (0, 0);
        let bytes: Vec<char> = body.chars().collect();
        let mut items = Vec::new();
        for (k, &ch) in bytes.iter().enumerate() {
            match ch {
                '{' => depth += 1,
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    items.push(bytes[start..k].iter().collect::<String>());
                    start = k + 1;
                }
                _ => {}
            }
        }
        items.push(bytes[start..].iter().collect());
        for item in items.iter().filter(|s| !s.trim().is_empty()) {
            expand_into(item, prefix, out);
        }
        prefix.truncate(n);
    } else {
        let path = tree.split(" as ").next().unwrap_or(tree);
        let mut full = prefix.clone();
        for seg in path.split("::").map(str::trim).filter(|s| !s.is_empty()) {
            if seg != "self" {
                full.push(seg.to_owned());
            }
        }
        out.push(full);
    }
}

/// One path a file names: where (line) and the path, still relative
/// (`crate`, `super`, `self` or `streetcross` first).
struct Named {
    line: usize,
    /// The module the naming code is in (a file's inline `mod tests` too).
    from: Vec<String>,
    path: Vec<String>,
    /// Whether it is a `pub use` (a re-export).
    reexport: bool,
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Every path of `file` that starts with `crate`, `super`, `self` (in a
/// `use`) or `streetcross`: its `use` items expanded and the other
/// qualified paths of its code.
fn named_paths(file: &SourceFile) -> Vec<Named> {
    let code: Vec<char> = file.code.chars().collect();
    let mut out = Vec::new();
    // Inline modules (`mod tests {`): the module path at each brace depth.
    let mut stack: Vec<(usize, String)> = Vec::new();
    let mut depth = 0usize;
    let mut pending_mod: Option<String> = None;
    let mut line = 1;
    let mut i = 0;
    let word_at = |i: usize, w: &str| -> bool {
        let wc: Vec<char> = w.chars().collect();
        code.len() >= i + wc.len()
            && code[i..i + wc.len()] == wc[..]
            && (i == 0 || !(is_ident(code[i - 1]) || code[i - 1] == '$'))
            && !code.get(i + wc.len()).copied().is_some_and(is_ident)
    };
    let module_here = |stack: &Vec<(usize, String)>| {
        let mut m = file.module.clone();
        m.extend(stack.iter().map(|(_, n)| n.clone()));
        m
    };
    while i < code.len() {
        let c = code[i];
        if c == '\n' {
            line += 1;
        }
        if c == '{' {
            depth += 1;
            if let Some(name) = pending_mod.take() {
                stack.push((depth, name));
            }
            i += 1;
            continue;
        }
        if c == '}' {
            if stack.last().is_some_and(|(d, _)| *d == depth) {
                stack.pop();
            }
            depth = depth.saturating_sub(1);
            i += 1;
            continue;
        }
        if c == ';' {
            pending_mod = None;
        }
        if word_at(i, "mod") {
            let rest: String = code[i + 3..].iter().take(80).collect();
            let name: String = rest
                .trim_start()
                .chars()
                .take_while(|&ch| is_ident(ch))
                .collect();
            if !name.is_empty() {
                pending_mod = Some(name);
            }
            i += 3;
            continue;
        }
        if word_at(i, "use") {
            let end = (i..code.len())
                .find(|&k| code[k] == ';')
                .unwrap_or(code.len());
            let tree: String = code[i + 3..end].iter().collect();
            let before: String = code[i.saturating_sub(12)..i].iter().collect();
            let reexport = before.trim_end().ends_with("pub") || before.contains("pub(");
            // Every path: one starting with a child module's name
            // (`use prob::Forecast`) is resolved against the files later.
            for path in expand_use(&tree) {
                out.push(Named {
                    line,
                    from: module_here(&stack),
                    path,
                    reexport,
                });
            }
            line += code[i..end].iter().filter(|&&ch| ch == '\n').count();
            i = end;
            continue;
        }
        let starts = ["crate", "super", "streetcross"];
        if let Some(w) = starts.iter().find(|w| word_at(i, w)) {
            let mut j = i + w.len();
            let mut path = vec![w.to_string()];
            while code.get(j) == Some(&':') && code.get(j + 1) == Some(&':') {
                let seg: String = code[j + 2..]
                    .iter()
                    .take_while(|&&ch| is_ident(ch))
                    .collect();
                if seg.is_empty() {
                    break;
                }
                j += 2 + seg.len();
                path.push(seg);
            }
            if path.len() > 1 {
                out.push(Named {
                    line,
                    from: module_here(&stack),
                    path,
                    reexport: false,
                });
            }
            i = j;
            continue;
        }
        i += 1;
    }
    out
}

/// The absolute path (from the crate root) of `named`, or `None` for one
/// that leaves the crate. A path starting with another name is relative
/// to the naming module when that names one of `files`.
fn absolute(named: &Named, files: &BTreeSet<Vec<String>>) -> Option<Vec<String>> {
    let mut segs = named.path.iter();
    let mut base: Vec<String> = match segs.next().map(String::as_str) {
        Some("crate" | "streetcross") => Vec::new(),
        Some("self") => named.from.clone(),
        Some("super") => {
            let mut b = named.from.clone();
            b.pop()?;
            b
        }
        Some(child) => {
            let mut b = named.from.clone();
            b.push(child.to_owned());
            if !files.contains(&b) {
                return None;
            }
            b
        }
        None => return None,
    };
    for s in segs {
        if s == "super" {
            base.pop()?;
        } else {
            base.push(s.clone());
        }
    }
    Some(base)
}

/// The file module a path lands in: its longest prefix that is a file,
/// following re-exports (`kernels::ThreadPool` -> `kernels::parallel`).
fn target_file(
    path: &[String],
    files: &BTreeSet<Vec<String>>,
    reexports: &BTreeMap<(Vec<String>, String), Vec<String>>,
    hops: usize,
) -> Option<Vec<String>> {
    let n = (0..=path.len())
        .rev()
        .find(|&n| files.contains(&path[..n]))?;
    let module = path[..n].to_vec();
    if hops < 8
        && let Some(next) = path.get(n)
        && let Some(target) = reexports.get(&(module.clone(), next.clone()))
    {
        let mut p = target.clone();
        p.extend_from_slice(&path[n + 1..]);
        return target_file(&p, files, reexports, hops + 1).or(Some(module));
    }
    Some(module)
}

fn layer_of(module: &[String]) -> Option<usize> {
    let top = module.first()?;
    LAYERS.iter().position(|l| l == top)
}

/// The import graph: for every file module, the file modules it names,
/// each with the first line that names it.
type Graph = BTreeMap<Vec<String>, BTreeMap<Vec<String>, usize>>;

fn graph(tree: &[SourceFile]) -> (Graph, Vec<String>) {
    let files: BTreeSet<Vec<String>> = tree.iter().map(|f| f.module.clone()).collect();
    let mut reexports = BTreeMap::new();
    let mut named_all = Vec::new();
    for f in tree {
        let named = named_paths(f);
        for n in &named {
            if n.reexport
                && let (Some(abs), Some(last)) = (absolute(n, &files), n.path.last())
            {
                reexports.insert((f.module.clone(), last.clone()), abs);
            }
        }
        named_all.push(named);
    }
    let mut g: Graph = BTreeMap::new();
    let mut violations = Vec::new();
    for (f, named) in tree.iter().zip(&named_all) {
        let exempt = f.module.is_empty() || f.module == ["main"] || f.module == ["lib"];
        let own = layer_of(&f.module);
        for n in named {
            let Some(abs) = absolute(n, &files) else {
                continue;
            };
            // `streetcross::` names the library only from the binary's files.
            if n.path[0] == "streetcross" && own != layer_of(&["cli".into()]) {
                continue;
            }
            if !exempt
                && let (Some(own), Some(target)) = (own, layer_of(&abs))
                && target > own
            {
                violations.push(format!(
                    "src/{} line {}: layer {} names {} of the higher layer {}",
                    f.path.display(),
                    n.line,
                    LAYERS[own],
                    abs.join("::"),
                    LAYERS[target]
                ));
            }
            if let Some(t) = target_file(&abs, &files, &reexports, 0)
                && t != f.module
                && !t.is_empty()
            {
                g.entry(f.module.clone())
                    .or_default()
                    .entry(t)
                    .or_insert(n.line);
            }
        }
    }
    (g, violations)
}

/// The first cycle among the file modules of `layer`, as the modules in
/// order, if there is one.
fn cycle_in(g: &Graph, layer: &str) -> Option<Vec<Vec<String>>> {
    let in_layer = |m: &Vec<String>| m.first().is_some_and(|t| t == layer);
    // 0 unvisited, 1 on the stack, 2 done.
    let mut state: BTreeMap<Vec<String>, u8> = BTreeMap::new();
    fn visit(
        m: &Vec<String>,
        g: &Graph,
        in_layer: &dyn Fn(&Vec<String>) -> bool,
        state: &mut BTreeMap<Vec<String>, u8>,
        stack: &mut Vec<Vec<String>>,
    ) -> Option<Vec<Vec<String>>> {
        state.insert(m.clone(), 1);
        stack.push(m.clone());
        for next in g.get(m).into_iter().flat_map(|e| e.keys()) {
            if !in_layer(next) {
                continue;
            }
            match state.get(next).copied().unwrap_or(0) {
                1 => {
                    let from = stack.iter().position(|s| s == next).unwrap();
                    let mut cycle = stack[from..].to_vec();
                    cycle.push(next.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(next, g, in_layer, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(m.clone(), 2);
        None
    }
    for m in g.keys().filter(|m| in_layer(m)) {
        if state.get(m).copied().unwrap_or(0) == 0
            && let Some(c) = visit(m, g, &in_layer, &mut state, &mut Vec::new())
        {
            return Some(c);
        }
    }
    None
}

#[test]
fn no_layer_names_a_higher_one() {
    let tree = read_tree();
    assert!(tree.len() > 40, "read {} files", tree.len());
    for f in &tree {
        let top = f.module.first().map(String::as_str).unwrap_or("");
        assert!(
            f.module.is_empty() || ["lib", "main"].contains(&top) || LAYERS.contains(&top),
            "src/{} is in no layer: add its module to LAYERS",
            f.path.display()
        );
    }
    let (_, violations) = graph(&tree);
    assert!(violations.is_empty(), "{}", violations.join("\n"));
}

#[test]
fn no_import_cycle_within_a_layer() {
    let tree = read_tree();
    let (g, _) = graph(&tree);
    let mut cycles = Vec::new();
    for layer in CYCLE_CHECKED {
        if let Some(c) = cycle_in(&g, layer) {
            let steps: Vec<String> = c
                .windows(2)
                .map(|w| format!("{} (line {})", w[0].join("::"), g[&w[0]][&w[1]]))
                .collect();
            cycles.push(format!(
                "layer {layer}: {} -> {}",
                steps.join(" -> "),
                c[c.len() - 1].join("::")
            ));
        }
    }
    assert!(cycles.is_empty(), "{}", cycles.join("\n"));
}

/// The checks themselves, on made-up code.
#[test]
fn the_checks_see_code_not_comments() {
    let code = strip(
        "// use crate::nets::x;\n/* crate::cli::y */ let s = \"crate::eval::z\";\n\
         let c = '\"'; use crate::io::{tracks::{A, B}, weights};\nfn f<'a>() {}\n",
    );
    let file = SourceFile {
        path: "scene/x.rs".into(),
        module: vec!["scene".into(), "x".into()],
        code,
    };
    let files = BTreeSet::new();
    let named: Vec<Vec<String>> = named_paths(&file)
        .iter()
        .filter_map(|n| absolute(n, &files))
        .collect();
    let want: Vec<Vec<String>> = [
        ["io", "tracks", "A"],
        ["io", "tracks", "B"],
        ["io", "weights", ""],
    ]
    .iter()
    .map(|p| {
        p.iter()
            .filter(|s| !s.is_empty())
            .map(|s| s.to_string())
            .collect()
    })
    .collect();
    assert_eq!(named, want);

    let tree = vec![
        SourceFile {
            path: "io/a.rs".into(),
            module: vec!["io".into(), "a".into()],
            code: "use super::b::X;\n".into(),
        },
        SourceFile {
            path: "io/b.rs".into(),
            module: vec!["io".into(), "b".into()],
            code: "fn f() -> crate::io::a::Y { Y }\nuse crate::nets::Z;\n".into(),
        },
        SourceFile {
            path: "nets/mod.rs".into(),
            module: vec!["nets".into()],
            code: String::new(),
        },
    ];
    let (g, violations) = graph(&tree);
    assert_eq!(
        violations,
        ["src/io/b.rs line 2: layer io names nets::Z of the higher layer nets"]
    );
    assert!(cycle_in(&g, "io").is_some());
    assert!(cycle_in(&g, "nets").is_none());
}
