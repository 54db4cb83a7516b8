//! Double DQN learners of one shape stepped together on JAX (`kernels/igoal_kernels/
//! population.py`): the first piece of the population learner (`learner = "jax"`).
//!
//! [`JaxPopulation`] takes the networks and Adam state of P [`QAgent`]s that share one
//! shape, keeps them stacked on JAX's default device (the GPU where there is one), and
//! runs one gradient step for all members per call on each member's own
//! [`LearnerBatch`]: one Python call and one compiled program per lockstep step, whatever
//! P. The arithmetic is the faer learner's ([`QAgent::update`]); the two agree up to float
//! rounding, which the tests below hold to 1e-5.
//!
//! [`update`](JaxPopulation::update) takes the encoded `[s; s']` rows;
//! [`update_many`](JaxPopulation::update_many) takes [`StagedBatches`], compact rows that the
//! population encodes on the device where the env's codec has an [`InputLayout`]. The
//! population driver ([`super::driver`]) steps the seeds of a run through it.

use std::path::Path;

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;

use super::StagedBatches;
use crate::algo::dqn::{DqnConfig, LossKind, QAgent, TargetUpdate};
use crate::env::{InputColumn, InputLayout, RowElement};
use crate::error::{Error, Result};
use crate::nn::{Head, ValueStream};
use crate::physics::kernel::describe_python_error;
use crate::physics::python::import_module;
use crate::replay::LearnerBatch;

/// The Python module that holds the population (in the kernels' package).
pub const MODULE: &str = "igoal_kernels.population";

/// One member's learner state as the population holds it.
#[derive(Clone, Debug, PartialEq)]
pub struct MemberState {
    pub online: Vec<f32>,
    pub target: Vec<f32>,
    pub first_moment: Vec<f32>,
    pub second_moment: Vec<f32>,
    pub steps: u64,
}

/// P Double DQN learners of one shape on JAX (see the module doc).
pub struct JaxPopulation {
    population: Py<PyAny>,
    /// Built with an input layout: [`update_many`](Self::update_many) takes compact rows.
    compact: bool,
    members: usize,
    input_len: usize,
    count: usize,
}

fn python_error(py: Python<'_>, what: &str, error: PyErr) -> Error {
    Error::Message(format!(
        "the JAX population learner: {what}: {}",
        describe_python_error(py, &error)
    ))
}

