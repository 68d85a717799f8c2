//! Evaluation: does the generated motion do the asked-for action, varied, smooth and without
//! distorting the shape — on species the model never saw?
//!
//! - [`metrics`]: ARAP and rigid RMSE (paper Table 4), FID, diversity, multimodality (MDM);
//! - [`recognizer`]: the action classifier trained on real aligned trajectories, whose features
//!   FID and the diversities are measured in;
//! - [`evaluate`]: all of them for a model on a data set's held-out windows, per action and
//!   overall, beside the same measures of the real windows (the ceilings);
//! - [`plot`] and [`report`]: PNG charts and the markdown page of `eval --report DIR`.

pub mod identities;
pub mod mesh;
pub mod metrics;
pub mod nearest_clip;
pub mod plot;
pub mod recognizer;
pub mod report;

use std::collections::BTreeMap;

use faer::Mat;

use crate::denoiser::diffusion::{draw_at_pace, pace, sample_f32, smoothness};
use crate::denoiser::eval::vertex_error;
use crate::denoiser::rng::Rng;
use crate::denoiser::train::{make_batch, TrainingSet, WindowRef};
use crate::denoiser::{Conditions, Model, Sampler};
use metrics::{
    diversity, frechet_distance, frechet_distance_weighted, multimodality, sequence_rmse, Arap,
};
use recognizer::Recognizer;

/// How [`evaluate`] samples.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EvalOptions {
    /// Samples drawn per evaluated window (each from that window's first frame).
    pub samples: usize,
    /// Windows evaluated per (identity, action) pair, evenly spaced among its windows.
    pub windows_per_pair: usize,
    #[serde(skip)]
    pub sampler: Sampler,
    /// The guidance of each window drawn from a real first frame.
    pub guidance: f64,
    /// The guidance of each later window of a rollout (`--window` past 1), drawn from the
    /// motion's own last frame ([`crate::pipeline::DEFAULT_ROLLOUT_GUIDANCE`]).
    pub rollout_guidance: f64,
    pub seed: u64,
    /// Which shape feature conditions each sample ([`crate::denoiser::diffusion::condition_on_shape`]).
    pub shape_feature: crate::denoiser::diffusion::ShapeFeature,
    /// Re-reference each sample to its first frame ([`crate::denoiser::diffusion::anchor_first_frame`]).
    pub anchor: bool,
    /// Pairs drawn for diversity (MDM: 200) and per action for multimodality (MDM: 20).
    pub diversity_pairs: usize,
    pub multimodality_pairs: usize,
    /// Restore each sample's isometry to its first frame ([`crate::reconstruct::isometry`]), as
    /// `animate --isometry` does: the ARAP kind needs the identity's mesh decoder, the
    /// edge-length kind the data set's `edge_basis`; samples with neither are counted in
    /// [`Evaluation::isometry_skipped`].
    pub isometry: Option<crate::reconstruct::isometry::IsometryOptions>,
    /// How a rollout's windows are conditioned past the first ([`crate::pipeline::Chain`]).
    pub chain: crate::pipeline::Chain,
    /// The frames over which each later window is eased in ([`crate::denoiser::diffusion::ease_seam`]).
    pub seam_ease: usize,
    /// How each later window of a gait keeps the pace of the window before it
    /// ([`crate::pipeline::MotionRequest::pace`]; `None`: at `rollout_guidance`).
    pub pace: Option<crate::denoiser::diffusion::Pace>,
    /// The bound each entry of a window's normalized condition is held within
    /// ([`crate::pipeline::MotionRequest::condition_clamp`]; `None`: as it is).
    pub condition_clamp: Option<f64>,
    /// Which window of a rollout to judge (1-based): 1 is the model's draw from each real
    /// window's first frame; 2, 3, … each window after it, drawn from the last frame of the one
    /// before (as `animate` makes longer motions), judged relative to its own first frame. Past
    /// 1 only the looping actions' windows are evaluated ([`crate::data::actions::CYCLIC`]).
    pub window: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            samples: 10,
            windows_per_pair: 3,
            sampler: Sampler::Ddim {
                steps: 50,
                eta: 1.0,
            },
            guidance: 1.0,
            rollout_guidance: crate::pipeline::DEFAULT_ROLLOUT_GUIDANCE,
            seed: 0,
            shape_feature: crate::denoiser::diffusion::ShapeFeature::Own,
            anchor: true,
            diversity_pairs: 200,
            multimodality_pairs: 20,
            isometry: None,
            window: 1,
            chain: crate::pipeline::Chain::Raw,
            seam_ease: crate::denoiser::diffusion::DEFAULT_SEAM_EASE,
            pace: Some(crate::denoiser::diffusion::Pace::default()),
            condition_clamp: Some(crate::denoiser::diffusion::DEFAULT_CONDITION_CLAMP),
        }
    }
}

