//! Training the denoiser: the training set (read from a data set file written by
//! `spectralflow dataset build`), the sampling of batches with augmentation, AdamW with
//! warm-up and cosine decay, an EMA of the weights, held-out evaluation and checkpoints that a
//! killed run resumes from exactly.
//!
//! **What a sample is.** A window of T frames of one clip: the target is the offset from its
//! first frame `ΔĈ_t = Ĉ_t − Ĉ_0` (the data set stores offsets from the rest pose, `C_t − C*`;
//! `Ĉ_0 = C* + (C_0 − C*)`), the conditions are `Ĉ_0`, the clip's action and the identity's
//! shape feature. All are normalized per entry by statistics over the training windows.
//!
//! **Augmentation** (`augment`): a random start anywhere in the clip (not only the data set's
//! window grid) and a random speed in [0.8, 1.25] (log-uniform) by linear resampling in time;
//! clips of a cyclic action whose last frame returns to the first (within twice the median
//! frame step) wrap around. Clips shorter than a window (stored looped or resampled) are used
//! as stored.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::util::tensors::{Dtype, TensorError, TensorFile, TensorWriter};

use super::diffusion::{
    edge_length_loss, loss, loss_x0_weighted, LossParts, LossWeights, Schedule,
};
use super::fast::{Engine, SHARD};
use super::model::{Config, Inputs, Layout, Prediction};
use super::rng::Rng;
use super::weights::{Model, Normalization};
use crate::data::dataset::CYCLIC;

/// Errors of the trainer; each names its file.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {what}", path.display())]
    Format { path: PathBuf, what: String },
    #[error("{0}")]
    Invalid(String),
}

/// One clip's frames (offsets from the rest pose, `k·3` per frame).
#[derive(Clone, Debug)]
pub struct Clip {
    pub identity: usize,
    pub action: usize,
    pub frames: Vec<Vec<f64>>,
    /// Windows may wrap around the end (a loop).
    pub cyclic: bool,
    /// Frames may be cut anywhere (false: the clip was stored as one looped/resampled window).
    pub free: bool,
}

/// A window of the data set: `frames` consecutive frames of clip `clip` from `start`.
#[derive(Clone, Copy, Debug)]
pub struct WindowRef {
    pub clip: usize,
    pub start: usize,
}

/// Training and held-out windows with their conditions.
#[derive(Clone, Debug)]
pub struct TrainingSet {
    pub k: usize,
    pub frames: usize,
    pub labels: Vec<String>,
    pub template_fingerprint: String,
    /// How the data set's identities were aligned (`alignment` metadata; see
    /// [`legacy_recipe`] for older sets), so that a model trained on it records it and what
    /// re-aligns its identities (`eval`) aligns them the same way.
    pub alignment: crate::align::AlignRecipe,
    pub identities: Vec<String>,
    /// Per identity: the source file or folder it was built from (empty when unknown).
    pub sources: Vec<String>,
    /// Per identity: held out for validation.
    pub validation: Vec<bool>,
    /// Per identity: rest-pose coefficients `[k·3]`.
    pub c_star: Vec<Vec<f64>>,
    /// Per identity: shape feature `[k·C]`.
    pub feature: Vec<Vec<f64>>,
    pub feature_dim: usize,
    /// Per identity: `φ̃ᵀMφ̃ / area` `[k·k]` (vertex errors), when the file has it.
    pub gram: Vec<Vec<f64>>,
    /// Per identity: the edge rows `φ̃_i − φ̃_j` `[E·k]` of `edge_basis`, when the file has them.
    pub edges: Vec<Arc<Vec<f64>>>,
    pub clips: Vec<Clip>,
    pub train: Vec<WindowRef>,
    pub heldout: Vec<WindowRef>,
}

/// The format tag of a training checkpoint.
const CHECKPOINT_FORMAT: &str = "spectralflow-checkpoint-1";

const NOT_A_DATA_SET: &str = " (is this a data set from `spectralflow dataset build`?)";

/// Tensor `name` of a data set: `rank` dimensions, F32 or I64, as `(entries, shape)`.
fn tensor_f64(
    file: &TensorFile,
    name: &str,
    rank: usize,
) -> Result<(Vec<f64>, Vec<usize>), TrainError> {
    let t = file.tensor_of_rank(name, rank, &[Dtype::F32, Dtype::I64], NOT_A_DATA_SET)?;
    Ok((t.data, t.shape))
}

impl From<TensorError> for TrainError {
    fn from(e: TensorError) -> Self {
        match e {
            TensorError::Io { path, source } => TrainError::Io { path, source },
            TensorError::Format { path, what, .. } => TrainError::Format { path, what },
        }
    }
}

/// The alignment recipe of a data set without an `alignment` entry: sets built on
/// 2026-12-20/21 carried its two parts as entries of their own (`zoomout_extrinsic`,
/// `basis_transform`), each absent in sets older still (weight 0, the functional map).
fn legacy_recipe(
    meta: &std::collections::HashMap<String, String>,
) -> Result<crate::align::AlignRecipe, String> {
    let zoomout_extrinsic = match meta.get("zoomout_extrinsic") {
        None => 0.0,
        Some(v) => (v.parse::<f64>().ok())
            .filter(|w| w.is_finite() && *w >= 0.0)
            .ok_or_else(|| format!("bad `zoomout_extrinsic` {v:?}: expected a weight ≥ 0"))?,
    };
    let basis_transform = match meta.get("basis_transform") {
        None => crate::align::BasisTransform::FunctionalMap,
        Some(v) => crate::align::BasisTransform::parse(v).ok_or_else(|| {
            format!("bad `basis_transform` {v:?}: expected `fmap` or `orthogonal`")
        })?,
    };
    Ok(crate::align::AlignRecipe {
        zoomout_extrinsic,
        basis_transform,
    })
}

