//! The denoiser's layers as plain functions, forward and backward side by side (after llm.c).
//!
//! Every activation is a row-major `f64` buffer; a "row" is one token (one frame of one sample,
//! or one coefficient of one frame for the input projection). Shapes are given in comments as
//! `[rows, cols]`. A backward function *accumulates* into its parameter gradients (`+=`) and
//! into the gradient of its input (`+=`), so that residual branches and shared inputs just add
//! up; callers zero the gradient buffers once per step.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// Matmuls with fewer multiply-adds than this run on one thread.
const PARALLEL_FLOPS: usize = 1 << 20;

fn par(m: usize, k: usize, n: usize) -> Par {
    if m * k * n >= PARALLEL_FLOPS {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

fn rm(s: &[f64], r: usize, c: usize) -> MatRef<'_, f64> {
    MatRef::from_row_major_slice(s, r, c)
}
fn rm_mut(s: &mut [f64], r: usize, c: usize) -> MatMut<'_, f64> {
    MatMut::from_row_major_slice_mut(s, r, c)
}

/// `y[n, o] = x[n, i] · w[i, o] + b[o]`.
pub fn linear_forward(y: &mut [f64], x: &[f64], w: &[f64], b: Option<&[f64]>, n: usize, i: usize, o: usize) {
    debug_assert_eq!((y.len(), x.len(), w.len()), (n * o, n * i, i * o));
    matmul(rm_mut(y, n, o), Accum::Replace, rm(x, n, i), rm(w, i, o), 1.0, par(n, i, o));
    if let Some(b) = b {
        for row in y.chunks_exact_mut(o) {
            for (v, bb) in row.iter_mut().zip(b) {
                *v += bb;
            }
        }
    }
}

/// Backward of [`linear_forward`]: `dx += dy · wᵀ`, `dw += xᵀ · dy`, `db += Σ_rows dy`.
/// `dx` may be `None` when the input is not differentiated (data).
#[allow(clippy::too_many_arguments)]
pub fn linear_backward(dx: Option<&mut [f64]>, dw: &mut [f64], db: Option<&mut [f64]>, dy: &[f64], x: &[f64], w: &[f64], n: usize, i: usize, o: usize) {
    if let Some(dx) = dx {
        matmul(rm_mut(dx, n, i), Accum::Add, rm(dy, n, o), rm(w, i, o).transpose(), 1.0, par(n, o, i));
    }
    matmul(rm_mut(dw, i, o), Accum::Add, rm(x, n, i).transpose(), rm(dy, n, o), 1.0, par(i, n, o));
    if let Some(db) = db {
        for row in dy.chunks_exact(o) {
            for (g, d) in db.iter_mut().zip(row) {
                *g += d;
            }
        }
    }
}

/// LayerNorm's ε (PyTorch's default).
pub const LN_EPS: f64 = 1e-5;

/// `y = (x − μ) / σ · g + β` per row of `[n, c]`, with `σ = √(var + ε)`. Saves `μ` and `1/σ`
/// per row for the backward.
pub fn layernorm_forward(y: &mut [f64], mean: &mut [f64], rstd: &mut [f64], x: &[f64], g: &[f64], b: &[f64], c: usize) {
    for (r, (xr, yr)) in x.chunks_exact(c).zip(y.chunks_exact_mut(c)).enumerate() {
        let m = xr.iter().sum::<f64>() / c as f64;
        let v = xr.iter().map(|&a| (a - m) * (a - m)).sum::<f64>() / c as f64;
        let s = 1.0 / (v + LN_EPS).sqrt();
        for j in 0..c {
            yr[j] = (xr[j] - m) * s * g[j] + b[j];
        }
        mean[r] = m;
        rstd[r] = s;
    }
}

/// Backward of [`layernorm_forward`].
#[allow(clippy::too_many_arguments)]
pub fn layernorm_backward(dx: &mut [f64], dg: &mut [f64], db: &mut [f64], dy: &[f64], x: &[f64], mean: &[f64], rstd: &[f64], g: &[f64], c: usize) {
    for (r, ((xr, dyr), dxr)) in x.chunks_exact(c).zip(dy.chunks_exact(c)).zip(dx.chunks_exact_mut(c)).enumerate() {
        let (m, s) = (mean[r], rstd[r]);
        // x̂ = (x − μ)s; dx̂ = dy·g; dx = s·(dx̂ − mean(dx̂) − x̂·mean(dx̂·x̂)).
        let mut mean_d = 0.0;
        let mut mean_dx = 0.0;
        for j in 0..c {
            let xh = (xr[j] - m) * s;
            let d = dyr[j] * g[j];
            mean_d += d;
            mean_dx += d * xh;
            dg[j] += dyr[j] * xh;
            db[j] += dyr[j];
        }
        mean_d /= c as f64;
        mean_dx /= c as f64;
        for j in 0..c {
            let xh = (xr[j] - m) * s;
            dxr[j] += s * (dyr[j] * g[j] - mean_d - xh * mean_dx);
        }
    }
}

