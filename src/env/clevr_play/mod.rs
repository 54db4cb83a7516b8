//! CLEVR-Play, low level: a point-mass player pushing five spheres in a walled arena
//! (CLEVR-Robot, google-research/clevr_robot_env, with relative velocity actions and an
//! adversary; `docs/envs.md`, "CLEVR-Play"). The physics runs in a kernel of `kernels/`
//! (MuJoCo C, MJX or MuJoCo Warp) through the pyo3 bridge of [`crate::physics`]; everything
//! else (goals, rewards, resets, adversaries) is here, in Rust.
//!
//! | item | value |
//! |---|---|
//! | state | the raw physics state: `qpos` and `qvel` (12 each: player x, y, then red, blue, green, purple, cyan sphere x, y; metres, m/s) |
//! | state row (`f32`, 24) | `[qpos_0..qpos_11, qvel_0..qvel_11]` |
//! | goal row (`f32`, 2) | a point `(x, y)` of the arena `x in [-0.6, 0.6]`, `y in [-0.3, 0.7]` |
//! | achieved goal | the player's position `(qpos_0, qpos_1)` |
//! | actions | 9: N, NE, E, SE, S, SW, W, NW add 0.2 m/s to the player's velocity along that unit direction (speed clamped to 0.6 m/s), 8 = no change; then 10 physics substeps of 0.01 s |
//! | reward | 0 if the player is within `success_radius` (0.1) of the goal after the step (agent move, then adversary move), else -1 |
//! | termination | success |
//! | truncation | `max_steps` agent steps without success (default 50) |
//! | reset | objects `x ~ U(-0.5, 0.5)`, `y ~ U(-0.3, 0.5)`, centres at least 0.36 apart (the whole layout redrawn on failure); the player `x ~ U(-0.6, 0.6)`, `y ~ U(-0.3, 0.7)`, at least 0.19 from every object centre; all at rest; the goal uniform in the arena, redrawn while the player already reaches it |
//! | adversary | after every agent move that does not reach the goal, one move of the player: `random` (uniform over the 9 actions), `competent` (the compass direction best aligned with the way to the anti-goal), `policy` |
//! | anti-goal | the arena corner farthest from the goal (the competent and policy adversaries' goal) |
//!
//! Why 50 steps: a move lasts 0.1 s and the player's speed is clamped to 0.6 m/s, so it
//! covers at most about 0.06 m per move once it reaches the clamp (4 moves); the arena's
//! diagonal is 1.56 m, about 30 moves, and 50 leaves room to go around a sphere or push it
//! aside. `max_steps` changes it.
//!
//! Encodings: the state is continuous, so `one-hot` and `raw` both write the 24 + 2 floats
//! as they are (a one-hot block has no meaning for a position).
//!
//! Rewards are computed in `f32` from the rounded rows, exactly as [`ClevrPlayCodec`]'s
//! `compute_reward` does, so hindsight relabelling and the env never disagree at the
//! boundary of the success disc.
//!
//! Turn order and physics calls: without an adversary a lockstep step is one kernel call.
//! With one it is two, as `kernels/README.md` prescribes for an adversary that observes the
//! post-move state: `k.step` with the agent's actions for every env, success checked, the
//! adversary's actions computed from that state, then `k.move` with them, where envs whose
//! agent just won get -1 (no move). Those envs save their final state before the second
//! call anyway, so that it is exact whatever a backend does with a -1 row.
//!
//! Allocation: on the Rust side, after construction, only the one rayon job per lockstep
//! step that draws the next resets beside the kernel call (`tests/allocations.rs` counts
//! it); the kernel's Python code may allocate temporaries.
//!
//! Here: the config, spec, codec and the batch around the kernel calls; `kernel.rs` holds
//! the Rust passes between them (episode draws, resets, rewards, built-in adversaries),
//! `scripted.rs` the greedy policy. A policy adversary acts through `super::adversary`'s
//! `PolicySlot`.

mod kernel;
mod scripted;

pub use kernel::{action_toward, anti_goal_of, draw_episode, random_adversary_action};
pub use scripted::ScriptedGreedy;

