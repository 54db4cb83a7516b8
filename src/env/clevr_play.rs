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

use std::sync::atomic::{AtomicBool, Ordering};

use super::adversary::{AdversaryKind, AdversaryPolicy, AntiGoal, MirroredBatch};
use super::encode::{Encoding, debug_check_rows};
use super::parallel::{
    SplitColumns, done_envs, for_each_chunk, for_each_chunk_upto, for_each_row_chunk, split_column,
};
use super::{BatchEnv, EncodedLen, EnvSpec, RowCodec, StepRecord, StepSlices, check_actions};
use crate::error::{Error, Result};
use crate::physics::{self, KernelConfig, NQ, NUM_ACTIONS, NV, PhysicsKernel, StateArrays};
use crate::rng::{StreamKey, episode_key, uniform_below};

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
    policy: Option<PolicySlot>,
    /// Each env's next episode, drawn ahead while the kernel runs.
    ahead: Ahead,
}

/// Each env's next episode start, drawn ahead of time: a layout is a function of (seed,
/// env, episode) only, and drawing one (a few hundred rejected candidates) costs several
/// microseconds. Drawn on the rayon pool while the stepping thread waits for the kernel (on
/// a GPU, tens of milliseconds per step with idle CPU cores), an auto-reset is then a copy.
struct Ahead {
    /// Positions of the next episode's start, `N x NQ` (its velocities are zero).
    qpos: Vec<f64>,
    /// The next episode's goal, `N x 2`.
    goal: Vec<f32>,
    /// Which episode each row holds; [`Ahead::NONE`] where none.
    episode: Vec<u32>,
}

impl Ahead {
    const NONE: u32 = u32::MAX;

    fn new(num_envs: usize) -> Self {
        Ahead {
            qpos: vec![0.0; num_envs * NQ],
            goal: vec![0.0; num_envs * GOAL_LEN],
            episode: vec![Self::NONE; num_envs],
        }
    }
}

/// The rows of [`Ahead`] for a contiguous range of envs, with their current episodes.
struct AheadColumns<'a> {
    qpos: &'a mut [f64],
    goal: &'a mut [f32],
    episode: &'a mut [u32],
    current: &'a [u32],
}

impl SplitColumns for AheadColumns<'_> {
    fn num_envs(&self) -> usize {
        self.episode.len()
    }

    fn split_at(self, mid: usize) -> (Self, Self) {
        let (qpos_l, qpos_r) = split_column(self.qpos, mid, NQ);
        let (goal_l, goal_r) = split_column(self.goal, mid, GOAL_LEN);
        let (episode_l, episode_r) = self.episode.split_at_mut(mid);
        let (current_l, current_r) = self.current.split_at(mid);
        (
            AheadColumns {
                qpos: qpos_l,
                goal: goal_l,
                episode: episode_l,
                current: current_l,
            },
            AheadColumns {
                qpos: qpos_r,
                goal: goal_r,
                episode: episode_r,
                current: current_r,
            },
        )
    }
}

/// Draws the next episode of every env of the chunk whose row does not hold it yet, until
/// `stop` is set.
fn draw_ahead(
    params: &KernelParams,
    columns: AheadColumns<'_>,
    first_env: usize,
    stop: &AtomicBool,
) {
    let mut qvel = [0.0; NV];
    for index in 0..columns.episode.len() {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        let next = columns.current[index].wrapping_add(1);
        if columns.episode[index] == next {
            continue;
        }
        draw_episode(
            episode_key(params.seed_key, (first_env + index) as u64, next),
            params.success_radius,
            &mut columns.qpos[index * NQ..(index + 1) * NQ],
            &mut qvel,
            &mut columns.goal[index * GOAL_LEN..(index + 1) * GOAL_LEN],
        );
        columns.episode[index] = next;
    }
}

struct PolicySlot {
    policy: Box<dyn AdversaryPolicy<f32>>,
    states: Vec<f32>,
    goals: Vec<f32>,
    active: Vec<bool>,
    actions: Vec<u32>,
}