const GELU_K: f64 = 0.797_884_560_802_865_4; // √(2/π)

/// `eˣ` to about 1 ulp without a libm call, so that loops over it vectorize (libm's `exp` and
/// `tanh` were half of a training step): `x = n ln2 + r`, |r| ≤ ln2/2, Taylor to r¹³
/// (truncation < 1e-17 relative), times 2ⁿ through the exponent bits. Clamped to
/// [−708, 709] (no subnormals, no overflow).
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    const SHIFT: f64 = 6_755_399_441_055_744.0; // 1.5 · 2⁵²: adding it rounds to an integer
    let x = x.clamp(-708.0, 709.0);
    let n = (x * std::f64::consts::LOG2_E + SHIFT) - SHIFT;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.0 / 6_227_020_800.0; // 1/13!
    for c in [1.0 / 479_001_600.0, 1.0 / 39_916_800.0, 1.0 / 3_628_800.0, 1.0 / 362_880.0, 1.0 / 40_320.0, 1.0 / 5_040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        p = p * r + c;
    }
    p * f64::from_bits(((n as i64 + 1023) as u64) << 52)
}

/// `tanh u = 1 − 2/(e^{2u} + 1)` on [`exp`].
#[inline(always)]
pub fn tanh(u: f64) -> f64 {
    1.0 - 2.0 / (exp(2.0 * u) + 1.0)
}

/// GELU, tanh form (as GPT-2 and llm.c): `0.5 x (1 + tanh(√(2/π)(x + 0.044715 x³)))`.
pub fn gelu_forward(y: &mut [f64], x: &[f64]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = 0.5 * v * (1.0 + tanh(GELU_K * (v + 0.044715 * v * v * v)));
    }
}

/// Backward of [`gelu_forward`].
pub fn gelu_backward(dx: &mut [f64], x: &[f64], dy: &[f64]) {
    for ((d, &v), &g) in dx.iter_mut().zip(x).zip(dy) {
        let t = tanh(GELU_K * (v + 0.044715 * v * v * v));
        let du = GELU_K * (1.0 + 3.0 * 0.044715 * v * v);
        *d += g * (0.5 * (1.0 + t) + 0.5 * v * (1.0 - t * t) * du);
    }
}

/// SiLU `x · sigmoid(x)`.
pub fn silu_forward(y: &mut [f64], x: &[f64]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = v / (1.0 + exp(-v));
    }
}

/// Backward of [`silu_forward`].
pub fn silu_backward(dx: &mut [f64], x: &[f64], dy: &[f64]) {
    for ((d, &v), &g) in dx.iter_mut().zip(x).zip(dy) {
        let s = 1.0 / (1.0 + exp(-v));
        *d += g * (s * (1.0 + v * (1.0 - s)));
    }
}

/// Multi-head scaled dot-product attention without a mask, for `batch` samples and `heads`
/// heads of `hd` channels (`dm = heads·hd`):
/// `out[b, t, h·hd + i] = Σ_s softmax_s(q[b,t,h]·k[b,s,h] / √hd) v[b, s, h·hd + i]`.
/// `q`, `out` are `[batch·tq, dm]`, `k`, `v` are `[batch·tk, dm]`; `att` saves the
/// probabilities `[batch, heads, tq, tk]` for the backward.
#[allow(clippy::too_many_arguments)]
pub fn attention_forward(out: &mut [f64], att: &mut [f64], q: &[f64], k: &[f64], v: &[f64], batch: usize, tq: usize, tk: usize, heads: usize, hd: usize) {
    use rayon::prelude::*;
    let dm = heads * hd;
    debug_assert_eq!((q.len(), k.len(), v.len(), att.len()), (batch * tq * dm, batch * tk * dm, batch * tk * dm, batch * heads * tq * tk));
    let scale = 1.0 / (hd as f64).sqrt();
    out.par_chunks_mut(tq * dm).zip(att.par_chunks_mut(heads * tq * tk)).enumerate().for_each(|(b, (ob, ab))| {
        let (qb, kb, vb) = (&q[b * tq * dm..(b + 1) * tq * dm], &k[b * tk * dm..(b + 1) * tk * dm], &v[b * tk * dm..(b + 1) * tk * dm]);
        for h in 0..heads {
            for t in 0..tq {
                let row = &mut ab[(h * tq + t) * tk..(h * tq + t + 1) * tk];
                let qr = &qb[t * dm + h * hd..t * dm + (h + 1) * hd];
                let mut mx = f64::NEG_INFINITY;
                for s in 0..tk {
                    let kr = &kb[s * dm + h * hd..s * dm + (h + 1) * hd];
                    row[s] = qr.iter().zip(kr).map(|(a, b)| a * b).sum::<f64>() * scale;
                    mx = mx.max(row[s]);
                }
                let mut sum = 0.0;
                for r in row.iter_mut() {
                    *r = exp(*r - mx);
                    sum += *r;
                }
                for r in row.iter_mut() {
                    *r /= sum;
                }
                let o = &mut ob[t * dm + h * hd..t * dm + (h + 1) * hd];
                o.fill(0.0);
                for (s, &p) in row.iter().enumerate() {
                    let vr = &vb[s * dm + h * hd..s * dm + (h + 1) * hd];
                    for (oi, vi) in o.iter_mut().zip(vr) {
                        *oi += p * vi;
                    }
                }
            }
        }
    });
}

