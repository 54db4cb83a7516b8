//! DigitFlip's step and reset kernels over the packed columns of a batch: the general path
//! (`step_chunk`, any word count) and the vectorised one-word path (`step_one_word`), which
//! draw identical episodes.

use super::packing::{Packing, Word};
use super::{ADVERSARY_COUNTER_BASE, DigitFlip, Words, with_words};
use crate::env::StepSlices;
use crate::env::adversary::{AdversaryKind, AntiGoal, Pass};
use crate::env::parallel::{SplitColumns, done_envs, for_each_chunk, split_column, split_inputs};
use crate::rng::{Fraction, StreamKey, episode_key};

/// Everything the kernel reads but does not write.
#[derive(Clone, Copy)]
pub(super) struct KernelParams {
    pub(super) packing: Packing,
    pub(super) max_steps: u32,
    /// Key of the current seed; episode streams derive from it.
    pub(super) seed_key: StreamKey,
    /// Whether resets compute the anti-goal (competent and policy adversaries).
    pub(super) needs_anti_goal: bool,
    pub(super) adversary: AdversaryKind,
    pub(super) anti_goal: AntiGoal,
    pub(super) state_len: usize,
}

/// Mutable column slices of a contiguous range of envs, plus the actions they consume.
pub(super) struct Columns<'a, W> {
    pub(super) words: usize,
    pub(super) state_len: usize,
    pub(super) digits: &'a mut [W],
    pub(super) goal: &'a mut [W],
    pub(super) anti_goal: &'a mut [W],
    pub(super) cursor: &'a mut [u32],
    pub(super) adversary_cursor: &'a mut [u32],
    pub(super) stream: &'a mut [u64],
    pub(super) record: StepSlices<'a, u8>,
    pub(super) actions: &'a [u32],
    pub(super) adversary_actions: &'a [u32],
}

impl<W: Word> SplitColumns for Columns<'_, W> {
    fn num_envs(&self) -> usize {
        self.cursor.len()
    }

    fn split_at(self, mid: usize) -> (Self, Self) {
        let w = self.words;
        let (digits_l, digits_r) = split_column(self.digits, mid, w);
        let (goal_l, goal_r) = split_column(self.goal, mid, w);
        let (anti_l, anti_r) = split_column(self.anti_goal, mid, w);
        let (cursor_l, cursor_r) = self.cursor.split_at_mut(mid);
        let (adv_l, adv_r) = self.adversary_cursor.split_at_mut(mid);
        let (stream_l, stream_r) = self.stream.split_at_mut(mid);
        let (record_l, record_r) = self.record.split_at(mid);
        let (actions_l, actions_r) = split_inputs(self.actions, mid);
        let (adv_actions_l, adv_actions_r) = split_inputs(self.adversary_actions, mid);
        (
            Columns {
                words: w,
                state_len: self.state_len,
                digits: digits_l,
                goal: goal_l,
                anti_goal: anti_l,
                cursor: cursor_l,
                adversary_cursor: adv_l,
                stream: stream_l,
                record: record_l,
                actions: actions_l,
                adversary_actions: adv_actions_l,
            },
            Columns {
                words: w,
                state_len: self.state_len,
                digits: digits_r,
                goal: goal_r,
                anti_goal: anti_r,
                cursor: cursor_r,
                adversary_cursor: adv_r,
                stream: stream_r,
                record: record_r,
                actions: actions_r,
                adversary_actions: adv_actions_r,
            },
        )
    }
}

/// The kernel's view of `$env`'s columns, with `$packed` its packed columns (borrowed
/// alongside the other fields).
macro_rules! columns {
    ($env:expr, $packed:expr, $actions:expr, $adversary_actions:expr) => {
        Columns {
            words: $env.packing.words,
            state_len: $env.codec.state_len(),
            digits: &mut $packed.digits,
            goal: &mut $packed.goal,
            anti_goal: &mut $packed.anti_goal,
            cursor: &mut $env.cursor,
            adversary_cursor: &mut $env.adversary_cursor,
            stream: &mut $env.stream,
            record: $env.record.slices(),
            actions: $actions,
            adversary_actions: $adversary_actions,
        }
    };
}
pub(super) use columns;

