//! Property tests (fuzzing) of what igoal reads from files: the run config and experiment
//! parser (arbitrary bytes, and arbitrary TOML over the config's own keys), the sweep file
//! parser, the snapshot loader and the checkpoint decoder (arbitrary bytes, and valid files
//! with random byte flips, truncations and huge length fields), down to a trainer
//! restoring a damaged payload whose checksum was made to match. Every input must give a
//! named error or a success: never a panic, and never one allocation larger than
//! [`bound`] of the input's size (a length field of 2^60 is an error, not an attempt to
//! allocate it). A hang would show as this test binary's timeout.
//!
//! A counting global allocator in its own test binary records the largest allocation of
//! the current thread. Each property runs `IGOAL_FUZZ_CASES` cases (default 128; the
//! trainer's, which trains, an eighth of that); longer by hand: `IGOAL_FUZZ_CASES=20000 cargo nextest run --release --test
//! fuzz`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use igoal::checkpoint::{self, Decoder, Encoder, Header};
use igoal::nn::{Mlp, SnapshotMeta};
use igoal::run::{Experiment, RunConfig};
use proptest::prelude::*;

struct Largest;

thread_local! {
    /// The largest allocation of this thread since [`bounded`] reset it (const-initialised,
    /// no destructor: safe to touch from the allocator).
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|largest| largest.set(largest.get().max(size)));
}

