//! Gradients in the network's flat layout and their global-norm clipping.

use super::Mlp;

/// Gradients of a loss with respect to every parameter, in the network's flat layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Gradients {
    pub(super) values: Vec<f32>,
}

impl Gradients {
    /// Zero gradients shaped like `network`.
    pub fn new(network: &Mlp) -> Self {
        Self {
            values: vec![0.0; network.parameters.len()],
        }
    }

    /// Flat gradient values, aligned with [`Mlp::parameters`].
    pub fn as_slice(&self) -> &[f32] {
        &self.values
    }

    /// Flat gradient values, writable (for custom accumulation or scaling).
    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.values
    }

    /// Sets every gradient to zero.
    pub fn zero(&mut self) {
        self.values.fill(0.0);
    }

    /// Euclidean norm over all parameters, accumulated in `f64` so that thousands of
    /// small squares do not lose precision.
    ///
    /// Sixteen independent partial sums: one serial `f64` chain cost 9 us on the 7.2k
    /// parameters of the DQN net (add latency bound); the lanes vectorize, and sixteen
    /// (four AVX2 registers of four `f64`) keep enough adds in flight to hide their
    /// latency (eight took 1.1 us, still latency bound).
    pub(super) fn global_norm(&self) -> f32 {
        const SUM_LANES: usize = 16;
        let mut lanes = [0.0f64; SUM_LANES];
        let chunks = self.values.chunks_exact(SUM_LANES);
        let tail: f64 = chunks
            .remainder()
            .iter()
            .map(|&value| f64::from(value) * f64::from(value))
            .sum();
        for chunk in chunks {
            for lane in 0..SUM_LANES {
                lanes[lane] += f64::from(chunk[lane]) * f64::from(chunk[lane]);
            }
        }
        (lanes.iter().sum::<f64>() + tail).sqrt() as f32
    }

    /// The exact clip behind [`clip_to_global_norm`](Self::clip_to_global_norm): scales
    /// the gradients so their global norm is at most `max_norm`, like PyTorch's
    /// `clip_grad_norm_` (scale `max_norm / (norm + 1e-6)`, applied only when below one).
    /// Returns the norm before clipping.
    pub(super) fn clip_global_norm(&mut self, max_norm: f32) -> f32 {
        let norm = self.global_norm();
        let scale = max_norm / (norm + 1e-6);
        if scale < 1.0 {
            for value in &mut self.values {
                *value *= scale;
            }
        }
        norm
    }

    /// Scales the gradients so their global norm is at most `max_norm`, like PyTorch's
    /// `clip_grad_norm_` (scale `max_norm / (norm + 1e-6)`, applied only when below one),
    /// and returns whether it clipped. Cheap when no clipping is due: a single-precision
    /// sum of squares (32 lanes, fused multiply-adds, in registers) bounds the norm first;
    /// only when it is not clearly below `max_norm` is the exact `f64` norm computed and
    /// applied, so the result is the exact clip's bit for bit.
    ///
    /// Why the bound is safe: every term is non-negative, so the single-precision sum is
    /// within a relative `k x 2^-24` of the exact one, `k` the longest chain of additions
    /// (terms per lane, plus the lanes and the tail): below 1e-3 up to 400k parameters,
    /// and the norm's error is half that. Longer gradients always take the exact path, and
    /// so does an infinite or NaN estimate (the comparison fails).
    pub fn clip_to_global_norm(&mut self, max_norm: f32) -> bool {
        const LANES: usize = 32;
        if self.values.len() <= 400_000 {
            let mut lanes = [0.0f32; LANES];
            let chunks = self.values.chunks_exact(LANES);
            let mut tail = 0.0f32;
            for &value in chunks.remainder() {
                tail = value.mul_add(value, tail);
            }
            for chunk in chunks {
                for lane in 0..LANES {
                    lanes[lane] = chunk[lane].mul_add(chunk[lane], lanes[lane]);
                }
            }
            let estimate = (lanes.iter().sum::<f32>() + tail).sqrt();
            if estimate * (1.0 + 1e-3) + 1e-6 < max_norm {
                return false;
            }
        }
        let norm = self.clip_global_norm(max_norm);
        max_norm / (norm + 1e-6) < 1.0
    }
}
