//! Learning algorithms. Every algorithm here is Double DQN ([`dqn`]) with a different goal
//! selector for hindsight relabelling:
//!
//! | algo | selector |
//! |---|---|
//! | `her` | uniform among the strategy's candidate goals ([`crate::replay::UniformSelector`]) |
//!
//! EHER (TD-error ranking), CHER-RND (novelty ranking) and IGOAL (frozen snapshots as
//! adversaries) plug in as selectors and adversary policies without touching the loop.

pub mod dqn;
pub mod eval;

use std::fmt;
use std::str::FromStr;

pub use dqn::{DqnConfig, LossKind, QAgent, SeedRun, TargetUpdate};
pub use eval::{EvalConfig, EvalPoint};

use crate::error::{Error, Result};

/// The relabelling algorithm of a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Hindsight Experience Replay: uniform relabelling.
    #[default]
    Her,
}

impl Algo {
    pub fn name(self) -> &'static str {
        match self {
            Algo::Her => "her",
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
        match text {
            "her" => Ok(Algo::Her),
            "eher" | "cher" | "cher-rnd" | "igoal" => Err(Error::parameter(
                "algo",
                format!("`{text}` is not implemented yet (tracked in its own issue); use `her`"),
            )),
            _ => Err(Error::parameter(
                "algo",
                format!("`{text}` is not one of her, eher, cher-rnd, igoal"),
            )),
        }
    }
}
