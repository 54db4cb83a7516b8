//! Runs trained as one population (`learner = "jax"`): the seeds of several runs that share
//! a [`population_key`] stepped in lockstep as the members of one
//! [`drive_population`](crate::algo::population::drive_population) call, each run keeping
//! everything it has alone: its folder (opened, resumed from its checkpoints, written and
//! completed as [`super::run`] does), its [`RunSummary`], its progress and evaluation
//! callbacks, and its failure, recorded in its own folder without failing the other runs.
//! A `learner = "jax"` run of its own ([`super::run`], an experiment's stage) is a group of
//! one; `igoal sweep --learner jax` trains the pending trials of a key as one group
//! ([`crate::sweep`]).
//!
//! The members of a population do not see each other: on one backend and machine a run
//! trains to the same bits in a group of one as among others (tests/population_sweep.rs).
//! What the population cannot do for all its members at once fails them all: its building
//! (no JAX), a stop request (each folder then says how to resume), a checkpoint that cannot
//! be written.

use std::ops::ControlFlow;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use super::RunConfig;
use super::folder::{self, Stage};
use super::seeds::{Prepared, RunAdversaries, RunSummary, record_failure};
use crate::algo::{EvalPoint, Learner};
use crate::env::registry;
use crate::error::{Error, Result};

/// One run of a group: its config, its folder and its callbacks, as [`super::run_observed`]
/// takes them.
pub struct GroupRun<'a> {
    pub config: &'a RunConfig,
    pub out: Option<&'a Path>,
    /// `progress(done, total)`: env steps over the run's own seeds.
    pub progress: &'a (dyn Fn(u64, u64) + Sync),
    /// `on_eval(seed, point)` after each evaluation of each of the run's seeds (from the
    /// thread driving the population); `ControlFlow::Break` stops that seed there.
    pub on_eval: &'a (dyn Fn(u64, &EvalPoint) -> ControlFlow<()> + Sync),
}

/// What the runs of one population must share: the network shape (the env, its encoded
/// input width and action count, `dqn.hidden`, the head, the value stream, the loss, the
/// encoding), the envs stepped in lockstep per seed (`num_envs`) and `dqn.batch_size`. Its
/// text names them (`igoal sweep` prints it).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct PopulationKey(String);

impl std::fmt::Display for PopulationKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The population key of `config` (see [`PopulationKey`]); an error for an env id or env
/// options that build no env.
pub fn population_key(config: &RunConfig) -> Result<PopulationKey> {
    let spec = registry::spec(&config.env, &config.env_options)?;
    let dqn = &config.dqn;
    let hidden: Vec<String> = dqn.hidden.iter().map(usize::to_string).collect();
    Ok(PopulationKey(format!(
        "{} ({} inputs, {} actions), hidden [{}], {}, {:?} value stream, {:?} loss, {:?} \
         encoding, num_envs {}, batch_size {}",
        config.env,
        spec.encoded_len(dqn.encoding).input(),
        spec.num_actions,
        hidden.join(", "),
        if dqn.dueling {
            "dueling head"
        } else {
            "plain head"
        },
        dqn.value_stream,
        dqn.loss,
        dqn.encoding,
        config.num_envs,
        dqn.batch_size
    )))
}

