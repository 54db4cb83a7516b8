//! Frozen networks as adversaries: [`FrozenPolicy`] (a greedy policy over an immutable,
//! `Arc`-shared network), [`PolicyPool`] (a growing list of them that a trainer and any
//! number of adversaries share), and [`PoolAdversary`], the [`AdversaryPolicy`] that acts
//! from a pool on the mirrored rows an env builds.
//!
//! Freezing copies the weights once ([`FrozenPolicy::freeze`]); acting copies nothing but
//! the compact rows of the envs one member acts for. An adversary draws its member in one
//! of two ways ([`Draw`]):
//!
//! - [`Draw::Latest`]: every env faces the newest member, so a member pushed between two
//!   lockstep steps acts from the next one on (IGOAL's `latest`, a `snapshot:FILE`);
//! - [`Draw::PerEpisode`]: each env draws a member uniformly at its episode's first
//!   adversary move, from a stream keyed by (seed, env, episode), and keeps it until the
//!   episode ends (IGOAL's `pool`, a `pool:DIR`).
//!
//! While the pool is empty the adversary moves uniformly at random (IGOAL's first `h`
//! steps), from a stream keyed by (seed, call). Every draw is a function of the seed and of
//! counters the env keeps, so 1 and 2 threads give the same episodes.
//!
//! Snapshots on disk are the [`crate::nn::snapshot`] files plus typed [`PolicyMeta`]:
//! [`save_policy`], [`load_policy`]. [`install_adversary`] turns a run config's
//! [`Adversary`] (`snapshot:FILE`, `pool:DIR`) into an installed policy.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};

use super::AlgoName;
use crate::checkpoint::{Decoder, Encoder};
use crate::config_enum::ConfigName;
use crate::env::registry;
use crate::env::{
    Adversary, AdversaryPolicy, BatchEnv, Encoding, EnvSpec, MirroredBatch, RowElement,
};
use crate::error::{Error, Result};
use crate::nn::{InferenceWorkspace, Mlp, SnapshotMeta, argmax_rows};
use crate::rng::{StreamKey, uniform_below};

/// Stream tags of the adversary's draws.
const RANDOM_TAG: u64 = 0xAD_5EED;
const MEMBER_TAG: u64 = 0xAD_9001;

/// A greedy policy over a network that no longer learns. Cloning shares the network.
#[derive(Clone, Debug)]
pub struct FrozenPolicy {
    network: Arc<Mlp>,
    encoding: Encoding,
    /// Where it came from, for errors and records (a file, or `step T`).
    origin: String,
}

impl FrozenPolicy {
    /// Copies `network`'s weights once; acting never copies them again.
    pub fn freeze(network: &Mlp, encoding: Encoding, origin: impl Into<String>) -> Self {
        FrozenPolicy {
            network: Arc::new(network.clone()),
            encoding,
            origin: origin.into(),
        }
    }

    /// Loads a snapshot and checks that it can act on `spec`'s rows (see
    /// [`check_fits`](Self::check_fits)).
    pub fn load(path: &Path, spec: &EnvSpec) -> Result<Self> {
        let (network, meta) = load_policy(path)?;
        let policy = FrozenPolicy {
            network: Arc::new(network),
            encoding: meta.encoding,
            origin: path.display().to_string(),
        };
        let same_env = match (registry::parse(&meta.env_id), registry::parse(&spec.id)) {
            (Ok(saved), Ok(used)) => saved.kind() == used.kind(),
            _ => meta.env_id == spec.id,
        };
        if !same_env {
            return Err(Error::Message(format!(
                "snapshot {} was trained on `{}` and cannot act on `{}`; use a snapshot of \
                 that env",
                path.display(),
                meta.env_id,
                spec.id
            )));
        }
        policy.check_fits(spec)?;
        Ok(policy)
    }

    pub fn network(&self) -> &Arc<Mlp> {
        &self.network
    }

    pub fn encoding(&self) -> Encoding {
        self.encoding
    }

    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// An error naming both sides unless the network reads `spec`'s rows under its
    /// encoding and has one Q-value per action.
    pub fn check_fits(&self, spec: &EnvSpec) -> Result<()> {
        let input = spec.encoded_len(self.encoding).input();
        let (network_input, network_output) =
            (self.network.input_size(), self.network.output_size());
        if network_input == input && network_output == spec.num_actions {
            return Ok(());
        }
        Err(Error::Message(format!(
            "the policy from {} reads {network_input} inputs and gives {network_output} \
             Q-values, but `{}` ({} encoding) has {input} inputs and {} actions; it was \
             trained on other rows",
            self.origin,
            spec.id,
            self.encoding.name(),
            spec.num_actions
        )))
    }