// SAFETY: forwards every call to the system allocator unchanged; only records sizes.
unsafe impl GlobalAlloc for Largest {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Largest = Largest;

/// The stated bound on any one allocation while reading `input` bytes: 1 MiB plus 64
/// bytes per input byte (a parsed TOML value, a network of the file's own parameters).
fn bound(input: usize) -> usize {
    (1 << 20) + 64 * input
}

/// Runs `body`, then fails if one allocation on this thread exceeded `limit` bytes.
fn bounded<R>(limit: usize, what: &str, body: impl FnOnce() -> R) -> R {
    LARGEST.with(|largest| largest.set(0));
    let result = body();
    let largest = LARGEST.with(Cell::get);
    assert!(
        largest <= limit,
        "{what}: one allocation of {largest} bytes, past the bound of {limit}"
    );
    result
}

/// `IGOAL_FUZZ_CASES` cases (default 128), divided by `cost` for the slow properties.
fn config(cost: u32) -> ProptestConfig {
    let cases: u32 = std::env::var("IGOAL_FUZZ_CASES")
        .ok()
        .and_then(|value| value.parse().ok())
        .unwrap_or(128);
    ProptestConfig {
        cases: (cases / cost).max(4),
        // Shrinking a failure is what a developer runs by hand; CI wants the first case.
        max_shrink_iters: 256,
        ..ProptestConfig::default()
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("igoal-fuzz-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The dotted run config keys the generators write (and a few that are not keys).
const KEYS: &[&str] = &[
    "env",
    "algo",
    "seeds",
    "first_seed",
    "steps",
    "num_envs",
    "checkpoint_interval",
    "dqn.hidden",
    "dqn.dueling",
    "dqn.learning_rate",
    "dqn.batch_size",
    "dqn.gamma",
    "dqn.buffer_size",
    "dqn.learning_starts",
    "dqn.train_freq",
    "dqn.gradient_steps",
    "dqn.target_update_interval",
    "dqn.tau",
    "dqn.epsilon_start",
    "dqn.relabel.mu",
    "dqn.relabel.k",
    "eval.interval",
    "eval.episodes",
    "eval.adversary",
    "env_options.adversary",
    "env_options.anti_goal",
    "env_options.max_steps",
    "igoal.mode",
    "igoal.interval",
    "igoal.base",
    "rnd.hidden",
    "no_such_key",
    "dqn.no_such_key",
];

/// Strings that mean something to the config (env ids, algos, modes) and some that do not.
const STRINGS: &[&str] = &[
    "digitflip:4,2",
    "digitflip:9,3",
    "digitflip:64,254",
    "digitflip:0,0",
    "digitflip:99999999999,1",
    "bitflip:8",
    "bitflip:0",
    "her",
    "eher",
    "cher-rnd",
    "igoal",
    "dqn",
    "random",
    "none",
    "pool",
    "latest",
    "halfway",
    "snapshot:/nonexistent.safetensors",
    "",
    "\u{0}",
];

fn integer() -> impl Strategy<Value = i64> {
    prop_oneof![
        any::<i64>(),
        prop::sample::select(vec![
            0,
            1,
            -1,
            2,
            3,
            8,
            64,
            4096,
            65536,
            65537,
            1 << 26,
            1 << 40,
            1 << 60,
            i64::MAX,
            i64::MIN,
        ]),
    ]
}

fn leaf() -> impl Strategy<Value = toml::Value> {
    prop_oneof![
        integer().prop_map(toml::Value::Integer),
        any::<f64>().prop_map(toml::Value::Float),
        prop::sample::select(vec![
            0.0,
            0.5,
            1.0,
            -1.0,
            1e-3,
            f64::NAN,
            f64::INFINITY,
            1e300
        ])
        .prop_map(toml::Value::Float),
        any::<bool>().prop_map(toml::Value::Boolean),
        prop::sample::select(STRINGS).prop_map(|text| toml::Value::String(text.into())),
        "[a-z0-9:,._-]{0,12}".prop_map(toml::Value::String),
    ]
}

fn value() -> impl Strategy<Value = toml::Value> {
    leaf().prop_recursive(2, 12, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(toml::Value::Array),
            prop::collection::vec((prop::sample::select(KEYS), inner), 0..3)
                .prop_map(|pairs| toml::Value::Table(table(pairs))),
        ]
    })
}

/// A table of dotted keys (a key that collides with an earlier one is dropped).
fn table(pairs: Vec<(&str, toml::Value)>) -> toml::Table {
    fn insert(table: &mut toml::Table, parts: &[&str], value: toml::Value) {
        match parts {
            [] => {}
            [leaf] => {
                table.entry(leaf.to_string()).or_insert(value);
            }
            [parent, rest @ ..] => {
                let entry = table
                    .entry(parent.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                if let toml::Value::Table(inner) = entry {
                    insert(inner, rest, value);
                }
            }
        }
    }
    let mut table = toml::Table::new();
    for (key, value) in pairs {
        insert(&mut table, &key.split('.').collect::<Vec<_>>(), value);
    }
    table
}

fn config_table() -> impl Strategy<Value = toml::Table> {
    prop::collection::vec((prop::sample::select(KEYS), value()), 0..10).prop_map(table)
}

/// What a config text must give: a named error (naming `fuzz.toml`), or a config whose
/// validation, warnings and TOML do not panic and whose TOML reads back the same.
fn check_config_text(text: &str) {
    match RunConfig::from_toml(text, "fuzz.toml") {
        Ok(config) => {
            let _ = config.validate();
            let _ = config.warnings();
            let again = RunConfig::from_toml(&config.to_toml(), "again.toml")
                .unwrap_or_else(|error| panic!("its own TOML does not read back: {error}"));
            assert_eq!(again.to_toml(), config.to_toml(), "the TOML round trip");
        }
        Err(error) => {
            let message = error.to_string();
            assert!(message.contains("fuzz.toml"), "unnamed: {message}");
        }
    }
    if let Ok(experiment) = Experiment::from_toml(text, "fuzz.toml") {
        let _ = experiment.validate();
    }
}

/// A sweep file: a base, run config keys, a `[grid]` and a `[random]` table.
#[cfg(feature = "sweep")]
fn sweep_text() -> impl Strategy<Value = String> {
    let base = prop::option::of(prop::sample::select(vec![
        "her-easy-4-2",
        "eher-easy",
        "her-bitflip-50",
        "no-such-preset",
        "missing.toml",
        "/dev/zero",
    ]));
    let grid = prop::collection::vec(
        (
            prop::sample::select(KEYS),
            prop::collection::vec(leaf(), 0..4),
        ),
        0..3,
    );
    let distribution = prop_oneof![
        (leaf(), leaf()).prop_map(|(a, b)| format!("{{ uniform = [{a}, {b}] }}")),
        (leaf(), leaf()).prop_map(|(a, b)| format!("{{ loguniform = [{a}, {b}] }}")),
        prop::collection::vec(leaf(), 0..4).prop_map(|values| {
            let values: Vec<String> = values.iter().map(ToString::to_string).collect();
            format!("{{ choice = [{}] }}", values.join(", "))
        }),
        value().prop_map(|value| value.to_string()),
    ];
    let samples = prop::sample::select(vec![1i64, 2, 3, 0, -5, 10_001, 1 << 40, i64::MAX]);
    let random = prop::option::of((
        samples,
        integer(),
        prop::collection::vec((prop::sample::select(KEYS), distribution), 0..3),
    ));
    (base, config_table(), grid, random).prop_map(|(base, fixed, grid, random)| {
        let mut text = String::new();
        if let Some(base) = base {
            text.push_str(&format!("base = \"{base}\"\n"));
        }
        text.push_str(&toml::to_string(&fixed).unwrap_or_default());
        text.push_str("\n[grid]\n");
        for (key, values) in grid {
            let values: Vec<String> = values.iter().map(ToString::to_string).collect();
            text.push_str(&format!("\"{key}\" = [{}]\n", values.join(", ")));
        }
        if let Some((samples, seed, keys)) = random {
            text.push_str(&format!("\n[random]\nsamples = {samples}\nseed = {seed}\n"));
            for (key, distribution) in keys {
                text.push_str(&format!("\"{key}\" = {distribution}\n"));
            }
        }
        text
    })
}

#[cfg(feature = "sweep")]
fn check_sweep_text(text: &str, dir: &Path) {
    use igoal::sweep::{MAX_TRIALS, Sweep, Trial};
    // The trials a sweep resolves to are bounded too: at most MAX_TRIALS of them.
    let limit = bound(text.len()) + MAX_TRIALS * std::mem::size_of::<Trial>();
    let parsed = bounded(limit, "Sweep::from_toml", || {
        Sweep::from_toml(text, "fuzz.toml", dir)
    });
    match parsed {
        Ok(sweep) => {
            assert!(!sweep.trials.is_empty() && sweep.trials.len() <= MAX_TRIALS);
            let _ = sweep.validate();
            let _ = sweep.total_steps();
            for trial in &sweep.trials {
                let _ = (trial.overrides_json(), trial.label());
            }
        }
        Err(error) => {
            let message = error.to_string();
            assert!(message.contains("fuzz.toml"), "unnamed: {message}");
        }
    }
}

/// A valid snapshot's bytes.
fn snapshot_bytes() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let network = Mlp::new(&[6, 8, 3], 5).unwrap();
        let meta = SnapshotMeta::for_network(&network, "digitflip:3,2", 100, "abc");
        let path = scratch("snapshot").join("valid.safetensors");
        igoal::nn::save(&path, &network, &meta).unwrap();
        std::fs::read(&path).unwrap()
    })
}

