//! A tiny deterministic random number generator for weight initialization.
//!
//! SplitMix64 (Steele, Lea and Flood, 2014) is enough for drawing initial weights: it
//! passes BigCrush, has a 64-bit state that a `u64` seed fills directly, and keeps `nn`
//! free of the `rand` crate and of any global generator.

/// SplitMix64: a 64-bit state advanced by a Weyl sequence and mixed by a finalizer.
#[derive(Clone, Debug)]
pub(super) struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// Creates a generator whose whole stream is fixed by `seed`.
    pub(super) fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// Returns the next 64 random bits.
    pub(super) fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut mixed = self.state;
        mixed = (mixed ^ (mixed >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        mixed = (mixed ^ (mixed >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        mixed ^ (mixed >> 31)
    }

    /// Returns a float uniform on `[0, 1)` built from the top 24 bits, so every value is
    /// exactly representable in `f32`.
    pub(super) fn next_unit_f32(&mut self) -> f32 {
        const SCALE: f32 = 1.0 / (1u32 << 24) as f32;
        (self.next_u64() >> 40) as f32 * SCALE
    }

    /// Returns a float uniform on `[-bound, bound)`.
    pub(super) fn next_symmetric_f32(&mut self, bound: f32) -> f32 {
        (2.0 * self.next_unit_f32() - 1.0) * bound
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_reference_splitmix64_stream() {
        // First outputs of the reference C implementation seeded with 1234567.
        let mut generator = SplitMix64::new(1_234_567);
        assert_eq!(generator.next_u64(), 6_457_827_717_110_365_317);
        assert_eq!(generator.next_u64(), 3_203_168_211_198_807_973);
    }

    /// The crate's `rng::Stream::splitmix64` gives this generator's outputs bit for bit
    /// (the check before one of the two is removed).
    #[test]
    fn crate_stream_gives_the_same_outputs() {
        for seed in [0, 1, 5, 7, 8, 1_234_567, u64::MAX, 0x9E37_79B9_7F4A_7C15] {
            let mut ours = SplitMix64::new(seed);
            let mut crate_stream = crate::rng::Stream::splitmix64(seed);
            for index in 0..20_000 {
                match index % 3 {
                    0 => assert_eq!(ours.next_u64(), crate_stream.next_u64()),
                    1 => assert_eq!(
                        ours.next_unit_f32().to_bits(),
                        crate_stream.next_f32().to_bits()
                    ),
                    _ => {
                        let bound = 0.001 + index as f32 * 0.37;
                        assert_eq!(
                            ours.next_symmetric_f32(bound).to_bits(),
                            crate_stream.next_symmetric_f32(bound).to_bits()
                        )
                    }
                }
            }
        }
    }

    #[test]
    fn unit_floats_stay_in_range() {
        let mut generator = SplitMix64::new(7);
        for _ in 0..10_000 {
            let value = generator.next_unit_f32();
            assert!((0.0..1.0).contains(&value));
        }
    }
}