use super::adversary::{
    AdversaryKind, AdversaryPolicy, AntiGoal, Pass, PolicySlot, missing_policy,
};
use super::encode::{Encoding, InputLayout, debug_check_rows};
use super::parallel::{for_each_chunk, for_each_chunk_upto, for_each_row_chunk};
use super::{BatchEnv, EncodedLen, EnvSpec, RowCodec, StepRecord, check_batch_actions};
use crate::error::{Error, Result};
use crate::physics::{self, KernelConfig, NQ, NUM_ACTIONS, NV, PhysicsKernel, StateArrays};
use crate::rng::StreamKey;
use kernel::{
    Ahead, AheadColumns, Columns, KernelParams, after_agent, draw_ahead, finish_step, reset_all,
    write_state_row,
};

/// The registry id.
pub const ID: &str = super::registry::CLEVR_PLAY_ID;
/// Elements of a state row: `qpos` then `qvel`.
pub const STATE_LEN: usize = NQ + NV;
/// Elements of a goal row.
pub const GOAL_LEN: usize = 2;
/// The default step limit (see the module doc).
pub const DEFAULT_MAX_STEPS: u32 = 50;
/// The default success radius, metres.
pub const DEFAULT_SUCCESS_RADIUS: f32 = 0.1;
/// The arena: the box the walls confine object centres to; goals and anti-goals lie in it.
pub const ARENA_X: (f64, f64) = (-0.6, 0.6);
pub const ARENA_Y: (f64, f64) = (-0.3, 0.7);
/// Where the reset places object centres.
pub const OBJECT_SPAWN_X: (f64, f64) = (-0.5, 0.5);
pub const OBJECT_SPAWN_Y: (f64, f64) = (-0.3, 0.5);
/// Smallest distance between object centres at reset.
pub const MIN_OBJECT_SEPARATION: f64 = 0.36;
/// Smallest distance from the player's centre to an object centre at reset: the radii
/// 0.13 + 0.05 plus 1 cm, so that no contact is active at the start.
pub const PLAYER_CLEARANCE: f64 = 0.19;
/// The player's walls (centre bounds), from `kernels/README.md`: `PLAYER_BOUNDS`.
pub const PLAYER_BOUNDS_X: (f64, f64) = (-0.68, 0.68);
pub const PLAYER_BOUNDS_Y: (f64, f64) = (-0.38, 0.78);
/// Spheres in the scene.
pub const NUM_OBJECTS: usize = 5;
/// The spheres' radius and the player's, metres (`kernels/scene.xml`): the walls' inner
/// faces are the arena grown by [`OBJECT_RADIUS`] (x = ±0.73, y = -0.43 and 0.83).
pub const OBJECT_RADIUS: f64 = 0.13;
pub const PLAYER_RADIUS: f64 = 0.05;
/// The zero action.
pub const ZERO_ACTION: u32 = 8;
/// The kernel's "this env does not move" action (`move`, `adversary_action`).
const NO_MOVE: i64 = -1;

/// Unit directions of the compass actions 0..8 (x = east, y = north); 8 is zero.
pub const ACTION_DIRECTIONS: [(f64, f64); NUM_ACTIONS] = {
    let s = std::f64::consts::FRAC_1_SQRT_2;
    [
        (0.0, 1.0),
        (s, s),
        (1.0, 0.0),
        (s, -s),
        (0.0, -1.0),
        (-s, -s),
        (-1.0, 0.0),
        (-s, s),
        (0.0, 0.0),
    ]
};

/// Counter offset of the random adversary's draws in an episode's stream; reset draws use
/// counters below it.
const ADVERSARY_COUNTER_BASE: u64 = 1 << 40;
/// Distinguishes CLEVR-Play's streams from other envs' for the same (seed, env, episode).
const STREAM_TAG: u64 = 0x0C1E_79A7;

// ---------------------------------------------------------------------------------------
// Config and spec
// ---------------------------------------------------------------------------------------

