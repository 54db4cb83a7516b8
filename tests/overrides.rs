//! `igoal train --set dotted.key=value`: any run config key, through the TOML merge that
//! variants and sweeps use; unknown keys refused with the valid ones; flags win over --set.

use std::path::PathBuf;

use igoal::algo::Algo;
use igoal::replay::{MixIn, Ramp};
use igoal::run::merge::{Assignment, apply};
use igoal::run::{Experiment, PRESETS, RunConfig};

fn set(config: &RunConfig, texts: &[&str]) -> igoal::Result<RunConfig> {
    let assignments = texts
        .iter()
        .map(|text| Assignment::parse(text))
        .collect::<igoal::Result<Vec<_>>>()?;
    apply(config, &assignments)
}

#[test]
fn values_are_toml_and_a_bare_word_is_a_string() {
    let value = |text: &str| Assignment::parse(text).unwrap().value;
    assert_eq!(
        value("dqn.hidden=[64,64]"),
        toml::Value::Array(vec![64.into(), 64.into()])
    );
    assert_eq!(value("dqn.relabel.mu=0.5"), toml::Value::Float(0.5));
    assert_eq!(value("seeds = 3"), toml::Value::Integer(3));
    assert_eq!(value("dqn.dueling=true"), toml::Value::Boolean(true));
    assert_eq!(value("algo=her"), toml::Value::String("her".into()));
    assert_eq!(value("algo=\"her\""), toml::Value::String("her".into()));
    assert_eq!(
        value("env=digitflip:5,3"),
        toml::Value::String("digitflip:5,3".into())
    );
    assert_eq!(
        Assignment::parse(" dqn . hidden =[8]").unwrap().key,
        "dqn.hidden"
    );
    for bad in [
        "dqn.hidden",
        "=3",
        "dqn..hidden=3",
        "dqn.hidden=[64,",
        "x={a=",
    ] {
        let error = Assignment::parse(bad).unwrap_err().to_string();
        assert!(
            error.contains("--set") && error.contains(bad.trim()),
            "{bad}: {error}"
        );
    }
}

#[test]
fn any_config_key_can_be_set() {
    let base = RunConfig::default();
    let config = set(
        &base,
        &[
            "dqn.hidden=[32,16]",
            "dqn.relabel.mu=0.25",
            "algo=eher",
            "env=digitflip:4,2",
            "seeds=3",
            "eval.episodes=7",
        ],
    )
    .unwrap();
    assert_eq!(config.dqn.hidden, [32, 16]);
    assert_eq!(config.dqn.relabel.mu, MixIn::Constant(0.25));
    assert_eq!(config.algo, Algo::Eher);
    assert_eq!(config.env, "digitflip:4,2");
    assert_eq!((config.seeds, config.eval.episodes), (3, 7));
    // Everything else is the base's; a later --set of a key wins over an earlier one.
    let mut expected = base.clone();
    expected.dqn.relabel.mu = MixIn::Linear(Ramp::Increasing);
    assert_eq!(
        set(&base, &["dqn.relabel.mu=0.9", "dqn.relabel.mu=increasing"]).unwrap(),
        expected
    );
}

#[test]
fn setting_a_key_to_its_value_changes_nothing_in_any_preset() {
    // The merge goes through TOML and back: it must be lossless, or a --set of one key
    // would move another.
    for (name, _) in PRESETS {
        let experiment = Experiment::preset(name).unwrap();
        for config in experiment.stages().map(|(_, config)| config) {
            let steps = format!("steps={}", config.steps);
            assert_eq!(&set(config, &[&steps]).unwrap(), config, "{name}");
        }
    }
}

#[test]
fn an_unknown_key_is_refused_naming_the_valid_ones() {
    let base = RunConfig::default();
    let error = set(&base, &["stepz=10"]).unwrap_err().to_string();
    assert!(
        error.contains("stepz") && error.contains("steps") && error.contains("seeds"),
        "{error}"
    );
    let error = set(&base, &["dqn.hiden=[8]"]).unwrap_err().to_string();
    assert!(
        error.contains("hiden") && error.contains("hidden") && error.contains("batch_size"),
        "{error}"
    );
    // A wrong type names what the key takes.
    let error = set(&base, &["seeds=many"]).unwrap_err().to_string();
    assert!(
        error.contains("seeds=") && error.contains("many"),
        "{error}"
    );
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn cli_set_applies_over_the_preset_and_flags_win() {
    let dir = temp_dir("cli-set");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args([
            "train",
            "--preset",
            "her-easy-4-2",
            "--set",
            "steps=999",
            "--set",
            "dqn.hidden=[8]",
            "--set",
            "eval.interval=0",
            "--set",
            "dqn.learning_starts=16",
            "--steps",
            "64",
            "--seeds",
            "1",
            "--threads",
            "1",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(output.status.success(), "{output:?}");
    let config: RunConfig =
        toml::from_str(&std::fs::read_to_string(dir.join("config.toml")).unwrap()).unwrap();
    assert_eq!(config.steps, 64, "the flag wins over --set steps");
    assert_eq!(config.dqn.hidden, [8]);
    assert_eq!(config.eval.interval, 0);
    assert_eq!(config.env, "digitflip:4,2", "the preset's own key stays");
    std::fs::remove_dir_all(&dir).unwrap();

    // An unknown key stops the command before anything runs, naming the valid keys.
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(["train", "--set", "dqn.hiden=[8]", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("hiden") && stderr.contains("hidden"),
        "{stderr}"
    );
    assert!(!dir.exists(), "a run folder was made");
}