/// An identity's mesh in the template's frame, to decode coefficients into vertices.
pub struct MeshDecoder {
    pub faces: Vec<[u32; 3]>,
    /// The aligned basis `φ̃` (n × k).
    pub basis: Mat<f64>,
}

impl MeshDecoder {
    /// Vertices of every frame of `Ĉ_t = Ĉ_0 + ΔĈ_t` (`c0` `[k·3]`, `delta` `[T·k·3]`).
    pub fn decode(&self, c0: &[f64], delta: &[f64]) -> Vec<Vec<[f64; 3]>> {
        let k = self.basis.ncols();
        delta
            .chunks(k * 3)
            .map(|d| {
                let c = Mat::from_fn(k, 3, |r, x| c0[r * 3 + x] + d[r * 3 + x]);
                let v = &self.basis * &c;
                (0..v.nrows())
                    .map(|i| [v[(i, 0)], v[(i, 1)], v[(i, 2)]])
                    .collect()
            })
            .collect()
    }

    /// ARAP and RMSE of one decoded sequence against its first frame.
    pub fn deformation(&self, c0: &[f64], delta: &[f64]) -> (f64, f64) {
        let frames = self.decode(c0, delta);
        let arap = Arap::new(&frames[0], &self.faces).sequence(&frames);
        (arap, sequence_rmse(&frames))
    }
}

/// The measures of one group of samples (one action, or all) beside the real windows'.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Measures {
    /// Real windows of the split in the group.
    pub windows: usize,
    /// Generated samples in the group.
    pub samples: usize,
    pub recognition_accuracy: Option<f64>,
    pub gt_recognition_accuracy: Option<f64>,
    /// The independent check ([`nearest_clip`]): the share of samples whose nearest real window
    /// of their identity has the asked-for action; of the real windows, each left out of its own
    /// search (the ceiling).
    pub nearest_clip_accuracy: Option<f64>,
    pub gt_nearest_clip_accuracy: Option<f64>,
    /// FID of the generated samples against the real windows.
    pub fid: Option<f64>,
    /// FID between two halves of the real windows (alternate windows): the noise floor.
    pub gt_fid: Option<f64>,
    pub diversity: Option<f64>,
    pub gt_diversity: Option<f64>,
    pub multimodality: Option<f64>,
    pub gt_multimodality: Option<f64>,
    /// Vertex error against the window each sample started from.
    pub vertex_error: VertexError,
    /// The network's own first-frame offset `√(ΔĈ_0ᵀ G ΔĈ_0)` before anchoring (0 for real
    /// windows by definition): how far its first frame strays from the given shape.
    pub first_frame_offset: Option<f64>,
    /// Eq. 11's two terms on the generated `ΔĈ`, and on the real windows'.
    pub smoothness: Smoothness,
    pub gt_smoothness: Smoothness,
    /// Table 4 on the decoded meshes (identities with a [`MeshDecoder`] only).
    pub arap: Option<f64>,
    pub gt_arap: Option<f64>,
    pub rmse: Option<f64>,
    pub gt_rmse: Option<f64>,
    /// The like-for-like reference: the `gt_` measures above are over every real window of the
    /// group, in the split's mixture of actions (in the shared data mostly idle), while the samples are spread
    /// evenly over the evaluated (identity, action) pairs.
    pub matched: Matched,
}

/// The real side measured in the samples' own mixture ([`Measures::matched`]).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Matched {
    /// The real windows the samples started from (up to `windows_per_pair` per (identity,
    /// action), each with `samples` samples), and over them: recognition, the nearest-clip
    /// check (each window left out of its own search), ARAP and RMSE.
    pub windows: usize,
    pub gt_recognition_accuracy: Option<f64>,
    pub gt_nearest_clip_accuracy: Option<f64>,
    /// The nearest-clip check's transfer ceiling ([`nearest_clip::NearestClip::transfer`]): per
    /// evaluated (identity, action), the share of the real windows of that action from other
    /// source files (any split; the identity's own augmentations left out) that the identity's
    /// nearest window labels so, weighted like the samples. What real motion of other bodies
    /// scores on this body; `None` when the data set has no other source with the action.
    pub transfer_nearest_clip_accuracy: Option<f64>,
    pub gt_arap: Option<f64>,
    pub gt_rmse: Option<f64>,
    /// FID of the samples against every real window of the group, each weighted so that every
    /// action carries the samples' share of it ([`metrics::frechet_distance_weighted`]); the
    /// floor: one half of the real windows against the other, both weighted so. Within one
    /// action, equal to [`Measures::fid`] and [`Measures::gt_fid`].
    pub fid: Option<f64>,
    pub gt_fid: Option<f64>,
}