fn check_snapshot_bytes(bytes: &[u8]) {
    let path = Path::new("fuzzed.safetensors");
    let decoded = bounded(bound(bytes.len()), "snapshot decode", || {
        igoal::nn::snapshot::decode_bytes(path, bytes)
    });
    match decoded {
        Ok((network, _)) => assert!(network.first_non_finite().is_none()),
        Err(error) => {
            let message = error.to_string();
            assert!(message.contains("fuzzed.safetensors"), "unnamed: {message}");
        }
    }
}

/// A valid checkpoint file's bytes: a header and a payload of the encoder's kinds.
fn checkpoint_bytes() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let mut payload = Encoder::new();
        payload.section("trainer");
        payload.u64(7);
        payload.str("digitflip:4,2");
        payload.slice(&[1.5f32, -2.0, 3.25]);
        payload.slice(&[9u64, 10]);
        let header = Header {
            env_id: "digitflip:4,2".into(),
            config_hash: "abc".into(),
            seed: 3,
            env_steps: 400,
        };
        let path = scratch("checkpoint").join("valid.ckpt");
        checkpoint::write(&path, &header, &payload.into_bytes()).unwrap();
        std::fs::read(&path).unwrap()
    })
}

/// Reads a payload as the valid one is laid out; any damage is a named error.
fn read_payload(bytes: &[u8]) -> igoal::Result<()> {
    let mut input = Decoder::new(bytes);
    input.section("trainer")?;
    input.u64("a counter")?;
    input.str("a name")?;
    let mut floats = [0f32; 3];
    input.fill("floats", &mut floats)?;
    input.vec::<u64>("words")?;
    input.finish()
}

