//! The diffusion process around the denoiser: the noise schedule, the training loss (paper
//! Eq. 7, 10, 11) with its gradient, and the samplers (DDPM ancestral, DDIM, classifier-free
//! guidance).
//!
//! **Schedule**: Ho et al. (2020)'s linear βₜ from 1e-4 to 0.02 over N = 1000 steps,
//! `ᾱₜ = Πₛ≤ₜ (1 − βₛ)`, `x_t = √ᾱₜ x₀ + √(1 − ᾱₜ) ε` (Eq. 6) with t 0-based.
//!
//! **Loss**: `L = L_diff + λ_smooth L_smooth` (Eq. 10). `L_diff` is the mean over entries of
//! `(ε̂ − ε)²`. `L_smooth` (Eq. 11) is `α·mean‖Δ x̂₀‖² + β·mean‖Δ² x̂₀‖²` over frames on the x₀
//! implied by the prediction, `x̂₀ = (x_t − √(1−ᾱ) ε̂)/√ᾱ`, **weighted by ᾱₜ per sample**: at
//! large t, x̂₀ is a division by √ᾱₜ → 0 and its raw smoothness would dominate the loss with
//! noise; `ᾱ·‖Δx̂₀‖² = ‖Δ(x_t − √(1−ᾱ) ε̂)‖²` stays bounded. Means are per entry (k·3 per
//! frame), in the model's normalized units.

use super::model::{Inputs, Layout};
use super::rng::Rng;
use crate::reconstruct::isometry::{edge_vector, norm};

/// The forward process' βₜ and ᾱₜ.
#[derive(Clone, Debug)]
pub struct Schedule {
    pub beta: Vec<f64>,
    pub alpha_bar: Vec<f64>,
}

impl Schedule {
    /// Linear β from `beta_start` to `beta_end` over `steps` (Ho et al.: 1e-4, 0.02, 1000).
    pub fn linear(steps: usize, beta_start: f64, beta_end: f64) -> Self {
        let beta: Vec<f64> = (0..steps)
            .map(|i| beta_start + (beta_end - beta_start) * i as f64 / (steps.max(2) - 1) as f64)
            .collect();
        let mut ab = 1.0;
        let alpha_bar = beta
            .iter()
            .map(|b| {
                ab *= 1.0 - b;
                ab
            })
            .collect();
        Self { beta, alpha_bar }
    }
    /// The default: 1000 steps, β 1e-4 → 0.02.
    pub fn ddpm() -> Self {
        Self::linear(1000, 1e-4, 0.02)
    }
    pub fn steps(&self) -> usize {
        self.beta.len()
    }
    /// The skip coefficients per sample: `√(1−ᾱ_t)` for a model with `eps_skip`, `√ᾱ_t` with
    /// `x0_skip` (else empty).
    pub fn skip(&self, config: &super::model::Config, t: &[f64]) -> Vec<f64> {
        if config.eps_skip {
            t.iter()
                .map(|&x| (1.0 - self.alpha_bar[x as usize]).sqrt())
                .collect()
        } else if config.x0_skip {
            t.iter()
                .map(|&x| self.alpha_bar[x as usize].sqrt())
                .collect()
        } else {
            Vec::new()
        }
    }
    /// The network output's scale per sample: `√(1−ᾱ_t)` with `x0_skip` (else empty: 1).
    pub fn out_scale(&self, config: &super::model::Config, t: &[f64]) -> Vec<f64> {
        if config.x0_skip {
            t.iter()
                .map(|&x| (1.0 - self.alpha_bar[x as usize]).sqrt())
                .collect()
        } else {
            Vec::new()
        }
    }
}

/// Weights of the training loss.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct LossWeights {
    /// λ_smooth of Eq. 10 (paper: 0.1).
    pub lambda_smooth: f64,
    /// α (velocity) and β (acceleration) of Eq. 11.
    pub alpha: f64,
    pub beta: f64,
    /// Weight of the edge-length loss ([`edge_length_loss`], x₀ models on a data set with
    /// `edge_basis`), weighted by ᾱ_t per sample (the prediction of a nearly pure-noise input is
    /// a blurred mean, which no isometry should be asked of).
    #[serde(default)]
    pub lambda_edge: f64,
    /// How an x₀ model's loss (the x₀ error and Eq. 11 on it) is weighted across timesteps.
    #[serde(default)]
    pub x0_weighting: X0Weighting,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            lambda_smooth: 0.1,
            alpha: 1.0,
            beta: 1.0,
            lambda_edge: 0.0,
            x0_weighting: X0Weighting::Uniform,
        }
    }
}

/// The per-timestep weight of an x₀ model's loss.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum X0Weighting {
    /// Every timestep alike (MDM): the error at low noise, where it is small in any case, is
    /// hardly trained — samples keep the last steps' noise.
    #[default]
    Uniform,
    /// `1 + SNR_t = 1/(1−ᾱ_t)`: the v-prediction loss (Salimans & Ho), i.e. the x₀ loss plus
    /// the ε loss. With the x₀ skip it is the squared error of the network's own output. The
    /// edge-length loss takes the same weight (times its own ᾱ_t).
    V,
}

impl X0Weighting {
    /// The weight of a sample at timestep `t`.
    pub fn at(self, schedule: &Schedule, t: usize) -> f64 {
        match self {
            X0Weighting::Uniform => 1.0,
            X0Weighting::V => 1.0 / (1.0 - schedule.alpha_bar[t]),
        }
    }
}

