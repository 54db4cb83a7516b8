//! Presets are the files in `presets/`: the embedded table, its descriptions and the
//! `--preset` help are generated from the folder by `build.rs` (`igoal::preset_files`), so
//! adding a preset is adding a file; `reproduce`'s sets may only name presets that exist.

use std::path::{Path, PathBuf};

use igoal::preset_files;
use igoal::run::{self, Experiment, PRESET_ABOUT, PRESETS};

fn presets_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("presets")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn the_embedded_presets_are_the_files_in_presets() {
    let files = preset_files::scan(&presets_dir()).unwrap();
    assert!(files.len() >= 14, "{files:?}");
    let names: Vec<&str> = files.iter().map(|file| file.name.as_str()).collect();
    let embedded: Vec<&str> = PRESETS.iter().map(|(name, _)| *name).collect();
    assert_eq!(embedded, names);
    for (file, (name, text)) in files.iter().zip(PRESETS) {
        assert_eq!(
            std::fs::read_to_string(&file.path).unwrap(),
            *text,
            "{name}"
        );
        // Every preset parses, and carries a description (the convention new files follow).
        Experiment::preset(name).unwrap_or_else(|error| panic!("{name}: {error}"));
        let about = PRESET_ABOUT
            .iter()
            .find(|(about, _)| about == name)
            .unwrap()
            .1;
        assert_eq!(about, file.about, "{name}");
        assert!(
            about.len() > 10 && about.ends_with('.'),
            "{name}: `{about}`"
        );
    }
    // The help and an unknown name's error list every file.
    for (name, about) in PRESET_ABOUT {
        assert!(
            run::PRESET_HELP.contains(&format!("{name}: {about}")),
            "{name}"
        );
        assert!(run::PRESET_SHORT_HELP.contains(name), "{name}");
    }
    let error = Experiment::preset("no-such-preset")
        .unwrap_err()
        .to_string();
    for name in names {
        assert!(error.contains(name), "{name}: {error}");
    }
}

#[test]
fn a_description_is_the_first_sentence_of_the_leading_comment() {
    let text =
        "# HER on a board: 6 seeds,\n# 40k steps. More detail\n# here.\nenv = \"x\"\n# later";
    assert_eq!(
        preset_files::description(text),
        "HER on a board: 6 seeds, 40k steps."
    );
    assert_eq!(
        preset_files::description("# One line only\nseeds = 1"),
        "One line only"
    );
    assert_eq!(preset_files::description("seeds = 1\n# not leading"), "");
}

#[test]
fn reproduce_names_only_presets_that_exist() {
    let names: Vec<&str> = PRESETS.iter().map(|(name, _)| *name).collect();
    for set in igoal::reproduce::SETS {
        for preset in set.presets {
            assert!(
                names.contains(preset),
                "reproduce set `{}` names preset `{preset}`, which presets/ does not hold",
                set.name
            );
        }
    }
}

#[test]
fn a_preset_name_other_than_lower_case_and_dashes_is_a_named_error() {
    let dir = temp_dir("presets-bad-name");
    std::fs::write(dir.join("Her_Easy.toml"), "seeds = 1\n").unwrap();
    let error = preset_files::scan(&dir).unwrap_err();
    assert!(
        error.contains("Her_Easy.toml") && error.contains("rename"),
        "{error}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A copy of presets/ with one more file: the generator (what build.rs runs) gives a table
/// that holds it with its text and description, and that table compiles as it is and lists
/// it beside every other preset: no code names a preset.
#[test]
fn adding_a_preset_is_adding_its_file() {
    let dir = temp_dir("presets-add");
    let copy = dir.join("presets");
    std::fs::create_dir_all(&copy).unwrap();
    for (name, text) in PRESETS {
        std::fs::write(copy.join(format!("{name}.toml")), text).unwrap();
    }
    let added = "# A new preset for the test: HER on DigitFlip(4,2), one seed. Nothing else.\n\
                 env = \"digitflip:4,2\"\nalgo = \"her\"\nseeds = 1\nsteps = 64\n";
    std::fs::write(copy.join("test-added.toml"), added).unwrap();
    // It is a valid preset file.
    let config = Experiment::from_toml(added, "test-added.toml").unwrap();
    assert_eq!(config.base.steps, 64);

    let files = preset_files::scan(&copy).unwrap();
    assert_eq!(files.len(), PRESETS.len() + 1);
    let new = files.iter().find(|file| file.name == "test-added").unwrap();
    assert_eq!(
        new.about,
        "A new preset for the test: HER on DigitFlip(4,2), one seed."
    );
    let source = preset_files::generate(&copy).unwrap();

    // Compile the generated table with a main that prints it, and run it.
    let main = dir.join("main.rs");
    std::fs::write(
        &main,
        format!(
            "{source}\nfn main() {{\n    for (name, text) in PRESETS {{ println!(\"{{name}} {{}}\", text.len()); }}\n    \
             for (name, about) in PRESET_ABOUT {{ println!(\"about {{name}}: {{about}}\"); }}\n    \
             println!(\"help {{}}\", PRESET_HELP.len() + PRESET_SHORT_HELP.len());\n}}\n"
        ),
    )
    .unwrap();
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let binary = dir.join("table");
    let compiled = std::process::Command::new(&rustc)
        .args(["--edition", "2024", "-o"])
        .arg(&binary)
        .arg(&main)
        .output()
        .unwrap_or_else(|error| panic!("running {rustc}: {error}"));
    assert!(compiled.status.success(), "{compiled:?}");
    let output = std::process::Command::new(&binary).output().unwrap();
    let printed = String::from_utf8(output.stdout).unwrap();
    let mut expected: Vec<String> = PRESETS
        .iter()
        .map(|(name, text)| format!("{name} {}", text.len()))
        .chain([format!("test-added {}", added.len())])
        .collect();
    expected.sort();
    let listed: Vec<String> = printed
        .lines()
        .filter(|line| !line.starts_with("about ") && !line.starts_with("help "))
        .map(str::to_string)
        .collect();
    assert_eq!(listed, expected);
    assert!(
        printed.contains("about test-added: A new preset for the test"),
        "{printed}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn train_help_lists_every_preset_file() {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(["train", "--help"])
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let help = String::from_utf8(output.stdout).unwrap();
    for (name, _) in PRESETS {
        assert!(help.contains(&format!("{name}: ")), "{name}: {help}");
    }
}
