//! The denoiser's layers as plain functions, forward and backward side by side (after llm.c),
//! generic over the float type ([`Real`]: `f64` for the reference, `f32` for the fast path of
//! [`super::fast`]).
//!
//! Every activation is a row-major buffer; a "row" is one token (one frame of one sample,
//! or one coefficient of one frame for the input projection). Shapes are given in comments as
//! `[rows, cols]`. A backward function *accumulates* into its parameter gradients (`+=`) and
//! into the gradient of its input (`+=`), so that residual branches and shared inputs just add
//! up; callers zero the gradient buffers once per step.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

pub use crate::util::real::{exp, exp_f32, tanh, Real};

/// What the CPU offers to the elementwise loops: 4 = AVX-512 (F, VL, DQ) with AVX2 and FMA,
/// 3 = AVX2 and FMA, 1 = the build's baseline (SSE2 on x86-64). Detected once.
#[cfg(target_arch = "x86_64")]
pub fn simd_level() -> u8 {
    use std::sync::atomic::{AtomicU8, Ordering};
    static LEVEL: AtomicU8 = AtomicU8::new(0);
    let l = LEVEL.load(Ordering::Relaxed);
    if l != 0 {
        return l;
    }
    let v3 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
    let v4 = v3
        && is_x86_feature_detected!("avx512f")
        && is_x86_feature_detected!("avx512vl")
        && is_x86_feature_detected!("avx512dq");
    let l = if v4 {
        4
    } else if v3 {
        3
    } else {
        1
    };
    LEVEL.store(l, Ordering::Relaxed);
    l
}