/// Vertex errors (area-weighted RMS vertex distance, template units): per evaluated window the
/// best of its samples and their mean, averaged over windows; and of no motion (`ΔĈ = 0`).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct VertexError {
    pub best: Option<f64>,
    pub mean: Option<f64>,
    pub no_motion: Option<f64>,
}

/// Eq. 11's terms: the mean squared first (velocity) and second (acceleration) time
/// differences of `ΔĈ` per entry.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Smoothness {
    pub velocity: Option<f64>,
    pub acceleration: Option<f64>,
}

/// Everything [`evaluate`] finds.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Evaluation {
    pub overall: Measures,
    pub per_action: BTreeMap<String, Measures>,
    /// `confusion[true][predicted]` of the generated samples, and of the real windows.
    pub confusion: Vec<Vec<usize>>,
    pub gt_confusion: Vec<Vec<usize>>,
    pub labels: Vec<String>,
    pub identities: Vec<String>,
    pub mesh_identities: Vec<String>,
    pub options: EvalOptions,
    /// Samples the requested restoration could not be applied to (no mesh decoder for the ARAP
    /// kind, no `edge_basis` for the edge-length kind): their numbers are unrestored.
    pub isometry_skipped: usize,
    /// What the restoration did to the samples (none without `--isometry`).
    pub isometry: Option<crate::reconstruct::isometry::IsometrySummary>,
    /// Each evaluated window with what the recognizer read in it and in each of its samples:
    /// which windows the model fails, not only how often.
    pub per_window: Vec<WindowResult>,
    pub seconds: f64,
}

/// One evaluated window ([`Evaluation::per_window`]): where it lies in the data set, the
/// recognizer's label of the real window and of each sample drawn from it, and their RMSE
/// against the first frame (`None` without a mesh decoder for the identity).
#[derive(Clone, Debug, serde::Serialize)]
pub struct WindowResult {
    pub identity: String,
    pub action: String,
    /// The clip's index in the data set and its length in frames; the window's first frame.
    pub clip: usize,
    pub clip_frames: usize,
    pub start: usize,
    pub real_label: String,
    pub real_rmse: Option<f64>,
    pub sample_labels: Vec<String>,
    pub sample_rmse: Vec<Option<f64>>,
}

struct Generated {
    window: WindowRef,
    action: usize,
    delta: Vec<f64>,
    /// `√(ΔĈ_0ᵀ G ΔĈ_0)` as drawn.
    first_offset: f64,
    /// The judged window's first frame when it is not the real window's (`window` > 1).
    first: Option<Vec<f64>>,
}