/// Parameters of a CLEVR-Play batch.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClevrPlayConfig {
    /// Step limit; `None` means [`DEFAULT_MAX_STEPS`].
    pub max_steps: Option<u32>,
    /// Who acts after the agent.
    pub adversary: AdversaryKind,
    /// Success when the player's centre is closer than this to the goal, metres.
    pub success_radius: f32,
    /// Physics substeps per move. The kernels fix it at 10; a config that says otherwise
    /// is refused rather than silently ignored.
    pub substeps: usize,
    /// Velocity change of one compass action, m/s; fixed at 0.2 by the kernels likewise.
    pub dv: f64,
    /// Which physics kernel steps the scene.
    pub kernel: KernelConfig,
}

impl Default for ClevrPlayConfig {
    fn default() -> Self {
        ClevrPlayConfig {
            max_steps: None,
            adversary: AdversaryKind::None,
            success_radius: DEFAULT_SUCCESS_RADIUS,
            substeps: physics::SUBSTEPS,
            dv: physics::DV,
            kernel: KernelConfig::default(),
        }
    }
}

impl ClevrPlayConfig {
    pub fn max_steps(&self) -> u32 {
        self.max_steps.unwrap_or(DEFAULT_MAX_STEPS)
    }

    pub fn validate(&self) -> Result<()> {
        if self.max_steps == Some(0) {
            return Err(Error::parameter(
                "CLEVR-Play max_steps",
                "max_steps = 0 would truncate every episode before it starts; use >= 1",
            ));
        }
        if !(self.success_radius > 0.0 && self.success_radius <= 1.0) {
            return Err(Error::parameter(
                "CLEVR-Play success_radius",
                format!(
                    "{} m; it must be in (0, 1] (the default is 0.1)",
                    self.success_radius
                ),
            ));
        }
        if self.substeps != physics::SUBSTEPS || self.dv != physics::DV {
            return Err(Error::parameter(
                "CLEVR-Play physics",
                format!(
                    "substeps = {}, dv = {}: the kernels in kernels/ fix K = {} substeps and \
                     dv = {} m/s (kernels/README.md)",
                    self.substeps,
                    self.dv,
                    physics::SUBSTEPS,
                    physics::DV
                ),
            ));
        }
        Ok(())
    }

    /// The spec this config declares, without building a kernel.
    pub fn spec(&self) -> EnvSpec {
        let lens = EncodedLen {
            observation: STATE_LEN,
            goal: GOAL_LEN,
        };
        EnvSpec {
            id: ID.into(),
            state_len: STATE_LEN,
            goal_len: GOAL_LEN,
            dtype: "float32",
            num_actions: NUM_ACTIONS,
            max_steps: self.max_steps(),
            one_hot: lens,
            raw: lens,
            adversary: self.adversary,
            // Positions and velocities: no bound the physics guarantees.
            state_bounds: vec![(f32::NEG_INFINITY, f32::INFINITY); STATE_LEN],
            goal_bounds: vec![(f32::NEG_INFINITY, f32::INFINITY); GOAL_LEN],
        }
    }
}

// ---------------------------------------------------------------------------------------
// Codec: pure functions over compact rows
// ---------------------------------------------------------------------------------------

/// Encodes, relabels and rewards CLEVR-Play rows.
#[derive(Clone, Debug)]
pub struct ClevrPlayCodec {
    success_radius: f32,
}

/// Whether a player at `achieved` is within `radius` of `goal`, in `f32` (the one test the
/// env and relabelling share).
#[inline(always)]
pub fn reached(achieved: [f32; 2], goal: [f32; 2], radius: f32) -> bool {
    let (dx, dy) = (achieved[0] - goal[0], achieved[1] - goal[1]);
    dx * dx + dy * dy < radius * radius
}

impl ClevrPlayCodec {
    /// The codec of a batch whose success radius is `success_radius` (for drivers that
    /// feed CLEVR-Play rows to a policy without a batch, e.g. the high level's low level).
    pub fn new(success_radius: f32) -> Self {
        ClevrPlayCodec { success_radius }
    }
}

impl RowCodec<f32> for ClevrPlayCodec {
    fn state_len(&self) -> usize {
        STATE_LEN
    }

    fn goal_len(&self) -> usize {
        GOAL_LEN
    }