fn check_checkpoint_bytes(bytes: &[u8]) {
    let path = Path::new("fuzzed.ckpt");
    bounded(bound(bytes.len()), "checkpoint decode", || {
        match checkpoint::decode(path, bytes, "digitflip:4,2", "abc") {
            Ok((_, payload)) => {
                let _ = read_payload(&payload);
            }
            Err(error) => {
                let message = error.to_string();
                assert!(message.contains("fuzzed.ckpt"), "unnamed: {message}");
            }
        }
        // The payload reader on the raw bytes, too: every length it reads is checked.
        let _ = read_payload(bytes);
        let _ = Decoder::new(bytes).vec::<f64>("anything");
        let _ = Decoder::new(bytes).str("anything");
    });
}

/// Damage to a valid file: byte flips, then a truncation, then a word overwritten with a
/// huge value (a length field of 2^60, say).
#[derive(Clone, Debug)]
struct Damage {
    flips: Vec<(prop::sample::Index, u8)>,
    keep: Option<prop::sample::Index>,
    word: Option<(prop::sample::Index, u64)>,
}

fn damage() -> impl Strategy<Value = Damage> {
    let huge = prop_oneof![
        any::<u64>(),
        prop::sample::select(vec![1u64 << 60, u64::MAX, u32::MAX as u64, 1 << 32])
    ];
    (
        prop::collection::vec((any::<prop::sample::Index>(), 1..=255u8), 0..6),
        prop::option::of(any::<prop::sample::Index>()),
        prop::option::of((any::<prop::sample::Index>(), huge)),
    )
        .prop_map(|(flips, keep, word)| Damage { flips, keep, word })
}

fn damaged(bytes: &[u8], damage: &Damage) -> Vec<u8> {
    let mut bytes = bytes.to_vec();
    for (index, xor) in &damage.flips {
        let at = index.index(bytes.len());
        bytes[at] ^= xor;
    }
    if let Some((index, value)) = &damage.word {
        let at = index.index(bytes.len().saturating_sub(8).max(1));
        let end = (at + 8).min(bytes.len());
        let word = value.to_le_bytes();
        bytes[at..end].copy_from_slice(&word[..end - at]);
    }
    if let Some(keep) = &damage.keep {
        bytes.truncate(keep.index(bytes.len() + 1));
    }
    bytes
}

proptest! {
    #![proptest_config(config(1))]

    #[test]
    fn run_configs_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        let text = String::from_utf8_lossy(&bytes);
        bounded(bound(bytes.len()), "RunConfig::from_toml", || check_config_text(&text));
    }

    #[test]
    fn run_configs_from_arbitrary_toml(config in config_table()) {
        let text = toml::to_string(&config).unwrap_or_default();
        bounded(bound(text.len()), "RunConfig::from_toml", || check_config_text(&text));
        // An experiment of the same keys as a variant.
        let experiment = format!("{text}\n[[variants]]\nname = \"a\"\n{text}\n");
        bounded(bound(experiment.len()), "Experiment::from_toml", || {
            check_config_text(&experiment)
        });
    }

    #[cfg(feature = "sweep")]
    #[test]
    fn sweep_files_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        let text = String::from_utf8_lossy(&bytes);
        check_sweep_text(&text, &scratch("sweep"));
    }

    #[cfg(feature = "sweep")]
    #[test]
    fn sweep_files_from_arbitrary_toml(text in sweep_text()) {
        check_sweep_text(&text, &scratch("sweep"));
    }

    #[test]
    fn snapshots_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..1024)) {
        check_snapshot_bytes(&bytes);
        // The same bytes after a valid length prefix and JSON-looking header.
        let mut framed = (bytes.len() as u64).to_le_bytes().to_vec();
        framed.extend_from_slice(&bytes);
        check_snapshot_bytes(&framed);
    }

    #[test]
    fn damaged_snapshots(damage in damage()) {
        check_snapshot_bytes(&damaged(snapshot_bytes(), &damage));
    }

    #[test]
    fn checkpoints_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..1024)) {
        check_checkpoint_bytes(&bytes);
        let mut framed = checkpoint::MAGIC.to_vec();
        framed.extend_from_slice(&checkpoint::VERSION.to_le_bytes());
        framed.extend_from_slice(&bytes);
        check_checkpoint_bytes(&framed);
    }

    #[test]
    fn damaged_checkpoints(damage in damage()) {
        check_checkpoint_bytes(&damaged(checkpoint_bytes(), &damage));
    }
}

