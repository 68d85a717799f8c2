//! The paper's Table 2 metrics for a trained model on a set of windows (normally the held-out
//! species'):
//!
//! - **diffusion loss**: `L_diff` under the fixed protocol of [`fixed_protocol_loss`];
//! - **vertex error**: for each window, motion generated from its own first frame, action and
//!   shape feature, against its ground truth: `√(mean_t tr(E_tᵀ G E_t))` with
//!   `E_t = ΔĈ_t^gen − ΔĈ_t^true` and `G = φ̃ᵀMφ̃ / area` of that identity — the area-weighted
//!   RMS vertex distance of the decoded frames, in template units (unit sphere), without
//!   decoding; averaged over windows;
//! - **smoothness loss**: Eq. 11 (α = β = 1, mean per entry) on the generated, de-normalized
//!   `ΔĈ`; the ground truth's value is reported beside it.
//!
//! Two references put the numbers in scale: the vertex error of *no motion* (`ΔĈ = 0`), and of
//! the ground truth of another window of the same action (the first such window of another
//! clip), i.e. what "the same semantic action, not the same trajectory" costs.

use super::diffusion::{sample, smoothness, Conditions, LossWeights, Sampler};
use super::rng::Rng;
use super::train::{fixed_protocol_loss, make_batch, TrainingSet, WindowRef};
use super::weights::Model;

/// Table 2's numbers for one model.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Metrics {
    pub windows: usize,
    pub diffusion_loss: f64,
    pub vertex_error: f64,
    pub smoothness: f64,
    pub smoothness_truth: f64,
    pub vertex_error_static: f64,
    pub vertex_error_other_clip: Option<f64>,
    pub seconds: f64,
}

/// `√(mean_t tr(E_tᵀ G E_t))` of a coefficient difference `e` `[T, k, 3]` with `G` `[k, k]`: the
/// area-weighted RMS vertex distance it decodes to.
pub fn vertex_error(e: &[f64], gram: &[f64], k: usize) -> f64 {
    // mean over frames of tr(Eᵀ G E), E = k × 3 per frame.
    let frames = e.len() / (k * 3);
    let mut acc = 0.0;
    for f in 0..frames {
        let ef = &e[f * k * 3..(f + 1) * k * 3];
        for c in 0..3 {
            for a in 0..k {
                let mut ga = 0.0;
                for b in 0..k {
                    ga += gram[a * k + b] * ef[b * 3 + c];
                }
                acc += ef[a * 3 + c] * ga;
            }
        }
    }
    (acc / frames as f64).max(0.0).sqrt()
}