    fn encoded_len(&self, _encoding: Encoding) -> EncodedLen {
        EncodedLen {
            observation: STATE_LEN,
            goal: GOAL_LEN,
        }
    }

    fn encode(&self, states: &[f32], goals: &[f32], _encoding: Encoding, out: &mut [f32]) {
        debug_check_rows(states.len(), STATE_LEN, goals.len(), GOAL_LEN);
        let rows = states
            .chunks_exact(STATE_LEN)
            .zip(goals.chunks_exact(GOAL_LEN))
            .zip(out.chunks_exact_mut(STATE_LEN + GOAL_LEN));
        for ((state, goal), input) in rows {
            input[..STATE_LEN].copy_from_slice(state);
            input[STATE_LEN..].copy_from_slice(goal);
        }
    }

    fn input_layout(&self, _encoding: Encoding) -> Option<InputLayout> {
        Some(InputLayout::packed(
            STATE_LEN,
            &[None; STATE_LEN + GOAL_LEN],
        ))
    }

    fn achieved_goals(&self, states: &[f32], out: &mut [f32]) {
        for (state, goal) in states
            .chunks_exact(STATE_LEN)
            .zip(out.chunks_exact_mut(GOAL_LEN))
        {
            goal.copy_from_slice(&state[..GOAL_LEN]);
        }
    }

    fn compute_reward(&self, achieved: &[f32], desired: &[f32], out: &mut [f32]) {
        for ((a, d), reward) in achieved
            .chunks_exact(GOAL_LEN)
            .zip(desired.chunks_exact(GOAL_LEN))
            .zip(out.iter_mut())
        {
            let success = reached([a[0], a[1]], [d[0], d[1]], self.success_radius);
            *reward = if success { 0.0 } else { -1.0 };
        }
    }
}

// ---------------------------------------------------------------------------------------
// State columns
// ---------------------------------------------------------------------------------------

/// A batch of CLEVR-Play envs. `qpos`, `qvel` (and the action vector) are columns owned by
/// the physics kernel's numpy arrays; the rest are Rust columns (`Batch`), kept apart from
/// the kernel so that a step's Rust work can borrow them while the kernel is attached.
pub struct ClevrPlay {
    config: ClevrPlayConfig,
    spec: EnvSpec,
    codec: ClevrPlayCodec,
    num_envs: usize,
    seed: u64,
    /// Lockstep steps since the last reset (labels physics errors).
    lockstep_step: u64,
    kernel: PhysicsKernel,
    batch: Batch,
}

/// The Rust columns of a [`ClevrPlay`] batch: everything but the kernel's arrays.
struct Batch {
    /// Goal point per env, `(x, y)`.
    goal: Vec<f32>,
    /// The arena corner farthest from the goal.
    anti_goal: Vec<f32>,
    /// Stream key of each env's current episode.
    stream: Vec<u64>,
    /// Rewards, flags, counters and final states of the last step.
    record: StepRecord<f32>,
    /// Whether the agent's move of the current step reached the goal (adversary steps only;
    /// such envs saved their final state before the adversary's move).
    won: Vec<bool>,
    policy: Option<PolicySlot<f32>>,
    /// Each env's next episode, drawn ahead while the kernel runs.
    ahead: Ahead,
}

impl ClevrPlay {
    /// Builds the kernel and a batch of `num_envs` envs, and resets it with seed 0.
    pub fn new(config: ClevrPlayConfig, num_envs: usize) -> Result<Self> {
        config.validate()?;
        super::registry::check_num_envs(num_envs, 8 * (2 * NQ + NV + 4) + 4 * STATE_LEN + 44)?;
        let kernel = PhysicsKernel::new(&config.kernel, num_envs)?;
        let mut env = ClevrPlay {
            spec: config.spec(),
            codec: ClevrPlayCodec {
                success_radius: config.success_radius,
            },
            num_envs,
            seed: 0,
            lockstep_step: 0,
            kernel,
            batch: Batch {
                goal: vec![0.0; num_envs * GOAL_LEN],
                anti_goal: vec![0.0; num_envs * GOAL_LEN],
                stream: vec![0; num_envs],
                record: StepRecord::new(num_envs, STATE_LEN),
                won: vec![false; num_envs],
                policy: None,
                ahead: Ahead::new(num_envs),
            },
            config,
        };
        env.reset(0);
        Ok(env)
    }

