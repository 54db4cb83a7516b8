//! CLEVR-Play through the physics bridge: goal semantics and auto-reset, walls, layouts,
//! determinism (seeds, threads), adversaries and mirroring, and every way the Python side
//! can fail (non-finite state, exceptions, bad returns, no venv, no GPU).
//!
//! These tests need the kernels' venv (`igoal setup`; scripts/test.sh makes it). Batches
//! stay small: the `mujoco` backend steps about 30k env-steps/s per core, so each test is
//! well under a few seconds.
//!
//! ```text
//! let mut env = registry::make_clevr_play(&"clevr-play".parse().unwrap(), 64, &EnvOptions::default())?;
//! env.step(&[8; 64])?;                  // one kernel call for the whole batch
//! ```

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use igoal::Error;
use igoal::env::clevr_play::{
    self, ARENA_X, ARENA_Y, ClevrPlay, ClevrPlayConfig, GOAL_LEN, MIN_OBJECT_SEPARATION,
    PLAYER_BOUNDS_X, PLAYER_BOUNDS_Y, PLAYER_CLEARANCE, STATE_LEN, ScriptedGreedy,
};
use igoal::env::registry::{self, EnvOptions};
use igoal::env::{
    AdversaryKind, AdversaryPolicy, AntiGoal, BatchEnv, Encoding, MirroredBatch, RowCodec,
};
use igoal::physics::{Backend, KernelConfig, python};

use crate::common::{Threads, Trajectory, random_actions, record, run_on};

fn config(adversary: AdversaryKind) -> ClevrPlayConfig {
    ClevrPlayConfig {
        adversary,
        ..ClevrPlayConfig::default()
    }
}

fn make(adversary: AdversaryKind, num_envs: usize) -> ClevrPlay {
    ClevrPlay::new(config(adversary), num_envs).unwrap_or_else(|error| panic!("{error}"))
}

fn record_on(
    threads: Threads,
    adversary: AdversaryKind,
    num_envs: usize,
    seed: u64,
    steps: usize,
) -> Trajectory<f32> {
    let mut env = make(adversary, num_envs);
    run_on(threads, || record(&mut env, seed, steps))
}

/// Objects at least 0.36 apart, inside the spawn box; the player clear of them; at rest.
fn check_fresh_layout(row: &[f32], what: &str) {
    let point = |i: usize| (row[2 * i] as f64, row[2 * i + 1] as f64);
    let distance = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1);
    for i in 1..6 {
        let (x, y) = point(i);
        assert!(
            (-0.5..=0.5).contains(&x) && (-0.3..=0.5).contains(&y),
            "{what}: object {i} at {x},{y}"
        );
        // f32 rounding of the rows: allow 1e-6.
        assert!(
            distance(point(0), point(i)) >= PLAYER_CLEARANCE - 1e-6,
            "{what}: player overlaps object {i}"
        );
        for j in 1..i {
            assert!(
                distance(point(i), point(j)) >= MIN_OBJECT_SEPARATION - 1e-6,
                "{what}: objects {i},{j} too close"
            );
        }
    }
    assert!(
        row[12..].iter().all(|&v| v == 0.0),
        "{what}: a fresh episode is not at rest"
    );
}