/// Trains `runs` as one population (see the module docs) and returns each run's result,
/// in order: its summary, or why it failed (a panic as `panicked: ...`). Every run must have
/// `learner = "jax"` and the key of the first; a run that does not fails alone, by name.
pub fn run_group(runs: &[GroupRun<'_>]) -> Vec<Result<RunSummary>> {
    group_in(runs, Stage::Run)
        .into_iter()
        .map(|outcome| {
            outcome.unwrap_or_else(|panic| {
                Err(Error::Message(format!(
                    "panicked: {}",
                    folder::panic_message(panic.as_ref())
                )))
            })
        })
        .collect()
}

/// A run's result, or the panic that ended it.
pub(super) type Outcome = std::thread::Result<Result<RunSummary>>;

/// [`run_group`] with every run's folder treated as `stage` says, panics kept as they were
/// (a group of one resumes its panic as [`super::run`] would).
pub(super) fn group_in(runs: &[GroupRun<'_>], stage: Stage) -> Vec<Outcome> {
    let mut outcomes: Vec<Option<Outcome>> = (0..runs.len()).map(|_| None).collect();
    // Checked and opened one by one, as `run` does: a run that cannot start is not recorded
    // in its folder.
    let mut key: Option<PopulationKey> = None;
    let mut opened = Vec::with_capacity(runs.len());
    for (index, run) in runs.iter().enumerate() {
        match open(run, stage, &mut key) {
            Ok(adversaries) => opened.push((index, adversaries)),
            Err(error) => outcomes[index] = Some(Ok(Err(error))),
        }
    }
    let mut prepared = Vec::with_capacity(opened.len());
    for (index, adversaries) in opened {
        let run = &runs[index];
        let started = catch_unwind(AssertUnwindSafe(|| {
            Prepared::open(run.config, run.out, stage, run.progress, run.on_eval)
        }));
        match started {
            Ok(Ok(ready)) => prepared.push((index, adversaries, ready)),
            Ok(Err(error)) => outcomes[index] = Some(fail(run, stage, Ok(Err(error)))),
            Err(panic) => outcomes[index] = Some(fail(run, stage, Err(panic))),
        }
    }
    if !prepared.is_empty() {
        for (index, outcome) in train(runs, prepared, stage) {
            outcomes[index] = Some(outcome);
        }
    }
    outcomes
        .into_iter()
        .map(|outcome| outcome.expect("every run has an outcome"))
        .collect()
}

/// `run`'s checks before its folder is touched, then the folder opened: the config valid
/// with `learner = "jax"`, the key of the group's first run (`key`, set by it).
fn open(
    run: &GroupRun<'_>,
    stage: Stage,
    key: &mut Option<PopulationKey>,
) -> Result<RunAdversaries> {
    let config = run.config;
    config.validate()?;
    if config.learner != Learner::Jax {
        return Err(Error::parameter(
            "learner",
            format!(
                "\"{}\" in a group of runs trained as one population: only learner = \"jax\" \
                 trains that way; train this run on its own",
                config.learner
            ),
        ));
    }
    let own = population_key(config)?;
    match key {
        Some(key) if *key != own => {
            return Err(Error::parameter(
                "population",
                format!(
                    "this run's key ({own}) differs from the group's ({key}): a population \
                     shares its network shape, num_envs and dqn.batch_size; train it in a \
                     group of its own"
                ),
            ));
        }
        Some(_) => {}
        None => *key = Some(own),
    }
    // Snapshots and pools are read once here, and every seed's envs share their networks.
    let adversaries = RunAdversaries::load(config)?;
    if let Some(out) = run.out {
        folder::open(out, config, stage)?;
    }
    Ok(adversaries)
}

/// Records `outcome` as the failure it is in `run`'s folder.
fn fail(run: &GroupRun<'_>, stage: Stage, outcome: Outcome) -> Outcome {
    record_failure(run.out, stage, &outcome);
    outcome
}

/// The prepared runs' seeds trained as the members of one population, then each run
/// finished from its own seeds' runs.
fn train<'a>(
    runs: &'a [GroupRun<'a>],
    prepared: Vec<(usize, RunAdversaries, Prepared<'a>)>,
    stage: Stage,
) -> Vec<(usize, Outcome)> {
    #[cfg(not(feature = "python"))]
    {
        // `validate` refuses learner = "jax" in a build without Python.
        prepared
            .into_iter()
            .map(|(index, _, ready)| {
                let error = Error::parameter("learner", "\"jax\" needs the python feature");
                (
                    index,
                    fail(&runs[index], stage, Ok(ready.finish(Err(error)))),
                )
            })
            .collect()
    }
    #[cfg(feature = "python")]
    {
        population::train(runs, prepared, stage)
    }
}

#[cfg(feature = "python")]
mod population {
    use super::*;
    use crate::algo::igoal::Snapshots;
    use crate::algo::policy;
    use crate::algo::population::{Member, drive_population};
    use crate::algo::{SeedRun, Trainer, driver};
    use crate::env::BatchEnv;
    use crate::env::registry::{EnvId, EnvKind, EnvOptions};
    use crate::run::folder::checkpoint_file;
    use crate::run::seeds::{eval_env, resume_payload, save_payload, train_env};
    use std::path::PathBuf;

    /// One prepared run in the population: which members are its seeds.
    struct Slot<'a> {
        index: usize,
        prepared: Prepared<'a>,
        /// Its members' range in the population (empty when building them failed).
        members: std::ops::Range<usize>,
    }

    pub(super) fn train<'a>(
        runs: &'a [GroupRun<'a>],
        prepared: Vec<(usize, RunAdversaries, Prepared<'a>)>,
        stage: Stage,
    ) -> Vec<(usize, Outcome)> {
        // One env family for every member (the key names the env).
        let kind = runs[prepared[0].0].config.env.kind();
        macro_rules! train_with {
            ($make:expr) => {
                on($make, runs, prepared, stage)
            };
        }
        match kind {
            EnvKind::DigitFlip { .. } => train_with!(registry::make_digit_flip),
            EnvKind::BitFlip { .. } => train_with!(registry::make_bit_flip),
            EnvKind::ClevrPlay => train_with!(registry::make_clevr_play),
            EnvKind::ClevrLanguage => train_with!(policy::make_clevr_language),
        }
    }

    type Save<'a> = Box<driver::SaveCheckpoint<'a>>;

    fn on<'a, B: BatchEnv>(
        make: fn(&EnvId, usize, &EnvOptions) -> Result<B>,
        runs: &'a [GroupRun<'a>],
        prepared: Vec<(usize, RunAdversaries, Prepared<'a>)>,
        stage: Stage,
    ) -> Vec<(usize, Outcome)>
    where
        B::Element: numpy::Element,
    {
        // Every seed's checkpoint path and save callback, run by run, kept while the
        // members borrow them.
        let hashes: Vec<String> = prepared
            .iter()
            .map(|(index, ..)| runs[*index].config.hash())
            .collect();
        let paths: Vec<Vec<Option<PathBuf>>> = prepared
            .iter()
            .map(|(index, _, ready)| {
                let out = runs[*index].out;
                ready
                    .seeds
                    .iter()
                    .map(|&seed| out.map(|out| checkpoint_file(out, seed)))
                    .collect()
            })
            .collect();
        let saves: Vec<Vec<Option<Save<'_>>>> = prepared
            .iter()
            .enumerate()
            .map(|(at, (index, _, ready))| {
                let config = runs[*index].config;
                let hash = &hashes[at];
                ready
                    .seeds
                    .iter()
                    .zip(&paths[at])
                    .map(|(&seed, path)| {
                        path.as_deref().map(|path| {
                            Box::new(move |env_steps: u64, payload: &[u8]| {
                                save_payload(config, path, hash, seed, env_steps, payload)
                            }) as Save<'_>
                        })
                    })
                    .collect()
            })
            .collect();
        let mut members: Vec<Member<'_, B>> = Vec::new();
        let mut slots: Vec<Slot<'a>> = Vec::with_capacity(prepared.len());
        // Per slot, why its members could not be built.
        let mut failures: Vec<Option<Outcome>> = Vec::with_capacity(prepared.len());
        for (at, (index, adversaries, ready)) in prepared.into_iter().enumerate() {
            let config = runs[index].config;
            let built = catch_unwind(AssertUnwindSafe(|| -> Result<Vec<Member<'_, B>>> {
                let mut own = Vec::with_capacity(ready.seeds.len());
                for (k, &seed) in ready.seeds.iter().enumerate() {
                    // IGOAL's self-play (`latest`, `pool`): the envs' adversary acts from
                    // the member's own snapshots, as `IgoalTrainer` builds them.
                    let self_play = config.self_play().map(Snapshots::new).transpose()?;
                    let env = train_env(make, config, &adversaries, seed)?;
                    let env = match &self_play {
                        Some(snapshots) => snapshots.install(env, seed)?,
                        None => env,
                    };
                    let eval_env = eval_env(make, config, &adversaries)?;
                    let resume = match &paths[at][k] {
                        Some(path) => resume_payload(config, path, &hashes[at], seed)?,
                        None => None,
                    };
                    own.push(Member {
                        trainer: Trainer::new(config.trainer_config(seed), env, eval_env)?,
                        checkpoints: driver::Checkpoints {
                            interval: config.checkpoint_interval,
                            save: saves[at][k].as_deref(),
                            resume,
                            path: paths[at][k].as_deref(),
                            at_end: stage == Stage::Part,
                        },
                        self_play,
                    });
                }
                Ok(own)
            }));
            let start = members.len();
            let failed = match built {
                Ok(Ok(own)) => {
                    members.extend(own);
                    None
                }
                Ok(Err(error)) => Some(Ok(Err(error))),
                Err(panic) => Some(Err(panic)),
            };
            slots.push(Slot {
                index,
                prepared: ready,
                members: start..members.len(),
            });
            failures.push(failed);
        }
        // Which slot each member belongs to, and its seed.
        let owner: Vec<(usize, u64)> = slots
            .iter()
            .enumerate()
            .flat_map(|(at, slot)| {
                let seeds = &slot.prepared.seeds;
                slot.members
                    .clone()
                    .map(move |member| (at, seeds[member - slot.members.start]))
            })
            .collect();
        let trained: Option<std::thread::Result<Result<Vec<SeedRun>>>> = (!members.is_empty())
            .then(|| {
                let slots = &slots;
                let owner = &owner;
                catch_unwind(AssertUnwindSafe(|| {
                    drive_population(
                        members,
                        None,
                        &|member, steps| slots[owner[member].0].prepared.tick(steps),
                        &|member, point| {
                            let (at, seed) = owner[member];
                            slots[at].prepared.record(seed, point)
                        },
                    )
                }))
            });
        finish(runs, slots, failures, trained, stage)
    }

    /// Each slot's run finished from its members' runs, or failed with why the population,
    /// or the building of its members, failed.
    fn finish(
        runs: &[GroupRun<'_>],
        slots: Vec<Slot<'_>>,
        failures: Vec<Option<Outcome>>,
        trained: Option<std::thread::Result<Result<Vec<SeedRun>>>>,
        stage: Stage,
    ) -> Vec<(usize, Outcome)> {
        let mut trained = trained;
        let in_population: Vec<usize> = (0..slots.len())
            .filter(|&at| failures[at].is_none())
            .collect();
        let mut seed_runs: Option<std::vec::IntoIter<SeedRun>> = None;
        let mut shared_failure: Option<std::thread::Result<Error>> = None;
        match trained.take() {
            Some(Ok(Ok(runs))) => seed_runs = Some(runs.into_iter()),
            Some(Ok(Err(error))) => shared_failure = Some(Ok(error)),
            Some(Err(panic)) => shared_failure = Some(Err(panic)),
            None => {}
        }
        let last = in_population.last().copied();
        let mut outcomes = Vec::with_capacity(slots.len());
        for (at, (slot, failed)) in slots.into_iter().zip(failures).enumerate() {
            let run = &runs[slot.index];
            if let Some(failed) = failed {
                // A run whose members could not be built is stopped as `run` stops one.
                let outcome = match failed {
                    Ok(Err(error)) => Ok(slot.prepared.finish(Err(error))),
                    other => other,
                };
                outcomes.push((slot.index, fail(run, stage, outcome)));
                continue;
            }
            // The last run of the population takes the population's own error or panic,
            // the others a copy of it.
            let own = if Some(at) == last {
                shared_failure.take()
            } else {
                shared_failure.as_ref().map(|failure| match failure {
                    Ok(error) => Ok(copy(error)),
                    Err(panic) => Err(Box::new(format!(
                        "the population panicked: {}",
                        folder::panic_message(panic.as_ref())
                    )) as Box<dyn std::any::Any + Send>),
                })
            };
            let outcome = match own {
                Some(Err(panic)) => Err(panic),
                Some(Ok(error)) => {
                    catch_unwind(AssertUnwindSafe(|| slot.prepared.finish(Err(error))))
                }
                None => {
                    let seeds: Vec<SeedRun> = seed_runs
                        .as_mut()
                        .expect("a population trained")
                        .by_ref()
                        .take(slot.members.len())
                        .collect();
                    catch_unwind(AssertUnwindSafe(|| slot.prepared.finish(Ok(seeds))))
                }
            };
            outcomes.push((slot.index, fail(run, stage, outcome)));
        }
        outcomes
    }

    /// The same error for another run of the population (an interruption stays one, so
    /// each folder says how to resume).
    fn copy(error: &Error) -> Error {
        match error {
            Error::Interrupted { signal, env_steps } => Error::Interrupted {
                signal: signal.clone(),
                env_steps: *env_steps,
            },
            error => Error::Message(error.to_string()),
        }
    }
}
