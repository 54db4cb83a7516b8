//! The env registry: ids such as `digitflip:9,4` or `bitflip:50`, parsed into configs and
//! built into batches. Every malformed id or parameter is an [`Error`] naming the problem.
//!
//! | id | env |
//! |---|---|
//! | `digitflip:N,R` | DigitFlip with N digits of R + 1 values |
//! | `digitflip:easy`, `:medium`, `:hard` | the paper's presets (5,3), (9,3), (9,4) |
//! | `bitflip:N` | BitFlip with N bits |
//! | `clevr-play` | CLEVR-Play (low level: reach a point), physics through `kernels/`; needs the `python` feature (the default) |
//! | `clevr-play:language` | CLEVR-Play's high level: make a language goal true with 40 pushes carried out by a low-level policy (`low_level` option: a CLEVR-Play snapshot; absent, a scripted controller); `python` feature |
//!
//! Options that are not part of the id (adversary, anti-goal, step limit, physics backend,
//! the high level's low-level policy) come in [`EnvOptions`].
//!
//! An id is parsed once into an [`EnvId`] (its [`EnvKind`] and its text) where a config,
//! request or flag is read; the builders take that. Built without the `python` feature,
//! igoal has no CLEVR-Play: its ids still parse (configs that name it read as before), building or
//! specifying one is [`clevr_play_needs_python`]'s error, and nothing here names its types.

use super::adversary::{Adversary, AdversaryKind, AntiGoal};
use super::bit_flip::{BitFlip, BitFlipConfig};
#[cfg(feature = "python")]
use super::clevr_language::{ClevrLanguage, ClevrLanguageConfig};
#[cfg(feature = "python")]
use super::clevr_play::{self, ClevrPlay, ClevrPlayConfig};
use super::digit_flip::{DigitFlip, DigitFlipConfig};
use super::{BatchEnv, EnvSpec};
use crate::error::{Error, Result};

/// Largest batch an env accepts.
pub const MAX_ENVS: usize = 1 << 28;

/// Options shared by the env families.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvOptions {
    /// The adversary; snapshots, pools and IGOAL build the env with kind `policy` (installed by
    /// the runner).
    pub adversary: Adversary,
    pub anti_goal: AntiGoal,
    /// Step limit; the env's default when absent.
    pub max_steps: Option<u32>,
    /// Physics backend of a physics env (`mujoco`, `mjx`, `warp`); `mujoco` when absent.
    /// The discrete envs refuse it.
    pub backend: Option<String>,
    /// `clevr-play:language` only: the CLEVR-Play snapshot whose greedy policy carries out
    /// the pushes (installed by the runner, `algo::policy::make_clevr_language`); absent,
    /// the scripted controller. `@held-out` names the experiment's `[held_out]` stage's
    /// best seed. Other envs refuse it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub low_level: Option<std::path::PathBuf>,
}

/// What an env id names: the family and its parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EnvKind {
    DigitFlip {
        n: usize,
        r: u32,
    },
    BitFlip {
        n: usize,
    },
    /// CLEVR-Play's low level. An id in every build: a build without the `python` feature
    /// reads configs that name it and refuses to build it ([`clevr_play_needs_python`]).
    ClevrPlay,
    /// CLEVR-Play's high level (the same in a build without `python`).
    ClevrLanguage,
}

/// A parsed env id: what it names ([`EnvKind`]) and the text it was written as, parsed once
/// where a config, a request or a flag is read ([`parse`], `FromStr`, serde), and taken by
/// [`spec`], [`make`] and the `make_*` builders instead of a string.
///
/// It reads and writes as its text, unchanged (`digitflip:easy` stays `digitflip:easy`), so
/// configs, their hashes and every file that names the env are the same bytes as when the
/// id was a string. A malformed id is [`parse`]'s error naming the problem and the valid
/// ids.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EnvId {
    text: String,
    kind: EnvKind,
}

impl EnvId {
    /// What the id names.
    pub fn kind(&self) -> EnvKind {
        self.kind
    }

    /// The id as it was written.
    pub fn as_str(&self) -> &str {
        &self.text
    }
}