#[test]
fn auto_reset_and_goal_semantics() {
    // The greedy policy reaches many goals, random actions truncate: both paths get used.
    for (adversary, greedy) in [
        (AdversaryKind::None, true),
        (AdversaryKind::None, false),
        (AdversaryKind::Random, true),
    ] {
        let n = 64;
        let mut env = make(adversary, n);
        env.reset(4);
        let max_steps = env.spec().max_steps;
        let codec = env.codec().clone();
        let mut states = vec![0f32; n * STATE_LEN];
        let mut goals = vec![0f32; n * GOAL_LEN];
        let mut previous_goals = vec![0f32; n * GOAL_LEN];
        let mut previous_steps = vec![0u32; n];
        let mut previous_episodes = vec![0u32; n];
        let mut achieved = vec![0f32; n * GOAL_LEN];
        let mut rewards = vec![0f32; n];
        let mut actions = vec![0u32; n];
        let (mut successes, mut truncations) = (0, 0);
        for step in 0..150 {
            env.write_states(&mut states);
            env.write_goals(&mut previous_goals);
            previous_steps.copy_from_slice(env.episode_steps());
            previous_episodes.copy_from_slice(env.episodes());
            if greedy {
                ScriptedGreedy.act_rows(&states, &previous_goals, &mut actions);
            } else {
                actions = random_actions(n, 9, 4, step);
            }
            env.step(&actions).unwrap();
            env.write_states(&mut states);
            env.write_goals(&mut goals);
            // The reward of the step is the codec's reward of the state it ended in.
            let mut ended = states.clone();
            for env_index in 0..n {
                if env.terminated()[env_index] || env.truncated()[env_index] {
                    ended[env_index * STATE_LEN..(env_index + 1) * STATE_LEN].copy_from_slice(
                        &env.final_states()[env_index * STATE_LEN..(env_index + 1) * STATE_LEN],
                    );
                }
            }
            codec.achieved_goals(&ended, &mut achieved);
            codec.compute_reward(&achieved, &previous_goals, &mut rewards);
            for e in 0..n {
                let (reward, term, trunc) =
                    (env.rewards()[e], env.terminated()[e], env.truncated()[e]);
                assert_eq!(
                    reward, rewards[e],
                    "{adversary}: env {e} reward differs from compute_reward"
                );
                assert_eq!(reward == 0.0, term, "reward 0 exactly on termination");
                assert!(!(term && trunc), "terminated and truncated at once");
                assert_eq!(
                    trunc,
                    !term && previous_steps[e] + 1 == max_steps,
                    "truncation only at the limit"
                );
                if term || trunc {
                    successes += term as usize;
                    truncations += trunc as usize;
                    assert_eq!(env.episode_steps()[e], 0);
                    assert_eq!(env.episodes()[e], previous_episodes[e] + 1);
                    let row = &states[e * STATE_LEN..(e + 1) * STATE_LEN];
                    check_fresh_layout(row, "auto-reset");
                    let fresh = clevr_play::reached(
                        [row[0], row[1]],
                        [goals[2 * e], goals[2 * e + 1]],
                        0.1,
                    );
                    assert!(!fresh, "a fresh episode starts at its goal");
                } else {
                    assert_eq!(env.episode_steps()[e], previous_steps[e] + 1);
                    assert_eq!(&goals[2 * e..2 * e + 2], &previous_goals[2 * e..2 * e + 2]);
                }
            }
        }
        eprintln!("{adversary} greedy={greedy}: {successes} successes, {truncations} truncations");
        assert!(truncations > 0, "no episode hit the step limit");
        if greedy {
            assert!(
                successes >= 64,
                "the greedy policy reached only {successes} goals"
            );
        }
    }
}

/// An auto-reset starts exactly the episode `draw_episode` draws from the env's new stream,
/// whether its start was drawn ahead during the kernel call (the usual case) or on the spot:
/// also right after a reset with another seed, when every row drawn ahead is stale.
#[test]
fn auto_resets_start_the_episode_their_stream_draws() {
    let n = 16;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut env = make(AdversaryKind::None, n);
    let radius = env.config().success_radius;
    let mut resets = 0;
    pool.install(|| {
        for (seed, steps) in [(1u64, 120usize), (2, 60)] {
            env.reset(seed);
            for step in 0..steps {
                let before = env.episodes().to_vec();
                env.step(&random_actions(n, 9, seed, step)).unwrap();
                let mut goals = vec![0f32; n * GOAL_LEN];
                env.write_goals(&mut goals);
                for e in (0..n).filter(|&e| env.episodes()[e] != before[e]) {
                    resets += 1;
                    let (mut qpos, mut qvel, mut goal) = ([0.0; 12], [1.0; 12], [0f32; 2]);
                    let key = igoal::rng::StreamKey(env.streams()[e]);
                    clevr_play::draw_episode(key, radius, &mut qpos, &mut qvel, &mut goal);
                    assert_eq!(
                        &env.qpos()[e * 12..(e + 1) * 12],
                        &qpos,
                        "seed {seed} env {e}"
                    );
                    assert!(env.qvel()[e * 12..(e + 1) * 12].iter().all(|&v| v == 0.0));
                    assert_eq!(&goals[e * GOAL_LEN..(e + 1) * GOAL_LEN], &goal);
                }
            }
        }
    });
    // Every env truncates at step 50 at the latest: at least 3 resets each.
    assert!(resets >= 3 * n, "{resets} resets");
}