    pub fn config(&self) -> &ClevrPlayConfig {
        &self.config
    }

    /// Positions of every env, `N x 12` float64 (the kernel's array).
    pub fn qpos(&self) -> &[f64] {
        self.kernel.qpos()
    }

    /// Velocities of every env, `N x 12` float64.
    pub fn qvel(&self) -> &[f64] {
        self.kernel.qvel()
    }

    /// The anti-goal (farthest arena corner) of every env, `N x 2`.
    pub fn anti_goals(&self) -> &[f32] {
        &self.batch.anti_goal
    }

    /// The stream key of each env's current episode.
    pub fn streams(&self) -> &[u64] {
        &self.batch.stream
    }

    /// Overwrites env `env`'s physics state and goal (tests, analysis, replays). The step
    /// counter restarts at 0; the episode stream is kept. Values must be finite and the
    /// goal inside the arena.
    pub fn load_state(
        &mut self,
        env: usize,
        qpos: &[f64],
        qvel: &[f64],
        goal: [f32; 2],
    ) -> Result<()> {
        if env >= self.num_envs {
            return Err(Error::parameter(
                "env index",
                format!("{env} >= batch size {}", self.num_envs),
            ));
        }
        let what = format!("CLEVR-Play env {env}");
        Error::check_len(&format!("{what} qpos"), NQ, qpos.len())?;
        Error::check_len(&format!("{what} qvel"), NV, qvel.len())?;
        if !qpos.iter().chain(qvel).all(|v| v.is_finite()) || !goal.iter().all(|v| v.is_finite()) {
            return Err(Error::parameter(what, "qpos, qvel and goal must be finite"));
        }
        let inside = |x: f32, y: f32| {
            (ARENA_X.0 as f32..=ARENA_X.1 as f32).contains(&x)
                && (ARENA_Y.0 as f32..=ARENA_Y.1 as f32).contains(&y)
        };
        if !inside(goal[0], goal[1]) {
            return Err(Error::parameter(
                what,
                format!("goal {goal:?} lies outside the arena x in {ARENA_X:?}, y in {ARENA_Y:?}"),
            ));
        }
        let arrays = self.kernel.arrays_mut();
        arrays.qpos[env * NQ..(env + 1) * NQ].copy_from_slice(qpos);
        arrays.qvel[env * NV..(env + 1) * NV].copy_from_slice(qvel);
        let batch = &mut self.batch;
        batch.goal[env * 2..env * 2 + 2].copy_from_slice(&goal);
        let anti = anti_goal_of(goal);
        batch.anti_goal[env * 2..env * 2 + 2].copy_from_slice(&anti);
        batch.record.steps[env] = 0;
        Ok(())
    }

    fn params(&self) -> KernelParams {
        KernelParams {
            max_steps: self.spec.max_steps,
            success_radius: self.config.success_radius,
            seed_key: StreamKey::new(&[self.seed, STREAM_TAG]),
            adversary: self.config.adversary,
        }
    }

    /// One lockstep step. The interpreter is attached once ([`PhysicsKernel::attached`]):
    /// the kernel calls run attached, the Rust passes between them detached (other Python
    /// threads, e.g. JAX's, run meanwhile), and the next episodes are drawn ahead on the
    /// pool while the agent's kernel call runs.
    fn step_batch(&mut self, actions: &[u32]) -> Result<()> {
        let params = self.params();
        let step = self.lockstep_step;
        let (batch, codec, spec) = (&mut self.batch, &self.codec, &self.spec);
        // One core stays with the stepping thread: the kernel's own host work (input checks,
        // copies, launches) is the step's critical path.
        let helpers = rayon::current_num_threads().saturating_sub(1).max(1);
        self.kernel.attached(|kernel| -> Result<()> {
            kernel.detached(|arrays| load_actions(arrays.actions, actions));
            // What the draw-ahead leaves undone is drawn in a later step's window or, if its
            // env resets first, on the spot (the same values either way).
            let ahead = batch.ahead_columns();
            kernel.step(step, |stop| {
                for_each_chunk_upto(ahead, 0, helpers, &|chunk, first| {
                    draw_ahead(&params, chunk, first, stop)
                })
            })?;
            if params.adversary == AdversaryKind::None {
                kernel.detached(|arrays| batch.run_pass(arrays, &params, Pass::Full));
            } else {
                kernel.detached(|arrays| batch.run_pass(arrays, &params, Pass::AfterAgent));
                if params.adversary == AdversaryKind::Policy {
                    kernel.detached(|arrays| batch.policy_actions(arrays, codec, spec))?;
                }
                kernel.move_envs(step)?;
                kernel.detached(|arrays| batch.run_pass(arrays, &params, Pass::AfterAdversary));
            }
            Ok(())
        })?;
        self.lockstep_step += 1;
        Ok(())
    }
}