/// An id written in its canonical form (`digitflip:N,R`, `bitflip:N`, `clevr-play`,
/// `clevr-play:language`).
impl From<EnvKind> for EnvId {
    fn from(kind: EnvKind) -> Self {
        let text = match kind {
            EnvKind::DigitFlip { n, r } => format!("digitflip:{n},{r}"),
            EnvKind::BitFlip { n } => format!("bitflip:{n}"),
            EnvKind::ClevrPlay => CLEVR_PLAY_ID.to_string(),
            EnvKind::ClevrLanguage => CLEVR_LANGUAGE_ID.to_string(),
        };
        EnvId { text, kind }
    }
}

impl std::str::FromStr for EnvId {
    type Err = Error;

    fn from_str(id: &str) -> Result<Self> {
        parse(id)
    }
}

impl std::fmt::Display for EnvId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)
    }
}

impl AsRef<str> for EnvId {
    fn as_ref(&self) -> &str {
        &self.text
    }
}

impl PartialEq<str> for EnvId {
    fn eq(&self, other: &str) -> bool {
        self.text == other
    }
}

impl PartialEq<&str> for EnvId {
    fn eq(&self, other: &&str) -> bool {
        self.text == *other
    }
}

impl serde::Serialize for EnvId {
    fn serialize<S: serde::Serializer>(
        &self,
        serializer: S,
    ) -> std::result::Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.text)
    }
}

impl<'de> serde::Deserialize<'de> for EnvId {
    fn deserialize<D: serde::Deserializer<'de>>(
        deserializer: D,
    ) -> std::result::Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        parse(&text).map_err(serde::de::Error::custom)
    }
}

/// CLEVR-Play's id, `clevr-play` (also the family of `clevr-play:...`).
pub const CLEVR_PLAY_ID: &str = "clevr-play";
/// CLEVR-Play's high level.
pub const CLEVR_LANGUAGE_ID: &str = "clevr-play:language";

/// The error a CLEVR-Play id gives in a build without the `python` feature.
pub fn clevr_play_needs_python(id: &str) -> Error {
    Error::Message(format!(
        "env id `{}`: clevr-play needs igoal built with the `python` feature (the default): \
         rebuild without --no-default-features",
        id.trim()
    ))
}

/// Named DigitFlip difficulties from the paper.
pub const DIGITFLIP_PRESETS: [(&str, usize, u32); 3] =
    [("easy", 5, 3), ("medium", 9, 3), ("hard", 9, 4)];

fn parse_number<T: std::str::FromStr>(id: &str, text: &str, what: &str) -> Result<T> {
    text.trim()
        .parse()
        .map_err(|_| Error::env_id(id, format!("{what} `{text}` is not a non-negative integer")))
}

/// Parses an id without building anything: the one place an id's text is read.
pub fn parse(id: &str) -> Result<EnvId> {
    Ok(EnvId {
        text: id.to_string(),
        kind: parse_kind(id)?,
    })
}

/// What `id` names, or the error naming what is wrong with it.
fn parse_kind(id: &str) -> Result<EnvKind> {
    if id.trim().eq_ignore_ascii_case(CLEVR_PLAY_ID) {
        return Ok(EnvKind::ClevrPlay);
    }
    if id.trim().eq_ignore_ascii_case(CLEVR_LANGUAGE_ID) {
        return Ok(EnvKind::ClevrLanguage);
    }
    let family = id.split(':').next().unwrap_or_default().trim();
    if !cfg!(feature = "python") && family.eq_ignore_ascii_case(CLEVR_PLAY_ID) {
        return Err(clevr_play_needs_python(id));
    }
    let Some((family, params)) = id.split_once(':') else {
        return Err(Error::env_id(
            id,
            "expected FAMILY:PARAMS, e.g. digitflip:9,4 or bitflip:50, or clevr-play",
        ));
    };
    match family.trim().to_ascii_lowercase().as_str() {
        "digitflip" => {
            if let Some(&(_, n, r)) = DIGITFLIP_PRESETS
                .iter()
                .find(|(name, _, _)| *name == params.trim())
            {
                return Ok(EnvKind::DigitFlip { n, r });
            }
            let Some((n, r)) = params.split_once(',') else {
                return Err(Error::env_id(
                    id,
                    "DigitFlip takes `digitflip:N,R` (or easy, medium, hard)",
                ));
            };
            Ok(EnvKind::DigitFlip {
                n: parse_number(id, n, "n")?,
                r: parse_number(id, r, "r")?,
            })
        }
        "bitflip" => Ok(EnvKind::BitFlip {
            n: parse_number(id, params, "n")?,
        }),
        "clevr-play" => Err(Error::env_id(
            id,
            "CLEVR-Play's ids are `clevr-play` (low level) and `clevr-play:language` (high level)",
        )),
        other => Err(Error::env_id(
            id,
            format!("unknown env family `{other}`; known: digitflip, bitflip, clevr-play"),
        )),
    }
}

