//! The action recognizer: a small temporal-convolution classifier over a window's spectral
//! offsets `ΔĈ_t` (T × k × 3), trained by the project on ground-truth aligned trajectories
//! (`spectralflow eval train-recognizer`), whose penultimate features are the embedding that
//! FID, diversity and multimodality are measured in (the role of Guo et al.'s GRU
//! classifier in the MDM protocol).
//!
//! **Architecture** (D = 3k inputs per frame, H hidden channels, F features, A actions):
//!
//! ```text
//! x [T, D]  (ΔĈ_t divided per entry by the training windows' std)
//! conv1: kernel 5, dilation 1, D → H, zero padded "same", SiLU      [T, H]
//! conv2: kernel 5, dilation 2, H → H, SiLU                          [T, H]
//! mean over frames                                                  [H]
//! fc:    H → F, SiLU            = the features                      [F]
//! out:   F → A                  = the logits (softmax cross-entropy)
//! ```
//!
//! Each convolution is an im2col (frame t's column block j holds frame `t + (j − 2)·dilation`,
//! zero outside the window) followed by the denoiser's own linear layer
//! ([`crate::denoiser::layers`]), so forward and backward reuse code that is already checked
//! against finite differences; the recognizer's own backward is checked the same way in
//! `tests/eval.rs`.
//!
//! **Training** ([`train`]): AdamW, class-balanced batches (an action drawn uniformly, then one
//! of its training windows), each window augmented like the denoiser's (random start, speed
//! 0.8–1.25, wrap-around of cyclic clips) and scaled in amplitude by a log-uniform factor in
//! [0.8, 1.25]; held-out windows (whole species) scored every `eval_every` steps.

use std::path::Path;

use crate::denoiser::layers::{linear_backward, linear_forward, silu_backward, silu_forward};
use crate::denoiser::rng::Rng;
use crate::denoiser::train::{TrainingSet, WindowRef};
use crate::util::tensors::{Dtype, TensorError, TensorFile, TensorWriter};

const FORMAT: &str = "spectralflow-recognizer-1";
const KERNEL: usize = 5;
const DILATION: [usize; 2] = [1, 2];

/// Errors reading or writing a recognizer file: a [`TensorError`] naming the file and, where
/// one is at fault, the tensor.
pub type RecognizerError = TensorError;

/// The recognizer's sizes and vocabulary.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RecognizerConfig {
    pub k: usize,
    pub frames: usize,
    pub hidden: usize,
    pub features: usize,
    pub labels: Vec<String>,
}

impl RecognizerConfig {
    fn input(&self) -> usize {
        self.k * 3
    }
    /// `(name, rows, cols, offset)` of each weight and bias in the flat parameter buffer.
    fn tensors(&self) -> Vec<(&'static str, usize, usize, usize)> {
        let (d, h, f, a) = (self.input(), self.hidden, self.features, self.labels.len());
        let shapes = [
            ("conv1.weight", KERNEL * d, h),
            ("conv1.bias", 1, h),
            ("conv2.weight", KERNEL * h, h),
            ("conv2.bias", 1, h),
            ("fc.weight", h, f),
            ("fc.bias", 1, f),
            ("out.weight", f, a),
            ("out.bias", 1, a),
        ];
        let mut off = 0;
        shapes
            .into_iter()
            .map(|(n, r, c)| {
                let t = (n, r, c, off);
                off += r * c;
                t
            })
            .collect()
    }
    /// Number of parameters.
    pub fn parameters(&self) -> usize {
        self.tensors().iter().map(|t| t.1 * t.2).sum()
    }
}

/// A trained (or initialized) recognizer.
#[derive(Clone, Debug)]
pub struct Recognizer {
    pub config: RecognizerConfig,
    pub params: Vec<f64>,
    /// Per (k, xyz) entry, the divisor of `ΔĈ` (std over the training frames).
    pub scale: Vec<f64>,
    /// Free-form training record (steps, accuracies), stored as metadata.
    pub training: serde_json::Value,
}

