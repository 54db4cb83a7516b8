//! The population learner (`learner = "jax"`, issue 24): the seeds of a run trained as one
//! population of Double DQN learners on JAX.
//!
//! - [`JaxPopulation`] (`learner.rs`): P learners of one network shape stacked on JAX's
//!   default device (the GPU where there is one), one gradient step of all members per
//!   call (or K steps in one compiled `lax.scan`, [`JaxPopulation::update_many`]), greedy
//!   acting for all members in one call, hard and Polyak targets; tested equal to the faer
//!   learner's update to 1e-5.
//! - [`StagedBatches`] (`staged.rs`): the batches of one call, member-major, as compact
//!   rows the device encodes by the codec's [`InputLayout`](crate::env::InputLayout) (or
//!   encoded rows for a codec without one).
//! - [`drive_population`] (`driver.rs`): the [`Trainer`](super::Trainer)s of the members
//!   stepped in lockstep (host work on the rayon pool) through the trainer's phases,
//!   their greedy actions and gradient steps through the population, with the evaluations, checkpoints, stop
//!   requests and `on_eval` callbacks of [`super::driver::drive`] per member.
//!
//! - EHER (relabelling at sampling time): the candidate pairs of every member's batch
//!   scored in one call by the networks after the previous gradient step
//!   ([`JaxPopulation::score_pairs`], faer's `QAgent::td_errors` on JAX, tested equal to
//!   1e-5 in `tests_eher.rs`), the owed steps run one round at a time (two round trips per
//!   round: the scores, then the update), the picks and batches on the host.
//!
//! IGOAL's self-play (`latest`, `pool`) runs here too: a member carries its
//! [`Snapshots`](crate::algo::igoal::Snapshots), taken from its network brought back from
//! the device. Not yet on JAX (refused by `RunConfig::validate` with `learner = "jax"`):
//! EHER's ranking at storage time (host code that reads the agent between updates) and
//! IGOAL's control mode (a second agent per seed).

pub mod driver;
mod learner;
mod staged;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_eher;

pub use driver::{Member, drive_population};
pub use learner::{JaxPopulation, MODULE, MemberState};
pub use staged::{MemberSlots, StagedBatches};