/// Checks a batch size before anything is allocated: at least one env, at most
/// [`MAX_ENVS`], and the columns (about `bytes_per_env` each) must fit in 64 GiB.
pub fn check_num_envs(num_envs: usize, bytes_per_env: usize) -> Result<()> {
    if num_envs == 0 {
        return Err(Error::parameter(
            "number of envs",
            "0 envs; a batch needs at least 1",
        ));
    }
    if num_envs > MAX_ENVS {
        return Err(Error::parameter(
            "number of envs",
            format!(
                "{num_envs} envs exceeds the limit of {MAX_ENVS}; split the work over several batches"
            ),
        ));
    }
    let bytes = num_envs.saturating_mul(bytes_per_env);
    if bytes > 64 << 30 {
        return Err(Error::parameter(
            "number of envs",
            format!(
                "{num_envs} envs would need about {} GiB of columns; use fewer envs",
                bytes >> 30
            ),
        ));
    }
    Ok(())
}

/// A built batch of any registered kind, for code that dispatches on the id at run time
/// (the CLI). Learners are generic over [`BatchEnv`] instead. Built once per run, so the
/// variants' size difference does not matter.
#[allow(clippy::large_enum_variant)]
pub enum AnyEnv {
    DigitFlip(DigitFlip),
    BitFlip(BitFlip),
    #[cfg(feature = "python")]
    ClevrPlay(ClevrPlay),
    #[cfg(feature = "python")]
    ClevrLanguage(ClevrLanguage),
}

/// Calls `$body` with `$env` bound to the concrete env inside an [`AnyEnv`]. The body must
/// be generic over the env's row element (`u8` for the discrete envs, `f32` for
/// CLEVR-Play); for code written against `u8` rows use [`with_discrete_env!`](crate::with_discrete_env).
#[macro_export]
macro_rules! with_env {
    ($any:expr, $env:ident => $body:expr) => {
        $crate::with_discrete_env!($any, $env => $body, $env => $body)
    };
}

/// Like [`with_env!`] for the discrete envs (`u8` rows); a physics env evaluates
/// `$otherwise` with `$other` bound to the [`AnyEnv`] variant's env.
///
/// Defined once per build: a `#[cfg]` inside an exported macro would be decided by the
/// crate that uses it, not by igoal's features. Without the `python` feature every env is
/// discrete and `$otherwise` is never evaluated.
#[cfg(feature = "python")]
#[macro_export]
macro_rules! with_discrete_env {
    ($any:expr, $env:ident => $body:expr, $other:pat => $otherwise:expr) => {
        match $any {
            $crate::env::registry::AnyEnv::DigitFlip($env) => $body,
            $crate::env::registry::AnyEnv::BitFlip($env) => $body,
            $crate::env::registry::AnyEnv::ClevrPlay($other) => $otherwise,
            $crate::env::registry::AnyEnv::ClevrLanguage($other) => $otherwise,
        }
    };
}

/// [`with_discrete_env!`](crate::with_discrete_env) of a build without the `python` feature.
#[cfg(not(feature = "python"))]
#[macro_export]
macro_rules! with_discrete_env {
    ($any:expr, $env:ident => $body:expr, $other:pat => $otherwise:expr) => {
        match $any {
            $crate::env::registry::AnyEnv::DigitFlip($env) => $body,
            $crate::env::registry::AnyEnv::BitFlip($env) => $body,
        }
    };
}

