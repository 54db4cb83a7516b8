//! BitFlip(n): the bit-flipping task of Hindsight Experience Replay (Andrychowicz et al.,
//! 2017), the baseline for HER's "n up to 50" claim.
//!
//! | item | value |
//! |---|---|
//! | state row (`u8`) | `[b_0, ..., b_{n-1}]`, each 0 or 1 |
//! | goal row (`u8`) | `[g_0, ..., g_{n-1}]`, uniform and `!= b` at reset (SB3 fixes it; we do not) |
//! | actions | `i` in `0..n` flips bit `i` |
//! | reward | 0 if `b == g` after the step, else -1 |
//! | termination | success |
//! | truncation | `max_steps` steps without success (default `n`) |
//! | adversary | none (BitFlip has no adversary slot) |
//!
//! Encodings: both `one-hot` and `raw` write the bits as 0.0/1.0; a one-hot block of a bit
//! would only duplicate it.
//!
//! Layout: bits packed into `u64` words, env-major (n = 50 is one word); a step is one XOR
//! and a comparison per word.

use super::adversary::{AdversaryKind, AdversaryPolicy};
use super::encode::{Encoding, InputLayout, debug_check_rows, write_raw};
use super::parallel::{
    SplitColumns, for_each_chunk, for_each_row_chunk, split_column, split_inputs,
};
use super::{BatchEnv, EncodedLen, EnvSpec, RowCodec, StepRecord, StepSlices, check_actions};
use crate::checkpoint::{Decoder, Encoder};
use crate::error::{Error, Result};
use crate::rng::StreamKey;

/// Largest bit count.
pub const MAX_BITS: usize = 256;
const STREAM_TAG: u64 = 0xB17_F119;

// ---------------------------------------------------------------------------------------
// Config and spec
// ---------------------------------------------------------------------------------------

#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BitFlipConfig {
    /// Number of bits, `1..=256`.
    pub n: usize,
    /// Step limit; `None` means `n`.
    pub max_steps: Option<u32>,
}

impl BitFlipConfig {
    pub fn new(n: usize) -> Self {
        BitFlipConfig { n, max_steps: None }
    }

    pub fn max_steps(&self) -> u32 {
        self.max_steps.unwrap_or(self.n as u32)
    }

    pub fn id(&self) -> String {
        format!("bitflip:{}", self.n)
    }

    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_BITS).contains(&self.n) {
            return Err(Error::parameter(
                "BitFlip n",
                format!("n = {} bits; n must be in 1..={MAX_BITS}", self.n),
            ));
        }
        if self.max_steps == Some(0) {
            return Err(Error::parameter(
                "BitFlip max_steps",
                "max_steps = 0 would truncate every episode before it starts; use >= 1",
            ));
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Codec
// ---------------------------------------------------------------------------------------

#[derive(Clone, Debug)]
pub struct BitFlipCodec {
    n: usize,
}

impl RowCodec<u8> for BitFlipCodec {
    fn state_len(&self) -> usize {
        self.n
    }

    fn goal_len(&self) -> usize {
        self.n
    }

    fn encoded_len(&self, _encoding: Encoding) -> EncodedLen {
        EncodedLen {
            observation: self.n,
            goal: self.n,
        }
    }

    fn encode(&self, states: &[u8], goals: &[u8], _encoding: Encoding, out: &mut [f32]) {
        let n = self.n;
        debug_check_rows(states.len(), n, goals.len(), n);
        let rows = states
            .chunks_exact(n)
            .zip(goals.chunks_exact(n))
            .zip(out.chunks_exact_mut(2 * n));
        for ((state, goal), input) in rows {
            let (observation, goal_input) = input.split_at_mut(n);
            write_raw(state, observation);
            write_raw(goal, goal_input);
        }
    }

    fn input_layout(&self, _encoding: Encoding) -> Option<InputLayout> {
        Some(InputLayout::packed(self.n, &vec![None; 2 * self.n]))
    }

    fn achieved_goals(&self, states: &[u8], out: &mut [u8]) {
        out.copy_from_slice(states);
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
        row.iter()
            .find(|&&bit| bit > 1)
            .map(|bit| format!("bit value {bit} is neither 0 nor 1"))
    }

    fn goal_row_problem(&self, row: &[u8]) -> Option<String> {
        self.state_row_problem(row)
    }
}

// ---------------------------------------------------------------------------------------
// State columns
// ---------------------------------------------------------------------------------------

/// A batch of BitFlip envs over structure-of-arrays columns.
pub struct BitFlip {
    config: BitFlipConfig,
    spec: EnvSpec,
    codec: BitFlipCodec,
    num_envs: usize,
    words: usize,
    seed: u64,
    bits: Vec<u64>,
    goal: Vec<u64>,
    /// Rewards, flags, counters and final states of the last step.
    record: StepRecord<u8>,
}

#[derive(Clone, Copy)]
struct KernelParams {
    n: usize,
    words: usize,
    max_steps: u32,
    seed: u64,
}

struct Columns<'a> {
    words: usize,
    n: usize,
    bits: &'a mut [u64],
    goal: &'a mut [u64],
    record: StepSlices<'a, u8>,
    actions: &'a [u32],
}

