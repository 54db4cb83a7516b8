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
//! Batches cross as dense `f32` rows (the encoded `[s; s']` inputs); shipping the compact
//! rows and encoding them on the device is left for later. The population driver
//! ([`super::driver`]) steps the seeds of a run through it.

use std::path::Path;

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;

use crate::algo::dqn::{DqnConfig, LossKind, QAgent, TargetUpdate};
use crate::env::RowElement;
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

/// The batches of several rounds of gradient steps for all members, staged on the host
/// for one [`JaxPopulation::update_many`] call: round `k`, member `m`'s batch in slot
/// `(k, m)` (a slot not filled holds whatever it held; its member does not step).
pub struct StagedBatches {
    rounds: usize,
    members: usize,
    batch: usize,
    width: usize,
    inputs: Vec<f32>,
    actions: Vec<i32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
}

impl StagedBatches {
    /// Room for batches of `batch` transitions of `width` inputs for `members` members.
    pub fn new(members: usize, batch: usize, width: usize) -> Self {
        StagedBatches {
            rounds: 0,
            members,
            batch,
            width,
            inputs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            terminated: Vec::new(),
        }
    }

    /// Makes `rounds` rounds of slots (growing the buffers when needed).
    pub fn set_rounds(&mut self, rounds: usize) {
        self.rounds = rounds;
        let slots = rounds * self.members;
        let rows = slots * self.batch;
        self.inputs.resize(2 * rows * self.width, 0.0);
        self.actions.resize(rows, 0);
        self.rewards.resize(rows, 0.0);
        self.terminated.resize(rows, false);
    }

    /// Copies `batch` into slot `(round, member)`.
    pub fn put<E: RowElement>(
        &mut self,
        round: usize,
        member: usize,
        batch: &LearnerBatch<E>,
    ) -> Result<()> {
        if round >= self.rounds || member >= self.members || batch.len() != self.batch {
            return Err(Error::parameter(
                "population",
                format!(
                    "a batch of {} rows for round {round} of {}, member {member} of {}: slots \
                     hold {} rows",
                    batch.len(),
                    self.rounds,
                    self.members,
                    self.batch
                ),
            ));
        }
        let slot = round * self.members + member;
        let (rows, inputs) = (self.batch, 2 * self.batch * self.width);
        let source = batch.obs_then_next_obs_goal();
        if source.len() != inputs {
            return Err(Error::parameter(
                "population",
                format!("a batch of {} inputs for slots of {inputs}", source.len()),
            ));
        }
        self.inputs[slot * inputs..(slot + 1) * inputs].copy_from_slice(source);
        for (to, &from) in self.actions[slot * rows..(slot + 1) * rows]
            .iter_mut()
            .zip(batch.actions())
        {
            *to = from as i32;
        }
        self.rewards[slot * rows..(slot + 1) * rows].copy_from_slice(batch.rewards());
        self.terminated[slot * rows..(slot + 1) * rows].copy_from_slice(batch.terminated());
        Ok(())
    }

    /// Copies rounds `0..rounds` of `from`'s only member (a stage of one member) into
    /// member `member`'s slots.
    pub fn put_member(&mut self, member: usize, from: &StagedBatches, rounds: usize) -> Result<()> {
        if from.members != 1
            || from.batch != self.batch
            || from.width != self.width
            || rounds > from.rounds
            || rounds > self.rounds
            || member >= self.members
        {
            return Err(Error::parameter(
                "population",
                format!(
                    "{rounds} rounds of a {}-member stage ({} rows of {} inputs, {} rounds) for \
                     member {member} of a {}-member stage ({} rows of {} inputs, {} rounds)",
                    from.members,
                    from.batch,
                    from.width,
                    from.rounds,
                    self.members,
                    self.batch,
                    self.width,
                    self.rounds
                ),
            ));
        }
        let (rows, inputs) = (self.batch, 2 * self.batch * self.width);
        for round in 0..rounds {
            let slot = round * self.members + member;
            self.inputs[slot * inputs..(slot + 1) * inputs]
                .copy_from_slice(&from.inputs[round * inputs..(round + 1) * inputs]);
            self.actions[slot * rows..(slot + 1) * rows]
                .copy_from_slice(&from.actions[round * rows..(round + 1) * rows]);
            self.rewards[slot * rows..(slot + 1) * rows]
                .copy_from_slice(&from.rewards[round * rows..(round + 1) * rows]);
            self.terminated[slot * rows..(slot + 1) * rows]
                .copy_from_slice(&from.terminated[round * rows..(round + 1) * rows]);
        }
        Ok(())
    }
}