    /// Greedy actions for encoded `inputs` (`rows` rows).
    pub fn act(
        &self,
        inputs: &[f32],
        rows: usize,
        workspace: &mut InferenceWorkspace,
        actions: &mut [u32],
    ) {
        let q = self.network.forward_inference(inputs, rows, workspace);
        argmax_rows(q, self.network.output_size(), actions);
    }
}

/// A list of frozen policies shared between whoever grows it (an IGOAL driver) and the
/// adversaries drawing from it. Members are only ever appended.
#[derive(Clone, Debug, Default)]
pub struct PolicyPool {
    members: Arc<Mutex<Vec<FrozenPolicy>>>,
}

impl PolicyPool {
    pub fn new(members: Vec<FrozenPolicy>) -> Self {
        PolicyPool {
            members: Arc::new(Mutex::new(members)),
        }
    }

    pub fn push(&self, policy: FrozenPolicy) {
        self.lock().push(policy);
    }

    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> MutexGuard<'_, Vec<FrozenPolicy>> {
        // Members are appended whole, so a panic elsewhere cannot leave the list half-written.
        self.members
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

/// How an adversary picks the member that acts for an env.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Draw {
    /// The newest member, for every env.
    Latest,
    /// A uniform member per env per episode.
    PerEpisode,
}

/// No member: the env's adversary moves at random.
const RANDOM: u32 = u32::MAX;

/// An adversary acting from a [`PolicyPool`]; see the module docs.
pub struct PoolAdversary<E: RowElement> {
    pool: PolicyPool,
    draw: Draw,
    seed: u64,
    num_actions: u32,
    calls: u64,
    /// Per env: the member acting this step, and for `PerEpisode` the episode it was drawn for.
    member: Vec<u32>,
    drawn_for: Vec<Option<u32>>,
    /// Envs ordered by member, where each member's run of envs starts, and the sort's
    /// cursors (kept, so that acting allocates nothing once the buffers have grown).
    order: Vec<u32>,
    starts: Vec<usize>,
    next: Vec<usize>,
    states: Vec<E>,
    goals: Vec<E>,
    inputs: Vec<f32>,
    actions: Vec<u32>,
    workspace: InferenceWorkspace,
    /// (envs, members) the buffers were last sized for.
    reserved_for: (usize, usize),
}

impl<E: RowElement> PoolAdversary<E> {
    pub fn new(pool: PolicyPool, draw: Draw, seed: u64, num_actions: usize) -> Self {
        PoolAdversary {
            pool,
            draw,
            seed,
            num_actions: num_actions as u32,
            calls: 0,
            member: Vec::new(),
            drawn_for: Vec::new(),
            order: Vec::new(),
            starts: Vec::new(),
            next: Vec::new(),
            states: Vec::new(),
            goals: Vec::new(),
            inputs: Vec::new(),
            actions: Vec::new(),
            workspace: InferenceWorkspace::default(),
            reserved_for: (0, 0),
        }
    }

    /// Sizes every buffer for all envs facing any one member, so that acting allocates
    /// nothing until the batch or the pool changes (an IGOAL snapshot allocates anyway).
    fn reserve(&mut self, members: &[FrozenPolicy], batch: &MirroredBatch<'_, E>) {
        let num_envs = batch.num_envs();
        if self.reserved_for == (num_envs, members.len()) {
            return;
        }
        self.reserved_for = (num_envs, members.len());
        let grow = |len: usize, capacity: usize| len.saturating_sub(capacity);
        let width = |policy: &FrozenPolicy| batch.codec.encoded_len(policy.encoding).input();
        let input = members.iter().map(width).max().unwrap_or(0) * num_envs;
        self.inputs.reserve(grow(input, self.inputs.len()));
        let states = num_envs * batch.codec.state_len();
        self.states.reserve(grow(states, self.states.len()));
        let goals = num_envs * batch.codec.goal_len();
        self.goals.reserve(grow(goals, self.goals.len()));
        self.actions.reserve(grow(num_envs, self.actions.len()));
        if let Some(widest) = members
            .iter()
            .max_by_key(|policy| policy.network.max_width())
        {
            self.workspace = InferenceWorkspace::new(&widest.network, num_envs);
        }
    }