// ---------------------------------------------------------------------------------------
// Reset
// ---------------------------------------------------------------------------------------

/// The competent adversary's target digit for goal digit `goal`.
#[inline]
pub(super) fn anti_goal_digit(goal: u64, values: u64, anti_goal: AntiGoal) -> u64 {
    // `goal < values`, so one conditional subtraction is the modulo (no division).
    let target = match anti_goal {
        AntiGoal::Farthest => goal + 1,
        AntiGoal::Halfway => goal + values.div_ceil(2),
    };
    if target >= values {
        target - values
    } else {
        target
    }
}

/// Draws episode `episode` of env `env`: digits, cursors, then goals until `g != v`. The
/// adversary cursor is drawn whatever the adversary kind, so the agent's start states are
/// the same with and without an adversary for one seed.
#[allow(clippy::too_many_arguments)]
fn reset_env<W: Word>(
    params: &KernelParams,
    env: usize,
    episode: u32,
    digits: &mut [W],
    goal: &mut [W],
    anti_goal: &mut [W],
    cursor: &mut u32,
    adversary_cursor: &mut u32,
    steps: &mut u32,
    stream: &mut u64,
) {
    let packing = &params.packing;
    let key = episode_key(params.seed_key, env as u64, episode);
    // Digits, cursors and goals come from separate 64-bit values: independent multiply
    // chains that the CPU runs side by side.
    let mut counter = 0u64;
    draw_digits(packing, key, &mut counter, digits);
    let mut cursors = Fraction(key.draw(counter));
    counter += 1;
    *cursor = cursors.below(packing.n as u64) as u32;
    *adversary_cursor = cursors.below(packing.n as u64) as u32;
    loop {
        draw_digits(packing, key, &mut counter, goal);
        // Word-wise comparison: the rows are at most 8 words.
        if goal
            .iter()
            .zip(digits.iter())
            .fold(false, |differ, (g, v)| differ | (g != v))
        {
            break;
        }
    }
    // Only the competent and policy adversaries read the anti-goal.
    if params.needs_anti_goal {
        for (word, &goal_word) in anti_goal.iter_mut().zip(goal.iter()) {
            *word = anti_goal_word(packing, goal_word, params.anti_goal);
        }
    }
    *steps = 0;
    *stream = key.0;
}

/// The anti-goal of one packed goal word, digit by digit (digits past `n` are zero and map
/// to digits the env never reads).
#[inline]
fn anti_goal_word<W: Word>(packing: &Packing, goal_word: W, anti_goal: AntiGoal) -> W {
    let mut packed = W::default();
    let mut shift = 0;
    while shift + packing.bits <= W::BITS {
        let digit = packing.digit_at(goal_word, shift).to_u64();
        let target = anti_goal_digit(digit, packing.values, anti_goal);
        packed = packed | (W::from_u64(target) << shift);
        shift += packing.bits;
    }
    packed
}

/// Fills a packed row with uniform digits, [`draws_per_value`] digits per 64-bit value.
#[inline]
fn draw_digits<W: Word>(packing: &Packing, key: StreamKey, counter: &mut u64, row: &mut [W]) {
    // Digits accumulate in a register per word: or-ing into `row` in memory would chain
    // every digit through a store and a reload.
    let (values, bits) = (packing.values, packing.bits);
    let mut fraction = Fraction(0);
    let mut left = 0;
    let mut remaining = packing.n;
    for word in row.iter_mut() {
        let count = packing.per_word.min(remaining);
        remaining -= count;
        let mut packed = 0u64;
        let mut shift = 0;
        for _ in 0..count {
            if left == 0 {
                fraction = Fraction(key.draw(*counter));
                *counter += 1;
                left = packing.digits_per_draw;
            }
            left -= 1;
            packed |= fraction.below(values) << shift;
            shift += bits;
        }
        *word = W::from_u64(packed);
    }
}