/// The parts of one loss evaluation.
#[derive(Clone, Copy, Debug, Default)]
pub struct LossParts {
    pub diffusion: f64,
    pub smooth: f64,
    /// The edge-length loss (0 when off).
    pub edge: f64,
    pub total: f64,
}

/// Eq. 11 on `x` (`[B, T, m]`, m entries per frame): `α·mean(Δx)² + β·mean(Δ²x)²`, per-sample
/// weights `w[b]` (mean taken over all samples' differences). Accumulates `∂/∂x · scale` into
/// `grad` when given.
pub fn smoothness(
    x: &[f64],
    w: &[f64],
    t: usize,
    m: usize,
    alpha: f64,
    beta: f64,
    mut grad: Option<(&mut [f64], f64)>,
) -> f64 {
    let b = w.len();
    let (n1, n2) = (
        (b * t.saturating_sub(1) * m).max(1) as f64,
        (b * t.saturating_sub(2) * m).max(1) as f64,
    );
    let mut val = 0.0;
    for s in 0..b {
        let xs = &x[s * t * m..(s + 1) * t * m];
        for f in 0..t.saturating_sub(1) {
            for j in 0..m {
                let d = xs[(f + 1) * m + j] - xs[f * m + j];
                val += alpha * w[s] * d * d / n1;
                if let Some((g, sc)) = grad.as_mut() {
                    let gd = *sc * 2.0 * alpha * w[s] * d / n1;
                    g[s * t * m + (f + 1) * m + j] += gd;
                    g[s * t * m + f * m + j] -= gd;
                }
            }
        }
        for f in 1..t.saturating_sub(1) {
            for j in 0..m {
                let d = xs[(f + 1) * m + j] - 2.0 * xs[f * m + j] + xs[(f - 1) * m + j];
                val += beta * w[s] * d * d / n2;
                if let Some((g, sc)) = grad.as_mut() {
                    let gd = *sc * 2.0 * beta * w[s] * d / n2;
                    g[s * t * m + (f + 1) * m + j] += gd;
                    g[s * t * m + f * m + j] -= 2.0 * gd;
                    g[s * t * m + (f - 1) * m + j] += gd;
                }
            }
        }
    }
    val
}

/// The training loss of a prediction `eps_hat` for noise `eps` added at steps `t` to give
/// `x_t` (all `[B, T, k, 3]`), and `∂L/∂ε̂`.
pub fn loss(
    eps_hat: &[f64],
    eps: &[f64],
    x_t: &[f64],
    t: &[usize],
    schedule: &Schedule,
    frames: usize,
    w: &LossWeights,
) -> (LossParts, Vec<f64>) {
    let n = eps.len() as f64;
    let b = t.len();
    let per = eps.len() / b;
    let m = per / frames;
    let mut grad = vec![0.0; eps.len()];
    let mut diffusion = 0.0;
    for ((g, &p), &e) in grad.iter_mut().zip(eps_hat).zip(eps) {
        diffusion += (p - e) * (p - e) / n;
        *g = 2.0 * (p - e) / n;
    }
    let mut smooth = 0.0;
    if w.lambda_smooth != 0.0 {
        // y = √ᾱ x̂₀ = x_t − √(1−ᾱ) ε̂ ; ∂y/∂ε̂ = −√(1−ᾱ).
        let mut y = vec![0.0; eps.len()];
        for s in 0..b {
            let c = (1.0 - schedule.alpha_bar[t[s]]).sqrt();
            for i in s * per..(s + 1) * per {
                y[i] = x_t[i] - c * eps_hat[i];
            }
        }
        let ones = vec![1.0; b];
        let mut gy = vec![0.0; eps.len()];
        smooth = smoothness(
            &y,
            &ones,
            frames,
            m,
            w.alpha,
            w.beta,
            Some((&mut gy, w.lambda_smooth)),
        );
        for s in 0..b {
            let c = (1.0 - schedule.alpha_bar[t[s]]).sqrt();
            for i in s * per..(s + 1) * per {
                grad[i] -= c * gy[i];
            }
        }
    }
    (
        LossParts {
            diffusion,
            smooth,
            edge: 0.0,
            total: diffusion + w.lambda_smooth * smooth,
        },
        grad,
    )
}

/// The training loss of an x₀ prediction `x0_hat` for the clean offsets `x0` (both
/// `[B, T, k, 3]`, normalized): `L_diff` is the mean of `(x̂₀ − x₀)²` and `L_smooth` Eq. 11's
/// two terms on the error `x̂₀ − x₀` — velocity and acceleration matched to the data's (MDM's
/// velocity loss) rather than pushed to zero, which would favour a statue. Returns the parts and
/// `∂L/∂x̂₀`.
pub fn loss_x0(
    x0_hat: &[f64],
    x0: &[f64],
    batch: usize,
    frames: usize,
    w: &LossWeights,
) -> (LossParts, Vec<f64>) {
    loss_x0_weighted(x0_hat, x0, &vec![1.0; batch], frames, w)
}