impl TrainingSet {
    /// Reads a data set file (`spectralflow-dataset-1`).
    pub fn open(path: &Path) -> Result<Self, TrainError> {
        let file = TensorFile::open(path)?;
        let fail = |what: String| TrainError::from(file.error(what));
        file.check_format("spectralflow-dataset-1")?;
        let meta = file.metadata();
        let (delta, ds) = tensor_f64(&file, "delta", 4)?;
        let (w, t, k) = (ds[0], ds[1], ds[2]);
        if ds[3] != 3 {
            return Err(fail(format!("`delta` is {ds:?}, expected [W, T, k, 3]")));
        }
        let ints = |name: &str| -> Result<Vec<usize>, TrainError> {
            let (v, s) = tensor_f64(&file, name, 1)?;
            if s[0] != w {
                return Err(fail(format!(
                    "`{name}` has {} entries, `delta` {w} windows",
                    s[0]
                )));
            }
            if let Some(i) = v
                .iter()
                .position(|&x| !(x >= 0.0 && x.fract() == 0.0 && x < 1e15))
            {
                return Err(fail(format!(
                    "`{name}` entry {i} is {}, expected a non-negative index",
                    v[i]
                )));
            }
            Ok(v.into_iter().map(|x| x as usize).collect())
        };
        let (wid, wact, wclip, wstart, wsplit) = (
            ints("window_identity")?,
            ints("window_action")?,
            ints("window_clip")?,
            ints("window_start")?,
            ints("window_split")?,
        );
        let (cstar, cs) = tensor_f64(&file, "c_star", 3)?;
        let ni = cs[0];
        if cs[1] != k || cs[2] != 3 {
            return Err(fail(format!("`c_star` is {cs:?}, expected [I, {k}, 3]")));
        }
        let (feat, fs) = tensor_f64(&file, "shape_feature", 3)?;
        if fs[0] != ni || fs[1] != k {
            return Err(fail(format!(
                "`shape_feature` is {fs:?}, expected [{ni}, {k}, C]"
            )));
        }
        let fd = fs[2];
        if fd == 0 || k == 0 || t < 2 {
            return Err(fail(format!(
                "`shape_feature` {fs:?} / `delta` {ds:?}: need k ≥ 1, C ≥ 1 and T ≥ 2"
            )));
        }
        let gram = match file.shape("basis_gram") {
            Some(_) => {
                let (g, _) = tensor_f64(&file, "basis_gram", 3)?;
                g.chunks(k * k).map(<[f64]>::to_vec).collect()
            }
            None => Vec::new(),
        };
        let edges = match file.shape("edge_basis") {
            Some(_) => {
                let (e, es) = tensor_f64(&file, "edge_basis", 3)?;
                if es[0] != ni || es[2] != k {
                    return Err(fail(format!(
                        "`edge_basis` is {es:?}, expected [{ni}, E, {k}]"
                    )));
                }
                if es[1] == 0 {
                    Vec::new()
                } else {
                    e.chunks(es[1] * k).map(|c| Arc::new(c.to_vec())).collect()
                }
            }
            None => Vec::new(),
        };
        let labels: Vec<String> = serde_json::from_str(
            meta.get("vocabulary")
                .ok_or_else(|| fail("metadata has no `vocabulary`".into()))?,
        )
        .map_err(|e| fail(format!("bad `vocabulary`: {e}")))?;
        let ids: Vec<serde_json::Value> = serde_json::from_str(
            meta.get("identities")
                .ok_or_else(|| fail("metadata has no `identities`".into()))?,
        )
        .map_err(|e| fail(format!("bad `identities`: {e}")))?;
        let clips_meta: Vec<serde_json::Value> = serde_json::from_str(
            meta.get("clips")
                .ok_or_else(|| fail("metadata has no `clips`".into()))?,
        )
        .map_err(|e| fail(format!("bad `clips`: {e}")))?;
        if ids.len() != ni {
            return Err(fail(format!(
                "{} identities in the metadata, {ni} in `c_star`",
                ids.len()
            )));
        }
        for (i, (&a, &id)) in wact.iter().zip(&wid).enumerate() {
            if a >= labels.len() || id >= ni || wclip[i] >= clips_meta.len() {
                return Err(fail(format!(
                    "window {i}: action {a} / identity {id} / clip {} out of range",
                    wclip[i]
                )));
            }
        }
        // Clips from their windows.
        let kk = k * 3;
        let mut clips: Vec<Option<Clip>> = vec![None; clips_meta.len()];
        let mut windows = Vec::with_capacity(w);
        for i in 0..w {
            let c = wclip[i];
            let policy = clips_meta[c]["policy"].as_str().unwrap_or("windows");
            let free = policy == "windows";
            let nf = if free {
                clips_meta[c]["frames"].as_u64().unwrap_or(0) as usize
            } else {
                t
            };
            // (A clip longer than all windows together cannot be covered: refused before its
            // frames are allocated.)
            if wstart[i] + t > nf || nf > w * t {
                return Err(fail(format!("window {i} (start {}) runs past its clip's {nf} frames, or the clip is longer than the {w} windows of {t} frames cover", wstart[i])));
            }
            let clip = clips[c].get_or_insert_with(|| Clip {
                identity: wid[i],
                action: wact[i],
                frames: vec![Vec::new(); nf],
                cyclic: false,
                free,
            });
            for f in 0..t {
                clip.frames[wstart[i] + f] = delta[(i * t + f) * kk..(i * t + f + 1) * kk].to_vec();
            }
            windows.push((
                WindowRef {
                    clip: c,
                    start: wstart[i],
                },
                wsplit[i] == 1,
            ));
        }
        let mut out_clips = Vec::new();
        let mut remap = vec![usize::MAX; clips.len()];
        for (c, clip) in clips.into_iter().enumerate() {
            if let Some(mut clip) = clip {
                if clip.frames.iter().any(Vec::is_empty) {
                    return Err(fail(format!("clip {c} is not covered by its windows")));
                }
                let label = labels[clip.action].as_str();
                clip.cyclic =
                    clip.free && CYCLIC.contains(&label) && returns_to_start(&clip.frames);
                remap[c] = out_clips.len();
                out_clips.push(clip);
            }
        }
        let (mut train, mut heldout) = (Vec::new(), Vec::new());
        for (mut wr, val) in windows {
            wr.clip = remap[wr.clip];
            if val {
                heldout.push(wr)
            } else {
                train.push(wr)
            }
        }
        let mut validation = vec![false; ni];
        for (i, v) in ids.iter().enumerate() {
            validation[i] = v["split"].as_str() == Some("validation");
        }
        Ok(Self {
            k,
            frames: t,
            labels,
            template_fingerprint: meta
                .get("template_fingerprint")
                .cloned()
                .unwrap_or_default(),
            alignment: match meta.get("alignment") {
                Some(s) => crate::align::AlignRecipe::from_json(s).map_err(fail)?,
                None => legacy_recipe(meta).map_err(fail)?,
            },
            identities: ids
                .iter()
                .map(|v| v["name"].as_str().unwrap_or("?").to_string())
                .collect(),
            sources: ids
                .iter()
                .map(|v| v["source"].as_str().unwrap_or("").to_string())
                .collect(),
            validation,
            c_star: cstar.chunks(kk).map(<[f64]>::to_vec).collect(),
            feature: feat.chunks(k * fd).map(<[f64]>::to_vec).collect(),
            feature_dim: fd,
            gram,
            edges,
            clips: out_clips,
            train,
            heldout,
        })
    }

