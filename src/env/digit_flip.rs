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

use super::adversary::{AdversaryKind, AdversaryPolicy, AntiGoal, MirroredBatch};
use super::encode::{Encoding, copy_row, debug_check_rows, set_one_hot, write_raw};
use super::parallel::{
    SplitColumns, done_envs, for_each_chunk, for_each_row_chunk, split_column, split_inputs,
};
use super::{BatchEnv, EncodedLen, EnvSpec, RowCodec, StepRecord, StepSlices, check_actions};
use crate::checkpoint::{Decoder, Encoder};
use crate::error::{Error, Result};
use crate::rng::{Fraction, StreamKey, draws_per_value, episode_key};

/// Largest digit count.
pub const MAX_DIGITS: usize = 64;
/// Largest digit value bound `r` (digits take `r + 1` values, at most 255).
pub const MAX_RANGE: u32 = 254;

/// Counter offset of the random adversary's draws within an episode's stream; reset draws
/// use counters below it.
const ADVERSARY_COUNTER_BASE: u64 = 1 << 40;
/// Distinguishes DigitFlip's streams from other envs' for the same (seed, env, episode).
const STREAM_TAG: u64 = 0xD161_7F11;

/// The integer type digits are packed into: `u32` when a board fits 32 bits (eight envs
/// per AVX2 instruction), `u64` otherwise.
trait Word:
    Copy
    + Default
    + Eq
    + Send
    + Sync
    + std::fmt::Debug
    + 'static
    + std::ops::BitAnd<Output = Self>
    + std::ops::BitOr<Output = Self>
    + std::ops::Not<Output = Self>
    + std::ops::Add<Output = Self>
    + std::ops::Shl<u32, Output = Self>
    + std::ops::Shr<u32, Output = Self>
{
    const BITS: u32;
    /// Truncating conversion.
    fn from_u64(value: u64) -> Self;
    fn to_u64(self) -> u64;
}

impl Word for u32 {
    const BITS: u32 = 32;
    #[inline(always)]
    fn from_u64(value: u64) -> Self {
        value as u32
    }
    #[inline(always)]
    fn to_u64(self) -> u64 {
        self as u64
    }
}

impl Word for u64 {
    const BITS: u32 = 64;
    #[inline(always)]
    fn from_u64(value: u64) -> Self {
        value
    }
    #[inline(always)]
    fn to_u64(self) -> u64 {
        self
    }
}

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

/// How digits pack into words.
#[derive(Clone, Copy, Debug)]
struct Packing {
    n: usize,
    /// `r + 1`.
    values: u64,
    bits: u32,
    mask: u64,
    per_word: usize,
    words: usize,
    /// Digits drawn from one 64-bit random value at reset.
    digits_per_draw: usize,
    /// How a one-value board's digits come out of its random value, several per
    /// multiplication (see [`Packing::digits_of_one_value`]).
    groups: DigitGroups,
    /// `(word index << 8) | shift` of each digit position.
    locate: [u16; MAX_DIGITS],
}

impl Packing {
    /// Bits one digit of `0..=r` takes.
    fn digit_bits(r: u32) -> u32 {
        (u32::BITS - r.leading_zeros()).max(1)
    }

    /// Whether a board packs into one `u32` word per env.
    fn narrow(n: usize, r: u32) -> bool {
        n as u32 * Self::digit_bits(r) <= 32
    }

    fn new(n: usize, r: u32, word_bits: u32) -> Self {
        let values = r as u64 + 1;
        let bits = Self::digit_bits(r);
        let per_word = (word_bits / bits) as usize;
        let words = n.div_ceil(per_word);
        let mut locate = [0u16; MAX_DIGITS];
        for (position, slot) in locate.iter_mut().enumerate().take(n) {
            let word = position / per_word;
            let shift = (position % per_word) as u32 * bits;
            *slot = ((word as u16) << 8) | shift as u16;
        }
        let mask = if bits == 64 {
            u64::MAX
        } else {
            (1u64 << bits) - 1
        };
        Packing {
            n,
            values,
            bits,
            mask,
            per_word,
            words,
            digits_per_draw: draws_per_value(values),
            groups: DigitGroups::new(n, values, bits),
            locate,
        }
    }