impl AnyEnv {
    pub fn spec(&self) -> &EnvSpec {
        with_env!(self, env => env.spec())
    }
}

/// Refuses a physics backend for an env that has no physics, and a low-level policy for an
/// env that is not a high level.
fn no_backend(id: &EnvId, options: &EnvOptions) -> Result<()> {
    no_low_level(id.as_str(), options)?;
    match &options.backend {
        Some(backend) => Err(Error::env_id(
            id.as_str(),
            format!("only clevr-play has a physics backend (asked for `{backend}`)"),
        )),
        None => Ok(()),
    }
}

/// Refuses a `low_level` option for an env other than `clevr-play:language`.
fn no_low_level(id: &str, options: &EnvOptions) -> Result<()> {
    match &options.low_level {
        Some(file) => Err(Error::env_id(
            id,
            format!(
                "only clevr-play:language takes a low-level policy (asked for `{}`)",
                file.display()
            ),
        )),
        None => Ok(()),
    }
}

/// The CLEVR-Play config for options (the id has no parameters).
#[cfg(feature = "python")]
pub fn clevr_play_config(options: &EnvOptions) -> Result<ClevrPlayConfig> {
    no_low_level(clevr_play::ID, options)?;
    clevr_play::check_anti_goal(options.anti_goal)?;
    let mut config = ClevrPlayConfig {
        max_steps: options.max_steps,
        adversary: options.adversary.kind(),
        ..ClevrPlayConfig::default()
    };
    if let Some(backend) = &options.backend {
        config.kernel.backend = backend.parse()?;
    }
    config
        .validate()
        .map_err(|error| Error::env_id(clevr_play::ID, error.to_string()))?;
    Ok(config)
}

/// Builds a CLEVR-Play batch (typed): starts the physics kernel in the embedded Python.
#[cfg(feature = "python")]
pub fn make_clevr_play(id: &EnvId, num_envs: usize, options: &EnvOptions) -> Result<ClevrPlay> {
    match id.kind() {
        EnvKind::ClevrPlay => ClevrPlay::new(clevr_play_config(options)?, num_envs),
        _ => Err(Error::env_id(id.as_str(), "not a CLEVR-Play id")),
    }
}

/// The `clevr-play:language` config for options: no adversary (the high level has none),
/// the default anti-goal, a step limit in actions, the backend, and whether a low-level
/// snapshot is named.
#[cfg(feature = "python")]
pub fn clevr_language_config(options: &EnvOptions) -> Result<ClevrLanguageConfig> {
    let id = CLEVR_LANGUAGE_ID;
    if options.adversary.kind() != AdversaryKind::None {
        return Err(Error::env_id(
            id,
            format!(
                "the high level has no adversary slot (asked for `{}`); use adversary none",
                options.adversary
            ),
        ));
    }
    if options.anti_goal != AntiGoal::default() {
        return Err(Error::env_id(
            id,
            "anti_goal belongs to an adversary, and the high level has none; leave it unset",
        ));
    }
    let mut config = ClevrLanguageConfig {
        max_steps: options.max_steps,
        low_level_policy: options.low_level.is_some(),
        ..ClevrLanguageConfig::default()
    };
    if let Some(backend) = &options.backend {
        config.kernel.backend = backend.parse()?;
    }
    config
        .validate()
        .map_err(|error| Error::env_id(id, error.to_string()))?;
    Ok(config)
}

/// Builds a `clevr-play:language` batch (typed). With a `low_level` snapshot named, its
/// policy must be installed before stepping (`algo::policy::make_clevr_language` does both).
#[cfg(feature = "python")]
pub fn make_clevr_language(
    id: &EnvId,
    num_envs: usize,
    options: &EnvOptions,
) -> Result<ClevrLanguage> {
    match id.kind() {
        EnvKind::ClevrLanguage => ClevrLanguage::new(clevr_language_config(options)?, num_envs),
        _ => Err(Error::env_id(id.as_str(), "not the clevr-play:language id")),
    }
}