    fn assign(&mut self, episodes: &[u32], members: usize) {
        let num_envs = episodes.len();
        self.member.resize(num_envs, RANDOM);
        self.drawn_for.resize(num_envs, None);
        match self.draw {
            Draw::Latest => {
                let newest = members.checked_sub(1).map_or(RANDOM, |last| last as u32);
                self.member.fill(newest);
            }
            Draw::PerEpisode => {
                for (env, &episode) in episodes.iter().enumerate() {
                    if self.drawn_for[env] == Some(episode) {
                        continue;
                    }
                    self.drawn_for[env] = Some(episode);
                    self.member[env] = if members == 0 {
                        RANDOM
                    } else {
                        let key = StreamKey::new(&[self.seed, MEMBER_TAG, env as u64]);
                        uniform_below(key.draw(u64::from(episode)), members as u64) as u32
                    };
                }
            }
        }
    }

    /// Counting sort of the envs by member (random envs last).
    fn group(&mut self, members: usize) {
        let slot = |member: u32| {
            if member == RANDOM {
                members
            } else {
                member as usize
            }
        };
        self.starts.clear();
        self.starts.resize(members + 2, 0);
        for &member in &self.member {
            self.starts[slot(member) + 1] += 1;
        }
        for index in 1..self.starts.len() {
            self.starts[index] += self.starts[index - 1];
        }
        self.order.resize(self.member.len(), 0);
        self.next.clear();
        self.next.extend_from_slice(&self.starts);
        for (env, &member) in self.member.iter().enumerate() {
            let slot = slot(member);
            self.order[self.next[slot]] = env as u32;
            self.next[slot] += 1;
        }
    }
}

impl<E: RowElement> AdversaryPolicy<E> for PoolAdversary<E> {
    /// The random draws' counter and each env's member with the episode it was drawn for
    /// (a member drawn for an episode stays for the whole episode as the pool grows).
    fn save_state(&self, out: &mut Encoder) {
        out.section("pool adversary");
        out.u64(self.calls);
        out.slice(&self.member);
        let drawn: Vec<u64> = self
            .drawn_for
            .iter()
            .map(|episode| episode.map_or(u64::MAX, u64::from))
            .collect();
        out.slice(&drawn);
    }

    fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        input.section("pool adversary")?;
        self.calls = input.u64("adversary calls")?;
        self.member = input.vec("adversary members")?;
        let drawn: Vec<u64> = input.vec("adversary episodes")?;
        if drawn.len() != self.member.len() {
            return Err(Error::Message(format!(
                "the adversary's members ({}) and episodes ({}) differ in length",
                self.member.len(),
                drawn.len()
            )));
        }
        // The pool only grows and is whole again when this runs (IGOAL pushes its restored
        // snapshots first), so every drawn member is one of it, or random.
        let members = self.pool.len();
        if let Some(env) = self
            .member
            .iter()
            .position(|&member| member != RANDOM && member as usize >= members)
        {
            return Err(Error::Message(format!(
                "env {env} faces adversary member {}, of a pool of {members}",
                self.member[env]
            )));
        }
        self.drawn_for = drawn
            .into_iter()
            .map(|episode| u32::try_from(episode).ok())
            .collect();
        Ok(())
    }

    fn act(&mut self, batch: &MirroredBatch<'_, E>, actions: &mut [u32]) -> Result<()> {
        let pool = self.pool.clone();
        let members = pool.lock();
        self.reserve(&members, batch);
        let num_envs = batch.num_envs();
        self.assign(batch.episodes, members.len());
        self.group(members.len());
        let (state_len, goal_len) = (batch.codec.state_len(), batch.codec.goal_len());
        for (index, policy) in members.iter().enumerate() {
            let envs = &self.order[self.starts[index]..self.starts[index + 1]];
            if envs.is_empty() {
                continue;
            }
            let rows = envs.len();
            let width = batch.codec.encoded_len(policy.encoding).input();
            self.inputs.resize(rows * width, 0.0);
            if rows == num_envs {
                // Every env faces this member (always so for `Latest`): encode in place.
                batch
                    .codec
                    .encode(batch.states, batch.goals, policy.encoding, &mut self.inputs);
                policy.act(&self.inputs, rows, &mut self.workspace, actions);
                continue;
            }
            self.states.clear();
            self.goals.clear();
            for &env in envs {
                let env = env as usize;
                self.states
                    .extend_from_slice(&batch.states[env * state_len..(env + 1) * state_len]);
                self.goals
                    .extend_from_slice(&batch.goals[env * goal_len..(env + 1) * goal_len]);
            }
            batch
                .codec
                .encode(&self.states, &self.goals, policy.encoding, &mut self.inputs);
            self.actions.resize(rows, 0);
            policy.act(&self.inputs, rows, &mut self.workspace, &mut self.actions);
            for (&env, &action) in envs.iter().zip(&self.actions) {
                actions[env as usize] = action;
            }
        }
        let random = &self.order[self.starts[members.len()]..];
        if !random.is_empty() {
            let key = StreamKey::new(&[self.seed, RANDOM_TAG, self.calls]);
            for &env in random {
                actions[env as usize] =
                    uniform_below(key.draw(u64::from(env)), u64::from(self.num_actions)) as u32;
            }
        }
        self.calls += 1;
        Ok(())
    }
}