/// Backward of [`attention_forward`]: accumulates `dq`, `dk`, `dv` (shaped as `q`, `k`, `v`).
#[allow(clippy::too_many_arguments)]
pub fn attention_backward(dq: &mut [f64], dk: &mut [f64], dv: &mut [f64], dout: &[f64], att: &[f64], q: &[f64], k: &[f64], v: &[f64], batch: usize, tq: usize, tk: usize, heads: usize, hd: usize) {
    use rayon::prelude::*;
    let dm = heads * hd;
    debug_assert_eq!(att.len(), batch * heads * tq * tk);
    let scale = 1.0 / (hd as f64).sqrt();
    dq.par_chunks_mut(tq * dm).zip(dk.par_chunks_mut(tk * dm)).zip(dv.par_chunks_mut(tk * dm)).enumerate().for_each(|(b, ((dqb, dkb), dvb))| {
        let (qb, kb, vb) = (&q[b * tq * dm..(b + 1) * tq * dm], &k[b * tk * dm..(b + 1) * tk * dm], &v[b * tk * dm..(b + 1) * tk * dm]);
        let mut dp = vec![0.0; tk];
        for h in 0..heads {
            for t in 0..tq {
                let p = &att[((b * heads + h) * tq + t) * tk..((b * heads + h) * tq + t + 1) * tk];
                let dor = &dout[(b * tq + t) * dm + h * hd..(b * tq + t) * dm + (h + 1) * hd];
                // out = Σ_s p_s v_s: dv_s += p_s dout; dp_s = dout · v_s.
                for s in 0..tk {
                    let vr = &vb[s * dm + h * hd..s * dm + (h + 1) * hd];
                    dp[s] = dor.iter().zip(vr).map(|(a, b)| a * b).sum();
                    for (g, d) in dvb[s * dm + h * hd..s * dm + (h + 1) * hd].iter_mut().zip(dor) {
                        *g += p[s] * d;
                    }
                }
                // softmax: dscore_s = p_s (dp_s − Σ p dp); score = q·k · scale.
                let dot: f64 = p.iter().zip(&dp).map(|(a, b)| a * b).sum();
                for s in 0..tk {
                    let g = p[s] * (dp[s] - dot) * scale;
                    let (kr, qr) = (&kb[s * dm + h * hd..s * dm + (h + 1) * hd], &qb[t * dm + h * hd..t * dm + (h + 1) * hd]);
                    for (x, kk) in dqb[t * dm + h * hd..t * dm + (h + 1) * hd].iter_mut().zip(kr) {
                        *x += g * kk;
                    }
                    for (x, qq) in dkb[s * dm + h * hd..s * dm + (h + 1) * hd].iter_mut().zip(qr) {
                        *x += g * qq;
                    }
                }
            }
        }
    });
}

/// Sinusoidal embedding of diffusion timesteps (Vaswani et al. / Ho et al.): for each `t`,
/// `[sin(t ω_0) … sin(t ω_{h−1}), cos(t ω_0) … cos(t ω_{h−1})]`, `ω_i = 10000^(−i/h)`, `h = dim/2`.
pub fn timestep_embedding(t: &[f64], dim: usize) -> Vec<f64> {
    let h = dim / 2;
    let mut out = vec![0.0; t.len() * dim];
    for (r, &tt) in t.iter().enumerate() {
        for i in 0..h {
            let w = (-(10000f64.ln()) * i as f64 / h as f64).exp();
            out[r * dim + i] = (tt * w).sin();
            out[r * dim + h + i] = (tt * w).cos();
        }
    }
    out
}
