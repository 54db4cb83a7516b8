//! The population driver: P [`Trainer`]s stepped in lockstep (their host work on the
//! rayon pool), their acting and learning through one [`JaxPopulation`] (see the module
//! doc of `super`).
//!
//! Per lockstep step: each trainer explores with its own stream and steps its envs on
//! the greedy actions of its rows ([`Trainer::act_inputs`], [`Trainer::finish_step`]);
//! then every batch of the gradient steps each member is owed is sampled on the host
//! ([`Trainer::sample_update`], [`Trainer::observe_update`]: HER's and CHER-RND's batches
//! do not depend on the Q-network), and one population call runs them all as rounds of a
//! `lax.scan` (Polyak averaging inside) and returns the greedy actions of the updated
//! networks on every member's next rows: one round trip to JAX per lockstep step (two
//! where no gradient step is owed, or after a resume: acting is then a call of its own,
//! by the same compiled program). Members owing fewer steps (a replay that filled later)
//! sit the rest of the rounds out. EHER's batches do depend on it (their candidate goals
//! are ranked by its TD errors): its members' owed steps run one round at a time, each
//! round's candidate pairs of all members scored in one call by the networks after the
//! previous round (`ranked_rounds`). Hard target copies go through the population. Each member's faer agent is brought
//! up to date from the population before anything on the host reads it: its evaluations
//! (which stay the faer code), its checkpoints and the end of the run. A run is a pure
//! function of its config and seeds on one backend and machine (XLA on the CPU is
//! deterministic; on the GPU its deterministic flags are the caller's to set).

use std::ops::ControlFlow;
use std::path::Path;

use rayon::prelude::*;

use super::{JaxPopulation, StagedBatches};
use crate::algo::dqn::{DqnConfig, QAgent};
use crate::algo::driver::Checkpoints;
use crate::algo::eval::EvalPoint;
use crate::algo::igoal::Snapshots;
use crate::algo::trainer::{SeedRun, Trainer};
use crate::checkpoint::{Decoder, Encoder};
use crate::env::{BatchEnv, RowCodec, RowElement};
use crate::error::{Error, Result};

/// One member of a population: its trainer, how it checkpoints, and IGOAL's self-play
/// snapshots of its network where its envs' adversary acts from them (`latest`, `pool`:
/// the envs built with [`Snapshots::install`]).
pub struct Member<'a, B: BatchEnv> {
    pub trainer: Trainer<B>,
    pub checkpoints: Checkpoints<'a>,
    pub self_play: Option<Snapshots>,
}

/// Where a member stands in the loop.
struct State {
    /// Still training (not stopped by `on_eval`, not failed).
    active: bool,
    failed: Option<String>,
    /// The agent on the host is behind the population.
    stale: bool,
    checkpointable: bool,
    next_checkpoint: u64,
}

