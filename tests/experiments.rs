//! Experiments: several variants of a base config in one file, merged deeply, run one
//! after another into their own run folders and drawn in one figure.

use std::path::PathBuf;
use std::sync::Mutex;

use igoal::algo::Algo;
use igoal::replay::{MixIn, Ramp};
use igoal::run::{self, Experiment, RunConfig};

/// tests/learning.rs's `quick` as a file: 2 seeds, 2000 steps, 4 envs.
const QUICK: &str = r#"
env = "digitflip:4,2"
seeds = 2
steps = 2000
num_envs = 4

[dqn]
buffer_size = 50000
learning_starts = 500
target_update_interval = 1000

[eval]
interval = 500
episodes = 100
"#;

const TWO: &str = r#"
[[variants]]
name = "HER"
algo = "her"

[[variants]]
name = "EHER (mu = 0.5)"
algo = "eher"
dqn.relabel.mu = 0.5
"#;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn parse(text: &str) -> Experiment {
    Experiment::from_toml(text, "test.toml").unwrap_or_else(|error| panic!("{error}"))
}

fn error_of(text: &str) -> String {
    Experiment::from_toml(text, "test.toml")
        .and_then(|experiment| experiment.validate().map(|()| experiment))
        .err()
        .unwrap_or_else(|| panic!("accepted: {text}"))
        .to_string()
}