/// What a forward pass keeps for the backward.
pub struct Activations {
    batch: usize,
    col1: Vec<f64>,
    z1: Vec<f64>,
    col2: Vec<f64>,
    z2: Vec<f64>,
    pooled: Vec<f64>,
    z3: Vec<f64>,
    /// `[B, F]`: the features.
    pub features: Vec<f64>,
    /// `[B, A]`.
    pub logits: Vec<f64>,
}

/// `[B·T, kernel·c]` from `[B·T, c]`.
fn im2col(x: &[f64], b: usize, t: usize, c: usize, dil: usize) -> Vec<f64> {
    let mut out = vec![0.0; b * t * KERNEL * c];
    for s in 0..b {
        for f in 0..t {
            for j in 0..KERNEL {
                let src = f as isize + (j as isize - (KERNEL / 2) as isize) * dil as isize;
                if src < 0 || src >= t as isize {
                    continue;
                }
                let dst = ((s * t + f) * KERNEL + j) * c;
                let from = (s * t + src as usize) * c;
                out[dst..dst + c].copy_from_slice(&x[from..from + c]);
            }
        }
    }
    out
}

/// The adjoint of [`im2col`]: accumulates column gradients into `dx` `[B·T, c]`.
fn col2im(dcol: &[f64], dx: &mut [f64], b: usize, t: usize, c: usize, dil: usize) {
    for s in 0..b {
        for f in 0..t {
            for j in 0..KERNEL {
                let src = f as isize + (j as isize - (KERNEL / 2) as isize) * dil as isize;
                if src < 0 || src >= t as isize {
                    continue;
                }
                let from = ((s * t + f) * KERNEL + j) * c;
                let to = (s * t + src as usize) * c;
                for i in 0..c {
                    dx[to + i] += dcol[from + i];
                }
            }
        }
    }
}

impl Recognizer {
    /// A fresh recognizer: GPT-2-style N(0, 0.02²)… scaled per layer to fan-in (`1/√fan_in`,
    /// uniform), zero biases.
    pub fn init(config: RecognizerConfig, scale: Vec<f64>, seed: u64) -> Recognizer {
        let mut rng = Rng::new(seed);
        let mut params = vec![0.0; config.parameters()];
        for (name, rows, cols, off) in config.tensors() {
            if name.ends_with("weight") {
                let bound = (3.0 / rows as f64).sqrt();
                for p in &mut params[off..off + rows * cols] {
                    *p = (2.0 * rng.uniform() - 1.0) * bound;
                }
            }
        }
        Recognizer {
            config,
            params,
            scale,
            training: serde_json::Value::Null,
        }
    }