    /// Normalization statistics over the training windows (and training identities' features).
    /// With `offsets_about_zero` the offsets are only scaled (mean 0, their RMS as the
    /// "standard deviation"), so the first frame's zero offset stays zero (x₀ models).
    pub fn normalization_for(&self, offsets_about_zero: bool) -> Normalization {
        let mut n = self.normalization();
        if offsets_about_zero {
            let kk = self.k * 3;
            let mut sq = vec![0.0; kk];
            let mut count = 0usize;
            for w in &self.train {
                for f in self.window(w).chunks(kk) {
                    for (s, v) in sq.iter_mut().zip(f) {
                        *s += v * v;
                    }
                    count += 1;
                }
            }
            let rms: Vec<f64> = sq
                .iter()
                .map(|s| (s / count.max(1) as f64).sqrt())
                .collect();
            let floor = (rms.iter().cloned().fold(0.0, f64::max) * 1e-6).max(1e-12);
            n.delta_mean = vec![0.0; kk];
            n.delta_std = rms.into_iter().map(|s| s.max(floor)).collect();
        }
        n
    }

    /// Normalization statistics over the training windows (and training identities' features).
    pub fn normalization(&self) -> Normalization {
        let kk = self.k * 3;
        let mut d = Stats::new(kk);
        let mut c = Stats::new(kk);
        for w in &self.train {
            let x = self.window(w);
            for f in x.chunks(kk) {
                d.add(f);
            }
            c.add(&self.first_frame(w));
        }
        let mut fs = Stats::new(self.feature_dim);
        for (i, f) in self.feature.iter().enumerate() {
            if !self.validation[i] && self.train.iter().any(|w| self.clips[w.clip].identity == i) {
                for tok in f.chunks(self.feature_dim.max(1)) {
                    fs.add(tok);
                }
            }
        }
        let (delta_mean, delta_std) = d.finish();
        let (c0_mean, c0_std) = c.finish();
        let (feature_mean, feature_std) = fs.finish();
        Normalization {
            delta_mean,
            delta_std,
            c0_mean,
            c0_std,
            feature_mean,
            feature_std,
        }
    }

    /// A stored window's target `ΔĈ_t = Ĉ_t − Ĉ_0`, `[T·k·3]`, un-normalized.
    pub fn window(&self, w: &WindowRef) -> Vec<f64> {
        let fr = &self.clips[w.clip].frames;
        let first = &fr[w.start];
        (0..self.frames)
            .flat_map(|f| fr[w.start + f].iter().zip(first).map(|(a, b)| a - b))
            .collect()
    }

    /// A stored window's first-frame coefficients `Ĉ_0 = C* + (C_0 − C*)`, `[k·3]`.
    pub fn first_frame(&self, w: &WindowRef) -> Vec<f64> {
        let clip = &self.clips[w.clip];
        clip.frames[w.start]
            .iter()
            .zip(&self.c_star[clip.identity])
            .map(|(a, b)| a + b)
            .collect()
    }

