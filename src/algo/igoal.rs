//! IGOAL, Iterative Goal-Oriented Adversary Learning: a source of training adversaries, the
//! agent's own frozen copies (`igoal:latest`, `igoal:pool`, `igoal:control`), beside any
//! relabelling ("EHER with IGOAL"). [`IgoalTrainer`] is a small driver around one
//! [`Trainer`] (`latest`, `pool`) or two (`control`), a [`Drive`] like the plain trainer;
//! the loop, the relabelling and the envs are the plain trainer's. This module depends on
//! the trainer, never the other way round.
//!
//! Every `interval` (h) env steps the driver freezes the online network of the agent that
//! makes snapshots ([`FrozenPolicy::freeze`]: one weight copy) and appends it to a
//! [`PolicyPool`] that the training envs' adversaries ([`PoolAdversary`]) act from. Snapshot
//! `k` is taken after the lockstep step that reaches `k * h` env steps, so the adversary
//! moving in a step that starts at `t` env steps is snapshot `floor(t / h)` (the one of step
//! `floor(t / h) * h` when h is a multiple of the batch), and random before the first.
//!
//! | mode | agent reported | its adversary | snapshots of |
//! |---|---|---|---|
//! | `latest` (the paper) | the IGOAL agent | the newest snapshot | the agent |
//! | `pool` | the IGOAL agent | a snapshot drawn per env per episode among all so far | the agent |
//! | `control` | B: the relabelling alone | A's newest snapshot | A, an IGOAL `latest` agent trained beside B |
//!
//! In `control` both trainers step in turn (A, then B) in one thread, A with a seed derived
//! from B's; the run's curve is B's ("IGOAL using control agent" in the paper).

use std::sync::Arc;

use super::EvalPoint;
use super::driver::Drive;
use super::policy::{Draw, FrozenPolicy, PolicyPool, PoolAdversary};
use super::trainer::{SeedRun, TakenSnapshot, Trainer, TrainerConfig};
use crate::checkpoint::{Decoder, Encoder};
use crate::env::{BatchEnv, IgoalMode};
use crate::error::{Error, Result};
use crate::rng::StreamKey;

/// Derives the control agent A's seed from the run's seed.
const CONTROL_TAG: u64 = 0xC0_7201;

/// What IGOAL's self-play needs: whom the agent faces (`igoal:MODE`) and how often it is
/// frozen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SelfPlay {
    pub mode: IgoalMode,
    /// h: env steps between snapshots (the run config's `igoal.interval`).
    pub interval: u64,
}

impl SelfPlay {
    pub fn validate(&self) -> Result<()> {
        if self.interval == 0 {
            return Err(Error::parameter(
                "igoal.interval",
                "0; snapshot the agent every h >= 1 env steps (default 4000)",
            ));
        }
        Ok(())
    }
}

/// One seed of IGOAL training; see the module docs. Built like a [`Trainer`] but from an env
/// factory (control mode needs a second batch of training envs); steps, evaluations and
/// [`into_run`](Self::into_run) are the reported agent's.
pub struct IgoalTrainer<B: BatchEnv> {
    config: SelfPlay,
    agent: Trainer<B>,
    /// Control mode's agent A, whose snapshots both agents face.
    control: Option<Trainer<B>>,
    pool: PolicyPool,
    snapshots: Vec<TakenSnapshot>,
    next_snapshot: u64,
}

impl<B: BatchEnv> IgoalTrainer<B> {
    /// `make_env` builds a batch of training envs with adversary kind `policy` (once, or
    /// twice in control mode); `eval_env` carries the test adversary. `config.algo` is the
    /// relabelling of every agent trained.
    pub fn new(
        config: TrainerConfig,
        igoal: SelfPlay,
        make_env: &dyn Fn() -> Result<B>,
        eval_env: B,
    ) -> Result<Self> {
        igoal.validate()?;
        let pool = PolicyPool::default();
        let draw = match igoal.mode {
            IgoalMode::Pool => Draw::PerEpisode,
            IgoalMode::Latest | IgoalMode::Control => Draw::Latest,
        };
        let with_adversary = |seed: u64| -> Result<B> {
            let mut env = make_env()?;
            let num_actions = env.spec().num_actions;
            env.set_adversary_policy(Box::new(PoolAdversary::<B::Element>::new(
                pool.clone(),
                draw,
                seed,
                num_actions,
            )))?;
            Ok(env)
        };
        let control = match igoal.mode {
            IgoalMode::Control => {
                let seed = StreamKey::new(&[config.seed, CONTROL_TAG]).0;
                let control_config = TrainerConfig {
                    seed,
                    ..config.clone()
                };
                // A is never evaluated; its evaluation batch only has to exist.
                Some(Trainer::new(
                    control_config,
                    with_adversary(seed)?,
                    make_env()?,
                )?)
            }
            _ => None,
        };
        let agent = Trainer::new(config.clone(), with_adversary(config.seed)?, eval_env)?;
        Ok(IgoalTrainer {
            next_snapshot: igoal.interval,
            config: igoal,
            agent,
            control,
            pool,
            snapshots: Vec::new(),
        })
    }