/// [`loss_x0`] with a weight per sample (`[B]`; [`X0Weighting::at`] of its timestep), on both
/// the x₀ error and Eq. 11.
pub fn loss_x0_weighted(
    x0_hat: &[f64],
    x0: &[f64],
    sample_weight: &[f64],
    frames: usize,
    w: &LossWeights,
) -> (LossParts, Vec<f64>) {
    let batch = sample_weight.len();
    let n = x0.len() as f64;
    let per = x0.len() / batch.max(1);
    let m = per / frames.max(1);
    let err: Vec<f64> = x0_hat.iter().zip(x0).map(|(a, b)| a - b).collect();
    let mut grad: Vec<f64> = err
        .iter()
        .enumerate()
        .map(|(i, e)| 2.0 * sample_weight[i / per] * e / n)
        .collect();
    let diffusion = err
        .iter()
        .enumerate()
        .map(|(i, e)| sample_weight[i / per] * e * e)
        .sum::<f64>()
        / n;
    let mut smooth = 0.0;
    if w.lambda_smooth != 0.0 {
        smooth = smoothness(
            &err,
            sample_weight,
            frames,
            m,
            w.alpha,
            w.beta,
            Some((&mut grad, w.lambda_smooth)),
        );
    }
    (
        LossParts {
            diffusion,
            smooth,
            edge: 0.0,
            total: diffusion + w.lambda_smooth * smooth,
        },
        grad,
    )
}

/// The edge-length (isometry) loss of an x₀ prediction: animals move almost isometrically, so
/// the decoded edges of a predicted frame should keep the true frame's lengths. Per sample `b`
/// (identity edge rows `rows[b]`, `E × k` row-major, `φ̃_i − φ̃_j`), frame `t`, edge `e`:
/// `ℓ̂ = |rows · (Ĉ_0 + ΔĈ̂_t)|`, `ℓ = |rows · (Ĉ_0 + ΔĈ_t)|` with `ΔĈ = x ⊙ std + mean` (the
/// offsets de-normalized) and the loss `Σ w_b ((ℓ̂ − ℓ)/ℓ̄_b)² / (B·T·E)`, `ℓ̄_b` the mean edge
/// length of the sample's first frame (scale-free). `c0` is `[B, k·3]` raw. Accumulates
/// `scale · ∂/∂x̂₀` into `grad` when given.
///
/// Per sample the edges of all frames are two products (`rows [E, k] · C [k, 3T]`, the
/// prediction's and the truth's) and the gradient a third (`rowsᵀ · G [E, 3T]`); samples run
/// in parallel, each writing only its own slice of `grad`.
pub fn edge_length_loss(
    x0_hat: &[f64],
    x0: &[f64],
    c0: &[f64],
    rows: &[&[f64]],
    std: &[f64],
    mean: &[f64],
    w: &[f64],
    frames: usize,
    k: usize,
    grad: Option<(&mut [f64], f64)>,
) -> f64 {
    use faer::linalg::matmul::matmul;
    use faer::{Accum, Mat, MatRef, Par};
    use rayon::prelude::*;
    let b = w.len();
    let m = k * 3;
    let per = frames * m;
    let count = (0..b)
        .map(|s| frames * (rows[s].len() / k))
        .sum::<usize>()
        .max(1) as f64;
    // One sample: its loss, and with `g` (its `[T, k, 3]` slice) the gradient added in.
    let one = |s: usize, g: Option<(&mut [f64], f64)>| -> f64 {
        let r = rows[s];
        let ne = r.len() / k;
        if ne == 0 {
            return 0.0;
        }
        let rm = MatRef::from_row_major_slice(r, ne, k);
        let c0s = &c0[s * m..(s + 1) * m];
        let mean_len = ((0..ne)
            .map(|e| norm(&edge_vector(&r[e * k..(e + 1) * k], c0s)))
            .sum::<f64>()
            / ne as f64)
            .max(1e-12);
        // C[j, 3f + d] = Ĉ_0 + de-normalized offset of frame f.
        let coef = |x: &[f64]| {
            Mat::<f64>::from_fn(k, 3 * frames, |j, c| {
                let (f, d) = (c / 3, c % 3);
                c0s[j * 3 + d] + x[s * per + f * m + j * 3 + d] * std[j * 3 + d] + mean[j * 3 + d]
            })
        };
        let (ch, ct) = (coef(x0_hat), coef(x0));
        let mut vh = Mat::<f64>::zeros(ne, 3 * frames);
        let mut vt = Mat::<f64>::zeros(ne, 3 * frames);
        matmul(vh.as_mut(), Accum::Replace, rm, ch.as_ref(), 1.0, Par::Seq);
        matmul(vt.as_mut(), Accum::Replace, rm, ct.as_ref(), 1.0, Par::Seq);
        let mut total = 0.0;
        let mut gv = g.as_ref().map(|_| Mat::<f64>::zeros(ne, 3 * frames));
        for f in 0..frames {
            for e in 0..ne {
                let h = [vh[(e, 3 * f)], vh[(e, 3 * f + 1)], vh[(e, 3 * f + 2)]];
                let t = [vt[(e, 3 * f)], vt[(e, 3 * f + 1)], vt[(e, 3 * f + 2)]];
                let (lh, lt) = (norm(&h), norm(&t));
                let diff = (lh - lt) / mean_len;
                total += w[s] * diff * diff / count;
                if let (Some(gv), Some((_, sc))) = (gv.as_mut(), g.as_ref()) {
                    if lh > 1e-12 {
                        // ∂/∂ℓ̂ · ∂ℓ̂/∂v̂.
                        let dl = sc * w[s] * 2.0 * diff / mean_len / count / lh;
                        for d in 0..3 {
                            gv[(e, 3 * f + d)] = dl * h[d];
                        }
                    }
                }
            }
        }
        if let (Some(gv), Some((g, _))) = (gv, g) {
            // ∂v̂/∂C = rows, ∂C/∂x̂₀ = std.
            let mut dc = Mat::<f64>::zeros(k, 3 * frames);
            matmul(
                dc.as_mut(),
                Accum::Replace,
                rm.transpose(),
                gv.as_ref(),
                1.0,
                Par::Seq,
            );
            for f in 0..frames {
                for j in 0..k {
                    for d in 0..3 {
                        g[f * m + j * 3 + d] += dc[(j, 3 * f + d)] * std[j * 3 + d];
                    }
                }
            }
        }
        total
    };
    let totals: Vec<f64> = match grad {
        Some((g, sc)) => g[..b * per]
            .par_chunks_mut(per)
            .enumerate()
            .map(|(s, gs)| one(s, Some((gs, sc))))
            .collect(),
        None => (0..b).into_par_iter().map(|s| one(s, None)).collect(),
    };
    totals.iter().sum()
}