impl Batch {
    fn columns<'a>(&'a mut self, arrays: StateArrays<'a>) -> Columns<'a> {
        Columns {
            qpos: arrays.qpos,
            qvel: arrays.qvel,
            actions: arrays.actions,
            goal: &mut self.goal,
            anti_goal: &mut self.anti_goal,
            stream: &mut self.stream,
            record: self.record.slices(),
            won: &mut self.won,
            ahead_qpos: &self.ahead.qpos,
            ahead_goal: &self.ahead.goal,
            ahead_episode: &self.ahead.episode,
        }
    }

    /// [`Ahead`]'s rows with every env's current episode.
    fn ahead_columns(&mut self) -> AheadColumns<'_> {
        AheadColumns {
            qpos: &mut self.ahead.qpos,
            goal: &mut self.ahead.goal,
            episode: &mut self.ahead.episode,
            current: &self.record.episode,
        }
    }

    /// Runs `pass` over the columns, split over rayon workers.
    fn run_pass(&mut self, arrays: StateArrays<'_>, params: &KernelParams, pass: Pass) {
        for_each_chunk(self.columns(arrays), 0, &|chunk, first| match pass {
            Pass::Full | Pass::AfterAdversary => finish_step(params, chunk, first),
            Pass::AfterAgent => after_agent(params, chunk, first),
        });
    }

    /// Asks the installed policy for the adversary's actions from the mirrored rows and
    /// writes them into the kernel's action vector (no move where the agent won).
    fn policy_actions(
        &mut self,
        arrays: StateArrays<'_>,
        codec: &ClevrPlayCodec,
        spec: &EnvSpec,
    ) -> Result<()> {
        let Some(mut slot) = self.policy.take() else {
            return Err(missing_policy(&spec.id));
        };
        let (states, goals) = slot.rows_mut();
        write_states(arrays.qpos, arrays.qvel, states);
        goals.copy_from_slice(&self.anti_goal);
        slot.set_active(&self.won);
        let checked = slot.act(spec, &self.record.episode, codec);
        if checked.is_ok() {
            // The adversary acts where the agent did not win (`slot.set_active` above).
            for ((slot_action, &action), &won) in
                arrays.actions.iter_mut().zip(slot.actions()).zip(&self.won)
            {
                *slot_action = if won { NO_MOVE } else { action as i64 };
            }
        }
        self.policy = Some(slot);
        checked
    }
}

/// Copies `actions` into the kernel's action vector (in parallel for large batches).
fn load_actions(slots: &mut [i64], actions: &[u32]) {
    for_each_row_chunk(slots, 1, &|rows, first| {
        for (slot, &action) in rows.iter_mut().zip(&actions[first..]) {
            *slot = action as i64;
        }
    });
}

/// Every env's state row (`qpos` then `qvel`, as `f32`) into `out`, over the pool.
fn write_states(qpos: &[f64], qvel: &[f64], out: &mut [f32]) {
    for_each_row_chunk(out, STATE_LEN, &|rows, first| {
        for (offset, row) in rows.chunks_exact_mut(STATE_LEN).enumerate() {
            let env = first + offset;
            write_state_row(
                &qpos[env * NQ..(env + 1) * NQ],
                &qvel[env * NV..(env + 1) * NV],
                row,
            );
        }
    });
}