    /// A stored window's motion history `[H·k·3]`, un-normalized: for each lag `L`, the offset
    /// `Ĉ_{s−L} − Ĉ_s` of the frame `L` before its first one `s` (a looping clip wraps round; a
    /// clip's first frame stands for the frames before it, so a window at a clip's start has a
    /// still history; clips shorter than a window, stored resampled or looped, have none: zero).
    pub fn history(&self, w: &WindowRef, lags: &[usize]) -> Vec<f64> {
        let clip = &self.clips[w.clip];
        let fr = &clip.frames;
        let first = &fr[w.start];
        let nf = fr.len();
        lags.iter()
            .flat_map(|&l| {
                let at = if !clip.free {
                    w.start
                } else if clip.cyclic {
                    (w.start + nf * (l / nf + 1) - l) % nf
                } else {
                    w.start.saturating_sub(l)
                };
                fr[at]
                    .iter()
                    .zip(first)
                    .map(|(a, b)| a - b)
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// An augmented window of the clip of `w`: `(ΔĈ [T·k·3], Ĉ_0 [k·3])`.
    pub fn augmented(&self, w: &WindowRef, rng: &mut Rng) -> (Vec<f64>, Vec<f64>) {
        let (delta, c0, _) = self.augmented_with_history(w, rng, &[]);
        (delta, c0)
    }

    /// [`TrainingSet::augmented`] with the window's motion history at `lags` (frames of the
    /// window's own, resampled, time: [`TrainingSet::history`]).
    pub fn augmented_with_history(
        &self,
        w: &WindowRef,
        rng: &mut Rng,
        lags: &[usize],
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        self.augmented_from(w, rng, lags, Start::Drawn)
    }

    /// Whether clip `clip` opens from the rest pose: its frame 0 lies within a tenth of its
    /// farthest frame's distance from `C*` (in the training data set of the shared data 47 of
    /// the 60 eating, attacking, hit and death clips, medians 0.1–0.5% of it; none of the 12
    /// walks, 61–100%, nor of the 22 jumps, 34–58%).
    pub fn opens_at_rest(&self, clip: usize) -> bool {
        let fr = &self.clips[clip].frames;
        let far = fr.iter().map(|f| from_rest(f)).fold(0.0, f64::max);
        // (Squared distances: a tenth of the distance.)
        fr.first().is_some_and(|f| from_rest(f) <= 0.01 * far)
    }

    /// [`Start::RestOpening`] resolved for the clip of `w` to [`Start::ClipStart`] or
    /// [`Start::Drawn`]; the other choices as they are.
    fn resolve(&self, w: &WindowRef, from: Start) -> Start {
        match from {
            Start::RestOpening if self.opens_at_rest(w.clip) => Start::ClipStart,
            Start::RestOpening => Start::Drawn,
            f => f,
        }
    }

    /// The stored window `from` chooses for `w`: itself, its clip's opening one, whichever
    /// of the two starts nearer the rest pose, or the opening where the clip opens at rest.
    pub fn stored_from(&self, w: &WindowRef, from: Start) -> WindowRef {
        let from = self.resolve(w, from);
        let clip = &self.clips[w.clip];
        let opening = WindowRef {
            clip: w.clip,
            start: 0,
        };
        match from {
            Start::Drawn => *w,
            Start::ClipStart => opening,
            Start::NearerRest if from_rest(&clip.frames[0]) < from_rest(&clip.frames[w.start]) => {
                opening
            }
            Start::NearerRest | Start::RestOpening => *w,
        }
    }

    /// [`TrainingSet::augmented_with_history`] with the window's start chosen by `from`: where
    /// the draw puts it, at the clip's frame 0 (at a random speed), or whichever of the two lies
    /// nearer the rest pose `C*`. A clip that cannot be resampled gives its stored window (at
    /// frame 0 when the choice falls there).
    pub fn augmented_from(
        &self,
        w: &WindowRef,
        rng: &mut Rng,
        lags: &[usize],
        from: Start,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let from = self.resolve(w, from);
        let clip = &self.clips[w.clip];
        let t = self.frames;
        let stored = |w: &WindowRef| (self.window(w), self.first_frame(w), self.history(w, lags));
        let stored_choice = self.stored_from(w, from);
        if !clip.free {
            return stored(&stored_choice);
        }
        let nf = clip.frames.len();
        let speed = (rng.uniform() * (1.25f64.ln() - 0.8f64.ln()) + 0.8f64.ln()).exp();
        let span = (t - 1) as f64 * speed;
        let (period, start) = if clip.cyclic {
            let period = nf as f64; // frame nf ≡ frame 0
            (
                Some(period),
                if from == Start::ClipStart {
                    0.0
                } else {
                    rng.uniform() * period
                },
            )
        } else if span <= (nf - 1) as f64 {
            (
                None,
                if from == Start::ClipStart {
                    0.0
                } else {
                    rng.uniform() * ((nf - 1) as f64 - span)
                },
            )
        } else {
            return stored(&stored_choice);
        };
        let at = |x: f64| -> Vec<f64> {
            let x = match period {
                Some(p) => x.rem_euclid(p),
                None => x.clamp(0.0, (nf - 1) as f64),
            };
            let a = x.floor() as usize % nf;
            let b = if period.is_some() {
                (a + 1) % nf
            } else {
                (a + 1).min(nf - 1)
            };
            let u = x - x.floor();
            clip.frames[a]
                .iter()
                .zip(&clip.frames[b])
                .map(|(p, q)| p + u * (q - p))
                .collect()
        };
        let start =
            if from == Start::NearerRest && from_rest(&clip.frames[0]) < from_rest(&at(start)) {
                0.0
            } else {
                start
            };
        let frames: Vec<Vec<f64>> = (0..t).map(|i| at(start + i as f64 * speed)).collect();
        let first = frames[0].clone();
        let delta = frames
            .iter()
            .flat_map(|f| f.iter().zip(&first).map(|(a, b)| a - b))
            .collect();
        let c0 = first
            .iter()
            .zip(&self.c_star[clip.identity])
            .map(|(a, b)| a + b)
            .collect();
        let history = lags
            .iter()
            .flat_map(|&l| {
                at(start - l as f64 * speed)
                    .into_iter()
                    .zip(&first)
                    .map(|(a, b)| a - b)
                    .collect::<Vec<_>>()
            })
            .collect();
        (delta, c0, history)
    }
}

/// The serde default of [`TrainOptions::rest_share`] (checkpoints from before it).
fn one() -> f64 {
    1.0
}

/// The squared distance of a stored frame (`C − C*`) from the rest pose.
fn from_rest(frame: &[f64]) -> f64 {
    frame.iter().map(|x| x * x).sum()
}

/// A clip returns to its start when its last-to-first step is at most twice its median step.
fn returns_to_start(frames: &[Vec<f64>]) -> bool {
    let dist = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let mut steps: Vec<f64> = frames.windows(2).map(|w| dist(&w[0], &w[1])).collect();
    if steps.len() < 4 {
        return false;
    }
    steps.sort_by(f64::total_cmp);
    let med = steps[steps.len() / 2];
    dist(&frames[frames.len() - 1], &frames[0]) <= 2.0 * med
}

struct Stats {
    sum: Vec<f64>,
    sq: Vec<f64>,
    n: usize,
}
impl Stats {
    fn new(m: usize) -> Self {
        Self {
            sum: vec![0.0; m],
            sq: vec![0.0; m],
            n: 0,
        }
    }
    fn add(&mut self, x: &[f64]) {
        for ((s, q), v) in self.sum.iter_mut().zip(&mut self.sq).zip(x) {
            *s += v;
            *q += v * v;
        }
        self.n += 1;
    }
    /// Mean and standard deviation (floored at 1e-6 of the largest, and at 1e-12).
    fn finish(&self) -> (Vec<f64>, Vec<f64>) {
        let n = self.n.max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std: Vec<f64> = self
            .sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| (q / n - m * m).max(0.0).sqrt())
            .collect();
        let floor = (std.iter().cloned().fold(0.0, f64::max) * 1e-6).max(1e-12);
        (mean, std.into_iter().map(|s| s.max(floor)).collect())
    }
}

/// Trainer settings.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct TrainOptions {
    pub steps: usize,
    pub batch: usize,
    /// Peak learning rate (paper: 2e-4).
    pub lr: f64,
    /// Decoupled weight decay on matrices (paper: 0.01).
    pub weight_decay: f64,
    /// Linear warm-up steps, then cosine decay to `lr · lr_min_ratio`.
    pub warmup: usize,
    pub lr_min_ratio: f64,
    /// Global gradient-norm clip (0: none).
    pub grad_clip: f64,
    /// EMA decay of the weights (with the usual `(1+s)/(10+s)` ramp).
    pub ema_decay: f64,
    /// Probability of replacing the action by "no action" (classifier-free guidance).
    pub p_uncond: f64,
    pub loss: LossWeights,
    pub augment: bool,
    pub seed: u64,
    /// How a batch's windows are drawn: uniformly over the training windows, or an action
    /// first (uniformly over the actions present), then one of its windows.
    #[serde(default)]
    pub balance: Balance,
    /// Probability of conditioning a sample on its identity's rest pose `C*` instead of its
    /// window's first frame (the target stays the window's offsets from its first frame), so
    /// that a motion can start from a bind pose, which starts no training window.
    #[serde(default)]
    pub p_rest: f64,
    /// Which window a `p_rest` sample teaches: the one drawn, wherever it starts in its clip
    /// (before session 18), its clip's opening one (the motion a clip begins from its stance
    /// with: an eating animal's first window lowers the head, its later ones chew), whichever
    /// of the two starts nearer the rest pose, or the opening only where the clip itself opens
    /// from the rest pose ([`RestFrom`]).
    #[serde(default)]
    pub rest_from: RestFrom,
    /// The share of the rest-pose samples whose window `rest_from` chooses; the others keep
    /// the drawn window (`RestFrom::Window`). 1 (the default): all of them.
    #[serde(default = "one")]
    pub rest_share: f64,
    /// Standard deviation of Gaussian noise added to each normalized first-frame entry of a
    /// training sample: the condition is learned as a neighbourhood, not as an identity code
    /// (an unseen species' first frame lies between the training ones).
    #[serde(default)]
    pub c0_noise: f64,
    /// Probability of replacing a sample's shape feature by the training mean (zero when
    /// normalized), as `--shape-feature mean` does at inference.
    #[serde(default)]
    pub p_feature_drop: f64,
    /// The float type of the forward and backward passes: the `f64` reference, or the fast
    /// `f32` path ([`super::fast`]). Parameters, AdamW moments, EMA and checkpoints are `f64`
    /// either way. Checkpoints written before this field trained in `f64` and resume so.
    #[serde(default)]
    pub precision: Precision,
}

/// The arithmetic of a training step's forward and backward.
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
pub enum Precision {
    /// [`super::fast::Engine`] in `f32`: batch shards of [`super::fast::SHARD`] windows in
    /// parallel, buffers kept across steps.
    F32,
    /// The reference [`Layout::forward`] / [`Layout::backward`] in `f64`.
    #[default]
    F64,
}

/// Where a window of [`TrainingSet::augmented_from`] starts in its clip.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Start {
    /// Where it was drawn (the stored window's start, or the augmentation's random one).
    #[default]
    Drawn,
    /// At the clip's frame 0: the clip's opening window.
    ClipStart,
    /// At the drawn start or at frame 0, whichever frame lies nearer the rest pose `C*`.
    NearerRest,
    /// At frame 0 where the clip opens from the rest pose ([`TrainingSet::opens_at_rest`]),
    /// where it was drawn elsewhere.
    RestOpening,
}