impl JaxPopulation {
    /// A population holding `agents`' online and target networks and Adam moments, built
    /// from `config` (whose head, value stream and loss they must share), with JAX taken
    /// from the kernels' `venv`; with `layout` (the env codec's, for `config.encoding`) its
    /// [`update_many`](Self::update_many) takes compact rows. Agents of different shapes,
    /// or an Adam already past its first step with moments the population cannot take, are
    /// named errors.
    pub fn from_agents(
        agents: &[&QAgent],
        config: &DqnConfig,
        layout: Option<&InputLayout>,
        venv: &Path,
    ) -> Result<Self> {
        let Some(first) = agents.first() else {
            return Err(Error::parameter(
                "population",
                "a population needs at least one member",
            ));
        };
        let sizes = first.online.layer_sizes().to_vec();
        let count = first.online.parameters().len();
        for (member, agent) in agents.iter().enumerate() {
            if agent.online.layer_sizes() != sizes.as_slice()
                || agent.online.head() != first.online.head()
                || agent.online.value_stream() != first.online.value_stream()
            {
                return Err(Error::parameter(
                    "population",
                    format!(
                        "member {member}'s network {:?} ({} head) differs from member 0's {sizes:?} \
                         ({} head): a population shares one shape (group members by shape)",
                        agent.online.layer_sizes(),
                        agent.online.head(),
                        first.online.head()
                    ),
                ));
            }
        }
        let head = match first.online.head() {
            Head::Plain => "plain",
            Head::Dueling => "dueling",
        };
        let value_stream = match first.online.value_stream() {
            ValueStream::Shared => "shared",
            ValueStream::Separate => "separate",
        };
        let loss = match config.loss {
            LossKind::Huber => "huber",
            LossKind::Mse => "mse",
        };
        let adam = *first.adam().config();
        Python::attach(|py| {
            let module = import_module(py, venv, &[], MODULE).map_err(|error| {
                Error::Message(format!(
                    "learner = \"jax\" needs JAX and the kernels' package in the venv {} \
                     (bash kernels/setup_venv.sh makes it; IGOAL_VENV points elsewhere): {error}",
                    venv.display()
                ))
            })?;
            let shape = module
                .getattr("Shape")
                .and_then(|shape| shape.call1((sizes.clone(), head, value_stream, loss)))
                .map_err(|error| python_error(py, "its network shape", error))?;
            let members = agents.len();
            let stack = |pick: &dyn Fn(&QAgent) -> &[f32]| -> PyResult<Bound<'_, PyAny>> {
                let mut flat = Vec::with_capacity(members * count);
                for agent in agents {
                    flat.extend_from_slice(pick(agent));
                }
                Ok(PyArray1::from_vec(py, flat)
                    .reshape([members, count])?
                    .into_any())
            };
            let parameters = stack(&|agent| agent.online.parameters())
                .map_err(|error| python_error(py, "stacking parameters", error))?;
            let compact = layout.is_some();
            let layout = layout
                .map(|layout| {
                    let (offsets, one_hot): (Vec<usize>, Vec<bool>) = layout
                        .columns
                        .iter()
                        .map(|column| match *column {
                            InputColumn::OneHot { offset, .. } => (offset, true),
                            InputColumn::Raw { offset } => (offset, false),
                        })
                        .unzip();
                    let arguments = (offsets, one_hot, layout.state_len, layout.width);
                    module.getattr("Layout")?.call1(arguments)
                })
                .transpose()
                .map_err(|error| python_error(py, "the input layout", error))?;
            let population = module
                .getattr("Population")
                .and_then(|class| {
                    let adam = (adam.beta1, adam.beta2, adam.epsilon);
                    class.call1((shape, parameters, adam, layout))
                })
                .map_err(|error| python_error(py, "building the population", error))?;
            // The target networks and the Adam state, which need not be the online
            // network's (a resumed or already trained agent).
            let target = stack(&|agent| agent.target.parameters())
                .map_err(|error| python_error(py, "stacking target parameters", error))?;
            let first_moment = stack(&|agent| agent.adam().moments().0)
                .map_err(|error| python_error(py, "stacking Adam moments", error))?;
            let second_moment = stack(&|agent| agent.adam().moments().1)
                .map_err(|error| python_error(py, "stacking Adam moments", error))?;
            let steps: Vec<i64> = agents
                .iter()
                .map(|agent| agent.adam().moments().2 as i64)
                .collect();
            population
                .call_method1(
                    "load",
                    (
                        target,
                        first_moment,
                        second_moment,
                        PyArray1::from_vec(py, steps),
                    ),
                )
                .map_err(|error| python_error(py, "loading the learner state", error))?;
            Ok(JaxPopulation {
                population: population.unbind(),
                compact,
                members,
                input_len: first.online.input_size(),
                count,
            })
        })
    }

    /// The number of members.
    pub fn members(&self) -> usize {
        self.members
    }

    /// One gradient step of every member on its batch (`batches[m]` for member `m`, all of
    /// one length), with each member's learning rate, discount and gradient bound from
    /// `configs[m]`. Returns each member's mean absolute TD error, as
    /// [`QAgent::update`] does.
    pub fn update<E: RowElement>(
        &mut self,
        configs: &[&DqnConfig],
        batches: &[&LearnerBatch<E>],
    ) -> Result<Vec<f32>> {
        self.update_members(configs, batches, None)
    }

    /// [`update`](Self::update) of the members where `chosen` is true (all with `None`):
    /// the others keep their parameters, moments and step counts, whatever their batch
    /// holds, and their TD errors are meaningless.
    pub fn update_members<E: RowElement>(
        &mut self,
        configs: &[&DqnConfig],
        batches: &[&LearnerBatch<E>],
        chosen: Option<&[bool]>,
    ) -> Result<Vec<f32>> {
        self.check_mask(chosen)?;
        if batches.len() != self.members || configs.len() != self.members {
            return Err(Error::parameter(
                "population",
                format!(
                    "{} batches and {} configs for {} members: one each",
                    batches.len(),
                    configs.len(),
                    self.members
                ),
            ));
        }
        let rows = batches[0].len();
        if let Some(member) = batches.iter().position(|batch| batch.len() != rows) {
            return Err(Error::parameter(
                "population",
                format!(
                    "member {member}'s batch has {} rows, member 0's {rows}: a population \
                     update takes batches of one size",
                    batches[member].len()
                ),
            ));
        }
        let width = self.input_len;
        let members = self.members;
        let mut inputs = Vec::with_capacity(members * 2 * rows * width);
        let mut actions = Vec::with_capacity(members * rows);
        let mut rewards = Vec::with_capacity(members * rows);
        let mut terminated = Vec::with_capacity(members * rows);
        for batch in batches {
            inputs.extend_from_slice(batch.obs_then_next_obs_goal());
            actions.extend(batch.actions().iter().map(|&action| action as i32));
            rewards.extend_from_slice(batch.rewards());
            terminated.extend_from_slice(batch.terminated());
        }
        let per_member = |pick: &dyn Fn(&DqnConfig) -> f32| -> Vec<f32> {
            configs.iter().map(|config| pick(config)).collect()
        };
        let learning_rate = per_member(&|config| config.learning_rate);
        let gamma = per_member(&|config| config.gamma);
        let max_norm = per_member(&|config| config.max_grad_norm.unwrap_or(f32::INFINITY));
        Python::attach(|py| {
            let arrays = || -> PyResult<_> {
                Ok((
                    PyArray1::from_vec(py, inputs).reshape([members, 2 * rows, width])?,
                    PyArray1::from_vec(py, actions).reshape([members, rows])?,
                    PyArray1::from_vec(py, rewards).reshape([members, rows])?,
                    PyArray1::from_vec(py, terminated).reshape([members, rows])?,
                    PyArray1::from_vec(py, learning_rate),
                    PyArray1::from_vec(py, gamma),
                    PyArray1::from_vec(py, max_norm),
                    chosen.map(|chosen| PyArray1::from_vec(py, chosen.to_vec())),
                ))
            };
            let arguments = arrays().map_err(|error| python_error(py, "the batches", error))?;
            let td = self
                .population
                .bind(py)
                .call_method1("update", arguments)
                .map_err(|error| python_error(py, "the update", error))?;
            let td = td
                .cast_into::<numpy::PyArray1<f32>>()
                .map_err(|error| python_error(py, "its TD errors", error.into()))?;
            let values = td.readonly().as_slice().map(<[f32]>::to_vec);
            values.map_err(|error| python_error(py, "its TD errors", error.into()))
        })
    }

    /// `rounds` gradient steps in one call (one compiled `lax.scan`): member `m`'s round
    /// `k`, where `chosen[m * rounds + k]` is true, steps it on the batch staged for it,
    /// then Polyak-averages its target where its config says `target_update = "polyak"`.
    /// `staged` holds compact rows exactly when the population was built with a layout.
    /// With `act` (`members x rows` input rows, as for [`act`](Self::act)) also returns the
    /// greedy actions of the updated networks, by the program `act` runs. Returns the TD
    /// errors, `members x rounds` (meaningless where not chosen), and the actions.
    pub fn update_many<E: RowElement + numpy::Element>(
        &mut self,
        configs: &[&DqnConfig],
        staged: &StagedBatches<E>,
        chosen: &[bool],
        act: Option<(&[f32], usize)>,
    ) -> Result<(Vec<f32>, Option<Vec<u32>>)> {
        let members = self.members;
        let rounds = staged.rounds();
        if configs.len() != members || staged.members() != members {
            return Err(Error::parameter(
                "population",
                format!(
                    "{} configs and batches staged for {} members, for {members} members",
                    configs.len(),
                    staged.members()
                ),
            ));
        }
        if chosen.len() != rounds * members || staged.compact() != self.compact {
            return Err(Error::parameter(
                "population",
                format!(
                    "{} choices for {rounds} rounds of {members} members, {} rows for a \
                     population of {} rows",
                    chosen.len(),
                    if staged.compact() {
                        "compact"
                    } else {
                        "encoded"
                    },
                    if self.compact { "compact" } else { "encoded" },
                ),
            ));
        }
        if let Some((inputs, rows)) = act
            && inputs.len() != members * rows * self.input_len
        {
            return Err(Error::parameter(
                "population",
                format!("{} input values to act on for {rows} rows", inputs.len()),
            ));
        }
        let per_member = |pick: &dyn Fn(&DqnConfig) -> f32| -> Vec<f32> {
            configs.iter().map(|config| pick(config)).collect()
        };
        let learning_rate = per_member(&|config| config.learning_rate);
        let gamma = per_member(&|config| config.gamma);
        let max_norm = per_member(&|config| config.max_grad_norm.unwrap_or(f32::INFINITY));
        let tau = per_member(&|config| config.tau);
        let polyak: Vec<bool> = configs
            .iter()
            .map(|config| config.target_update == TargetUpdate::Polyak)
            .collect();
        let (batch, width) = (staged.batch(), self.input_len);
        Python::attach(|py| {
            let call = || -> PyResult<(Vec<f32>, Option<Vec<u32>>)> {
                let act_inputs = match act {
                    Some((inputs, rows)) => {
                        Some(PyArray1::from_slice(py, inputs).reshape([members, rows, width])?)
                    }
                    None => None,
                };
                let rows = if staged.compact() {
                    let ([states, next_states, goals], state_len, goal_len) = staged.compact_rows();
                    let shaped = |rows: &[E], len: usize| {
                        PyArray1::from_slice(py, rows).reshape([members, rounds, batch, len])
                    };
                    let rows = (
                        shaped(states, state_len)?,
                        shaped(next_states, state_len)?,
                        shaped(goals, goal_len)?,
                    );
                    rows.into_pyobject(py)?.into_any()
                } else {
                    PyArray1::from_slice(py, staged.inputs())
                        .reshape([members, rounds, 2 * batch, width])?
                        .into_any()
                };
                let arguments = (
                    rows,
                    PyArray1::from_slice(py, staged.actions()).reshape([members, rounds, batch])?,
                    PyArray1::from_slice(py, staged.rewards()).reshape([members, rounds, batch])?,
                    PyArray1::from_slice(py, staged.terminated())
                        .reshape([members, rounds, batch])?,
                    PyArray1::from_slice(py, chosen).reshape([members, rounds])?,
                    PyArray1::from_vec(py, learning_rate.clone()),
                    PyArray1::from_vec(py, gamma.clone()),
                    PyArray1::from_vec(py, max_norm.clone()),
                    PyArray1::from_vec(py, tau.clone()),
                    PyArray1::from_vec(py, polyak.clone()),
                    act_inputs,
                );
                let result = self
                    .population
                    .bind(py)
                    .call_method1("update_many", arguments)?;
                let td = result.get_item(0)?.cast_into::<numpy::PyArray2<f32>>()?;
                let td = td.readonly().as_slice()?.to_vec();
                let greedy = result.get_item(1)?;
                let greedy = if greedy.is_none() {
                    None
                } else {
                    let greedy = greedy.cast_into::<numpy::PyArray2<i32>>()?;
                    let greedy = greedy.readonly();
                    Some(greedy.as_slice()?.iter().map(|&a| a as u32).collect())
                };
                Ok((td, greedy))
            };
            call().map_err(|error| python_error(py, "the updates", error))
        })
    }

    /// Copies every member's online network to its target (a hard target update).
    pub fn sync_target(&mut self) -> Result<()> {
        self.sync_target_members(None)
    }

    /// [`sync_target`](Self::sync_target) of the members where `chosen` is true (all
    /// with `None`).
    pub fn sync_target_members(&mut self, chosen: Option<&[bool]>) -> Result<()> {
        self.check_mask(chosen)?;
        Python::attach(|py| {
            let chosen = chosen.map(|chosen| PyArray1::from_vec(py, chosen.to_vec()));
            self.population
                .bind(py)
                .call_method1("sync_target", (chosen,))
                .map(|_| ())
                .map_err(|error| python_error(py, "the target update", error))
        })
    }

    /// Polyak-averages the target of each member where `chosen` is true (all with `None`)
    /// towards its online network: `target = tau online + (1 - tau) target`, `taus[m]`
    /// member `m`'s.
    pub fn polyak(&mut self, taus: &[f32], chosen: Option<&[bool]>) -> Result<()> {
        self.check_mask(chosen)?;
        if taus.len() != self.members {
            return Err(Error::parameter(
                "population",
                format!("{} taus for {} members: one each", taus.len(), self.members),
            ));
        }
        Python::attach(|py| {
            let taus = PyArray1::from_vec(py, taus.to_vec());
            let chosen = chosen.map(|chosen| PyArray1::from_vec(py, chosen.to_vec()));
            self.population
                .bind(py)
                .call_method1("polyak", (taus, chosen))
                .map(|_| ())
                .map_err(|error| python_error(py, "the Polyak target update", error))
        })
    }

    /// The greedy actions of every member's online network on its `rows` input rows:
    /// `inputs` holds member 0's rows, then member 1's, ... (each of the shape's input
    /// width); the actions come back in the same order.
    pub fn act(&self, inputs: &[f32], rows: usize) -> Result<Vec<u32>> {
        let (members, width) = (self.members, self.input_len);
        if inputs.len() != members * rows * width {
            return Err(Error::parameter(
                "population",
                format!(
                    "{} input values to act on: expected {members} members x {rows} rows x \
                     {width} inputs",
                    inputs.len()
                ),
            ));
        }
        Python::attach(|py| {
            let act = || -> PyResult<Vec<u32>> {
                let inputs = PyArray1::from_slice(py, inputs).reshape([members, rows, width])?;
                let actions = self.population.bind(py).call_method1("act", (inputs,))?;
                let actions = actions.cast_into::<numpy::PyArray2<i32>>()?;
                let actions = actions.readonly();
                Ok(actions.as_slice()?.iter().map(|&a| a as u32).collect())
            };
            act().map_err(|error| python_error(py, "acting", error))
        })
    }

    fn check_mask(&self, chosen: Option<&[bool]>) -> Result<()> {
        match chosen {
            Some(chosen) if chosen.len() != self.members => Err(Error::parameter(
                "population",
                format!(
                    "{} member choices for {} members: one each",
                    chosen.len(),
                    self.members
                ),
            )),
            _ => Ok(()),
        }
    }

    /// Member `member`'s state: online and target parameters, Adam's moments and steps.
    pub fn state(&self, member: usize) -> Result<MemberState> {
        if member >= self.members {
            return Err(Error::parameter(
                "population",
                format!("member {member} of {} members", self.members),
            ));
        }
        let mut chosen = vec![false; self.members];
        chosen[member] = true;
        let mut states = self.states(&chosen)?;
        Ok(states.swap_remove(0))
    }

    /// The states of the members where `chosen` is true, in member order, read from the
    /// device in one transfer.
    pub fn states(&self, chosen: &[bool]) -> Result<Vec<MemberState>> {
        self.check_mask(Some(chosen))?;
        let count = self.count;
        Python::attach(|py| {
            let read = || -> PyResult<Vec<MemberState>> {
                let state = self.population.bind(py).call_method0("parameters")?;
                let arrays: Vec<_> = (0..4)
                    .map(|index| -> PyResult<_> {
                        Ok(state.get_item(index)?.cast_into::<numpy::PyArray2<f32>>()?)
                    })
                    .collect::<PyResult<_>>()?;
                let readonly: Vec<_> = arrays.iter().map(|array| array.readonly()).collect();
                let all: Vec<&[f32]> = readonly
                    .iter()
                    .map(|array| array.as_slice())
                    .collect::<std::result::Result<_, _>>()?;
                let steps = state.get_item(4)?.cast_into::<numpy::PyArray1<i64>>()?;
                let steps = steps.readonly();
                let steps = steps.as_slice()?;
                let row = |index: usize, member: usize| {
                    all[index][member * count..(member + 1) * count].to_vec()
                };
                Ok((0..self.members)
                    .filter(|&member| chosen[member])
                    .map(|member| MemberState {
                        online: row(0, member),
                        target: row(1, member),
                        first_moment: row(2, member),
                        second_moment: row(3, member),
                        steps: steps[member] as u64,
                    })
                    .collect())
            };
            read().map_err(|error| python_error(py, "reading the members' state", error))
        })
    }

    /// The shape's parameter count per member.
    pub fn parameter_count(&self) -> usize {
        self.count
    }

    /// EHER's scores for the members' candidate pairs in one call: the TD error of each
    /// pair of `pairs[m]` under member `m`'s **online** network with discount `gammas[m]`,
    /// exactly what [`QAgent::td_errors`] computes on the host (no target network, the
    /// max over `s'`, absolute; equal to 1e-5, `tests_eher.rs`). Returns one score vector
    /// per member, empty where `pairs[m]` is `None` or holds no pairs. The members' pairs
    /// are padded with zero rows to one length per call, a power of two (so the program
    /// compiles once per size class, not per count), and the padding's scores dropped.
    pub fn score_pairs<E: RowElement>(
        &self,
        gammas: &[f32],
        pairs: &[Option<&crate::replay::PairBatch<E>>],
    ) -> Result<Vec<Vec<f32>>> {
        let members = self.members;
        if pairs.len() != members || gammas.len() != members {
            return Err(Error::parameter(
                "population",
                format!(
                    "{} pair batches and {} discounts for {members} members: one each",
                    pairs.len(),
                    gammas.len()
                ),
            ));
        }
        let width = self.input_len;
        let mut observation = None;
        for (member, batch) in pairs.iter().enumerate() {
            let Some(batch) = batch.filter(|batch| !batch.is_empty()) else {
                continue;
            };
            if batch.input_len() != width
                || observation.is_some_and(|len| len != batch.observation_len())
            {
                return Err(Error::parameter(
                    "population",
                    format!(
                        "member {member}'s candidate pairs are {} floats wide (observation \
                         {}), the networks read {width}: encode them with the learner's \
                         encoding",
                        batch.input_len(),
                        batch.observation_len()
                    ),
                ));
            }
            observation = Some(batch.observation_len());
        }
        let Some(observation) = observation else {
            return Ok(vec![Vec::new(); members]);
        };
        let size = |count: usize| count.max(1).next_power_of_two();
        let live = || pairs.iter().flatten();
        let rows = size(live().map(|batch| batch.len()).max().unwrap_or(0));
        let nexts = size(
            live()
                .map(|batch| batch.transitions_with_pairs())
                .max()
                .unwrap_or(0),
        );
        let mut inputs = vec![0f32; members * rows * width];
        let mut next_inputs = vec![0f32; members * nexts * width];
        let mut transition = vec![0i32; members * rows];
        let mut actions = vec![0i32; members * rows];
        let mut rewards = vec![0f32; members * rows];
        let mut terminated = vec![false; members * rows];
        for (member, batch) in pairs.iter().enumerate() {
            let Some(batch) = batch else { continue };
            let (count, next) = (batch.len(), batch.transitions_with_pairs());
            let at = member * rows;
            inputs[at * width..(at + count) * width].copy_from_slice(batch.inputs());
            let next_at = member * nexts * width;
            next_inputs[next_at..next_at + next * width].copy_from_slice(batch.next_inputs());
            rewards[at..at + count].copy_from_slice(batch.rewards());
            terminated[at..at + count].copy_from_slice(batch.terminated());
            // Each pair's row of the next inputs (the transitions with pairs, in order) and
            // its transition's action.
            let mut row = 0;
            for index in 0..batch.transitions() {
                let range = batch.pairs(index);
                if range.is_empty() {
                    continue;
                }
                let action = batch.actions()[index] as i32;
                for pair in range {
                    transition[at + pair] = row;
                    actions[at + pair] = action;
                }
                row += 1;
            }
        }
        Python::attach(|py| {
            let call = || -> PyResult<Vec<f32>> {
                let arguments = (
                    PyArray1::from_vec(py, inputs).reshape([members, rows, width])?,
                    PyArray1::from_vec(py, next_inputs).reshape([members, nexts, width])?,
                    PyArray1::from_vec(py, transition).reshape([members, rows])?,
                    PyArray1::from_vec(py, actions).reshape([members, rows])?,
                    PyArray1::from_vec(py, rewards).reshape([members, rows])?,
                    PyArray1::from_vec(py, terminated).reshape([members, rows])?,
                    PyArray1::from_slice(py, gammas),
                    observation,
                );
                let scores = self
                    .population
                    .bind(py)
                    .call_method1("score_pairs", arguments)?;
                let scores = scores.cast_into::<numpy::PyArray2<f32>>()?;
                let scores = scores.readonly();
                Ok(scores.as_slice()?.to_vec())
            };
            let scores =
                call().map_err(|error| python_error(py, "scoring candidate pairs", error))?;
            Ok(pairs
                .iter()
                .enumerate()
                .map(|(member, batch)| match batch {
                    Some(batch) => scores[member * rows..member * rows + batch.len()].to_vec(),
                    None => Vec::new(),
                })
                .collect())
        })
    }
}
