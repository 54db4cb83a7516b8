//! DigitFlip(n, r): a perpetual flip calendar (Purves, Liò, Cangea, section 2.2).
//!
//! | item | value |
//! |---|---|
//! | state | digits `v[0..n]` in `0..=r`, agent cursor `p` in `0..n`, adversary cursor `q` in `0..n` |
//! | state row (`u8`) | `[v_0, ..., v_{n-1}, p, q]`, whatever the adversary kind |
//! | goal row (`u8`) | `[g_0, ..., g_{n-1}]` |
//! | actions | `0 = FLIP` (`v[p] = (v[p] + 1) mod (r + 1)`), `1 = MOVE` (`p = (p + 1) mod n`) |
//! | reward | 0 if `v == g` after the step (agent move, then adversary move), else -1 |
//! | termination | success (`v == g`) |
//! | truncation | `max_steps` agent steps without success (default `n (r + 1) + n`) |
//! | reset | `v`, `g`, `p`, `q` uniform, `g` redrawn until `g != v` |
//! | adversary | after every agent action that does not reach the goal, one action at `q` |
//!
//! The reward is a function of the state after the whole step, so that hindsight relabelling
//! (`compute_reward` of the achieved digits) agrees with what the env returned: if the
//! adversary's move happens to complete the goal, the step is a success too.
//!
//! Layout: the digits of an env are packed into `u64` words of `bits = ceil(log2(r + 1))`
//! bits per digit (digits never straddle words), env-major, so the whole state of the usual
//! configurations (n * bits <= 64, e.g. (9, 4) in 27 bits) is one word. A flip is a shift,
//! add, wrap and blend; success is one word comparison, so there is no mismatch counting to
//! maintain at all. The kernel is branch-free except for the rare auto-reset.
//!
//! Here: the config, spec, codec and the batch; `packing.rs` packs and draws digits,
//! `kernel.rs` holds the step and reset kernels, `analysis.rs` the state-space size, the
//! optimal step count and the scripted optimal policy. A policy adversary acts through
//! `super::adversary`'s `PolicySlot`.

mod analysis;
mod kernel;
mod packing;

pub use analysis::{
    ScriptedOptimal, optimal_action, optimal_steps, state_space_size, state_space_size_log10,
};
pub use kernel::random_adversary_flips;

use super::adversary::{
    AdversaryKind, AdversaryPolicy, AntiGoal, Pass, PolicySlot, missing_policy,
};
use super::encode::{Encoding, InputLayout, copy_row, debug_check_rows, set_one_hot, write_raw};
use super::parallel::{for_each_chunk, for_each_row_chunk};
use super::{BatchEnv, EncodedLen, EnvSpec, RowCodec, StepRecord, check_batch_actions};
use crate::checkpoint::{Decoder, Encoder};
use crate::error::{Error, Result};
use crate::rng::StreamKey;
use kernel::{
    ADVERSARY_COMPETENT, ADVERSARY_GIVEN, ADVERSARY_NONE, ADVERSARY_RANDOM, Columns, KernelParams,
    anti_goal_digit, columns, reset_all, step_chunk, step_one_word,
};
use packing::{Packing, Word};

/// Largest digit count.
pub const MAX_DIGITS: usize = 64;
/// Largest digit value bound `r` (digits take `r + 1` values, at most 255).
pub const MAX_RANGE: u32 = 254;

/// Counter offset of the random adversary's draws within an episode's stream; reset draws
/// use counters below it.
const ADVERSARY_COUNTER_BASE: u64 = 1 << 40;
/// Distinguishes DigitFlip's streams from other envs' for the same (seed, env, episode).
const STREAM_TAG: u64 = 0xD161_7F11;

// ---------------------------------------------------------------------------------------
// Config and spec
// ---------------------------------------------------------------------------------------

/// Parameters of a DigitFlip batch.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DigitFlipConfig {
    /// Number of digits, `1..=64`.
    pub n: usize,
    /// Largest digit value, `1..=254`; digits take `r + 1` values.
    pub r: u32,
    /// Step limit; `None` means `n (r + 1) + n`.
    pub max_steps: Option<u32>,
    /// Who acts after the agent.
    pub adversary: AdversaryKind,
    /// Target of the competent adversary.
    pub anti_goal: AntiGoal,
}

