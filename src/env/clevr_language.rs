//! CLEVR-Play, high level (`clevr-play:language`): make a language goal true by choosing
//! which sphere to push and which way, each choice carried out by a low-level policy that
//! drives the player through two waypoints (`docs/envs.md`, "CLEVR-Play, high level"). The
//! scene, its physics and its resets are CLEVR-Play's ([`super::clevr_play`]); the goals are
//! the 80 triples of [`super::language`].
//!
//! | item | value |
//! |---|---|
//! | state row (`f32`, 25) | `[qpos_0..qpos_11, qvel_0..qvel_11, h]`: CLEVR-Play's state row, then the step's hindsight triple `h` (below) as its index |
//! | goal row (`f32`, 6) | `[t, w_0, .., w_4]`: a triple index `t`, then an 80-bit triple mask in five 16-bit words (`w_i` = bits `16i..16i+16`, exact in `f32`). The env's goals carry `t`'s own bit |
//! | achieved goal of a state | `[h, mask]`: the hindsight triple and the mask of every triple that holds in the state |
//! | reward | `compute_reward(achieved, desired)` = 0 if bit `desired[0]` is set in `achieved`'s mask (the desired triple holds), else -1 |
//! | actions | 40: `a = 8 i + d` pushes sphere `i` (red, blue, green, purple, cyan) along compass direction `d` (N, NE, E, SE, S, SW, W, NW) |
//! | one action | `low_level_steps` (default 25) CLEVR-Play moves of the low-level policy: first toward the waypoint behind the sphere, `c - 0.22 u_d` (`c` its current centre: sphere and player radii plus 4 cm), by way of a point beside it (`c + 0.3 n - 0.15 u_d`, `n` the perpendicular on the player's side) while the straight way passes within 0.2 m of `c`, until the player is within 0.1 m of it; then toward the waypoint through it, `c + push_distance u_d` (default 0.3 m, `c` where the sphere was when the player got behind it); all clamped to the arena |
//! | low-level policy | `low_level`: a CLEVR-Play snapshot (a greedy DQN trained to reach points), installed by the runner; absent, the scripted controller (below) |
//! | termination | the goal triple holds after the action |
//! | truncation | `max_steps` actions without success (default 5) |
//! | reset | CLEVR-Play's layout draw for the same (seed, env, episode); the goal uniform over the triples that do not hold in the start state |
//! | adversary | none |
//!
//! # Hindsight instruction relabelling
//!
//! A goal row carries a triple and a mask so that the replay buffer's hindsight machinery,
//! which relabels a transition with the achieved goal of a later state, relabels with
//! triples, unchanged: the network reads only `t` (one-hot, 80 floats, under either
//! encoding), and the reward of `[t, ..]` in a state is 0 exactly when triple `t` holds
//! there, whoever wrote the row. The one goal a state row offers is its hindsight triple
//! `h`, drawn by the env from the episode's stream when it writes the row: uniform over the
//! triples that hold now and did not hold at the episode's start (they became true in the
//! episode); where there are none, over the triples that hold now; where none holds, the
//! episode's goal. So the relabelled goals are the triples made true in the episode, and a
//! relabelled reward is 0 iff its triple holds in the next state (the tests check both).
//!
//! # The scripted controller
//!
//! Without a snapshot the waypoints are followed by a controller that needs no training:
//! each move it wants the velocity `v* = 3 (w - p)` (speed clamped to 0.6 m/s) toward the
//! waypoint `w` and takes the action (of the 9) whose velocity change brings the player's
//! velocity closest to `v*`. It is what the env's tests and the throughput benchmark use;
//! the `clevr-language` preset trains the low-level policy first and uses it instead.
//!
//! # Steps and cost
//!
//! One action is `low_level_steps` lockstep kernel calls with the interpreter attached
//! once, each preceded by one batched forward of the low-level policy over every env (the
//! low level's moves are batched like any policy's). Envs that already reached the second
//! waypoint keep being driven toward it, so every env of the batch runs the same number of
//! moves. The Rust passes run on the calling thread (a few microseconds for hundreds of
//! envs against the kernel's milliseconds); each env's work reads only its own columns and
//! streams, so results do not depend on the thread count.
//!
//! Allocation: every Rust buffer is sized at construction (a snapshot policy's on its
//! first call); `tests/allocations.rs` does not count this env yet.

