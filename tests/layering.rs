//! The layering ARCHITECTURE.md states ("Layers"), held over the source: each lower folder
//! or file names (as `crate::X` in code, comments aside) only the modules listed for it, so
//! nothing below reaches up to `algo`, `run`, `sweep` or the CLI, and `run` reaches up to none
//! of `sweep`, `reproduce`, `inspect`, `bench`, `render` or the CLI.

use std::path::{Path, PathBuf};

/// What each lower part of the crate may name: the part (a folder or file under `src/`)
/// and the top-level modules its code may name besides itself. Keep in step with
/// ARCHITECTURE.md's "Layers".
const LAYERS: &[(&str, &[&str])] = &[
    ("rng.rs", &[]),
    ("atomic_file.rs", &[]),
    ("venv.rs", &[]),
    ("preset_files.rs", &[]),
    ("checkpoint.rs", &["atomic_file", "error"]),
    ("report", &["atomic_file"]),
    ("nn", &["atomic_file", "config_enum", "rng"]),
    ("physics", &["config_enum", "env", "error", "venv"]),
    (
        "env",
        &[
            "checkpoint",
            "config_enum",
            "error",
            "physics",
            "rng",
            // The env-dispatch macro, exported at the crate root by env/registry.rs.
            "with_discrete_env",
        ],
    ),
    (
        "replay",
        &["checkpoint", "config_enum", "env", "error", "rng"],
    ),
    // Run configs, seeds, run folders and experiments: over the learners, under every
    // command that runs them (sweep, reproduce, bench, the CLI) and every reader of their
    // folders (inspect).
    (
        "run",
        &["algo", "checkpoint", "env", "error", "report", "rng"],
    ),
];

fn rust_files(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
            .unwrap()
            .map(|entry| entry.unwrap().path())
            .collect();
        entries.sort();
        for entry in entries {
            rust_files(&entry, out);
        }
    } else if path.extension().is_some_and(|ext| ext == "rs") {
        out.push(path.to_path_buf());
    }
}

/// The top-level modules `text` names as `crate::X` (or `$crate::X`) outside comments, with
/// their line numbers.
fn named_modules(text: &str) -> Vec<(usize, String)> {
    let mut named = Vec::new();
    for (number, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(at) = rest.find("crate::") {
            let after = &rest[at + "crate::".len()..];
            let name: String = after
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            let whole_word = at == 0
                || !rest[..at]
                    .chars()
                    .next_back()
                    .is_some_and(|c| c.is_ascii_alphanumeric() || c == '_');
            if whole_word && !name.is_empty() {
                named.push((number + 1, name));
            }
            rest = after;
        }
    }
    named
}

#[test]
fn lower_layers_name_only_the_modules_below_them() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut breaches = Vec::new();
    for (part, allowed) in LAYERS {
        let path = src.join(part);
        assert!(path.exists(), "{} is gone: update LAYERS", path.display());
        let own = part.trim_end_matches(".rs");
        let mut files = Vec::new();
        rust_files(&path, &mut files);
        for file in files {
            let text = std::fs::read_to_string(&file).unwrap();
            for (line, name) in named_modules(&text) {
                if name != own && !allowed.contains(&name.as_str()) {
                    breaches.push(format!(
                        "{}:{line} names crate::{name}; {part} may name only {allowed:?}",
                        file.strip_prefix(&src).unwrap().display()
                    ));
                }
            }
        }
    }
    assert!(
        breaches.is_empty(),
        "layering (ARCHITECTURE.md, Layers) broken:\n{}",
        breaches.join("\n")
    );
}

#[test]
fn the_check_sees_a_reach_upwards() {
    let named = named_modules(
        "use crate::algo::Algo; // crate::sweep in a comment\n/// [`crate::run`]\nlet x = $crate::env::X; notcrate::y",
    );
    assert_eq!(named, [(1, "algo".to_string()), (3, "env".to_string())]);
}

/// The envs of `src/env/` (a folder or a file each) and the other envs each may name. Every
/// env shares the contract (`env/mod.rs`) and the machinery beside it (`adversary.rs`,
/// `parallel.rs`, `encode.rs`, `registry.rs`'s batch-size check); one env reaches into
/// another only where this list says so. Keep in step with ARCHITECTURE.md's "Layers".
const ENVS: &[(&str, &[&str])] = &[
    ("digit_flip", &[]),
    ("bit_flip", &[]),
    ("clevr_play", &[]),
    // The high level drives CLEVR-Play's physics and reuses its layout draw and rows.
    ("clevr_language", &["clevr_play"]),
];

/// Parts of `src/env/` that every env uses and that name no env: the policy-adversary
/// machinery, the chunking, the encodings.
const SHARED: &[&str] = &["adversary.rs", "parallel.rs", "encode.rs"];

/// The env modules `text` names as a path segment (`digit_flip::`, `::clevr_play`), outside
/// comments, with their line numbers.
fn named_envs(text: &str) -> Vec<(usize, &'static str)> {
    let mut named = Vec::new();
    for (number, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        for &(env, _) in ENVS {
            let path = |at: usize| {
                let before = code[..at].chars().next_back();
                let after = code[at + env.len()..].chars().next();
                let word =
                    |c: Option<char>| c.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_');
                !word(before)
                    && !word(after)
                    && (code[..at].ends_with("::") || code[at + env.len()..].starts_with("::"))
            };
            if code.match_indices(env).any(|(at, _)| path(at)) {
                named.push((number + 1, env));
            }
        }
    }
    named
}

#[test]
fn envs_name_only_the_envs_listed_for_them() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/env");
    let mut breaches = Vec::new();
    let mut check = |part: String, allowed: &[&str]| {
        let (folder, file) = (src.join(&part), src.join(format!("{part}.rs")));
        let path = if folder.is_dir() { folder } else { file };
        assert!(
            path.exists(),
            "{} is gone: update ENVS or SHARED",
            path.display()
        );
        let own = part.trim_end_matches(".rs");
        let mut files = Vec::new();
        rust_files(&path, &mut files);
        for file in files {
            let text = std::fs::read_to_string(&file).unwrap();
            for (line, env) in named_envs(&text) {
                if env != own && !allowed.contains(&env) {
                    breaches.push(format!(
                        "{}:{line} names env {env}; {part} may name only {allowed:?}",
                        file.strip_prefix(&src).unwrap().display()
                    ));
                }
            }
        }
    };
    for (env, allowed) in ENVS {
        check(env.to_string(), allowed);
    }
    for shared in SHARED {
        check(shared.trim_end_matches(".rs").to_string(), &[]);
    }
    assert!(
        breaches.is_empty(),
        "env layering (ARCHITECTURE.md, Layers) broken:\n{}",
        breaches.join("\n")
    );
}

#[test]
fn the_env_check_sees_a_reach_across() {
    let named = named_envs(
        "use super::clevr_play::{X}; // digit_flip::Y in a comment\nlet bit_flip = 1;\nlet x = crate::env::digit_flip::Z;",
    );
    assert_eq!(named, [(1, "clevr_play"), (3, "digit_flip")]);
}