impl SplitColumns for Columns<'_> {
    fn num_envs(&self) -> usize {
        self.record.steps.len()
    }

    fn split_at(self, mid: usize) -> (Self, Self) {
        let (bits_l, bits_r) = split_column(self.bits, mid, self.words);
        let (goal_l, goal_r) = split_column(self.goal, mid, self.words);
        let (record_l, record_r) = self.record.split_at(mid);
        let (actions_l, actions_r) = split_inputs(self.actions, mid);
        let half = |bits, goal, record, actions| Columns {
            words: self.words,
            n: self.n,
            bits,
            goal,
            record,
            actions,
        };
        (
            half(bits_l, goal_l, record_l, actions_l),
            half(bits_r, goal_r, record_r, actions_r),
        )
    }
}

impl BitFlip {
    pub fn new(config: BitFlipConfig, num_envs: usize) -> Result<Self> {
        config.validate()?;
        super::registry::check_num_envs(num_envs, 16 + 16 + 13 + config.n)?;
        let words = config.n.div_ceil(64);
        let codec = BitFlipCodec { n: config.n };
        let spec = EnvSpec {
            id: config.id(),
            state_len: config.n,
            goal_len: config.n,
            dtype: "uint8",
            num_actions: config.n,
            max_steps: config.max_steps(),
            one_hot: codec.encoded_len(Encoding::OneHot),
            raw: codec.encoded_len(Encoding::Raw),
            adversary: AdversaryKind::None,
            state_bounds: vec![(0.0, 1.0); config.n],
            goal_bounds: vec![(0.0, 1.0); config.n],
        };
        let mut env = BitFlip {
            spec,
            codec,
            num_envs,
            words,
            seed: 0,
            bits: vec![0; words * num_envs],
            goal: vec![0; words * num_envs],
            record: StepRecord::new(num_envs, config.n),
            config,
        };
        env.reset(0);
        Ok(env)
    }

    pub fn config(&self) -> &BitFlipConfig {
        &self.config
    }

    fn params(&self) -> KernelParams {
        KernelParams {
            n: self.config.n,
            words: self.words,
            max_steps: self.spec.max_steps,
            seed: self.seed,
        }
    }

    fn columns<'a>(&'a mut self, actions: &'a [u32]) -> Columns<'a> {
        Columns {
            words: self.words,
            n: self.config.n,
            bits: &mut self.bits,
            goal: &mut self.goal,
            record: self.record.slices(),
            actions,
        }
    }

    /// Overwrites env `env`'s bits and goal from compact rows; its step counter restarts.
    pub fn load_state(&mut self, env: usize, state: &[u8], goal: &[u8]) -> Result<()> {
        let n = self.config.n;
        if env >= self.num_envs {
            return Err(Error::parameter(
                "env index",
                format!("{env} >= batch size {}", self.num_envs),
            ));
        }
        Error::check_len("BitFlip state row", n, state.len())?;
        Error::check_len("BitFlip goal row", n, goal.len())?;
        if state.iter().chain(goal).any(|&b| b > 1) {
            return Err(Error::parameter("BitFlip row", "bits must be 0 or 1"));
        }
        let range = env * self.words..(env + 1) * self.words;
        pack_bits(state, &mut self.bits[range.clone()]);
        pack_bits(goal, &mut self.goal[range]);
        self.record.steps[env] = 0;
        Ok(())
    }
}

