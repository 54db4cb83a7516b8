//! The first layer over sparse rows: one-hot inputs as a gather-sum of weight rows.
//!
//! A one-hot encoded DigitFlip row has `2n + 2` non-zero inputs out of `2n (r + 1) + 2n`
//! (20 of 90 on (9,3), 20 of 198 on (9,9)), so the first layer's dense GEMM spends most of
//! its multiply-adds on zeros. Here a batch's non-zero inputs are listed once
//! ([`SparseRows`], built by one branch-free pass over the dense rows) and
//!
//! - the forward product `x · Wᵀ` of a row is the sum of the weight rows of its non-zero
//!   inputs, read from a transposed copy of the weight (`[inputs, outputs]`, one input's
//!   hidden-width weights contiguous; [`TransposedWeight`], rebuilt only when the network's
//!   parameters changed), summed in registers a block of 64 outputs at a time;
//! - the weight gradient `deltaᵀ · x` is a scatter-add of each row's delta into the
//!   transposed gradient rows of its non-zero inputs, transposed once into the network's
//!   `[outputs, inputs]` layout;
//! - the input gradient is never computed (the first layer's input needs none).
//!
//! Every non-zero input is kept with its value, so the products are exact for any row
//! (a row that is not one-hot is only slower, never wrong); the sums are the dense
//! product's in another order, equal up to float rounding.
//!
//! [`FirstLayer`] bundles the index list, the transposed weight and the gradient scratch:
//! a [`Workspace`](super::Workspace) or [`InferenceWorkspace`](super::InferenceWorkspace)
//! with sparse input on holds one, and so does EHER's pair scoring, which multiplies column
//! blocks of the first layer (`W_s [s; s']` and `W_g g`) through [`FirstLayer::product`].

use core::ops::Range;

use super::Mlp;

/// Outputs summed in registers at once: eight AVX2 registers of eight `f32`, enough
/// independent fused multiply-add chains to cover their latency.
const BLOCK: usize = 64;

/// The non-zero inputs of a batch of rows: for row `r`, `indices[starts[r]..starts[r + 1]]`
/// (column indices within the listed columns) and their `values`.
#[derive(Clone, Debug, Default)]
pub struct SparseRows {
    starts: Vec<u32>,
    indices: Vec<u32>,
    values: Vec<f32>,
    rows: usize,
    /// Every listed value is 1 (one-hot rows): sums need no multiplies.
    ones: bool,
}

impl SparseRows {
    /// Rows listed by the last [`fill`](Self::fill).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Non-zero inputs listed by the last [`fill`](Self::fill).
    pub fn non_zeros(&self) -> usize {
        self.starts.get(self.rows).map_or(0, |&end| end as usize)
    }

    /// Room for `rows` rows of `width` listed columns, so that [`fill`](Self::fill)
    /// allocates nothing (every column of a row may be non-zero).
    pub fn reserve(&mut self, rows: usize, width: usize) {
        let grow = |len: usize, needed: usize| needed.saturating_sub(len);
        self.starts.reserve(grow(self.starts.capacity(), rows + 1));
        let entries = rows * width;
        self.indices.reserve(grow(self.indices.capacity(), entries));
        self.values.reserve(grow(self.values.capacity(), entries));
    }

    /// Lists the non-zero values of `columns` of `rows` rows of `dense`, rows `stride`
    /// floats apart. Branch-free: every value is written at the next free slot and the
    /// slot advances only when it is non-zero. Grows once if the capacity is short.
    ///
    /// # Panics
    /// If `dense` is shorter than `rows` rows or `columns` does not fit in a row.
    pub fn fill(&mut self, dense: &[f32], rows: usize, stride: usize, columns: Range<usize>) {
        assert!(
            columns.end <= stride,
            "columns {columns:?} exceed the row width {stride}"
        );
        assert!(
            dense.len() >= rows * stride,
            "{} values hold fewer than {rows} rows of {stride}",
            dense.len()
        );
        let width = columns.len();
        let entries = rows * width;
        self.starts.resize(rows + 1, 0);
        // Every slot may be written (then overwritten): size them all, once.
        if self.indices.len() < entries {
            self.indices.resize(entries, 0);
            self.values.resize(entries, 0.0);
        }
        let mut count = 0usize;
        self.starts[0] = 0;
        for row in 0..rows {
            let start = row * stride + columns.start;
            let source = &dense[start..start + width];
            // Slots count..count + width are free: the row writes at most `width`.
            let indices = &mut self.indices[count..count + width];
            let values = &mut self.values[count..count + width];
            count += compress_row(source, indices, values);
            self.starts[row + 1] = count as u32;
        }
        self.rows = rows;
        // A fold without early exit, so it vectorises (`all` was a compare and a branch per
        // value).
        self.ones = self.values[..count]
            .iter()
            .fold(true, |ones, &value| ones & (value == 1.0));
    }

