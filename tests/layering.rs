//! The layering ARCHITECTURE.md states ("Layers"), held over the source: each lower folder
//! or file names (as `crate::X` in code, comments aside) only the modules listed for it, so
//! nothing below reaches up to `algo`, `run`, `sweep` or the CLI, and `run` reaches up to none
//! of `sweep`, `reproduce`, `report`, `bench`, `render` or the CLI; `report` (the page
//! builder of `igoal report`) names only what it reads, and only the CLI names it.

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
    // What runs write (CSVs, numbers, event files, the atomic writer), then the drawing
    // code over it.
    ("output", &["atomic_file"]),
    ("figures", &["output"]),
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
        &[
            "algo",
            "atomic_file",
            "checkpoint",
            "env",
            "error",
            "figures",
            "output",
            "rng",
        ],
    ),
    // `igoal report`'s page builder: over the folders it reads (run folders, reproduce's
    // sets, sweep stores) and the figures it draws; under the CLI alone.
    (
        "report",
        &[
            "algo",
            "atomic_file",
            "error",
            "figures",
            "output",
            "reproduce",
            "run",
            "sweep",
        ],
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

/// Every Rust file under `src/`: its path relative to `src/` and its text.
fn source_files() -> Vec<(PathBuf, String)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files
        .into_iter()
        .map(|file| {
            let text = std::fs::read_to_string(&file).unwrap();
            (file.strip_prefix(&src).unwrap().to_path_buf(), text)
        })
        .collect()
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

/// The page builder is the top of the library: no library file outside `src/report/` names
/// it (as `crate::report`); the CLI reaches it as `igoal::report`.
#[test]
fn only_the_cli_names_the_report_page_builder() {
    let mut breaches = Vec::new();
    for (relative, text) in source_files() {
        if relative.starts_with("report") {
            continue;
        }
        for (line, name) in named_modules(&text) {
            if name == "report" {
                breaches.push(format!("{}:{line}", relative.display()));
            }
        }
    }
    assert!(
        breaches.is_empty(),
        "library files name crate::report (the page builder; only the CLI may): {breaches:?}"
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

/// Inside `src/algo/`, the sibling modules each file may name (as `super::X` or
/// `crate::algo::X`, or through an item `algo/mod.rs` re-exports from X). The learner knows
/// no adversary source and no loop around it: `driver.rs` runs a `Drive` (a trainer, or
/// IGOAL's driver around trainers, `igoal.rs`), never the other way round. Keep in step with
/// ARCHITECTURE.md's "Layers".
const ALGO: &[(&str, &[&str])] = &[
    ("dqn.rs", &[]),
    ("eval.rs", &[]),
    ("policy.rs", &[]),
    ("rnd.rs", &["dqn"]),
    ("trainer.rs", &["dqn", "eval", "rnd"]),
    // The loop over a trainer or a driver around trainers, checkpoints and stop requests.
    ("driver.rs", &["eval", "trainer"]),
    ("igoal.rs", &["driver", "eval", "policy", "trainer"]),
    // `learner = "jax"`: the JAX learner, its staged batches, and the lockstep loop over
    // trainers through it (IGOAL's snapshots carried by its members).
    ("population/learner.rs", &["dqn"]),
    ("population/staged.rs", &[]),
    (
        "population/driver.rs",
        &["driver", "dqn", "eval", "igoal", "trainer"],
    ),
];

/// `text` without its `//` comments.
fn code_of(text: &str) -> String {
    text.lines()
        .map(|line| line.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The names `code` reaches through `prefix` (`super::`): `super::a::b` names `a`,
/// `super::{a, b::c}` names `a` and `b`.
fn names_after(code: &str, prefix: &str) -> Vec<String> {
    let word = |c: char| c.is_ascii_alphanumeric() || c == '_';
    let mut names = Vec::new();
    for (at, _) in code.match_indices(prefix) {
        if code[..at].chars().next_back().is_some_and(word) {
            continue;
        }
        let after = &code[at + prefix.len()..];
        if let Some(group) = after.strip_prefix('{') {
            let (mut depth, mut start) = (0usize, true);
            for (index, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => start = true,
                    c if start && word(c) => {
                        let name: String =
                            group[index..].chars().take_while(|&c| word(c)).collect();
                        names.push(name);
                        start = false;
                    }
                    c if !c.is_whitespace() => start = false,
                    _ => {}
                }
            }
        } else {
            let name: String = after.chars().take_while(|&c| word(c)).collect();
            if !name.is_empty() {
                names.push(name);
            }
        }
    }
    names
}

#[test]
fn algo_files_name_only_the_siblings_listed_for_them() {
    let algo = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/algo");
    let modules: Vec<&str> = ALGO
        .iter()
        .map(|(file, _)| file.trim_end_matches(".rs"))
        .collect();
    // Which module each item `mod.rs` re-exports comes from.
    let mod_rs = code_of(&std::fs::read_to_string(algo.join("mod.rs")).unwrap());
    let mut owner = std::collections::BTreeMap::new();
    for module in &modules {
        for name in names_after(&mod_rs, &format!("pub use {module}::")) {
            owner.insert(name, module.to_string());
        }
    }
    assert!(
        owner.contains_key("IgoalTrainer"),
        "mod.rs re-exports: {owner:?}"
    );
    let mut breaches = Vec::new();
    for (file, allowed) in ALGO {
        let path = algo.join(file);
        assert!(path.exists(), "{} is gone: update ALGO", path.display());
        let code = code_of(&std::fs::read_to_string(&path).unwrap());
        let own = file.trim_end_matches(".rs");
        let named = names_after(&code, "super::")
            .into_iter()
            .chain(names_after(&code, "crate::algo::"));
        for name in named {
            let module = match owner.get(&name) {
                Some(module) => module.clone(),
                None => name,
            };
            if modules.contains(&module.as_str())
                && module != own
                && !allowed.contains(&module.as_str())
            {
                breaches.push(format!(
                    "algo/{file} names {module}; it may name only {allowed:?}"
                ));
            }
        }
    }
    assert!(
        breaches.is_empty(),
        "algo layering (ARCHITECTURE.md, Layers) broken:\n{}",
        breaches.join("\n")
    );
}

#[test]
fn the_algo_check_sees_a_sibling_through_a_group_or_a_re_export() {
    let code = code_of(
        "use super::{Algo, igoal::SelfPlay, trainer::{A, B}}; // super::rnd\nlet x = crate::algo::IgoalTrainer::new;",
    );
    assert_eq!(names_after(&code, "super::"), ["Algo", "igoal", "trainer"]);
    assert_eq!(names_after(&code, "crate::algo::"), ["IgoalTrainer"]);
    assert!(names_after("notsuper::x", "super::").is_empty());
}

/// The command line is the top: `main.rs` and `src/cli/` are the binary crate, which reaches
/// the library as `igoal::`; no library file names `cli` (as a module path) or declares it,
/// and every subcommand module is declared from `cli/mod.rs`, never from the library.
#[test]
fn the_cli_is_the_top_and_the_library_never_names_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut breaches = Vec::new();
    for (relative, text) in source_files() {
        if relative == Path::new("main.rs") || relative.starts_with("cli") {
            continue;
        }
        let code = code_of(&text);
        let named = code.contains("cli::") || code.contains("mod cli");
        if named {
            breaches.push(relative.display().to_string());
        }
    }
    assert!(
        breaches.is_empty(),
        "library files name the CLI: {breaches:?}"
    );
    let main = code_of(&std::fs::read_to_string(src.join("main.rs")).unwrap());
    assert!(
        main.contains("mod cli;"),
        "main.rs declares the cli modules"
    );
    assert!(src.join("cli/mod.rs").is_file());
}