fn pack_bits(bits: &[u8], words: &mut [u64]) {
    words.fill(0);
    for (position, &bit) in bits.iter().enumerate() {
        words[position / 64] |= (bit as u64) << (position % 64);
    }
}

fn unpack_bits(words: &[u64], out: &mut [u8]) {
    for (position, slot) in out.iter_mut().enumerate() {
        *slot = ((words[position / 64] >> (position % 64)) & 1) as u8;
    }
}

// ---------------------------------------------------------------------------------------
// Reset
// ---------------------------------------------------------------------------------------

/// Mask of the valid bits of word `index` for `n` bits.
#[inline]
fn word_mask(n: usize, index: usize) -> u64 {
    let valid = n.saturating_sub(index * 64).min(64);
    if valid == 64 {
        u64::MAX
    } else {
        (1u64 << valid) - 1
    }
}

fn reset_env(
    params: &KernelParams,
    env: usize,
    episode: u32,
    bits: &mut [u64],
    goal: &mut [u64],
    steps: &mut u32,
) {
    let key = StreamKey::new(&[params.seed, env as u64, episode as u64, STREAM_TAG]);
    let mut counter = 0;
    for (index, word) in bits.iter_mut().enumerate() {
        *word = key.draw(counter) & word_mask(params.n, index);
        counter += 1;
    }
    loop {
        for (index, word) in goal.iter_mut().enumerate() {
            *word = key.draw(counter) & word_mask(params.n, index);
            counter += 1;
        }
        if goal != bits {
            break;
        }
    }
    *steps = 0;
}

fn reset_chunk(params: &KernelParams, columns: Columns<'_>, first_env: usize) {
    let words = params.words;
    for env in 0..columns.record.steps.len() {
        let range = env * words..(env + 1) * words;
        columns.record.episode[env] = 0;
        reset_env(
            params,
            first_env + env,
            0,
            &mut columns.bits[range.clone()],
            &mut columns.goal[range],
            &mut columns.record.steps[env],
        );
    }
    columns.record.reward.fill(0.0);
    columns.record.terminated.fill(false);
    columns.record.truncated.fill(false);
}

// ---------------------------------------------------------------------------------------
// Step
// ---------------------------------------------------------------------------------------

/// `W` is the word count when known at compile time (1), or 0.
fn step_chunk<const W: usize>(params: &KernelParams, columns: Columns<'_>, first_env: usize) {
    let words = if W == 1 { 1 } else { params.words };
    let mut any_done = false;
    for env in 0..columns.record.steps.len() {
        let row = &mut columns.bits[env * words..(env + 1) * words];
        let goal = &columns.goal[env * words..(env + 1) * words];
        let action = columns.actions[env] as usize;
        let success = if W == 1 {
            row[0] ^= 1u64 << (action & 63);
            row[0] == goal[0]
        } else {
            row[action / 64] ^= 1u64 << (action % 64);
            row.iter()
                .zip(goal)
                .fold(true, |equal, (a, b)| equal & (a == b))
        };
        let steps = columns.record.steps[env] + 1;
        columns.record.steps[env] = steps;
        let truncated = !success & (steps >= params.max_steps);
        columns.record.reward[env] = if success { 0.0 } else { -1.0 };
        columns.record.terminated[env] = success;
        columns.record.truncated[env] = truncated;
        any_done |= success | truncated;
    }
    if !any_done {
        return;
    }
    let n = params.n;
    for env in 0..columns.record.steps.len() {
        if !(columns.record.terminated[env] | columns.record.truncated[env]) {
            continue;
        }
        let range = env * words..(env + 1) * words;
        unpack_bits(
            &columns.bits[range.clone()],
            &mut columns.record.final_states[env * n..(env + 1) * n],
        );
        let episode = columns.record.episode[env] + 1;
        columns.record.episode[env] = episode;
        reset_env(
            params,
            first_env + env,
            episode,
            &mut columns.bits[range.clone()],
            &mut columns.goal[range],
            &mut columns.record.steps[env],
        );
    }
}

