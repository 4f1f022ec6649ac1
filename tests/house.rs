//! The shape of the code, checked: no source file under `crates/*/src` is longer than
//! [`MAX_FILE_LINES`] lines and no function longer than [`MAX_FN_LINES`], so a file stays
//! readable in one sitting and a function on a screen or two.

use std::path::{Path, PathBuf};

const MAX_FILE_LINES: usize = 900;
const MAX_FN_LINES: usize = 100;

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ sits in the workspace root").to_path_buf()
}

/// Every `.rs` file under `crates/*/src`.
fn library_sources() -> Vec<PathBuf> {
    let mut files = Vec::new();
    let crates = workspace_root().join("crates");
    let mut stack: Vec<PathBuf> = std::fs::read_dir(&crates)
        .expect("read crates/")
        .map(|e| e.expect("entry").path().join("src"))
        .filter(|p| p.is_dir())
        .collect();
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("read a source folder") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                files.push(path);
            }
        }
    }
    files.sort();
    files
}

/// `(name, first line, length)` of every function with a body in `text`: from its `fn` line to
/// the closing brace at the same indentation (rustfmt's layout, which CI enforces).
fn functions(text: &str) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let trimmed = line.trim_start();
        let indent = &line[..line.len() - trimmed.len()];
        let Some(name) = fn_name(trimmed) else { continue };
        // The signature may span lines; a `;` before any `{` means no body (a trait item).
        let mut j = i;
        while j < lines.len() && !lines[j].contains('{') && !lines[j].trim_end().ends_with(';') {
            j += 1;
        }
        if j == lines.len() || !lines[j].contains('{') || lines[j].trim_end().ends_with("{}") {
            continue;
        }
        let close = format!("{indent}}}");
        if let Some(end) = (j..lines.len()).find(|&k| lines[k] == close) {
            out.push((name.to_string(), i + 1, end - i + 1));
        }
    }
    out
}

/// The name of the function a trimmed line declares, if it declares one.
fn fn_name(trimmed: &str) -> Option<&str> {
    let mut rest = trimmed;
    for prefix in ["pub(crate) ", "pub(super) ", "pub ", "const ", "async ", "unsafe ", "extern \"C\" "] {
        rest = rest.strip_prefix(prefix).unwrap_or(rest);
    }
    let rest = rest.strip_prefix("fn ")?;
    let end = rest.find(|c: char| !(c.is_alphanumeric() || c == '_')).unwrap_or(rest.len());
    (end > 0).then(|| &rest[..end])
}

#[test]
fn no_source_file_is_longer_than_900_lines() {
    let root = workspace_root();
    let long: Vec<String> = library_sources()
        .iter()
        .filter_map(|path| {
            let n = std::fs::read_to_string(path).expect("read source").lines().count();
            (n > MAX_FILE_LINES).then(|| format!("{} ({n} lines)", path.strip_prefix(&root).unwrap().display()))
        })
        .collect();
    assert!(long.is_empty(), "files over {MAX_FILE_LINES} lines: {long:#?}");
}

#[test]
fn no_function_is_longer_than_100_lines() {
    let root = workspace_root();
    let mut long = Vec::new();
    for path in library_sources() {
        let text = std::fs::read_to_string(&path).expect("read source");
        for (name, line, n) in functions(&text) {
            if n > MAX_FN_LINES {
                long.push(format!("{}:{line} {name} ({n} lines)", path.strip_prefix(&root).unwrap().display()));
            }
        }
    }
    assert!(long.is_empty(), "functions over {MAX_FN_LINES} lines: {long:#?}");
}

#[test]
fn the_function_finder_sees_bodies_and_skips_declarations() {
    let text =
        "trait T {\n    fn declared(&self);\n    fn empty() {}\n}\n\npub fn two(\n    a: u8,\n) -> u8 {\n    a\n}\n";
    assert_eq!(functions(text), vec![("two".to_string(), 6, 5)]);
}