pub(super) fn reset_all(env: &mut DigitFlip) {
    let params = env.params();
    with_words!(&mut env.words, packed => {
        // Reset consumes no actions: empty action slices split into empty halves.
        let columns = columns!(env, packed, &[], &[]);
        for_each_chunk(columns, 0, &|chunk, first| reset_chunk(&params, chunk, first));
    });
}

fn reset_chunk<W: Word>(params: &KernelParams, columns: Columns<'_, W>, first_env: usize) {
    let words = columns.words;
    for env in 0..columns.cursor.len() {
        let range = env * words..(env + 1) * words;
        columns.record.episode[env] = 0;
        reset_env(
            params,
            first_env + env,
            0,
            &mut columns.digits[range.clone()],
            &mut columns.goal[range.clone()],
            &mut columns.anti_goal[range],
            &mut columns.cursor[env],
            &mut columns.adversary_cursor[env],
            &mut columns.record.steps[env],
            &mut columns.stream[env],
        );
    }
    columns.record.reward.fill(0.0);
    columns.record.terminated.fill(false);
    columns.record.truncated.fill(false);
}

// ---------------------------------------------------------------------------------------
// Step
// ---------------------------------------------------------------------------------------

/// One agent or adversary action on one env's packed row: FLIP at `cursor` or MOVE it.
#[inline(always)]
fn act<W: Word, const WORDS: usize>(
    packing: &Packing,
    row: &mut [W],
    cursor: &mut u32,
    flip: bool,
) {
    let (word_index, shift) = packing.locate::<WORDS>(*cursor);
    let word = row[word_index];
    let flipped = packing.flipped(word, shift);
    row[word_index] = if flip { flipped } else { word };
    let moved = packing.moved(*cursor);
    *cursor = if flip { *cursor } else { moved };
}

#[inline(always)]
fn rows_equal<W: Word, const WORDS: usize>(a: &[W], b: &[W]) -> bool {
    if WORDS == 1 {
        a[0] == b[0]
    } else {
        a.iter().zip(b).fold(true, |equal, (x, y)| equal & (x == y))
    }
}

/// Steps the envs of one chunk; `first_env` is the batch index of its first env.
pub(super) fn step_chunk<W: Word, const WORDS: usize>(
    params: &KernelParams,
    pass: Pass,
    columns: Columns<'_, W>,
    first_env: usize,
) {
    let words = if WORDS == 1 { 1 } else { columns.words };
    let packing = params.packing;
    let len = columns.cursor.len();
    let mut any_done = false;
    for env in 0..len {
        let range = env * words..(env + 1) * words;
        let row = &mut columns.digits[range.clone()];
        let goal = &columns.goal[range.clone()];

        let mut success;
        if pass == Pass::AfterAdversary {
            success = columns.record.terminated[env];
        } else {
            act::<W, WORDS>(
                &packing,
                row,
                &mut columns.cursor[env],
                columns.actions[env] == 0,
            );
            success = rows_equal::<W, WORDS>(row, goal);
            if pass == Pass::AfterAgent {
                columns.record.terminated[env] = success;
                continue;
            }
        }

        // The adversary moves only where the agent did not just win.
        let adversary_flip = match (pass, params.adversary) {
            (Pass::AfterAdversary, _) => Some(columns.adversary_actions[env] == 0),
            (_, AdversaryKind::Random) => Some(random_adversary_flips(
                columns.stream[env],
                columns.record.steps[env],
            )),
            (_, AdversaryKind::Competent) => {
                let (word_index, shift) = packing.locate::<WORDS>(columns.adversary_cursor[env]);
                let digit = packing.digit_at(row[word_index], shift);
                let target = packing.digit_at(columns.anti_goal[range.start + word_index], shift);
                Some(digit != target)
            }
            _ => None,
        };
        if let Some(flip) = adversary_flip {
            let mut moved_row = [W::default(); 8];
            let moved_row = &mut moved_row[..words];
            moved_row.copy_from_slice(row);
            let mut adversary_cursor = columns.adversary_cursor[env];
            act::<W, WORDS>(&packing, moved_row, &mut adversary_cursor, flip);
            // Blend: keep the pre-adversary state where the agent won.
            for (word, &moved) in row.iter_mut().zip(moved_row.iter()) {
                *word = if success { *word } else { moved };
            }
            let old_cursor = columns.adversary_cursor[env];
            columns.adversary_cursor[env] = if success {
                old_cursor
            } else {
                adversary_cursor
            };
            success |= rows_equal::<W, WORDS>(row, goal);
        }

        let steps = columns.record.steps[env] + 1;
        columns.record.steps[env] = steps;
        let truncated = !success & (steps >= params.max_steps);
        columns.record.reward[env] = if success { 0.0 } else { -1.0 };
        columns.record.terminated[env] = success;
        columns.record.truncated[env] = truncated;
        any_done |= success | truncated;
    }
    if any_done && pass != Pass::AfterAgent {
        reset_done(params, columns, first_env);
    }
}