/// ε̂ from an x₀ prediction at `x_t`: `(x_t − √ᾱ x̂₀)/√(1−ᾱ)`, with `t[b]` per sample of `per`
/// numbers (in place on `x0_hat`).
pub fn eps_from_x0(x0_hat: &mut [f64], x_t: &[f64], t: &[f64], schedule: &Schedule) {
    let per = x_t.len() / t.len().max(1);
    for (i, (o, x)) in x0_hat.iter_mut().zip(x_t).enumerate() {
        let ab = schedule.alpha_bar[t[i / per] as usize];
        *o = (x - ab.sqrt() * *o) / (1.0 - ab).sqrt();
    }
}

/// Which reverse process.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sampler {
    /// Ancestral sampling through all N steps with the posterior variance β̃ₜ (Ho et al.).
    Ddpm,
    /// DDIM (Song et al. 2021) over `steps` evenly spaced timesteps; `eta` 0 is deterministic,
    /// 1 matches DDPM's variance.
    Ddim { steps: usize, eta: f64 },
}

/// Which shape feature conditions the cross-attention.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapeFeature {
    /// The mesh's own (what the model was trained with).
    Own,
    /// The training shapes' mean (normalized zero): no shape conditioning. On the spot cow the
    /// shipped model's samples diverge with its own feature (RMSE 1.8 against frame 0, twice the
    /// shape's size) and move like the other meshes' with the mean (0.10).
    Mean,
}

/// How a sample was conditioned on the shape: the feature's RMS z-score against the training
/// identities' per-channel statistics (0.52–1.49 over the shipped model's 65 identities, so
/// not an out-of-distribution test) and which feature was used.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct FeatureUse {
    pub z_rms: f64,
    pub used: &'static str,
}

/// Applies `policy` to a sample's normalized shape feature `fnorm` (zeroed — the training
/// mean — for [`ShapeFeature::Mean`]) and says what was used. `enabled`: the model has
/// cross-attention.
pub fn condition_on_shape(fnorm: &mut [f64], enabled: bool, policy: ShapeFeature) -> FeatureUse {
    let z_rms = (fnorm.iter().map(|v| v * v).sum::<f64>() / fnorm.len().max(1) as f64).sqrt();
    let mean = enabled && policy == ShapeFeature::Mean;
    if mean {
        fnorm.iter_mut().for_each(|v| *v = 0.0);
    }
    FeatureUse {
        z_rms,
        used: if !enabled {
            "none"
        } else if mean {
            "mean"
        } else {
            "own"
        },
    }
}

/// The bound [`clamp_condition`] holds a sample's normalized condition within by default:
/// three training standard deviations per entry.
pub const DEFAULT_CONDITION_CLAMP: f64 = 3.0;

/// Holds each entry of a normalized condition (`Conditions::c0`: the first frame's `Ĉ_0` and its
/// history, each in training standard deviations) within `±limit`, and returns how many entries
/// it moved. Some bodies' rest coefficients lie far outside the training shapes' — the farm
/// Sheep's and Pug's up to 18 and 17 standard deviations in one entry (RMS 3.9), the training
/// Horse's 1.1 — and from there the network extrapolates: every one of the Sheep's samples, of
/// every action, folded its hind legs under the body and read as `death`. Shown the nearest
/// condition inside the range instead (the offsets it draws are still added to the body's own
/// `Ĉ_0`), the Sheep's samples are recognized as often as its real windows (docs/evaluation.md "Holding
/// the condition in range").
pub fn clamp_condition(c0: &mut [f64], limit: f64) -> usize {
    let mut moved = 0;
    for v in c0.iter_mut() {
        let c = v.clamp(-limit, limit);
        if c != *v {
            moved += 1;
            *v = c;
        }
    }
    moved
}

/// [`clamp_condition`] on each of `n` samples' conditions (`c0`, `[n, ·]`): how many entries it
/// moved in each.
pub fn clamp_conditions(c0: &mut [f64], n: usize, limit: f64) -> Vec<usize> {
    let per = c0.len() / n.max(1);
    c0.chunks_mut(per.max(1))
        .map(|c| clamp_condition(c, limit))
        .collect()
}

/// What a batch of samples is conditioned on (normalized, as [`Inputs`]).
#[derive(Clone, Debug)]
pub struct Conditions {
    /// `[B, 1 + H, k, 3]`: the first frame and its motion history
    /// ([`super::weights::Normalization::condition`]).
    pub c0: Vec<f64>,
    /// `[B]`; `config.actions` is "no action".
    pub action: Vec<usize>,
    /// `[B, k, C]` (empty without cross-attention).
    pub feature: Vec<f64>,
}