/// The DigitFlip config for an id and options.
pub fn digit_flip_config(id: &EnvId, options: &EnvOptions) -> Result<DigitFlipConfig> {
    match id.kind() {
        EnvKind::DigitFlip { n, r } => {
            no_backend(id, options)?;
            let config = DigitFlipConfig {
                n,
                r,
                max_steps: options.max_steps,
                adversary: options.adversary.kind(),
                anti_goal: options.anti_goal,
            };
            config
                .validate()
                .map_err(|error| Error::env_id(id.as_str(), error.to_string()))?;
            Ok(config)
        }
        _ => Err(Error::env_id(id.as_str(), "not a DigitFlip id")),
    }
}

/// Builds a DigitFlip batch (typed, for learners and tests).
pub fn make_digit_flip(id: &EnvId, num_envs: usize, options: &EnvOptions) -> Result<DigitFlip> {
    DigitFlip::new(digit_flip_config(id, options)?, num_envs)
}

/// Builds a BitFlip batch (typed).
pub fn make_bit_flip(id: &EnvId, num_envs: usize, options: &EnvOptions) -> Result<BitFlip> {
    match id.kind() {
        EnvKind::BitFlip { n } => {
            no_backend(id, options)?;
            if options.adversary.kind() != AdversaryKind::None {
                return Err(Error::env_id(
                    id.as_str(),
                    format!(
                        "BitFlip has no adversary slot (asked for `{}`); use adversary none",
                        options.adversary
                    ),
                ));
            }
            let config = BitFlipConfig {
                n,
                max_steps: options.max_steps,
            };
            config
                .validate()
                .map_err(|error| Error::env_id(id.as_str(), error.to_string()))?;
            BitFlip::new(config, num_envs)
        }
        _ => Err(Error::env_id(id.as_str(), "not a BitFlip id")),
    }
}

/// Builds a batch of any registered env.
pub fn make(id: &EnvId, num_envs: usize, options: &EnvOptions) -> Result<AnyEnv> {
    match id.kind() {
        EnvKind::DigitFlip { .. } => make_digit_flip(id, num_envs, options).map(AnyEnv::DigitFlip),
        EnvKind::BitFlip { .. } => make_bit_flip(id, num_envs, options).map(AnyEnv::BitFlip),
        #[cfg(feature = "python")]
        EnvKind::ClevrPlay => make_clevr_play(id, num_envs, options).map(AnyEnv::ClevrPlay),
        #[cfg(feature = "python")]
        EnvKind::ClevrLanguage => {
            make_clevr_language(id, num_envs, options).map(AnyEnv::ClevrLanguage)
        }
        #[cfg(not(feature = "python"))]
        EnvKind::ClevrPlay | EnvKind::ClevrLanguage => Err(clevr_play_needs_python(id.as_str())),
    }
}

/// The spec a batch of `id` with `options` would have, with every option checked; starts no
/// physics (CLEVR-Play's spec comes from its config).
pub fn spec(id: &EnvId, options: &EnvOptions) -> Result<EnvSpec> {
    match id.kind() {
        #[cfg(feature = "python")]
        EnvKind::ClevrPlay => Ok(clevr_play_config(options)?.spec()),
        #[cfg(feature = "python")]
        EnvKind::ClevrLanguage => Ok(clevr_language_config(options)?.spec()),
        _ => make(id, 1, options).map(|env| env.spec().clone()),
    }
}

/// One row of `igoal envs`.
pub struct Entry {
    pub id: String,
    pub summary: &'static str,
    pub spec: EnvSpec,
}