    /// One lockstep step of each trainer (A first in control mode), then a snapshot if one
    /// is due. Returns the reported agent's env steps.
    pub fn step(&mut self) -> Result<u64> {
        if let Some(control) = &mut self.control {
            control.step()?;
        }
        let steps = self.agent.step()?;
        let source = self.control.as_ref().unwrap_or(&self.agent);
        if source.env_steps() >= self.next_snapshot {
            let step = source.env_steps();
            let network = &source.agent().online;
            let policy = FrozenPolicy::freeze(
                network,
                source.config().dqn.encoding,
                format!("step {step}"),
            );
            self.snapshots.push(TakenSnapshot {
                step,
                network: Arc::clone(policy.network()),
            });
            self.pool.push(policy);
            while self.next_snapshot <= step {
                self.next_snapshot += self.config.interval;
            }
        }
        Ok(steps)
    }

    /// Saves the reported agent's trainer (and control mode's A), the snapshots taken so
    /// far and when the next is due: the pool is rebuilt from the snapshots on restore.
    pub fn save_state(&self, out: &mut Encoder) -> Result<()> {
        out.section("igoal");
        out.u64(self.next_snapshot);
        out.u64(self.snapshots.len() as u64);
        for taken in &self.snapshots {
            out.u64(taken.step);
            out.slice(taken.network.parameters());
        }
        self.agent.save_state(out)?;
        if let Some(control) = &self.control {
            control.save_state(out)?;
        }
        Ok(())
    }

    /// Restores what [`save_state`](Self::save_state) saved onto a driver built by
    /// [`new`](Self::new) from the same config.
    pub fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        input.section("igoal")?;
        self.next_snapshot = input.u64("next snapshot")?;
        let count = input.u64("snapshots")?;
        let source = self.control.as_ref().unwrap_or(&self.agent);
        let encoding = source.config().dqn.encoding;
        let mut network = source.agent().online.clone();
        self.snapshots.clear();
        for _ in 0..count {
            let step = input.u64("snapshot step")?;
            input.fill("snapshot network", network.parameters_mut())?;
            let policy = FrozenPolicy::freeze(&network, encoding, format!("step {step}"));
            self.snapshots.push(TakenSnapshot {
                step,
                network: Arc::clone(policy.network()),
            });
            self.pool.push(policy);
        }
        self.agent.restore_state(input)?;
        if let Some(control) = &mut self.control {
            control.restore_state(input)?;
        }
        // [`step`](Self::step) snapshots the source whenever its env steps reach the next
        // snapshot, then moves that past them by whole intervals.
        let source = self.control.as_ref().unwrap_or(&self.agent).env_steps();
        let interval = self.config.interval;
        let mut previous = 0;
        for (index, taken) in self.snapshots.iter().enumerate() {
            if taken.step < previous.max(interval) || taken.step > source {
                return Err(Error::Message(format!(
                    "IGOAL snapshot {index} is of env step {}, not after the snapshot at \
                     {previous} and within the {source} env steps trained",
                    taken.step
                )));
            }
            previous = taken.step.saturating_add(1);
        }
        let next = self.next_snapshot;
        if interval > 0
            && (!next.is_multiple_of(interval)
                || next <= source
                || next > source.saturating_add(interval))
        {
            return Err(Error::Message(format!(
                "the next IGOAL snapshot is due at env step {next}, not the first multiple of \
                 the interval {interval} after the {source} env steps trained"
            )));
        }
        Ok(())
    }

    pub fn is_done(&self) -> bool {
        self.agent.is_done()
    }

    pub fn eval_due(&self) -> bool {
        self.agent.eval_due()
    }

    pub fn evaluate(&mut self) -> Result<EvalPoint> {
        self.agent.evaluate()
    }

    /// The reported agent's env steps.
    pub fn env_steps(&self) -> u64 {
        self.agent.env_steps()
    }

    /// The snapshots taken so far, oldest first.
    pub fn snapshots(&self) -> &[TakenSnapshot] {
        &self.snapshots
    }

    /// The pool the training adversaries draw from.
    pub fn pool(&self) -> &PolicyPool {
        &self.pool
    }

    /// The reported agent's trainer.
    pub fn trainer(&self) -> &Trainer<B> {
        &self.agent
    }

    /// The reported agent's run, with every snapshot taken.
    pub fn into_run(self) -> SeedRun {
        let mut run = self.agent.into_run();
        run.snapshots = self.snapshots;
        run
    }
}

impl<B: BatchEnv> Drive for IgoalTrainer<B> {
    fn step(&mut self) -> Result<u64> {
        IgoalTrainer::step(self)
    }
    fn is_done(&self) -> bool {
        IgoalTrainer::is_done(self)
    }
    fn eval_due(&self) -> bool {
        IgoalTrainer::eval_due(self)
    }
    fn evaluate(&mut self) -> Result<EvalPoint> {
        IgoalTrainer::evaluate(self)
    }
    fn into_run(self) -> SeedRun {
        IgoalTrainer::into_run(self)
    }
    fn env_steps(&self) -> u64 {
        IgoalTrainer::env_steps(self)
    }
    fn save_state(&self, out: &mut Encoder) -> Result<()> {
        IgoalTrainer::save_state(self, out)
    }
    fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        IgoalTrainer::restore_state(self, input)
    }
    fn save_env_state(&self, out: &mut Encoder) -> Result<()> {
        Drive::save_env_state(&self.agent, out)
    }
}