    /// Whether every digit of a board comes from one 64-bit random value.
    fn one_value_per_board(&self) -> bool {
        self.n <= self.digits_per_draw
    }

    /// The `n` digits that a [`Fraction`] chain over `value` draws (the first in the lowest
    /// bits), when [`Packing::one_value_per_board`]. `k` draws of the chain are one
    /// multiplication by `values^k`: its high word is the `k` digits as a base-`values`
    /// number (first digit most significant) and its low word the fraction after them. So
    /// the digits come `k` at a time, unpacked by a table; the same digits, a fraction of
    /// the multiplications and shifts.
    #[inline(always)]
    fn digits_of_one_value(&self, value: u64) -> u64 {
        let groups = &self.groups;
        let mut packed = 0u64;
        let mut shift = 0;
        let Some(table) = groups.table else {
            let mut fraction = Fraction(value);
            for _ in 0..self.n {
                packed |= fraction.below(self.values) << shift;
                shift += self.bits;
            }
            return packed;
        };
        let mut fraction = value;
        for _ in 0..groups.whole {
            let product = fraction as u128 * groups.power as u128;
            let high = (product >> 64) as usize;
            packed |= (table[high % GROUP_TABLE_LEN] as u64) << shift;
            fraction = product as u64;
            shift += groups.bits;
        }
        if groups.tail_power > 1 {
            // The last `tail < k` digits, as the leading digits of a `k`-digit number.
            let high = ((fraction as u128 * groups.tail_power as u128) >> 64) as u64;
            let index = (high * groups.tail_scale) as usize;
            packed |= (table[index % GROUP_TABLE_LEN] as u64) << shift;
        }
        packed
    }

    /// Word index and bit shift of digit `position`. `W` is the word count when known at
    /// compile time (1), or 0.
    #[inline(always)]
    fn locate<const W: usize>(&self, position: u32) -> (usize, u32) {
        if W == 1 {
            (0, position * self.bits)
        } else {
            let packed = self.locate[position as usize & (MAX_DIGITS - 1)];
            ((packed >> 8) as usize, (packed & 0xff) as u32)
        }
    }

    #[inline(always)]
    fn set_digit<W: Word>(&self, row: &mut [W], position: usize, value: u64) {
        let (word, shift) = self.locate::<0>(position as u32);
        let mask = W::from_u64(self.mask);
        row[word] = (row[word] & !(mask << shift)) | (W::from_u64(value) << shift);
    }

    /// Digit at `shift` of `word`.
    #[inline(always)]
    fn digit_at<W: Word>(&self, word: W, shift: u32) -> W {
        (word >> shift) & W::from_u64(self.mask)
    }

    /// Writes the `n` digits of a packed row as bytes, word by word with running shifts.
    #[inline]
    fn unpack<W: Word>(&self, row: &[W], out: &mut [u8]) {
        for (&word, digits) in row.iter().zip(out.chunks_mut(self.per_word)) {
            let mut shift = 0;
            for slot in digits {
                *slot = self.digit_at(word, shift).to_u64() as u8;
                shift += self.bits;
            }
        }
    }