/// An elementwise loop compiled three times (AVX-512, AVX2, baseline) and run in the best the
/// CPU has ([`simd_level`]): the build targets baseline x86-64, and faer dispatches its matmul
/// kernels at run time the same way. The body is the same source in each, and Rust never
/// fuses a multiply and an add on its own, so all three give the same bits.
macro_rules! simd {
    ($(#[$m:meta])* $vis:vis fn $name:ident<T: Real>($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        $vis fn $name<T: Real>($($arg: $ty),*) {
            #[inline(always)]
            fn imp<T: Real>($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
                fn v4<T: Real>($($arg: $ty),*) {
                    imp($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn v3<T: Real>($($arg: $ty),*) {
                    imp($($arg),*)
                }
                match simd_level() {
                    // SAFETY: the CPU has the features (detected above).
                    4 => return unsafe { v4($($arg),*) },
                    // SAFETY: as for `v4`: the CPU has AVX2 + FMA (`simd_level` detected it).
                    3 => return unsafe { v3($($arg),*) },
                    _ => {}
                }
            }
            imp($($arg),*)
        }
    };
}

/// Matmuls with fewer multiply-adds than this run on one thread.
const PARALLEL_FLOPS: usize = 1 << 20;

/// The reference's choice: both cores for a large product, one for a small one.
pub fn par(m: usize, k: usize, n: usize) -> Par {
    if m * k * n >= PARALLEL_FLOPS {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

fn rm<T: Real>(s: &[T], r: usize, c: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice(s, r, c)
}
fn rm_mut<T: Real>(s: &mut [T], r: usize, c: usize) -> MatMut<'_, T> {
    MatMut::from_row_major_slice_mut(s, r, c)
}

/// `Σ x` with eight partial sums, so that the loop vectorizes (a float sum in one accumulator
/// cannot be reordered by the compiler).
#[inline(always)]
pub fn sum<T: Real>(x: &[T]) -> T {
    let mut acc = [T::of(0.0); 8];
    let mut chunks = x.chunks_exact(8);
    for c in &mut chunks {
        for i in 0..8 {
            acc[i] += c[i];
        }
    }
    let mut s = T::of(0.0);
    for &r in chunks.remainder() {
        s += r;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + s
}

/// `Σ a_i b_i` with eight partial sums (see [`sum`]).
#[inline(always)]
pub fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [T::of(0.0); 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    let mut s = T::of(0.0);
    for (&x, &y) in ra.iter().zip(rb) {
        s += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + s
}

/// Row softmax in place, `p = exp(s − max s) / Σ exp(s − max s)`.
#[inline(always)]
fn softmax<T: Real>(row: &mut [T]) {
    let mut mx = [T::NEG_INFINITY; 8];
    let mut chunks = row.chunks_exact(8);
    for c in &mut chunks {
        for i in 0..8 {
            mx[i] = mx[i].max(c[i]);
        }
    }
    let m = chunks.remainder().iter().fold(
        mx.iter().fold(T::NEG_INFINITY, |a, &b| a.max(b)),
        |a, &b| a.max(b),
    );
    for r in row.iter_mut() {
        *r = (*r - m).exp();
    }
    let inv = T::of(1.0) / sum(row);
    for r in row.iter_mut() {
        *r *= inv;
    }
}

/// `y[n, o] = x[n, i] · w[i, o] + b[o]`.
pub fn linear_forward<T: Real>(
    y: &mut [T],
    x: &[T],
    w: &[T],
    b: Option<&[T]>,
    n: usize,
    i: usize,
    o: usize,
) {
    linear_forward_par(y, x, w, b, n, i, o, par(n, i, o))
}

/// [`linear_forward`] with the matmul's parallelism given.
pub fn linear_forward_par<T: Real>(
    y: &mut [T],
    x: &[T],
    w: &[T],
    b: Option<&[T]>,
    n: usize,
    i: usize,
    o: usize,
    par: Par,
) {
    debug_assert_eq!((y.len(), x.len(), w.len()), (n * o, n * i, i * o));
    matmul(
        rm_mut(y, n, o),
        Accum::Replace,
        rm(x, n, i),
        rm(w, i, o),
        T::of(1.0),
        par,
    );
    if let Some(b) = b {
        for row in y.chunks_exact_mut(o) {
            for (v, &bb) in row.iter_mut().zip(b) {
                *v += bb;
            }
        }
    }
}

/// Backward of [`linear_forward`]: `dx += dy · wᵀ`, `dw += xᵀ · dy`, `db += Σ_rows dy`.
/// `dx` may be `None` when the input is not differentiated (data).
pub fn linear_backward<T: Real>(
    dx: Option<&mut [T]>,
    dw: &mut [T],
    db: Option<&mut [T]>,
    dy: &[T],
    x: &[T],
    w: &[T],
    n: usize,
    i: usize,
    o: usize,
) {
    linear_backward_par(dx, dw, db, dy, x, w, n, i, o, None)
}

/// [`linear_backward`] with the matmuls' parallelism given (`None`: the reference's choice).
pub fn linear_backward_par<T: Real>(
    dx: Option<&mut [T]>,
    dw: &mut [T],
    db: Option<&mut [T]>,
    dy: &[T],
    x: &[T],
    w: &[T],
    n: usize,
    i: usize,
    o: usize,
    parallel: Option<Par>,
) {
    if let Some(dx) = dx {
        matmul(
            rm_mut(dx, n, i),
            Accum::Add,
            rm(dy, n, o),
            rm(w, i, o).transpose(),
            T::of(1.0),
            parallel.unwrap_or(par(n, o, i)),
        );
    }
    matmul(
        rm_mut(dw, i, o),
        Accum::Add,
        rm(x, n, i).transpose(),
        rm(dy, n, o),
        T::of(1.0),
        parallel.unwrap_or(par(i, n, o)),
    );
    if let Some(db) = db {
        for row in dy.chunks_exact(o) {
            for (g, &d) in db.iter_mut().zip(row) {
                *g += d;
            }
        }
    }
}

/// LayerNorm's ε (PyTorch's default).
pub const LN_EPS: f64 = 1e-5;

simd! {
/// `y = (x − μ) / σ · g + β` per row of `[n, c]`, with `σ = √(var + ε)`. Saves `μ` and `1/σ`
/// per row for the backward.
pub fn layernorm_forward<T: Real>(y: &mut [T], mean: &mut [T], rstd: &mut [T], x: &[T], g: &[T], b: &[T], c: usize) {
    let cf = T::of(c as f64);
    for (r, (xr, yr)) in x.chunks_exact(c).zip(y.chunks_exact_mut(c)).enumerate() {
        let m = sum(xr) / cf;
        let mut v = T::of(0.0);
        {
            let mut acc = [T::of(0.0); 8];
            let mut ch = xr.chunks_exact(8);
            for c in &mut ch {
                for i in 0..8 {
                    acc[i] += (c[i] - m) * (c[i] - m);
                }
            }
            for &a in ch.remainder() {
                v += (a - m) * (a - m);
            }
            v += sum(&acc);
        }
        let v = v / cf;
        let s = T::of(1.0) / (v + T::of(LN_EPS)).sqrt();
        for j in 0..c {
            yr[j] = (xr[j] - m) * s * g[j] + b[j];
        }
        mean[r] = m;
        rstd[r] = s;
    }
}
}

simd! {
/// Backward of [`layernorm_forward`].
pub fn layernorm_backward<T: Real>(dx: &mut [T], dg: &mut [T], db: &mut [T], dy: &[T], x: &[T], mean: &[T], rstd: &[T], g: &[T], c: usize) {
    let cf = T::of(c as f64);
    for (r, ((xr, dyr), dxr)) in x.chunks_exact(c).zip(dy.chunks_exact(c)).zip(dx.chunks_exact_mut(c)).enumerate() {
        let (m, s) = (mean[r], rstd[r]);
        // x̂ = (x − μ)s; dx̂ = dy·g; dx = s·(dx̂ − mean(dx̂) − x̂·mean(dx̂·x̂)).
        // Eight partial sums per reduction (see [`sum`]).
        let (mut ad, mut adx) = ([T::of(0.0); 8], [T::of(0.0); 8]);
        for j0 in (0..c).step_by(8) {
            for i in 0..8.min(c - j0) {
                let j = j0 + i;
                let xh = (xr[j] - m) * s;
                let d = dyr[j] * g[j];
                ad[i] += d;
                adx[i] += d * xh;
                dg[j] += dyr[j] * xh;
                db[j] += dyr[j];
            }
        }
        let mean_d = sum(&ad) / cf;
        let mean_dx = sum(&adx) / cf;
        for j in 0..c {
            let xh = (xr[j] - m) * s;
            dxr[j] += s * (dyr[j] * g[j] - mean_d - xh * mean_dx);
        }
    }
}
}

const GELU_K: f64 = 0.797_884_560_802_865_4; // √(2/π)

simd! {
/// GELU, tanh form (as GPT-2 and llm.c): `0.5 x (1 + tanh(√(2/π)(x + 0.044715 x³)))`.
pub fn gelu_forward<T: Real>(y: &mut [T], x: &[T]) {
    let (k, c, h, one) = (T::of(GELU_K), T::of(0.044715), T::of(0.5), T::of(1.0));
    for (o, &v) in y.iter_mut().zip(x) {
        *o = h * v * (one + tanh(k * (v + c * v * v * v)));
    }
}
}

simd! {
/// Backward of [`gelu_forward`].
pub fn gelu_backward<T: Real>(dx: &mut [T], x: &[T], dy: &[T]) {
    let (k, c, h, one) = (T::of(GELU_K), T::of(0.044715), T::of(0.5), T::of(1.0));
    for ((d, &v), &g) in dx.iter_mut().zip(x).zip(dy) {
        let t = tanh(k * (v + c * v * v * v));
        let du = k * (one + T::of(3.0) * c * v * v);
        *d += g * (h * (one + t) + h * v * (one - t * t) * du);
    }
}
}

simd! {
/// SiLU `x · sigmoid(x)`.
pub fn silu_forward<T: Real>(y: &mut [T], x: &[T]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = v / (T::of(1.0) + (-v).exp());
    }
}
}

simd! {
/// Backward of [`silu_forward`].
pub fn silu_backward<T: Real>(dx: &mut [T], x: &[T], dy: &[T]) {
    let one = T::of(1.0);
    for ((d, &v), &g) in dx.iter_mut().zip(x).zip(dy) {
        let s = one / (one + (-v).exp());
        *d += g * (s * (one + v * (one - s)));
    }
}
}

/// The shape of one multi-head attention: `batch` samples of `tq` queries over `tk` keys and
/// values, in `heads` heads of `hd` channels (`dm = heads·hd`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttnShape {
    pub batch: usize,
    pub tq: usize,
    pub tk: usize,
    pub heads: usize,
    pub hd: usize,
}

/// Multi-head scaled dot-product attention without a mask, for `batch` samples and `heads`
/// heads of `hd` channels (`dm = heads·hd`):
/// `out[b, t, h·hd + i] = Σ_s softmax_s(q[b,t,h]·k[b,s,h] / √hd) v[b, s, h·hd + i]`.
/// `q`, `out` are `[batch·tq, dm]`, `k`, `v` are `[batch·tk, dm]`; `att` saves the
/// probabilities `[batch, heads, tq, tk]` for the backward. Loops, one token at a time: the
/// reference; [`attention_forward_fast`] is the same, vectorized and on one thread.
pub fn attention_forward<T: Real>(
    out: &mut [T],
    att: &mut [T],
    q: &[T],
    k: &[T],
    v: &[T],
    shape: AttnShape,
) {
    let AttnShape {
        batch,
        tq,
        tk,
        heads,
        hd,
    } = shape;
    use rayon::prelude::*;
    let dm = heads * hd;
    debug_assert_eq!(
        (q.len(), k.len(), v.len(), att.len()),
        (
            batch * tq * dm,
            batch * tk * dm,
            batch * tk * dm,
            batch * heads * tq * tk
        )
    );
    let scale = T::of(1.0 / (hd as f64).sqrt());
    out.par_chunks_mut(tq * dm)
        .zip(att.par_chunks_mut(heads * tq * tk))
        .enumerate()
        .for_each(|(b, (ob, ab))| {
            let (qb, kb, vb) = (
                &q[b * tq * dm..(b + 1) * tq * dm],
                &k[b * tk * dm..(b + 1) * tk * dm],
                &v[b * tk * dm..(b + 1) * tk * dm],
            );
            for h in 0..heads {
                for t in 0..tq {
                    let row = &mut ab[(h * tq + t) * tk..(h * tq + t + 1) * tk];
                    let qr = &qb[t * dm + h * hd..t * dm + (h + 1) * hd];
                    let mut mx = T::NEG_INFINITY;
                    for s in 0..tk {
                        let kr = &kb[s * dm + h * hd..s * dm + (h + 1) * hd];
                        row[s] = qr.iter().zip(kr).map(|(&a, &b)| a * b).sum::<T>() * scale;
                        mx = mx.max(row[s]);
                    }
                    let mut sum = T::of(0.0);
                    for r in row.iter_mut() {
                        *r = (*r - mx).exp();
                        sum += *r;
                    }
                    for r in row.iter_mut() {
                        *r /= sum;
                    }
                    let o = &mut ob[t * dm + h * hd..t * dm + (h + 1) * hd];
                    o.fill(T::of(0.0));
                    for (s, &p) in row.iter().enumerate() {
                        let vr = &vb[s * dm + h * hd..s * dm + (h + 1) * hd];
                        for (oi, &vi) in o.iter_mut().zip(vr) {
                            *oi += p * vi;
                        }
                    }
                }
            }
        });
}

/// Backward of [`attention_forward`]: accumulates `dq`, `dk`, `dv` (shaped as `q`, `k`, `v`).
pub fn attention_backward<T: Real>(
    dq: &mut [T],
    dk: &mut [T],
    dv: &mut [T],
    dout: &[T],
    att: &[T],
    q: &[T],
    k: &[T],
    v: &[T],
    shape: AttnShape,
) {
    let AttnShape {
        batch,
        tq,
        tk,
        heads,
        hd,
    } = shape;
    use rayon::prelude::*;
    let dm = heads * hd;
    debug_assert_eq!(att.len(), batch * heads * tq * tk);
    let scale = T::of(1.0 / (hd as f64).sqrt());
    dq.par_chunks_mut(tq * dm)
        .zip(dk.par_chunks_mut(tk * dm))
        .zip(dv.par_chunks_mut(tk * dm))
        .enumerate()
        .for_each(|(b, ((dqb, dkb), dvb))| {
            let (qb, kb, vb) = (
                &q[b * tq * dm..(b + 1) * tq * dm],
                &k[b * tk * dm..(b + 1) * tk * dm],
                &v[b * tk * dm..(b + 1) * tk * dm],
            );
            let mut dp = vec![T::of(0.0); tk];
            for h in 0..heads {
                for t in 0..tq {
                    let p =
                        &att[((b * heads + h) * tq + t) * tk..((b * heads + h) * tq + t + 1) * tk];
                    let dor = &dout[(b * tq + t) * dm + h * hd..(b * tq + t) * dm + (h + 1) * hd];
                    // out = Σ_s p_s v_s: dv_s += p_s dout; dp_s = dout · v_s.
                    for s in 0..tk {
                        let vr = &vb[s * dm + h * hd..s * dm + (h + 1) * hd];
                        dp[s] = dor.iter().zip(vr).map(|(&a, &b)| a * b).sum();
                        for (g, &d) in dvb[s * dm + h * hd..s * dm + (h + 1) * hd]
                            .iter_mut()
                            .zip(dor)
                        {
                            *g += p[s] * d;
                        }
                    }
                    // softmax: dscore_s = p_s (dp_s − Σ p dp); score = q·k · scale.
                    let dot: T = p.iter().zip(&dp).map(|(&a, &b)| a * b).sum();
                    for s in 0..tk {
                        let g = p[s] * (dp[s] - dot) * scale;
                        let (kr, qr) = (
                            &kb[s * dm + h * hd..s * dm + (h + 1) * hd],
                            &qb[t * dm + h * hd..t * dm + (h + 1) * hd],
                        );
                        for (x, &kk) in dqb[t * dm + h * hd..t * dm + (h + 1) * hd]
                            .iter_mut()
                            .zip(kr)
                        {
                            *x += g * kk;
                        }
                        for (x, &qq) in dkb[s * dm + h * hd..s * dm + (h + 1) * hd]
                            .iter_mut()
                            .zip(qr)
                        {
                            *x += g * qq;
                        }
                    }
                }
            }
        });
}

simd! {
    /// `a += b`.
    pub fn add_assign<T: Real>(a: &mut [T], b: &[T]) {
        for (x, &y) in a.iter_mut().zip(b) {
            *x += y;
        }
    }
}

/// `dst ← src` converted to `T` (resized).
pub fn convert_from_f64<T: Real>(dst: &mut Vec<T>, src: &[f64]) {
    dst.clear();
    dst.resize(src.len(), T::of(0.0));
    convert_slice(dst, src);
}

simd! {
    fn convert_slice<T: Real>(dst: &mut [T], src: &[f64]) {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = T::of(s);
        }
    }
}

simd! {
    /// `dst += src` converted to `f64`.
    pub fn add_to_f64<T: Real>(dst: &mut [f64], src: &[T]) {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d += s.to_f64();
        }
    }
}

simd! {
    /// [`softmax`] on each row of `[rows, tk]`.
    fn softmax_rows<T: Real>(p: &mut [T], tk: usize) {
        for row in p.chunks_exact_mut(tk) {
            softmax(row);
        }
    }
}

simd! {
    /// The softmax backward per row of `[rows, tk]`: `ds ← p ⊙ (ds − Σ p ⊙ ds) · scale`.
    fn softmax_backward_rows<T: Real>(ds: &mut [T], p: &[T], tk: usize, scale: T) {
        for (dr, pr) in ds.chunks_exact_mut(tk).zip(p.chunks_exact(tk)) {
            let pd = dot(dr, pr);
            for (d, &pp) in dr.iter_mut().zip(pr) {
                *d = pp * (*d - pd) * scale;
            }
        }
    }
}

/// Head `h` of one sample's `[rows, dm]` buffer as a `[rows, hd]` matrix (row stride `dm`).
fn head<T: Real>(x: &[T], rows: usize, dm: usize, h: usize, hd: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice_with_stride(
        &x[h * hd..(rows - 1) * dm + (h + 1) * hd],
        rows,
        hd,
        dm,
    )
}

/// faer 0.24.4's `MatMut::from_row_major_slice_with_stride_mut` swaps the strides (it writes
/// out of bounds); the column-major view of the transpose, transposed, is right.
fn head_mut<T: Real>(x: &mut [T], rows: usize, dm: usize, h: usize, hd: usize) -> MatMut<'_, T> {
    MatMut::from_column_major_slice_with_stride_mut(
        &mut x[h * hd..(rows - 1) * dm + (h + 1) * hd],
        hd,
        rows,
        dm,
    )
    .transpose_mut()
}

