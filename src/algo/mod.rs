//! Learning algorithms. Every algorithm here is Double DQN ([`dqn`]) trained by one loop
//! ([`trainer`]) with a different goal selector for hindsight relabelling:
//!
//! | algo | selector | score |
//! |---|---|---|
//! | `her` | uniform among the strategy's candidate goals ([`crate::replay::UniformSelector`]) | none |
//! | `eher` | the paper's Algorithm 1 ([`crate::replay::RankedSelector`]) | online TD error ([`QAgent::td_errors`]) |
//! | `cher-rnd` | Algorithm 1 | RND novelty of `[s \| g]` ([`rnd::Rnd`]) |
//!
//! | `igoal` | the base algo's (`[igoal] base`: EHER by default, or HER) | the base's |
//!
//! IGOAL ([`igoal`]) differs in who moves as the adversary, not in relabelling: frozen
//! copies of the agent ([`policy`]) installed on a [`Trainer`]'s envs, without touching the
//! loop.

pub mod dqn;
pub mod eval;
pub mod igoal;
pub mod policy;
pub mod rnd;
pub mod trainer;

use std::fmt;
use std::str::FromStr;

pub use dqn::{DqnConfig, LossKind, QAgent, TargetUpdate};
pub use eval::{EvalConfig, EvalPoint};
pub use igoal::{IgoalConfig, IgoalMode, IgoalTrainer, TakenSnapshot};
pub use policy::{Draw, FrozenPolicy, PolicyMeta, PolicyPool, PoolAdversary};
pub use rnd::{Rnd, RndConfig};
pub use trainer::{
    Checkpoints, SeedRun, Trainer, TrainerConfig, train, train_checkpointed, train_observed,
};

use crate::error::{Error, Result};

/// The relabelling algorithm of a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Hindsight Experience Replay: uniform relabelling.
    #[default]
    Her,
    /// Error-prioritised HER: Algorithm 1 ranked by the online TD error.
    Eher,
    /// Curiosity-prioritised HER with RND novelty as the score (the paper's CHER).
    CherRnd,
    /// Iterative Goal-Oriented Adversary Learning: the base algo (`[igoal] base`) trained
    /// against frozen copies of the agent.
    Igoal,
}

impl Algo {
    pub const ALL: [Algo; 4] = [Algo::Her, Algo::Eher, Algo::CherRnd, Algo::Igoal];

    pub fn name(self) -> &'static str {
        match self {
            Algo::Her => "her",
            Algo::Eher => "eher",
            Algo::CherRnd => "cher-rnd",
            Algo::Igoal => "igoal",
        }
    }

    /// The name in figures and legends.
    pub fn label(self) -> &'static str {
        match self {
            Algo::Her => "HER",
            Algo::Eher => "EHER",
            Algo::CherRnd => "CHER-RND",
            Algo::Igoal => "IGOAL",
        }
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Algo {
    type Err = Error;
    fn from_str(text: &str) -> Result<Self> {
        if let Some(algo) = Algo::ALL.into_iter().find(|algo| algo.name() == text) {
            return Ok(algo);
        }
        match text {
            "cher" => Err(Error::parameter(
                "algo",
                "`cher` is ambiguous (Fang et al.'s curriculum-guided HER is also CHER); the \
                 paper's RND-scored variant is `cher-rnd`",
            )),
            _ => Err(Error::parameter(
                "algo",
                format!("`{text}` is not one of her, eher, cher-rnd, igoal"),
            )),
        }
    }
}