impl DigitFlipConfig {
    pub fn new(n: usize, r: u32) -> Self {
        DigitFlipConfig {
            n,
            r,
            max_steps: None,
            adversary: AdversaryKind::None,
            anti_goal: AntiGoal::Farthest,
        }
    }

    /// The default step limit `n (r + 1) + n`: room for every flip and a lap of moves.
    pub fn default_max_steps(n: usize, r: u32) -> u32 {
        (n as u32) * (r + 1) + n as u32
    }

    pub fn max_steps(&self) -> u32 {
        self.max_steps
            .unwrap_or_else(|| Self::default_max_steps(self.n, self.r))
    }

    /// The registry id, e.g. `digitflip:9,4`.
    pub fn id(&self) -> String {
        format!("digitflip:{},{}", self.n, self.r)
    }

    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_DIGITS).contains(&self.n) {
            return Err(Error::parameter(
                "DigitFlip n",
                format!("n = {} digits; n must be in 1..={MAX_DIGITS}", self.n),
            ));
        }
        if !(1..=MAX_RANGE).contains(&self.r) {
            return Err(Error::parameter(
                "DigitFlip r",
                format!(
                    "r = {}; digits take r + 1 values, so r must be in 1..={MAX_RANGE}",
                    self.r
                ),
            ));
        }
        if self.max_steps == Some(0) {
            return Err(Error::parameter(
                "DigitFlip max_steps",
                "max_steps = 0 would truncate every episode before it starts; use >= 1",
            ));
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Codec: pure functions over compact rows
// ---------------------------------------------------------------------------------------

/// Encodes, relabels and rewards DigitFlip rows.
#[derive(Clone, Debug)]
pub struct DigitFlipCodec {
    n: usize,
    r: u32,
}

impl DigitFlipCodec {
    /// `[v | p | q]`. The adversary cursor is in every row, with or without an adversary, so
    /// that one network serves envs with any adversary kind (train against none, evaluate
    /// against random; IGOAL's mirrored rows): the row layout never depends on the adversary.
    /// Without an adversary `q` stays where the reset drew it.
    fn state_len(&self) -> usize {
        self.n + 2
    }
}

impl RowCodec<u8> for DigitFlipCodec {
    fn state_len(&self) -> usize {
        DigitFlipCodec::state_len(self)
    }

    fn goal_len(&self) -> usize {
        self.n
    }

    fn encoded_len(&self, encoding: Encoding) -> EncodedLen {
        let n = self.n;
        let cursors = 2;
        let values = self.r as usize + 1;
        match encoding {
            Encoding::OneHot => EncodedLen {
                observation: n * values + cursors * n,
                goal: n * values,
            },
            Encoding::Raw => EncodedLen {
                observation: n + cursors,
                goal: n,
            },
        }
    }

    fn encode(&self, states: &[u8], goals: &[u8], encoding: Encoding, out: &mut [f32]) {
        let n = self.n;
        let state_len = self.state_len();
        debug_check_rows(states.len(), state_len, goals.len(), n);
        let lens = self.encoded_len(encoding);
        let values = self.r as usize + 1;
        let row_count = goals.len() / n.max(1);
        if encoding == Encoding::OneHot {
            out[..row_count * lens.input()].fill(0.0);
        }
        let rows = states
            .chunks_exact(state_len)
            .zip(goals.chunks_exact(n))
            .zip(out.chunks_exact_mut(lens.input()));
        for ((state, goal), input) in rows {
            let (observation, goal_input) = input.split_at_mut(lens.observation);
            match encoding {
                Encoding::OneHot => {
                    let (digits, cursors) = observation.split_at_mut(n * values);
                    set_one_hot(&state[..n], values, digits);
                    set_one_hot(&state[n..], n, cursors);
                    set_one_hot(goal, values, goal_input);
                }
                Encoding::Raw => {
                    write_raw(state, observation);
                    write_raw(goal, goal_input);
                }
            }
        }
    }

    fn input_layout(&self, encoding: Encoding) -> Option<InputLayout> {
        let (n, values) = (self.n, self.r as usize + 1);
        let one_hot = encoding == Encoding::OneHot;
        let digit = one_hot.then_some(values);
        let cursor = one_hot.then_some(n);
        let mut widths = vec![digit; n];
        widths.extend([cursor; 2]);
        widths.extend(vec![digit; n]);
        Some(InputLayout::packed(self.state_len(), &widths))
    }

    fn achieved_goals(&self, states: &[u8], out: &mut [u8]) {
        let n = self.n;
        for (state, goal) in states
            .chunks_exact(self.state_len())
            .zip(out.chunks_exact_mut(n))
        {
            copy_row(goal, &state[..n]);
        }
    }

    fn compute_reward(&self, achieved: &[u8], desired: &[u8], out: &mut [f32]) {
        let n = self.n;
        for ((a, d), reward) in achieved
            .chunks_exact(n)
            .zip(desired.chunks_exact(n))
            .zip(out.iter_mut())
        {
            *reward = if a == d { 0.0 } else { -1.0 };
        }
    }

    fn state_row_problem(&self, row: &[u8]) -> Option<String> {
        let n = self.n;
        if let Some(problem) = self.goal_row_problem(&row[..n]) {
            return Some(problem);
        }
        row[n..]
            .iter()
            .find(|&&cursor| cursor as usize >= n)
            .map(|cursor| format!("cursor {cursor} is past the board's n = {n} digits"))
    }

    fn goal_row_problem(&self, row: &[u8]) -> Option<String> {
        row.iter()
            .find(|&&digit| u32::from(digit) > self.r)
            .map(|digit| format!("digit {digit} is larger than r = {}", self.r))
    }
}

// ---------------------------------------------------------------------------------------
// State columns
// ---------------------------------------------------------------------------------------

/// A batch of DigitFlip envs over structure-of-arrays columns.
pub struct DigitFlip {
    config: DigitFlipConfig,
    spec: EnvSpec,
    codec: DigitFlipCodec,
    packing: Packing,
    num_envs: usize,
    seed: u64,
    /// Packed digits, goals and anti-goals, in `u32` or `u64` words.
    words: Words,
    cursor: Vec<u32>,
    adversary_cursor: Vec<u32>,
    /// Stream key of each env's current episode.
    stream: Vec<u64>,
    /// Rewards, flags, counters and final states of the last step.
    record: StepRecord<u8>,
    /// Buffers of the policy adversary, allocated when one is installed.
    policy: Option<PolicySlot<u8>>,
}

/// The packed columns of one word type: `words` per env, env-major.
struct PackedColumns<W> {
    /// Digits of the current state.
    digits: Vec<W>,
    /// Goal digits.
    goal: Vec<W>,
    /// Anti-goal digits (the competent or policy adversary's goal).
    anti_goal: Vec<W>,
}

impl<W: Word> PackedColumns<W> {
    fn new(len: usize) -> Self {
        PackedColumns {
            digits: vec![W::default(); len],
            goal: vec![W::default(); len],
            anti_goal: vec![W::default(); len],
        }
    }
}

/// The packed columns in the narrowest word type that holds a board.
enum Words {
    Narrow(PackedColumns<u32>),
    Wide(PackedColumns<u64>),
}

/// Runs `$body` with `$columns` bound to the packed columns, whatever their word type.
macro_rules! with_words {
    ($words:expr, $columns:ident => $body:expr) => {
        match $words {
            Words::Narrow($columns) => $body,
            Words::Wide($columns) => $body,
        }
    };
}
pub(crate) use with_words;

impl DigitFlip {
    /// Builds a batch of `num_envs` envs and resets it with seed 0.
    pub fn new(config: DigitFlipConfig, num_envs: usize) -> Result<Self> {
        config.validate()?;
        super::registry::check_num_envs(num_envs, 3 * 8 + 40 + config.n + 2)?;
        let narrow = Packing::narrow(config.n, config.r);
        let packing = Packing::new(config.n, config.r, if narrow { 32 } else { 64 });
        let codec = DigitFlipCodec {
            n: config.n,
            r: config.r,
        };
        let spec = EnvSpec {
            id: config.id(),
            state_len: codec.state_len(),
            goal_len: config.n,
            dtype: "uint8",
            num_actions: 2,
            max_steps: config.max_steps(),
            one_hot: codec.encoded_len(Encoding::OneHot),
            raw: codec.encoded_len(Encoding::Raw),
            adversary: config.adversary,
            // Digits `0..=r`, then the agent's and the adversary's cursors `0..n`.
            state_bounds: (0..codec.state_len())
                .map(|index| {
                    let high = if index < config.n {
                        config.r
                    } else {
                        config.n as u32 - 1
                    };
                    (0.0, high as f32)
                })
                .collect(),
            goal_bounds: vec![(0.0, config.r as f32); config.n],
        };
        let word_count = packing.words * num_envs;
        let words = if narrow {
            Words::Narrow(PackedColumns::new(word_count))
        } else {
            Words::Wide(PackedColumns::new(word_count))
        };
        let mut env = DigitFlip {
            spec,
            packing,
            num_envs,
            seed: 0,
            words,
            cursor: vec![0; num_envs],
            adversary_cursor: vec![0; num_envs],
            stream: vec![0; num_envs],
            record: StepRecord::new(num_envs, codec.state_len()),
            codec,
            config,
            policy: None,
        };
        env.reset(0);
        Ok(env)
    }

    pub fn config(&self) -> &DigitFlipConfig {
        &self.config
    }

    /// The stream key of each env's current episode (see [`random_adversary_flips`]).
    pub fn streams(&self) -> &[u64] {
        &self.stream
    }

    fn params(&self) -> KernelParams {
        KernelParams {
            packing: self.packing,
            max_steps: self.spec.max_steps,
            seed_key: StreamKey::new(&[self.seed, STREAM_TAG]),
            needs_anti_goal: matches!(
                self.config.adversary,
                AdversaryKind::Competent | AdversaryKind::Policy
            ),
            adversary: self.config.adversary,
            anti_goal: self.config.anti_goal,
            state_len: self.codec.state_len(),
        }
    }

    /// Overwrites env `env`'s state and goal from compact rows (tests, analysis, replays of
    /// recorded episodes). The step counter restarts at 0 and the episode stream is kept.
    pub fn load_state(&mut self, env: usize, state: &[u8], goal: &[u8]) -> Result<()> {
        let n = self.config.n;
        let what = format!("DigitFlip env {env}");
        if env >= self.num_envs {
            return Err(Error::parameter(
                "env index",
                format!("{env} >= batch size {}", self.num_envs),
            ));
        }
        Error::check_len(
            &format!("{what} state row"),
            self.codec.state_len(),
            state.len(),
        )?;
        Error::check_len(&format!("{what} goal row"), n, goal.len())?;
        let in_range = |value: &u8| (*value as u32) <= self.config.r;
        let cursors_ok = state[n..].iter().all(|&c| (c as usize) < n);
        if !state[..n].iter().all(in_range) || !goal.iter().all(in_range) || !cursors_ok {
            return Err(Error::parameter(
                what,
                format!(
                    "digits must be <= r = {} and cursors < n = {n}",
                    self.config.r
                ),
            ));
        }
        let words = self.packing.words;
        let range = env * words..(env + 1) * words;
        let packing = self.packing;
        let anti_goal = self.config.anti_goal;
        with_words!(&mut self.words, packed => {
            let digits = &mut packed.digits[range.clone()];
            let goal_words = &mut packed.goal[range.clone()];
            let anti = &mut packed.anti_goal[range];
            for row in [&mut *digits, &mut *goal_words, &mut *anti] {
                row.fill(Default::default());
            }
            for position in 0..n {
                packing.set_digit(digits, position, state[position] as u64);
                packing.set_digit(goal_words, position, goal[position] as u64);
                let anti_digit = anti_goal_digit(goal[position] as u64, packing.values, anti_goal);
                packing.set_digit(anti, position, anti_digit);
            }
        });
        self.cursor[env] = state[n] as u32;
        self.adversary_cursor[env] = state[n + 1] as u32;
        self.record.steps[env] = 0;
        Ok(())
    }

    fn run_pass(&mut self, pass: Pass, actions: &[u32], adversary_actions: &[u32]) {
        let params = self.params();
        let words = self.packing.words;
        let adversary = params.adversary;
        with_words!(&mut self.words, packed => {
            let columns = columns!(self, packed, actions, adversary_actions);
            for_each_chunk(columns, 0, &|chunk, first| match (words, pass, adversary) {
                (1, Pass::AfterAgent, _) => step_chunk::<_, 1>(&params, pass, chunk, first),
                (1, Pass::AfterAdversary, _) => step_one_word::<_, ADVERSARY_GIVEN>(&params, chunk, first),
                (1, Pass::Full, AdversaryKind::Random) => {
                    step_one_word::<_, ADVERSARY_RANDOM>(&params, chunk, first)
                }
                (1, Pass::Full, AdversaryKind::Competent) => {
                    step_one_word::<_, ADVERSARY_COMPETENT>(&params, chunk, first)
                }
                (1, Pass::Full, _) => step_one_word::<_, ADVERSARY_NONE>(&params, chunk, first),
                _ => step_chunk::<_, 0>(&params, pass, chunk, first),
            })
        });
    }

    fn step_with_policy(&mut self, actions: &[u32]) -> Result<()> {
        let Some(mut slot) = self.policy.take() else {
            return Err(missing_policy(&self.spec.id));
        };
        self.run_pass(Pass::AfterAgent, actions, actions);
        self.write_mirrored(&mut slot);
        let acted = slot.act(&self.spec, &self.record.episode, &self.codec);
        if acted.is_ok() {
            self.run_pass(Pass::AfterAdversary, actions, slot.actions());
        }
        self.policy = Some(slot);
        acted
    }

    /// Writes every env's state as its adversary sees it: cursors swapped, anti-goal as goal.
    fn write_mirrored(&self, slot: &mut PolicySlot<u8>) {
        let state_len = self.codec.state_len();
        let n = self.config.n;
        let (states, goals) = slot.rows_mut();
        with_words!(&self.words, packed => {
            self.write_packed_rows(&packed.digits, states, state_len, |env, cursors| {
                cursors[0] = self.adversary_cursor[env] as u8;
                cursors[1] = self.cursor[env] as u8;
            });
            self.write_packed_rows(&packed.anti_goal, goals, n, |_, _| {});
        });
        slot.set_active(&self.record.terminated);
    }

    /// Writes one row per env: the `n` digits of `column`, then `tail(env, rest of row)`.
    fn write_packed_rows<W: Word>(
        &self,
        column: &[W],
        out: &mut [u8],
        row_len: usize,
        tail: impl Fn(usize, &mut [u8]) + Sync,
    ) {
        let n = self.config.n;
        let packing = self.packing;
        let words = packing.words;
        for_each_row_chunk(out, row_len, &|rows, first| {
            for (offset, row) in rows.chunks_exact_mut(row_len).enumerate() {
                let env = first + offset;
                let (digits, rest) = row.split_at_mut(n);
                packing.unpack(&column[env * words..(env + 1) * words], digits);
                tail(env, rest);
            }
        });
    }
}

/// What is wrong with a packed column restored from a checkpoint (`None` when every env's
/// board is `n` digits in `0..=r`, and with `exact` no other bit set).
fn packed_problem<W: Word>(packing: &Packing, r: u32, column: &[W], exact: bool) -> Option<String> {
    let mut digits = vec![0u8; packing.n];
    let mut repacked = vec![W::default(); packing.words];
    for (env, words) in column.chunks_exact(packing.words).enumerate() {
        packing.unpack(words, &mut digits);
        if let Some(digit) = digits.iter().find(|&&digit| u32::from(digit) > r) {
            return Some(format!("env {env} has digit {digit}, larger than r = {r}"));
        }
        repacked.fill(W::default());
        for (position, &digit) in digits.iter().enumerate() {
            packing.set_digit(&mut repacked, position, u64::from(digit));
        }
        if exact && repacked.as_slice() != words {
            return Some(format!(
                "env {env} has bits set outside its {} digits",
                packing.n
            ));
        }
    }
    None
}

impl BatchEnv for DigitFlip {
    type Element = u8;
    type Codec = DigitFlipCodec;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.num_envs
    }

    fn codec(&self) -> &DigitFlipCodec {
        &self.codec
    }

    fn reset(&mut self, seed: u64) {
        self.seed = seed;
        reset_all(self);
    }

    fn step(&mut self, actions: &[u32]) -> Result<()> {
        check_batch_actions(&self.spec, self.num_envs, actions, "agent actions", None)?;
        if self.config.adversary == AdversaryKind::Policy {
            return self.step_with_policy(actions);
        }
        self.run_pass(Pass::Full, actions, actions);
        Ok(())
    }

    fn record(&self) -> &StepRecord<u8> {
        &self.record
    }

    fn write_states(&self, out: &mut [u8]) {
        with_words!(&self.words, packed => {
            self.write_packed_rows(&packed.digits, out, self.codec.state_len(), |env, cursors| {
                cursors[0] = self.cursor[env] as u8;
                cursors[1] = self.adversary_cursor[env] as u8;
            })
        });
    }

    fn write_goals(&self, out: &mut [u8]) {
        with_words!(&self.words, packed => {
            self.write_packed_rows(&packed.goal, out, self.config.n, |_, _| {})
        });
    }

    fn set_adversary_policy(&mut self, policy: Box<dyn AdversaryPolicy<u8>>) -> Result<()> {
        self.policy = Some(PolicySlot::install(&self.spec, self.num_envs, policy)?);
        Ok(())
    }

    fn save_state(&self, out: &mut Encoder) -> Result<()> {
        out.section("digitflip");
        out.u64(self.seed);
        with_words!(&self.words, packed => {
            out.slice(&packed.digits);
            out.slice(&packed.goal);
            out.slice(&packed.anti_goal);
        });
        out.slice(&self.cursor);
        out.slice(&self.adversary_cursor);
        out.slice(&self.stream);
        super::save_record(&self.record, out);
        if let Some(slot) = &self.policy {
            slot.save_state(out);
        }
        Ok(())
    }

    fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        input.section("digitflip")?;
        self.seed = input.u64("seed")?;
        with_words!(&mut self.words, packed => {
            input.fill("digits", &mut packed.digits)?;
            input.fill("goals", &mut packed.goal)?;
            input.fill("anti-goals", &mut packed.anti_goal)?;
        });
        input.fill("cursors", &mut self.cursor)?;
        input.fill("adversary cursors", &mut self.adversary_cursor)?;
        input.fill("episode streams", &mut self.stream)?;
        // Checked before a step reads them: packed boards of digits in `0..=r` with no
        // bit set outside them (anti-goals map the unused fields of a word too), and
        // cursors on the board.
        let (packing, r, n) = (self.packing, self.config.r, self.config.n);
        let boards = with_words!(&self.words, packed => [
            ("digits", packed_problem(&packing, r, &packed.digits, true)),
            ("goals", packed_problem(&packing, r, &packed.goal, true)),
            ("anti-goals", packed_problem(&packing, r, &packed.anti_goal, false)),
        ]);
        for (what, problem) in boards {
            if let Some(problem) = problem {
                return Err(Error::Message(format!("DigitFlip's {what}: {problem}")));
            }
        }
        for (what, cursors) in [
            ("cursor", &self.cursor),
            ("adversary cursor", &self.adversary_cursor),
        ] {
            if let Some(env) = cursors.iter().position(|&cursor| cursor as usize >= n) {
                return Err(Error::Message(format!(
                    "DigitFlip env {env}'s {what} is {}, past the board's n = {n} digits",
                    cursors[env]
                )));
            }
        }
        super::restore_record(&mut self.record, input, self.spec.max_steps)?;
        if let Some(slot) = &mut self.policy {
            slot.restore_state(input)?;
        }
        Ok(())
    }
}
