//! Bad input gets a clear error naming the problem, never a panic or a changed state.

use igoal::env::registry::{self, EnvOptions};
use igoal::env::{Adversary, AdversaryKind, BatchEnv, DigitFlip, DigitFlipConfig};

/// `(id, options, words the error must contain)`.
fn check_id(id: &str, options: &EnvOptions, expected: &[&str]) {
    let error = match registry::make(id, 4, options) {
        Ok(_) => panic!("{id} was accepted"),
        Err(error) => error.to_string(),
    };
    for word in expected {
        assert!(
            error.contains(word),
            "{id}: error `{error}` does not mention `{word}`"
        );
    }
}

#[test]
fn invalid_ids_and_parameters() {
    let none = EnvOptions::default();
    check_id("digitflip:0,4", &none, &["n = 0", "1..=64"]);
    check_id("digitflip:65,4", &none, &["n = 65"]);
    check_id("digitflip:9,255", &none, &["r = 255", "1..=254"]);
    check_id("digitflip:9,0", &none, &["r = 0"]);
    check_id("digitflip:9", &none, &["digitflip:N,R"]);
    check_id("digitflip:a,b", &none, &["not a non-negative integer"]);
    check_id("bitflip:0", &none, &["n = 0", "1..=256"]);
    check_id("bitflip:300", &none, &["n = 300"]);
    check_id("chess:8", &none, &["unknown env family", "igoal envs"]);
    check_id("digitflip", &none, &["FAMILY:PARAMS"]);
    let random = EnvOptions {
        adversary: Adversary::Random,
        ..EnvOptions::default()
    };
    check_id("bitflip:8", &random, &["no adversary"]);
    let zero_steps = EnvOptions {
        max_steps: Some(0),
        ..EnvOptions::default()
    };
    check_id("digitflip:4,2", &zero_steps, &["max_steps = 0"]);
}

#[test]
fn impossible_batch_sizes() {
    for (num_envs, expected) in [(0usize, "at least 1"), (1 << 40, "exceeds the limit")] {
        let error = registry::make("digitflip:4,2", num_envs, &EnvOptions::default())
            .err()
            .unwrap_or_else(|| panic!("{num_envs} envs accepted"))
            .to_string();
        assert!(error.contains(expected), "{error}");
    }
}

#[test]
fn out_of_range_actions_are_refused_and_change_nothing() {
    let mut env = registry::make_digit_flip("digitflip:4,2", 8, &EnvOptions::default()).unwrap();
    env.reset(2);
    let mut before = vec![0u8; 8 * 5];
    env.write_states(&mut before);
    let mut actions = vec![1u32; 8];
    actions[5] = 2;
    let error = env.step(&actions).unwrap_err().to_string();
    assert!(
        error.contains("env 5") && error.contains("action 2") && error.contains("2 actions"),
        "{error}"
    );
    let mut after = vec![0u8; 8 * 5];
    env.write_states(&mut after);
    assert_eq!(before, after);
    let error = env.step(&[0; 3]).unwrap_err().to_string();
    assert!(
        error.contains("expected 8") && error.contains("got 3"),
        "{error}"
    );

    let mut bits = registry::make_bit_flip("bitflip:8", 4, &EnvOptions::default()).unwrap();
    let error = bits.step(&[0, 8, 0, 0]).unwrap_err().to_string();
    assert!(
        error.contains("action 8") && error.contains("8 actions"),
        "{error}"
    );
}

#[test]
fn policy_adversary_needs_a_policy() {
    let mut config = DigitFlipConfig::new(4, 2);
    config.adversary = AdversaryKind::Policy;
    let mut env = DigitFlip::new(config, 4).unwrap();
    let error = env.step(&[0; 4]).unwrap_err().to_string();
    assert!(error.contains("set_adversary_policy"), "{error}");

    let mut plain = DigitFlip::new(DigitFlipConfig::new(4, 2), 4).unwrap();
    let policy = igoal::env::digit_flip::ScriptedOptimal { n: 4, state_len: 6 };
    let error = plain
        .set_adversary_policy(Box::new(policy))
        .unwrap_err()
        .to_string();
    assert!(error.contains("adversary `policy`"), "{error}");
}

#[test]
fn load_state_checks_rows() {
    let mut env = DigitFlip::new(DigitFlipConfig::new(4, 2), 2).unwrap();
    assert!(
        env.load_state(0, &[0, 1, 2, 3, 0, 0], &[0, 0, 0, 0])
            .is_err(),
        "digit 3 > r"
    );
    assert!(
        env.load_state(0, &[0, 1, 2, 2, 4, 0], &[0, 0, 0, 0])
            .is_err(),
        "cursor 4 >= n"
    );
    assert!(
        env.load_state(2, &[0, 1, 2, 2, 0, 0], &[0, 0, 0, 0])
            .is_err(),
        "env index"
    );
    assert!(
        env.load_state(0, &[0, 1, 2], &[0, 0, 0, 0]).is_err(),
        "short row"
    );
    assert!(
        env.load_state(0, &[0, 1, 2, 2, 0, 4], &[0, 0, 0, 0])
            .is_err(),
        "adversary cursor 4 >= n"
    );
    env.load_state(1, &[0, 1, 2, 2, 3, 1], &[0, 0, 0, 1])
        .unwrap();
}

/// A build without the `python` feature has no CLEVR-Play: its ids are an error that names
/// the feature, at every door (the registry, a run config, the CLI), never a panic.
#[cfg(not(feature = "python"))]
#[test]
fn clevr_play_without_python_names_the_feature() {
    let wanted = [
        "clevr-play needs",
        "`python` feature",
        "--no-default-features",
    ];
    let none = EnvOptions::default();
    for id in ["clevr-play", " CLEVR-Play", "clevr-play:1"] {
        check_id(id, &none, &wanted);
        let error = registry::spec(id, &none).unwrap_err().to_string();
        assert!(wanted.iter().all(|word| error.contains(word)), "{error}");
    }
    let mut config = igoal::experiment::preset("her-easy").unwrap();
    config.env = "clevr-play".into();
    let error = config.validate().unwrap_err().to_string();
    assert!(wanted.iter().all(|word| error.contains(word)), "{error}");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
        .args(["bench", "env", "clevr-play", "--envs", "4", "--steps", "1"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "it ran: {stderr}");
    assert!(
        wanted.iter().all(|word| stderr.contains(word)) && !stderr.contains("panicked"),
        "{stderr}"
    );
}