/// The target of a sample conditioned on the rest pose ([`TrainOptions::p_rest`]).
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
#[serde(rename_all = "kebab-case")]
pub enum RestFrom {
    /// The drawn window's offsets from its own first frame, wherever it starts.
    #[default]
    Window,
    /// The offsets of its clip's opening window (frame 0 on, at the augmentation's speed).
    ClipStart,
    /// The drawn window's or the clip's opening one's, whichever starts nearer the rest pose:
    /// a walk keeps every phase that stands nearer it than the clip's first frame, an eating
    /// animal's head-down windows give way to the opening that lowers the head.
    Nearer,
    /// The clip's opening window where the clip itself opens from the rest pose (a game clip
    /// of eating, attacking or falling starts standing), the drawn window where it does not (a
    /// gait cut from a cycle starts mid-stride: every phase stays a target).
    RestOpening,
}

impl RestFrom {
    /// The start of a rest-pose sample's window.
    pub fn start(self) -> Start {
        match self {
            RestFrom::Window => Start::Drawn,
            RestFrom::ClipStart => Start::ClipStart,
            RestFrom::Nearer => Start::NearerRest,
            RestFrom::RestOpening => Start::RestOpening,
        }
    }
}

/// How [`Trainer::step`] draws its windows.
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
pub enum Balance {
    /// Every training window equally likely (idle has ten times walk's windows in the shared data).
    #[default]
    None,
    /// Every action equally likely, then every window of it.
    Action,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            steps: 10000,
            batch: 32,
            lr: 5e-4,
            weight_decay: 0.01,
            warmup: 300,
            lr_min_ratio: 0.1,
            grad_clip: 1.0,
            ema_decay: 0.999,
            p_uncond: 0.1,
            loss: LossWeights::default(),
            augment: true,
            seed: 0x5eed,
            balance: Balance::None,
            p_rest: 0.0,
            rest_from: RestFrom::Window,
            rest_share: 1.0,
            c0_noise: 0.0,
            p_feature_drop: 0.0,
            precision: Precision::F64,
        }
    }
}

impl TrainOptions {
    /// The learning rate at `step` (0-based).
    pub fn lr_at(&self, step: usize) -> f64 {
        if step < self.warmup {
            return self.lr * (step + 1) as f64 / self.warmup as f64;
        }
        let total = self.steps.saturating_sub(self.warmup).max(1) as f64;
        let u = ((step - self.warmup) as f64 / total).min(1.0);
        let lo = self.lr * self.lr_min_ratio;
        lo + 0.5 * (self.lr - lo) * (1.0 + (std::f64::consts::PI * u).cos())
    }
}

/// A normalized batch of stored windows (or augmented ones, with `rng`).
/// `config` says whether the shape feature is used and which motion history lags join the
/// first frame in `c0` ([`Batch::c0`]).
pub fn make_batch(
    set: &TrainingSet,
    windows: &[WindowRef],
    norm: &Normalization,
    config: &Config,
    rng: Option<&mut Rng>,
) -> Batch {
    make_batch_from(set, windows, &[], norm, config, rng)
}

/// [`make_batch`] with window `i` starting as `starts[i]` says ([`TrainingSet::augmented_from`];
/// a missing entry is [`Start::Drawn`]).
pub fn make_batch_from(
    set: &TrainingSet,
    windows: &[WindowRef],
    starts: &[Start],
    norm: &Normalization,
    config: &Config,
    mut rng: Option<&mut Rng>,
) -> Batch {
    let mut b = Batch {
        x0: Vec::new(),
        c0: Vec::new(),
        action: Vec::new(),
        feature: Vec::new(),
        edges: None,
    };
    let with_edges = set.edges.len() == set.c_star.len() && !set.edges.is_empty();
    let mut eb = EdgeBatch {
        rows: Vec::new(),
        c0: Vec::new(),
        std: norm.delta_std.clone(),
        mean: norm.delta_mean.clone(),
    };
    let lags = &config.history;
    for (i, w) in windows.iter().enumerate() {
        let from = starts.get(i).copied().unwrap_or_default();
        let (x, c0, history) = match rng.as_deref_mut() {
            Some(r) => set.augmented_from(w, r, lags, from),
            None => {
                let w = &set.stored_from(w, from);
                (set.window(w), set.first_frame(w), set.history(w, lags))
            }
        };
        b.x0.extend(x);
        if with_edges {
            eb.c0.extend_from_slice(&c0);
            eb.rows.push(set.edges[set.clips[w.clip].identity].clone());
        }
        b.c0.extend(norm.condition(&c0, &history, 1));
        let clip = &set.clips[w.clip];
        b.action.push(clip.action);
        if config.shape_feature {
            b.feature.extend_from_slice(&set.feature[clip.identity]);
        }
    }
    norm.norm_delta(&mut b.x0);
    norm.norm_feature(&mut b.feature);
    if with_edges {
        b.edges = Some(eb);
    }
    b
}

