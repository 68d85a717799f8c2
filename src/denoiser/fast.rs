//! The fast CPU path of the denoiser: the same forward and backward as the reference
//! ([`Layout::forward_into`], [`Layout::backward_with`]), run in `f32` (or `f64`) with
//!
//! - the batch cut into shards of a fixed number of samples, the shards run in parallel (one
//!   thread each, every matmul single-threaded inside a shard: no synchronization within a
//!   layer), their gradients summed in shard order — so a step's result depends on the shard
//!   size, never on the number of threads;
//! - attention as per-head faer products ([`super::layers::attention_forward_fast`]) and the
//!   elementwise layers compiled for AVX-512 / AVX2 / baseline, picked at run time
//!   ([`super::layers::simd_level`]);
//! - every activation and gradient buffer kept across calls (the reference allocates per call;
//!   on this 2-core VM its page faults and TLB shootdowns were half of a training step).
//!
//! The parameters stay `f64` outside (AdamW, EMA and checkpoints are unchanged): each step
//! converts them in, and converts the output and the gradient out.

use rayon::prelude::*;

use super::layers::Real;
use super::model::{Activations, Exec, Inputs, Layout, Scratch};

/// Samples per shard in training. Measured on the 2-core build VM at the shipped size
/// (`bench-denoiser --shard N`): 8 and 16 ran a 32-window step within the VM's noise of each
/// other, 4 was 10–20% slower and 32 (one shard, one core) twice as slow; 8 leaves four shards
/// for machines with more cores.
pub const SHARD: usize = 8;

/// One shard's buffers.
#[derive(Default)]
struct Shard<T> {
    acts: Activations<T>,
    scratch: Scratch<T>,
    grad: Vec<T>,
    dout: Vec<T>,
    /// The samples of the last forward this shard ran.
    samples: std::ops::Range<usize>,
}

/// The denoiser on the fast path, with its buffers. One forward, then (for training) one
/// backward of that forward.
pub struct Engine<T: Real> {
    layout: Layout,
    shard: usize,
    params: Vec<T>,
    shards: Vec<Shard<T>>,
    /// Samples in the last forward.
    batch: usize,
}

impl<T: Real> Engine<T> {
    /// An engine for `layout`, `shard` samples per shard (see [`SHARD`]).
    pub fn new(layout: &Layout, shard: usize) -> Self {
        Self {
            layout: layout.clone(),
            shard: shard.max(1),
            params: vec![T::of(0.0); layout.len],
            shards: Vec::new(),
            batch: 0,
        }
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Loads the parameters (the flat `f64` layout), converted to `T`.
    pub fn set_params(&mut self, p: &[f64]) {
        assert_eq!(p.len(), self.layout.len, "parameters must match the layout");
        super::layers::convert_from_f64(&mut self.params, p);
    }

    /// The forward pass of a batch; writes the prediction `[B, T, k, 3]` into `out` (as `f64`).
    pub fn forward(&mut self, inp: &Inputs, out: &mut Vec<f64>) {
        let c = &self.layout.config;
        let b = inp.t.len();
        let (per_x, per_c0, per_f) = (c.frames * c.k * 3, c.condition_width(), c.k * c.feature_dim);
        assert_eq!(inp.x.len(), b * per_x, "x must be [B, T, k, 3]");
        let count = b.div_ceil(self.shard);
        if self.shards.len() < count {
            self.shards.resize_with(count, Default::default);
        }
        self.batch = b;
        let (layout, params, shard) = (&self.layout, &self.params, self.shard);
        let feature_on = layout.config.shape_feature;
        self.shards[..count]
            .par_iter_mut()
            .enumerate()
            .for_each(|(i, s)| {
                let r = i * shard..((i + 1) * shard).min(b);
                let sub = Inputs {
                    x: &inp.x[r.start * per_x..r.end * per_x],
                    c0: &inp.c0[r.start * per_c0..r.end * per_c0],
                    t: &inp.t[r.clone()],
                    action: &inp.action[r.clone()],
                    feature: if feature_on {
                        &inp.feature[r.start * per_f..r.end * per_f]
                    } else {
                        &[]
                    },
                    skip: if inp.skip.is_empty() {
                        &[]
                    } else {
                        &inp.skip[r.clone()]
                    },
                    out_scale: if inp.out_scale.is_empty() {
                        &[]
                    } else {
                        &inp.out_scale[r.clone()]
                    },
                };
                layout.forward_into(params, &sub, &mut s.acts, Exec::Shard);
                s.samples = r;
            });
        out.clear();
        for s in &self.shards[..count] {
            let at = out.len();
            out.resize(at + s.acts.out.len(), 0.0);
            super::layers::add_to_f64(&mut out[at..], &s.acts.out);
        }
    }

    /// The backward pass of the last [`Engine::forward`]: given `∂L/∂out` (`[B, T, k, 3]`),
    /// adds `∂L/∂θ` into `grad` (the flat `f64` layout).
    pub fn backward(&mut self, dout: &[f64], grad: &mut [f64]) {
        let c = &self.layout.config;
        let per = c.frames * c.k * 3;
        assert_eq!(
            dout.len(),
            self.batch * per,
            "dout must match the last forward"
        );
        assert_eq!(grad.len(), self.layout.len);
        let count = self.batch.div_ceil(self.shard);
        let (layout, params, n) = (&self.layout, &self.params, self.layout.len);
        self.shards[..count].par_iter_mut().for_each(|s| {
            super::layers::convert_from_f64(
                &mut s.dout,
                &dout[s.samples.start * per..s.samples.end * per],
            );
            s.grad.clear();
            s.grad.resize(n, T::of(0.0));
            layout.backward_with(
                params,
                &s.acts,
                &s.dout,
                &mut s.grad,
                &mut s.scratch,
                Exec::Shard,
            );
        });
        let shards = &self.shards[..count];
        grad.par_chunks_mut(1 << 14).enumerate().for_each(|(j, g)| {
            let r = j << 14..(j << 14) + g.len();
            for s in shards {
                super::layers::add_to_f64(g, &s.grad[r.clone()]);
            }
        });
    }
}