/// Trains the members in lockstep through one JAX population with JAX from `venv` (the
/// default venv, [`crate::venv::venv_path`], with `None`; see the module doc) and returns each member's run, in order. `progress(member, steps)` gets
/// every member's env steps of every lockstep step (from the rayon pool); `on_eval(member, point)` each evaluation
/// (`ControlFlow::Break` stops that member there). Checkpoints and failures are per member
/// as [`crate::algo::driver::drive`] has them for one seed; a stop request saves every
/// member and returns [`Error::Interrupted`]. Members must share the network shape, the
/// lockstep env count and the batch size (named errors otherwise); their schedules may
/// differ.
pub fn drive_population<B: BatchEnv>(
    mut members: Vec<Member<'_, B>>,
    venv: Option<&Path>,
    progress: &(dyn Fn(usize, u64) + Sync),
    on_eval: &dyn Fn(usize, &EvalPoint) -> ControlFlow<()>,
) -> Result<Vec<SeedRun>>
where
    B::Element: numpy::Element,
{
    check_members(&members)?;
    for (index, member) in members.iter_mut().enumerate() {
        if let Some(payload) = &member.checkpoints.resume {
            let mut input = Decoder::new(payload);
            // A self-playing member's checkpoint is an `IgoalTrainer`'s of one agent.
            let trainer = &mut member.trainer;
            let self_play = &mut member.self_play;
            self_play
                .as_mut()
                .map_or(Ok(()), |snapshots| {
                    snapshots.restore_state(&mut input, trainer)
                })
                .and_then(|()| trainer.restore_state(&mut input))
                .and_then(|()| {
                    let steps = trainer.env_steps();
                    self_play
                        .as_ref()
                        .map_or(Ok(()), |snapshots| snapshots.check_restored(steps))
                })
                .and_then(|()| input.finish())
                .map_err(|error| Error::Checkpoint {
                    path: member.checkpoints.path.map(Into::into).unwrap_or_default(),
                    problem: format!("it does not fit this run: {error}"),
                })?;
            progress(index, member.trainer.env_steps());
        }
    }
    let mut states: Vec<State> = members
        .iter()
        .map(|member| {
            let checkpoints = &member.checkpoints;
            // An env that cannot save its state trains without checkpoints, as in `drive`.
            let checkpointable = checkpoints.save.is_some()
                && match member.trainer.env().save_state(&mut Encoder::new()) {
                    Ok(()) => true,
                    Err(error) => {
                        eprintln!("igoal: this run writes no checkpoints: {error}");
                        false
                    }
                };
            let interval = checkpoints.interval.max(1);
            State {
                active: true,
                failed: None,
                stale: false,
                checkpointable,
                next_checkpoint: (member.trainer.env_steps() / interval + 1) * interval,
            }
        })
        .collect();
    // Built from the (restored) agents: networks, Adam's moments and step counts.
    let dqn = &members[0].trainer.config().dqn;
    let layout = match std::env::var(ROWS_VARIABLE).as_deref() {
        Ok("encoded") => None,
        Ok("compact") | Err(_) => members[0].trainer.env().codec().input_layout(dqn.encoding),
        Ok(other) => {
            return Err(Error::parameter(
                ROWS_VARIABLE,
                format!("{other:?}: set it to \"compact\" (the default) or \"encoded\""),
            ));
        }
    };
    let mut population = {
        let agents: Vec<&QAgent> = members
            .iter()
            .map(|member| member.trainer.agent())
            .collect();
        let venv = crate::venv::venv_path(venv);
        JaxPopulation::from_agents(&agents, dqn, layout.as_ref(), &venv)?
    };
    let count = members.len();
    let rows = members[0].trainer.env().num_envs();
    let width = members[0].trainer.agent().online.input_size();
    let mut loop_state = Lockstep {
        inputs: vec![0f32; count * rows * width],
        staged: StagedBatches::new(count, dqn.batch_size, width, layout.as_ref()),
        greedy: None,
    };
    let stepping = |members: &[Member<'_, B>], states: &[State]| -> Vec<bool> {
        members
            .iter()
            .zip(states)
            .map(|(member, state)| state.active && !member.trainer.is_done())
            .collect()
    };
    loop {
        let step_now = stepping(&members, &states);
        if !step_now.contains(&true) {
            break;
        }
        if let Some(signal) = crate::checkpoint::stop_requested() {
            let chosen: Vec<bool> = states.iter().map(|state| state.checkpointable).collect();
            sync(&population, &mut members, &mut states, &chosen)?;
            for (member, state) in members.iter().zip(&states) {
                if state.checkpointable {
                    save(member)?;
                }
            }
            return Err(Error::Interrupted {
                signal: signal.to_string(),
                env_steps: members[0].trainer.env_steps(),
            });
        }
        lockstep(
            &mut population,
            &mut members,
            &mut states,
            &step_now,
            &mut loop_state,
            progress,
        )?;
        // IGOAL's snapshots due after this step, of networks brought up to date first.
        let snapshot: Vec<bool> = members
            .iter()
            .zip(&states)
            .zip(&step_now)
            .map(|((member, state), &stepped)| {
                let steps = member.trainer.env_steps();
                let due = member.self_play.as_ref().is_some_and(|s| s.due(steps));
                stepped && state.active && due
            })
            .collect();
        if snapshot.contains(&true) {
            sync(&population, &mut members, &mut states, &snapshot)?;
            for (member, _) in members.iter_mut().zip(&snapshot).filter(|(_, due)| **due) {
                if let Some(snapshots) = &mut member.self_play {
                    snapshots.take_if_due(&member.trainer);
                }
            }
        }
        // Evaluations and checkpoints due now, from agents brought up to date at once.
        let due: Vec<(bool, bool)> = members
            .iter()
            .zip(&states)
            .zip(&step_now)
            .map(|((member, state), &stepped)| {
                let live = stepped && state.active;
                let trainer = &member.trainer;
                let interval = member.checkpoints.interval;
                let checkpoint = state.checkpointable
                    && interval > 0
                    && trainer.env_steps() >= state.next_checkpoint
                    && !trainer.is_done();
                (live && trainer.eval_due(), live && checkpoint)
            })
            .collect();
        let chosen: Vec<bool> = due.iter().map(|&(eval, save)| eval || save).collect();
        sync(&population, &mut members, &mut states, &chosen)?;
        for (index, &(eval, checkpoint)) in due.iter().enumerate() {
            let (member, state) = (&mut members[index], &mut states[index]);
            if eval {
                match member.trainer.evaluate() {
                    Ok(point) => {
                        if on_eval(index, &point).is_break() {
                            state.active = false;
                            continue;
                        }
                    }
                    Err(error) => {
                        fail(state, &error);
                        continue;
                    }
                }
            }
            if checkpoint {
                save(member)?;
                let interval = member.checkpoints.interval;
                state.next_checkpoint = (member.trainer.env_steps() / interval + 1) * interval;
            }
        }
    }
    let all = vec![true; count];
    sync(&population, &mut members, &mut states, &all)?;
    let mut runs = Vec::with_capacity(count);
    for (member, state) in members.into_iter().zip(states) {
        let checkpoints = &member.checkpoints;
        if checkpoints.at_end
            && state.checkpointable
            && state.failed.is_none()
            && member.trainer.is_done()
        {
            save(&member)?;
        }
        let mut run = member.trainer.into_run();
        run.error = state.failed;
        if let Some(snapshots) = member.self_play {
            run.snapshots = snapshots.into_taken();
        }
        runs.push(run);
    }
    Ok(runs)
}