    fn slice<'a>(&self, p: &'a [f64], i: usize) -> &'a [f64] {
        let (_, r, c, off) = self.config.tensors()[i];
        &p[off..off + r * c]
    }

    /// Normalized inputs `[B·T, D]` from raw windows `[B, T, k, 3]`.
    pub fn inputs(&self, windows: &[f64]) -> Vec<f64> {
        let d = self.config.input();
        windows
            .chunks(d)
            .flat_map(|f| f.iter().zip(&self.scale).map(|(x, s)| x / s))
            .collect()
    }

    /// The forward pass on normalized inputs `x` `[B·T, D]` with parameters `p`.
    pub fn forward_with(&self, p: &[f64], x: &[f64]) -> Activations {
        let c = &self.config;
        let (t, d, h, f, a) = (c.frames, c.input(), c.hidden, c.features, c.labels.len());
        let b = x.len() / (t * d);
        let col1 = im2col(x, b, t, d, DILATION[0]);
        let mut z1 = vec![0.0; b * t * h];
        linear_forward(
            &mut z1,
            &col1,
            self.slice(p, 0),
            Some(self.slice(p, 1)),
            b * t,
            KERNEL * d,
            h,
        );
        let mut h1 = vec![0.0; z1.len()];
        silu_forward(&mut h1, &z1);
        let col2 = im2col(&h1, b, t, h, DILATION[1]);
        let mut z2 = vec![0.0; b * t * h];
        linear_forward(
            &mut z2,
            &col2,
            self.slice(p, 2),
            Some(self.slice(p, 3)),
            b * t,
            KERNEL * h,
            h,
        );
        let mut h2 = vec![0.0; z2.len()];
        silu_forward(&mut h2, &z2);
        let mut pooled = vec![0.0; b * h];
        for s in 0..b {
            for fr in 0..t {
                for i in 0..h {
                    pooled[s * h + i] += h2[(s * t + fr) * h + i] / t as f64;
                }
            }
        }
        let mut z3 = vec![0.0; b * f];
        linear_forward(
            &mut z3,
            &pooled,
            self.slice(p, 4),
            Some(self.slice(p, 5)),
            b,
            h,
            f,
        );
        let mut features = vec![0.0; z3.len()];
        silu_forward(&mut features, &z3);
        let mut logits = vec![0.0; b * a];
        linear_forward(
            &mut logits,
            &features,
            self.slice(p, 6),
            Some(self.slice(p, 7)),
            b,
            f,
            a,
        );
        Activations {
            batch: b,
            col1,
            z1,
            col2,
            z2,
            pooled,
            z3,
            features,
            logits,
        }
    }

    /// Mean softmax cross-entropy of `act`'s logits against `labels`, and its gradient with
    /// respect to every parameter accumulated into `grad` (when given).
    pub fn loss_backward(
        &self,
        p: &[f64],
        act: &Activations,
        labels: &[usize],
        grad: Option<&mut [f64]>,
    ) -> f64 {
        let c = &self.config;
        let (t, d, h, f, a) = (c.frames, c.input(), c.hidden, c.features, c.labels.len());
        let b = act.batch;
        let mut dlogits = vec![0.0; b * a];
        let mut loss = 0.0;
        for s in 0..b {
            let row = &act.logits[s * a..(s + 1) * a];
            let m = row.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let z: f64 = row.iter().map(|v| (v - m).exp()).sum();
            loss += z.ln() + m - row[labels[s]];
            for j in 0..a {
                dlogits[s * a + j] =
                    ((row[j] - m).exp() / z - if j == labels[s] { 1.0 } else { 0.0 }) / b as f64;
            }
        }
        let Some(grad) = grad else {
            return loss / b as f64;
        };
        let offs: Vec<(usize, usize)> = c.tensors().iter().map(|t| (t.3, t.1 * t.2)).collect();
        let mut g: Vec<Vec<f64>> = offs.iter().map(|&(_, n)| vec![0.0; n]).collect();
        let mut dfeat = vec![0.0; b * f];
        {
            let (gw, gb) = g.split_at_mut(7);
            linear_backward(
                Some(&mut dfeat),
                &mut gw[6],
                Some(&mut gb[0]),
                &dlogits,
                &act.features,
                self.slice(p, 6),
                b,
                f,
                a,
            );
        }
        let mut dz3 = vec![0.0; b * f];
        silu_backward(&mut dz3, &act.z3, &dfeat);
        let mut dpooled = vec![0.0; b * h];
        {
            let (gw, gb) = g.split_at_mut(5);
            linear_backward(
                Some(&mut dpooled),
                &mut gw[4],
                Some(&mut gb[0]),
                &dz3,
                &act.pooled,
                self.slice(p, 4),
                b,
                h,
                f,
            );
        }
        let mut dh2 = vec![0.0; b * t * h];
        for s in 0..b {
            for fr in 0..t {
                for i in 0..h {
                    dh2[(s * t + fr) * h + i] = dpooled[s * h + i] / t as f64;
                }
            }
        }
        let mut dz2 = vec![0.0; dh2.len()];
        silu_backward(&mut dz2, &act.z2, &dh2);
        let mut dcol2 = vec![0.0; act.col2.len()];
        {
            let (gw, gb) = g.split_at_mut(3);
            linear_backward(
                Some(&mut dcol2),
                &mut gw[2],
                Some(&mut gb[0]),
                &dz2,
                &act.col2,
                self.slice(p, 2),
                b * t,
                KERNEL * h,
                h,
            );
        }
        let mut dh1 = vec![0.0; b * t * h];
        col2im(&dcol2, &mut dh1, b, t, h, DILATION[1]);
        let mut dz1 = vec![0.0; dh1.len()];
        silu_backward(&mut dz1, &act.z1, &dh1);
        {
            let (gw, gb) = g.split_at_mut(1);
            linear_backward(
                None,
                &mut gw[0],
                Some(&mut gb[0]),
                &dz1,
                &act.col1,
                self.slice(p, 0),
                b * t,
                KERNEL * d,
                h,
            );
        }
        for ((off, n), gi) in offs.iter().zip(&g) {
            for (dst, v) in grad[*off..off + n].iter_mut().zip(gi) {
                *dst += v;
            }
        }
        loss / b as f64
    }

    /// Features `[B][F]` and predicted labels of raw windows `[B, T, k, 3]` (in chunks of 256).
    pub fn classify(&self, windows: &[f64]) -> (Vec<Vec<f64>>, Vec<usize>) {
        let per = self.config.frames * self.config.input();
        let (mut feats, mut preds) = (Vec::new(), Vec::new());
        let a = self.config.labels.len();
        for chunk in windows.chunks(256 * per) {
            let act = self.forward_with(&self.params, &self.inputs(chunk));
            feats.extend(
                act.features
                    .chunks(self.config.features)
                    .map(<[f64]>::to_vec),
            );
            preds.extend(
                act.logits
                    .chunks(a)
                    .map(|r| (0..a).fold(0, |best, j| if r[j] > r[best] { j } else { best })),
            );
        }
        (feats, preds)
    }

    /// Writes the recognizer atomically (f32 tensors; `format`, `config`, `training` metadata).
    pub fn save(&self, path: &Path) -> Result<(), RecognizerError> {
        let mut w = TensorWriter::new();
        for (n, r, c, off) in self.config.tensors() {
            let shape = if r == 1 { vec![c] } else { vec![r, c] };
            w.f32(n, &shape, &self.params[off..off + r * c]);
        }
        w.f32("input.scale", &[self.scale.len()], &self.scale)
            .meta("format", FORMAT)
            .meta(
                "config",
                serde_json::to_string(&self.config).expect("config"),
            )
            .meta("training", self.training.to_string());
        w.write(path)
    }

    /// Reads a recognizer file, checking every tensor's name, shape and finiteness.
    pub fn load(path: &Path) -> Result<Recognizer, RecognizerError> {
        Self::from_file(&TensorFile::open(path)?)
    }

    /// As [`Recognizer::load`], from bytes in memory (`path` names them in errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Recognizer, RecognizerError> {
        Self::from_file(&TensorFile::from_bytes(path, bytes)?)
    }

    fn from_file(file: &TensorFile) -> Result<Recognizer, RecognizerError> {
        let fail = |what: String| file.error(what);
        file.check_format(FORMAT)?;
        let config: RecognizerConfig = serde_json::from_str(file.meta("config").unwrap_or(""))
            .map_err(|e| fail(format!("bad `config` metadata: {e}")))?;
        if config.k == 0
            || config.frames < 1
            || config.hidden == 0
            || config.features == 0
            || config.labels.len() < 2
        {
            return Err(fail(format!(
                "config {config:?} has an empty size or fewer than two labels"
            )));
        }
        // Sizes bounded by what the file can hold (4 bytes per F32 entry) before any allocation.
        let floats = file.byte_len() / 4;
        let sizes = [
            config.k,
            config.frames,
            config.hidden,
            config.features,
            config.labels.len(),
        ];
        // (Each size at most the file's entries keeps the parameter count's products in range.)
        if sizes.iter().any(|&v| v > floats) || config.parameters() > floats {
            return Err(fail(format!(
                "config {config:?}: sizes the file's {} bytes cannot hold",
                file.byte_len()
            )));
        }
        let read = |name: &str, n: usize| -> Result<Vec<f64>, RecognizerError> {
            let t = file.tensor(name, &[Dtype::F32], "")?;
            if t.data.len() != n {
                return Err(fail(format!(
                    "tensor `{name}` has shape {:?}, expected {n} entries",
                    t.shape
                )));
            }
            Ok(t.data)
        };
        let mut params = vec![0.0; config.parameters()];
        for (name, r, c, off) in config.tensors() {
            params[off..off + r * c].copy_from_slice(&read(name, r * c)?);
        }
        let scale = read("input.scale", config.input())?;
        if scale.iter().any(|&s| s <= 0.0) {
            return Err(fail("`input.scale` has a non-positive entry".into()));
        }
        let training = (file.meta("training"))
            .and_then(|s| serde_json::from_str(s).ok())
            .unwrap_or(serde_json::Value::Null);
        Ok(Recognizer {
            config,
            params,
            scale,
            training,
        })
    }
}

