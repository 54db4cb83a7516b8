//! Counter-based random streams.
//!
//! Every random number igoal draws comes from a pure function of a *stream key* and a
//! *counter*: `draw(key, counter)`. A stream key is derived from `(seed, env id, episode)` (or
//! any other tuple of integers), so no generator state is shared between environments or
//! threads and a result never depends on how the batch was split across rayon workers. The
//! mixing function is SplitMix64's finaliser, which passes BigCrush when used as a counter
//! based generator and costs a handful of integer operations, so it vectorises inside the
//! branch-free env kernels.
//!
//! ```
//! use igoal::rng::{StreamKey, uniform_below};
//! let key = StreamKey::new(&[42, 7, 0]);
//! let a = key.draw(0);
//! assert_eq!(a, StreamKey::new(&[42, 7, 0]).draw(0));
//! assert_ne!(a, key.draw(1));
//! assert!(uniform_below(a, 10) < 10);
//! ```

/// The golden-ratio increment of SplitMix64.
const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function: a bijective avalanche mix of 64 bits.
#[inline(always)]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The key of one random stream; `draw(counter)` gives its `counter`-th value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct StreamKey(pub u64);

impl StreamKey {
    /// Derives a key from a tuple of integers, e.g. `[seed, env_id, episode]`. Different tuples
    /// (also of different lengths) give unrelated streams.
    #[inline]
    pub fn new(parts: &[u64]) -> Self {
        let mut key = mix64(parts.len() as u64 ^ 0x6A09_E667_F3BC_C908);
        for &part in parts {
            key = mix64(key ^ mix64(part.wrapping_add(GOLDEN)));
        }
        StreamKey(key)
    }

    /// The `counter`-th 64-bit value of this stream.
    #[inline(always)]
    pub fn draw(self, counter: u64) -> u64 {
        mix64(self.0.wrapping_add(counter.wrapping_mul(GOLDEN)))
    }