/// What a pass over the columns does after a kernel call.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Pass {
    /// The whole step in one pass (no adversary): rewards, step bookkeeping and resets
    /// after the agent's move.
    Full,
    /// With an adversary, after the agent's move: success (`won`), final states of the
    /// winners, and the built-in adversary's actions into the kernel's action vector.
    AfterAgent,
    /// After the adversary's move: rewards, step bookkeeping and resets.
    AfterAdversary,
}

/// Everything a pass reads but does not write.
#[derive(Clone, Copy)]
struct KernelParams {
    max_steps: u32,
    success_radius: f32,
    seed_key: StreamKey,
    adversary: AdversaryKind,
}

/// Mutable column slices of a contiguous range of envs.
struct Columns<'a> {
    qpos: &'a mut [f64],
    qvel: &'a mut [f64],
    /// The kernel's action vector: what its next call applies.
    actions: &'a mut [i64],
    goal: &'a mut [f32],
    anti_goal: &'a mut [f32],
    stream: &'a mut [u64],
    record: StepSlices<'a, f32>,
    won: &'a mut [bool],
    /// [`Ahead`]'s rows, read by auto-resets.
    ahead_qpos: &'a [f64],
    ahead_goal: &'a [f32],
    ahead_episode: &'a [u32],
}

impl SplitColumns for Columns<'_> {
    fn num_envs(&self) -> usize {
        self.record.steps.len()
    }

    fn split_at(self, mid: usize) -> (Self, Self) {
        let (qpos_l, qpos_r) = split_column(self.qpos, mid, NQ);
        let (qvel_l, qvel_r) = split_column(self.qvel, mid, NV);
        let (actions_l, actions_r) = self.actions.split_at_mut(mid);
        let (goal_l, goal_r) = split_column(self.goal, mid, GOAL_LEN);
        let (anti_l, anti_r) = split_column(self.anti_goal, mid, GOAL_LEN);
        let (stream_l, stream_r) = self.stream.split_at_mut(mid);
        let (record_l, record_r) = self.record.split_at(mid);
        let (won_l, won_r) = self.won.split_at_mut(mid);
        let (ahead_qpos_l, ahead_qpos_r) = self.ahead_qpos.split_at(mid * NQ);
        let (ahead_goal_l, ahead_goal_r) = self.ahead_goal.split_at(mid * GOAL_LEN);
        let (ahead_episode_l, ahead_episode_r) = self.ahead_episode.split_at(mid);
        (
            Columns {
                qpos: qpos_l,
                qvel: qvel_l,
                actions: actions_l,
                goal: goal_l,
                anti_goal: anti_l,
                stream: stream_l,
                record: record_l,
                won: won_l,
                ahead_qpos: ahead_qpos_l,
                ahead_goal: ahead_goal_l,
                ahead_episode: ahead_episode_l,
            },
            Columns {
                qpos: qpos_r,
                qvel: qvel_r,
                actions: actions_r,
                goal: goal_r,
                anti_goal: anti_r,
                stream: stream_r,
                record: record_r,
                won: won_r,
                ahead_qpos: ahead_qpos_r,
                ahead_goal: ahead_goal_r,
                ahead_episode: ahead_episode_r,
            },
        )
    }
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

    fn validate_actions(&self, actions: &[u32], what: &str, active: Option<&[bool]>) -> Result<()> {
        validate_actions(&self.spec.id, self.num_envs, actions, what, active)
    }

    /// One lockstep step. The interpreter is attached once ([`PhysicsKernel::attached`]):
    /// the kernel calls run attached, the Rust passes between them detached (other Python
    /// threads, e.g. JAX's, run meanwhile), and the next episodes are drawn ahead on the
    /// pool while the agent's kernel call runs.
    fn step_batch(&mut self, actions: &[u32]) -> Result<()> {
        let params = self.params();
        let step = self.lockstep_step;
        let (batch, codec, id) = (&mut self.batch, &self.codec, self.spec.id.as_str());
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
                    kernel.detached(|arrays| batch.policy_actions(arrays, codec, id))?;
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
        id: &str,
    ) -> Result<()> {
        let Some(mut slot) = self.policy.take() else {
            return Err(missing_policy(id));
        };
        write_states(arrays.qpos, arrays.qvel, &mut slot.states);
        slot.goals.copy_from_slice(&self.anti_goal);
        for (active, &won) in slot.active.iter_mut().zip(&self.won) {
            *active = !won;
        }
        let batch = MirroredBatch {
            states: &slot.states,
            goals: &slot.goals,
            active: &slot.active,
            episodes: &self.record.episode,
            codec,
        };
        let acted = slot.policy.act(&batch, &mut slot.actions);
        let checked = acted.and_then(|()| {
            validate_actions(
                id,
                arrays.actions.len(),
                &slot.actions,
                "adversary policy actions",
                Some(&slot.active),
            )
        });
        if checked.is_ok() {
            for ((slot_action, &action), &active) in arrays
                .actions
                .iter_mut()
                .zip(&slot.actions)
                .zip(&slot.active)
            {
                *slot_action = if active { action as i64 } else { NO_MOVE };
            }
        }
        self.policy = Some(slot);
        checked
    }
}