use super::adversary::{AdversaryKind, AdversaryPolicy, MirroredBatch};
use super::clevr_play::{
    self, ACTION_DIRECTIONS, ARENA_X, ARENA_Y, ClevrPlayCodec, DEFAULT_SUCCESS_RADIUS, NUM_OBJECTS,
    OBJECT_RADIUS, PLAYER_RADIUS,
};
use super::encode::{Encoding, debug_check_rows};
use super::language::{self, NUM_TRIPLES, Triple, TripleMask};
use super::{BatchEnv, EncodedLen, EnvSpec, RowCodec, StepRecord, check_actions};
use crate::error::{Error, Result};
use crate::physics::{KernelConfig, NQ, NUM_ACTIONS, NV, PhysicsKernel};
use crate::rng::{StreamKey, episode_key, uniform_below};

/// The registry id.
pub const ID: &str = super::registry::CLEVR_LANGUAGE_ID;
/// CLEVR-Play's state row, then the hindsight triple.
pub const STATE_LEN: usize = clevr_play::STATE_LEN + 1;
/// Where the hindsight triple sits in a state row.
pub const HINDSIGHT: usize = clevr_play::STATE_LEN;
/// Mask words of a goal row.
pub const MASK_WORDS: usize = 5;
/// A triple index, then the mask.
pub const GOAL_LEN: usize = 1 + MASK_WORDS;
/// Compass directions of a push.
pub const NUM_DIRECTIONS: usize = 8;
/// Sphere x direction.
pub const NUM_PUSHES: usize = NUM_OBJECTS * NUM_DIRECTIONS;
/// Network input: the physics state (the hindsight triple is for relabelling only), then a
/// one-hot triple.
const OBSERVATION_LEN: usize = clevr_play::STATE_LEN;
/// The default step limit, in actions.
pub const DEFAULT_MAX_STEPS: u32 = 5;
/// The default number of low-level moves per action.
pub const DEFAULT_LOW_LEVEL_STEPS: u32 = 25;
/// The default distance past the sphere's centre of the second waypoint, metres.
pub const DEFAULT_PUSH_DISTANCE: f64 = 0.3;
/// How far behind the sphere's centre the first waypoint lies: the two radii and 4 cm.
pub const BEHIND_DISTANCE: f64 = OBJECT_RADIUS + PLAYER_RADIUS + 0.04;
/// The way to the first waypoint is blocked when it passes closer than this to the
/// sphere's centre (the radii 0.18 and 2 cm).
pub const BLOCKED_DISTANCE: f64 = OBJECT_RADIUS + PLAYER_RADIUS + 0.02;
/// The detour point beside the sphere: this far out along the perpendicular, and this far
/// back along the push (the way from there to the first waypoint clears the sphere).
const DETOUR_SIDE: f64 = 0.3;
const DETOUR_BACK: f64 = 0.15;
/// The scripted controller's gain (1/s) and speed limit (m/s, the kernels' clamp).
const CONTROL_GAIN: f64 = 3.0;
const MAX_SPEED: f64 = 0.6;

/// Stream counters: the goal draw and the hindsight picks lie above the layout's draws.
const GOAL_COUNTER: u64 = 1 << 41;
const HINDSIGHT_COUNTER_BASE: u64 = 1 << 42;
/// Distinguishes the high level's streams from other envs' for the same (seed, env,
/// episode); layouts use the stream's first counters ([`clevr_play::draw_episode`]).
const STREAM_TAG: u64 = 0x1A96_0A15;

// ---------------------------------------------------------------------------------------
// Config and spec
// ---------------------------------------------------------------------------------------

/// Parameters of a `clevr-play:language` batch.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClevrLanguageConfig {
    /// Step limit in actions; `None` means [`DEFAULT_MAX_STEPS`].
    pub max_steps: Option<u32>,
    /// Low-level moves per action.
    pub low_level_steps: u32,
    /// How far past the sphere's centre the second waypoint lies, metres.
    pub push_distance: f64,
    /// Whether a policy is installed for the low level ([`ClevrLanguage::set_low_level`]);
    /// false: the scripted controller.
    pub low_level_policy: bool,
    /// Which physics kernel steps the scene.
    pub kernel: KernelConfig,
}

impl Default for ClevrLanguageConfig {
    fn default() -> Self {
        ClevrLanguageConfig {
            max_steps: None,
            low_level_steps: DEFAULT_LOW_LEVEL_STEPS,
            push_distance: DEFAULT_PUSH_DISTANCE,
            low_level_policy: false,
            kernel: KernelConfig::default(),
        }
    }
}