/// What computes the denoiser in [`batch_loss_with`]: the `f64` reference, or the fast path
/// (its parameters already loaded).
pub enum Net<'a> {
    Reference(&'a [f64]),
    Fast(&'a mut Engine<f32>),
}

/// The loss (Eq. 10) and, with `grad`, its gradient, of a batch at timesteps `t` with noise
/// `eps`, on the `f64` reference.
pub fn batch_loss(
    layout: &Layout,
    params: &[f64],
    schedule: &Schedule,
    weights: &LossWeights,
    b: &Batch,
    t: &[usize],
    eps: &[f64],
    grad: Option<&mut [f64]>,
) -> LossParts {
    batch_loss_with(
        layout,
        &mut Net::Reference(params),
        schedule,
        weights,
        b,
        t,
        eps,
        grad,
    )
}

/// [`batch_loss`] on either path. The loss and its gradient with respect to the prediction are
/// computed in `f64` on the prediction (converted from `f32` on the fast path).
pub fn batch_loss_with(
    layout: &Layout,
    net: &mut Net,
    schedule: &Schedule,
    weights: &LossWeights,
    b: &Batch,
    t: &[usize],
    eps: &[f64],
    grad: Option<&mut [f64]>,
) -> LossParts {
    let ab = &schedule.alpha_bar;
    let per = b.x0.len() / t.len();
    let x_t: Vec<f64> =
        b.x0.iter()
            .zip(eps)
            .enumerate()
            .map(|(i, (x, e))| ab[t[i / per]].sqrt() * x + (1.0 - ab[t[i / per]]).sqrt() * e)
            .collect();
    let tf: Vec<f64> = t.iter().map(|&x| x as f64).collect();
    let (skip, scale) = (
        schedule.skip(&layout.config, &tf),
        schedule.out_scale(&layout.config, &tf),
    );
    let inp = Inputs {
        x: &x_t,
        c0: &b.c0,
        t: &tf,
        action: &b.action,
        feature: &b.feature,
        skip: &skip,
        out_scale: &scale,
    };
    let mut fast_out = Vec::new();
    let acts = match net {
        Net::Reference(params) => Some(layout.forward(params, &inp)),
        Net::Fast(e) => {
            e.forward(&inp, &mut fast_out);
            None
        }
    };
    let out = acts.as_ref().map_or(&fast_out[..], |a| &a.out[..]);
    let (mut parts, mut dout) = match layout.config.prediction {
        Prediction::Eps => loss(out, eps, &x_t, t, schedule, layout.config.frames, weights),
        Prediction::X0 => {
            let sw: Vec<f64> = t
                .iter()
                .map(|&s| weights.x0_weighting.at(schedule, s))
                .collect();
            loss_x0_weighted(out, &b.x0, &sw, layout.config.frames, weights)
        }
    };
    if let (Prediction::X0, Some(eb), true) = (
        layout.config.prediction,
        &b.edges,
        weights.lambda_edge > 0.0,
    ) {
        let rows: Vec<&[f64]> = eb.rows.iter().map(|r| r.as_slice()).collect();
        // ᾱ_t, times the x₀ loss's own weight (the v weighting asks the low-noise steps, where
        // the network can tell the body's motion from noise, to keep the edges most).
        let w: Vec<f64> = t
            .iter()
            .map(|&s| ab[s] * weights.x0_weighting.at(schedule, s))
            .collect();
        let c = &layout.config;
        parts.edge = edge_length_loss(
            out,
            &b.x0,
            &eb.c0,
            &rows,
            &eb.std,
            &eb.mean,
            &w,
            c.frames,
            c.k,
            Some((&mut dout, weights.lambda_edge)),
        );
        parts.total += weights.lambda_edge * parts.edge;
    }
    if let Some(g) = grad {
        match (net, &acts) {
            (Net::Reference(params), Some(a)) => layout.backward(params, a, &dout, g),
            (Net::Fast(e), _) => e.backward(&dout, g),
            _ => unreachable!("the reference path keeps its activations"),
        }
    }
    parts
}

/// The loss on stored windows under a fixed protocol: the same noise and timesteps at every
/// call (`repeats` uniform timesteps per window, seeded), no augmentation, no condition dropout.
pub fn fixed_protocol_loss(
    layout: &Layout,
    params: &[f64],
    norm: &Normalization,
    schedule: &Schedule,
    weights: &LossWeights,
    set: &TrainingSet,
    windows: &[WindowRef],
    repeats: usize,
) -> LossParts {
    fixed_protocol_loss_with(
        layout,
        &mut Net::Reference(params),
        norm,
        schedule,
        weights,
        set,
        windows,
        repeats,
    )
}

/// [`fixed_protocol_loss`] on either path.
pub fn fixed_protocol_loss_with(
    layout: &Layout,
    net: &mut Net,
    norm: &Normalization,
    schedule: &Schedule,
    weights: &LossWeights,
    set: &TrainingSet,
    windows: &[WindowRef],
    repeats: usize,
) -> LossParts {
    let mut rng = Rng::new(0xe7a1);
    let mut acc = LossParts::default();
    let mut count = 0.0;
    for chunk in windows.chunks(32) {
        let b = make_batch(set, chunk, norm, &layout.config, None);
        for _ in 0..repeats {
            let t: Vec<usize> = (0..chunk.len())
                .map(|_| rng.below(schedule.steps()))
                .collect();
            let eps: Vec<f64> = (0..b.x0.len()).map(|_| rng.gaussian()).collect();
            let p = batch_loss_with(layout, net, schedule, weights, &b, &t, &eps, None);
            let w = chunk.len() as f64;
            acc.diffusion += p.diffusion * w;
            acc.smooth += p.smooth * w;
            acc.edge += p.edge * w;
            acc.total += p.total * w;
            count += w;
        }
    }
    if count > 0.0 {
        acc.diffusion /= count;
        acc.smooth /= count;
        acc.edge /= count;
        acc.total /= count;
    }
    acc
}

/// One batch, normalized, ready for the model.
pub struct Batch {
    pub x0: Vec<f64>,
    /// `[B, 1 + H, k, 3]`: each window's first frame (normalized as `Ĉ_0`), then its motion
    /// history (normalized as offsets), [`Config::condition_width`] per window.
    pub c0: Vec<f64>,
    pub action: Vec<usize>,
    pub feature: Vec<f64>,
    /// What the edge-length loss needs (data sets with `edge_basis`).
    pub edges: Option<EdgeBatch>,
}

/// Per sample of a [`Batch`]: its identity's edge rows and its raw first frame; and the
/// offsets' normalization, to de-normalize predictions for [`edge_length_loss`].
pub struct EdgeBatch {
    pub rows: Vec<Arc<Vec<f64>>>,
    /// `[B, k·3]`, not normalized.
    pub c0: Vec<f64>,
    pub std: Vec<f64>,
    pub mean: Vec<f64>,
}

/// The training state: parameters, AdamW moments, EMA, step and random stream.
pub struct Trainer {
    pub layout: Layout,
    pub params: Vec<f64>,
    pub ema: Vec<f64>,
    m: Vec<f64>,
    v: Vec<f64>,
    pub step: usize,
    rng: Rng,
    pub opts: TrainOptions,
    pub norm: Normalization,
    pub schedule: Schedule,
    /// Which tensors get weight decay (matrices), per parameter.
    decay: Vec<bool>,
    /// The training windows' indices per action present ([`Balance::Action`]).
    by_action: Vec<Vec<usize>>,
    /// The fast path's engine and buffers ([`Precision::F32`]).
    fast: Option<Engine<f32>>,
}

/// Loss of one step, with the learning rate and gradient norm.
#[derive(Clone, Copy, Debug)]
pub struct StepReport {
    pub step: usize,
    pub lr: f64,
    pub grad_norm: f64,
    pub loss: LossParts,
}

impl Trainer {
    pub fn new(
        set: &TrainingSet,
        config: &Config,
        opts: &TrainOptions,
    ) -> Result<Self, TrainError> {
        config.validate().map_err(TrainError::Invalid)?;
        if config.k != set.k
            || config.frames != set.frames
            || config.actions != set.labels.len()
            || (config.shape_feature && config.feature_dim != set.feature_dim)
        {
            return Err(TrainError::Invalid(format!(
                "config (k {}, T {}, {} actions, C {}) does not match the data (k {}, T {}, {} actions, C {})",
                config.k,
                config.frames,
                config.actions,
                config.feature_dim,
                set.k,
                set.frames,
                set.labels.len(),
                set.feature_dim
            )));
        }
        if set.train.is_empty() {
            return Err(TrainError::Invalid(
                "the data set has no training windows".into(),
            ));
        }
        let layout = Layout::new(config);
        let params = layout.init(opts.seed);
        let decay = decay_mask(&layout);
        let n = layout.len;
        let mut norm = set.normalization_for(config.prediction == Prediction::X0);
        if !config.shape_feature {
            norm.feature_mean.clear();
            norm.feature_std.clear();
        }
        let mut by_action = vec![Vec::new(); set.labels.len()];
        for (i, w) in set.train.iter().enumerate() {
            by_action[set.clips[w.clip].action].push(i);
        }
        by_action.retain(|v| !v.is_empty());
        Ok(Self {
            ema: params.clone(),
            params,
            m: vec![0.0; n],
            v: vec![0.0; n],
            step: 0,
            rng: Rng::new(opts.seed ^ 0x7a11),
            opts: opts.clone(),
            norm,
            schedule: Schedule::ddpm(),
            decay,
            fast: (opts.precision == Precision::F32).then(|| Engine::new(&layout, SHARD)),
            layout,
            by_action,
        })
    }

    /// Normalized batch from windows (augmented with `rng` when given and augmentation is on).
    /// `starts[i]`: where window `i` starts in its clip ([`make_batch_from`]).
    pub fn batch_of(
        &self,
        set: &TrainingSet,
        windows: &[WindowRef],
        starts: &[Start],
        rng: Option<&mut Rng>,
    ) -> Batch {
        let rng = if self.opts.augment { rng } else { None };
        make_batch_from(set, windows, starts, &self.norm, &self.layout.config, rng)
    }

    /// The loss and its gradient for a batch at timesteps `t` with noise `eps`, in the
    /// trainer's [`Precision`].
    pub fn loss_and_grad(
        &mut self,
        params: &[f64],
        b: &Batch,
        t: &[usize],
        eps: &[f64],
        grad: Option<&mut [f64]>,
    ) -> LossParts {
        match &mut self.fast {
            Some(e) => {
                e.set_params(params);
                batch_loss_with(
                    &self.layout,
                    &mut Net::Fast(e),
                    &self.schedule,
                    &self.opts.loss,
                    b,
                    t,
                    eps,
                    grad,
                )
            }
            None => batch_loss(
                &self.layout,
                params,
                &self.schedule,
                &self.opts.loss,
                b,
                t,
                eps,
                grad,
            ),
        }
    }

    /// One optimizer step on a random batch.
    pub fn step(&mut self, set: &TrainingSet) -> StepReport {
        let o = self.opts.clone();
        let mut rng = self.rng.clone();
        let windows: Vec<WindowRef> = match o.balance {
            Balance::None => (0..o.batch)
                .map(|_| set.train[rng.below(set.train.len())])
                .collect(),
            Balance::Action => {
                let by = &self.by_action;
                (0..o.batch)
                    .map(|_| {
                        let a = &by[rng.below(by.len())];
                        set.train[a[rng.below(a.len())]]
                    })
                    .collect()
            }
        };
        // Every choice but `Window` decides the rest-pose samples first (their windows' starts
        // depend on it); `Window` draws them after the batch, as before `rest_from` existed.
        let rest_first: Vec<bool> = if o.rest_from != RestFrom::Window && o.p_rest > 0.0 {
            windows.iter().map(|_| rng.uniform() < o.p_rest).collect()
        } else {
            Vec::new()
        };
        let starts: Vec<Start> = rest_first
            .iter()
            .map(|&r| {
                if r && (o.rest_share >= 1.0 || rng.uniform() < o.rest_share) {
                    o.rest_from.start()
                } else {
                    Start::Drawn
                }
            })
            .collect();
        let mut b = self.batch_of(set, &windows, &starts, Some(&mut rng));
        for a in b.action.iter_mut() {
            if rng.uniform() < o.p_uncond {
                *a = self.layout.config.null_action();
            }
        }
        let (m, cw) = (
            self.layout.config.k * 3,
            self.layout.config.condition_width(),
        );
        if o.p_rest > 0.0 {
            for (i, w) in windows.iter().enumerate() {
                let rest = match o.rest_from {
                    RestFrom::Window => rng.uniform() < o.p_rest,
                    RestFrom::ClipStart | RestFrom::Nearer | RestFrom::RestOpening => rest_first[i],
                };
                if rest {
                    // A bind pose stands still: no history either.
                    let mut rest = set.c_star[set.clips[w.clip].identity].clone();
                    self.norm.norm_c0(&mut rest);
                    b.c0[i * cw..i * cw + m].copy_from_slice(&rest);
                    b.c0[i * cw + m..(i + 1) * cw].fill(0.0);
                }
            }
        }
        if o.c0_noise > 0.0 {
            // On the first frame only: the history is motion, not an identity code.
            for c in b.c0.chunks_mut(cw) {
                for v in &mut c[..m] {
                    *v += o.c0_noise * rng.gaussian();
                }
            }
        }
        if o.p_feature_drop > 0.0 && self.layout.config.shape_feature {
            let per = self.layout.config.k * self.layout.config.feature_dim;
            for f in b.feature.chunks_mut(per) {
                if rng.uniform() < o.p_feature_drop {
                    f.fill(0.0);
                }
            }
        }
        let t: Vec<usize> = (0..o.batch)
            .map(|_| rng.below(self.schedule.steps()))
            .collect();
        let eps: Vec<f64> = (0..b.x0.len()).map(|_| rng.gaussian()).collect();
        self.rng = rng;
        let mut grad = vec![0.0; self.layout.len];
        let params = std::mem::take(&mut self.params);
        let parts = self.loss_and_grad(&params, &b, &t, &eps, Some(&mut grad));
        self.params = params;
        let norm = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
        let scale = if o.grad_clip > 0.0 && norm > o.grad_clip {
            o.grad_clip / norm
        } else {
            1.0
        };
        // AdamW (Loshchilov & Hutter): decoupled decay on matrices only.
        let lr = o.lr_at(self.step);
        let (b1, b2, eps_adam) = (0.9f64, 0.999f64, 1e-8);
        let s = (self.step + 1) as i32;
        let (c1, c2) = (1.0 - b1.powi(s), 1.0 - b2.powi(s));
        // Elementwise, so in parallel chunks with the same result as in one loop.
        use rayon::prelude::*;
        let decay = &self.decay;
        let ema_d = o
            .ema_decay
            .min((1.0 + self.step as f64) / (10.0 + self.step as f64));
        const CHUNK: usize = 1 << 14;
        (
            self.params.par_chunks_mut(CHUNK),
            self.m.par_chunks_mut(CHUNK),
            self.v.par_chunks_mut(CHUNK),
            self.ema.par_chunks_mut(CHUNK),
        )
            .into_par_iter()
            .enumerate()
            .for_each(|(c, (p, m, v, e))| {
                let off = c * CHUNK;
                for i in 0..p.len() {
                    let g = grad[off + i] * scale;
                    m[i] = b1 * m[i] + (1.0 - b1) * g;
                    v[i] = b2 * v[i] + (1.0 - b2) * g * g;
                    let upd = (m[i] / c1) / ((v[i] / c2).sqrt() + eps_adam);
                    let wd = if decay[off + i] {
                        o.weight_decay * p[i]
                    } else {
                        0.0
                    };
                    p[i] -= lr * (upd + wd);
                    e[i] = ema_d * e[i] + (1.0 - ema_d) * p[i];
                }
            });
        self.step += 1;
        StepReport {
            step: self.step,
            lr,
            grad_norm: norm,
            loss: parts,
        }
    }

    /// Loss of `params` on windows under a fixed protocol (see [`fixed_protocol_loss`]).
    /// In the trainer's [`Precision`].
    pub fn evaluate(
        &mut self,
        set: &TrainingSet,
        windows: &[WindowRef],
        params: &[f64],
        repeats: usize,
    ) -> LossParts {
        match &mut self.fast {
            Some(e) => {
                e.set_params(params);
                fixed_protocol_loss_with(
                    &self.layout,
                    &mut Net::Fast(e),
                    &self.norm,
                    &self.schedule,
                    &self.opts.loss,
                    set,
                    windows,
                    repeats,
                )
            }
            None => fixed_protocol_loss(
                &self.layout,
                params,
                &self.norm,
                &self.schedule,
                &self.opts.loss,
                set,
                windows,
                repeats,
            ),
        }
    }

    /// [`Trainer::evaluate`] of the EMA weights.
    pub fn evaluate_ema(
        &mut self,
        set: &TrainingSet,
        windows: &[WindowRef],
        repeats: usize,
    ) -> LossParts {
        let ema = std::mem::take(&mut self.ema);
        let r = self.evaluate(set, windows, &ema, repeats);
        self.ema = ema;
        r
    }

    /// The model with the EMA weights.
    pub fn model(&self, set: &TrainingSet, training: serde_json::Value) -> Model {
        Model {
            layout: self.layout.clone(),
            params: self.ema.clone(),
            norm: self.norm.clone(),
            labels: set.labels.clone(),
            template_fingerprint: set.template_fingerprint.clone(),
            schedule: self.schedule.clone(),
            training,
            alignment: set.alignment,
        }
    }

    /// Writes a checkpoint (f64, atomically): parameters, EMA, moments, step, random state,
    /// options, config.
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        let n = [self.layout.len];
        TensorWriter::new()
            .f64("params", &n, &self.params)
            .f64("ema", &n, &self.ema)
            .f64("adam_m", &n, &self.m)
            .f64("adam_v", &n, &self.v)
            .meta("format", CHECKPOINT_FORMAT)
            .meta(
                "config",
                serde_json::to_string(&self.layout.config).unwrap(),
            )
            .meta("options", serde_json::to_string(&self.opts).unwrap())
            .meta("step", self.step.to_string())
            .meta("rng_counter", self.rng.counter.to_string())
            .write(path)?;
        Ok(())
    }

    /// Resumes from a checkpoint: the run continues exactly as if never stopped. `steps` may
    /// extend the schedule's length; every other option comes from the checkpoint.
    pub fn resume(
        path: &Path,
        set: &TrainingSet,
        steps: Option<usize>,
    ) -> Result<Self, TrainError> {
        let file = TensorFile::open(path)?;
        let fail = |what: String| TrainError::from(file.error(what));
        if file.meta("format") != Some(CHECKPOINT_FORMAT) {
            return Err(fail("not a spectralflow training checkpoint".into()));
        }
        let get = |k: &str| file.require_meta(k);
        let config: Config =
            serde_json::from_str(get("config")?).map_err(|e| fail(format!("bad `config`: {e}")))?;
        let mut opts: TrainOptions = serde_json::from_str(get("options")?)
            .map_err(|e| fail(format!("bad `options`: {e}")))?;
        if let Some(s) = steps {
            opts.steps = s;
        }
        let mut tr = Self::new(set, &config, &opts)?;
        tr.step = get("step")?
            .parse()
            .map_err(|_| fail("bad `step`".into()))?;
        let counter: u64 = get("rng_counter")?
            .parse()
            .map_err(|_| fail("bad `rng_counter`".into()))?;
        tr.rng = Rng::resume(opts.seed ^ 0x7a11, counter);
        for (name, dst) in [
            ("params", &mut tr.params),
            ("ema", &mut tr.ema),
            ("adam_m", &mut tr.m),
            ("adam_v", &mut tr.v),
        ] {
            *dst = file.tensor_shaped(name, &[tr.layout.len], &[Dtype::F64], "expected")?;
        }
        Ok(tr)
    }
}

