//! Splitting a batch's columns over rayon workers.
//!
//! An env kernel is a function over an index range of its columns. Each env type bundles the
//! mutable slices of its columns in a struct that implements [`SplitColumns`]; this module
//! splits such a bundle with `rayon::join` into one task per thread (at least [`CHUNK_ENVS`]
//! envs each) and calls the kernel on each. Envs never interact, so the result is the same whatever the
//! thread count or split; with one thread the kernel runs once over the whole range, with no
//! scheduling cost. Nothing here allocates.

/// The smallest rayon task, in envs: below it the join overhead (about a microsecond) is no
/// longer small against the kernel.
pub const CHUNK_ENVS: usize = 1024;

/// A bundle of column slices covering a contiguous range of envs.
pub trait SplitColumns: Sized + Send {
    /// Number of envs covered.
    fn num_envs(&self) -> usize;
    /// Splits into the envs `[0, mid)` and `[mid, num_envs)`.
    fn split_at(self, mid: usize) -> (Self, Self);
}

/// Runs `kernel(columns, first_env)` over chunks of `columns`, in parallel when the current
/// rayon pool has more than one thread: one task per thread, none smaller than
/// [`CHUNK_ENVS`]. Every further split would cost a join and a steal (about a microsecond
/// each), a large share of a 4096-env step of a few microseconds.
pub fn for_each_chunk<C, F>(columns: C, first_env: usize, kernel: &F)
where
    C: SplitColumns,
    F: Fn(C, usize) + Sync,
{
    let threads = rayon::current_num_threads();
    let task = columns.num_envs().div_ceil(threads).max(CHUNK_ENVS);
    split_into_tasks(columns, first_env, task, kernel);
}

fn split_into_tasks<C, F>(columns: C, first_env: usize, task: usize, kernel: &F)
where
    C: SplitColumns,
    F: Fn(C, usize) + Sync,
{
    let len = columns.num_envs();
    if len <= task {
        kernel(columns, first_env);
        return;
    }
    // Split on a task boundary so that tasks stay whole; `mid < len` since `len > task`.
    let mid = (len / task).div_ceil(2) * task;
    let (left, right) = columns.split_at(mid);
    rayon::join(
        || split_into_tasks(left, first_env, task, kernel),
        || split_into_tasks(right, first_env + mid, task, kernel),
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