    /// A uniform float in `[0, 1)` with 24 bits of precision.
    #[inline(always)]
    pub fn draw_f32(self, counter: u64) -> f32 {
        (self.draw(counter) >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// A uniform float in `[0, 1)` with 53 bits of precision.
    #[inline(always)]
    pub fn draw_f64(self, counter: u64) -> f64 {
        (self.draw(counter) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// Maps a uniform 64-bit value to `0..bound` by Lemire's multiply-high. The bias is at most
/// `bound / 2^64`, far below anything an experiment can observe, and the map is branch-free.
#[inline(always)]
pub fn uniform_below(value: u64, bound: u64) -> u64 {
    ((value as u128 * bound as u128) >> 64) as u64
}

/// Many small uniform integers from one 64-bit value (the batched form of Lemire's method):
/// each draw multiplies the remaining 64-bit fraction by the bound, keeping the high word as
/// the result and the low word as the next fraction. Take at most
/// [`draws_per_value`]`(bound)` draws from one value: then every result keeps at least 32
/// bits of precision and its bias stays below 2^-32. Env resets use this: DigitFlip(9, 4)
/// draws its 9 digits from one value, and separate values give independent dependency
/// chains that the CPU overlaps.
#[derive(Clone, Copy, Debug)]
pub struct Fraction(pub u64);

impl Fraction {
    /// Uniform in `0..bound`.
    #[inline(always)]
    pub fn below(&mut self, bound: u64) -> u64 {
        let product = self.0 as u128 * bound as u128;
        self.0 = product as u64;
        (product >> 64) as u64
    }
}

/// How many draws below `bound` one [`Fraction`] gives with 32 bits of precision left.
pub fn draws_per_value(bound: u64) -> usize {
    let mut count = 0;
    let mut product = 1u64;
    while product.saturating_mul(bound) <= 1 << 32 {
        product *= bound;
        count += 1;
    }
    count.max(1)
}

/// The key of episode `episode` of env `env` under a per-seed key: two mixes, and distinct
/// for every (env < 2^32, episode < 2^32) pair since `mix64` is a bijection.
#[inline(always)]
pub fn episode_key(seed_key: StreamKey, env: u64, episode: u32) -> StreamKey {
    StreamKey(mix64(seed_key.0 ^ mix64((env << 32) | episode as u64)))
}

/// A small sequential generator for code that is not per-env (initialisation, sampling in
/// the learner); it is still a pure function of its key and position.
#[derive(Clone, Debug)]
pub struct Stream {
    key: StreamKey,
    counter: u64,
}

impl Stream {
    pub fn new(key: StreamKey) -> Self {
        Stream { key, counter: 0 }
    }

    /// SplitMix64 (Steele, Lea and Flood, 2014) seeded with `seed`: its state after n outputs
    /// is `seed + n * GOLDEN` and its output the finaliser of the state, so it is the stream
    /// keyed by `seed` from counter 1 (the reference C implementation's outputs; `nn` draws
    /// its initial weights from it).
    pub fn splitmix64(seed: u64) -> Self {
        Stream {
            key: StreamKey(seed),
            counter: 1,
        }
    }

    /// Draws taken so far: with the key, all a checkpoint needs to continue the stream.
    pub fn counter(&self) -> u64 {
        self.counter
    }

    /// Continues the stream at `counter` draws (a resumed checkpoint).
    pub fn set_counter(&mut self, counter: u64) {
        self.counter = counter;
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let value = self.key.draw(self.counter);
        self.counter += 1;
        value
    }

    /// Uniform in `0..bound`.
    #[inline]
    pub fn below(&mut self, bound: u64) -> u64 {
        uniform_below(self.next_u64(), bound)
    }

    /// Uniform in `[0, 1)`.
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Uniform in `[-bound, bound)`.
    #[inline]
    pub fn next_symmetric_f32(&mut self, bound: f32) -> f32 {
        (2.0 * self.next_f32() - 1.0) * bound
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_matches_the_reference_stream() {
        // First outputs of the reference C implementation seeded with 1234567.
        let mut generator = Stream::splitmix64(1_234_567);
        assert_eq!(generator.next_u64(), 6_457_827_717_110_365_317);
        assert_eq!(generator.next_u64(), 3_203_168_211_198_807_973);
    }

    #[test]
    fn splitmix64_is_the_generator_nn_had() {
        // Folds of 10000 alternating draws (u64, then the bits of a symmetric f32 with bound
        // 0.125) of the former `nn::rng::SplitMix64`, computed from it before it was removed
        // (the commit before this one checked the two bit for bit): initial weights are the
        // same.
        for (seed, expected) in [
            (0, 2_231_588_405_393_347_600u64),
            (42, 17_572_704_862_934_262_676),
            (1_234_567, 13_675_157_095_633_276_245),
        ] {
            let mut generator = Stream::splitmix64(seed);
            let mut fold = 0u64;
            for index in 0..10_000 {
                let value = if index % 2 == 0 {
                    generator.next_u64()
                } else {
                    generator.next_symmetric_f32(0.125).to_bits() as u64
                };
                fold = fold.rotate_left(5) ^ value;
            }
            assert_eq!(fold, expected, "seed {seed}");
        }
        let mut generator = Stream::splitmix64(7);
        for _ in 0..10_000 {
            assert!((0.0..1.0).contains(&generator.next_f32()));
        }
    }

    #[test]
    fn streams_are_distinct_and_uniformish() {
        let a = StreamKey::new(&[1, 2, 3]);
        let b = StreamKey::new(&[1, 2, 4]);
        let c = StreamKey::new(&[1, 2]);
        assert_ne!(a, b);
        assert_ne!(a, c);
        let mut counts = [0u32; 10];
        for i in 0..100_000 {
            counts[uniform_below(a.draw(i), 10) as usize] += 1;
        }
        for &count in &counts {
            assert!((9_500..10_500).contains(&count), "{counts:?}");
        }
    }

    #[test]
    fn fractions_are_uniform() {
        let key = StreamKey::new(&[5]);
        for bound in [2u64, 5, 10, 255] {
            let mut counts = vec![0u32; bound as usize];
            let per_value = draws_per_value(bound);
            let total = 20_000 * bound as usize;
            for index in 0..total.div_ceil(per_value) {
                let mut fraction = Fraction(key.draw(index as u64));
                for _ in 0..per_value {
                    counts[fraction.below(bound) as usize] += 1;
                }
            }
            let expected = (total.div_ceil(per_value) * per_value) as f64 / bound as f64;
            for &count in &counts {
                assert!(
                    (count as f64 - expected).abs() < 0.06 * expected,
                    "bound {bound}: {counts:?}"
                );
            }
        }
    }

    #[test]
    fn draws_per_value_keeps_precision() {
        assert_eq!(draws_per_value(2), 32);
        assert_eq!(draws_per_value(5), 13);
        assert_eq!(draws_per_value(255), 4);
        assert_eq!(draws_per_value(1 << 33), 1);
    }

    #[test]
    fn episode_keys_differ() {
        let seed = StreamKey::new(&[1]);
        let mut keys: Vec<u64> = (0..64)
            .flat_map(|env| (0..64).map(move |ep| episode_key(seed, env, ep).0))
            .collect();
        keys.sort_unstable();
        keys.dedup();
        assert_eq!(keys.len(), 64 * 64);
    }

    #[test]
    fn floats_in_unit_interval() {
        let key = StreamKey::new(&[9]);
        for i in 0..10_000 {
            let x = key.draw_f32(i);
            assert!((0.0..1.0).contains(&x));
            let y = key.draw_f64(i);
            assert!((0.0..1.0).contains(&y));
        }
    }
}