/// Recognizer training settings.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RecognizerTraining {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub hidden: usize,
    pub features: usize,
    pub seed: u64,
    pub eval_every: usize,
    /// Standard deviation of Gaussian noise added to the normalized inputs while training.
    pub noise: f64,
}

impl Default for RecognizerTraining {
    fn default() -> Self {
        Self {
            steps: 1500,
            batch: 128,
            lr: 1e-3,
            weight_decay: 0.05,
            hidden: 64,
            features: 64,
            seed: 7,
            eval_every: 250,
            noise: 0.3,
        }
    }
}

/// One row of the training log.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LogRow {
    pub step: usize,
    pub train_loss: f64,
    pub train_accuracy: f64,
    pub heldout_loss: f64,
    pub heldout_accuracy: f64,
}

/// Accuracy and mean cross-entropy of `rec` on stored windows.
pub fn score(rec: &Recognizer, set: &TrainingSet, windows: &[WindowRef]) -> (f64, f64) {
    if windows.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let (mut loss, mut right) = (0.0, 0usize);
    for chunk in windows.chunks(256) {
        let x: Vec<f64> = chunk.iter().flat_map(|w| set.window(w)).collect();
        let labels: Vec<usize> = chunk.iter().map(|w| set.clips[w.clip].action).collect();
        let act = rec.forward_with(&rec.params, &rec.inputs(&x));
        loss += rec.loss_backward(&rec.params, &act, &labels, None) * chunk.len() as f64;
        let a = rec.config.labels.len();
        right += act
            .logits
            .chunks(a)
            .zip(&labels)
            .filter(|(r, &l)| (0..a).all(|j| r[j] <= r[l]))
            .count();
    }
    (
        right as f64 / windows.len() as f64,
        loss / windows.len() as f64,
    )
}