impl ClevrLanguageConfig {
    pub fn max_steps(&self) -> u32 {
        self.max_steps.unwrap_or(DEFAULT_MAX_STEPS)
    }

    pub fn validate(&self) -> Result<()> {
        if self.max_steps == Some(0) {
            return Err(Error::parameter(
                "clevr-play:language max_steps",
                "max_steps = 0 would truncate every episode before it starts; use >= 1",
            ));
        }
        if self.low_level_steps == 0 {
            return Err(Error::parameter(
                "clevr-play:language low_level_steps",
                "0 low-level moves per action would never move the player; use >= 1 (the \
                 default is 25)",
            ));
        }
        if !(self.push_distance > 0.0 && self.push_distance <= 1.0) {
            return Err(Error::parameter(
                "clevr-play:language push_distance",
                format!(
                    "{} m; it must be in (0, 1] (the default is 0.3)",
                    self.push_distance
                ),
            ));
        }
        Ok(())
    }

    /// The spec this config declares, without building a kernel.
    pub fn spec(&self) -> EnvSpec {
        let lens = EncodedLen {
            observation: OBSERVATION_LEN,
            goal: NUM_TRIPLES,
        };
        EnvSpec {
            id: ID.into(),
            state_len: STATE_LEN,
            goal_len: GOAL_LEN,
            dtype: "float32",
            num_actions: NUM_PUSHES,
            max_steps: self.max_steps(),
            one_hot: lens,
            raw: lens,
            adversary: AdversaryKind::None,
            // Physics state and the goal's f32 words: no bound to declare.
            state_bounds: vec![(f32::NEG_INFINITY, f32::INFINITY); STATE_LEN],
            goal_bounds: vec![(f32::NEG_INFINITY, f32::INFINITY); GOAL_LEN],
        }
    }
}

/// The sphere and compass direction of action `action` (`8 i + d`).
pub fn push_of(action: u32) -> (usize, usize) {
    let action = action as usize;
    (action / NUM_DIRECTIONS, action % NUM_DIRECTIONS)
}

/// The two waypoints of pushing a sphere centred at `centre` along compass direction
/// `direction`: behind it, then through it, each clamped to the arena.
pub fn waypoints(centre: (f64, f64), direction: usize, push_distance: f64) -> [[f32; 2]; 2] {
    let (ux, uy) = ACTION_DIRECTIONS[direction];
    let clamp = |x: f64, y: f64| {
        [
            x.clamp(ARENA_X.0, ARENA_X.1) as f32,
            y.clamp(ARENA_Y.0, ARENA_Y.1) as f32,
        ]
    };
    [
        clamp(
            centre.0 - BEHIND_DISTANCE * ux,
            centre.1 - BEHIND_DISTANCE * uy,
        ),
        clamp(centre.0 + push_distance * ux, centre.1 + push_distance * uy),
    ]
}

/// Where a player at `player` heads for while it makes for the waypoint behind a sphere at
/// `centre` pushed along `direction`: that waypoint, or the detour point beside the sphere
/// on the player's side while the straight way passes within [`BLOCKED_DISTANCE`] of the
/// centre. Clamped to the arena.
pub fn approach_point(player: (f64, f64), centre: (f64, f64), direction: usize) -> [f32; 2] {
    let (ux, uy) = ACTION_DIRECTIONS[direction];
    let behind = (
        centre.0 - BEHIND_DISTANCE * ux,
        centre.1 - BEHIND_DISTANCE * uy,
    );
    let target = if segment_distance(player, behind, centre) < BLOCKED_DISTANCE {
        // The perpendicular (-u_y, u_x), flipped to the player's side.
        let side = (player.0 - centre.0) * -uy + (player.1 - centre.1) * ux;
        let sign = if side < 0.0 { -1.0 } else { 1.0 };
        (
            centre.0 - sign * DETOUR_SIDE * uy - DETOUR_BACK * ux,
            centre.1 + sign * DETOUR_SIDE * ux - DETOUR_BACK * uy,
        )
    } else {
        behind
    };
    [
        target.0.clamp(ARENA_X.0, ARENA_X.1) as f32,
        target.1.clamp(ARENA_Y.0, ARENA_Y.1) as f32,
    ]
}

