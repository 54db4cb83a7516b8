//! Learning algorithms. Every algorithm here is Double DQN ([`dqn`]) trained by one loop
//! ([`trainer`]) with a different goal selector for hindsight relabelling:
//!
//! | algo | selector | score |
//! |---|---|---|
//! | `her` | uniform among the strategy's candidate goals ([`crate::replay::UniformSelector`]) | none |
//! | `eher` | the paper's Algorithm 1 ([`crate::replay::RankedSelector`]) | online TD error ([`QAgent::td_errors`]) |
//! | `cher-rnd` | Algorithm 1 | RND novelty of `[s \| g]` ([`rnd::Rnd`]) |
//!
//! The training adversary is the other, independent axis ([`crate::env::Adversary`]): none,
//! random, competent, frozen networks from disk, or IGOAL's self-play snapshots
//! (`igoal:latest`, `igoal:pool`, `igoal:control`). IGOAL ([`igoal`]) is such a source,
//! not a relabelling: a driver around one [`Trainer`] (or two) that freezes copies of the
//! agent ([`policy`]) into the pool its envs' adversaries act from, without touching the
//! loop; "EHER with IGOAL" is `algo = eher` against `igoal:latest`. [`AlgoName`] is how
//! configs, legends and snapshot metadata spell such a pair (`igoal` for self-play).
//!
//! The learner is a third axis ([`Learner`], the run config's `learner`): `faer`, the
//! [`QAgent`] of each seed's [`Trainer`], or `jax`, issue 24's population learner
//! (`population`, the `python` feature): `population::JaxPopulation` holds the Q-networks
//! and Adam state of all seeds of a run stacked on JAX's device, and
//! `population::drive_population` steps their trainers in lockstep through the trainer's
//! phases ([`Trainer::act_inputs`], [`Trainer::finish_step`], [`Trainer::sample_update`],
//! [`Trainer::observe_update`], [`Trainer::count_update`], [`Trainer::target_copy_due`]), copying each network back
//! into its `QAgent` before the host reads it (evaluations, checkpoints, the end); EHER's
//! candidate pairs are scored on JAX between its rounds ([`Trainer::prepare_update`],
//! [`Trainer::finish_prepared_update`]). Still to come: storage-time EHER and IGOAL's
//! snapshots on the population (refused today), variants, map cells and sweep trials as
//! populations.

pub mod dqn;
pub mod driver;
pub mod eval;
pub mod igoal;
pub mod policy;
#[cfg(feature = "python")]
pub mod population;
pub mod rnd;
pub mod trainer;

pub use crate::env::IgoalMode;
pub use crate::nn::ValueStream;
pub use dqn::{DqnConfig, EpsilonPer, LossKind, QAgent, QInput, SparseInput, TargetUpdate};
pub use driver::{Checkpoints, Drive, drive, train, train_checkpointed, train_observed};
pub use eval::{EvalConfig, EvalCounts, EvalPoint, Evaluator};
pub use igoal::{IgoalTrainer, SelfPlay};
pub use policy::{Draw, FrozenPolicy, PolicyMeta, PolicyPool, PoolAdversary};
pub use rnd::{Rnd, RndConfig};
pub use trainer::{SeedRun, TakenSnapshot, Trainer, TrainerConfig};

use crate::config_enum::{ConfigName, config_enum, not_one_of};
use crate::error::Error;

config_enum! {
    /// The relabelling algorithm of a run.
    #[names = "kebab-case"]
    #[derive(Default)]
    pub enum Algo {
        /// Hindsight Experience Replay: uniform relabelling.
        #[default]
        Her,
        /// Error-prioritised HER: Algorithm 1 ranked by the online TD error.
        Eher,
        /// Curiosity-prioritised HER with RND novelty as the score (the paper's CHER).
        CherRnd,
    }
}

impl Algo {
    /// The name in figures and legends.
    pub fn label(self) -> &'static str {
        AlgoName::from(self).label()
    }
}

impl ConfigName for Algo {
    const PARAMETER: &'static str = "algo";

    fn unknown(text: &str) -> Error {
        if text == "igoal" {
            return Error::parameter(
                "algo",
                "`igoal` is a training adversary, not a relabelling (for algo, or for \
                 igoal.base under algo = \"igoal\"): name her, eher or cher-rnd, and train it \
                 against igoal:latest, igoal:pool or igoal:control (env_options.adversary)",
            );
        }
        unknown_algo::<Algo>(text)
    }
}

/// `cher`'s named error, else the list of names.
fn unknown_algo<T: ConfigName>(text: &str) -> Error {
    if text == "cher" {
        return Error::parameter(
            "algo",
            "`cher` is ambiguous (Fang et al.'s curriculum-guided HER is also CHER); the \
             paper's RND-scored variant is `cher-rnd`",
        );
    }
    not_one_of::<T>(text)
}

config_enum! {
    /// How a config's `algo` key, legends and snapshot metadata spell a run's (relabelling,
    /// training adversary) pair: the relabelling, or `igoal` for any relabelling
    /// (`[igoal] base`) against IGOAL's self-play snapshots. Only a spelling: the code's two
    /// axes are [`Algo`] and [`crate::env::Adversary`].
    #[names = "kebab-case"]
    #[derive(Default)]
    pub enum AlgoName {
        #[default]
        Her,
        Eher,
        CherRnd,
        Igoal,
    }
}

impl AlgoName {
    /// The spelling of `algo` trained against `adversary`.
    pub fn of(algo: Algo, adversary: &crate::env::Adversary) -> AlgoName {
        match adversary {
            crate::env::Adversary::Igoal(_) => AlgoName::Igoal,
            _ => algo.into(),
        }
    }

    /// The name in figures and legends.
    pub fn label(self) -> &'static str {
        match self {
            AlgoName::Her => "HER",
            AlgoName::Eher => "EHER",
            AlgoName::CherRnd => "CHER-RND",
            AlgoName::Igoal => "IGOAL",
        }
    }

    /// The relabelling it names, `None` for `igoal` (whose relabelling is its base).
    pub fn relabelling(self) -> Option<Algo> {
        match self {
            AlgoName::Her => Some(Algo::Her),
            AlgoName::Eher => Some(Algo::Eher),
            AlgoName::CherRnd => Some(Algo::CherRnd),
            AlgoName::Igoal => None,
        }
    }
}

impl From<Algo> for AlgoName {
    fn from(algo: Algo) -> AlgoName {
        match algo {
            Algo::Her => AlgoName::Her,
            Algo::Eher => AlgoName::Eher,
            Algo::CherRnd => AlgoName::CherRnd,
        }
    }
}

impl ConfigName for AlgoName {
    const PARAMETER: &'static str = "algo";

    fn unknown(text: &str) -> Error {
        unknown_algo::<AlgoName>(text)
    }
}

config_enum! {
    /// Which learner trains a run's Q-networks (`learner`): the faer learner, one seed per
    /// rayon worker (the default), or the seeds of the run as one JAX population stepped
    /// in lockstep (`algo::population`, the `python` feature and JAX in the kernels' venv).
    #[names = "lowercase"]
    #[derive(Default)]
    pub enum Learner {
        #[default]
        Faer,
        Jax,
    }
}

impl ConfigName for Learner {
    const PARAMETER: &'static str = "learner";

    fn unknown(text: &str) -> Error {
        not_one_of::<Learner>(text)
    }
}