/// [`attention_forward`] as matrix products, per sample and head: `S = Q Kᵀ/√hd`,
/// `P = softmax_rows(S)`, `O = P V`. Runs on the calling thread (the fast path parallelizes
/// over batch shards). (As vectorized loops of dot products it was 1.5× slower per training
/// step.)
pub fn attention_forward_fast<T: Real>(
    out: &mut [T],
    att: &mut [T],
    q: &[T],
    k: &[T],
    v: &[T],
    shape: AttnShape,
) {
    let AttnShape {
        batch,
        tq,
        tk,
        heads,
        hd,
    } = shape;
    let dm = heads * hd;
    debug_assert_eq!(
        (q.len(), k.len(), v.len(), att.len(), out.len()),
        (
            batch * tq * dm,
            batch * tk * dm,
            batch * tk * dm,
            batch * heads * tq * tk,
            batch * tq * dm
        )
    );
    let scale = T::of(1.0 / (hd as f64).sqrt());
    for b in 0..batch {
        let (qb, kb, vb) = (
            &q[b * tq * dm..(b + 1) * tq * dm],
            &k[b * tk * dm..(b + 1) * tk * dm],
            &v[b * tk * dm..(b + 1) * tk * dm],
        );
        let ob = &mut out[b * tq * dm..(b + 1) * tq * dm];
        for h in 0..heads {
            let p = &mut att[(b * heads + h) * tq * tk..(b * heads + h + 1) * tq * tk];
            matmul(
                rm_mut(p, tq, tk),
                Accum::Replace,
                head(qb, tq, dm, h, hd),
                head(kb, tk, dm, h, hd).transpose(),
                scale,
                Par::Seq,
            );
            softmax_rows(p, tk);
            matmul(
                head_mut(ob, tq, dm, h, hd),
                Accum::Replace,
                rm(p, tq, tk),
                head(vb, tk, dm, h, hd),
                T::of(1.0),
                Par::Seq,
            );
        }
    }
}