impl BatchEnv for BitFlip {
    type Element = u8;
    type Codec = BitFlipCodec;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.num_envs
    }

    fn codec(&self) -> &BitFlipCodec {
        &self.codec
    }

    fn reset(&mut self, seed: u64) {
        self.seed = seed;
        let params = self.params();
        let columns = self.columns(&[]);
        for_each_chunk(columns, 0, &|chunk, first| {
            reset_chunk(&params, chunk, first)
        });
    }

    fn step(&mut self, actions: &[u32]) -> Result<()> {
        Error::check_len("agent actions", self.num_envs, actions.len())?;
        check_actions(actions, self.config.n, None, || self.spec.id.clone())?;
        let params = self.params();
        let columns = self.columns(actions);
        if params.words == 1 {
            for_each_chunk(columns, 0, &|chunk, first| {
                step_chunk::<1>(&params, chunk, first)
            });
        } else {
            for_each_chunk(columns, 0, &|chunk, first| {
                step_chunk::<0>(&params, chunk, first)
            });
        }
        Ok(())
    }

    fn record(&self) -> &StepRecord<u8> {
        &self.record
    }

    fn write_states(&self, out: &mut [u8]) {
        let (n, words) = (self.config.n, self.words);
        for_each_row_chunk(out, n, &|rows, first| {
            for (offset, row) in rows.chunks_exact_mut(n).enumerate() {
                let env = first + offset;
                unpack_bits(&self.bits[env * words..(env + 1) * words], row);
            }
        });
    }

    fn write_goals(&self, out: &mut [u8]) {
        let (n, words) = (self.config.n, self.words);
        for_each_row_chunk(out, n, &|rows, first| {
            for (offset, row) in rows.chunks_exact_mut(n).enumerate() {
                let env = first + offset;
                unpack_bits(&self.goal[env * words..(env + 1) * words], row);
            }
        });
    }

    fn set_adversary_policy(&mut self, _policy: Box<dyn AdversaryPolicy<u8>>) -> Result<()> {
        Err(Error::parameter(
            "adversary",
            format!(
                "{} has no adversary slot; use DigitFlip or CLEVR-Play",
                self.spec.id
            ),
        ))
    }

    fn save_state(&self, out: &mut Encoder) -> Result<()> {
        out.section("bitflip");
        out.u64(self.seed);
        out.slice(&self.bits);
        out.slice(&self.goal);
        super::save_record(&self.record, out);
        Ok(())
    }

    fn restore_state(&mut self, input: &mut Decoder) -> Result<()> {
        input.section("bitflip")?;
        self.seed = input.u64("seed")?;
        input.fill("bits", &mut self.bits)?;
        input.fill("goals", &mut self.goal)?;
        // Bits past `n` in an env's last word would make its goal unreachable.
        let n = self.config.n;
        let used = n - (self.words - 1) * 64;
        let spare = if used == 64 { 0 } else { u64::MAX << used };
        for (what, column) in [("bits", &self.bits), ("goals", &self.goal)] {
            let last_words = column.iter().skip(self.words - 1).step_by(self.words);
            if let Some(env) = last_words
                .map(|word| word & spare)
                .position(|word| word != 0)
            {
                return Err(Error::Message(format!(
                    "BitFlip env {env}'s {what} have bits set past its n = {n}"
                )));
            }
        }
        super::restore_record(&mut self.record, input, self.spec.max_steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn word_masks() {
        assert_eq!(word_mask(50, 0), (1 << 50) - 1);
        assert_eq!(word_mask(64, 0), u64::MAX);
        assert_eq!(word_mask(130, 2), 0b11);
    }

    #[test]
    fn pack_round_trip() {
        let bits: Vec<u8> = (0..130).map(|i| (i % 3 == 0) as u8).collect();
        let mut words = [0u64; 3];
        pack_bits(&bits, &mut words);
        let mut back = vec![0u8; 130];
        unpack_bits(&words, &mut back);
        assert_eq!(bits, back);
    }
}