    /// Writes the digits of a one-word board as bytes (`out.len()` of them, at most `n`).
    /// With BMI2, one `pdep` spreads eight digits into the eight bytes of a word.
    #[inline(always)]
    fn unpack_word(&self, word: u64, out: &mut [u8]) {
        #[cfg(all(target_arch = "x86_64", target_feature = "bmi2"))]
        {
            // Every byte holds one digit's bits (`bits <= 8`).
            let spread = self.mask * 0x0101_0101_0101_0101;
            let mut rest = word;
            let mut chunks = out.chunks_exact_mut(8);
            for chunk in &mut chunks {
                chunk.copy_from_slice(&pdep(rest, spread).to_le_bytes());
                rest = rest.checked_shr(8 * self.bits).unwrap_or(0);
            }
            let tail = chunks.into_remainder();
            let bytes = pdep(rest, spread).to_le_bytes();
            for (slot, byte) in tail.iter_mut().zip(bytes) {
                *slot = byte;
            }
        }
        #[cfg(not(all(target_arch = "x86_64", target_feature = "bmi2")))]
        {
            let mut shift = 0;
            for slot in out {
                *slot = ((word >> shift) & self.mask) as u8;
                shift += self.bits;
            }
        }
    }

    /// The word with digit at `shift` incremented modulo `r + 1`, branch-free.
    #[inline(always)]
    fn flipped<W: Word>(&self, word: W, shift: u32) -> W {
        let mask = W::from_u64(self.mask);
        let next = self.digit_at(word, shift) + W::from_u64(1);
        let next = if next == W::from_u64(self.values) {
            W::default()
        } else {
            next
        };
        (word & !(mask << shift)) | (next << shift)
    }

    /// The cursor after a MOVE.
    #[inline(always)]
    fn moved(&self, cursor: u32) -> u32 {
        let next = cursor + 1;
        if next == self.n as u32 { 0 } else { next }
    }
}

/// BMI2's parallel bit deposit: the low bits of `value` into the set bits of `mask`.
#[cfg(all(target_arch = "x86_64", target_feature = "bmi2"))]
#[inline(always)]
fn pdep(value: u64, mask: u64) -> u64 {
    // SAFETY: compiled only when the whole build enables BMI2 (the cfg above), so every CPU
    // this binary runs on has the instruction.
    unsafe { std::arch::x86_64::_pdep_u64(value, mask) }
}

/// Entries of a [`DIGIT_GROUPS`] table.
const GROUP_TABLE_LEN: usize = 256;
/// Digit value counts `r + 1` with a [`DIGIT_GROUPS`] table; larger ones draw one digit
/// per multiplication.
const MAX_GROUPED_VALUES: u64 = 16;

/// For `values` in `2..=16`, with `k` the most digits such that `values^k <= 256`: entry
/// `h < values^k` packs the `k` base-`values` digits of `h`, the most significant in the
/// lowest bits, `digit_bits(values - 1)` bits each. Built at compile time.
static DIGIT_GROUPS: [[u32; GROUP_TABLE_LEN]; MAX_GROUPED_VALUES as usize + 1] = {
    let mut tables = [[0u32; GROUP_TABLE_LEN]; MAX_GROUPED_VALUES as usize + 1];
    let mut values = 2;
    while values <= MAX_GROUPED_VALUES {
        let bits = u64::BITS - (values - 1).leading_zeros();
        let (per_group, count) = group_len(values);
        let mut number = 0;
        while number < count {
            let (mut rest, mut position, mut packed) = (number, per_group, 0u64);
            while position > 0 {
                position -= 1;
                packed |= (rest % values) << (position * bits);
                rest /= values;
            }
            tables[values as usize][number as usize] = packed as u32;
            number += 1;
        }
        values += 1;
    }
    tables
};

/// `(k, values^k)` for the largest `k` with `values^k <= GROUP_TABLE_LEN`.
const fn group_len(values: u64) -> (u32, u64) {
    let (mut per_group, mut count) = (0, 1);
    while count * values <= GROUP_TABLE_LEN as u64 {
        count *= values;
        per_group += 1;
    }
    (per_group, count)
}

/// How [`Packing::digits_of_one_value`] splits a board of `n` digits: `whole` groups of
/// `k` digits, then a tail of `n mod k`.
#[derive(Clone, Copy, Debug)]
struct DigitGroups {
    /// `None` above [`MAX_GROUPED_VALUES`]: one digit per multiplication.
    table: Option<&'static [u32; GROUP_TABLE_LEN]>,
    /// `values^k`.
    power: u64,
    /// Bits of a group, `k * bits`.
    bits: u32,
    whole: u32,
    /// `values^(n mod k)` (1 without a tail).
    tail_power: u64,
    /// `values^(k - n mod k)`: makes the tail the leading digits of a table entry.
    tail_scale: u64,
}