/// The frozen networks a run's `snapshot:FILE` or `pool:DIR` names, loaded once and
/// installed on any number of envs (they share the networks).
#[derive(Clone, Debug)]
pub struct LoadedAdversary {
    members: Vec<FrozenPolicy>,
    draw: Draw,
}

impl LoadedAdversary {
    /// Loads what `adversary` names and checks that it fits `spec`: `snapshot:FILE` as one
    /// member everyone faces, `pool:DIR` as every `*.safetensors` in DIR (by file name), one
    /// drawn per env per episode. `None` for the built-in kinds and for IGOAL's snapshots
    /// (taken in training, installed by its driver, `algo::igoal`); a bare `policy` is an
    /// error (nothing says which network).
    pub fn load(adversary: &Adversary, spec: &EnvSpec) -> Result<Option<Self>> {
        let (members, draw) = match adversary {
            Adversary::None | Adversary::Random | Adversary::Competent | Adversary::Igoal(_) => {
                return Ok(None);
            }
            Adversary::Policy => {
                return Err(Error::parameter(
                    "adversary",
                    "`policy` names no network; use snapshot:FILE or pool:DIR (or install one \
                     with set_adversary_policy from code)",
                ));
            }
            Adversary::Snapshot(path) => (vec![FrozenPolicy::load(path, spec)?], Draw::Latest),
            Adversary::Pool(dir) => {
                let members = pool_files(dir)?
                    .iter()
                    .map(|path| FrozenPolicy::load(path, spec))
                    .collect::<Result<Vec<_>>>()?;
                (members, Draw::PerEpisode)
            }
        };
        Ok(Some(LoadedAdversary { members, draw }))
    }

    /// The loaded networks: one for `snapshot:FILE`, a pool's in file-name order.
    pub fn members(&self) -> &[FrozenPolicy] {
        &self.members
    }

    /// Installs the networks on `env` (built with kind `policy`), drawing from `seed`'s
    /// stream; copies no weights.
    pub fn install<B: BatchEnv>(&self, env: &mut B, seed: u64) -> Result<()> {
        let num_actions = env.spec().num_actions;
        env.set_adversary_policy(Box::new(PoolAdversary::new(
            PolicyPool::new(self.members.clone()),
            self.draw,
            seed,
            num_actions,
        )))
    }
}

/// [`LoadedAdversary::load`] for `env`, then installs it there (nothing for the built-in
/// kinds).
pub fn install_adversary<B: BatchEnv>(env: &mut B, adversary: &Adversary, seed: u64) -> Result<()> {
    match LoadedAdversary::load(adversary, env.spec())? {
        Some(loaded) => loaded.install(env, seed),
        None => Ok(()),
    }
}

/// Builds a `clevr-play:language` batch and, where `options.low_level` names a CLEVR-Play
/// snapshot, installs its greedy policy as the low level (one member, every env, one
/// batched forward per low-level move); the env itself knows no networks. Without
/// `low_level`, the batch drives the low level with its scripted controller.
#[cfg(feature = "python")]
pub fn make_clevr_language(
    id: &registry::EnvId,
    num_envs: usize,
    options: &registry::EnvOptions,
) -> Result<crate::env::ClevrLanguage> {
    let mut env = registry::make_clevr_language(id, num_envs, options)?;
    if let Some(file) = &options.low_level {
        let policy = load_low_level(file)?;
        env.set_low_level(Box::new(PoolAdversary::<f32>::new(
            PolicyPool::new(vec![policy]),
            Draw::Latest,
            0,
            crate::physics::NUM_ACTIONS,
        )))?;
    }
    Ok(env)
}

/// Loads a low-level snapshot for the high level: it must be a CLEVR-Play (`clevr-play`)
/// network.
#[cfg(feature = "python")]
pub fn load_low_level(file: &Path) -> Result<FrozenPolicy> {
    let spec = crate::env::ClevrPlayConfig::default().spec();
    FrozenPolicy::load(file, &spec).map_err(|error| {
        Error::Message(format!(
            "env_options.low_level `{}`: {error}; the high level needs a network trained on \
             clevr-play (e.g. the final snapshot of `igoal train --env clevr-play`)",
            file.display()
        ))
    })
}