/// The guided prediction `ε_u + s (ε_c − ε_u)` for a batch at timestep `t` (`s = 1`: the
/// conditional prediction alone, one forward).
pub fn guided_eps(
    layout: &Layout,
    p: &[f64],
    schedule: &Schedule,
    x: &[f64],
    t: f64,
    cond: &Conditions,
    guidance: f64,
) -> Vec<f64> {
    guided_eps_with(
        &mut |inp| layout.forward(p, inp).out,
        layout,
        schedule,
        x,
        t,
        cond,
        guidance,
    )
}

/// [`guided_eps`] with any forward pass (the reference, or [`super::fast::Engine`]).
pub fn guided_eps_with(
    forward: &mut dyn FnMut(&Inputs) -> Vec<f64>,
    layout: &Layout,
    schedule: &Schedule,
    x: &[f64],
    t: f64,
    cond: &Conditions,
    guidance: f64,
) -> Vec<f64> {
    let b = cond.action.len();
    let x0 = layout.config.prediction == super::model::Prediction::X0;
    if guidance == 1.0 {
        let tt = vec![t; b];
        let (skip, scale) = (
            schedule.skip(&layout.config, &tt),
            schedule.out_scale(&layout.config, &tt),
        );
        let mut out = forward(&Inputs {
            x,
            c0: &cond.c0,
            t: &tt,
            action: &cond.action,
            feature: &cond.feature,
            skip: &skip,
            out_scale: &scale,
        });
        if x0 {
            eps_from_x0(&mut out, x, &tt, schedule);
        }
        return out;
    }
    // One forward over [conditional; unconditional].
    let x2: Vec<f64> = x.iter().chain(x.iter()).copied().collect();
    let c02: Vec<f64> = cond.c0.iter().chain(cond.c0.iter()).copied().collect();
    let f2: Vec<f64> = cond
        .feature
        .iter()
        .chain(cond.feature.iter())
        .copied()
        .collect();
    let a2: Vec<usize> = cond
        .action
        .iter()
        .copied()
        .chain(std::iter::repeat_n(layout.config.null_action(), b))
        .collect();
    let tt = vec![t; 2 * b];
    let (skip, scale) = (
        schedule.skip(&layout.config, &tt),
        schedule.out_scale(&layout.config, &tt),
    );
    let mut out = forward(&Inputs {
        x: &x2,
        c0: &c02,
        t: &tt,
        action: &a2,
        feature: &f2,
        skip: &skip,
        out_scale: &scale,
    });
    if x0 {
        eps_from_x0(&mut out, &x2, &tt, schedule);
    }
    let (c, u) = out.split_at(x.len());
    c.iter()
        .zip(u)
        .map(|(c, u)| u + guidance * (c - u))
        .collect()
}

/// Draws `x₀` (`[B, T, k, 3]`, normalized) by the reverse process with the denoiser and
/// guidance. `progress` gets the fraction done.
pub fn sample(
    layout: &Layout,
    p: &[f64],
    schedule: &Schedule,
    cond: &Conditions,
    sampler: Sampler,
    guidance: f64,
    rng: &mut Rng,
    progress: &mut dyn FnMut(f64),
) -> Vec<f64> {
    let c = &layout.config;
    let len = cond.action.len() * c.frames * c.k * 3;
    sample_with(
        &mut |x, t| guided_eps(layout, p, schedule, x, t, cond, guidance),
        len,
        schedule,
        sampler,
        rng,
        progress,
    )
}

/// [`sample`] with the denoiser on the fast `f32` path ([`super::fast::Engine`]; the sampler's
/// own arithmetic stays `f64`): the CPU sampler of `sample --cpu`, `animate --cpu` and `eval`.
/// The samples of a batch are independent, so the shard size (one shard per thread) changes
/// nothing but the speed.
pub fn sample_f32(
    layout: &Layout,
    p: &[f64],
    schedule: &Schedule,
    cond: &Conditions,
    sampler: Sampler,
    guidance: f64,
    rng: &mut Rng,
    progress: &mut dyn FnMut(f64),
) -> Vec<f64> {
    let c = &layout.config;
    let b = cond.action.len() * if guidance == 1.0 { 1 } else { 2 };
    let mut engine = super::fast::Engine::<f32>::new(
        layout,
        b.div_ceil(rayon::current_num_threads().max(1)).max(1),
    );
    engine.set_params(p);
    let len = cond.action.len() * c.frames * c.k * 3;
    let mut forward = |inp: &Inputs| {
        let mut out = Vec::new();
        engine.forward(inp, &mut out);
        out
    };
    sample_with(
        &mut |x, t| guided_eps_with(&mut forward, layout, schedule, x, t, cond, guidance),
        len,
        schedule,
        sampler,
        rng,
        progress,
    )
}

/// The timesteps a sampler visits, in order (DDPM: every one, from the last; DDIM: `steps`
/// evenly spaced ones).
pub fn timesteps(schedule: &Schedule, sampler: Sampler) -> Vec<usize> {
    let n = schedule.steps();
    match sampler {
        Sampler::Ddpm => (0..n).rev().collect(),
        Sampler::Ddim { steps, .. } => {
            let s = steps.clamp(1, n);
            let mut v: Vec<usize> = (0..s).map(|i| (i * n) / s).collect();
            v.dedup();
            v.reverse();
            v
        }
    }
}

