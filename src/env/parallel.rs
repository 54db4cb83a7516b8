//! Splitting a batch's columns over rayon workers.
//!
//! An env kernel is a function over an index range of its columns. Each env type bundles the
//! mutable slices of its columns in a struct that implements [`SplitColumns`]; this module
//! splits such a bundle recursively with `rayon::join` down to chunks of [`CHUNK_ENVS`] envs
//! and calls the kernel on each. Envs never interact, so the result is the same whatever the
//! thread count or split; with one thread the kernel runs once over the whole range, with no
//! scheduling cost. Nothing here allocates.

/// Envs per rayon task. Large enough that the join overhead (about a microsecond) is small
/// against the kernel, small enough that two workers share a 4096-env batch evenly.
pub const CHUNK_ENVS: usize = 1024;

/// A bundle of column slices covering a contiguous range of envs.
pub trait SplitColumns: Sized + Send {
    /// Number of envs covered.
    fn num_envs(&self) -> usize;
    /// Splits into the envs `[0, mid)` and `[mid, num_envs)`.
    fn split_at(self, mid: usize) -> (Self, Self);
}

/// Runs `kernel(columns, first_env)` over chunks of `columns`, in parallel when the current
/// rayon pool has more than one thread.
pub fn for_each_chunk<C, F>(columns: C, first_env: usize, kernel: &F)
where
    C: SplitColumns,
    F: Fn(C, usize) + Sync,
{
    let len = columns.num_envs();
    if len <= CHUNK_ENVS || rayon::current_num_threads() == 1 {
        kernel(columns, first_env);
        return;
    }
    // Split on a chunk boundary so that tasks stay whole chunks.
    let mid = (len / CHUNK_ENVS).div_ceil(2) * CHUNK_ENVS;
    let mid = mid.min(len);
    let (left, right) = columns.split_at(mid);
    rayon::join(
        || for_each_chunk(left, first_env, kernel),
        || for_each_chunk(right, first_env + mid, kernel),
    );
}

/// Splits one column of `width` elements per env at env `mid`.
#[inline]
pub fn split_column<T>(column: &mut [T], mid: usize, width: usize) -> (&mut [T], &mut [T]) {
    column.split_at_mut(mid * width)
}

/// Splits a read-only per-env input at env `mid`; an empty input (a pass that reads none)
/// splits into two empty halves.
#[inline]
pub fn split_inputs<T>(input: &[T], mid: usize) -> (&[T], &[T]) {
    if input.is_empty() {
        (input, input)
    } else {
        input.split_at(mid)
    }
}

/// Runs `fill(rows, first_env)` over chunks of an output buffer of `row_len` elements per env,
/// in parallel when the current rayon pool has more than one thread.
pub fn for_each_row_chunk<T, F>(out: &mut [T], row_len: usize, fill: &F)
where
    T: Send,
    F: Fn(&mut [T], usize) + Sync,
{
    use rayon::prelude::*;
    let chunk = CHUNK_ENVS * row_len.max(1);
    if out.len() <= chunk || rayon::current_num_threads() == 1 {
        fill(out, 0);
        return;
    }
    out.par_chunks_mut(chunk)
        .enumerate()
        .for_each(|(index, rows)| fill(rows, index * CHUNK_ENVS));
}

/// Calls `reset(env)` for every env of a chunk that is terminated or truncated, in
/// increasing order. Done envs are rare (about one in fifty per step), so the flags are
/// scanned eight at a time as one 64-bit word and only set bytes are visited.
#[inline]
pub fn for_each_done(terminated: &[bool], truncated: &[bool], mut reset: impl FnMut(usize)) {
    debug_assert_eq!(terminated.len(), truncated.len());
    let len = terminated.len().min(truncated.len());
    // SAFETY: `bool` has size 1 and alignment 1 and its only values are the bytes 0 and 1,
    // so a `bool` slice is a valid `u8` slice of the same length.
    let (terminated, truncated) = unsafe {
        (
            std::slice::from_raw_parts(terminated.as_ptr().cast::<u8>(), len),
            std::slice::from_raw_parts(truncated.as_ptr().cast::<u8>(), len),
        )
    };
    let blocks = terminated.chunks_exact(8).zip(truncated.chunks_exact(8));
    for (block, (a, b)) in blocks.enumerate() {
        let mut done = u64::from_le_bytes(a.try_into().expect("8 bytes"))
            | u64::from_le_bytes(b.try_into().expect("8 bytes"));
        while done != 0 {
            let byte = done.trailing_zeros() / 8;
            reset(block * 8 + byte as usize);
            done &= !(0xFFu64 << (byte * 8));
        }
    }
    for env in len / 8 * 8..len {
        if terminated[env] | truncated[env] != 0 {
            reset(env);
        }
    }
}