/// P Double DQN learners of one shape on JAX (see the module doc).
pub struct JaxPopulation {
    population: Py<PyAny>,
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
    /// from the kernels' `venv`. Agents of different shapes, or an Adam already past its
    /// first step with moments the population cannot take, are named errors.
    pub fn from_agents(agents: &[&QAgent], config: &DqnConfig, venv: &Path) -> Result<Self> {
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
            let population = module
                .getattr("Population")
                .and_then(|class| {
                    class.call1((shape, parameters, (adam.beta1, adam.beta2, adam.epsilon)))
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

    /// `rounds` gradient steps in one call (one compiled `lax.scan`): round `k` steps the
    /// members where `chosen[k * members + m]` is true on the batch staged for it, then
    /// Polyak-averages the targets of those among them whose config says
    /// `target_update = "polyak"`. With `act` (`members x rows` input rows, as for
    /// [`act`](Self::act)) also returns the greedy actions of the updated networks, by the
    /// program `act` runs. Returns the TD errors, `rounds x members` (meaningless where not
    /// chosen), and the actions.
    pub fn update_many(
        &mut self,
        configs: &[&DqnConfig],
        staged: &StagedBatches,
        chosen: &[bool],
        act: Option<(&[f32], usize)>,
    ) -> Result<(Vec<f32>, Option<Vec<u32>>)> {
        let members = self.members;
        let rounds = staged.rounds;
        if configs.len() != members || staged.members != members {
            return Err(Error::parameter(
                "population",
                format!(
                    "{} configs and batches staged for {} members, for {members} members",
                    configs.len(),
                    staged.members
                ),
            ));
        }
        if chosen.len() != rounds * members || staged.width != self.input_len {
            return Err(Error::parameter(
                "population",
                format!(
                    "{} choices for {rounds} rounds of {members} members, rows of {} inputs for \
                     a network of {}",
                    chosen.len(),
                    staged.width,
                    self.input_len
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
        let (batch, width) = (staged.batch, staged.width);
        Python::attach(|py| {
            let call = || -> PyResult<(Vec<f32>, Option<Vec<u32>>)> {
                let act_inputs = match act {
                    Some((inputs, rows)) => {
                        Some(PyArray1::from_slice(py, inputs).reshape([members, rows, width])?)
                    }
                    None => None,
                };
                let arguments = (
                    PyArray1::from_slice(py, &staged.inputs).reshape([
                        rounds,
                        members,
                        2 * batch,
                        width,
                    ])?,
                    PyArray1::from_slice(py, &staged.actions).reshape([rounds, members, batch])?,
                    PyArray1::from_slice(py, &staged.rewards).reshape([rounds, members, batch])?,
                    PyArray1::from_slice(py, &staged.terminated)
                        .reshape([rounds, members, batch])?,
                    PyArray1::from_slice(py, chosen).reshape([rounds, members])?,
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::QInput;
    use crate::env::{BatchEnv, BitFlip, BitFlipConfig, Encoding};
    use crate::replay::{
        EpisodeRows, HindsightSampler, ReplayBuffer, ReplayConfig, UniformSelector,
    };
    use crate::rng::{Stream, StreamKey};

    const MEMBERS: usize = 3;
    const ROWS: usize = 32;

    /// A BitFlip(6) replay of random episodes (four steps each), one-hot encoded.
    fn replay(env: &BitFlip, seed: u64) -> ReplayBuffer<u8> {
        let replay = ReplayConfig {
            capacity: 4096,
            ..ReplayConfig::default()
        };
        let mut buffer = ReplayBuffer::for_env(env, &replay).unwrap();
        let mut stream = Stream::new(StreamKey::new(&[seed, 1]));
        let bits = 6;
        for episode in 0..40 {
            let mut states = vec![0u8; 5 * bits];
            let mut actions = vec![0u32; 4];
            for bit in &mut states[..bits] {
                *bit = stream.below(2) as u8;
            }
            for step in 0..4 {
                let action = stream.below(bits as u64) as usize;
                actions[step] = action as u32;
                let (before, after) = states.split_at_mut((step + 1) * bits);
                after[..bits].copy_from_slice(&before[step * bits..]);
                after[action] ^= 1;
            }
            let goal: Vec<u8> = (0..bits).map(|_| stream.below(2) as u8).collect();
            buffer
                .add_episode(EpisodeRows {
                    states: &states,
                    actions: &actions,
                    goal: &goal,
                    terminated: episode % 3 == 0,
                })
                .unwrap();
        }
        buffer
    }

    fn close(what: &str, jax: &[f32], faer: &[f32], tolerance: f32) {
        assert_eq!(jax.len(), faer.len(), "{what}: lengths");
        let (index, difference) = jax
            .iter()
            .zip(faer)
            .map(|(a, b)| (a - b).abs())
            .enumerate()
            .fold(
                (0, 0.0f32),
                |worst, (index, d)| {
                    if d > worst.1 { (index, d) } else { worst }
                },
            );
        assert!(
            difference <= tolerance,
            "{what}: entry {index} differs by {difference} (JAX {}, faer {})",
            jax[index],
            faer[index]
        );
    }

    /// Four updates of a population of three members, each on its own batch, with its own
    /// learning rate, against the faer learner's updates of the same agents on the same
    /// batches: parameters, target, Adam's moments and the TD errors to 1e-5, for the plain
    /// head, the dueling head and the separate value stream (whose off-block weights must
    /// stay exactly zero).
    #[test]
    fn one_population_update_is_each_members_faer_update() {
        let env = BitFlip::new(
            BitFlipConfig {
                n: 6,
                max_steps: Some(4),
            },
            1,
        )
        .unwrap();
        let venv = crate::venv::venv_path(None);
        for (dueling, value_stream) in [
            (false, ValueStream::Shared),
            (true, ValueStream::Shared),
            (true, ValueStream::Separate),
        ] {
            let configs: Vec<DqnConfig> = (0..MEMBERS)
                .map(|member| DqnConfig {
                    hidden: vec![16, 8],
                    dueling,
                    value_stream,
                    batch_size: ROWS,
                    encoding: Encoding::OneHot,
                    learning_rate: [5e-4, 1e-3, 2e-4][member],
                    gamma: [0.9, 0.98, 0.5][member],
                    max_grad_norm: [Some(10.0), Some(0.05), None][member],
                    ..DqnConfig::default()
                })
                .collect();
            let lens = env.spec().encoded_len(Encoding::OneHot);
            let mut agents: Vec<QAgent> = (0..MEMBERS)
                .map(|member| {
                    let input = QInput {
                        lens,
                        sparse: false,
                    };
                    QAgent::new(&configs[member], input, 6, 1, member as u64).unwrap()
                })
                .collect();
            let mut population = {
                let refs: Vec<&QAgent> = agents.iter().collect();
                JaxPopulation::from_agents(&refs, &configs[0], &venv).unwrap()
            };
            let buffers: Vec<ReplayBuffer<u8>> = (0..MEMBERS)
                .map(|member| replay(&env, member as u64))
                .collect();
            let mut samplers: Vec<HindsightSampler> = configs
                .iter()
                .map(|config| HindsightSampler::new(config.relabel, ROWS).unwrap())
                .collect();
            let mut streams: Vec<Stream> = (0..MEMBERS)
                .map(|member| Stream::new(StreamKey::new(&[member as u64, 2])))
                .collect();
            for step in 0..4u64 {
                let mut batches = Vec::new();
                for member in 0..MEMBERS {
                    let mut batch =
                        LearnerBatch::new(&buffers[member], Encoding::OneHot, ROWS).unwrap();
                    samplers[member]
                        .sample(
                            &buffers[member],
                            &mut streams[member],
                            &mut UniformSelector,
                            &mut batch,
                        )
                        .unwrap();
                    batches.push(batch);
                }
                let faer_td: Vec<f32> = (0..MEMBERS)
                    .map(|member| {
                        agents[member]
                            .update(&configs[member], &batches[member], step)
                            .unwrap()
                    })
                    .collect();
                let config_refs: Vec<&DqnConfig> = configs.iter().collect();
                let batch_refs: Vec<&LearnerBatch<u8>> = batches.iter().collect();
                let jax_td = population.update(&config_refs, &batch_refs).unwrap();
                let case = format!("dueling {dueling}, {value_stream} stream, step {step}");
                close(&format!("{case}: TD errors"), &jax_td, &faer_td, 1e-5);
                if step == 1 {
                    population.sync_target().unwrap();
                    for agent in &mut agents {
                        agent.target = agent.online.clone();
                    }
                }
                for (member, agent) in agents.iter().enumerate() {
                    let state = population.state(member).unwrap();
                    let (first, second, steps) = agent.adam().moments();
                    let what = format!("{case}, member {member}");
                    close(
                        &format!("{what}: online"),
                        &state.online,
                        agent.online.parameters(),
                        1e-5,
                    );
                    close(
                        &format!("{what}: target"),
                        &state.target,
                        agent.target.parameters(),
                        1e-5,
                    );
                    close(
                        &format!("{what}: first moment"),
                        &state.first_moment,
                        first,
                        1e-5,
                    );
                    close(
                        &format!("{what}: second moment"),
                        &state.second_moment,
                        second,
                        1e-6,
                    );
                    assert_eq!(state.steps, steps, "{what}: Adam steps");
                    if value_stream == ValueStream::Separate {
                        let zero_in_faer = agent.online.parameters().iter().map(|&v| v == 0.0);
                        let zero_in_jax = state.online.iter().map(|&v| v == 0.0);
                        assert!(
                            zero_in_faer
                                .zip(zero_in_jax)
                                .all(|(faer, jax)| !faer || jax),
                            "{what}: a weight off the blocks left zero"
                        );
                    }
                }
            }
        }
    }

    /// Three rounds in one `update_many` call (a member sitting round 0 out, Polyak
    /// targets, the greedy actions after) give what three masked `update_members` calls,
    /// each followed by its Polyak average, and an `act` call give, up to rounding.
    #[test]
    fn rounds_in_one_call_are_the_rounds_one_by_one() {
        let env = BitFlip::new(
            BitFlipConfig {
                n: 6,
                max_steps: Some(4),
            },
            1,
        )
        .unwrap();
        let venv = crate::venv::venv_path(None);
        let configs: Vec<DqnConfig> = (0..2)
            .map(|member| DqnConfig {
                hidden: vec![16],
                batch_size: ROWS,
                target_update: TargetUpdate::Polyak,
                tau: 0.1,
                learning_rate: [5e-4, 1e-3][member],
                ..DqnConfig::default()
            })
            .collect();
        let lens = env.spec().encoded_len(Encoding::OneHot);
        let input = QInput {
            lens,
            sparse: false,
        };
        let agents: Vec<QAgent> = (0..2)
            .map(|member| QAgent::new(&configs[member], input, 6, 1, member as u64).unwrap())
            .collect();
        let refs: Vec<&QAgent> = agents.iter().collect();
        let mut one_by_one = JaxPopulation::from_agents(&refs, &configs[0], &venv).unwrap();
        let mut fused = JaxPopulation::from_agents(&refs, &configs[0], &venv).unwrap();
        let buffers: Vec<ReplayBuffer<u8>> = (0..2).map(|member| replay(&env, member)).collect();
        let mut sampler = HindsightSampler::new(configs[0].relabel, ROWS).unwrap();
        let mut stream = Stream::new(StreamKey::new(&[9, 2]));
        let rounds = 3;
        let chosen = [false, true, true, true, true, true];
        let mut staged = StagedBatches::new(2, ROWS, lens.input());
        staged.set_rounds(rounds);
        let config_refs: Vec<&DqnConfig> = configs.iter().collect();
        let mut expected_td = vec![0.0; rounds * 2];
        for round in 0..rounds {
            let mut batches = Vec::new();
            for (member, buffer) in buffers.iter().enumerate() {
                let mut batch = LearnerBatch::new(buffer, Encoding::OneHot, ROWS).unwrap();
                sampler
                    .sample(buffer, &mut stream, &mut UniformSelector, &mut batch)
                    .unwrap();
                staged.put(round, member, &batch).unwrap();
                batches.push(batch);
            }
            let mask = &chosen[round * 2..(round + 1) * 2];
            let batch_refs: Vec<&LearnerBatch<u8>> = batches.iter().collect();
            let td = one_by_one
                .update_members(&config_refs, &batch_refs, Some(mask))
                .unwrap();
            one_by_one.polyak(&[0.1, 0.1], Some(mask)).unwrap();
            expected_td[round * 2..(round + 1) * 2].copy_from_slice(&td);
        }
        let act: Vec<f32> = (0..2 * 3 * lens.input())
            .map(|i| ((i * 7) % 3) as f32 * 0.5)
            .collect();
        let (td, greedy) = fused
            .update_many(&config_refs, &staged, &chosen, Some((&act, 3)))
            .unwrap();
        // One XLA program against three: equal up to rounding (a scan compiles the round
        // apart from the loose update), so to 1e-6, with the same step counts.
        for (index, &stepped) in chosen.iter().enumerate() {
            if stepped {
                let what = format!("TD {index}");
                close(&what, &td[index..=index], &expected_td[index..=index], 1e-6);
            }
        }
        assert_eq!(greedy.unwrap(), one_by_one.act(&act, 3).unwrap());
        for member in 0..2 {
            let (a, b) = (
                fused.state(member).unwrap(),
                one_by_one.state(member).unwrap(),
            );
            close("online", &a.online, &b.online, 1e-6);
            close("target", &a.target, &b.target, 1e-6);
            close("first moment", &a.first_moment, &b.first_moment, 1e-6);
            close("second moment", &a.second_moment, &b.second_moment, 1e-6);
            assert_eq!(a.steps, b.steps);
        }
        assert_eq!(fused.state(0).unwrap().steps, 2);
        assert_eq!(fused.state(1).unwrap().steps, 3);
    }

    #[test]
    fn members_of_different_shapes_are_refused() {
        let env = BitFlip::new(
            BitFlipConfig {
                n: 4,
                max_steps: Some(4),
            },
            1,
        )
        .unwrap();
        let lens = env.spec().encoded_len(Encoding::OneHot);
        let input = QInput {
            lens,
            sparse: false,
        };
        let small = DqnConfig {
            hidden: vec![8],
            ..DqnConfig::default()
        };
        let large = DqnConfig {
            hidden: vec![16],
            ..DqnConfig::default()
        };
        let a = QAgent::new(&small, input, 4, 1, 0).unwrap();
        let b = QAgent::new(&large, input, 4, 1, 1).unwrap();
        let venv = crate::venv::venv_path(None);
        let error = JaxPopulation::from_agents(&[&a, &b], &small, &venv)
            .err()
            .expect("two shapes must be refused")
            .to_string();
        assert!(
            error.contains("member 1") && error.contains("one shape"),
            "{error}"
        );
        let error = JaxPopulation::from_agents(&[], &small, &venv)
            .err()
            .expect("no members must be refused")
            .to_string();
        assert!(error.contains("at least one member"), "{error}");
    }
}