/// The timestep after step `i` of `steps` (−1: the clean sample).
pub fn previous(steps: &[usize], i: usize, sampler: Sampler) -> isize {
    match sampler {
        Sampler::Ddpm => steps[i] as isize - 1,
        Sampler::Ddim { .. } => steps.get(i + 1).map_or(-1, |&s| s as isize),
    }
}

/// The reverse process for any noise predictor `eps(x_t, t)` over `len` numbers.
pub fn sample_with(
    eps_fn: &mut dyn FnMut(&[f64], f64) -> Vec<f64>,
    len: usize,
    schedule: &Schedule,
    sampler: Sampler,
    rng: &mut Rng,
    progress: &mut dyn FnMut(f64),
) -> Vec<f64> {
    let mut x: Vec<f64> = (0..len).map(|_| rng.gaussian()).collect();
    let ab = |t: isize| {
        if t < 0 {
            1.0
        } else {
            schedule.alpha_bar[t as usize]
        }
    };
    let steps = timesteps(schedule, sampler);
    for (i, &t) in steps.iter().enumerate() {
        let eps = eps_fn(&x, t as f64);
        let a_t = ab(t as isize);
        let prev = previous(&steps, i, sampler);
        let a_p = ab(prev);
        let x0: Vec<f64> = x
            .iter()
            .zip(&eps)
            .map(|(xt, e)| (xt - (1.0 - a_t).sqrt() * e) / a_t.sqrt())
            .collect();
        match sampler {
            Sampler::Ddpm => {
                // Posterior q(x_{t−1} | x_t, x̂₀): mean c₀ x̂₀ + c₁ x_t, variance β̃ₜ.
                let beta = schedule.beta[t];
                let c0 = a_p.sqrt() * beta / (1.0 - a_t);
                let c1 = (1.0 - beta).sqrt() * (1.0 - a_p) / (1.0 - a_t);
                let var = if t > 0 {
                    beta * (1.0 - a_p) / (1.0 - a_t)
                } else {
                    0.0
                };
                for (xi, x0i) in x.iter_mut().zip(&x0) {
                    let z = if t > 0 { rng.gaussian() } else { 0.0 };
                    *xi = c0 * x0i + c1 * *xi + var.sqrt() * z;
                }
            }
            Sampler::Ddim { eta, .. } => {
                let sigma = eta
                    * ((1.0 - a_p) / (1.0 - a_t) * (1.0 - a_t / a_p))
                        .max(0.0)
                        .sqrt();
                let dir = (1.0 - a_p - sigma * sigma).max(0.0).sqrt();
                for ((xi, x0i), e) in x.iter_mut().zip(&x0).zip(&eps) {
                    let z = if prev >= 0 && sigma > 0.0 {
                        rng.gaussian()
                    } else {
                        0.0
                    };
                    *xi = a_p.sqrt() * x0i + dir * e + sigma * z;
                }
            }
        }
        progress((i + 1) as f64 / steps.len() as f64);
    }
    x
}

/// Re-references de-normalized samples `[B, T, m]` to their first frame: `ΔĈ_t ← ΔĈ_t − ΔĈ_0`.
/// The target's first frame is zero by definition (`ΔĈ_t = Ĉ_t − Ĉ_0`), but a sample's is
/// whatever the network drew — on the held-out Wolf about 60% of the motion's RMS, on meshes
/// far from the training shapes larger than the motion — and a nonzero `ΔĈ_0` is a constant
/// distortion of the input shape carried through every frame. Anchoring keeps the motion and
/// starts it from the given shape.
pub fn anchor_first_frame(x: &mut [f64], frames: usize, m: usize) {
    for s in x.chunks_exact_mut(frames * m) {
        let first = s[..m].to_vec();
        for f in s.chunks_exact_mut(m) {
            for (v, z) in f.iter_mut().zip(&first) {
                *v -= z;
            }
        }
    }
}

/// The most frames one rollout draws (`--frames`): 42 windows of a 25-frame model, 33 s at
/// 30 fps (bounded time and memory for any request).
pub const MAX_FRAMES: usize = crate::util::limits::MAX_FRAMES;

/// Windows of `window` frames that a rollout of `frames` frames draws: the first gives
/// `window` frames, each next one `window − 1` (it shares its first frame with the last one).
pub fn rollout_windows(frames: usize, window: usize) -> usize {
    if frames <= window || window < 2 {
        1
    } else {
        1 + (frames - window).div_ceil(window - 1)
    }
}