    /// The listed columns and values of `row`.
    #[inline]
    fn row(&self, row: usize) -> (&[u32], &[f32]) {
        let range = self.starts[row] as usize..self.starts[row + 1] as usize;
        (&self.indices[range.clone()], &self.values[range])
    }
}

/// Writes the column index and value of every non-zero of `source` to the front of
/// `indices` and `values` (each `source.len()` long) and returns how many there are. NaN
/// counts as non-zero (the dense product would carry it too).
#[inline]
fn compress_row(source: &[f32], indices: &mut [u32], values: &mut [f32]) -> usize {
    assert!(indices.len() == source.len() && values.len() == source.len());
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        // SAFETY: AVX2 is enabled at compile time (x86-64-v3); the lengths are checked above.
        unsafe { compress_row_avx2(source, indices, values) }
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    compress_row_scalar(source, indices, values, 0, 0)
}

/// The scalar compress from column `column` on, `written` slots already taken. Branch-free:
/// every value is written at the next free slot, which advances only past a non-zero.
#[inline]
fn compress_row_scalar(
    source: &[f32],
    indices: &mut [u32],
    values: &mut [f32],
    column: usize,
    mut written: usize,
) -> usize {
    for (column, &value) in source.iter().enumerate().skip(column) {
        // `written <= column < len`: always in bounds.
        indices[written] = column as u32;
        values[written] = value;
        written += usize::from(value != 0.0 || value.is_nan());
    }
    written
}

/// For each 8-bit mask of non-zero lanes, the lanes in order, padded with zeros: the
/// permutation that packs those lanes to the front of a vector of eight.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[repr(C, align(32))]
struct PackTable([[u32; 8]; 256]);

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
static PACK: PackTable = {
    let mut table = [[0u32; 8]; 256];
    let mut mask = 0;
    while mask < 256 {
        let (mut lane, mut slot) = (0, 0);
        while lane < 8 {
            if mask & (1 << lane) != 0 {
                table[mask][slot] = lane as u32;
                slot += 1;
            }
            lane += 1;
        }
        mask += 1;
    }
    PackTable(table)
};

/// [`compress_row`] eight lanes at a time: compare with zero, take the lane mask, pack the
/// non-zero lanes' columns and values to the front with one permutation from [`PACK`] and
/// store all eight (the next store overwrites the unused ones). The loop has no branch on
/// the data, so one-hot rows (a few ones among zeros) cost no mispredictions. The tail of
/// fewer than eight columns is the scalar loop.
///
/// # Safety
/// AVX2 must be available; `indices` and `values` must be at least `source.len()` long.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[target_feature(enable = "avx2")]
unsafe fn compress_row_avx2(source: &[f32], indices: &mut [u32], values: &mut [f32]) -> usize {
    use std::arch::x86_64::{
        __m256i, _CMP_NEQ_UQ, _mm256_add_epi32, _mm256_cmp_ps, _mm256_load_si256, _mm256_loadu_ps,
        _mm256_movemask_ps, _mm256_permutevar8x32_ps, _mm256_set1_epi32, _mm256_setzero_ps,
        _mm256_storeu_ps, _mm256_storeu_si256,
    };
    let len = source.len();
    let mut written = 0usize;
    let mut column = 0usize;
    while column + 8 <= len {
        // SAFETY: `column + 8 <= len` for the loads; the stores write slots
        // `written..written + 8` with `written <= column`, so within `len`; PACK's rows are
        // 32-byte aligned (`repr(align(32))`, each row 32 bytes).
        unsafe {
            let lanes = _mm256_loadu_ps(source.as_ptr().add(column));
            // Unordered not-equal: NaN counts as non-zero.
            let non_zero = _mm256_cmp_ps::<_CMP_NEQ_UQ>(lanes, _mm256_setzero_ps());
            let mask = _mm256_movemask_ps(non_zero) as usize;
            let order = _mm256_load_si256(PACK.0[mask].as_ptr().cast::<__m256i>());
            let columns = _mm256_add_epi32(order, _mm256_set1_epi32(column as i32));
            _mm256_storeu_si256(indices.as_mut_ptr().add(written).cast(), columns);
            let packed = _mm256_permutevar8x32_ps(lanes, order);
            _mm256_storeu_ps(values.as_mut_ptr().add(written), packed);
            written += mask.count_ones() as usize;
        }
        column += 8;
    }
    compress_row_scalar(source, indices, values, column, written)
}

