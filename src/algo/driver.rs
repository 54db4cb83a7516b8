//! The driver: the one loop over a [`Drive`] (a [`Trainer`], or a driver around trainers
//! such as IGOAL's `IgoalTrainer`), with its evaluations, checkpoints, stop requests and
//! failures; [`train`] and its variants run it over one plain trainer.

use std::ops::ControlFlow;

use super::eval::EvalPoint;
use super::trainer::{SeedRun, Trainer, TrainerConfig};
use crate::checkpoint::{Decoder, Encoder};
use crate::env::BatchEnv;
use crate::error::{Error, Result};

/// Trains one seed on envs from `make_env` (stepped in lockstep), evaluating on `eval_env`
/// every `eval.interval` env steps and at the last step. `progress(steps)` gets the env
/// steps of every lockstep step. A driver around trainers (IGOAL's) goes through [`drive`]
/// instead.
pub fn train<B: BatchEnv>(
    config: TrainerConfig,
    make_env: &dyn Fn() -> Result<B>,
    eval_env: B,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<SeedRun> {
    train_observed(config, make_env, eval_env, progress, &|_| {
        ControlFlow::Continue(())
    })
}

/// [`train`], calling `on_eval` with each evaluation as soon as it is made (the Python
/// door reports them to Ray Tune this way). `ControlFlow::Break` stops the seed there: the
/// returned run holds the evaluations so far and the network as it is.
pub fn train_observed<B: BatchEnv>(
    config: TrainerConfig,
    make_env: &dyn Fn() -> Result<B>,
    eval_env: B,
    progress: &(dyn Fn(u64) + Sync),
    on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
) -> Result<SeedRun> {
    train_checkpointed(
        config,
        make_env,
        eval_env,
        progress,
        on_eval,
        &Checkpoints::default(),
    )
}

/// Stores a checkpoint payload taken at the given env steps.
pub type SaveCheckpoint<'a> = dyn Fn(u64, &[u8]) -> Result<()> + 'a;

/// How a seed checkpoints: every `interval` env steps (0: never) and when a stop is asked
/// for ([`crate::checkpoint::stop_requested`]), `save(env_steps, payload)` stores the
/// trainer's state; `resume` is a payload to continue from.
#[derive(Default)]
pub struct Checkpoints<'a> {
    pub interval: u64,
    pub save: Option<&'a SaveCheckpoint<'a>>,
    pub resume: Option<Vec<u8>>,
    /// The checkpoint file `resume` was read from, to name in errors.
    pub path: Option<&'a std::path::Path>,
    /// Also save when the seed completes (an experiment reads complete stages back from
    /// these when it resumes).
    pub at_end: bool,
}

/// [`train_observed`] with checkpoints: restores `checkpoints.resume` first, then saves
/// every `checkpoints.interval` env steps (after any evaluation due at that step). A stop
/// request saves and returns [`Error::Interrupted`]; the resumed seed's evaluations,
/// networks and snapshots are those of a run never stopped.
pub fn train_checkpointed<B: BatchEnv>(
    config: TrainerConfig,
    make_env: &dyn Fn() -> Result<B>,
    eval_env: B,
    progress: &(dyn Fn(u64) + Sync),
    on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
    checkpoints: &Checkpoints,
) -> Result<SeedRun> {
    drive(
        Trainer::new(config, make_env()?, eval_env)?,
        progress,
        on_eval,
        checkpoints,
    )
}

/// What [`drive`] needs of a trainer: a [`Trainer`] itself, or a driver around trainers that
/// changes who moves as their envs' adversary between steps (IGOAL's self-play,
/// `algo::igoal::IgoalTrainer`).
pub trait Drive {
    fn step(&mut self) -> Result<u64>;
    fn is_done(&self) -> bool;
    fn eval_due(&self) -> bool;
    fn evaluate(&mut self) -> Result<EvalPoint>;
    fn into_run(self) -> SeedRun;
    fn env_steps(&self) -> u64;
    fn save_state(&self, out: &mut Encoder) -> Result<()>;
    fn restore_state(&mut self, input: &mut Decoder) -> Result<()>;
    /// The training envs' part of [`save_state`](Self::save_state): an error when the env
    /// type cannot be checkpointed.
    fn save_env_state(&self, out: &mut Encoder) -> Result<()>;
}

