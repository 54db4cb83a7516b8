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
    agent: Trainer<B>,
    /// Control mode's agent A, whose snapshots both agents face.
    control: Option<Trainer<B>>,
    snapshots: Snapshots,
}

/// The snapshots of one IGOAL agent's self-play: those taken, when the next is due, and
/// the pool its (and in `control` mode B's) training adversaries act from. Shared by
/// [`IgoalTrainer`] and the JAX population's members (`algo::population`), which bring the
/// agent's network back from the device before a snapshot is due.
pub struct Snapshots {
    config: SelfPlay,
    pool: PolicyPool,
    taken: Vec<TakenSnapshot>,
    next: u64,
}

impl Snapshots {
    /// No snapshot yet; the first is due at `config.interval` env steps.
    pub fn new(config: SelfPlay) -> Result<Self> {
        config.validate()?;
        Ok(Snapshots {
            next: config.interval,
            config,
            pool: PolicyPool::default(),
            taken: Vec::new(),
        })
    }

    /// `env`, its adversary acting from the pool as the mode says (`seed` keys its draws).
    pub fn install<B: BatchEnv>(&self, mut env: B, seed: u64) -> Result<B> {
        let draw = match self.config.mode {
            IgoalMode::Pool => Draw::PerEpisode,
            IgoalMode::Latest | IgoalMode::Control => Draw::Latest,
        };
        let num_actions = env.spec().num_actions;
        env.set_adversary_policy(Box::new(PoolAdversary::<B::Element>::new(
            self.pool.clone(),
            draw,
            seed,
            num_actions,
        )))?;
        Ok(env)
    }

    /// Whether a snapshot is due after a lockstep step that reached `env_steps`.
    pub fn due(&self, env_steps: u64) -> bool {
        env_steps >= self.next
    }

    /// Freezes `source`'s online network into the pool if a snapshot is due at its env
    /// steps, and moves the next one past them by whole intervals.
    pub fn take_if_due<B: BatchEnv>(&mut self, source: &Trainer<B>) {
        let step = source.env_steps();
        if !self.due(step) {
            return;
        }
        let policy = FrozenPolicy::freeze(
            &source.agent().online,
            source.config().dqn.encoding,
            format!("step {step}"),
        );
        self.taken.push(TakenSnapshot {
            step,
            network: Arc::clone(policy.network()),
        });
        self.pool.push(policy);
        while self.next <= step {
            self.next += self.config.interval;
        }
    }

    /// The snapshots taken so far, oldest first.
    pub fn taken(&self) -> &[TakenSnapshot] {
        &self.taken
    }

    pub fn pool(&self) -> &PolicyPool {
        &self.pool
    }

    pub fn into_taken(self) -> Vec<TakenSnapshot> {
        self.taken
    }

    /// Writes when the next snapshot is due and every snapshot taken.
    pub fn save_state(&self, out: &mut Encoder) {
        out.section("igoal");
        out.u64(self.next);
        out.u64(self.taken.len() as u64);
        for taken in &self.taken {
            out.u64(taken.step);
            out.slice(taken.network.parameters());
        }
    }

    /// Reads what [`save_state`](Self::save_state) wrote into snapshots of `source`'s
    /// network shape and encoding, and rebuilds the pool from them.
    pub fn restore_state<B: BatchEnv>(
        &mut self,
        input: &mut Decoder,
        source: &Trainer<B>,
    ) -> Result<()> {
        input.section("igoal")?;
        self.next = input.u64("next snapshot")?;
        let count = input.u64("snapshots")?;
        let encoding = source.config().dqn.encoding;
        let mut network = source.agent().online.clone();
        self.taken.clear();
        for _ in 0..count {
            let step = input.u64("snapshot step")?;
            input.fill("snapshot network", network.parameters_mut())?;
            let policy = FrozenPolicy::freeze(&network, encoding, format!("step {step}"));
            self.taken.push(TakenSnapshot {
                step,
                network: Arc::clone(policy.network()),
            });
            self.pool.push(policy);
        }
        Ok(())
    }

    /// Checks the restored snapshots against the `source` env steps their agent has
    /// trained (restored after them): [`take_if_due`](Self::take_if_due) snapshots the
    /// source whenever its env steps reach the next snapshot, then moves that past them by
    /// whole intervals.
    pub fn check_restored(&self, source: u64) -> Result<()> {
        let interval = self.config.interval;
        let mut previous = 0;
        for (index, taken) in self.taken.iter().enumerate() {
            if taken.step < previous.max(interval) || taken.step > source {
                return Err(Error::Message(format!(
                    "IGOAL snapshot {index} is of env step {}, not after the snapshot at \
                     {previous} and within the {source} env steps trained",
                    taken.step
                )));
            }
            previous = taken.step.saturating_add(1);
        }
        let next = self.next;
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
        let snapshots = Snapshots::new(igoal)?;
        let with_adversary = |seed: u64| -> Result<B> { snapshots.install(make_env()?, seed) };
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
            agent,
            control,
            snapshots,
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
        self.snapshots.take_if_due(source);
        Ok(steps)
    }

    /// Saves the reported agent's trainer (and control mode's A), the snapshots taken so
    /// far and when the next is due: the pool is rebuilt from the snapshots on restore.
    pub fn save_state(&self, out: &mut Encoder) -> Result<()> {
        self.snapshots.save_state(out);
        self.agent.save_state(out)?;
        if let Some(control) = &self.control {
            control.save_state(out)?;
        }
        Ok(())
    }

    /// Restores what [`save_state`](Self::save_state) saved onto a driver built by
    /// [`new`](Self::new) from the same config.
    pub fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        let source = self.control.as_ref().unwrap_or(&self.agent);
        self.snapshots.restore_state(input, source)?;
        self.agent.restore_state(input)?;
        if let Some(control) = &mut self.control {
            control.restore_state(input)?;
        }
        let source = self.control.as_ref().unwrap_or(&self.agent);
        self.snapshots.check_restored(source.env_steps())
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
        self.snapshots.taken()
    }

    /// The pool the training adversaries draw from.
    pub fn pool(&self) -> &PolicyPool {
        self.snapshots.pool()
    }

    /// The reported agent's trainer.
    pub fn trainer(&self) -> &Trainer<B> {
        &self.agent
    }

    /// The reported agent's run, with every snapshot taken.
    pub fn into_run(self) -> SeedRun {
        let mut run = self.agent.into_run();
        run.snapshots = self.snapshots.into_taken();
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