/// Trains a recognizer on `set.train`, scoring `set.heldout` every `eval_every` steps.
pub fn train(
    set: &TrainingSet,
    opts: &RecognizerTraining,
    progress: &mut dyn FnMut(&LogRow, f64),
) -> Result<(Recognizer, Vec<LogRow>), String> {
    let kk = set.k * 3;
    let mut by_action: Vec<Vec<WindowRef>> = vec![Vec::new(); set.labels.len()];
    for w in &set.train {
        by_action[set.clips[w.clip].action].push(*w);
    }
    let present: Vec<usize> = (0..set.labels.len())
        .filter(|&a| !by_action[a].is_empty())
        .collect();
    if present.len() < 2 {
        return Err(format!(
            "the training split has windows of {} action(s); a recognizer needs two or more",
            present.len()
        ));
    }
    // Per-entry std of ΔĈ over the training frames (ΔĈ_0 = 0 is left out).
    let mut sq = vec![0.0; kk];
    let mut n = 0usize;
    for w in &set.train {
        for f in set.window(w).chunks(kk).skip(1) {
            for (s, v) in sq.iter_mut().zip(f) {
                *s += v * v;
            }
            n += 1;
        }
    }
    let rms: Vec<f64> = sq.iter().map(|s| (s / n.max(1) as f64).sqrt()).collect();
    let floor = rms.iter().cloned().fold(0.0, f64::max) * 1e-3 + 1e-12;
    let scale = rms.into_iter().map(|s| s.max(floor)).collect();
    let config = RecognizerConfig {
        k: set.k,
        frames: set.frames,
        hidden: opts.hidden,
        features: opts.features,
        labels: set.labels.clone(),
    };
    let mut rec = Recognizer::init(config, scale, opts.seed);
    let mut rng = Rng::new(opts.seed ^ 0xa11ce);
    let np = rec.params.len();
    let (mut m, mut v) = (vec![0.0; np], vec![0.0; np]);
    let weight_mask: Vec<bool> = {
        let mut mask = vec![false; np];
        for (name, r, c, off) in rec.config.tensors() {
            if name.ends_with("weight") {
                mask[off..off + r * c].iter_mut().for_each(|x| *x = true);
            }
        }
        mask
    };
    let mut log = Vec::new();
    let (mut run_loss, mut run_right, mut run_n) = (0.0, 0usize, 0usize);
    for step in 1..=opts.steps {
        let mut x = Vec::with_capacity(opts.batch * set.frames * kk);
        let mut labels = Vec::with_capacity(opts.batch);
        for _ in 0..opts.batch {
            let a = present[rng.below(present.len())];
            let w = by_action[a][rng.below(by_action[a].len())];
            let (delta, _) = set.augmented(&w, &mut rng);
            let amp = (rng.uniform() * (1.25f64.ln() - 0.8f64.ln()) + 0.8f64.ln()).exp();
            x.extend(delta.iter().map(|d| d * amp));
            labels.push(a);
        }
        let mut input = rec.inputs(&x);
        if opts.noise > 0.0 {
            input
                .iter_mut()
                .for_each(|v| *v += opts.noise * rng.gaussian());
        }
        let act = rec.forward_with(&rec.params, &input);
        let mut grad = vec![0.0; np];
        let loss = rec.loss_backward(&rec.params, &act, &labels, Some(&mut grad));
        let a = rec.config.labels.len();
        run_right += act
            .logits
            .chunks(a)
            .zip(&labels)
            .filter(|(r, &l)| (0..a).all(|j| r[j] <= r[l]))
            .count();
        run_loss += loss * opts.batch as f64;
        run_n += opts.batch;
        // AdamW with a cosine decay to 10% after a 100-step warm-up.
        let warm = (step as f64 / 100.0).min(1.0);
        let cos = 0.55 + 0.45 * (std::f64::consts::PI * step as f64 / opts.steps as f64).cos();
        let lr = opts.lr * warm * cos;
        let (b1, b2) = (0.9f64, 0.999f64);
        let (c1, c2) = (1.0 - b1.powi(step as i32), 1.0 - b2.powi(step as i32));
        for i in 0..np {
            m[i] = b1 * m[i] + (1.0 - b1) * grad[i];
            v[i] = b2 * v[i] + (1.0 - b2) * grad[i] * grad[i];
            if weight_mask[i] {
                rec.params[i] -= lr * opts.weight_decay * rec.params[i];
            }
            rec.params[i] -= lr * (m[i] / c1) / ((v[i] / c2).sqrt() + 1e-8);
        }
        if step % opts.eval_every == 0 || step == opts.steps {
            let (acc, hl) = score(&rec, set, &set.heldout);
            let row = LogRow {
                step,
                train_loss: run_loss / run_n as f64,
                train_accuracy: run_right as f64 / run_n as f64,
                heldout_loss: hl,
                heldout_accuracy: acc,
            };
            (run_loss, run_right, run_n) = (0.0, 0, 0);
            progress(&row, step as f64 / opts.steps as f64);
            log.push(row);
        }
    }
    if rec.params.iter().any(|p| !p.is_finite()) {
        return Err("training diverged (a parameter is not finite)".into());
    }
    rec.training = serde_json::json!({ "options": opts, "actions": present.iter().map(|&a| set.labels[a].clone()).collect::<Vec<_>>(), "train_windows": set.train.len(), "heldout_windows": set.heldout.len(), "log": log });
    Ok((rec, log))
}