/// A layer's weight transposed to `[inputs, outputs]`, tagged with the
/// [`Mlp::generation`] it was taken from, so that it is rebuilt only after the parameters
/// changed (an optimizer step, a target copy, a load).
#[derive(Clone, Debug, Default)]
pub struct TransposedWeight {
    generation: u64,
    values: Vec<f32>,
}

impl TransposedWeight {
    /// The first layer of `network`, `[inputs, outputs]` row-major, refreshed if stale.
    pub fn of(&mut self, network: &Mlp) -> &[f32] {
        let (inputs, outputs) = network.layer_shape(0);
        let len = inputs * outputs;
        if self.generation != network.generation() || self.values.len() != len {
            if self.values.len() < len {
                self.values.resize(len, 0.0);
            }
            self.values.truncate(len);
            transpose(network.weight(0), outputs, inputs, &mut self.values);
            self.generation = network.generation();
        }
        &self.values
    }
}

/// `destination [columns, rows] = sourceᵀ`, `source` `[rows, columns]`, both row-major:
/// 8 x 8 tiles in AVX2 registers where they fit, the edges element by element. It runs
/// once per optimizer step for the weight and once for the gradient, so it must be cheap
/// next to the products it saves (a strided element loop was a third of the gradient's
/// time on [81, 64]).
fn transpose(source: &[f32], rows: usize, columns: usize, destination: &mut [f32]) {
    assert_eq!(
        source.len(),
        rows * columns,
        "source is not {rows} x {columns}"
    );
    assert_eq!(
        destination.len(),
        rows * columns,
        "destination is not {columns} x {rows}"
    );
    let (tiled_rows, tiled_columns) = (rows / 8 * 8, columns / 8 * 8);
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    for row in (0..tiled_rows).step_by(8) {
        for column in (0..tiled_columns).step_by(8) {
            // SAFETY: AVX2 is enabled at compile time; the tile's rows `row..row + 8` and
            // columns `column..column + 8` lie inside both matrices (checked lengths).
            unsafe { transpose_tile(source, columns, destination, rows, row, column) };
        }
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    let (tiled_rows, tiled_columns) = (0, 0);
    // What the tiles left: the right edge of the tiled rows, then the rows below them.
    for row in 0..rows {
        let start = if row < tiled_rows { tiled_columns } else { 0 };
        for column in start..columns {
            destination[column * rows + row] = source[row * columns + column];
        }
    }
}

/// One 8 x 8 tile of [`transpose`]: eight row loads, the standard unpack / shuffle /
/// lane-permute network, eight column stores.
///
/// # Safety
/// AVX2 must be available, and rows `row..row + 8`, columns `column..column + 8` of the
/// `[_, columns]` source must exist (so do the transposed ones of the `[_, rows]`
/// destination).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[target_feature(enable = "avx2")]
unsafe fn transpose_tile(
    source: &[f32],
    columns: usize,
    destination: &mut [f32],
    rows: usize,
    row: usize,
    column: usize,
) {
    use std::arch::x86_64::{
        __m256, _mm256_loadu_ps, _mm256_permute2f128_ps, _mm256_shuffle_ps, _mm256_storeu_ps,
        _mm256_unpackhi_ps, _mm256_unpacklo_ps,
    };
    // SAFETY: the caller guarantees every row and column touched exists.
    unsafe {
        let load =
            |offset: usize| _mm256_loadu_ps(source.as_ptr().add((row + offset) * columns + column));
        let r: [__m256; 8] = [
            load(0),
            load(1),
            load(2),
            load(3),
            load(4),
            load(5),
            load(6),
            load(7),
        ];
        let t0 = _mm256_unpacklo_ps(r[0], r[1]);
        let t1 = _mm256_unpackhi_ps(r[0], r[1]);
        let t2 = _mm256_unpacklo_ps(r[2], r[3]);
        let t3 = _mm256_unpackhi_ps(r[2], r[3]);
        let t4 = _mm256_unpacklo_ps(r[4], r[5]);
        let t5 = _mm256_unpackhi_ps(r[4], r[5]);
        let t6 = _mm256_unpacklo_ps(r[6], r[7]);
        let t7 = _mm256_unpackhi_ps(r[6], r[7]);
        let s0 = _mm256_shuffle_ps::<0x44>(t0, t2);
        let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
        let s2 = _mm256_shuffle_ps::<0x44>(t1, t3);
        let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
        let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
        let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
        let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
        let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
        let out = [
            _mm256_permute2f128_ps::<0x20>(s0, s4),
            _mm256_permute2f128_ps::<0x20>(s1, s5),
            _mm256_permute2f128_ps::<0x20>(s2, s6),
            _mm256_permute2f128_ps::<0x20>(s3, s7),
            _mm256_permute2f128_ps::<0x31>(s0, s4),
            _mm256_permute2f128_ps::<0x31>(s1, s5),
            _mm256_permute2f128_ps::<0x31>(s2, s6),
            _mm256_permute2f128_ps::<0x31>(s3, s7),
        ];
        for (offset, vector) in out.into_iter().enumerate() {
            _mm256_storeu_ps(
                destination.as_mut_ptr().add((column + offset) * rows + row),
                vector,
            );
        }
    }
}

/// One row's non-zero inputs and what its outputs are made of.
struct RowSum<'a> {
    indices: &'a [u32],
    values: &'a [f32],
    /// `[listed columns, width]`, row-major.
    weight_t: &'a [f32],
    width: usize,
    bias: Option<&'a [f32]>,
    relu: bool,
}