/// Scores `model` on `windows` of `set`, generating with `sampler` and `guidance`.
pub fn evaluate(
    model: &Model,
    set: &TrainingSet,
    windows: &[WindowRef],
    sampler: Sampler,
    guidance: f64,
    seed: u64,
    progress: &mut dyn FnMut(f64),
) -> Result<Metrics, String> {
    let t0 = std::time::Instant::now();
    let cfg = model.config();
    let k = cfg.k;
    if set.gram.len() != set.c_star.len() {
        return Err("the data set has no `basis_gram` (rebuild it with this version of `spectralflow dataset build`)".into());
    }
    if cfg.k != set.k || cfg.frames != set.frames || model.labels != set.labels {
        return Err(format!(
            "model (k {}, T {}, {} labels) and data set (k {}, T {}, {} labels) differ",
            cfg.k,
            cfg.frames,
            model.labels.len(),
            set.k,
            set.frames,
            set.labels.len()
        ));
    }
    let lw = LossWeights::default();
    let diffusion = fixed_protocol_loss(
        &model.layout,
        &model.params,
        &model.norm,
        &model.schedule,
        &lw,
        set,
        windows,
        4,
    )
    .diffusion;
    let mut rng = Rng::new(seed);
    let (mut ve, mut ve0, mut sm, mut smt) = (0.0, 0.0, 0.0, 0.0);
    let (mut ve_other, mut n_other) = (0.0, 0usize);
    let per = cfg.frames * k * 3;
    let chunks: Vec<&[WindowRef]> = windows.chunks(16).collect();
    for (ci, chunk) in chunks.iter().enumerate() {
        let b = make_batch(set, chunk, &model.norm, cfg, None);
        let cond = Conditions {
            c0: b.c0,
            action: b.action,
            feature: b.feature,
        };
        let mut x = sample(
            &model.layout,
            &model.params,
            &model.schedule,
            &cond,
            sampler,
            guidance,
            &mut rng,
            &mut |_| {},
        );
        model.norm.denorm_delta(&mut x);
        for (i, w) in chunk.iter().enumerate() {
            let truth = set.window(w);
            let gen = &x[i * per..(i + 1) * per];
            let id = set.clips[w.clip].identity;
            let e: Vec<f64> = gen.iter().zip(&truth).map(|(a, b)| a - b).collect();
            ve += vertex_error(&e, &set.gram[id], k);
            ve0 += vertex_error(&truth, &set.gram[id], k);
            sm += smoothness(gen, &[1.0], cfg.frames, k * 3, 1.0, 1.0, None);
            smt += smoothness(&truth, &[1.0], cfg.frames, k * 3, 1.0, 1.0, None);
            let action = set.clips[w.clip].action;
            if let Some(o) = set
                .train
                .iter()
                .chain(&set.heldout)
                .find(|o| o.clip != w.clip && set.clips[o.clip].action == action)
            {
                let other = set.window(o);
                let e: Vec<f64> = other.iter().zip(&truth).map(|(a, b)| a - b).collect();
                ve_other += vertex_error(&e, &set.gram[id], k);
                n_other += 1;
            }
        }
        progress((ci + 1) as f64 / chunks.len() as f64);
    }
    let n = windows.len().max(1) as f64;
    Ok(Metrics {
        windows: windows.len(),
        diffusion_loss: diffusion,
        vertex_error: ve / n,
        smoothness: sm / n,
        smoothness_truth: smt / n,
        vertex_error_static: ve0 / n,
        vertex_error_other_clip: (n_other > 0).then(|| ve_other / n_other as f64),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// The x₀ error of a model at one timestep, beside two predictors that need no network.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TimestepLoss {
    /// The diffusion timestep `t` (0-based).
    pub t: usize,
    /// `ᾱ_t`.
    pub alpha_bar: f64,
    /// Mean squared error of the model's `x̂₀` (normalized units; an ε model's output is turned
    /// into `x̂₀ = (x_t − √(1−ᾱ) ε̂)/√ᾱ`).
    pub model: f64,
    /// Of `x̂₀ = 0` (the data's mean offset, for x₀ models).
    pub zero: f64,
    /// Of `x̂₀ = √ᾱ_t x_t`, the best linear predictor for unit-variance data: a model that
    /// does not beat it at small `t` does not read its noisy input.
    pub linear: f64,
    /// How much `x̂₀` changes when the noise is drawn again with everything else fixed, as the
    /// RMS of the difference over √2 (0: the prediction ignores `x_t`); beside it the RMS of
    /// `x̂₀`.
    pub noise_sensitivity: f64,
    pub prediction_rms: f64,
}

/// Where along the diffusion a model's `x̂₀` is good: at each of `timesteps`, the mean x₀ error
/// on `windows` (stored windows, no augmentation, conditional) against the zero and linear
/// predictors, and how much the prediction depends on the noise draw. Frame 0 is left out of
/// every sum (x₀ models pin it).
pub fn loss_by_timestep(
    model: &Model,
    set: &TrainingSet,
    windows: &[WindowRef],
    timesteps: &[usize],
    seed: u64,
) -> Vec<TimestepLoss> {
    use super::model::{Inputs, Prediction};
    let cfg = model.config();
    let ab = &model.schedule.alpha_bar;
    let m = cfg.k * 3;
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    for &t in timesteps {
        let a = ab[t.min(ab.len() - 1)];
        let (mut e_model, mut e_zero, mut e_lin, mut sens, mut rms, mut n) =
            (0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
        for chunk in windows.chunks(32) {
            let b = make_batch(set, chunk, &model.norm, cfg, None);
            let tf = vec![t as f64; chunk.len()];
            let (skip, scale) = (
                model.schedule.skip(cfg, &tf),
                model.schedule.out_scale(cfg, &tf),
            );
            let predict = |eps: &[f64]| -> (Vec<f64>, Vec<f64>) {
                let x_t: Vec<f64> =
                    b.x0.iter()
                        .zip(eps)
                        .map(|(x, e)| a.sqrt() * x + (1.0 - a).sqrt() * e)
                        .collect();
                let inp = Inputs {
                    x: &x_t,
                    c0: &b.c0,
                    t: &tf,
                    action: &b.action,
                    feature: &b.feature,
                    skip: &skip,
                    out_scale: &scale,
                };
                let o = model.layout.forward(&model.params, &inp).out;
                let x0 = match cfg.prediction {
                    Prediction::X0 => o,
                    Prediction::Eps => x_t
                        .iter()
                        .zip(&o)
                        .map(|(x, e)| (x - (1.0 - a).sqrt() * e) / a.sqrt())
                        .collect(),
                };
                (x0, x_t)
            };
            let e1: Vec<f64> = (0..b.x0.len()).map(|_| rng.gaussian()).collect();
            let e2: Vec<f64> = (0..b.x0.len()).map(|_| rng.gaussian()).collect();
            let (p1, x_t) = predict(&e1);
            let (p2, _) = predict(&e2);
            for i in 0..b.x0.len() {
                if (i / m) % cfg.frames == 0 {
                    continue;
                }
                let x = b.x0[i];
                e_model += (p1[i] - x).powi(2);
                e_zero += x * x;
                e_lin += (a.sqrt() * x_t[i] - x).powi(2);
                sens += (p1[i] - p2[i]).powi(2) / 2.0;
                rms += p1[i] * p1[i];
                n += 1;
            }
        }
        let n = n.max(1) as f64;
        out.push(TimestepLoss {
            t,
            alpha_bar: a,
            model: e_model / n,
            zero: e_zero / n,
            linear: e_lin / n,
            noise_sensitivity: (sens / n).sqrt(),
            prediction_rms: (rms / n).sqrt(),
        });
    }
    out
}