impl BatchEnv for ClevrPlay {
    type Element = f32;
    type Codec = ClevrPlayCodec;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.num_envs
    }

    fn codec(&self) -> &ClevrPlayCodec {
        &self.codec
    }

    fn reset(&mut self, seed: u64) {
        self.seed = seed;
        // Rows drawn ahead belong to the old seed's streams.
        self.batch.ahead.episode.fill(Ahead::NONE);
        reset_all(self);
    }

    fn step(&mut self, actions: &[u32]) -> Result<()> {
        check_batch_actions(&self.spec, self.num_envs, actions, "agent actions", None)?;
        if self.config.adversary == AdversaryKind::Policy && self.batch.policy.is_none() {
            return Err(missing_policy(&self.spec.id));
        }
        self.step_batch(actions)
    }

    fn record(&self) -> &StepRecord<f32> {
        &self.batch.record
    }

    /// The kernel's positions and velocities and the Rust columns. Exact on the C engine,
    /// whose kernel keeps nothing between calls (it zeroes MuJoCo's warm start and time on
    /// every call); episode starts drawn ahead are not saved: a restored batch draws them
    /// on the spot, the same values. MJX and Warp keep device state of their own, so their
    /// runs refuse checkpoints.
    fn save_state(&self, out: &mut crate::checkpoint::Encoder) -> Result<()> {
        if self.kernel.backend() != physics::Backend::Mujoco {
            return Err(Error::Message(format!(
                "{} on the {} backend cannot save its state for a checkpoint (only the C \
                 engine, backend mujoco, restores exactly); train it with \
                 checkpoint_interval = 0 or on backend mujoco",
                self.spec.id,
                self.kernel.backend()
            )));
        }
        out.section("clevr-play");
        out.u64(self.seed);
        out.u64(self.lockstep_step);
        out.slice(self.kernel.qpos());
        out.slice(self.kernel.qvel());
        out.slice(&self.batch.goal);
        out.slice(&self.batch.anti_goal);
        out.slice(&self.batch.stream);
        out.slice(&self.batch.won);
        super::save_record(&self.batch.record, out);
        if let Some(slot) = &self.batch.policy {
            slot.save_state(out);
        }
        Ok(())
    }

    fn restore_state(&mut self, input: &mut crate::checkpoint::Decoder) -> Result<()> {
        input.section("clevr-play")?;
        self.seed = input.u64("seed")?;
        self.lockstep_step = input.u64("lockstep step")?;
        let arrays = self.kernel.arrays_mut();
        input.fill("positions", arrays.qpos)?;
        input.fill("velocities", arrays.qvel)?;
        input.fill("goals", &mut self.batch.goal)?;
        input.fill("anti-goals", &mut self.batch.anti_goal)?;
        input.fill("episode streams", &mut self.batch.stream)?;
        input.fill("won flags", &mut self.batch.won)?;
        super::restore_record(&mut self.batch.record, input, self.spec.max_steps)?;
        if let Some(slot) = &mut self.batch.policy {
            slot.restore_state(input)?;
        }
        self.batch.ahead.episode.fill(Ahead::NONE);
        Ok(())
    }

    fn write_states(&self, out: &mut [f32]) {
        write_states(self.kernel.qpos(), self.kernel.qvel(), out);
    }

    fn write_goals(&self, out: &mut [f32]) {
        out.copy_from_slice(&self.batch.goal);
    }

    fn set_adversary_policy(&mut self, policy: Box<dyn AdversaryPolicy<f32>>) -> Result<()> {
        self.batch.policy = Some(PolicySlot::install(&self.spec, self.num_envs, policy)?);
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------

/// Checks the options a CLEVR-Play id accepts: the competent adversary's target is always
/// the farthest arena corner.
pub fn check_anti_goal(anti_goal: AntiGoal) -> Result<()> {
    match anti_goal {
        AntiGoal::Farthest => Ok(()),
        AntiGoal::Halfway => Err(Error::env_id(
            ID,
            "the `halfway` anti-goal is DigitFlip's; CLEVR-Play's anti-goal is the farthest \
             arena corner (use farthest)",
        )),
    }
}