#[test]
fn the_player_never_leaves_the_walls() {
    let n = 128;
    let mut env = make(AdversaryKind::Random, n);
    env.reset(8);
    let margin = 0.01; // soft contacts: a body pushed into a wall may overlap it by mm
    for step in 0..200 {
        // Long runs of one direction drive the player (and what it pushes) into the walls.
        let actions: Vec<u32> = random_actions(n, 9, 8, step / 25);
        env.step(&actions).unwrap();
        for row in env.qpos().chunks_exact(12) {
            assert!(
                row[0] >= PLAYER_BOUNDS_X.0 - margin && row[0] <= PLAYER_BOUNDS_X.1 + margin,
                "player x {}",
                row[0]
            );
            assert!(
                row[1] >= PLAYER_BOUNDS_Y.0 - margin && row[1] <= PLAYER_BOUNDS_Y.1 + margin,
                "player y {}",
                row[1]
            );
            for object in row[2..].chunks_exact(2) {
                assert!(
                    object[0] >= ARENA_X.0 - margin && object[0] <= ARENA_X.1 + margin,
                    "object x {}",
                    object[0]
                );
                assert!(
                    object[1] >= ARENA_Y.0 - margin && object[1] <= ARENA_Y.1 + margin,
                    "object y {}",
                    object[1]
                );
            }
        }
    }
}

#[test]
fn layouts_respect_the_spacing() {
    let n = 1024;
    let mut env = make(AdversaryKind::None, n);
    for seed in [0, 1, 2] {
        env.reset(seed);
        let mut states = vec![0f32; n * STATE_LEN];
        env.write_states(&mut states);
        for (index, row) in states.chunks_exact(STATE_LEN).enumerate() {
            check_fresh_layout(row, &format!("seed {seed} env {index}"));
        }
    }
}

#[test]
fn same_seed_same_trajectory_other_seed_different() {
    for adversary in [
        AdversaryKind::None,
        AdversaryKind::Random,
        AdversaryKind::Competent,
    ] {
        let a = record_on(Threads::Team(1), adversary, 32, 11, 60);
        let b = record_on(Threads::Team(1), adversary, 32, 11, 60);
        assert!(a == b, "{adversary}: same seed gave different trajectories");
        let c = record_on(Threads::Team(1), adversary, 32, 12, 60);
        assert_ne!(
            a.states, c.states,
            "{adversary}: another seed gave the same states"
        );
    }
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    // 2500 envs: two chunks on two threads, so two threads really split the batch.
    for adversary in [AdversaryKind::None, AdversaryKind::Competent] {
        let one = record_on(Threads::Team(1), adversary, 2500, 5, 12);
        for threads in [Threads::Team(2), Threads::Rayon(2)] {
            let other = record_on(threads, adversary, 2500, 5, 12);
            assert!(one == other, "{adversary}: 1 thread and {threads:?} differ");
        }
    }
}

#[test]
fn competent_adversary_drives_the_player_to_the_farthest_corner() {
    let n = 64;
    let mut env = make(AdversaryKind::Competent, n);
    env.reset(13);
    let distance = |env: &ClevrPlay| -> Vec<f64> {
        env.qpos()
            .chunks_exact(12)
            .zip(env.anti_goals().chunks_exact(2))
            .map(|(q, a)| (q[0] - a[0] as f64).hypot(q[1] - a[1] as f64))
            .collect()
    };
    let before = distance(&env);
    // The agent does nothing; 40 adversary moves are 4 s of pushing at up to 0.6 m/s.
    for _ in 0..40 {
        env.step(&vec![8; n]).unwrap();
    }
    let after = distance(&env);
    let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len() as f64;
    eprintln!(
        "mean distance to the anti-goal: {:.3} -> {:.3}",
        mean(&before),
        mean(&after)
    );
    assert!(mean(&after) < 0.35 * mean(&before));
    let near = after.iter().filter(|&&d| d < 0.3).count();
    assert!(
        near >= n / 2,
        "only {near} of {n} players reached the corner"
    );
}

/// One batch a policy adversary was shown: states, goals, active flags.
type Shown = (Vec<f32>, Vec<f32>, Vec<bool>);

/// Records what a policy adversary was shown and answers like the competent adversary.
struct Recording {
    seen: Arc<Mutex<Vec<Shown>>>,
}

