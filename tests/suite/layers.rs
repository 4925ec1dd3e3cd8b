//! The layer table of ARCHITECTURE.md holds: every `crate::` path under `src/` points to
//! a module on a lower (or the same) layer, and every module is in the table.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Module → layer number, from the table rows `| N | `module` | … |`.
fn layer_table() -> BTreeMap<String, u32> {
    let text = std::fs::read_to_string(root().join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    let mut layers = BTreeMap::new();
    for line in text.lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells.len() < 4 {
            continue;
        }
        let (Ok(layer), Some(module)) =
            (cells[1].parse::<u32>(), cells[2].strip_prefix('`').and_then(|m| m.strip_suffix('`')))
        else {
            continue;
        };
        assert!(layers.insert(module.to_string(), layer).is_none(), "{module} is listed twice");
    }
    layers
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The top-level module a file belongs to (`cli` for the binary's files).
fn module_of(file: &Path) -> String {
    let relative = file.strip_prefix(root().join("src")).unwrap();
    let first = relative.components().next().unwrap().as_os_str().to_string_lossy().into_owned();
    match first.as_str() {
        "main.rs" | "cli" => "cli".to_string(),
        name => name.trim_end_matches(".rs").to_string(),
    }
}

/// Every top-level module named by a `crate::` path in `text`, including those inside
/// `use crate::{a::…, b::…}` groups.
fn referenced_modules(text: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut rest = text;
    while let Some(at) = rest.find("crate::") {
        rest = &rest[at + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // The group ends at its matching brace.
            let mut level = 1;
            let end = group
                .char_indices()
                .find(|&(_, c)| {
                    level += match c {
                        '{' => 1,
                        '}' => -1,
                        _ => 0,
                    };
                    level == 0
                })
                .map_or(group.len(), |(i, _)| i);
            // Top-level names of the group: the first segment of each comma-separated path
            // at nesting depth 0.
            let (mut depth, mut start) = (0, 0);
            let body = &group[..end];
            for (i, c) in body.char_indices().chain([(body.len(), ',')]) {
                match c {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        let item = body[start..i].trim();
                        let name: String = item.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                        if !name.is_empty() {
                            found.push(name);
                        }
                        start = i + 1;
                    }
                    _ => {}
                }
            }
        } else {
            let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            found.push(name);
        }
    }
    found
}

/// Library code only: comments dropped (a doc comment may name any module).
fn code_of(text: &str) -> String {
    text.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n")
}

#[test]
fn no_module_depends_on_a_higher_layer() {
    let layers = layer_table();
    assert!(layers.len() >= 20, "the layer table was not found: {layers:?}");
    let mut files = Vec::new();
    rust_files(&root().join("src"), &mut files);
    files.sort();
    // lib.rs only declares the modules.
    files.retain(|f| !f.ends_with("src/lib.rs"));
    let mut upward = Vec::new();
    for file in &files {
        let module = module_of(file);
        let Some(&own) = layers.get(&module) else {
            panic!("{} belongs to module `{module}`, which ARCHITECTURE.md does not list", file.display());
        };
        let text = code_of(&std::fs::read_to_string(file).unwrap());
        for target in referenced_modules(&text) {
            if target == module || target == "self" || target == "super" {
                continue;
            }
            match layers.get(&target) {
                None => panic!("{} uses crate::{target}, which ARCHITECTURE.md does not list", file.display()),
                Some(&layer) if layer > own => upward.push(format!(
                    "{} ({module}, layer {own}) uses crate::{target} (layer {layer})",
                    file.strip_prefix(root()).unwrap().display()
                )),
                Some(_) => {}
            }
        }
    }
    assert!(upward.is_empty(), "edges pointing up the layer table:\n{}", upward.join("\n"));
}

#[test]
fn every_library_module_is_in_the_table() {
    let layers = layer_table();
    let lib = std::fs::read_to_string(root().join("src/lib.rs")).unwrap();
    for line in lib.lines() {
        if let Some(name) = line.strip_prefix("pub mod ").and_then(|l| l.strip_suffix(';')) {
            assert!(layers.contains_key(name), "module `{name}` of lib.rs is not in ARCHITECTURE.md's layer table");
        }
    }
}

#[test]
fn the_edge_finder_sees_grouped_and_inline_paths() {
    let found = referenced_modules("use crate::{a::B, c::{d, e}};\nlet x = crate::f::g();");
    assert_eq!(found, ["a", "c", "f"]);
}