/// Chains windows of `window` frames into motions of `frames` frames for `n` samples, the way
/// `sample`, `animate` and `eval --window` go past the model's window: window 0 is drawn from
/// each sample's `c0` (`[n, m]`, `m = k·3`: the rest pose's coefficients, or a real first
/// frame) and its motion `history` (`[n, H·m]`, the offsets at the model's history `lags` from
/// that frame; empty: still), each next window from the last frame drawn so far for its sample
/// and the history those frames give, and its frames `1..` are added to that frame (relative to
/// the window's own frame 0, so a window whose first frame is not exactly zero joins without a
/// jump). `draw(w, firsts, history, seed)` draws window `w` for every sample from `firsts`
/// (`[n, m]`) and `history` (`[n, H·m]`) with noise seed `seed` ([`window_seed`]) and returns ΔĈ
/// relative to those frames, `[n, window, m]`. Returns ΔĈ relative to `c0`, `[n, frames, m]`;
/// one window (`frames ≤ window`) is window 0 cut to `frames`.
///
/// `ease` eases each later window in ([`ease_seam`]; 0 or 1: joined as drawn): the model draws
/// a window's first step from its first frame alone, and that step is a jolt — with the shipped
/// model on the demo walk 2–4× the median step, up to 1.7× the largest anywhere else (docs/evaluation.md
/// "Where windows join").
pub fn rollout<E>(
    c0: &[f64],
    history: &[f64],
    lags: &[usize],
    n: usize,
    frames: usize,
    window: usize,
    ease: usize,
    seed: u64,
    mut draw: impl FnMut(usize, &[f64], &[f64], u64) -> Result<Vec<f64>, E>,
) -> Result<Vec<f64>, E> {
    assert!(n > 0 && c0.len() % n == 0, "rollout: c0 is [n, m]");
    let m = c0.len() / n;
    let hm = lags.len() * m;
    assert!(
        history.is_empty() || history.len() == n * hm,
        "rollout: history is [n, H·m]"
    );
    let mut delta = vec![0.0; n * frames * m];
    // Each sample's last frame so far, relative to `c0`, and its history.
    let mut last = vec![0.0; n * m];
    let mut hist = if history.is_empty() {
        vec![0.0; n * hm]
    } else {
        history.to_vec()
    };
    let mut done = 0;
    for w in 0..rollout_windows(frames, window) {
        let firsts: Vec<f64> = c0.iter().zip(&last).map(|(a, b)| a + b).collect();
        let x = draw(w, &firsts, &hist, window_seed(seed, w))?;
        assert_eq!(
            x.len(),
            n * window * m,
            "rollout: a window of {n} × {window} × {m}"
        );
        let first = usize::from(w > 0);
        let take = (window - first).min(frames - done);
        for s in 0..n {
            let xs = &x[s * window * m..(s + 1) * window * m];
            for f in 0..take {
                for j in 0..m {
                    let base = if w == 0 { 0.0 } else { last[s * m + j] - xs[j] };
                    delta[(s * frames + done + f) * m + j] = base + xs[(first + f) * m + j];
                }
            }
            if w > 0 {
                ease_seam(
                    &mut delta[s * frames * m..(s + 1) * frames * m],
                    m,
                    done - 1,
                    take,
                    ease,
                );
            }
            let p = done + take - 1;
            let d = &delta[s * frames * m..(s + 1) * frames * m];
            last[s * m..(s + 1) * m].copy_from_slice(&d[p * m..(p + 1) * m]);
            for (li, &l) in lags.iter().enumerate() {
                let q = p.saturating_sub(l);
                for j in 0..m {
                    hist[s * hm + li * m + j] = d[q * m + j] - d[p * m + j];
                }
            }
        }
        done += take;
    }
    Ok(delta)
}

/// The frames over which [`rollout`] eases each later window in by default ([`ease_seam`]):
/// 16 of the 24 a window adds. On the shipped model's demo walk (8 samples, guidance 1) the
/// largest step within 8 frames of the seam is then at most 1.01× the largest elsewhere (1.70×
/// joined as drawn); 8 frames leave 1.15×, with a visible catch-up (docs/evaluation.md "Where windows join").
pub const DEFAULT_SEAM_EASE: usize = 16;

/// Eases a window into the motion before it, for one sample's motion `d` (`[frames, m]`): the
/// window starts at frame `seam` (the last frame of the one before, `seam ≥ 1`) and adds the
/// `take` frames after it. Its first step becomes the step into the seam (the velocity carries
/// on), and the excess of its drawn first step over that one is faded in over the next `ease`
/// frames with a raised cosine, so that from frame `seam + ease` on the window is as drawn
/// (the pose the model stepped to is reached, not dropped). `ease` 0 or 1: unchanged.
pub fn ease_seam(d: &mut [f64], m: usize, seam: usize, take: usize, ease: usize) {
    if ease < 2 || seam == 0 || take == 0 {
        return;
    }
    let at = |d: &[f64], f: usize, j: usize| d[f * m + j];
    let excess: Vec<f64> = (0..m)
        .map(|j| (at(d, seam + 1, j) - at(d, seam, j)) - (at(d, seam, j) - at(d, seam - 1, j)))
        .collect();
    for q in 1..=take.min(ease - 1) {
        let faded = 0.5 * (1.0 - (std::f64::consts::PI * (q - 1) as f64 / (ease - 1) as f64).cos());
        for (j, e) in excess.iter().enumerate() {
            d[(seam + q) * m + j] -= (1.0 - faded) * e;
        }
    }
}

/// Extends motions of `drawn` frames (`[n, drawn, m]`) to `frames` by holding each sample's
/// last frame: how a one-shot action ([`crate::data::actions::is_cyclic`]) goes past its window.
pub fn hold_last(delta: &[f64], n: usize, drawn: usize, frames: usize, m: usize) -> Vec<f64> {
    assert!(drawn >= 1 && drawn <= frames && delta.len() == n * drawn * m);
    let mut out = Vec::with_capacity(n * frames * m);
    for s in 0..n {
        let d = &delta[s * drawn * m..(s + 1) * drawn * m];
        out.extend_from_slice(d);
        for _ in drawn..frames {
            out.extend_from_slice(&d[(drawn - 1) * m..]);
        }
    }
    out
}

/// Frames from the start of a rollout to the end of its window `w` (0-based): where window `w`
/// starts is `rollout_frames(w - 1, window) - 1`.
pub fn rollout_frames(w: usize, window: usize) -> usize {
    window + w * (window - 1)
}