/// Checks `num_envs` actions of batch `id` (only the `active` ones, when given).
fn validate_actions(
    id: &str,
    num_envs: usize,
    actions: &[u32],
    what: &str,
    active: Option<&[bool]>,
) -> Result<()> {
    Error::check_len(what, num_envs, actions.len())?;
    check_actions(actions, NUM_ACTIONS, active, || format!("{id} ({what})"))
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

fn missing_policy(id: &str) -> Error {
    Error::Message(format!(
        "{id}: adversary kind `policy` needs a policy installed with set_adversary_policy \
         before stepping"
    ))
}

// ---------------------------------------------------------------------------------------
// Reset
// ---------------------------------------------------------------------------------------

/// The arena corner farthest from `goal`.
#[inline]
pub fn anti_goal_of(goal: [f32; 2]) -> [f32; 2] {
    let middle_x = (ARENA_X.0 + ARENA_X.1) / 2.0;
    let middle_y = (ARENA_Y.0 + ARENA_Y.1) / 2.0;
    let x = if goal[0] as f64 >= middle_x {
        ARENA_X.0
    } else {
        ARENA_X.1
    };
    let y = if goal[1] as f64 >= middle_y {
        ARENA_Y.0
    } else {
        ARENA_Y.1
    };
    [x as f32, y as f32]
}

/// Draws the episode of stream `key` into one env's rows: the object layout (whole layout
/// redrawn until every pair of centres is at least [`MIN_OBJECT_SEPARATION`] apart), the
/// player (redrawn until clear of every object), zero velocities, and the goal (redrawn
/// while the player already reaches it).
pub fn draw_episode(
    key: StreamKey,
    success_radius: f32,
    qpos: &mut [f64],
    qvel: &mut [f64],
    goal: &mut [f32],
) {
    let mut counter = 0u64;
    let mut uniform = |(low, high): (f64, f64)| {
        let value = key.draw_f64(counter);
        counter += 1;
        low + (high - low) * value
    };
    let mut objects = [(0.0f64, 0.0f64); NUM_OBJECTS];
    let min_sq = MIN_OBJECT_SEPARATION * MIN_OBJECT_SEPARATION;
    // Rejection of the whole layout, stopping a doomed draw at its first conflict: the
    // accepted layouts have exactly the distribution of drawing all five and checking after
    // (about 0.6% of layouts pass, so this saves most of the work).
    'layout: loop {
        for index in 0..NUM_OBJECTS {
            let candidate = (uniform(OBJECT_SPAWN_X), uniform(OBJECT_SPAWN_Y));
            for other in &objects[..index] {
                if distance_sq(candidate, *other) < min_sq {
                    continue 'layout;
                }
            }
            objects[index] = candidate;
        }
        break;
    }
    let clearance_sq = PLAYER_CLEARANCE * PLAYER_CLEARANCE;
    let player = loop {
        let candidate = (uniform(ARENA_X), uniform(ARENA_Y));
        if objects
            .iter()
            .all(|&object| distance_sq(candidate, object) >= clearance_sq)
        {
            break candidate;
        }
    };
    let player_f32 = [player.0 as f32, player.1 as f32];
    let target = loop {
        let candidate = [uniform(ARENA_X) as f32, uniform(ARENA_Y) as f32];
        if !reached(player_f32, candidate, success_radius) {
            break candidate;
        }
    };
    qpos[0] = player.0;
    qpos[1] = player.1;
    for (slot, object) in qpos[2..].chunks_exact_mut(2).zip(&objects) {
        slot[0] = object.0;
        slot[1] = object.1;
    }
    qvel.fill(0.0);
    goal.copy_from_slice(&target);
}