/// Backward of [`attention_forward_fast`] (and of [`attention_forward`]): `dV += Pᵀ dO`,
/// `dP = dO Vᵀ`, `dS = P ⊙ (dP − rowsum(P ⊙ dP))/√hd`, `dQ += dS K`, `dK += dSᵀ Q`.
/// `scratch` holds one `[tq, tk]` block.
pub fn attention_backward_fast<T: Real>(
    dq: &mut [T],
    dk: &mut [T],
    dv: &mut [T],
    scratch: &mut [T],
    dout: &[T],
    att: &[T],
    q: &[T],
    k: &[T],
    v: &[T],
    shape: AttnShape,
) {
    let AttnShape {
        batch,
        tq,
        tk,
        heads,
        hd,
    } = shape;
    let dm = heads * hd;
    let scale = T::of(1.0 / (hd as f64).sqrt());
    let ds = &mut scratch[..tq * tk];
    for b in 0..batch {
        let (qb, kb, vb, dob) = (
            &q[b * tq * dm..(b + 1) * tq * dm],
            &k[b * tk * dm..(b + 1) * tk * dm],
            &v[b * tk * dm..(b + 1) * tk * dm],
            &dout[b * tq * dm..(b + 1) * tq * dm],
        );
        let (dqb, dkb, dvb) = (
            &mut dq[b * tq * dm..(b + 1) * tq * dm],
            &mut dk[b * tk * dm..(b + 1) * tk * dm],
            &mut dv[b * tk * dm..(b + 1) * tk * dm],
        );
        for h in 0..heads {
            let p = &att[(b * heads + h) * tq * tk..(b * heads + h + 1) * tq * tk];
            matmul(
                head_mut(dvb, tk, dm, h, hd),
                Accum::Add,
                rm(p, tq, tk).transpose(),
                head(dob, tq, dm, h, hd),
                T::of(1.0),
                Par::Seq,
            );
            matmul(
                rm_mut(ds, tq, tk),
                Accum::Replace,
                head(dob, tq, dm, h, hd),
                head(vb, tk, dm, h, hd).transpose(),
                T::of(1.0),
                Par::Seq,
            );
            softmax_backward_rows(ds, p, tk, scale);
            matmul(
                head_mut(dqb, tq, dm, h, hd),
                Accum::Add,
                rm(ds, tq, tk),
                head(kb, tk, dm, h, hd),
                T::of(1.0),
                Par::Seq,
            );
            matmul(
                head_mut(dkb, tk, dm, h, hd),
                Accum::Add,
                rm(ds, tq, tk).transpose(),
                head(qb, tq, dm, h, hd),
                T::of(1.0),
                Par::Seq,
            );
        }
    }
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