/// Whether the random adversary flips (rather than moves) at agent step `step` (0-based) of
/// the episode whose stream key is `stream`: one fair coin per step.
#[inline(always)]
pub fn random_adversary_flips(stream: u64, step: u32) -> bool {
    StreamKey(stream).draw(ADVERSARY_COUNTER_BASE + step as u64) >> 63 == 0
}

pub(super) const ADVERSARY_NONE: u8 = 0;
pub(super) const ADVERSARY_RANDOM: u8 = 1;
pub(super) const ADVERSARY_COMPETENT: u8 = 2;
/// The agent already moved (policy pass one); the adversary's actions are given.
pub(super) const ADVERSARY_GIVEN: u8 = 3;

/// The fast path for envs whose digits fit one word (n * bits <= 64: every configuration
/// of the paper). The same transition as [`step_chunk`], written as one loop over plain
/// slices with selects instead of branches so that LLVM vectorises it across envs (AVX2
/// variable shifts and blends, four envs per instruction). Auto-reset runs afterwards,
/// only for the chunks where some env finished.
pub(super) fn step_one_word<W: Word, const ADVERSARY: u8>(
    params: &KernelParams,
    columns: Columns<'_, W>,
    first_env: usize,
) {
    let packing = params.packing;
    let (bits, mask, values, n) = (
        packing.bits,
        W::from_u64(packing.mask),
        W::from_u64(packing.values),
        packing.n as u32,
    );
    let (zero, one) = (W::default(), W::from_u64(1));
    let max_steps = params.max_steps;
    let len = columns.cursor.len();
    // Re-slicing every column to `len` lets LLVM drop the bounds checks.
    let digits = &mut columns.digits[..len];
    let goal = &columns.goal[..len];
    let anti_goal = &columns.anti_goal[..len];
    let cursor = &mut columns.cursor[..len];
    let adversary_cursor = &mut columns.adversary_cursor[..len];
    let steps = &mut columns.record.steps[..len];
    let stream = &columns.stream[..len];
    let reward = &mut columns.record.reward[..len];
    let terminated = &mut columns.record.terminated[..len];
    let truncated = &mut columns.record.truncated[..len];
    let actions = &columns.actions[..len];
    let adversary_actions = if ADVERSARY == ADVERSARY_GIVEN {
        &columns.adversary_actions[..len]
    } else {
        actions
    };

    // FLIP or MOVE at `position`, as selects.
    let act = |word: W, position: u32, flip: bool| {
        let shift = position * bits;
        let digit = (word >> shift) & mask;
        let next = digit + one;
        let next = if next == values { zero } else { next };
        let flipped = (word & !(mask << shift)) | (next << shift);
        let moved = position + 1;
        let moved = if moved == n { 0 } else { moved };
        (
            if flip { flipped } else { word },
            if flip { position } else { moved },
        )
    };

    let mut any_done = false;
    for env in 0..len {
        let mut word = digits[env];
        let mut success = if ADVERSARY == ADVERSARY_GIVEN {
            terminated[env]
        } else {
            let (agent_word, agent_cursor) = act(word, cursor[env], actions[env] == 0);
            word = agent_word;
            cursor[env] = agent_cursor;
            word == goal[env]
        };
        if ADVERSARY != ADVERSARY_NONE {
            let position = adversary_cursor[env];
            let flip = match ADVERSARY {
                ADVERSARY_RANDOM => random_adversary_flips(stream[env], steps[env]),
                ADVERSARY_COMPETENT => {
                    let shift = position * bits;
                    (word >> shift) & mask != (anti_goal[env] >> shift) & mask
                }
                _ => adversary_actions[env] == 0,
            };
            let (adversary_word, moved_cursor) = act(word, position, flip);
            // No adversary move after the agent's winning step.
            word = if success { word } else { adversary_word };
            adversary_cursor[env] = if success { position } else { moved_cursor };
            success = word == goal[env];
        }
        digits[env] = word;
        let step = steps[env] + 1;
        steps[env] = step;
        let cut = !success & (step >= max_steps);
        reward[env] = if success { 0.0 } else { -1.0 };
        terminated[env] = success;
        truncated[env] = cut;
        any_done |= success | cut;
    }
    if any_done {
        reset_done_one_word(params, columns, first_env);
    }
}