impl RowSum<'_> {
    /// `out[column..column + W] = Σ value · weight_t[index, column..column + W]` over the
    /// row's non-zero inputs, plus the bias, through the ReLU when asked: the `W` sums stay
    /// in registers across the row's inputs. `ONES`: every value is 1, so plain adds (a
    /// shorter latency on the sums' dependency chains than fused multiply-adds, and no
    /// broadcast).
    #[inline(always)]
    fn block<const W: usize, const ONES: bool>(&self, column: usize, out: &mut [f32]) {
        let mut sums = [0.0f32; W];
        for (&index, &value) in self.indices.iter().zip(self.values) {
            let start = index as usize * self.width + column;
            let weights: &[f32; W] = self.weight_t[start..start + W]
                .try_into()
                .expect("a block of W weights");
            for (sum, &weight) in sums.iter_mut().zip(weights) {
                *sum = if ONES {
                    *sum + weight
                } else {
                    value.mul_add(weight, *sum)
                };
            }
        }
        let out: &mut [f32; W] = (&mut out[column..column + W])
            .try_into()
            .expect("a block of W outputs");
        if let Some(bias) = self.bias {
            let bias: &[f32; W] = bias[column..column + W]
                .try_into()
                .expect("a block of W biases");
            for (sum, &bias) in sums.iter_mut().zip(bias) {
                *sum += bias;
            }
        }
        for (out, &sum) in out.iter_mut().zip(&sums) {
            // `sum > 0 ? sum : 0`, the dense layer's own ReLU.
            *out = if self.relu && sum <= 0.0 { 0.0 } else { sum };
        }
    }

    /// The whole row, in blocks of [`BLOCK`], then 8, then 1.
    #[inline(always)]
    fn all<const ONES: bool>(&self, out: &mut [f32]) {
        let mut column = 0;
        while column + BLOCK <= self.width {
            self.block::<BLOCK, ONES>(column, out);
            column += BLOCK;
        }
        while column + 8 <= self.width {
            self.block::<8, ONES>(column, out);
            column += 8;
        }
        while column < self.width {
            self.block::<1, ONES>(column, out);
            column += 1;
        }
    }
}

/// `out [rows, width] = rows · weight_tᵀ (+ bias) (then ReLU)`, `weight_t` being
/// `[listed columns, width]`.
fn gather(
    rows: &SparseRows,
    weight_t: &[f32],
    width: usize,
    bias: Option<&[f32]>,
    relu: bool,
    out: &mut [f32],
) {
    for (row, out_row) in out.chunks_exact_mut(width).take(rows.rows()).enumerate() {
        let (indices, values) = rows.row(row);
        let sum = RowSum {
            indices,
            values,
            weight_t,
            width,
            bias,
            relu,
        };
        if rows.ones {
            sum.all::<true>(out_row);
        } else {
            sum.all::<false>(out_row);
        }
    }
}