/// Representative registered envs with their specs: the paper's DigitFlip presets, the
/// families' bounds, BitFlip sizes, and CLEVR-Play where it is built.
pub fn entries() -> Vec<Entry> {
    let mut ids: Vec<(String, &'static str)> = vec![
        ("digitflip:4,2".into(), "DigitFlip easy (4,2)"),
        (
            "digitflip:5,3".into(),
            "DigitFlip easy (5,3), the paper's `easy`",
        ),
        ("digitflip:9,3".into(), "DigitFlip medium (9,3)"),
        ("digitflip:9,4".into(), "DigitFlip hard (9,4)"),
        (
            "digitflip:64,254".into(),
            "DigitFlip, largest (n <= 64, r <= 254)",
        ),
        ("bitflip:8".into(), "BitFlip(8), the learning smoke test"),
        ("bitflip:50".into(), "BitFlip(50), HER's headline size"),
        ("bitflip:256".into(), "BitFlip, largest (n <= 256)"),
    ];
    ids.dedup();
    #[cfg_attr(not(feature = "python"), allow(unused_mut))]
    let mut entries: Vec<Entry> = ids
        .into_iter()
        .map(|(id, summary)| {
            let env = parse(&id)
                .and_then(|id| make(&id, 1, &EnvOptions::default()))
                .expect("registry entries are valid");
            Entry {
                spec: env.spec().clone(),
                id,
                summary,
            }
        })
        .collect();
    // CLEVR-Play's spec comes from its config: listing it starts no physics.
    #[cfg(feature = "python")]
    entries.push(Entry {
        id: clevr_play::ID.into(),
        summary: "CLEVR-Play, reach a point (physics: --backend mujoco|mjx|warp)",
        spec: ClevrPlayConfig::default().spec(),
    });
    #[cfg(feature = "python")]
    entries.push(Entry {
        id: CLEVR_LANGUAGE_ID.into(),
        summary: "CLEVR-Play high level: language goals by 40 pushes (low_level = snapshot)",
        spec: ClevrLanguageConfig::default().spec(),
    });
    entries
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ids() {
        assert_eq!(
            parse("digitflip:9,4").unwrap().kind(),
            EnvKind::DigitFlip { n: 9, r: 4 }
        );
        assert_eq!(
            parse("digitflip:hard").unwrap().kind(),
            EnvKind::DigitFlip { n: 9, r: 4 }
        );
        assert_eq!(
            parse("bitflip:50").unwrap().kind(),
            EnvKind::BitFlip { n: 50 }
        );
        #[cfg(feature = "python")]
        assert_eq!(parse("clevr-play").unwrap().kind(), EnvKind::ClevrPlay);
        #[cfg(feature = "python")]
        assert_eq!(
            parse("clevr-play:language").unwrap().kind(),
            EnvKind::ClevrLanguage
        );
    }

    #[test]
    fn specs_carry_per_element_bounds() {
        let highs = |bounds: &[(f32, f32)]| -> Vec<f32> {
            assert!(bounds.iter().all(|&(low, high)| low <= high));
            bounds.iter().map(|&(_, high)| high).collect()
        };
        let digits = spec(&parse("digitflip:5,3").unwrap(), &EnvOptions::default()).unwrap();
        assert_eq!(
            highs(&digits.state_bounds),
            [3.0, 3.0, 3.0, 3.0, 3.0, 4.0, 4.0]
        );
        assert_eq!(highs(&digits.goal_bounds), [3.0; 5]);
        let bits = spec(&parse("bitflip:8").unwrap(), &EnvOptions::default()).unwrap();
        assert_eq!(highs(&bits.state_bounds), [1.0; 8]);
        for entry in entries() {
            assert_eq!(
                entry.spec.state_bounds.len(),
                entry.spec.state_len,
                "{}",
                entry.id
            );
            assert_eq!(
                entry.spec.goal_bounds.len(),
                entry.spec.goal_len,
                "{}",
                entry.id
            );
        }
    }

    #[test]
    fn an_id_keeps_its_text() {
        let id = parse("digitflip:easy").unwrap();
        assert_eq!(id.as_str(), "digitflip:easy");
        assert_eq!(id.kind(), EnvKind::DigitFlip { n: 5, r: 3 });
        let toml = toml::to_string(&std::collections::BTreeMap::from([("env", &id)])).unwrap();
        assert_eq!(toml, "env = \"digitflip:easy\"\n");
        let back: std::collections::BTreeMap<String, EnvId> = toml::from_str(&toml).unwrap();
        assert_eq!(back["env"], id);
        assert_eq!(EnvId::from(EnvKind::BitFlip { n: 8 }).as_str(), "bitflip:8");
        let error =
            toml::from_str::<std::collections::BTreeMap<String, EnvId>>("env = \"chess:8\"")
                .unwrap_err()
                .to_string();
        assert!(error.contains("unknown env family `chess`"), "{error}");
    }
}