/// A one-word board of uniform digits drawn from counters `first..` of `key`: the digits of
/// [`draw_digits`], in a register.
#[inline(always)]
fn draw_board<W: Word>(packing: &Packing, key: StreamKey, first: u64) -> W {
    if packing.one_value_per_board() {
        return W::from_u64(packing.digits_of_one_value(key.draw(first)));
    }
    let (mut row, mut counter) = ([W::default()], first);
    draw_digits(packing, key, &mut counter, &mut row);
    row[0]
}

/// [`reset_done`] for one-word rows: the same draws as [`reset_env`] (so both paths give
/// identical episodes), with every row held in a register.
fn reset_done_one_word<W: Word>(params: &KernelParams, columns: Columns<'_, W>, first_env: usize) {
    let packing = params.packing;
    let (n, state_len) = (packing.n, params.state_len);
    // Values per board: digits from counters `0..draws`, cursors from `draws`, goals from
    // `draws + 1` on, `draws` values per attempt.
    let draws = n.div_ceil(packing.digits_per_draw) as u64;
    let draw_word = |key: StreamKey, first: u64| draw_board::<W>(&packing, key, first);
    let Columns {
        digits,
        goal,
        anti_goal,
        cursor,
        adversary_cursor,
        stream,
        record,
        ..
    } = columns;
    let StepSlices {
        terminated,
        truncated,
        steps,
        episode: episodes,
        final_states,
        ..
    } = record;
    for env in done_envs(terminated, truncated) {
        let final_row = &mut final_states[env * state_len..(env + 1) * state_len];
        let (digits_out, cursors_out) = final_row.split_at_mut(n);
        packing.unpack_word(digits[env].to_u64(), digits_out);
        cursors_out[0] = cursor[env] as u8;
        cursors_out[1] = adversary_cursor[env] as u8;

        let episode = episodes[env] + 1;
        episodes[env] = episode;
        let key = episode_key(params.seed_key, (first_env + env) as u64, episode);
        // Digits, cursors and the first goal do not depend on each other.
        let new_digits = draw_word(key, 0);
        let mut cursors = Fraction(key.draw(draws));
        let mut new_goal = draw_word(key, draws + 1);
        cursor[env] = cursors.below(n as u64) as u32;
        adversary_cursor[env] = cursors.below(n as u64) as u32;
        let mut attempt = 1;
        while new_goal == new_digits {
            new_goal = draw_word(key, draws + 1 + attempt * draws);
            attempt += 1;
        }
        digits[env] = new_digits;
        goal[env] = new_goal;
        if params.needs_anti_goal {
            anti_goal[env] = anti_goal_word(&packing, new_goal, params.anti_goal);
        }
        steps[env] = 0;
        stream[env] = key.0;
    }
}

