//! The measures that need no ground truth, on any mesh (`spectralflow eval-mesh`): for each
//! action, the samples' recognition by the action recognizer, their ARAP energy and RMSE
//! (against the judged window's first frame, and the window's frames against the rest pose),
//! their diversity; and how far the mesh's rest coefficients and shape feature lie from the
//! training shapes'.

use std::collections::BTreeMap;

use super::recognizer::Recognizer;
use super::MeshDecoder;
use crate::data::dataset::Prepared;
use crate::denoiser::diffusion::FeatureUse;
use crate::mesh::Mesh;
use crate::pipeline::{Animator, MotionRequest, Observer, PipelineError, SamplerDevice};

/// One action's measures.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ActionMeasures {
    pub samples: usize,
    pub recognition_accuracy: f64,
    /// Samples per predicted label.
    pub predicted: BTreeMap<String, usize>,
    /// Mean ARAP energy of the judged window's frames against its first frame.
    pub arap: f64,
    /// The same against the rest pose (the distortion a rollout has gathered).
    pub arap_from_rest: f64,
    /// Mean rigid-aligned RMSE of the judged window's frames from its first frame.
    pub rmse: f64,
    pub diversity: Option<f64>,
}

/// The largest and the RMS `|z|` of normalized values.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct ZSpread {
    pub max: f64,
    pub rms: f64,
}

/// [`evaluate_mesh`]'s result (the fields `eval-mesh --json` prints).
#[derive(Clone, Debug, serde::Serialize)]
pub struct MeshEvaluation {
    pub recognition_accuracy: f64,
    pub arap: f64,
    pub arap_from_rest: f64,
    pub rmse: f64,
    pub diversity: Option<f64>,
    pub per_action: BTreeMap<String, ActionMeasures>,
    /// `|z|` of the rest coefficients `Ĉ_0` and of the shape feature against the training
    /// shapes' normalization.
    pub rest_coefficients_z: ZSpread,
    pub shape_feature_z: ZSpread,
    pub shape_feature: Option<FeatureUse>,
}

/// Draws `request.samples` motions of each of `actions` (indices) on a prepared mesh, as long
/// as `window` windows (1: the model's own; more: a rollout, judged on its last window), and
/// measures them. Action `i` is drawn with seed `request.seed + i`.
pub fn evaluate_mesh(
    animator: &Animator,
    prep: &Prepared,
    mesh: &Mesh,
    rec: &Recognizer,
    actions: &[usize],
    window: usize,
    request: &MotionRequest,
    device: SamplerDevice<'_>,
    observer: &dyn Observer,
) -> Result<MeshEvaluation, PipelineError> {
    let model = &animator.model;
    let cfg = model.config();
    let max_windows = crate::denoiser::diffusion::rollout_windows(
        crate::denoiser::diffusion::MAX_FRAMES,
        cfg.frames,
    );
    if window == 0 || window > max_windows {
        return Err(PipelineError::Option {
            option: "window",
            value: window.to_string(),
            expected: format!("expected 1 to {max_windows} windows"),
        });
    }
    let decoder = MeshDecoder {
        faces: mesh.faces.clone(),
        basis: prep.alignment.aligned.clone(),
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let mut per_action = BTreeMap::new();
    let (mut right, mut total, mut araps, mut araps_rest, mut rmses) =
        (0usize, 0usize, Vec::new(), Vec::new(), Vec::new());
    let mut all_feats = Vec::new();
    let mut feature_used = None;
    let m = cfg.k * 3;
    let per = cfg.frames * m;
    let span = crate::denoiser::diffusion::rollout_frames(window - 1, cfg.frames);
    let start = span - cfg.frames;
    let n = request.samples;
    for (ai, &a) in actions.iter().enumerate() {
        let r = MotionRequest {
            action: model.labels[a].clone(),
            frames: Some(span),
            seed: request.seed.wrapping_add(ai as u64),
            ..request.clone()
        };
        let motion = animator.sample(prep, mesh, &r, device, observer)?;
        feature_used = Some(motion.feature_use);
        let (c0, whole) = (&motion.c0, &motion.delta);
        // Each sample's judged window, relative to the rest pose.
        let judged: Vec<&[f64]> = (0..n)
            .map(|s| &whole[(s * span + start) * m..(s * span + span) * m])
            .collect();
        // The judged window relative to its own first frame, and each sample's first frame
        // (window 1: as drawn, from the rest pose).
        let (delta, firsts) = if start == 0 {
            (whole.clone(), vec![c0.clone(); n])
        } else {
            let delta = judged
                .iter()
                .flat_map(|w| {
                    w.chunks(m)
                        .flat_map(|f| f.iter().zip(&w[..m]).map(|(d, d0)| d - d0))
                })
                .collect();
            (
                delta,
                judged
                    .iter()
                    .map(|w| c0.iter().zip(&w[..m]).map(|(c, d)| c + d).collect())
                    .collect::<Vec<Vec<f64>>>(),
            )
        };
        let (feats, preds) = rec.classify(&delta);
        let mut predicted = BTreeMap::<String, usize>::new();
        for &p in &preds {
            *predicted.entry(model.labels[p].clone()).or_default() += 1;
        }
        let ok = preds.iter().filter(|&&p| p == a).count();
        let (ar, rm): (Vec<f64>, Vec<f64>) = delta
            .chunks(per)
            .zip(&firsts)
            .map(|(d, c)| decoder.deformation(c, d))
            .unzip();
        let from_rest: Vec<f64> = judged
            .iter()
            .map(|w| decoder.deformation(c0, &[&vec![0.0; m][..], w].concat()).0)
            .collect();
        per_action.insert(
            model.labels[a].clone(),
            ActionMeasures {
                samples: preds.len(),
                recognition_accuracy: ok as f64 / preds.len().max(1) as f64,
                predicted,
                arap: mean(&ar),
                arap_from_rest: mean(&from_rest),
                rmse: mean(&rm),
                diversity: super::metrics::diversity(&feats, 200, request.seed),
            },
        );
        right += ok;
        total += preds.len();
        araps.extend(ar);
        araps_rest.extend(from_rest);
        rmses.extend(rm);
        all_feats.extend(feats);
    }
    // How far the mesh's rest coefficients lie from the training shapes': |z| per entry of the
    // normalized `Ĉ_0`; likewise the shape feature the cross-attention reads.
    let spread = |z: &[f64]| ZSpread {
        max: z.iter().fold(0.0f64, |m, v| m.max(v.abs())),
        rms: (z.iter().map(|v| v * v).sum::<f64>() / z.len().max(1) as f64).sqrt(),
    };
    let mut z = prep.rest_coefficients();
    model.norm.norm_c0(&mut z);
    let f = &prep.alignment.shape_feature;
    let mut fz: Vec<f64> = if cfg.shape_feature {
        (0..f.nrows())
            .flat_map(|r| (0..f.ncols()).map(move |c| (r, c)))
            .map(|(r, c)| f[(r, c)])
            .collect()
    } else {
        Vec::new()
    };
    model.norm.norm_feature(&mut fz);
    Ok(MeshEvaluation {
        recognition_accuracy: right as f64 / total.max(1) as f64,
        arap: mean(&araps),
        arap_from_rest: mean(&araps_rest),
        rmse: mean(&rmses),
        diversity: super::metrics::diversity(&all_feats, 200, request.seed),
        per_action,
        rest_coefficients_z: spread(&z),
        shape_feature_z: spread(&fz),
        shape_feature: feature_used,
    })
}