/// The noise seed of window `w` of a rollout: window 0 keeps `seed` (a one-window draw is the
/// same as before rollouts existed).
pub fn window_seed(seed: u64, w: usize) -> u64 {
    seed.wrapping_add((w as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// How a rollout keeps a gait's pace past its first window ([`draw_at_pace`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Pace {
    /// The guidance scales a later window may be drawn at.
    pub scales: Vec<f64>,
    /// A window whose pace is within this factor of the window before it is kept (≥ 1).
    pub tolerance: f64,
}

/// The guidance scales [`Pace`] chooses from by default: the default rollout guidance, one
/// below it and two above (docs/evaluation.md "Keeping the pace": without the scale below, the farm
/// animals' second windows from real frames overshoot, FID 3.6× the real floor).
pub const DEFAULT_PACE_SCALES: [f64; 4] = [1.0, 1.5, 2.0, 2.5];

/// The factor within which [`Pace`] keeps a window's pace by default: ×1.2, beside the real
/// walks' and runs' ×1.06 (median) and ×1.13 (80th percentile) from one window to the next
/// ([`crate::data::actions::GAITS`]).
pub const DEFAULT_PACE_TOLERANCE: f64 = 1.2;

impl Default for Pace {
    fn default() -> Pace {
        Pace {
            scales: DEFAULT_PACE_SCALES.to_vec(),
            tolerance: DEFAULT_PACE_TOLERANCE,
        }
    }
}

/// The pace of one window `x` (`[frames, k, 3]`): the mean over its steps of the area-weighted
/// RMS vertex distance each step decodes to (`gram`, `[k, k]` row-major: `φ̃ᵀ M φ̃ / Σ M` of the
/// body; [`crate::denoiser::eval::vertex_error`]).
pub fn pace(x: &[f64], k: usize, gram: &[f64]) -> f64 {
    let m = k * 3;
    let frames = x.len() / m;
    if frames < 2 {
        return 0.0;
    }
    let mut step = vec![0.0; m];
    let mut sum = 0.0;
    for f in 1..frames {
        for j in 0..m {
            step[j] = x[f * m + j] - x[(f - 1) * m + j];
        }
        sum += crate::denoiser::eval::vertex_error(&step, gram, k);
    }
    sum / (frames - 1) as f64
}

/// Draws a later window of a rollout at the guidance that keeps each sample's pace.
///
/// `draw(g)` draws the window of all `n` samples at guidance `g`, always from the same noise
/// (`[n, frames, m]`); `target[s]` is the pace sample `s` should keep (the callers pass the
/// [`pace`] of its window before), or `None` for a sample that is not a gait (it keeps the
/// draw at `start`);
/// `pace_of(s, window)` measures sample `s`'s window. The model's walk from a pose it drew
/// itself slows on bodies it never saw (the held-out Wolf's second window at a third of its
/// first one's pace at guidance 1, half at 1.5) and holds its pace on others (the farm Zebra at
/// 1): one scale cannot serve both. So the window is drawn at `start`, then at the next larger
/// scale of `pace.scales` while some sample is slower than its target by more than
/// `pace.tolerance` at every scale drawn so far, and at the next smaller while some is faster;
/// each sample keeps the draw whose pace is nearest its target (by ratio; the earlier draw on a
/// tie). Returns the window and the scale each sample was drawn at.
pub fn draw_at_pace<E>(
    n: usize,
    per: usize,
    start: f64,
    target: &[Option<f64>],
    pace: &Pace,
    pace_of: impl Fn(usize, &[f64]) -> f64,
    mut draw: impl FnMut(f64) -> Result<Vec<f64>, E>,
) -> Result<(Vec<f64>, Vec<f64>), E> {
    assert_eq!(target.len(), n, "draw_at_pace: one target per sample");
    let mut x = draw(start)?;
    assert_eq!(x.len(), n * per, "draw_at_pace: a window of {n} × {per}");
    let mut chosen = vec![start; n];
    let target: Vec<Option<f64>> = target
        .iter()
        .map(|t| t.filter(|t| t.is_finite() && *t > 0.0))
        .collect();
    // Each sample's log pace ratio to its target (0 for the samples not matched).
    let miss = |s: usize, w: &[f64]| target[s].map_or(0.0, |t| (pace_of(s, w) / t).ln());
    let mut err: Vec<f64> = (0..n)
        .map(|s| miss(s, &x[s * per..(s + 1) * per]))
        .collect();
    let tol = pace.tolerance.max(1.0).ln();
    let mut up: Vec<f64> = pace.scales.iter().copied().filter(|&g| g > start).collect();
    up.sort_by(|a, b| a.total_cmp(b));
    let mut down: Vec<f64> = pace.scales.iter().copied().filter(|&g| g < start).collect();
    down.sort_by(|a, b| b.total_cmp(a));
    let (mut up, mut down) = (up.into_iter(), down.into_iter());
    loop {
        let slow = err.iter().any(|&e| e < -tol);
        let fast = err.iter().any(|&e| e > tol);
        let g =
            if slow { up.next() } else { None }.or_else(|| if fast { down.next() } else { None });
        let Some(g) = g else { break };
        let y = draw(g)?;
        for s in 0..n {
            let ys = &y[s * per..(s + 1) * per];
            let e = miss(s, ys);
            if target[s].is_some() && e.abs() < err[s].abs() {
                x[s * per..(s + 1) * per].copy_from_slice(ys);
                err[s] = e;
                chosen[s] = g;
            }
        }
    }
    Ok((x, chosen))
}