fn decay_mask(layout: &Layout) -> Vec<bool> {
    let mut mask = vec![false; layout.len];
    for (name, shape, off) in &layout.tensors {
        if shape.len() == 2 && name.ends_with(".weight") {
            let n: usize = shape.iter().product();
            mask[*off..off + n].fill(true);
        }
    }
    mask
}

/// A [`TrainingSet`] from in-memory clips (tests and synthetic data): every clip free (not
/// cyclic), one identity per entry of `c_star`, windows every `stride` frames.
pub fn synthetic_set(
    k: usize,
    frames: usize,
    labels: Vec<String>,
    c_star: Vec<Vec<f64>>,
    feature: Vec<Vec<f64>>,
    feature_dim: usize,
    clips: Vec<Clip>,
    stride: usize,
) -> TrainingSet {
    let mut train = Vec::new();
    for (c, clip) in clips.iter().enumerate() {
        let mut s = 0;
        while s + frames <= clip.frames.len() {
            train.push(WindowRef { clip: c, start: s });
            s += stride.max(1);
        }
    }
    let ni = c_star.len();
    TrainingSet {
        k,
        frames,
        labels,
        template_fingerprint: String::new(),
        alignment: crate::align::AlignRecipe::LEGACY,
        identities: (0..ni).map(|i| format!("synthetic{i}")).collect(),
        sources: vec![String::new(); ni],
        validation: vec![false; ni],
        c_star,
        feature,
        feature_dim,
        gram: Vec::new(),
        edges: Vec::new(),
        clips,
        train,
        heldout: Vec::new(),
    }
}