/// The distance from `point` to the segment from `a` to `b`.
fn segment_distance(a: (f64, f64), b: (f64, f64), point: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let length_sq = dx * dx + dy * dy;
    let t = if length_sq > 0.0 {
        (((point.0 - a.0) * dx + (point.1 - a.1) * dy) / length_sq).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (point.0 - a.0 - t * dx).hypot(point.1 - a.1 - t * dy)
}

/// The scripted controller's move for a player at `position` with velocity `velocity`
/// heading for `waypoint` (see the module doc).
pub fn scripted_action(position: (f64, f64), velocity: (f64, f64), waypoint: [f32; 2]) -> u32 {
    let (mut wx, mut wy) = (
        CONTROL_GAIN * (waypoint[0] as f64 - position.0),
        CONTROL_GAIN * (waypoint[1] as f64 - position.1),
    );
    let speed = (wx * wx + wy * wy).sqrt();
    if speed > MAX_SPEED {
        (wx, wy) = (wx * MAX_SPEED / speed, wy * MAX_SPEED / speed);
    }
    let mut best = (clevr_play::ZERO_ACTION, f64::INFINITY);
    for (action, &(ux, uy)) in ACTION_DIRECTIONS.iter().enumerate() {
        let (mut vx, mut vy) = (
            velocity.0 + crate::physics::DV * ux,
            velocity.1 + crate::physics::DV * uy,
        );
        let speed = (vx * vx + vy * vy).sqrt();
        if speed > MAX_SPEED {
            (vx, vy) = (vx * MAX_SPEED / speed, vy * MAX_SPEED / speed);
        }
        let error = (vx - wx).powi(2) + (vy - wy).powi(2);
        if error < best.1 {
            best = (action as u32, error);
        }
    }
    best.0
}

// ---------------------------------------------------------------------------------------
// Codec: pure functions over compact rows
// ---------------------------------------------------------------------------------------

/// Encodes, relabels and rewards `clevr-play:language` rows.
#[derive(Clone, Debug, Default)]
pub struct ClevrLanguageCodec;

/// A mask's five 16-bit words, as a goal row stores them.
pub fn mask_words(mask: TripleMask) -> [f32; MASK_WORDS] {
    std::array::from_fn(|word| ((mask.0 >> (16 * word)) & 0xFFFF) as f32)
}

/// The mask of a goal row's five words (inverse of [`mask_words`]).
pub fn mask_of_words(words: &[f32]) -> TripleMask {
    let bits = words
        .iter()
        .enumerate()
        .fold(0u128, |bits, (word, &value)| {
            bits | ((value as u128) & 0xFFFF) << (16 * word)
        });
    TripleMask(bits & TripleMask::FULL.0)
}

/// The goal row of triple `triple` with `mask`.
fn write_goal_row(triple: Triple, mask: TripleMask, row: &mut [f32]) {
    row[0] = triple.index() as f32;
    row[1..].copy_from_slice(&mask_words(mask));
}

/// The triple index of a goal row, `None` where it is no triple.
#[inline]
fn triple_of_row(row: &[f32]) -> Option<usize> {
    let value = row[0];
    (value >= 0.0 && value < NUM_TRIPLES as f32 && value.fract() == 0.0).then_some(value as usize)
}

impl RowCodec<f32> for ClevrLanguageCodec {
    fn state_len(&self) -> usize {
        STATE_LEN
    }

    fn goal_len(&self) -> usize {
        GOAL_LEN
    }

    fn encoded_len(&self, _encoding: Encoding) -> EncodedLen {
        EncodedLen {
            observation: OBSERVATION_LEN,
            goal: NUM_TRIPLES,
        }
    }

    fn encode(&self, states: &[f32], goals: &[f32], _encoding: Encoding, out: &mut [f32]) {
        debug_check_rows(states.len(), STATE_LEN, goals.len(), GOAL_LEN);
        let rows = states
            .chunks_exact(STATE_LEN)
            .zip(goals.chunks_exact(GOAL_LEN))
            .zip(out.chunks_exact_mut(OBSERVATION_LEN + NUM_TRIPLES));
        for ((state, goal), input) in rows {
            input[..OBSERVATION_LEN].copy_from_slice(&state[..OBSERVATION_LEN]);
            let one_hot = &mut input[OBSERVATION_LEN..];
            one_hot.fill(0.0);
            if let Some(triple) = triple_of_row(goal) {
                one_hot[triple] = 1.0;
            }
        }
    }

    fn achieved_goals(&self, states: &[f32], out: &mut [f32]) {
        for (state, goal) in states
            .chunks_exact(STATE_LEN)
            .zip(out.chunks_exact_mut(GOAL_LEN))
        {
            goal[0] = state[HINDSIGHT];
            goal[1..].copy_from_slice(&mask_words(language::row_mask(state)));
        }
    }

    fn compute_reward(&self, achieved: &[f32], desired: &[f32], out: &mut [f32]) {
        for ((a, d), reward) in achieved
            .chunks_exact(GOAL_LEN)
            .zip(desired.chunks_exact(GOAL_LEN))
            .zip(out.iter_mut())
        {
            let holds =
                triple_of_row(d).is_some_and(|triple| mask_of_words(&a[1..]).0 >> triple & 1 == 1);
            *reward = if holds { 0.0 } else { -1.0 };
        }
    }
}

// ---------------------------------------------------------------------------------------
// State columns
// ---------------------------------------------------------------------------------------

/// A batch of `clevr-play:language` envs: the kernel's `qpos`/`qvel` arrays, then Rust
/// columns with one entry per env.
pub struct ClevrLanguage {
    config: ClevrLanguageConfig,
    spec: EnvSpec,
    codec: ClevrLanguageCodec,
    low_codec: ClevrPlayCodec,
    num_envs: usize,
    seed: u64,
    lockstep_step: u64,
    kernel: PhysicsKernel,
    /// The goal triple per env.
    goal: Vec<Triple>,
    /// The triples that held at the episode's start.
    start_mask: Vec<TripleMask>,
    /// The hindsight triple of each env's current state row.
    hindsight: Vec<Triple>,
    /// Stream key of each env's current episode (the high level's own).
    stream: Vec<u64>,
    record: StepRecord<f32>,
    /// This action's sphere and direction per env, which waypoint the player is heading
    /// for (0: behind the sphere, 1: through it) and, in phase 1, the waypoint through it.
    push: Vec<(u8, u8)>,
    phase: Vec<u8>,
    through: Vec<[f32; 2]>,
    /// The low level's rows: CLEVR-Play state rows and waypoint goals.
    low_states: Vec<f32>,
    low_goals: Vec<f32>,
    low_active: Vec<bool>,
    low_actions: Vec<u32>,
    low_level: Option<Box<dyn AdversaryPolicy<f32>>>,
}

impl ClevrLanguage {
    /// Builds the kernel and a batch of `num_envs` envs, and resets it with seed 0.
    pub fn new(config: ClevrLanguageConfig, num_envs: usize) -> Result<Self> {
        config.validate()?;
        super::registry::check_num_envs(num_envs, 8 * (2 * NQ + NV + 4) + 4 * 64 + 96)?;
        let kernel = PhysicsKernel::new(&config.kernel, num_envs)?;
        let first = Triple::ALL[0];
        let mut env = ClevrLanguage {
            spec: config.spec(),
            codec: ClevrLanguageCodec,
            low_codec: ClevrPlayCodec::new(DEFAULT_SUCCESS_RADIUS),
            num_envs,
            seed: 0,
            lockstep_step: 0,
            kernel,
            goal: vec![first; num_envs],
            start_mask: vec![TripleMask::EMPTY; num_envs],
            hindsight: vec![first; num_envs],
            stream: vec![0; num_envs],
            record: StepRecord::new(num_envs, STATE_LEN),
            push: vec![(0, 0); num_envs],
            phase: vec![0; num_envs],
            through: vec![[0.0; 2]; num_envs],
            low_states: vec![0.0; num_envs * clevr_play::STATE_LEN],
            low_goals: vec![0.0; num_envs * clevr_play::GOAL_LEN],
            low_active: vec![true; num_envs],
            low_actions: vec![0; num_envs],
            low_level: None,
            config,
        };
        env.reset(0);
        Ok(env)
    }

    pub fn config(&self) -> &ClevrLanguageConfig {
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

    /// The goal triple of every env.
    pub fn goal_triples(&self) -> &[Triple] {
        &self.goal
    }

    /// Installs the low-level policy: it acts on CLEVR-Play rows (state, waypoint goal) and
    /// answers one of CLEVR-Play's 9 moves per env. Only a batch whose config says
    /// `low_level_policy` takes one (the scripted controller needs none).
    pub fn set_low_level(&mut self, policy: Box<dyn AdversaryPolicy<f32>>) -> Result<()> {
        if !self.config.low_level_policy {
            return Err(Error::Message(format!(
                "{}: this batch drives the low level with the scripted controller; build it \
                 with a low_level snapshot to install a policy",
                self.spec.id
            )));
        }
        self.low_level = Some(policy);
        Ok(())
    }

    fn seed_key(&self) -> StreamKey {
        StreamKey::new(&[self.seed, STREAM_TAG])
    }

    /// Starts episode `episode` of env `env`: CLEVR-Play's layout for the same (seed, env,
    /// episode), a goal that does not hold yet, and its hindsight triple.
    fn start_episode(&mut self, env: usize, episode: u32) {
        let key = episode_key(self.seed_key(), env as u64, episode);
        let arrays = self.kernel.arrays_mut();
        let mut point = [0.0f32; 2];
        let qpos = &mut arrays.qpos[env * NQ..(env + 1) * NQ];
        clevr_play::draw_episode(
            key,
            DEFAULT_SUCCESS_RADIUS,
            qpos,
            &mut arrays.qvel[env * NV..(env + 1) * NV],
            &mut point,
        );
        let mask = mask_of_qpos(qpos);
        let open = !mask;
        let pick = uniform_below(key.draw(GOAL_COUNTER), open.len() as u64) as usize;
        self.goal[env] = nth_triple(open, pick).unwrap_or(Triple::ALL[0]);
        self.start_mask[env] = mask;
        self.stream[env] = key.0;
        self.record.episode[env] = episode;
        self.record.steps[env] = 0;
        self.hindsight[env] = pick_hindsight(key.0, 0, mask, mask, self.goal[env]);
    }

    fn validate_actions(&self, actions: &[u32]) -> Result<()> {
        Error::check_len("agent actions", self.num_envs, actions.len())?;
        check_actions(actions, NUM_PUSHES, None, || {
            format!("{} (agent actions)", ID)
        })
    }

    /// The low level's moves for every env into `low_actions`: waypoint goals from the
    /// phase (advanced where the first waypoint is reached), then the scripted controller
    /// or one batched forward of the policy.
    fn low_level_moves(&mut self) -> Result<()> {
        let (qpos, qvel) = (self.kernel.qpos(), self.kernel.qvel());
        for env in 0..self.num_envs {
            let player = (qpos[env * NQ], qpos[env * NQ + 1]);
            let (sphere, direction) = (self.push[env].0 as usize, self.push[env].1 as usize);
            let offset = env * NQ + 2 + 2 * sphere;
            let centre = (qpos[offset], qpos[offset + 1]);
            if self.phase[env] == 0 {
                let [behind, through] = waypoints(centre, direction, self.config.push_distance);
                let at = [player.0 as f32, player.1 as f32];
                if clevr_play::reached(at, behind, DEFAULT_SUCCESS_RADIUS) {
                    self.phase[env] = 1;
                    self.through[env] = through;
                }
            }
            let waypoint = if self.phase[env] == 0 {
                approach_point(player, centre, direction)
            } else {
                self.through[env]
            };
            self.low_goals[env * 2..env * 2 + 2].copy_from_slice(&waypoint);
        }
        let Some(policy) = &mut self.low_level else {
            for env in 0..self.num_envs {
                let goal = [self.low_goals[env * 2], self.low_goals[env * 2 + 1]];
                self.low_actions[env] = scripted_action(
                    (qpos[env * NQ], qpos[env * NQ + 1]),
                    (qvel[env * NV], qvel[env * NV + 1]),
                    goal,
                );
            }
            return Ok(());
        };
        for env in 0..self.num_envs {
            let row = &mut self.low_states
                [env * clevr_play::STATE_LEN..(env + 1) * clevr_play::STATE_LEN];
            let values = qpos[env * NQ..(env + 1) * NQ]
                .iter()
                .chain(&qvel[env * NV..(env + 1) * NV]);
            for (slot, &value) in row.iter_mut().zip(values) {
                *slot = value as f32;
            }
        }
        let batch = MirroredBatch {
            states: &self.low_states,
            goals: &self.low_goals,
            active: &self.low_active,
            episodes: &self.record.episode,
            codec: &self.low_codec,
        };
        policy.act(&batch, &mut self.low_actions)?;
        check_actions(&self.low_actions, NUM_ACTIONS, None, || {
            format!("{ID} (low-level policy actions)")
        })
    }

    /// One action of every env: waypoints, `low_level_steps` low-level moves, then
    /// rewards, bookkeeping and auto-reset.
    fn step_batch(&mut self, actions: &[u32]) -> Result<()> {
        for (push, &action) in self.push.iter_mut().zip(actions) {
            let (sphere, direction) = push_of(action);
            *push = (sphere as u8, direction as u8);
        }
        self.phase.fill(0);
        for _ in 0..self.config.low_level_steps {
            self.low_level_moves()?;
            let step = self.lockstep_step;
            let low_actions = &self.low_actions;
            self.kernel.attached(|kernel| -> Result<()> {
                kernel.detached(|arrays| {
                    for (slot, &action) in arrays.actions.iter_mut().zip(low_actions) {
                        *slot = action as i64;
                    }
                });
                kernel.step_alone(step)
            })?;
            self.lockstep_step += 1;
        }
        self.finish_step();
        Ok(())
    }

    /// Rewards, counters, hindsight triples, termination, truncation and auto-reset.
    fn finish_step(&mut self) {
        let max_steps = self.spec.max_steps;
        for env in 0..self.num_envs {
            let mask = mask_of_qpos(&self.kernel.qpos()[env * NQ..(env + 1) * NQ]);
            let success = mask.contains(self.goal[env]);
            let steps = self.record.steps[env] + 1;
            self.record.steps[env] = steps;
            let cut = !success && steps >= max_steps;
            self.record.reward[env] = if success { 0.0 } else { -1.0 };
            self.record.terminated[env] = success;
            self.record.truncated[env] = cut;
            self.hindsight[env] = pick_hindsight(
                self.stream[env],
                steps,
                mask,
                self.start_mask[env],
                self.goal[env],
            );
            if success || cut {
                let (qpos, qvel) = (self.kernel.qpos(), self.kernel.qvel());
                write_state_row(
                    qpos,
                    qvel,
                    self.hindsight[env],
                    env,
                    &mut self.record.final_states[env * STATE_LEN..(env + 1) * STATE_LEN],
                );
                let episode = self.record.episode[env] + 1;
                self.start_episode(env, episode);
            }
        }
    }
}

/// The triples that hold in one env's positions, evaluated on the `f32` values its state
/// row holds (so the env and [`ClevrLanguageCodec::achieved_goals`] agree at every
/// boundary).
fn mask_of_qpos(qpos: &[f64]) -> TripleMask {
    let row: [f32; NQ] = std::array::from_fn(|index| qpos[index] as f32);
    language::row_mask(&row)
}

/// The `n`-th triple (0-based, in index order) of `mask`.
fn nth_triple(mask: TripleMask, n: usize) -> Option<Triple> {
    let mut bits = mask.0;
    for _ in 0..n {
        bits &= bits.wrapping_sub(1);
    }
    (bits != 0).then(|| Triple::ALL[bits.trailing_zeros() as usize])
}

/// The hindsight triple of the state after `step` actions of the episode of stream
/// `stream` (see the module doc).
fn pick_hindsight(
    stream: u64,
    step: u32,
    mask: TripleMask,
    start_mask: TripleMask,
    goal: Triple,
) -> Triple {
    let new = TripleMask::became_true(start_mask, mask);
    let from = if !new.is_empty() { new } else { mask };
    if from.is_empty() {
        return goal;
    }
    let draw = StreamKey(stream).draw(HINDSIGHT_COUNTER_BASE + step as u64);
    nth_triple(from, uniform_below(draw, from.len() as u64) as usize).unwrap_or(goal)
}

/// Env `env`'s state row: CLEVR-Play's row, then the hindsight triple.
fn write_state_row(qpos: &[f64], qvel: &[f64], hindsight: Triple, env: usize, row: &mut [f32]) {
    let values = qpos[env * NQ..(env + 1) * NQ]
        .iter()
        .chain(&qvel[env * NV..(env + 1) * NV]);
    for (slot, &value) in row.iter_mut().zip(values) {
        *slot = value as f32;
    }
    row[HINDSIGHT] = hindsight.index() as f32;
}

impl BatchEnv for ClevrLanguage {
    type Element = f32;
    type Codec = ClevrLanguageCodec;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.num_envs
    }

    fn codec(&self) -> &ClevrLanguageCodec {
        &self.codec
    }

    fn reset(&mut self, seed: u64) {
        self.seed = seed;
        self.lockstep_step = 0;
        for env in 0..self.num_envs {
            self.start_episode(env, 0);
        }
        self.record.reward.fill(0.0);
        self.record.terminated.fill(false);
        self.record.truncated.fill(false);
    }

    fn step(&mut self, actions: &[u32]) -> Result<()> {
        self.validate_actions(actions)?;
        if self.config.low_level_policy && self.low_level.is_none() {
            return Err(Error::Message(format!(
                "{ID}: the config names a low-level snapshot, and no policy is installed; \
                 build the env through igoal's runner (experiment, trainer, py) or call \
                 set_low_level"
            )));
        }
        self.step_batch(actions)
    }

    fn record(&self) -> &StepRecord<f32> {
        &self.record
    }

    fn write_states(&self, out: &mut [f32]) {
        let (qpos, qvel) = (self.kernel.qpos(), self.kernel.qvel());
        for (env, row) in out.chunks_exact_mut(STATE_LEN).enumerate() {
            write_state_row(qpos, qvel, self.hindsight[env], env, row);
        }
    }

    fn write_goals(&self, out: &mut [f32]) {
        for (row, &triple) in out.chunks_exact_mut(GOAL_LEN).zip(&self.goal) {
            write_goal_row(triple, triple.bit(), row);
        }
    }

    fn set_adversary_policy(&mut self, _policy: Box<dyn AdversaryPolicy<f32>>) -> Result<()> {
        Err(Error::Message(format!(
            "{ID} has no adversary slot; its low-level policy is installed with set_low_level"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_words_round_trip() {
        for bits in [
            0u128,
            1,
            1 << 79,
            TripleMask::FULL.0,
            0xDEAD_BEEF_1234_5678_9ABC,
        ] {
            let mask = TripleMask(bits & TripleMask::FULL.0);
            assert_eq!(mask_of_words(&mask_words(mask)), mask);
        }
    }

    #[test]
    fn nth_triple_walks_the_set_bits_in_order() {
        let mask: TripleMask = [Triple::ALL[3], Triple::ALL[40], Triple::ALL[79]]
            .into_iter()
            .collect();
        assert_eq!(nth_triple(mask, 0), Some(Triple::ALL[3]));
        assert_eq!(nth_triple(mask, 2), Some(Triple::ALL[79]));
        assert_eq!(nth_triple(mask, 3), None);
    }

    #[test]
    fn waypoints_lie_behind_then_past_the_sphere() {
        // East (d = 2): behind is west of the centre, through is east.
        let [behind, through] = waypoints((0.0, 0.2), 2, 0.3);
        assert!((behind[0] as f64 + BEHIND_DISTANCE).abs() < 1e-6 && behind[1] == 0.2);
        assert!((through[0] - 0.3).abs() < 1e-6 && through[1] == 0.2);
        // Near a wall both are clamped into the arena.
        let [_, through] = waypoints((0.5, 0.6), 0, 0.3);
        assert_eq!(through[1], ARENA_Y.1 as f32);
    }

    #[test]
    fn the_approach_goes_around_a_sphere_in_the_way() {
        // Pushing a sphere at the origin east from its east side: the way west to the
        // waypoint behind it is blocked, so the player heads for the point beside it, on
        // its own side (north here), and from there straight for the waypoint.
        let side = approach_point((0.4, 0.05), (0.0, 0.0), 2);
        assert!(side[1] > 0.2 && side[0] < 0.0, "{side:?}");
        let south = approach_point((0.4, -0.05), (0.0, 0.0), 2);
        assert!(south[1] < -0.2, "{south:?}");
        let clear = approach_point((side[0] as f64, side[1] as f64), (0.0, 0.0), 2);
        assert!((clear[0] as f64 + BEHIND_DISTANCE).abs() < 1e-6 && clear[1] == 0.0);
        // From behind already: straight there.
        let straight = approach_point((-0.5, 0.0), (0.0, 0.0), 2);
        assert_eq!(straight, clear);
    }

    #[test]
    fn the_scripted_controller_accelerates_toward_the_waypoint() {
        assert_eq!(scripted_action((0.0, 0.0), (0.0, 0.0), [0.5, 0.0]), 2);
        assert_eq!(scripted_action((0.0, 0.0), (0.0, 0.0), [0.0, -0.5]), 4);
        // Moving fast toward a close waypoint: brake (accelerate the other way).
        assert_eq!(scripted_action((0.0, 0.0), (0.6, 0.0), [0.02, 0.0]), 6);
    }
}