impl<B: BatchEnv> Drive for Trainer<B> {
    fn step(&mut self) -> Result<u64> {
        Trainer::step(self)
    }
    fn is_done(&self) -> bool {
        Trainer::is_done(self)
    }
    fn eval_due(&self) -> bool {
        Trainer::eval_due(self)
    }
    fn evaluate(&mut self) -> Result<EvalPoint> {
        Trainer::evaluate(self)
    }
    fn into_run(self) -> SeedRun {
        Trainer::into_run(self)
    }
    fn env_steps(&self) -> u64 {
        Trainer::env_steps(self)
    }
    fn save_state(&self, out: &mut Encoder) -> Result<()> {
        Trainer::save_state(self, out)
    }
    fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        Trainer::restore_state(self, input)
    }
    fn save_env_state(&self, out: &mut Encoder) -> Result<()> {
        self.env().save_state(out)
    }
}

/// Saves `trainer` through `checkpoints.save` (nothing without one).
fn save_checkpoint(trainer: &impl Drive, checkpoints: &Checkpoints) -> Result<()> {
    let Some(save) = checkpoints.save else {
        return Ok(());
    };
    let mut out = Encoder::new();
    trainer.save_state(&mut out)?;
    save(trainer.env_steps(), &out.into_bytes())
}

/// The loop: step until done, evaluating when due and checkpointing when due. A step or
/// an evaluation that fails ends the seed with the run so far and the error in
/// [`SeedRun::error`]; a stop request ends it with a checkpoint and [`Error::Interrupted`].
pub fn drive(
    mut trainer: impl Drive,
    progress: &(dyn Fn(u64) + Sync),
    on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
    checkpoints: &Checkpoints,
) -> Result<SeedRun> {
    fn step(
        trainer: &mut impl Drive,
        progress: &(dyn Fn(u64) + Sync),
        on_eval: &dyn Fn(&EvalPoint) -> ControlFlow<()>,
    ) -> Result<ControlFlow<()>> {
        progress(trainer.step()?);
        if trainer.eval_due() {
            return Ok(on_eval(&trainer.evaluate()?));
        }
        Ok(ControlFlow::Continue(()))
    }
    if let Some(payload) = &checkpoints.resume {
        let mut input = Decoder::new(payload);
        trainer
            .restore_state(&mut input)
            .and_then(|()| input.finish())
            .map_err(|error| Error::Checkpoint {
                path: checkpoints.path.map(Into::into).unwrap_or_default(),
                problem: format!("it does not fit this run: {error}"),
            })?;
        progress(trainer.env_steps());
    }
    // An env that cannot save its state (CLEVR-Play on MJX or Warp, its high level) trains
    // without checkpoints rather than failing at the first one.
    let checkpointable = checkpoints.save.is_some()
        && match trainer.save_env_state(&mut Encoder::new()) {
            Ok(()) => true,
            Err(error) => {
                eprintln!("igoal: this run writes no checkpoints: {error}");
                false
            }
        };
    let unsaved = Checkpoints::default();
    let checkpoints = if checkpointable {
        checkpoints
    } else {
        &unsaved
    };
    let interval = checkpoints.interval;
    let next_after = |steps: u64| (steps / interval.max(1) + 1) * interval.max(1);
    let mut next_checkpoint = next_after(trainer.env_steps());
    let mut failed = None;
    while !trainer.is_done() {
        if let Some(signal) = crate::checkpoint::stop_requested() {
            save_checkpoint(&trainer, checkpoints)?;
            return Err(Error::Interrupted {
                signal: signal.to_string(),
                env_steps: trainer.env_steps(),
            });
        }
        match step(&mut trainer, progress, on_eval) {
            Ok(ControlFlow::Continue(())) => {}
            Ok(ControlFlow::Break(())) => break,
            Err(error) => {
                failed = Some(error.to_string());
                break;
            }
        }
        if interval > 0 && trainer.env_steps() >= next_checkpoint && !trainer.is_done() {
            save_checkpoint(&trainer, checkpoints)?;
            next_checkpoint = next_after(trainer.env_steps());
        }
    }
    if checkpoints.at_end && failed.is_none() && trainer.is_done() {
        save_checkpoint(&trainer, checkpoints)?;
    }
    let mut run = trainer.into_run();
    run.error = failed;
    Ok(run)
}