/// Checks that `adversary`'s snapshots exist and fit `spec`, without installing anything.
pub fn check_adversary(adversary: &Adversary, spec: &EnvSpec) -> Result<()> {
    LoadedAdversary::load(adversary, spec).map(drop)
}

/// The `*.safetensors` files directly in `dir`, sorted by name; an error if there are none.
pub fn pool_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|error| {
        Error::Message(format!(
            "pool:{}: cannot list the folder ({error}); name a folder of *.safetensors \
             snapshots",
            dir.display()
        ))
    })?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry.map_err(|error| Error::io(dir, error))?.path();
        if path.is_file() && path.extension().is_some_and(|ext| ext == "safetensors") {
            files.push(path);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(Error::Message(format!(
            "pool:{} holds no *.safetensors snapshot; a run folder keeps its final ones in \
             snapshots/",
            dir.display()
        )));
    }
    Ok(files)
}

/// What a policy snapshot records besides its network (whose layer sizes and head the
/// network file itself holds).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct PolicyMeta {
    /// Registry id of the env the network was trained on.
    pub env_id: String,
    /// The training env's adversary as the run config names it (`none`, `random`,
    /// `igoal:latest`, `pool:DIR`, ...).
    pub adversary: String,
    /// How rows were encoded for the network.
    pub encoding: Encoding,
    /// The run's algo as its config spells it (`igoal` for a relabelling against IGOAL's
    /// snapshots; `adversary` says which).
    pub algo: AlgoName,
    /// Env steps trained when the snapshot was taken.
    pub training_step: u64,
    pub seed: u64,
    /// Hash of the run's resolved config.
    pub config_hash: String,
    /// The run folder that produced it, when it was written by a run.
    pub parent_run: Option<String>,
}

/// Writes `network` with `meta` (atomically; see [`crate::nn::save`]), making the folder. The typed keys go
/// into the network file's `extra.*` entries: `adversary`, `encoding`, `algo`, `seed`,
/// `parent_run`.
pub fn save_policy(path: &Path, network: &Mlp, meta: &PolicyMeta) -> Result<()> {
    let mut file_meta =
        SnapshotMeta::for_network(network, &meta.env_id, meta.training_step, &meta.config_hash);
    let extras = &mut file_meta.extras;
    extras.insert("adversary".into(), meta.adversary.clone());
    extras.insert("encoding".into(), meta.encoding.name().into());
    extras.insert("algo".into(), meta.algo.name().into());
    extras.insert("seed".into(), meta.seed.to_string());
    if let Some(parent) = &meta.parent_run {
        extras.insert("parent_run".into(), parent.clone());
    }
    if let Some(parent) = path
        .parent()
        .filter(|parent| !parent.as_os_str().is_empty())
    {
        std::fs::create_dir_all(parent).map_err(|error| Error::io(parent, error))?;
    }
    crate::nn::save(path, network, &file_meta)?;
    Ok(())
}

/// Reads a snapshot written by [`save_policy`]: the exact network and its typed metadata.
/// A file without one of the typed keys is an error naming the key.
pub fn load_policy(path: &Path) -> Result<(Mlp, PolicyMeta)> {
    let (network, file_meta) = crate::nn::load(path)?;
    let get = |key: &str| -> Result<&str> {
        file_meta
            .extras
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| {
                Error::Message(format!(
                    "snapshot {} has no `{key}` entry: it was not written by an igoal run of \
                     this version; retrain, or save it with algo::policy::save_policy",
                    path.display()
                ))
            })
    };
    let invalid = |key: &str, reason: String| {
        Error::Message(format!("snapshot {}: `{key}` {reason}", path.display()))
    };
    let meta = PolicyMeta {
        env_id: file_meta.env_id.clone(),
        adversary: get("adversary")?.to_string(),
        encoding: get("encoding")?
            .parse()
            .map_err(|error: Error| invalid("encoding", error.to_string()))?,
        algo: get("algo")?
            .parse()
            .map_err(|error: Error| invalid("algo", error.to_string()))?,
        training_step: file_meta.training_step,
        seed: get("seed")?
            .parse()
            .map_err(|error| invalid("seed", format!("is not an unsigned integer: {error}")))?,
        config_hash: file_meta.config_hash.clone(),
        parent_run: file_meta.extras.get("parent_run").cloned(),
    };
    Ok((network, meta))
}