impl AdversaryPolicy<f32> for Recording {
    fn act(&mut self, batch: &MirroredBatch<'_, f32>, actions: &mut [u32]) -> igoal::Result<()> {
        self.seen.lock().unwrap().push((
            batch.states.to_vec(),
            batch.goals.to_vec(),
            batch.active.to_vec(),
        ));
        ScriptedGreedy.act_rows(batch.states, batch.goals, actions);
        Ok(())
    }
}

#[test]
fn policy_adversary_sees_the_mirrored_rows_and_greedy_is_competent() {
    let n = 48;
    let competent = record_on(Threads::Team(1), AdversaryKind::Competent, n, 21, 40);
    let seen = Arc::new(Mutex::new(Vec::new()));
    let mut env = make(AdversaryKind::Policy, n);
    assert!(
        env.step(&vec![0; n]).is_err(),
        "stepping a policy env with no policy must fail"
    );
    env.set_adversary_policy(Box::new(Recording { seen: seen.clone() }))
        .unwrap();
    let policy = record(&mut env, 21, 40);
    assert!(
        policy == competent,
        "the greedy policy on mirrored rows is not the competent adversary"
    );
    let seen = seen.lock().unwrap();
    assert_eq!(seen.len(), 40);
    for (states, goals, active) in seen.iter() {
        assert_eq!(states.len(), n * STATE_LEN);
        // The mirrored goal is the farthest corner of the agent's goal.
        for goal in goals.chunks_exact(2) {
            assert!(
                goal[0].abs() == 0.6 && (goal[1] == -0.3 || goal[1] == 0.7),
                "{goal:?}"
            );
        }
        assert_eq!(active.len(), n);
    }
    let mut other = make(AdversaryKind::Random, 4);
    assert!(
        other
            .set_adversary_policy(Box::new(ScriptedGreedy))
            .is_err()
    );
}

#[test]
fn codec_encodes_raw_floats_and_rewards_by_distance() {
    let env = make(AdversaryKind::None, 2);
    let codec = env.codec();
    let state: Vec<f32> = (0..STATE_LEN).map(|i| i as f32 * 0.01).collect();
    let goal = [0.3f32, 0.4];
    for encoding in [Encoding::OneHot, Encoding::Raw] {
        assert_eq!(codec.encoded_len(encoding).input(), STATE_LEN + GOAL_LEN);
        let mut out = vec![0f32; STATE_LEN + GOAL_LEN];
        codec.encode(&state, &goal, encoding, &mut out);
        assert_eq!(&out[..STATE_LEN], &state[..]);
        assert_eq!(&out[STATE_LEN..], &goal);
    }
    let mut achieved = [0f32; 2];
    codec.achieved_goals(&state, &mut achieved);
    assert_eq!(achieved, [0.0, 0.01]);
    let mut rewards = [0f32; 3];
    codec.compute_reward(
        &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        &[0.0, 0.099, 0.0, 0.101, 0.06, 0.06],
        &mut rewards,
    );
    assert_eq!(rewards, [0.0, -1.0, 0.0]);
    assert_eq!(env.spec().dtype, "float32");
    assert_eq!(env.spec().num_actions, 9);
    assert_eq!(env.spec().max_steps, clevr_play::DEFAULT_MAX_STEPS);
}

#[test]
fn load_state_places_the_player_and_the_goal() {
    let mut env = make(AdversaryKind::None, 2);
    let mut qpos = [
        0.0, -0.2, -0.4, 0.0, 0.0, 0.3, 0.4, 0.0, -0.4, 0.5, 0.4, 0.5,
    ];
    // One move east from rest covers 0.0164 m (kernels/README.md: 0.164 m/s after a move).
    env.load_state(1, &qpos, &[0.0; 12], [0.05, -0.2]).unwrap();
    env.step(&[8, 2]).unwrap();
    // It reached the goal, so it was reset: the final state holds the move.
    let x = env.final_states()[STATE_LEN];
    assert!((x - 0.0164).abs() < 2e-3, "x after one move east: {x}");
    assert_eq!(
        env.rewards()[1],
        0.0,
        "0.0164 from a goal 0.05 away is within 0.1"
    );
    assert!(env.terminated()[1]);
    qpos[0] = f64::NAN;
    assert!(matches!(
        env.load_state(0, &qpos, &[0.0; 12], [0.0, 0.0]),
        Err(Error::Parameter { .. })
    ));
    assert!(
        env.load_state(0, &[0.0; 12], &[0.0; 12], [2.0, 0.0])
            .is_err(),
        "goal outside the arena"
    );
    assert!(
        env.load_state(5, &[0.0; 12], &[0.0; 12], [0.0, 0.0])
            .is_err(),
        "env out of range"
    );
}