#[inline(always)]
fn distance_sq(a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (a.0 - b.0, a.1 - b.1);
    dx * dx + dy * dy
}

/// Starts episode `episode` of the env at `index` (batch index `env`) of a chunk.
fn start_episode(
    params: &KernelParams,
    columns: &mut Columns<'_>,
    index: usize,
    env: usize,
    episode: u32,
) {
    let key = episode_key(params.seed_key, env as u64, episode);
    let goal = &mut columns.goal[index * GOAL_LEN..(index + 1) * GOAL_LEN];
    let qpos = &mut columns.qpos[index * NQ..(index + 1) * NQ];
    let qvel = &mut columns.qvel[index * NV..(index + 1) * NV];
    if columns.ahead_episode[index] == episode {
        qpos.copy_from_slice(&columns.ahead_qpos[index * NQ..(index + 1) * NQ]);
        qvel.fill(0.0);
        goal.copy_from_slice(&columns.ahead_goal[index * GOAL_LEN..(index + 1) * GOAL_LEN]);
    } else {
        draw_episode(key, params.success_radius, qpos, qvel, goal);
    }
    let anti = anti_goal_of([goal[0], goal[1]]);
    columns.anti_goal[index * GOAL_LEN..(index + 1) * GOAL_LEN].copy_from_slice(&anti);
    columns.record.episode[index] = episode;
    columns.record.steps[index] = 0;
    columns.stream[index] = key.0;
    columns.won[index] = false;
}

fn reset_all(env: &mut ClevrPlay) {
    let params = env.params();
    env.lockstep_step = 0;
    let columns = env.batch.columns(env.kernel.arrays_mut());
    for_each_chunk(columns, 0, &|mut chunk, first| {
        for index in 0..chunk.record.steps.len() {
            start_episode(&params, &mut chunk, index, first + index, 0);
        }
        chunk.record.reward.fill(0.0);
        chunk.record.terminated.fill(false);
        chunk.record.truncated.fill(false);
    });
}

/// Writes one env's state row (`qpos` then `qvel`, as `f32`).
#[inline]
fn write_state_row(qpos: &[f64], qvel: &[f64], row: &mut [f32]) {
    for (slot, &value) in row.iter_mut().zip(qpos.iter().chain(qvel)) {
        *slot = value as f32;
    }
}

/// Saves the final state of every done env of the chunk (unless it was saved before the
/// adversary's move) and starts its next episode.
fn reset_done(params: &KernelParams, mut columns: Columns<'_>, first_env: usize) {
    let terminated = std::mem::take(&mut columns.record.terminated);
    let truncated = std::mem::take(&mut columns.record.truncated);
    for index in done_envs(terminated, truncated) {
        if !columns.won[index] {
            write_state_row(
                &columns.qpos[index * NQ..(index + 1) * NQ],
                &columns.qvel[index * NV..(index + 1) * NV],
                &mut columns.record.final_states[index * STATE_LEN..(index + 1) * STATE_LEN],
            );
        }
        let episode = columns.record.episode[index] + 1;
        start_episode(params, &mut columns, index, first_env + index, episode);
    }
}

// ---------------------------------------------------------------------------------------
// Step
// ---------------------------------------------------------------------------------------

