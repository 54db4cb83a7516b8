//! The adversary slot of an env: who acts on the environment after each agent move.
//!
//! Built-in kinds are computed inside the env kernel (`random`, `competent`). A *policy*
//! adversary (a frozen Q-network snapshot, or a pool of them drawn per episode) acts through
//! [`AdversaryPolicy`]: once per lockstep step the env writes the *mirrored* observation of
//! every env (DigitFlip: agent and adversary cursors swapped, the anti-goal as the goal), the
//! policy chooses one action per env for the whole batch, and the env applies them. Because
//! the mirrored rows have exactly the agent's layout, a copy of the agent's own network is a
//! valid adversary: that is IGOAL.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use super::{RowCodec, RowElement};
use crate::config_enum::{ConfigName, config_enum};
use crate::error::{Error, Result};

config_enum! {
    /// Which adversary acts after the agent.
    #[names = "lowercase"]
    #[derive(Default)]
    pub enum AdversaryKind {
        /// No adversary: the agent acts alone.
        #[default]
        None,
        /// Uniform random actions.
        Random,
        /// Greedy toward the anti-goal (env-specific).
        Competent,
        /// Actions chosen by an installed [`AdversaryPolicy`] (a frozen snapshot or a pool).
        Policy,
    }
}

impl ConfigName for AdversaryKind {
    const PARAMETER: &'static str = "adversary";
}

/// The adversary a run asks for: a built-in kind, or frozen networks from disk. This is
/// what configs and the CLI take (`none`, `random`, `competent`, `snapshot:FILE`,
/// `pool:DIR`); an env is built with its [`kind`](Self::kind), and the runner installs
/// the snapshot or pool as the env's [`AdversaryPolicy`]
/// (`crate::algo::policy::install_adversary`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Adversary {
    /// No adversary.
    #[default]
    None,
    /// Uniform random actions.
    Random,
    /// Greedy toward the anti-goal.
    Competent,
    /// A policy installed by the caller with `set_adversary_policy` (the library's and the
    /// Python door's hook; a run config names a snapshot or a pool instead).
    Policy,
    /// One frozen network: a `*.safetensors` snapshot.
    Snapshot(PathBuf),
    /// Every `*.safetensors` snapshot in a folder, one drawn per env per episode.
    Pool(PathBuf),
}

impl Adversary {
    /// The env-level kind: snapshots and pools act as a `policy` adversary.
    pub fn kind(&self) -> AdversaryKind {
        match self {
            Adversary::None => AdversaryKind::None,
            Adversary::Random => AdversaryKind::Random,
            Adversary::Competent => AdversaryKind::Competent,
            Adversary::Policy | Adversary::Snapshot(_) | Adversary::Pool(_) => {
                AdversaryKind::Policy
            }
        }
    }
}

impl From<AdversaryKind> for Adversary {
    fn from(kind: AdversaryKind) -> Self {
        match kind {
            AdversaryKind::None => Adversary::None,
            AdversaryKind::Random => Adversary::Random,
            AdversaryKind::Competent => Adversary::Competent,
            AdversaryKind::Policy => Adversary::Policy,
        }
    }
}

impl fmt::Display for Adversary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Adversary::Snapshot(path) => write!(f, "snapshot:{}", path.display()),
            Adversary::Pool(path) => write!(f, "pool:{}", path.display()),
            other => f.write_str(other.kind().name()),
        }
    }
}

impl FromStr for Adversary {
    type Err = Error;
    fn from_str(text: &str) -> Result<Self> {
        let source = |prefix: &str, what: &str| -> Result<Option<PathBuf>> {
            match text.strip_prefix(prefix) {
                Some("") => Err(Error::parameter(
                    "adversary",
                    format!("`{text}` names no {what}; write {prefix}{what}"),
                )),
                Some(path) => Ok(Some(PathBuf::from(path))),
                None => Ok(None),
            }
        };
        if let Some(path) = source("snapshot:", "FILE")? {
            return Ok(Adversary::Snapshot(path));
        }
        if let Some(path) = source("pool:", "DIR")? {
            return Ok(Adversary::Pool(path));
        }
        text.parse::<AdversaryKind>()
            .map(Adversary::from)
            .map_err(|_| {
                let kinds = <AdversaryKind as strum::VariantNames>::VARIANTS.join(", ");
                Error::parameter(
                    "adversary",
                    format!("`{text}` is not one of {kinds}, snapshot:FILE, pool:DIR"),
                )
            })
    }
}

impl TryFrom<String> for Adversary {
    type Error = Error;
    fn try_from(text: String) -> Result<Self> {
        text.parse()
    }
}

impl From<Adversary> for String {
    fn from(adversary: Adversary) -> String {
        adversary.to_string()
    }
}

config_enum! {
    /// Where a competent DigitFlip adversary drives each digit.
    #[names = "lowercase"]
    #[derive(Default)]
    pub enum AntiGoal {
        /// `(g + 1) mod (r + 1)`: under increment-only flips the agent is then `r` flips from
        /// every digit, the farthest possible.
        #[default]
        Farthest,
        /// `(g + ceil((r + 1) / 2)) mod (r + 1)`: the paper's literal text.
        Halfway,
    }
}

impl ConfigName for AntiGoal {
    const PARAMETER: &'static str = "anti-goal";
}

/// The batch a policy adversary acts on: mirrored compact rows of every env.
pub struct MirroredBatch<'a, E: RowElement> {
    /// One mirrored state row per env (the adversary in the agent's place).
    pub states: &'a [E],
    /// One goal row per env: the adversary's goal (the anti-goal).
    pub goals: &'a [E],
    /// Whether the env's adversary acts this step (false after the agent's winning step);
    /// actions of inactive envs are ignored.
    pub active: &'a [bool],
    /// Episode number per env, so that a pool can draw a snapshot per episode.
    pub episodes: &'a [u32],
    /// The env's codec, to encode the rows for a network.
    pub codec: &'a dyn RowCodec<E>,
}

impl<E: RowElement> MirroredBatch<'_, E> {
    pub fn num_envs(&self) -> usize {
        self.active.len()
    }
}

/// A policy that chooses the adversary's actions for a whole batch.
pub trait AdversaryPolicy<E: RowElement>: Send + Sync {
    /// Writes one action per env into `actions` (length = number of envs).
    fn act(&mut self, batch: &MirroredBatch<'_, E>, actions: &mut [u32]) -> Result<()>;

    /// Saves whatever acting has changed (draw counters, per-episode choices) into a
    /// checkpoint. The default is for stateless policies (the scripted ones), whose acts
    /// depend on the rows alone.
    fn save_state(&self, _out: &mut crate::checkpoint::Encoder) {}

    /// Restores what [`save_state`](Self::save_state) saved onto a policy built the same way.
    fn restore_state(&mut self, _input: &mut crate::checkpoint::Decoder) -> Result<()> {
        Ok(())
    }
}