/// The length fields set to 2^60 and the other extremes, by hand: each a named error.
#[test]
fn huge_length_fields_are_errors_not_allocations() {
    let valid = checkpoint_bytes();
    // The env id's u32 length (byte 12), then the payload's u64 length (after the header).
    let payload_length_at = 12 + 4 + "digitflip:4,2".len() + 4 + "abc".len() + 16;
    for (at, width, value) in [
        (12usize, 4usize, u32::MAX as u64),
        (payload_length_at, 8, 1 << 60),
        (payload_length_at, 8, u64::MAX),
    ] {
        let mut bytes = valid.to_vec();
        bytes[at..at + width].copy_from_slice(&value.to_le_bytes()[..width]);
        let error = bounded(bound(bytes.len()), "checkpoint decode", || {
            checkpoint::decode(Path::new("huge.ckpt"), &bytes, "digitflip:4,2", "abc")
        })
        .unwrap_err()
        .to_string();
        assert!(error.contains("huge.ckpt"), "{error}");
    }
    // A payload whose slice claims 2^60 values.
    let mut payload = Encoder::new();
    payload.u64(1 << 60);
    let payload = payload.into_bytes();
    let error = bounded(bound(payload.len()), "Decoder::vec", || {
        Decoder::new(&payload)
            .vec::<f32>("the weights")
            .unwrap_err()
    })
    .to_string();
    assert!(error.contains("the weights"), "{error}");
    // A snapshot whose header length is 2^60.
    let mut bytes = snapshot_bytes().to_vec();
    bytes[..8].copy_from_slice(&(1u64 << 60).to_le_bytes());
    let error = bounded(bound(bytes.len()), "snapshot decode", || {
        igoal::nn::snapshot::decode_bytes(Path::new("huge.safetensors"), &bytes).unwrap_err()
    })
    .to_string();
    assert!(error.contains("huge.safetensors"), "{error}");
}

/// A run interrupted at its first checkpoint: its folder, config, and the checkpoint's
/// header and payload.
struct Interrupted {
    folder: PathBuf,
    config: RunConfig,
    header: Header,
    payload: Vec<u8>,
}

const RESTORE_RUN: &str = r#"
env = "digitflip:3,2"
algo = "eher"
seeds = 1
steps = 96
num_envs = 4
checkpoint_interval = 48

[dqn]
buffer_size = 64
learning_starts = 16
batch_size = 8
hidden = [8]

[eval]
interval = 0
"#;

fn interrupted() -> &'static Interrupted {
    static RUN: OnceLock<Interrupted> = OnceLock::new();
    RUN.get_or_init(|| {
        let config = RunConfig::from_toml(RESTORE_RUN, "restore.toml").unwrap();
        let folder = scratch("restore").join("interrupted");
        let _ = std::fs::remove_dir_all(&folder);
        let stopped = igoal::run::run(&config, Some(&folder), &|done, _| {
            if done >= 48 {
                checkpoint::request_stop(15);
            }
        });
        checkpoint::request_stop(0);
        assert!(
            matches!(stopped, Err(igoal::Error::Interrupted { .. })),
            "{stopped:?}"
        );
        let path = igoal::run::checkpoint_file(&folder, 0);
        let (header, payload) =
            checkpoint::read(&path, config.env.as_str(), &config.hash()).unwrap();
        Interrupted {
            folder,
            config,
            header,
            payload,
        }
    })
}

fn copy_folder(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_folder(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

proptest! {
    #![proptest_config(config(8))]

    /// A damaged payload with a checksum that matches (so only the trainer's own checks
    /// stand between it and training): restoring it is a named error or a run that
    /// completes, never a panic: every `restore_state` checks what it read against the
    /// config and the shapes it was built with before anything indexes with it.
    #[test]
    fn a_trainer_restores_damaged_payloads_or_names_the_damage(damage in damage()) {
        let run = interrupted();
        let case = scratch("restore").join("case");
        let _ = std::fs::remove_dir_all(&case);
        copy_folder(&run.folder, &case);
        let payload = damaged(&run.payload, &damage);
        let path = igoal::run::checkpoint_file(&case, 0);
        checkpoint::write(&path, &run.header, &payload).unwrap();
        match igoal::run::run(&run.config, Some(&case), &|_, _| {}) {
            Ok(summary) => prop_assert_eq!(summary.seeds.len(), 1),
            Err(error) => {
                let message = error.to_string();
                prop_assert!(!message.contains("panicked"), "{}", message);
            }
        }
    }
}