/// Members the population can hold together: one lockstep env count and one batch size
/// (the network shape [`JaxPopulation::from_agents`] checks).
fn check_members<B: BatchEnv>(members: &[Member<'_, B>]) -> Result<()> {
    let Some(first) = members.first() else {
        return Err(Error::parameter(
            "population",
            "a population needs at least one member",
        ));
    };
    let key = |member: &Member<'_, B>| {
        let trainer = &member.trainer;
        (trainer.env().num_envs(), trainer.config().dqn.batch_size)
    };
    let (num_envs, batch_size) = key(first);
    for (index, member) in members.iter().enumerate() {
        let (envs, batch) = key(member);
        if (envs, batch) != (num_envs, batch_size) {
            return Err(Error::parameter(
                "population",
                format!(
                    "member {index} (seed {}) steps {envs} envs with batch_size {batch}, member \
                     0 {num_envs} with {batch_size}: a population shares num_envs and \
                     dqn.batch_size (train such members in populations of their own)",
                    member.trainer.config().seed
                ),
            ));
        }
    }
    Ok(())
}

/// The environment variable that picks how batches cross to the population: `compact`
/// rows encoded on the device where the env's codec has an input layout (the default), or
/// `encoded` rows, the `[s; s']` floats (for measuring what the compact rows save).
pub const ROWS_VARIABLE: &str = "IGOAL_POPULATION_ROWS";

/// What the lockstep loop keeps between steps.
struct Lockstep<E: RowElement> {
    /// Every member's encoded rows, to act on (`members x rows x width`).
    inputs: Vec<f32>,
    /// Every member's owed batches, each member filling its own slots.
    staged: StagedBatches<E>,
    /// The next step's greedy actions, from the updates' call (`None`: act first).
    greedy: Option<Vec<u32>>,
}