/// Columns `columns` of `rows` dense rows, `stride` floats apart in `values`: the input of
/// [`FirstLayer::product`] (a whole row, or EHER's observation or goal block).
#[derive(Clone, Debug)]
pub struct DenseBlock<'a> {
    pub values: &'a [f32],
    pub rows: usize,
    pub stride: usize,
    pub columns: Range<usize>,
}

impl<'a> DenseBlock<'a> {
    /// Every column of `rows` rows of `width`.
    pub fn whole(values: &'a [f32], rows: usize, width: usize) -> Self {
        Self {
            values,
            rows,
            stride: width,
            columns: 0..width,
        }
    }
}

/// The sparse first layer of one network: a batch's index list, the transposed weight and
/// the transposed gradient's scratch. Reused every step; allocation-free once sized.
#[derive(Clone, Debug, Default)]
pub struct FirstLayer {
    rows: SparseRows,
    weight: TransposedWeight,
    gradient_t: Vec<f32>,
}

impl FirstLayer {
    /// Room for batches of `rows` rows of `width` inputs.
    pub fn reserve(&mut self, rows: usize, width: usize) {
        self.rows.reserve(rows, width);
    }

    /// `out [rows, outputs] = input · W[.., columns]ᵀ`, `W` the first layer of `network`
    /// and `input` a block of columns of dense rows, plus the layer's bias and through the
    /// ReLU when `with_bias_relu` is `Some(relu)` (`Some(false)`: bias only; `None`: the bare
    /// product of the column block, as EHER's split first layer wants).
    ///
    /// # Panics
    /// If the columns are not within the first layer's inputs or `out` is not `rows` rows of
    /// its outputs.
    pub fn product(
        &mut self,
        network: &Mlp,
        input: DenseBlock<'_>,
        with_bias_relu: Option<bool>,
        out: &mut [f32],
    ) {
        let (inputs, outputs) = network.layer_shape(0);
        let DenseBlock {
            values,
            rows,
            stride,
            columns,
        } = input;
        assert!(
            columns.end <= inputs,
            "columns {columns:?} exceed the first layer's {inputs} inputs"
        );
        assert_eq!(
            out.len(),
            rows * outputs,
            "out is not {rows} rows of {outputs}"
        );
        self.rows.fill(values, rows, stride, columns.clone());
        let weight_t = &self.weight.of(network)[columns.start * outputs..columns.end * outputs];
        let bias = with_bias_relu.map(|_| network.bias(0));
        let relu = with_bias_relu.unwrap_or(false);
        gather(&self.rows, weight_t, outputs, bias, relu, out);
    }

    /// The first layer's weight gradient `[outputs, inputs] = deltaᵀ · x` over the first
    /// `delta.len() / outputs` rows of the last [`product`](Self::product) (which listed
    /// every input column): a scatter-add into the transposed gradient, then one transpose.
    ///
    /// # Panics
    /// If the last product listed fewer rows, or `gradient` is not the layer's weight size.
    pub fn weight_gradient(&mut self, outputs: usize, delta: &[f32], gradient: &mut [f32]) {
        let rows = delta.len() / outputs;
        assert!(
            rows <= self.rows.rows(),
            "{rows} delta rows but the last product listed {}",
            self.rows.rows()
        );
        let inputs = gradient.len() / outputs;
        let len = inputs * outputs;
        if self.gradient_t.len() < len {
            self.gradient_t.resize(len, 0.0);
        }
        let gradient_t = &mut self.gradient_t[..len];
        gradient_t.fill(0.0);
        for (row, delta_row) in delta.chunks_exact(outputs).enumerate() {
            let (indices, values) = self.rows.row(row);
            for (&index, &value) in indices.iter().zip(values) {
                let start = index as usize * outputs;
                let target = &mut gradient_t[start..start + outputs];
                for (sum, &delta) in target.iter_mut().zip(delta_row) {
                    *sum = value.mul_add(delta, *sum);
                }
            }
        }
        transpose(gradient_t, inputs, outputs, gradient);
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Gradients, Head, InferenceWorkspace, Workspace};
    use super::*;
    use crate::rng::Stream;

