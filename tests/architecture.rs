//! The layout's import rule (docs/ARCHITECTURE.md), checked: a room uses only the rooms below it. The core's purity
//! is checked by the compiler (its own crate, without IO dependencies); this checks the rest of `src/`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The rooms from the bottom up, each with the rooms it may use.
fn allowed() -> BTreeMap<&'static str, &'static [&'static str]> {
    BTreeMap::from([
        ("companion", &["core", "companion"][..]),
        ("vision", &["core", "vision"][..]),
        ("io", &["core", "vision", "io"][..]),
        ("config", &["core", "companion", "vision", "io", "config"][..]),
        ("run", &["core", "companion", "vision", "io", "config", "run", "replay"][..]),
        ("replay", &["core", "companion", "vision", "io", "config", "run", "replay"][..]),
        ("tools", &["core", "companion", "vision", "io", "config", "run", "replay", "tools"][..]),
    ])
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

/// The room a source file belongs to: its first path component under `src/`, without `.rs`.
fn room_of(src: &Path, file: &Path) -> String {
    let first = file.strip_prefix(src).unwrap().components().next().unwrap();
    first.as_os_str().to_string_lossy().trim_end_matches(".rs").to_string()
}

#[test]
fn no_room_imports_one_above_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let rules = allowed();
    let mut violations = Vec::new();
    for file in &files {
        let room = room_of(&src, file);
        let Some(may_use) = rules.get(room.as_str()) else { continue }; // lib.rs, main.rs, cli.rs: the top
        let text = std::fs::read_to_string(file).unwrap();
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for (i, _) in code.match_indices("crate::") {
                let used: String = code[i + 7..].chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                if !may_use.contains(&used.as_str()) {
                    violations.push(format!("{}:{}: {room} uses {used}", file.display(), n + 1));
                }
            }
            if code.contains("hippo3d::") {
                violations.push(format!("{}:{}: {room} names the crate from inside", file.display(), n + 1));
            }
        }
    }
    assert!(violations.is_empty(), "imports that run upward:\n{}", violations.join("\n"));
}

#[test]
fn every_module_says_what_it_is_for() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rust_files(&root.join("src"), &mut files);
    rust_files(&root.join("core/src"), &mut files);
    let silent: Vec<String> = files
        .iter()
        .filter(|f| !std::fs::read_to_string(f).unwrap().starts_with("//!"))
        .map(|f| f.display().to_string())
        .collect();
    assert!(silent.is_empty(), "modules without a `//!` sentence at the top:\n{}", silent.join("\n"));
}

#[test]
fn the_core_crate_has_no_io_dependency() {
    let manifest = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("core/Cargo.toml")).unwrap();
    let deps = manifest.split("[dependencies]").nth(1).unwrap().split("\n[").next().unwrap();
    for io in ["tokio", "opencv", "mavlink", "mcap", "serialport", "foxglove", "indicatif", "tracing"] {
        assert!(
            !deps.lines().any(|l| l.trim_start().starts_with(io)),
            "core/Cargo.toml depends on {io}: the core must stay pure"
        );
    }
}