/// One lockstep step of the `stepping` members: act (unless the last step's updates
/// returned the actions), step, the owed gradient steps in one call that also returns the
/// next step's greedy actions, the hard target copies.
fn lockstep<B: BatchEnv>(
    population: &mut JaxPopulation,
    members: &mut [Member<'_, B>],
    states: &mut [State],
    stepping: &[bool],
    loop_state: &mut Lockstep<B::Element>,
    progress: &(dyn Fn(usize, u64) + Sync),
) -> Result<()>
where
    B::Element: numpy::Element,
{
    let count = members.len();
    let block = loop_state.inputs.len() / count;
    let rows = members[0].trainer.env().num_envs();
    let greedy = match loop_state.greedy.take() {
        Some(greedy) => greedy,
        None => {
            fill_inputs(members, stepping, &mut loop_state.inputs, block);
            match population.act(&loop_state.inputs, rows) {
                Ok(greedy) => greedy,
                Err(error) => {
                    fail_all(states, stepping, &error);
                    return Ok(());
                }
            }
        }
    };
    // The host's work for every member (env steps, sampling, encoding) runs on the rayon
    // pool: each trainer draws only from its own streams, so the thread count changes
    // nothing.
    let stepped: Vec<Option<Result<u64>>> = trainers(members)
        .into_par_iter()
        .enumerate()
        .map(|(index, trainer)| {
            stepping[index].then(|| {
                let steps = trainer.finish_step(&greedy[index * rows..(index + 1) * rows])?;
                progress(index, rows as u64);
                Ok(steps)
            })
        })
        .collect();
    let mut owed = vec![0u64; count];
    for (index, outcome) in stepped.into_iter().enumerate() {
        match outcome {
            Some(Ok(steps)) => owed[index] = steps,
            Some(Err(error)) => fail(&mut states[index], &error),
            None => {}
        }
    }
    let rounds = owed.iter().copied().max().unwrap_or(0) as usize;
    let ranked =
        (0..count).any(|index| stepping[index] && members[index].trainer.scores_at_sampling());
    if rounds > 0 && ranked {
        ranked_rounds(population, members, states, stepping, &owed, loop_state)?;
    } else if rounds > 0 {
        // Every owed batch sampled (and observed: CHER-RND's predictor) in the order one
        // trainer alone would, the updates run after: HER's and CHER-RND's batches do not
        // depend on the Q-network.
        let mut chosen = vec![false; count * rounds];
        loop_state.staged.set_rounds(rounds);
        let sampling = live(stepping, states);
        let sampled: Vec<Option<Result<()>>> = trainers(members)
            .into_par_iter()
            .zip(loop_state.staged.slots())
            .enumerate()
            .map(|(index, (trainer, mut slots))| {
                sampling[index].then(|| {
                    (0..owed[index] as usize).try_for_each(|round| {
                        slots.put(round, trainer.sample_update()?)?;
                        trainer.observe_update()
                    })
                })
            })
            .collect();
        for (index, outcome) in sampled.into_iter().enumerate() {
            match outcome {
                None => {}
                Some(Ok(())) => chosen[index * rounds..][..owed[index] as usize].fill(true),
                Some(Err(error)) => fail(&mut states[index], &error),
            }
        }
        // The updates, then the greedy actions of the updated networks on the next rows.
        update_staged(
            population, members, states, stepping, loop_state, &chosen, true,
        );
    }
    let copy: Vec<bool> = members
        .iter_mut()
        .enumerate()
        .map(|(index, member)| {
            stepping[index] && states[index].failed.is_none() && member.trainer.target_copy_due()
        })
        .collect();
    if copy.contains(&true)
        && let Err(error) = population.sync_target_members(Some(&copy))
    {
        fail_all(states, &copy, &error);
    }
    Ok(())
}

/// The owed gradient steps of a lockstep step where some member's batches are ranked by
/// the TD errors of its networks as they are (EHER at sampling time), one round at a time:
/// every member's round-`k` transitions, picks and candidate pairs drawn on the host
/// ([`Trainer::prepare_update`]), the pairs of all members scored in one population call
/// by the networks after round `k - 1` ([`JaxPopulation::score_pairs`]), the goals picked
/// and the batches filled on the host ([`Trainer::finish_prepared_update`]; members that
/// need no scores sample as they are), then round `k`'s update of all members in one
/// call, the last one returning the next step's greedy actions. Two round trips per
/// round (`2 K` for `K` owed steps, against HER's one per lockstep step): a fused
/// update-and-score program would make it `K + 1`.
fn ranked_rounds<B: BatchEnv>(
    population: &mut JaxPopulation,
    members: &mut [Member<'_, B>],
    states: &mut [State],
    stepping: &[bool],
    owed: &[u64],
    loop_state: &mut Lockstep<B::Element>,
) -> Result<()>
where
    B::Element: numpy::Element,
{
    let count = members.len();
    let rounds = owed.iter().copied().max().unwrap_or(0) as usize;
    let gammas: Vec<f32> = members
        .iter()
        .map(|member| member.trainer.config().dqn.gamma)
        .collect();
    loop_state.staged.set_rounds(1);
    for round in 0..rounds {
        // The members that step, have not failed and owe round `round`.
        let owing = |states: &[State]| -> Vec<bool> {
            let live = live(stepping, states);
            live.iter()
                .zip(owed)
                .map(|(&live, &owed)| live && (round as u64) < owed)
                .collect()
        };
        // The round's transitions, picks and pairs, each member on its own streams.
        let sampling = owing(states);
        let prepared: Vec<Option<Result<bool>>> = trainers(members)
            .into_par_iter()
            .enumerate()
            .map(|(index, trainer)| {
                sampling[index].then(|| trainer.prepare_update().map(|pairs| pairs.is_some()))
            })
            .collect();
        let mut scored = vec![false; count];
        for (index, outcome) in prepared.into_iter().enumerate() {
            match outcome {
                Some(Ok(pairs)) => scored[index] = pairs,
                Some(Err(error)) => fail(&mut states[index], &error),
                None => {}
            }
        }
        let scores = {
            let pairs: Vec<_> = members
                .iter()
                .zip(&scored)
                .map(|(member, &scored)| scored.then(|| member.trainer.prepared_pairs()).flatten())
                .collect();
            population.score_pairs(&gammas, &pairs)
        };
        let scores = match scores {
            Ok(scores) => scores,
            Err(error) => {
                fail_all(states, &scored, &error);
                vec![Vec::new(); count]
            }
        };
        // The goals picked, the batches filled and staged.
        let sampling = owing(states);
        let filled: Vec<Option<Result<()>>> = trainers(members)
            .into_par_iter()
            .zip(loop_state.staged.slots())
            .enumerate()
            .map(|(index, (trainer, mut slots))| {
                sampling[index].then(|| {
                    let batch = if scored[index] {
                        trainer.finish_prepared_update(&scores[index])?
                    } else {
                        trainer.sample_update()?
                    };
                    slots.put(0, batch)?;
                    trainer.observe_update()
                })
            })
            .collect();
        let mut chosen = vec![false; count];
        for (index, outcome) in filled.into_iter().enumerate() {
            match outcome {
                None => {}
                Some(Ok(())) => chosen[index] = true,
                Some(Err(error)) => fail(&mut states[index], &error),
            }
        }
        // The round's updates; after the last, the next step's greedy actions.
        let last = round + 1 == rounds;
        update_staged(
            population, members, states, stepping, loop_state, &chosen, last,
        );
    }
    Ok(())
}

/// Runs the rounds staged in `loop_state.staged` for the `chosen` slots (member-major,
/// `members x rounds`) in one population call and counts each member's updates; with
/// `act`, the call also returns the greedy actions of the updated networks on every live
/// member's next rows, kept for the next step. A failed call fails the members it held.
fn update_staged<B: BatchEnv>(
    population: &mut JaxPopulation,
    members: &mut [Member<'_, B>],
    states: &mut [State],
    stepping: &[bool],
    loop_state: &mut Lockstep<B::Element>,
    chosen: &[bool],
    act: bool,
) where
    B::Element: numpy::Element,
{
    let count = members.len();
    let rounds = chosen.len() / count.max(1);
    let rows = members[0].trainer.env().num_envs();
    if act {
        let next = live(stepping, states);
        let block = loop_state.inputs.len() / count;
        fill_inputs(members, &next, &mut loop_state.inputs, block);
    }
    let configs: Vec<&DqnConfig> = members
        .iter()
        .map(|member| &member.trainer.config().dqn)
        .collect();
    let act = act.then_some((loop_state.inputs.as_slice(), rows));
    match population.update_many(&configs, &loop_state.staged, chosen, act) {
        Ok((td, greedy)) => {
            loop_state.greedy = greedy;
            for (index, member) in members.iter_mut().enumerate() {
                for round in 0..rounds {
                    let slot = index * rounds + round;
                    if chosen[slot] {
                        states[index].stale = true;
                        member.trainer.count_update(td[slot]);
                    }
                }
            }
        }
        Err(error) => {
            let held: Vec<bool> = chosen
                .chunks(rounds.max(1))
                .map(|rounds| rounds.contains(&true))
                .collect();
            fail_all(states, &held, &error);
        }
    }
}

/// The members that step this lockstep step and have not failed.
fn live(stepping: &[bool], states: &[State]) -> Vec<bool> {
    stepping
        .iter()
        .zip(states)
        .map(|(&stepping, state)| stepping && state.failed.is_none())
        .collect()
}

/// Writes the encoded rows of the chosen members into their blocks of `inputs`.
fn fill_inputs<B: BatchEnv>(
    members: &mut [Member<'_, B>],
    chosen: &[bool],
    inputs: &mut [f32],
    block: usize,
) {
    trainers(members)
        .into_par_iter()
        .zip(inputs.par_chunks_mut(block))
        .enumerate()
        .filter(|(index, _)| chosen[*index])
        .for_each(|(_, (trainer, slot))| slot.copy_from_slice(trainer.act_inputs()));
}

/// The members' trainers, to share out over the rayon pool (a member's checkpoint
/// callbacks stay on the driver's thread).
fn trainers<'m, B: BatchEnv>(members: &'m mut [Member<'_, B>]) -> Vec<&'m mut Trainer<B>> {
    members
        .iter_mut()
        .map(|member| &mut member.trainer)
        .collect()
}

/// Brings the chosen members' agents up to date from the population (those behind it).
fn sync<B: BatchEnv>(
    population: &JaxPopulation,
    members: &mut [Member<'_, B>],
    states: &mut [State],
    chosen: &[bool],
) -> Result<()> {
    let behind: Vec<bool> = chosen
        .iter()
        .zip(states.iter())
        .map(|(&chosen, state)| chosen && state.stale)
        .collect();
    if !behind.contains(&true) {
        return Ok(());
    }
    let read = population.states(&behind)?;
    let indices = (0..members.len()).filter(|&index| behind[index]);
    for (index, state) in indices.zip(read) {
        members[index].trainer.agent_mut().load_learner_state(
            &state.online,
            &state.target,
            &state.first_moment,
            &state.second_moment,
            state.steps,
        )?;
        states[index].stale = false;
    }
    Ok(())
}

/// Saves a member's trainer through its checkpoints (its agent brought up to date).
fn save<B: BatchEnv>(member: &Member<'_, B>) -> Result<()> {
    let Some(save) = member.checkpoints.save else {
        return Ok(());
    };
    let mut out = Encoder::new();
    if let Some(snapshots) = &member.self_play {
        snapshots.save_state(&mut out);
    }
    member.trainer.save_state(&mut out)?;
    save(member.trainer.env_steps(), &out.into_bytes())
}

/// Ends a member with `error` (its run keeps the evaluations so far and the network of
/// its last good update, which the population did not change).
fn fail(state: &mut State, error: &Error) {
    state.failed = Some(error.to_string());
    state.active = false;
}

/// [`fail`] for the chosen members (a population call failed for all of them).
fn fail_all(states: &mut [State], chosen: &[bool], error: &Error) {
    for (state, _) in states.iter_mut().zip(chosen).filter(|(_, chosen)| **chosen) {
        fail(state, error);
    }
}