#[test]
fn bad_actions_and_options_are_errors() {
    let mut env = make(AdversaryKind::None, 4);
    let error = env.step(&[0, 9, 0, 0]).unwrap_err();
    assert!(
        matches!(
            error,
            Error::Action {
                env: 1,
                action: 9,
                ..
            }
        ),
        "{error}"
    );
    assert!(env.step(&[0; 3]).is_err(), "wrong length");
    let with = |backend: Option<&str>, anti_goal| EnvOptions {
        backend: backend.map(String::from),
        anti_goal,
        ..EnvOptions::default()
    };
    let cases = [
        (
            "digitflip:4,2",
            with(Some("mujoco"), AntiGoal::Farthest),
            "physics backend",
        ),
        (
            "clevr-play",
            with(Some("bullet"), AntiGoal::Farthest),
            "mujoco, mjx, warp",
        ),
        ("clevr-play", with(None, AntiGoal::Halfway), "farthest"),
    ];
    for (id, options, needle) in cases {
        let error = registry::parse(id)
            .and_then(|id| registry::make(&id, 4, &options))
            .err()
            .unwrap_or_else(|| panic!("{id} {options:?} built"));
        assert!(
            error.to_string().contains(needle),
            "{id}: `{error}` lacks `{needle}`"
        );
    }
    // EnvOptions stays serde-compatible: old files without `backend` still load.
    let options: EnvOptions = serde_json::from_str(r#"{"adversary": "random"}"#).unwrap();
    assert_eq!(options.backend, None);
    assert!(registry::make(&"clevr-play".parse().unwrap(), 4, &options).is_ok());
}

// ---------------------------------------------------------------------------------------
// The Python side failing
// ---------------------------------------------------------------------------------------

/// A fake kernel module: the real `mujoco` kernel, misbehaving on its third call as `mode`
/// says. Written to a per-process temporary directory.
fn fake_kernel(mode: &str) -> KernelConfig {
    let dir = std::env::temp_dir().join(format!("igoal-fake-kernels-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("igoal_fake_base.py"),
        r#"
import numpy as np
import igoal_kernels

class FakeKernel:
    def __init__(self, mode, num_envs, **options):
        self.inner = igoal_kernels.make_kernel("mujoco", num_envs, **options)
        self.mode = mode
        self.calls = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, qpos, qvel, agent_action, adversary_action=None, out_qpos=None, out_qvel=None):
        self.calls += 1
        q, v = self.inner.step(qpos, qvel, agent_action, adversary_action,
                               out_qpos=out_qpos, out_qvel=out_qvel)
        if self.mode == "copy":
            return q.copy(), v.copy()
        if self.calls == 3:
            if self.mode == "nan":
                q[2, 0] = np.nan
                v[5, 3] = np.inf
            elif self.mode == "raise":
                raise igoal_kernels.NonFiniteStateError(np.array([1, 4]), "fake")
            elif self.mode == "shape":
                return q[:, :6].copy(), v
            elif self.mode == "dtype":
                return q.astype(np.float32), v
        return q, v

def factory(mode):
    return lambda backend, num_envs, **options: FakeKernel(mode, num_envs, **options)
"#,
    )
    .unwrap();
    let module = format!("igoal_fake_{mode}");
    std::fs::write(
        dir.join(format!("{module}.py")),
        format!("from igoal_fake_base import factory\nmake_kernel = factory({mode:?})\n"),
    )
    .unwrap();
    KernelConfig {
        module,
        python_path: vec![dir],
        ..KernelConfig::default()
    }
}

fn run_fake(mode: &str, steps: usize) -> igoal::Result<ClevrPlay> {
    let mut env = ClevrPlay::new(
        ClevrPlayConfig {
            kernel: fake_kernel(mode),
            ..ClevrPlayConfig::default()
        },
        8,
    )?;
    for step in 0..steps {
        env.step(&random_actions(8, 9, 1, step))?;
    }
    Ok(env)
}

#[test]
fn nan_from_a_kernel_names_the_env_ids_and_the_step() {
    let error = run_fake("nan", 5).err().expect("NaN must be an error");
    eprintln!("{error}");
    match &error {
        Error::Physics {
            step,
            env_ids,
            backend,
            ..
        } => {
            assert_eq!(
                (*step, env_ids.as_slice(), backend.as_str()),
                (2, &[2usize, 5][..], "mujoco")
            );
        }
        other => panic!("expected a physics error, got {other}"),
    }
    let text = error.to_string();
    assert!(
        text.contains("step 2") && text.contains("env ids [2, 5]"),
        "{text}"
    );
}

#[test]
fn a_kernel_exception_names_its_env_ids_and_the_step() {
    let error = run_fake("raise", 5)
        .err()
        .expect("the exception must be an error");
    let text = error.to_string();
    eprintln!("{text}");
    assert!(
        matches!(&error, Error::Physics { step: 2, env_ids, .. } if env_ids == &[1, 4]),
        "{text}"
    );
    assert!(
        text.contains("NonFiniteStateError") && text.contains("env ids [1, 4]"),
        "{text}"
    );
}

#[test]
fn returned_arrays_are_checked_or_copied() {
    for mode in ["shape", "dtype"] {
        let error = run_fake(mode, 5)
            .err()
            .unwrap_or_else(|| panic!("{mode}: a bad return must be an error"));
        let text = error.to_string();
        eprintln!("{mode}: {text}");
        assert!(
            matches!(error, Error::Physics { step: 2, .. })
                && (text.contains("float64") || text.contains("shape")),
            "{text}"
        );
    }
    // A kernel that returns fresh arrays instead of writing in place still gives the same
    // trajectory (the bridge copies them in).
    let fresh = run_fake("copy", 6).unwrap();
    let mut real = make(AdversaryKind::None, 8);
    real.reset(0);
    for step in 0..6 {
        real.step(&random_actions(8, 9, 1, step)).unwrap();
    }
    assert_eq!(fresh.qpos(), real.qpos());
    assert_eq!(fresh.qvel(), real.qvel());
}

#[test]
fn a_missing_venv_is_a_setup_error() {
    let empty = std::env::temp_dir().join(format!("igoal-empty-venv-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    let missing = PathBuf::from("/nonexistent/igoal-venv");
    for venv in [empty.clone(), missing] {
        let config = ClevrPlayConfig {
            kernel: KernelConfig {
                venv: Some(venv.clone()),
                ..KernelConfig::default()
            },
            ..ClevrPlayConfig::default()
        };
        let error = ClevrPlay::new(config, 4)
            .err()
            .expect("no venv must be an error");
        let text = error.to_string();
        assert!(matches!(error, Error::Setup { .. }), "{text}");
        assert!(
            text.contains("igoal setup") && text.contains(&venv.display().to_string()),
            "{text}"
        );
    }
    // The venv search itself, without Python.
    assert!(matches!(
        python::site_packages(&empty, 3, 11),
        Err(Error::Setup { .. })
    ));
    // A module the venv lacks is a setup error too.
    let config = ClevrPlayConfig {
        kernel: KernelConfig {
            module: "igoal_no_such_kernels".into(),
            ..KernelConfig::default()
        },
        ..ClevrPlayConfig::default()
    };
    let text = ClevrPlay::new(config, 4).err().unwrap().to_string();
    assert!(
        text.contains("igoal_no_such_kernels") && text.contains("igoal setup"),
        "{text}"
    );
}

#[test]
fn the_cli_names_the_setup_command_without_a_venv() {
    let empty = std::env::temp_dir().join(format!("igoal-cli-empty-venv-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    let picture = empty.join("scene.png");
    let reproduced = empty.join("reproduce");
    let commands = [
        vec!["bench", "env", "clevr-play", "--envs", "4", "--steps", "1"],
        vec!["render", "clevr-play", "--out", picture.to_str().unwrap()],
        // Refused before its DigitFlip sets run, not at its first CLEVR-Play preset.
        vec![
            "reproduce",
            "all",
            "--smoke",
            "--out",
            reproduced.to_str().unwrap(),
        ],
    ];
    for args in commands {
        let output = std::process::Command::new(env!("CARGO_BIN_EXE_igoal"))
            .args(&args)
            .env(python::VENV_VARIABLE, &empty)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            !output.status.success(),
            "{args:?} ran without a venv: {stderr}"
        );
        assert!(
            stderr.contains("igoal setup") && !stderr.contains("panicked"),
            "{args:?}: {stderr}"
        );
    }
    assert!(!picture.exists());
    assert!(
        !reproduced.exists(),
        "reproduce all ran a set before refusing"
    );
}

#[test]
fn the_gpu_backend_without_a_gpu_is_a_clear_error() {
    let options = EnvOptions {
        backend: Some("warp".into()),
        ..EnvOptions::default()
    };
    match registry::make_clevr_play(&"clevr-play".parse().unwrap(), 16, &options) {
        Ok(mut env) => {
            eprintln!("warp: a CUDA GPU is present; stepping it");
            for step in 0..5 {
                env.step(&random_actions(16, 9, 2, step)).unwrap();
            }
        }
        Err(error) => {
            let text = error.to_string();
            eprintln!("skipping the warp run (no usable CUDA GPU here): {text}");
            assert!(
                text.contains("warp") && (text.contains("CUDA") || text.contains("--gpu")),
                "{text}"
            );
        }
    }
}

/// MJX compiles for 10-20 s on the 2-core CPU: opt in with IGOAL_HEAVY_TESTS=1.
#[test]
#[ignore = "heavy: MJX compiles for 10-20 s on CPU"]
fn mjx_agrees_with_mujoco_step_by_step() {
    let build = |backend| {
        ClevrPlay::new(
            ClevrPlayConfig {
                kernel: KernelConfig {
                    backend,
                    ..KernelConfig::default()
                },
                ..ClevrPlayConfig::default()
            },
            16,
        )
        .unwrap()
    };
    let (mut mujoco, mut mjx) = (build(Backend::Mujoco), build(Backend::Mjx));
    mujoco.reset(3);
    mjx.reset(3);
    for step in 0..5 {
        let actions = random_actions(16, 9, 3, step);
        mujoco.step(&actions).unwrap();
        mjx.step(&actions).unwrap();
        let worst = mujoco
            .qpos()
            .iter()
            .zip(mjx.qpos())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        // kernels/README.md: random layouts within 1e-3 over 10 steps.
        assert!(worst < 1e-3, "step {step}: mjx differs by {worst}");
    }
}

/// A CLEVR-Play run config on the paper's CLEVR-Play settings, 16 envs, one seed.
fn learning_config(algo: igoal::algo::Algo, steps: u64) -> igoal::run::RunConfig {
    let mut config = igoal::run::RunConfig::for_env(&"clevr-play".parse().unwrap());
    config.algo = algo;
    config.seeds = 1;
    config.steps = steps;
    config.eval.interval = steps;
    config.eval.episodes = 100;
    config.igoal.interval = steps / 2;
    config.dqn.buffer_size = 50_000;
    config
}

#[test]
fn the_low_level_learns_on_a_tiny_budget() {
    // Measured: seed 0 reaches about 0.95 after 6000 env steps on 16 envs (the presets'
    // median passes 0.9 near 5000); the threshold leaves room for nothing but a real bug.
    let config = learning_config(igoal::algo::Algo::Her, 6000);
    let summary = igoal::run::run(&config, None, &|_, _| {}).unwrap();
    let success = summary.final_success[0];
    assert!(
        success >= 0.8,
        "HER on CLEVR-Play after 6000 steps: {success}"
    );
}

#[test]
fn eher_cher_rnd_and_igoal_train_on_clevr_play() {
    use igoal::algo::{Algo, AlgoName};
    use igoal::env::{Adversary, IgoalMode};
    for algo in [AlgoName::Eher, AlgoName::CherRnd, AlgoName::Igoal] {
        let mut config = learning_config(algo.relabelling().unwrap_or(Algo::Eher), 800);
        config.dqn.learning_starts = 200;
        if algo == AlgoName::Igoal {
            config.env_options.adversary = Adversary::Igoal(IgoalMode::Latest);
            config.eval.adversary = Adversary::Random;
        }
        let summary = igoal::run::run(&config, None, &|_, _| {}).unwrap();
        let run = &summary.runs[0];
        assert_eq!(run.evals.len(), 1, "{algo}");
        assert!(run.gradient_steps > 0, "{algo}");
        let expected_snapshots = if algo == AlgoName::Igoal { 2 } else { 0 };
        assert_eq!(run.snapshots.len(), expected_snapshots, "{algo}");
        if algo != AlgoName::Igoal {
            assert!(run.evals[0].ranked_fraction > 0.0, "{algo} ranked nothing");
        }
    }
}