#[inline(always)]
fn player_of(qpos: &[f64], index: usize) -> [f32; 2] {
    [qpos[index * NQ] as f32, qpos[index * NQ + 1] as f32]
}

/// Rewards, step counts, termination, truncation and auto-reset after the step's last
/// kernel call. `won` (set by [`after_agent`]) counts as success.
fn finish_step(params: &KernelParams, columns: Columns<'_>, first_env: usize) {
    let len = columns.record.steps.len();
    let mut any_done = false;
    for index in 0..len {
        let goal = [columns.goal[index * 2], columns.goal[index * 2 + 1]];
        let success = columns.won[index]
            | reached(player_of(columns.qpos, index), goal, params.success_radius);
        let steps = columns.record.steps[index] + 1;
        columns.record.steps[index] = steps;
        let cut = !success & (steps >= params.max_steps);
        columns.record.reward[index] = if success { 0.0 } else { -1.0 };
        columns.record.terminated[index] = success;
        columns.record.truncated[index] = cut;
        any_done |= success | cut;
    }
    if any_done {
        reset_done(params, columns, first_env);
    }
}

/// After the agent's move with an adversary: who won, their final states, and the
/// built-in adversary's actions (no move where the agent won).
fn after_agent(params: &KernelParams, columns: Columns<'_>, _first_env: usize) {
    let len = columns.record.steps.len();
    for index in 0..len {
        let goal = [columns.goal[index * 2], columns.goal[index * 2 + 1]];
        let player = player_of(columns.qpos, index);
        let won = reached(player, goal, params.success_radius);
        columns.won[index] = won;
        if won {
            write_state_row(
                &columns.qpos[index * NQ..(index + 1) * NQ],
                &columns.qvel[index * NV..(index + 1) * NV],
                &mut columns.record.final_states[index * STATE_LEN..(index + 1) * STATE_LEN],
            );
        }
        let action = match params.adversary {
            AdversaryKind::Random => {
                random_adversary_action(columns.stream[index], columns.record.steps[index])
            }
            AdversaryKind::Competent => {
                let target = [
                    columns.anti_goal[index * 2],
                    columns.anti_goal[index * 2 + 1],
                ];
                action_toward(
                    (columns.qpos[index * NQ], columns.qpos[index * NQ + 1]),
                    (target[0] as f64, target[1] as f64),
                )
            }
            // The policy's actions are written after this pass.
            _ => ZERO_ACTION,
        };
        columns.actions[index] = if won { NO_MOVE } else { action as i64 };
    }
}

/// The random adversary's action at agent step `step` (0-based) of the episode whose stream
/// key is `stream`: uniform over the 9 actions.
#[inline(always)]
pub fn random_adversary_action(stream: u64, step: u32) -> u32 {
    uniform_below(
        StreamKey(stream).draw(ADVERSARY_COUNTER_BASE + step as u64),
        NUM_ACTIONS as u64,
    ) as u32
}