impl DigitGroups {
    fn new(n: usize, values: u64, bits: u32) -> Self {
        let (per_group, power, table) = if values <= MAX_GROUPED_VALUES {
            let (per_group, power) = group_len(values);
            (per_group, power, Some(&DIGIT_GROUPS[values as usize]))
        } else {
            (1, values, None)
        };
        let tail = n as u32 % per_group;
        DigitGroups {
            table,
            power,
            bits: per_group * bits,
            whole: n as u32 / per_group,
            tail_power: values.pow(tail),
            tail_scale: values.pow(per_group - tail),
        }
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
    policy: Option<PolicySlot>,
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

struct PolicySlot {
    policy: Box<dyn AdversaryPolicy<u8>>,
    states: Vec<u8>,
    goals: Vec<u8>,
    active: Vec<bool>,
    actions: Vec<u32>,
}

/// What the kernel does with the adversary in one pass.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Pass {
    /// Agent move, built-in adversary move (`Builtin`), step bookkeeping and resets.
    Full,
    /// The step up to the agent's move; `terminated` holds success. First half of a
    /// policy step.
    AfterAgent,
    /// The rest of a policy step: the adversary moves from given actions where the agent
    /// did not win, then bookkeeping.
    AfterAdversary,
}

/// Everything the kernel reads but does not write.
#[derive(Clone, Copy)]
struct KernelParams {
    packing: Packing,
    max_steps: u32,
    /// Key of the current seed; episode streams derive from it.
    seed_key: StreamKey,
    /// Whether resets compute the anti-goal (competent and policy adversaries).
    needs_anti_goal: bool,
    adversary: AdversaryKind,
    anti_goal: AntiGoal,
    state_len: usize,
}

/// Mutable column slices of a contiguous range of envs, plus the actions they consume.
struct Columns<'a, W> {
    words: usize,
    state_len: usize,
    digits: &'a mut [W],
    goal: &'a mut [W],
    anti_goal: &'a mut [W],
    cursor: &'a mut [u32],
    adversary_cursor: &'a mut [u32],
    stream: &'a mut [u64],
    record: StepSlices<'a, u8>,
    actions: &'a [u32],
    adversary_actions: &'a [u32],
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

