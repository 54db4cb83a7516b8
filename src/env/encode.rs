//! Observation encodings: how compact integer rows become the float rows a network reads.
//!
//! Encoders write straight into the learner's `f32` batch buffer, one `[observation | goal]`
//! row per sample, with no intermediate allocation.

use crate::config_enum::{ConfigName, config_enum};

config_enum! {
    /// How compact rows are turned into network inputs.
    #[names = "kebab-case"]
    #[derive(Default, Hash)]
    pub enum Encoding {
        /// Each integer becomes a one-hot block over its range (the paper's encoding).
        #[default]
        #[strum(to_string = "one-hot", serialize = "onehot")]
        OneHot,
        /// Each integer is written as its value, as a float.
        Raw,
    }
}

impl ConfigName for Encoding {
    const PARAMETER: &'static str = "encoding";
}

/// Writes one-hot blocks of width `width` for each value of `values` into `out`, which must
/// hold `values.len() * width` floats. Values must be below `width`.
#[inline]
pub fn write_one_hot(values: &[u8], width: usize, out: &mut [f32]) {
    debug_assert_eq!(out.len(), values.len() * width);
    out.fill(0.0);
    for (block, &value) in out.chunks_exact_mut(width).zip(values) {
        block[value as usize] = 1.0;
    }
}

/// Sets the ones of [`write_one_hot`] in `out`, which must already be zero: a codec that
/// encodes a whole batch zeroes it with one fill instead of one per block (three tiny
/// `memset`s per row were a visible share of HER sampling).
#[inline]
pub fn set_one_hot(values: &[u8], width: usize, out: &mut [f32]) {
    debug_assert_eq!(out.len(), values.len() * width);
    for (block, &value) in out.chunks_exact_mut(width).zip(values) {
        block[value as usize] = 1.0;
    }
}

/// Writes each value as a float.
#[inline]
pub fn write_raw(values: &[u8], out: &mut [f32]) {
    debug_assert_eq!(out.len(), values.len());
    for (slot, &value) in out.iter_mut().zip(values) {
        *slot = value as f32;
    }
}

/// `dst.copy_from_slice(src)` for the short rows of compact states and goals, inline.
///
/// Why: `copy_from_slice` of a length known only at run time is a call to `memcpy`, and
/// HER sampling copies five such rows (5 to 10 bytes each) per transition; the call cost
/// more than the copy. Up to 16 elements go through a fixed-size array copy (a jump on
/// the length, the same every call), longer rows through `copy_from_slice`.
///
/// # Panics
/// If the lengths differ.
#[inline(always)]
pub fn copy_row<E: Copy>(dst: &mut [E], src: &[E]) {
    macro_rules! fixed {
        ($($len:literal)*) => {
            match src.len() {
                $($len => {
                    let dst: &mut [E; $len] = dst.try_into().expect("rows of equal length");
                    let src: &[E; $len] = src.try_into().expect("rows of equal length");
                    *dst = *src;
                })*
                _ => dst.copy_from_slice(src),
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16)
}

/// `a == b` for short compact rows, inline: as with [`copy_row`], a slice comparison of a
/// run-time length is a call to `memcmp`, which cost more than the compare on EHER's
/// candidate goals (5 to 10 bytes each).
///
/// # Panics
/// If the lengths differ.
#[inline(always)]
pub fn rows_equal<E: Copy + PartialEq>(a: &[E], b: &[E]) -> bool {
    macro_rules! fixed {
        ($($len:literal)*) => {
            match a.len() {
                $($len => {
                    let a: &[E; $len] = a.try_into().expect("rows of equal length");
                    let b: &[E; $len] = b.try_into().expect("rows of equal length");
                    a == b
                })*
                _ => {
                    assert_eq!(a.len(), b.len(), "rows of equal length");
                    a == b
                }
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16)
}

/// Checks the lengths a codec's `encode` receives, in debug builds and tests.
#[inline]
pub fn debug_check_rows(states: usize, state_len: usize, goals: usize, goal_len: usize) {
    debug_assert_eq!(states % state_len.max(1), 0);
    debug_assert_eq!(goals % goal_len.max(1), 0);
    debug_assert_eq!(states / state_len.max(1), goals / goal_len.max(1));
}

/// Where each element of a compact `[state | goal]` row lands in its encoded input row,
/// for codecs whose [`encode`](super::RowCodec::encode) is that simple: what lets a
/// learner elsewhere (the JAX population, `src/algo/population/`) take compact rows and
/// encode them itself, bit for bit as the codec does.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InputLayout {
    /// One column per element: the state row's, then the goal row's.
    pub columns: Vec<InputColumn>,
    /// Elements in a state row (the rest are the goal row's).
    pub state_len: usize,
    /// The encoded row's width (`EncodedLen::input`).
    pub width: usize,
}

/// How one element of a compact row is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputColumn {
    /// Value `v` sets input `offset + v` to 1 (a one-hot block of inputs
    /// `offset..offset + width`).
    OneHot { offset: usize, width: usize },
    /// The value itself, as a float, at input `offset`.
    Raw { offset: usize },
}

impl InputLayout {
    /// The layout of consecutive columns from input 0: one-hot blocks of `widths[j]` for
    /// element `j`, or a raw input where `widths[j]` is `None`.
    pub fn packed(state_len: usize, widths: &[Option<usize>]) -> Self {
        let mut offset = 0;
        let columns = widths
            .iter()
            .map(|width| {
                let column = match *width {
                    Some(width) => InputColumn::OneHot { offset, width },
                    None => InputColumn::Raw { offset },
                };
                offset += width.unwrap_or(1);
                column
            })
            .collect();
        InputLayout {
            columns,
            state_len,
            width: offset,
        }
    }

    /// Encodes rows by the layout: `states` and `goals` hold as many whole rows each,
    /// `out` that many input rows of [`width`](Self::width) (the codec's own encoding,
    /// which the codecs' tests hold it to).
    pub fn encode<E: super::RowElement>(&self, states: &[E], goals: &[E], out: &mut [f32]) {
        let goal_len = self.columns.len() - self.state_len;
        out.fill(0.0);
        let rows = states
            .chunks_exact(self.state_len.max(1))
            .zip(goals.chunks_exact(goal_len.max(1)))
            .zip(out.chunks_exact_mut(self.width));
        for ((state, goal), input) in rows {
            for (column, value) in self.columns.iter().zip(state.iter().chain(goal)) {
                match *column {
                    InputColumn::OneHot { offset, .. } => input[offset + value.index()] = 1.0,
                    InputColumn::Raw { offset } => input[offset] = value.value(),
                }
            }
        }
    }
}
