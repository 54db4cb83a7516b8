//! CLEVR-Play's Rust passes between the physics kernel's calls: episode draws (and the
//! draw-ahead beside the kernel call), resets, rewards and step bookkeeping, and the
//! built-in adversaries' actions.

use std::sync::atomic::{AtomicBool, Ordering};

use super::{
    ACTION_DIRECTIONS, ADVERSARY_COUNTER_BASE, ARENA_X, ARENA_Y, ClevrPlay, GOAL_LEN,
    MIN_OBJECT_SEPARATION, NO_MOVE, NUM_OBJECTS, OBJECT_SPAWN_X, OBJECT_SPAWN_Y, PLAYER_CLEARANCE,
    STATE_LEN, ZERO_ACTION, reached,
};
use crate::env::StepSlices;
use crate::env::adversary::AdversaryKind;
use crate::env::parallel::{SplitColumns, done_envs, for_each_chunk, split_column};
use crate::physics::{NQ, NUM_ACTIONS, NV};
use crate::rng::{StreamKey, episode_key, uniform_below};

/// Each env's next episode start, drawn ahead of time: a layout is a function of (seed,
/// env, episode) only, and drawing one (a few hundred rejected candidates) costs several
/// microseconds. Drawn on the rayon pool while the stepping thread waits for the kernel (on
/// a GPU, tens of milliseconds per step with idle CPU cores), an auto-reset is then a copy.
pub(super) struct Ahead {
    /// Positions of the next episode's start, `N x NQ` (its velocities are zero).
    pub(super) qpos: Vec<f64>,
    /// The next episode's goal, `N x 2`.
    pub(super) goal: Vec<f32>,
    /// Which episode each row holds; [`Ahead::NONE`] where none.
    pub(super) episode: Vec<u32>,
}

impl Ahead {
    pub(super) const NONE: u32 = u32::MAX;

    pub(super) fn new(num_envs: usize) -> Self {
        Ahead {
            qpos: vec![0.0; num_envs * NQ],
            goal: vec![0.0; num_envs * GOAL_LEN],
            episode: vec![Self::NONE; num_envs],
        }
    }
}

/// The rows of [`Ahead`] for a contiguous range of envs, with their current episodes.
pub(super) struct AheadColumns<'a> {
    pub(super) qpos: &'a mut [f64],
    pub(super) goal: &'a mut [f32],
    pub(super) episode: &'a mut [u32],
    pub(super) current: &'a [u32],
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
pub(super) fn draw_ahead(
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

/// Everything a pass reads but does not write.
#[derive(Clone, Copy)]
pub(super) struct KernelParams {
    pub(super) max_steps: u32,
    pub(super) success_radius: f32,
    pub(super) seed_key: StreamKey,
    pub(super) adversary: AdversaryKind,
}

/// Mutable column slices of a contiguous range of envs.
pub(super) struct Columns<'a> {
    pub(super) qpos: &'a mut [f64],
    pub(super) qvel: &'a mut [f64],
    /// The kernel's action vector: what its next call applies.
    pub(super) actions: &'a mut [i64],
    pub(super) goal: &'a mut [f32],
    pub(super) anti_goal: &'a mut [f32],
    pub(super) stream: &'a mut [u64],
    pub(super) record: StepSlices<'a, f32>,
    pub(super) won: &'a mut [bool],
    /// [`Ahead`]'s rows, read by auto-resets.
    pub(super) ahead_qpos: &'a [f64],
    pub(super) ahead_goal: &'a [f32],
    pub(super) ahead_episode: &'a [u32],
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

pub(super) fn reset_all(env: &mut ClevrPlay) {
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
pub(super) fn write_state_row(qpos: &[f64], qvel: &[f64], row: &mut [f32]) {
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
pub(super) fn finish_step(params: &KernelParams, columns: Columns<'_>, first_env: usize) {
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
pub(super) fn after_agent(params: &KernelParams, columns: Columns<'_>, _first_env: usize) {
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

#[cfg(test)]
mod tests {
    use super::super::STREAM_TAG;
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
