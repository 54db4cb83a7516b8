//! How DigitFlip packs a board's digits into words, and draws digits into them.

use super::MAX_DIGITS;
use crate::rng::{Fraction, draws_per_value};

/// The integer type digits are packed into: `u32` when a board fits 32 bits (eight envs
/// per AVX2 instruction), `u64` otherwise.
pub(super) trait Word:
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

/// How digits pack into words.
#[derive(Clone, Copy, Debug)]
pub(super) struct Packing {
    pub(super) n: usize,
    /// `r + 1`.
    pub(super) values: u64,
    pub(super) bits: u32,
    pub(super) mask: u64,
    pub(super) per_word: usize,
    pub(super) words: usize,
    /// Digits drawn from one 64-bit random value at reset.
    pub(super) digits_per_draw: usize,
    /// How a one-value board's digits come out of its random value, several per
    /// multiplication (see [`Packing::digits_of_one_value`]).
    groups: DigitGroups,
    /// `(word index << 8) | shift` of each digit position.
    pub(super) locate: [u16; MAX_DIGITS],
}

impl Packing {
    /// Bits one digit of `0..=r` takes.
    pub(super) fn digit_bits(r: u32) -> u32 {
        (u32::BITS - r.leading_zeros()).max(1)
    }

    /// Whether a board packs into one `u32` word per env.
    pub(super) fn narrow(n: usize, r: u32) -> bool {
        n as u32 * Self::digit_bits(r) <= 32
    }

    pub(super) fn new(n: usize, r: u32, word_bits: u32) -> Self {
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
    pub(super) fn one_value_per_board(&self) -> bool {
        self.n <= self.digits_per_draw
    }

    /// The `n` digits that a [`Fraction`] chain over `value` draws (the first in the lowest
    /// bits), when [`Packing::one_value_per_board`]. `k` draws of the chain are one
    /// multiplication by `values^k`: its high word is the `k` digits as a base-`values`
    /// number (first digit most significant) and its low word the fraction after them. So
    /// the digits come `k` at a time, unpacked by a table; the same digits, a fraction of
    /// the multiplications and shifts.
    #[inline(always)]
    pub(super) fn digits_of_one_value(&self, value: u64) -> u64 {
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
    pub(super) fn locate<const W: usize>(&self, position: u32) -> (usize, u32) {
        if W == 1 {
            (0, position * self.bits)
        } else {
            let packed = self.locate[position as usize & (MAX_DIGITS - 1)];
            ((packed >> 8) as usize, (packed & 0xff) as u32)
        }
    }

    #[inline(always)]
    pub(super) fn set_digit<W: Word>(&self, row: &mut [W], position: usize, value: u64) {
        let (word, shift) = self.locate::<0>(position as u32);
        let mask = W::from_u64(self.mask);
        row[word] = (row[word] & !(mask << shift)) | (W::from_u64(value) << shift);
    }

    /// Digit at `shift` of `word`.
    #[inline(always)]
    pub(super) fn digit_at<W: Word>(&self, word: W, shift: u32) -> W {
        (word >> shift) & W::from_u64(self.mask)
    }

    /// Writes the `n` digits of a packed row as bytes, word by word with running shifts.
    #[inline]
    pub(super) fn unpack<W: Word>(&self, row: &[W], out: &mut [u8]) {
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
    pub(super) fn unpack_word(&self, word: u64, out: &mut [u8]) {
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
    pub(super) fn flipped<W: Word>(&self, word: W, shift: u32) -> W {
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
    pub(super) fn moved(&self, cursor: u32) -> u32 {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::StreamKey;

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
}