/// The compass action whose direction best aligns with the way from `from` to `to` (the
/// first of equals), or the zero action when they coincide.
#[inline]
pub fn action_toward(from: (f64, f64), to: (f64, f64)) -> u32 {
    let (dx, dy) = (to.0 - from.0, to.1 - from.1);
    if dx * dx + dy * dy < 1e-12 {
        return ZERO_ACTION;
    }
    let mut best = 0;
    let mut best_dot = f64::NEG_INFINITY;
    for (action, &(ux, uy)) in ACTION_DIRECTIONS[..8].iter().enumerate() {
        let dot = ux * dx + uy * dy;
        if dot > best_dot {
            best = action as u32;
            best_dot = dot;
        }
    }
    best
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
        self.validate_actions(actions, "agent actions", None)?;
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
            slot.policy.save_state(out);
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
        super::restore_record(&mut self.batch.record, input)?;
        if let Some(slot) = &mut self.batch.policy {
            slot.policy.restore_state(input)?;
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
        if self.config.adversary != AdversaryKind::Policy {
            return Err(Error::parameter(
                "adversary",
                format!(
                    "{} was built with adversary `{}`; build it with adversary `policy` to \
                     install a policy",
                    self.spec.id, self.config.adversary
                ),
            ));
        }
        let n = self.num_envs;
        self.batch.policy = Some(PolicySlot {
            policy,
            states: vec![0.0; n * STATE_LEN],
            goals: vec![0.0; n * GOAL_LEN],
            active: vec![false; n],
            actions: vec![0; n],
        });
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

/// The greedy policy: the compass action toward the goal from the player's position. A
/// baseline for the agent, and, acting on the mirrored rows (goal = anti-goal), exactly the
/// competent adversary: the tests use it to check mirroring.
#[derive(Clone, Copy, Debug, Default)]
pub struct ScriptedGreedy;

impl ScriptedGreedy {
    /// One action per (state, goal) row pair.
    pub fn act_rows(&self, states: &[f32], goals: &[f32], actions: &mut [u32]) {
        for ((state, goal), action) in states
            .chunks_exact(STATE_LEN)
            .zip(goals.chunks_exact(GOAL_LEN))
            .zip(actions.iter_mut())
        {
            *action = action_toward(
                (state[0] as f64, state[1] as f64),
                (goal[0] as f64, goal[1] as f64),
            );
        }
    }
}

impl AdversaryPolicy<f32> for ScriptedGreedy {
    fn act(&mut self, batch: &MirroredBatch<'_, f32>, actions: &mut [u32]) -> Result<()> {
        self.act_rows(batch.states, batch.goals, actions);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_keep_their_distances() {
        let seed = StreamKey::new(&[3, STREAM_TAG]);
        let (mut qpos, mut qvel, mut goal) = ([0.0; NQ], [1.0; NV], [0.0f32; 2]);
        for env in 0..2000u64 {
            draw_episode(
                episode_key(seed, env, 0),
                0.1,
                &mut qpos,
                &mut qvel,
                &mut goal,
            );
            let point = |i: usize| (qpos[2 * i], qpos[2 * i + 1]);
            for i in 1..=NUM_OBJECTS {
                let (x, y) = point(i);
                assert!((-0.5..0.5).contains(&x) && (-0.3..0.5).contains(&y));
                assert!(distance_sq(point(0), point(i)).sqrt() >= PLAYER_CLEARANCE);
                for j in 1..i {
                    assert!(distance_sq(point(i), point(j)).sqrt() >= MIN_OBJECT_SEPARATION);
                }
            }
            assert!(qvel.iter().all(|&v| v == 0.0));
            assert!(!reached([qpos[0] as f32, qpos[1] as f32], goal, 0.1));
        }
    }

    #[test]
    fn anti_goal_is_the_farthest_corner() {
        assert_eq!(anti_goal_of([0.5, 0.6]), [-0.6, -0.3]);
        assert_eq!(anti_goal_of([-0.5, -0.2]), [0.6, 0.7]);
        // The farthest point of a box from any point of it is a corner: check by brute force.
        for goal in [[0.1f32, 0.3], [-0.59, 0.69], [0.0, 0.2]] {
            let anti = anti_goal_of(goal);
            let d = |p: [f32; 2]| (p[0] - goal[0]).hypot(p[1] - goal[1]);
            for x in [-0.6f32, 0.6] {
                for y in [-0.3f32, 0.7] {
                    assert!(d(anti) >= d([x, y]) - 1e-6, "{goal:?}: {anti:?} vs {x},{y}");
                }
            }
        }
    }

    #[test]
    fn action_toward_picks_the_aligned_direction() {
        assert_eq!(action_toward((0.0, 0.0), (0.0, 1.0)), 0);
        assert_eq!(action_toward((0.0, 0.0), (1.0, 1.1)), 1);
        assert_eq!(action_toward((0.0, 0.0), (-1.0, 0.1)), 6);
        assert_eq!(action_toward((0.2, 0.2), (0.2, 0.2)), ZERO_ACTION);
    }
}