#[test]
fn two_variants_write_their_folders_and_one_figure() {
    let dir = temp_dir("experiment");
    let experiment = parse(&format!("{QUICK}{TWO}"));
    assert!(experiment.multi);
    let seen = Mutex::new(Vec::new());
    let summary = run::run_experiment(&experiment, Some(&dir), &|done, total| {
        seen.lock().unwrap().push((done, total))
    })
    .unwrap();

    // One progress count over both variants.
    let seen = seen.into_inner().unwrap();
    let total = 2 * 2 * 2000;
    assert!(seen.iter().all(|&(_, t)| t == total), "{:?}", seen.last());
    assert_eq!(seen.iter().map(|&(done, _)| done).max(), Some(total));
    assert!(seen.iter().any(|&(done, _)| done > 0 && done < total / 2));

    // Each variant is a complete run folder named after its slug.
    for (folder, variant) in ["her", "eher-mu-0-5"].iter().zip(&experiment.variants) {
        let run = dir.join(folder);
        for file in [
            "config.toml",
            "seeds.csv",
            "success.csv",
            "success.png",
            "success.svg",
            "summary.json",
            "snapshots/seed-0.safetensors",
            "snapshots/seed-1.safetensors",
        ] {
            assert!(run.join(file).is_file(), "{folder}/{file} missing");
        }
        assert_eq!(
            RunConfig::load(&run.join("config.toml")).unwrap(),
            variant.config
        );
    }

    // The combined figures, CSVs, experiment file and summary.
    for file in [
        "experiment.toml",
        "success.png",
        "success.svg",
        "success.csv",
        "td_error.png",
        "td_error.svg",
        "td_error.csv",
        "summary.json",
    ] {
        assert!(dir.join(file).is_file(), "{file} missing");
    }
    assert!(!dir.join("config.toml").exists());
    let csv = std::fs::read_to_string(dir.join("success.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("variant,episode,median,lq,uq"));
    let variants: Vec<&str> = lines.map(|line| line.split(',').next().unwrap()).collect();
    assert_eq!(variants.iter().filter(|v| **v == "her").count(), 4, "{csv}");
    assert_eq!(
        variants.iter().filter(|v| **v == "eher-mu-0-5").count(),
        4,
        "{csv}"
    );
    let svg = std::fs::read_to_string(dir.join("success.svg")).unwrap();
    for name in ["HER", "EHER (mu = 0.5)"] {
        let legend = svg
            .split("</text>")
            .any(|t| t.rsplit('>').next().map(str::trim) == Some(name));
        assert!(legend, "legend lacks {name}");
    }

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let entries = json["variants"].as_array().unwrap();
    let names: Vec<&str> = entries
        .iter()
        .map(|v| v["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["HER", "EHER (mu = 0.5)"]);
    for (entry, (algo, folder)) in entries
        .iter()
        .zip([("her", "her"), ("eher", "eher-mu-0-5")])
    {
        assert_eq!(entry["algo"], algo);
        assert!(
            entry["folder"].as_str().unwrap().ends_with(folder),
            "{entry}"
        );
        let median = entry["median_final_success"].as_f64().unwrap();
        let (lq, uq) = (
            entry["final_success_lq"].as_f64().unwrap(),
            entry["final_success_uq"].as_f64().unwrap(),
        );
        assert!(lq <= median && median <= uq, "{entry}");
        assert!(entry.get("steps_to_0_9").is_some(), "{entry}");
    }
    for (variant, result) in experiment.variants.iter().zip(&summary.variants) {
        assert_eq!(result.name, variant.name);
        assert_eq!(result.run.seeds, [0, 1]);
        // steps_to_0_9 is the first evaluation where the median curve reaches 0.9.
        let curve = result.run.success_curve().unwrap();
        let first = curve
            .points
            .iter()
            .find(|p| p.median >= 0.9)
            .map(|p| p.step);
        assert_eq!(result.steps_to_0_9, first);
    }

    // experiment.toml reloads to the same variants.
    let again = Experiment::load(&dir.join("experiment.toml")).unwrap();
    assert_eq!(again.variants, experiment.variants);
    assert_eq!(again.base, experiment.base);

    // A second run into the complete folder is refused before anything trains.
    let error = run::run_experiment(&experiment, Some(&dir), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(error.contains("holds a complete experiment"), "{error}");
    // So is a single run into it, and an experiment over a folder that holds a run.
    let single = parse(QUICK);
    let error = run::run_experiment(&single, Some(&dir), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(error.contains("experiment.toml exists"), "{error}");
    let error = run::run_experiment(&experiment, Some(&dir.join("her")), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(error.contains("config.toml exists"), "{error}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_file_without_variants_keeps_the_run_layout() {
    let dir = temp_dir("experiment-single");
    let experiment = parse(QUICK);
    assert!(!experiment.multi);
    assert_eq!(experiment.variant_names().collect::<Vec<_>>(), ["HER"]);
    assert_eq!(
        experiment.variants[0].config,
        RunConfig::from_toml(QUICK, "test.toml").unwrap()
    );
    let summary = run::run_experiment(&experiment, Some(&dir), &|_, _| {}).unwrap();
    for file in [
        "config.toml",
        "seeds.csv",
        "success.csv",
        "success.png",
        "success.svg",
        "summary.json",
        "snapshots/seed-0.safetensors",
    ] {
        assert!(dir.join(file).is_file(), "{file} missing");
    }
    assert!(!dir.join("experiment.toml").exists());
    assert!(!dir.join("her").exists());
    let header = std::fs::read_to_string(dir.join("success.csv")).unwrap();
    assert!(header.starts_with("episode,median,lq,uq\n"), "{header}");
    // summary.json (and --json) is the run's summary, as before experiments.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["env"], "digitflip:4,2");
    assert!(json.get("variants").is_none());
    let printed: serde_json::Value = serde_json::from_str(&summary.to_json()).unwrap();
    assert_eq!(printed["final_success"], json["final_success"]);
    assert_eq!(
        RunConfig::load(&dir.join("config.toml")).unwrap(),
        experiment.variants[0].config
    );
    std::fs::remove_dir_all(&dir).unwrap();

    // An override of the algo renames the one variant.
    let mut experiment = experiment;
    experiment.edit(|config| config.algo = Algo::Eher);
    assert_eq!(experiment.variant_names().collect::<Vec<_>>(), ["EHER"]);
}

#[test]
fn variants_merge_deeply_and_overrides_apply_to_every_variant() {
    let mut experiment = parse(&format!(
        "{QUICK}\
         [[variants]]\nname = \"mu = 0\"\nalgo = \"eher\"\ndqn.relabel.mu = 0.0\n\
         [[variants]]\nname = \"increasing\"\nalgo = \"cher-rnd\"\nsteps = 3000\n\
         [variants.dqn]\nhidden = [32]\n[variants.dqn.relabel]\nmu = \"increasing\"\n"
    ));
    let [zero, increasing] = &experiment.variants[..] else {
        panic!("{:?}", experiment.variants)
    };
    // The base's dqn keys survive a variant's dqn.relabel.mu.
    assert_eq!(zero.config.dqn.target_update_interval, 1000);
    assert_eq!(zero.config.dqn.learning_starts, 500);
    assert_eq!(zero.config.dqn.relabel.mu, MixIn::Constant(0.0));
    assert_eq!(zero.config.dqn.relabel.k, 4);
    assert_eq!(zero.config.algo, Algo::Eher);
    assert_eq!(zero.config.eval.interval, 500);
    assert_eq!(
        increasing.config.dqn.relabel.mu,
        MixIn::Linear(Ramp::Increasing)
    );
    assert_eq!(increasing.config.dqn.hidden, [32]);
    assert_eq!(increasing.config.dqn.buffer_size, 50_000);
    assert_eq!(increasing.config.steps, 3000);
    assert_eq!(zero.config.steps, 2000);
    // The base is the file outside [[variants]].
    assert_eq!(experiment.base.algo, Algo::Her);
    assert_eq!(experiment.base.dqn.hidden, [64, 64]);
    experiment.validate().unwrap();
    assert_eq!(experiment.total_steps(), 2 * 2000 + 2 * 3000);

    // experiment.toml's form reloads to the same experiment.
    let text = experiment.to_toml();
    assert!(text.contains("dqn.relabel.mu = 0.0"), "{text}");
    assert_eq!(parse(&text).variants, experiment.variants);

    // Flag overrides apply to every variant after merging, and keep the names.
    experiment.edit(|config| {
        config.steps = 100;
        config.seeds = 1;
    });
    assert!(experiment.variants.iter().all(|v| v.config.steps == 100));
    assert_eq!(experiment.total_steps(), 200);
    assert_eq!(
        experiment.variant_names().collect::<Vec<_>>(),
        ["mu = 0", "increasing"]
    );
    assert_eq!(parse(&experiment.to_toml()).variants, experiment.variants);
}

#[test]
fn bad_experiments_are_named_errors() {
    let check = |variants: &str, expected: &[&str]| {
        let error = error_of(&format!("{QUICK}{variants}"));
        for part in expected {
            assert!(
                error.contains(part),
                "`{variants}`: `{error}` lacks `{part}`"
            );
        }
    };
    check(
        "[[variants]]\nname = \"EHER\"\nalgo = \"eher\"\nstepz = 10\n",
        &["unknown field `stepz`", "variant `EHER`", "test.toml"],
    );
    check(
        "[[variants]]\nname = \"EHER\"\ndqn.relabel.muu = 0.5\n",
        &["unknown field `muu`", "variant `EHER`", "dqn.relabel"],
    );
    check(
        "[[variants]]\nname = \"A\"\nalgo = \"igoal\"\nigoal.mode = \"all\"\n",
        &["variant `A`", "`all` is not one of latest, pool, control"],
    );
    check(
        "[[variants]]\nname = \"A\"\ndqn.gamma = 1.5\n",
        &["variant `A`", "gamma"],
    );
    check(
        "[[variants]]\nname = \"A\"\ndqn.relabel.mu = 2.0\n",
        &["variant `A`", "mu"],
    );
    check(
        "[[variants]]\nname = \"HER\"\n[[variants]]\nname = \"HER\"\nalgo = \"eher\"\n",
        &["`HER` is used twice"],
    );
    check(
        "[[variants]]\nname = \"EHER, mu 0.5\"\n[[variants]]\nname = \"EHER (mu = 0.5)\"\n",
        &["share the run folder `eher-mu-0-5`"],
    );
    check("[[variants]]\nalgo = \"eher\"\n", &["no `name`"]);
    check(
        "[[variants]]\nname = 3\n",
        &["`name` must be a string", "found integer"],
    );
    check(
        "[[variants]]\nname = \"()\"\n",
        &["no ASCII letter or digit"],
    );
    // (A root key must come before the base's tables.)
    assert!(error_of(&format!("variants = []\n{QUICK}")).contains("`variants` is empty"));
    assert!(
        error_of(&format!("variants = 1\n{QUICK}"))
            .contains("`variants` is not an array of tables (found integer)")
    );
    assert!(error_of("stepz = 1\n[[variants]]\nname = \"A\"\n").contains("base config"));
    // Without variants, the run config's own messages.
    assert!(error_of("stepz = 1\n").contains("unknown field `stepz`"));
    // A one-run reader refuses an experiment preset by name.
    let error = run::preset("mixin-medium").unwrap_err().to_string();
    assert!(
        error.contains("6 variants") && error.contains("mu = 1 (HER)"),
        "{error}"
    );
}

#[test]
fn presets_hold_the_papers_variants() {
    let mixin = Experiment::preset("mixin-medium").unwrap();
    assert_eq!(mixin.name, "mixin-medium");
    let expected = [
        ("HER", Algo::Her, None),
        ("mu = 0.5", Algo::Eher, Some(MixIn::Constant(0.5))),
        (
            "mu increasing",
            Algo::Eher,
            Some(MixIn::Linear(Ramp::Increasing)),
        ),
        (
            "mu decreasing",
            Algo::Eher,
            Some(MixIn::Linear(Ramp::Decreasing)),
        ),
        ("mu = 0", Algo::Eher, Some(MixIn::Constant(0.0))),
        ("mu = 1 (HER)", Algo::Eher, Some(MixIn::Constant(1.0))),
    ];
    assert_eq!(mixin.variants.len(), expected.len());
    for (variant, (name, algo, mu)) in mixin.variants.iter().zip(expected) {
        assert_eq!(variant.name, name);
        assert_eq!(variant.config.algo, algo);
        if let Some(mu) = mu {
            assert_eq!(variant.config.dqn.relabel.mu, mu, "{name}");
        }
    }
    let algos = |name: &str| -> Vec<(String, Algo)> {
        Experiment::preset(name)
            .unwrap()
            .variants
            .into_iter()
            .map(|v| (v.config.env.to_string(), v.config.algo))
            .collect()
    };
    let on = |env: &str, list: &[Algo]| -> Vec<(String, Algo)> {
        list.iter().map(|&algo| (env.to_string(), algo)).collect()
    };
    assert_eq!(
        algos("eher-easy"),
        on("digitflip:5,3", &[Algo::Her, Algo::Eher, Algo::CherRnd])
    );
    assert_eq!(
        algos("eher-hard"),
        on("digitflip:9,4", &[Algo::Her, Algo::Eher])
    );
    for (name, env, steps) in [
        ("mixin-medium", "digitflip:9,3", 200_000),
        ("eher-easy", "digitflip:5,3", 40_000),
        ("eher-hard", "digitflip:9,4", 80_000),
    ] {
        let preset = Experiment::preset(name).unwrap();
        assert!(preset.multi, "{name}");
        for variant in &preset.variants {
            let config = &variant.config;
            assert_eq!(
                (config.env.as_str(), config.seeds, config.steps),
                (env, 6, steps),
                "{name}: {}",
                variant.name
            );
            assert_eq!(config.dqn.target_update_interval, 1000, "{name}");
        }
    }
}

#[test]
fn reproduce_smoke_runs_every_experiment_set() {
    let dir = temp_dir("reproduce");
    // Without the `python` feature CLEVR-Play's presets are a named error: run every set's
    // DigitFlip part.
    let names = if cfg!(feature = "python") {
        ["all"]
    } else {
        ["digitflip"]
    };
    for name in names {
        let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
            .args(["reproduce", name, "--smoke", "--threads", "2", "--out"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(output.status.success(), "reproduce {name}: {output:?}");
    }
    let csv = std::fs::read_to_string(dir.join("difficulty-map/difficulty.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 7 * 9, "{csv}");
    assert!(csv.starts_with("n,r,seeds,mean_success,variance"));
    for stem in ["success", "variance", "state_space", "success_length"] {
        assert!(
            dir.join(format!("difficulty-map/{stem}.png")).exists(),
            "{stem}"
        );
    }
    let digitflip = [
        "her-hard/her-hard",
        "mixins/mixin-medium",
        "comparisons/eher-easy",
        "comparisons/eher-hard",
        "igoal/igoal-easy",
        "competent/igoal-competent",
        "control/igoal-control",
    ];
    let clevr = [
        "comparisons/clevr-her",
        "igoal/clevr-igoal",
        "language/clevr-language",
    ];
    for preset in digitflip {
        assert!(dir.join(preset).join("summary.json").exists(), "{preset}");
    }
    for preset in clevr {
        let ran = dir.join(preset).join("summary.json").exists();
        assert_eq!(ran, cfg!(feature = "python"), "{preset}");
    }
    // A set name that does not exist lists them.
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(["reproduce", "everything", "--smoke"])
        .output()
        .unwrap();
    let error = String::from_utf8(output.stderr).unwrap();
    assert!(
        error.contains("difficulty-map") && error.contains("all"),
        "{error}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reproduce_groups_split_the_sets_by_env_family() {
    use igoal::reproduce::plan;
    let names = |group: &str| -> Vec<(String, bool, Vec<&str>)> {
        plan(group)
            .unwrap()
            .into_iter()
            .map(|part| (part.set.name.to_string(), part.map, part.presets))
            .collect()
    };
    let digitflip = names("digitflip");
    assert_eq!(digitflip[0], ("difficulty-map".into(), true, vec![]));
    let presets: Vec<&str> = digitflip.iter().flat_map(|(_, _, p)| p.clone()).collect();
    assert_eq!(
        presets,
        [
            "her-hard",
            "mixin-medium",
            "eher-easy",
            "eher-hard",
            "igoal-easy",
            "igoal-easy-4x",
            "igoal-competent",
            "igoal-competent-4x",
            "igoal-control",
            "igoal-control-4x"
        ]
    );
    let clevr = names("clevr-play");
    assert_eq!(
        clevr,
        [
            ("comparisons".into(), false, vec!["clevr-her"]),
            ("igoal".into(), false, vec!["clevr-igoal"]),
            ("language".into(), false, vec!["clevr-language"]),
        ]
    );
    // `all` is every set whole; one set is itself.
    assert_eq!(names("all").len(), igoal::reproduce::SETS.len());
    assert_eq!(
        names("mixins"),
        [("mixins".into(), false, vec!["mixin-medium"])]
    );
    let error = plan("everything").unwrap_err().to_string();
    assert!(error.contains("digitflip, clevr-play"), "{error}");
}

#[cfg(not(feature = "python"))]
#[test]
fn reproduce_all_without_python_is_refused_before_anything_runs() {
    let dir = temp_dir("reproduce-no-python");
    let out = dir.join("out");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(["reproduce", "all", "--smoke", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains("python") && stderr.contains("igoal reproduce digitflip"),
        "{stderr}"
    );
    assert!(!out.exists(), "a set ran before the refusal");
    let _ = std::fs::remove_dir_all(&dir);
}