/// Saves the final state of every done env of the chunk and starts its next episode.
fn reset_done<W: Word>(params: &KernelParams, columns: Columns<'_, W>, first_env: usize) {
    let words = columns.words;
    let n = params.packing.n;
    let state_len = params.state_len;
    let (terminated, truncated) = (&*columns.record.terminated, &*columns.record.truncated);
    for env in done_envs(terminated, truncated) {
        let range = env * words..(env + 1) * words;
        let final_row = &mut columns.record.final_states[env * state_len..(env + 1) * state_len];
        params
            .packing
            .unpack(&columns.digits[range.clone()], &mut final_row[..n]);
        final_row[n] = columns.cursor[env] as u8;
        final_row[n + 1] = columns.adversary_cursor[env] as u8;
        let episode = columns.record.episode[env] + 1;
        columns.record.episode[env] = episode;
        reset_env(
            params,
            first_env + env,
            episode,
            &mut columns.digits[range.clone()],
            &mut columns.goal[range.clone()],
            &mut columns.anti_goal[range],
            &mut columns.cursor[env],
            &mut columns.adversary_cursor[env],
            &mut columns.record.steps[env],
            &mut columns.stream[env],
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::BatchEnv;
    use crate::env::digit_flip::DigitFlipConfig;

    /// The one-word reset path must draw exactly the episodes of the general one.
    #[test]
    fn one_word_resets_match_general_resets() {
        for (n, r, adversary) in [
            (9usize, 4u32, AdversaryKind::Competent),
            (64, 1, AdversaryKind::None),
            (20, 2, AdversaryKind::Policy),
            (1, 1, AdversaryKind::Random),
            (7, 254, AdversaryKind::Competent),
        ] {
            let config = DigitFlipConfig {
                adversary,
                ..DigitFlipConfig::new(n, r)
            };
            let mut env = DigitFlip::new(config, 16).unwrap();
            assert_eq!(env.packing.words, 1, "({n},{r}) should be one word");
            env.reset(5);
            let params = env.params();
            // Mark every env done and let the one-word path start episode 1.
            env.record.terminated.fill(true);
            with_words!(&mut env.words, packed => {
                let columns = columns!(env, packed, &[], &[]);
                reset_done_one_word(&params, columns, 0);
                for index in 0..16 {
                    // Typed like the columns; reset_env overwrites all three.
                    let (mut digits, mut goal, mut anti) = ([packed.digits[0]], [packed.goal[0]], [packed.anti_goal[0]]);
                    let (mut cursor, mut adversary_cursor, mut steps, mut stream) = (0, 0, 7, 0);
                    reset_env(
                        &params,
                        index,
                        1,
                        &mut digits,
                        &mut goal,
                        &mut anti,
                        &mut cursor,
                        &mut adversary_cursor,
                        &mut steps,
                        &mut stream,
                    );
                    assert_eq!(packed.digits[index], digits[0], "({n},{r}) env {index} digits");
                    assert_eq!(packed.goal[index], goal[0]);
                    assert_eq!(env.cursor[index], cursor);
                    assert_eq!(env.adversary_cursor[index], adversary_cursor);
                    assert_eq!(env.stream[index], stream);
                    if params.needs_anti_goal {
                        assert_eq!(packed.anti_goal[index], anti[0]);
                    }
                    assert_eq!((env.record.steps[index], steps), (0, 0));
                }
            });
        }
    }
}