    /// `rows` rows of one-hot blocks of `widths` (a DigitFlip row's shape).
    fn one_hot_rows(rows: usize, widths: &[usize], seed: u64) -> Vec<f32> {
        let mut generator = Stream::splitmix64(seed);
        let width: usize = widths.iter().sum();
        let mut dense = vec![0.0f32; rows * width];
        for row in dense.chunks_exact_mut(width) {
            let mut offset = 0;
            for &block in widths {
                let pick = (generator.next_u64() % block as u64) as usize;
                row[offset + pick] = 1.0;
                offset += block;
            }
        }
        dense
    }

    fn assert_close(dense: &[f32], sparse: &[f32], relative: f32, what: &str) {
        assert_eq!(dense.len(), sparse.len(), "{what}: lengths");
        let scale = dense.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
        for (index, (&a, &b)) in dense.iter().zip(sparse).enumerate() {
            assert!(
                (a - b).abs() <= relative * scale,
                "{what}[{index}]: dense {a}, sparse {b} (scale {scale})"
            );
        }
    }

    /// DigitFlip(n, r)'s one-hot row: n digits of r + 1 values and two cursors of n (the
    /// agent's and the adversary's), then the goal's n digits.
    fn digit_flip_blocks(n: usize, r: usize) -> Vec<usize> {
        let mut blocks = vec![r + 1; n];
        blocks.extend([n, n]);
        blocks.extend(vec![r + 1; n]);
        blocks
    }

    /// Sparse and dense agree on every network shape the presets use: Q-values (training
    /// and inference forward) to 1e-6 of their scale, gradients to 1e-5, dueling included;
    /// and the sparse layer follows the parameters when they change.
    #[test]
    fn sparse_and_dense_first_layers_agree() {
        let shapes: [(&[usize], Head, (usize, usize)); 6] = [
            (&[64, 64], Head::Plain, (5, 3)),
            (&[64, 64], Head::Dueling, (9, 3)),
            (&[256, 256], Head::Plain, (9, 4)),
            (&[64, 64], Head::Plain, (9, 9)),
            (&[32], Head::Dueling, (5, 3)),
            (&[], Head::Plain, (5, 3)),
        ];
        for (case, (hidden, head, (n, r))) in shapes.into_iter().enumerate() {
            let blocks = digit_flip_blocks(n, r);
            let input: usize = blocks.iter().sum();
            let mut sizes = vec![input];
            sizes.extend_from_slice(hidden);
            sizes.push(2);
            let mut network = Mlp::with_head(&sizes, case as u64, head).unwrap();
            let label = format!("{sizes:?} {head}");
            for round in 0..2 {
                let batch = 128;
                let rows = one_hot_rows(batch, &blocks, 10 + round);
                let (mut dense_ws, mut sparse_ws) = (
                    Workspace::new(&network, batch),
                    Workspace::new(&network, batch),
                );
                sparse_ws.set_sparse_input(true);
                let dense_q = network.forward_into(&rows, batch, &mut dense_ws).to_vec();
                let sparse_q = network.forward_into(&rows, batch, &mut sparse_ws).to_vec();
                assert_close(&dense_q, &sparse_q, 1e-6, &format!("{label} Q"));
                let mut inference = InferenceWorkspace::with_sparse_input(&network, batch, true);
                let inferred = network
                    .forward_inference(&rows, batch, &mut inference)
                    .to_vec();
                assert_close(&dense_q, &inferred, 1e-6, &format!("{label} inference Q"));
                // The gradient of half the rows (as DQN back-propagates s of [s; s']).
                let q_gradient: Vec<f32> = dense_q[..dense_q.len() / 2]
                    .iter()
                    .map(|q| q * 0.5 - 0.25)
                    .collect();
                let (mut dense_g, mut sparse_g) =
                    (Gradients::new(&network), Gradients::new(&network));
                network.backward(&rows, &mut dense_ws, &q_gradient, &mut dense_g);
                network.backward(&rows, &mut sparse_ws, &q_gradient, &mut sparse_g);
                assert_close(
                    dense_g.as_slice(),
                    sparse_g.as_slice(),
                    1e-5,
                    &format!("{label} gradients"),
                );
                // Change the parameters: the next round's sparse passes must see them.
                for value in network.parameters_mut().iter_mut().step_by(3) {
                    *value += 0.01;
                }
                let after = network
                    .forward_inference(&rows, batch, &mut inference)
                    .to_vec();
                let expected = network.predict(&rows, batch);
                assert_close(&expected, &after, 1e-6, &format!("{label} after a change"));
            }
        }
    }