fn mean_of(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Scores `model` on `windows` (normally a data set's held-out split): for each (identity,
/// action) pair, up to `windows_per_pair` of its windows, `samples` motions each from the
/// window's first frame, action and shape feature; every measure of [`Measures`] per action
/// and overall. `decoders` (by identity index) enable ARAP and RMSE.
pub fn evaluate(
    model: &Model,
    rec: &Recognizer,
    set: &TrainingSet,
    windows: &[WindowRef],
    decoders: &BTreeMap<usize, &MeshDecoder>,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(&str, f64),
) -> Result<Evaluation, String> {
    let t0 = std::time::Instant::now();
    let cfg = model.config();
    let (k, t) = (cfg.k, cfg.frames);
    if cfg.k != set.k || cfg.frames != set.frames || model.labels != set.labels {
        return Err(format!(
            "model (k {}, T {}, labels {:?}) and data set (k {}, T {}, labels {:?}) differ",
            cfg.k, cfg.frames, model.labels, set.k, set.frames, set.labels
        ));
    }
    if rec.config.k != k || rec.config.frames != t || rec.config.labels != set.labels {
        return Err(format!(
            "recognizer (k {}, T {}, labels {:?}) and data set differ",
            rec.config.k, rec.config.frames, rec.config.labels
        ));
    }
    if set.gram.len() != set.c_star.len() {
        return Err("the data set has no `basis_gram` (rebuild it with this version of `spectralflow dataset build`)".into());
    }
    if opts.window == 0
        || crate::denoiser::diffusion::rollout_frames(opts.window - 1, t)
            > crate::denoiser::diffusion::MAX_FRAMES
    {
        return Err(format!(
            "window {}: expected 1 to {}",
            opts.window,
            crate::denoiser::diffusion::rollout_windows(crate::denoiser::diffusion::MAX_FRAMES, t)
        ));
    }
    // Past the first window, the looping actions only (one-shot ones are held, not chained).
    let windows: Vec<WindowRef> = windows
        .iter()
        .copied()
        .filter(|w| {
            opts.window == 1
                || crate::data::actions::is_cyclic(&set.labels[set.clips[w.clip].action])
        })
        .collect();
    let windows = &windows[..];
    if windows.is_empty() || opts.samples == 0 || opts.windows_per_pair == 0 {
        return Err(format!(
            "nothing to evaluate: no windows{}, or --samples / --windows-per-pair 0",
            if opts.window > 1 {
                " of a looping action"
            } else {
                ""
            }
        ));
    }
    // The windows evaluated: per (identity, action), evenly spaced.
    let mut pairs = BTreeMap::<(usize, usize), Vec<WindowRef>>::new();
    for w in windows {
        let c = &set.clips[w.clip];
        pairs.entry((c.identity, c.action)).or_default().push(*w);
    }
    let chosen: Vec<WindowRef> = pairs
        .values()
        .flat_map(|ws| {
            let m = opts.windows_per_pair.min(ws.len());
            (0..m).map(move |j| ws[j * ws.len() / m])
        })
        .collect();
    // Generation, 32 conditions per batch, one seeded stream per batch.
    let jobs: Vec<WindowRef> = chosen
        .iter()
        .flat_map(|w| std::iter::repeat_n(*w, opts.samples))
        .collect();
    let per = t * k * 3;
    let m = k * 3;
    let span = crate::denoiser::diffusion::rollout_frames(opts.window - 1, t);
    let start = span - t;
    let mut generated = Vec::with_capacity(jobs.len());
    let mut isometry_skipped = 0usize;
    let mut reports = Vec::new();
    let nchunks = jobs.len().div_ceil(32);
    for (ci, chunk) in jobs.chunks(32).enumerate() {
        progress(
            &format!("sampling {} motions", jobs.len()),
            ci as f64 / nchunks as f64,
        );
        // (Actions and features; each window's condition comes from the rollout.)
        let mut b = make_batch(set, chunk, &model.norm, cfg, None);
        if cfg.shape_feature {
            for f in b.feature.chunks_mut(k * cfg.feature_dim) {
                crate::denoiser::diffusion::condition_on_shape(f, true, opts.shape_feature);
            }
        }
        // Window 1 from the real first frames; later ones chained on (`rollout`).
        let n = chunk.len();
        let firsts: Vec<f64> = chunk.iter().flat_map(|w| set.first_frame(w)).collect();
        let mut offsets = Vec::new();
        let mut paces = vec![0.0; n];
        // Which samples had an entry of a window's condition held in range (sticky).
        let mut held = vec![false; n];
        let seed = opts
            .seed
            .wrapping_add(ci as u64)
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ opts.seed;
        let history: Vec<f64> = chunk
            .iter()
            .flat_map(|w| set.history(w, &cfg.history))
            .collect();
        let mut x = crate::denoiser::diffusion::rollout(
            &firsts,
            &history,
            &cfg.history,
            n,
            span,
            t,
            opts.seam_ease,
            seed,
            |wi, from: &[f64], hist: &[f64], sd| -> Result<Vec<f64>, String> {
                let mut c0n = model.norm.condition(from, hist, n);
                if let Some(z) = opts.condition_clamp {
                    let moved = crate::denoiser::diffusion::clamp_conditions(&mut c0n, n, z);
                    held.iter_mut().zip(&moved).for_each(|(h, &m)| *h |= m > 0);
                }
                let cond = Conditions {
                    c0: c0n,
                    action: b.action.clone(),
                    feature: b.feature.clone(),
                };
                let draw_at = |guidance: f64| {
                    let mut rng = Rng::new(sd);
                    let mut x = sample_f32(
                        &model.layout,
                        &model.params,
                        &model.schedule,
                        &cond,
                        opts.sampler,
                        guidance,
                        &mut rng,
                        &mut |_| {},
                    );
                    model.norm.denorm_delta(&mut x);
                    let offsets: Vec<f64> = chunk
                        .iter()
                        .enumerate()
                        .map(|(i, w)| {
                            vertex_error(
                                &x[i * per..i * per + m],
                                &set.gram[set.clips[w.clip].identity],
                                k,
                            )
                        })
                        .collect();
                    if opts.anchor {
                        crate::denoiser::diffusion::anchor_first_frame(&mut x, t, m);
                    }
                    Ok::<_, String>((x, offsets))
                };
                let gram = |i: usize| &set.gram[set.clips[chunk[i].clip].identity];
                let mut x = match &opts.pace {
                    Some(p) if wi > 0 => {
                        // Each gait sample keeps the pace of its window before (`draw_at_pace`).
                        let target: Vec<Option<f64>> = (0..n)
                            .map(|i| {
                                crate::data::actions::is_gait(
                                    &set.labels[set.clips[chunk[i].clip].action],
                                )
                                .then_some(paces[i])
                            })
                            .collect();
                        draw_at_pace(
                            n,
                            per,
                            opts.rollout_guidance,
                            &target,
                            p,
                            |i, w| pace(w, k, gram(i)),
                            |g| draw_at(g).map(|(x, _)| x),
                        )?
                        .0
                    }
                    _ => {
                        let (x, o) = draw_at(if wi == 0 {
                            opts.guidance
                        } else {
                            opts.rollout_guidance
                        })?;
                        if wi == 0 {
                            offsets = o;
                        }
                        x
                    }
                };
                for (i, p) in paces.iter_mut().enumerate() {
                    *p = pace(&x[i * per..(i + 1) * per], k, gram(i));
                }
                if x.iter().any(|v| !v.is_finite()) {
                    return Err(
                        "the sampler produced non-finite values (a broken model file?)".into(),
                    );
                }
                if let (Some(io), crate::pipeline::Chain::Restored) = (&opts.isometry, opts.chain) {
                    // Each window restored as drawn, relative to the real first frame (window 0
                    // as drawn), so that the next starts from its restored last frame.
                    let base: Vec<f64> = (0..n * m)
                        .map(|i| {
                            if wi == 0 {
                                0.0
                            } else {
                                from[i] - firsts[i] - x[(i / m) * per + i % m]
                            }
                        })
                        .collect();
                    x.iter_mut()
                        .enumerate()
                        .for_each(|(i, v)| *v += base[(i / per) * m + i % m]);
                    let mut skipped = 0;
                    let r =
                        restore_chunk(set, chunk, decoders, io, &held, &mut x, per, &mut skipped);
                    if wi == 0 {
                        isometry_skipped += skipped;
                    }
                    reports.extend(r);
                    x.iter_mut()
                        .enumerate()
                        .for_each(|(i, v)| *v -= base[(i / per) * m + i % m]);
                }
                Ok(x)
            },
        )?;
        if let (Some(io), crate::pipeline::Chain::Raw) = (&opts.isometry, opts.chain) {
            reports.extend(restore_chunk(
                set,
                chunk,
                decoders,
                io,
                &held,
                &mut x,
                span * m,
                &mut isometry_skipped,
            ));
        }
        for (i, w) in chunk.iter().enumerate() {
            // The judged window, relative to its own first frame.
            let full = &x[i * span * m..(i + 1) * span * m];
            let base = &full[start * m..(start + 1) * m];
            // (Window 1 as drawn: relative to the real first frame, anchored or not.)
            let delta: Vec<f64> = if start == 0 {
                full.to_vec()
            } else {
                full[start * m..]
                    .chunks(m)
                    .flat_map(|f| f.iter().zip(base).map(|(a, b)| a - b))
                    .collect()
            };
            let first = (start > 0).then(|| {
                set.first_frame(w)
                    .iter()
                    .zip(base)
                    .map(|(a, b)| a + b)
                    .collect()
            });
            generated.push(Generated {
                window: *w,
                action: set.clips[w.clip].action,
                delta,
                first_offset: offsets[i],
                first,
            });
        }
    }
    progress("recognizer, metrics", 1.0);
    let na = set.labels.len();
    let gen_x: Vec<f64> = generated
        .iter()
        .flat_map(|g| g.delta.iter().copied())
        .collect();
    let (gen_feat, gen_pred) = rec.classify(&gen_x);
    // The real windows' ΔĈ, once: `[windows, T·k·3]`.
    let real_x: Vec<f64> = windows.iter().flat_map(|w| set.window(w)).collect();
    let real: Vec<&[f64]> = real_x.chunks(per).collect();
    let (real_feat, real_pred) = rec.classify(&real_x);
    let real_action: Vec<usize> = windows.iter().map(|w| set.clips[w.clip].action).collect();
    // The nearest-real-clip labels.
    let nearest = nearest_clip::NearestClip::new(windows.iter().zip(&real).map(|(w, x)| {
        (
            set.clips[w.clip].identity,
            set.clips[w.clip].action,
            (w.clip, w.start),
            nearest_clip::descriptor(x, t, m),
        )
    }));
    let gen_nearest: Vec<Option<usize>> = generated
        .iter()
        .map(|g| {
            nearest.label(
                set.clips[g.window.clip].identity,
                &nearest_clip::descriptor(&g.delta, t, m),
                None,
            )
        })
        .collect();
    let real_nearest: Vec<Option<usize>> = windows
        .iter()
        .zip(&real)
        .map(|(w, x)| {
            nearest.label(
                set.clips[w.clip].identity,
                &nearest_clip::descriptor(x, t, m),
                Some((w.clip, w.start)),
            )
        })
        .collect();
    // The transfer ceiling per evaluated (identity, action): other sources' real windows.
    let source = |id: usize| -> &str {
        set.sources
            .get(id)
            .map(String::as_str)
            .filter(|s| !s.is_empty())
            .unwrap_or(&set.identities[id])
    };
    let all: Vec<(usize, usize, Vec<f64>)> = set
        .train
        .iter()
        .chain(&set.heldout)
        .map(|w| {
            (
                set.clips[w.clip].identity,
                set.clips[w.clip].action,
                nearest_clip::descriptor(&set.window(w), t, m),
            )
        })
        .collect();
    let transfer: BTreeMap<(usize, usize), Option<f64>> = pairs
        .keys()
        .map(|&(id, a)| {
            (
                (id, a),
                nearest.transfer(
                    id,
                    a,
                    all.iter()
                        .filter(|o| source(o.0) != source(id))
                        .map(|o| (o.1, &o.2[..])),
                ),
            )
        })
        .collect();
    let mut confusion = vec![vec![0usize; na]; na];
    let mut gt_confusion = vec![vec![0usize; na]; na];
    for (g, &p) in generated.iter().zip(&gen_pred) {
        confusion[g.action][p] += 1;
    }
    for (&a, &p) in real_action.iter().zip(&real_pred) {
        gt_confusion[a][p] += 1;
    }
    // Per-sample and per-window numbers, then grouped.
    let vel = |x: &[f64]| smoothness(x, &[1.0], t, k * 3, 1.0, 0.0, None);
    let acc = |x: &[f64]| smoothness(x, &[1.0], t, k * 3, 0.0, 1.0, None);
    let deformation: Vec<Option<(f64, f64)>> = generated
        .iter()
        .map(|g| {
            let id = set.clips[g.window.clip].identity;
            decoders.get(&id).map(|d| {
                d.deformation(
                    g.first.as_deref().unwrap_or(&set.first_frame(&g.window)),
                    &g.delta,
                )
            })
        })
        .collect();
    let gt_deformation: Vec<Option<(f64, f64)>> = windows
        .iter()
        .enumerate()
        .map(|(i, w)| {
            let id = set.clips[w.clip].identity;
            decoders
                .get(&id)
                .map(|d| d.deformation(&set.first_frame(w), real[i]))
        })
        .collect();
    let chosen_set: std::collections::BTreeSet<(usize, usize)> =
        chosen.iter().map(|w| (w.clip, w.start)).collect();
    let group = |action: Option<usize>| -> Measures {
        let gi: Vec<usize> = (0..generated.len())
            .filter(|&i| action.is_none_or(|a| generated[i].action == a))
            .collect();
        let ri: Vec<usize> = (0..windows.len())
            .filter(|&i| action.is_none_or(|a| real_action[i] == a))
            .collect();
        let gf: Vec<Vec<f64>> = gi.iter().map(|&i| gen_feat[i].clone()).collect();
        let rf: Vec<Vec<f64>> = ri.iter().map(|&i| real_feat[i].clone()).collect();
        let ga: Vec<usize> = gi.iter().map(|&i| generated[i].action).collect();
        let ra: Vec<usize> = ri.iter().map(|&i| real_action[i]).collect();
        let (half_a, half_b): (Vec<Vec<f64>>, Vec<Vec<f64>>) = {
            let (a, b): (Vec<_>, Vec<_>) = rf
                .iter()
                .cloned()
                .enumerate()
                .partition(|(i, _)| i % 2 == 0);
            (
                a.into_iter().map(|x| x.1).collect(),
                b.into_iter().map(|x| x.1).collect(),
            )
        };
        // Vertex errors per evaluated window: best and mean over its samples.
        let mut by_window = BTreeMap::<(usize, usize), Vec<f64>>::new();
        for &i in &gi {
            let g = &generated[i];
            let truth = set.window(&g.window);
            let e: Vec<f64> = g.delta.iter().zip(&truth).map(|(a, b)| a - b).collect();
            by_window
                .entry((g.window.clip, g.window.start))
                .or_default()
                .push(vertex_error(
                    &e,
                    &set.gram[set.clips[g.window.clip].identity],
                    k,
                ));
        }
        let best: Vec<f64> = by_window
            .values()
            .map(|v| v.iter().cloned().fold(f64::INFINITY, f64::min))
            .collect();
        let meanw: Vec<f64> = by_window
            .values()
            .map(|v| v.iter().sum::<f64>() / v.len() as f64)
            .collect();
        let stat: Vec<f64> = by_window
            .keys()
            .map(|&(clip, start)| {
                vertex_error(
                    &set.window(&WindowRef { clip, start }),
                    &set.gram[set.clips[clip].identity],
                    k,
                )
            })
            .collect();
        let gd: Vec<(f64, f64)> = gi.iter().filter_map(|&i| deformation[i]).collect();
        let rd: Vec<(f64, f64)> = ri.iter().filter_map(|&i| gt_deformation[i]).collect();
        let seed = opts.seed ^ 0xd1e5;
        // The samples' mixture: real windows the samples started from, and every real window
        // weighted by (samples of its action) / (real windows of its action) for FID.
        let ci: Vec<usize> = ri
            .iter()
            .copied()
            .filter(|&i| chosen_set.contains(&(windows[i].clip, windows[i].start)))
            .collect();
        let cd: Vec<(f64, f64)> = ci.iter().filter_map(|&i| gt_deformation[i]).collect();
        let mix_weights = |rows: &[usize]| -> Vec<f64> {
            let mut real_n = vec![0usize; na];
            rows.iter().for_each(|&i| real_n[real_action[i]] += 1);
            let mut gen_n = vec![0usize; na];
            ga.iter().for_each(|&a| gen_n[a] += 1);
            rows.iter()
                .map(|&i| gen_n[real_action[i]] as f64 / real_n[real_action[i]] as f64)
                .collect()
        };
        let (ri_a, ri_b): (Vec<usize>, Vec<usize>) = (
            ri.iter().copied().step_by(2).collect(),
            ri.iter().copied().skip(1).step_by(2).collect(),
        );
        let feats = |rows: &[usize]| -> Vec<Vec<f64>> {
            rows.iter().map(|&i| real_feat[i].clone()).collect()
        };
        let matched = Matched {
            windows: ci.len(),
            gt_recognition_accuracy: mean_of(
                &ci.iter()
                    .map(|&i| (real_pred[i] == real_action[i]) as u8 as f64)
                    .collect::<Vec<_>>(),
            ),
            gt_nearest_clip_accuracy: mean_of(
                &ci.iter()
                    .filter_map(|&i| real_nearest[i].map(|p| (p == real_action[i]) as u8 as f64))
                    .collect::<Vec<_>>(),
            ),
            // (Weighted like the samples: one value per sample, its pair's.)
            transfer_nearest_clip_accuracy: mean_of(
                &gi.iter()
                    .filter_map(|&i| {
                        transfer[&(
                            set.clips[generated[i].window.clip].identity,
                            generated[i].action,
                        )]
                    })
                    .collect::<Vec<_>>(),
            ),
            gt_arap: mean_of(&cd.iter().map(|x| x.0).collect::<Vec<_>>()),
            gt_rmse: mean_of(&cd.iter().map(|x| x.1).collect::<Vec<_>>()),
            fid: frechet_distance_weighted(&gf, &vec![1.0; gf.len()], &rf, &mix_weights(&ri)),
            gt_fid: frechet_distance_weighted(
                &feats(&ri_a),
                &mix_weights(&ri_a),
                &feats(&ri_b),
                &mix_weights(&ri_b),
            ),
        };
        Measures {
            windows: ri.len(),
            samples: gi.len(),
            recognition_accuracy: mean_of(
                &gi.iter()
                    .map(|&i| (gen_pred[i] == generated[i].action) as u8 as f64)
                    .collect::<Vec<_>>(),
            ),
            gt_recognition_accuracy: mean_of(
                &ri.iter()
                    .map(|&i| (real_pred[i] == real_action[i]) as u8 as f64)
                    .collect::<Vec<_>>(),
            ),
            nearest_clip_accuracy: mean_of(
                &gi.iter()
                    .filter_map(|&i| {
                        gen_nearest[i].map(|p| (p == generated[i].action) as u8 as f64)
                    })
                    .collect::<Vec<_>>(),
            ),
            gt_nearest_clip_accuracy: mean_of(
                &ri.iter()
                    .filter_map(|&i| real_nearest[i].map(|p| (p == real_action[i]) as u8 as f64))
                    .collect::<Vec<_>>(),
            ),
            fid: frechet_distance(&gf, &rf),
            gt_fid: frechet_distance(&half_a, &half_b),
            diversity: diversity(&gf, opts.diversity_pairs, seed),
            gt_diversity: diversity(&rf, opts.diversity_pairs, seed),
            multimodality: multimodality(&gf, &ga, opts.multimodality_pairs, seed),
            gt_multimodality: multimodality(&rf, &ra, opts.multimodality_pairs, seed),
            first_frame_offset: mean_of(
                &gi.iter()
                    .map(|&i| generated[i].first_offset)
                    .collect::<Vec<_>>(),
            ),
            vertex_error: VertexError {
                best: mean_of(&best),
                mean: mean_of(&meanw),
                no_motion: mean_of(&stat),
            },
            smoothness: Smoothness {
                velocity: mean_of(
                    &gi.iter()
                        .map(|&i| vel(&generated[i].delta))
                        .collect::<Vec<_>>(),
                ),
                acceleration: mean_of(
                    &gi.iter()
                        .map(|&i| acc(&generated[i].delta))
                        .collect::<Vec<_>>(),
                ),
            },
            gt_smoothness: Smoothness {
                velocity: mean_of(&ri.iter().map(|&i| vel(real[i])).collect::<Vec<_>>()),
                acceleration: mean_of(&ri.iter().map(|&i| acc(real[i])).collect::<Vec<_>>()),
            },
            arap: mean_of(&gd.iter().map(|x| x.0).collect::<Vec<_>>()),
            rmse: mean_of(&gd.iter().map(|x| x.1).collect::<Vec<_>>()),
            gt_arap: mean_of(&rd.iter().map(|x| x.0).collect::<Vec<_>>()),
            gt_rmse: mean_of(&rd.iter().map(|x| x.1).collect::<Vec<_>>()),
            matched,
        }
    };
    let per_window = chosen
        .iter()
        .map(|w| {
            let ri = windows
                .iter()
                .position(|r| r.clip == w.clip && r.start == w.start);
            let gi: Vec<usize> = (0..generated.len())
                .filter(|&i| {
                    generated[i].window.clip == w.clip && generated[i].window.start == w.start
                })
                .collect();
            let c = &set.clips[w.clip];
            WindowResult {
                identity: set.identities[c.identity].clone(),
                action: set.labels[c.action].clone(),
                clip: w.clip,
                clip_frames: c.frames.len(),
                start: w.start,
                real_label: ri
                    .map(|i| set.labels[real_pred[i]].clone())
                    .unwrap_or_default(),
                real_rmse: ri.and_then(|i| gt_deformation[i]).map(|d| d.1),
                sample_labels: gi
                    .iter()
                    .map(|&i| set.labels[gen_pred[i]].clone())
                    .collect(),
                sample_rmse: gi.iter().map(|&i| deformation[i].map(|d| d.1)).collect(),
            }
        })
        .collect();
    let actions: Vec<usize> = (0..na).filter(|a| real_action.contains(a)).collect();
    let per_action = actions
        .iter()
        .map(|&a| (set.labels[a].clone(), group(Some(a))))
        .collect();
    let ids: std::collections::BTreeSet<usize> =
        windows.iter().map(|w| set.clips[w.clip].identity).collect();
    Ok(Evaluation {
        overall: group(None),
        per_action,
        confusion,
        gt_confusion,
        labels: set.labels.clone(),
        identities: ids.iter().map(|&i| set.identities[i].clone()).collect(),
        mesh_identities: decoders
            .keys()
            .map(|&i| set.identities[i].clone())
            .collect(),
        options: opts.clone(),
        isometry_skipped,
        isometry: (!reports.is_empty())
            .then(|| crate::reconstruct::isometry::IsometrySummary::of(&reports)),
        per_window,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Restores the isometry of a chunk of generated motions `x` (`[chunk, per]`, de-normalized and
/// anchored) in parallel; counts in `skipped` those whose identity lacks what `io.kind` needs.
/// `held[i]`: motion `i`'s condition was held in range, and it is restored with
/// [`crate::reconstruct::isometry::IsometryOptions::held`].
fn restore_chunk(
    set: &TrainingSet,
    chunk: &[WindowRef],
    decoders: &BTreeMap<usize, &MeshDecoder>,
    io: &crate::reconstruct::isometry::IsometryOptions,
    held: &[bool],
    x: &mut [f64],
    per: usize,
    skipped: &mut usize,
) -> Vec<crate::reconstruct::isometry::IsometryReport> {
    use crate::reconstruct::isometry::{restore_edge_lengths, ArapRestoration, IsometryKind};
    use rayon::prelude::*;
    let k = set.k;
    let applied: Vec<Option<crate::reconstruct::isometry::IsometryReport>> = x[..chunk.len() * per]
        .par_chunks_exact_mut(per)
        .zip(chunk.par_iter().zip(held.par_iter()))
        .map(|(d, (w, &h))| {
            let io = &if h { io.held() } else { *io };
            let id = set.clips[w.clip].identity;
            let gram = faer::MatRef::from_row_major_slice(&set.gram[id], k, k);
            let c0 = set.first_frame(w);
            match io.kind {
                IsometryKind::Arap => {
                    let dec = decoders.get(&id)?;
                    Some(
                        ArapRestoration::new(dec.basis.as_ref(), &dec.faces, gram, &c0)
                            .restore(&c0, d, io),
                    )
                }
                IsometryKind::EdgeLengths => {
                    if set.edges.len() != set.c_star.len() {
                        return None;
                    }
                    let rows = faer::MatRef::from_row_major_slice(
                        &set.edges[id],
                        set.edges[id].len() / k,
                        k,
                    );
                    Some(restore_edge_lengths(rows, gram, &c0, d, io))
                }
            }
        })
        .collect();
    *skipped += applied.iter().filter(|a| a.is_none()).count();
    applied.into_iter().flatten().collect()
}