    fn validate_actions(&self, actions: &[u32], what: &str, active: Option<&[bool]>) -> Result<()> {
        Error::check_len(what, self.num_envs, actions.len())?;
        check_actions(actions, 2, active, || format!("{} ({what})", self.spec.id))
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
            return Err(Error::Message(format!(
                "{}: adversary kind `policy` needs a policy installed with \
                 set_adversary_policy before stepping",
                self.spec.id
            )));
        };
        self.run_pass(Pass::AfterAgent, actions, actions);
        self.write_mirrored(&mut slot);
        let batch = MirroredBatch {
            states: &slot.states,
            goals: &slot.goals,
            active: &slot.active,
            episodes: &self.record.episode,
            codec: &self.codec,
        };
        let acted = slot.policy.act(&batch, &mut slot.actions);
        let checked = acted.and_then(|()| {
            self.validate_actions(
                &slot.actions,
                "adversary policy actions",
                Some(&slot.active),
            )
        });
        if let Err(error) = checked {
            self.policy = Some(slot);
            return Err(error);
        }
        self.run_pass(Pass::AfterAdversary, actions, &slot.actions);
        self.policy = Some(slot);
        Ok(())
    }

    /// Writes every env's state as its adversary sees it: cursors swapped, anti-goal as goal.
    fn write_mirrored(&self, slot: &mut PolicySlot) {
        let state_len = self.codec.state_len();
        let n = self.config.n;
        with_words!(&self.words, packed => {
            self.write_packed_rows(&packed.digits, &mut slot.states, state_len, |env, cursors| {
                cursors[0] = self.adversary_cursor[env] as u8;
                cursors[1] = self.cursor[env] as u8;
            });
            self.write_packed_rows(&packed.anti_goal, &mut slot.goals, n, |_, _| {});
        });
        for (active, &won) in slot.active.iter_mut().zip(&self.record.terminated) {
            *active = !won;
        }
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

// ---------------------------------------------------------------------------------------
// Reset
// ---------------------------------------------------------------------------------------

/// The competent adversary's target digit for goal digit `goal`.
#[inline]
fn anti_goal_digit(goal: u64, values: u64, anti_goal: AntiGoal) -> u64 {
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

fn reset_all(env: &mut DigitFlip) {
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
fn step_chunk<W: Word, const WORDS: usize>(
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

const ADVERSARY_NONE: u8 = 0;
const ADVERSARY_RANDOM: u8 = 1;
const ADVERSARY_COMPETENT: u8 = 2;
/// The agent already moved (policy pass one); the adversary's actions are given.
const ADVERSARY_GIVEN: u8 = 3;

/// The fast path for envs whose digits fit one word (n * bits <= 64: every configuration
/// of the paper). The same transition as [`step_chunk`], written as one loop over plain
/// slices with selects instead of branches so that LLVM vectorises it across envs (AVX2
/// variable shifts and blends, four envs per instruction). Auto-reset runs afterwards,
/// only for the chunks where some env finished.
fn step_one_word<W: Word, const ADVERSARY: u8>(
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
        self.validate_actions(actions, "agent actions", None)?;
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
        self.policy = Some(PolicySlot {
            policy,
            states: vec![0; n * self.codec.state_len()],
            goals: vec![0; n * self.config.n],
            active: vec![false; n],
            actions: vec![0; n],
        });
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
            slot.policy.save_state(out);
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
        super::restore_record(&mut self.record, input)?;
        if let Some(slot) = &mut self.policy {
            slot.policy.restore_state(input)?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Analytic helpers
// ---------------------------------------------------------------------------------------

/// The paper's state-space size `|S| = n (r + 1)^n` (digits times agent cursor), as a float
/// (it overflows integers for large n).
pub fn state_space_size(n: usize, r: u32) -> f64 {
    n as f64 * (r as f64 + 1.0).powi(n as i32)
}

/// `log10 |S|`, exact enough for the difficulty figure at any size.
pub fn state_space_size_log10(n: usize, r: u32) -> f64 {
    (n as f64).log10() + n as f64 * (r as f64 + 1.0).log10()
}

/// The fewest agent steps from `(digits, cursor)` to `goal` with no adversary: every digit
/// needs `(g - v) mod (r + 1)` flips, and the cursor must travel forward to the farthest
/// mismatched digit, flipping each on the way.
pub fn optimal_steps(r: u32, digits: &[u8], cursor: usize, goal: &[u8]) -> u32 {
    let n = digits.len();
    let values = r + 1;
    let mut flips = 0u32;
    let mut farthest = None;
    for (position, (&value, &target)) in digits.iter().zip(goal).enumerate() {
        if value != target {
            flips += (target as u32 + values - value as u32) % values;
            let distance = (position + n - cursor) % n;
            farthest = farthest.max(Some(distance as u32));
        }
    }
    flips + farthest.unwrap_or(0)
}

/// The scripted optimal policy: flip while the digit under the cursor differs from the
/// goal, else move. Reaches the goal in exactly [`optimal_steps`] steps with no adversary.
pub fn optimal_action(digits: &[u8], cursor: usize, goal: &[u8]) -> u32 {
    if digits[cursor] != goal[cursor] { 0 } else { 1 }
}

/// The optimal policy over a batch of compact rows: the baseline and the test oracle.
#[derive(Clone, Debug)]
pub struct ScriptedOptimal {
    pub n: usize,
    pub state_len: usize,
}

impl ScriptedOptimal {
    pub fn for_env(env: &DigitFlip) -> Self {
        ScriptedOptimal {
            n: env.config.n,
            state_len: env.codec.state_len(),
        }
    }

    /// One action per (state, goal) row pair.
    pub fn act_rows(&self, states: &[u8], goals: &[u8], actions: &mut [u32]) {
        let n = self.n;
        for ((state, goal), action) in states
            .chunks_exact(self.state_len)
            .zip(goals.chunks_exact(n))
            .zip(actions.iter_mut())
        {
            *action = optimal_action(&state[..n], state[n] as usize, goal);
        }
    }
}

/// Acting optimally toward the mirrored goal (the anti-goal) from the mirrored state is
/// exactly the competent adversary: the contract tests use this to check mirroring.
impl AdversaryPolicy<u8> for ScriptedOptimal {
    fn act(&mut self, batch: &MirroredBatch<'_, u8>, actions: &mut [u32]) -> Result<()> {
        self.act_rows(batch.states, batch.goals, actions);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_fits_digits() {
        assert!(Packing::narrow(9, 4) && Packing::narrow(8, 9) && !Packing::narrow(9, 9));
        let packing = Packing::new(9, 4, 32);
        assert_eq!((packing.bits, packing.words), (3, 1));
        let packing = Packing::new(64, 254, 64);
        assert_eq!((packing.bits, packing.words), (8, 8));
        let packing = Packing::new(64, 1, 64);
        assert_eq!((packing.bits, packing.words), (1, 1));
        let packing = Packing::new(64, 1, 32);
        assert_eq!((packing.bits, packing.words), (1, 2));
        let packing = Packing::new(9, 3, 64);
        assert_eq!(packing.bits, 2);
        let mut row = [0u64; 1];
        let (_, shift) = packing.locate::<1>(8);
        for expected in [1, 2, 3, 0, 1] {
            row[0] = packing.flipped(row[0], shift);
            assert_eq!((row[0] >> shift) & packing.mask, expected);
        }
    }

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

    /// Digits by groups are the digits of one multiplication per digit, for every digit
    /// count, every tail length and every value count with and without a table.
    #[test]
    fn grouped_digits_match_the_fraction_chain() {
        let key = StreamKey::new(&[17]);
        for values in 2..=20u64 {
            let r = values as u32 - 1;
            let bits = Packing::digit_bits(r);
            for n in 1..=(64 / bits as usize).min(draws_per_value(values)) {
                let packing = Packing::new(n, r, 64);
                assert!(packing.one_value_per_board());
                for counter in 0..200 {
                    let value = key.draw(counter);
                    let mut fraction = Fraction(value);
                    let mut expected = 0u64;
                    for position in 0..n as u32 {
                        expected |= fraction.below(values) << (position * bits);
                    }
                    assert_eq!(
                        packing.digits_of_one_value(value),
                        expected,
                        "values {values}, n {n}, value {value:#x}"
                    );
                }
            }
        }
    }

    #[test]
    fn optimal_steps_counts_flips_and_moves() {
        // Digit 2 needs 3 flips (1 -> 4 with r = 4), cursor at 0 must move twice.
        assert_eq!(optimal_steps(4, &[0, 0, 1], 0, &[0, 0, 4]), 5);
        // Wrap-around: cursor at 2, mismatch at 0, one move around.
        assert_eq!(optimal_steps(4, &[3, 0, 0], 2, &[4, 0, 0]), 2);
        assert_eq!(optimal_steps(4, &[1, 2], 1, &[1, 2]), 0);
    }

    #[test]
    fn state_space_matches_paper() {
        assert_eq!(state_space_size(4, 2), 4.0 * 81.0);
        assert!((state_space_size_log10(9, 4) - (9f64 * 5f64.powi(9)).log10()).abs() < 1e-12);
    }
}