    #[test]
    fn a_column_block_product_equals_the_dense_block() {
        let blocks = digit_flip_blocks(5, 3);
        let input: usize = blocks.iter().sum();
        let network = Mlp::new(&[input, 16, 2], 3).unwrap();
        let rows = one_hot_rows(7, &blocks, 4);
        let columns = 6..input;
        let mut first = FirstLayer::default();
        let mut out = vec![0.0; 7 * 16];
        let block = DenseBlock {
            values: &rows,
            rows: 7,
            stride: input,
            columns: columns.clone(),
        };
        first.product(&network, block, None, &mut out);
        let weight = network.weight(0);
        for row in 0..7 {
            for unit in 0..16 {
                let expected: f32 = columns
                    .clone()
                    .map(|column| rows[row * input + column] * weight[unit * input + column])
                    .sum();
                let got = out[row * 16 + unit];
                assert!((expected - got).abs() < 1e-6, "row {row} unit {unit}");
            }
        }
    }

    #[test]
    fn fill_lists_the_non_zeros_of_the_chosen_columns() {
        let dense = [0.0, 1.0, 0.0, 2.0, /* row 1 */ 3.0, 0.0, 0.0, 1.0];
        let mut rows = SparseRows::default();
        rows.fill(&dense, 2, 4, 1..4);
        assert_eq!(rows.rows(), 2);
        assert_eq!(rows.row(0), (&[0u32, 2][..], &[1.0f32, 2.0][..]));
        assert_eq!(rows.row(1), (&[2u32][..], &[1.0f32][..]));
        assert_eq!(rows.non_zeros(), 3);
    }

    #[test]
    fn the_vector_compress_equals_the_scalar_one() {
        let mut generator = Stream::splitmix64(9);
        for len in [0usize, 1, 7, 8, 9, 16, 45, 81, 189, 200] {
            let source: Vec<f32> = (0..len)
                .map(|_| match generator.next_u64() % 5 {
                    0 => 1.0,
                    1 => -0.5,
                    2 => f32::NAN,
                    _ => 0.0,
                })
                .collect();
            let (mut fast_i, mut fast_v) = (vec![0u32; len], vec![0f32; len]);
            let (mut slow_i, mut slow_v) = (vec![0u32; len], vec![0f32; len]);
            let fast = compress_row(&source, &mut fast_i, &mut fast_v);
            let slow = compress_row_scalar(&source, &mut slow_i, &mut slow_v, 0, 0);
            assert_eq!(fast, slow, "len {len}");
            assert_eq!(fast_i[..fast], slow_i[..slow], "len {len}");
            let bits = |values: &[f32]| values.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast_v[..fast]), bits(&slow_v[..slow]), "len {len}");
        }
    }

    #[test]
    fn transpose_moves_every_element_of_any_shape() {
        for (rows, columns) in [
            (1, 1),
            (3, 5),
            (8, 8),
            (64, 81),
            (81, 64),
            (17, 24),
            (256, 189),
        ] {
            let source: Vec<f32> = (0..rows * columns).map(|index| index as f32).collect();
            let mut destination = vec![f32::NAN; rows * columns];
            transpose(&source, rows, columns, &mut destination);
            for row in 0..rows {
                for column in 0..columns {
                    assert_eq!(
                        destination[column * rows + row],
                        source[row * columns + column],
                        "{rows} x {columns} at ({row}, {column})"
                    );
                }
            }
        }
    }

    #[test]
    fn fill_after_reserve_allocates_nothing_new() {
        let mut rows = SparseRows::default();
        rows.reserve(3, 5);
        let dense = [1.0f32; 15];
        rows.fill(&dense, 3, 5, 0..5);
        let (starts, indices) = (rows.starts.as_ptr(), rows.indices.as_ptr());
        rows.fill(&dense, 3, 5, 0..5);
        assert_eq!(
            (starts, indices),
            (rows.starts.as_ptr(), rows.indices.as_ptr())
        );
        assert_eq!(rows.non_zeros(), 15);
    }
}
