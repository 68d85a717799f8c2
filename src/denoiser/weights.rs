//! The model file: safetensors with every named tensor of [`Layout`] (F32, or F16 with
//! `half`), the normalization statistics as tensors, and in the metadata the format
//! (`spectralflow-denoiser-1`), the [`Config`] (JSON), the action vocabulary, the template
//! fingerprint, the noise schedule and free-form training information. Loading checks every
//! tensor's name, dtype and shape against the config and refuses anything else.

use crate::align::AlignRecipe;
use std::path::Path;

use crate::util::tensors::{Dtype, TensorError, TensorFile, TensorWriter};

use super::diffusion::Schedule;
use super::model::{Config, Layout};

/// The format tag in the metadata.
pub const FORMAT: &str = "spectralflow-denoiser-1";

/// Errors reading or writing a model file: a [`TensorError`] naming the file and, where one is
/// at fault, the tensor.
pub type WeightsError = TensorError;

/// Per-entry statistics that map data to the model's units: `x_norm = (x − mean)/std`.
#[derive(Clone, Debug, PartialEq)]
pub struct Normalization {
    /// Offsets `ΔĈ_t = Ĉ_t − Ĉ_0`, per (k, xyz): `[k·3]` each.
    pub delta_mean: Vec<f64>,
    pub delta_std: Vec<f64>,
    /// First-frame coefficients `Ĉ_0`, per (k, xyz).
    pub c0_mean: Vec<f64>,
    pub c0_std: Vec<f64>,
    /// Shape features, per channel `[C]`.
    pub feature_mean: Vec<f64>,
    pub feature_std: Vec<f64>,
}

impl Normalization {
    /// The identity map for a config (tests, synthetic data).
    pub fn identity(c: &Config) -> Self {
        Self {
            delta_mean: vec![0.0; c.k * 3],
            delta_std: vec![1.0; c.k * 3],
            c0_mean: vec![0.0; c.k * 3],
            c0_std: vec![1.0; c.k * 3],
            feature_mean: vec![0.0; c.feature_dim],
            feature_std: vec![1.0; c.feature_dim],
        }
    }
    /// Normalizes `[.., k·3]` offsets in place.
    pub fn norm_delta(&self, x: &mut [f64]) {
        norm(x, &self.delta_mean, &self.delta_std)
    }
    pub fn denorm_delta(&self, x: &mut [f64]) {
        for (i, v) in x.iter_mut().enumerate() {
            let j = i % self.delta_mean.len();
            *v = *v * self.delta_std[j] + self.delta_mean[j];
        }
    }
    pub fn norm_c0(&self, x: &mut [f64]) {
        norm(x, &self.c0_mean, &self.c0_std)
    }
    /// The per-sample condition vectors of `n` samples (`Inputs::c0`, `[n, 1 + H, k, 3]`):
    /// each first frame (`firsts`, `[n, k·3]`) normalized as `Ĉ_0`, then its motion history
    /// (`history`, `[n, H·k·3]`, offsets from that frame; empty: none) normalized as offsets.
    pub fn condition(&self, firsts: &[f64], history: &[f64], n: usize) -> Vec<f64> {
        let m = self.c0_mean.len();
        assert!(
            firsts.len() == n * m && history.len() % n.max(1) == 0,
            "condition: firsts [n, k·3], history [n, H·k·3]"
        );
        let hw = history.len() / n.max(1);
        let mut out = Vec::with_capacity(firsts.len() + history.len());
        for s in 0..n {
            let mut c = firsts[s * m..(s + 1) * m].to_vec();
            self.norm_c0(&mut c);
            let mut h = history[s * hw..(s + 1) * hw].to_vec();
            self.norm_delta(&mut h);
            out.extend(c);
            out.extend(h);
        }
        out
    }
    pub fn norm_feature(&self, x: &mut [f64]) {
        if !self.feature_mean.is_empty() {
            norm(x, &self.feature_mean, &self.feature_std)
        }
    }
}

fn norm(x: &mut [f64], m: &[f64], s: &[f64]) {
    for (i, v) in x.iter_mut().enumerate() {
        let j = i % m.len();
        *v = (*v - m[j]) / s[j];
    }
}

/// A trained denoiser with everything needed to use it.
#[derive(Clone, Debug)]
pub struct Model {
    pub layout: Layout,
    pub params: Vec<f64>,
    pub norm: Normalization,
    /// Action labels, in embedding order.
    pub labels: Vec<String>,
    /// Fingerprint of the template the training data was aligned to.
    pub template_fingerprint: String,
    pub schedule: Schedule,
    /// Free-form training information (JSON), stored as the `training` metadata entry.
    pub training: serde_json::Value,
    /// How the training data's meshes were aligned, so every mesh this model animates is
    /// aligned the same way (`alignment` metadata; [`AlignRecipe::LEGACY`] for older files).
    pub alignment: AlignRecipe,
}

const NORM_TENSORS: [&str; 6] = [
    "norm.delta_mean",
    "norm.delta_std",
    "norm.c0_mean",
    "norm.c0_std",
    "norm.feature_mean",
    "norm.feature_std",
];

impl Model {
    /// Writes the model atomically; `f16` stores the parameters as half floats (normalization
    /// stays f32).
    pub fn save(&self, path: &Path, f16: bool) -> Result<(), WeightsError> {
        let mut w = TensorWriter::new();
        for (name, shape, off) in &self.layout.tensors {
            let n: usize = shape.iter().product();
            let v = &self.params[*off..off + n];
            if f16 {
                w.f16(name, shape, v);
            } else {
                w.f32(name, shape, v);
            }
        }
        let n = &self.norm;
        for (name, v) in NORM_TENSORS.iter().zip([
            &n.delta_mean,
            &n.delta_std,
            &n.c0_mean,
            &n.c0_std,
            &n.feature_mean,
            &n.feature_std,
        ]) {
            w.f32(name, &[v.len()], v);
        }
        let s = &self.schedule;
        let schedule = serde_json::json!({"kind": "linear", "steps": s.steps(), "beta_start": s.beta[0], "beta_end": *s.beta.last().unwrap()});
        w.meta("format", FORMAT)
            .meta(
                "config",
                serde_json::to_string(&self.layout.config).unwrap(),
            )
            .meta("vocabulary", serde_json::to_string(&self.labels).unwrap())
            .meta("template_fingerprint", self.template_fingerprint.clone())
            .meta("schedule", schedule.to_string())
            .meta("training", self.training.to_string())
            .meta("alignment", self.alignment.to_json());
        w.write(path)
    }

    /// Reads a model file, checking every tensor against the stored config.
    pub fn load(path: &Path) -> Result<Self, WeightsError> {
        Self::from_file(&TensorFile::open(path)?)
    }

    /// As [`Model::load`], from bytes in memory (`path` names them in errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, WeightsError> {
        Self::from_file(&TensorFile::from_bytes(path, bytes)?)
    }

    fn from_file(file: &TensorFile) -> Result<Self, WeightsError> {
        let fail = |what: String| file.error(what);
        let get = |k: &str| file.require_meta(k);
        file.check_format(FORMAT)?;
        let config: Config = serde_json::from_str(get("config")?)
            .map_err(|e| fail(format!("bad `config` metadata: {e}")))?;
        // Sizes bounded by what the file can hold before anything is allocated from them.
        let floats = file.byte_len() / 2;
        let tensors = file.len();
        for (name, v) in [
            ("k", config.k),
            ("frames", config.frames),
            ("coef_dim", config.coef_dim),
            ("heads", config.heads),
            ("mlp_ratio", config.mlp_ratio),
            ("feature_dim", config.feature_dim),
            ("actions", config.actions),
        ] {
            if v > floats {
                return Err(fail(format!(
                    "config: {name} = {v} is more than the file's {} bytes can hold",
                    file.byte_len()
                )));
            }
        }
        if config.layers > tensors {
            return Err(fail(format!(
                "config: {} layers, but the file holds {tensors} tensors",
                config.layers
            )));
        }
        let width = config.k.checked_mul(config.coef_dim).filter(|&w| {
            w.checked_mul(w.max(config.mlp_ratio.saturating_mul(w)))
                .is_some_and(|x| x <= floats)
        });
        if width.is_none() {
            return Err(fail(format!("config: a token width k·d = {}·{} (MLP ratio {}) whose matrices the file's {} bytes cannot hold", config.k, config.coef_dim, config.mlp_ratio, file.byte_len())));
        }
        config
            .validate()
            .map_err(|e| fail(format!("config: {e}")))?;
        let labels: Vec<String> = serde_json::from_str(get("vocabulary")?)
            .map_err(|e| fail(format!("bad `vocabulary` metadata: {e}")))?;
        if labels.len() != config.actions {
            return Err(fail(format!(
                "vocabulary has {} labels, the config {} actions",
                labels.len(),
                config.actions
            )));
        }
        let sched: serde_json::Value = serde_json::from_str(get("schedule")?)
            .map_err(|e| fail(format!("bad `schedule` metadata: {e}")))?;
        let schedule = match (
            sched["kind"].as_str(),
            sched["steps"].as_u64(),
            sched["beta_start"].as_f64(),
            sched["beta_end"].as_f64(),
        ) {
            (Some("linear"), Some(n), Some(a), Some(b))
                if (2..=crate::util::limits::MAX_SCHEDULE_STEPS).contains(&n)
                    && a.is_finite()
                    && b.is_finite()
                    && 0.0 < a
                    && a <= b
                    && b < 1.0 =>
            {
                Schedule::linear(n as usize, a, b)
            }
            _ => return Err(fail(format!("unsupported `schedule` metadata {sched}"))),
        };
        let layout = Layout::new(&config);
        if layout.len > floats {
            return Err(fail(format!(
                "config: {} parameters, more than the file's {} bytes can hold",
                layout.len,
                file.byte_len()
            )));
        }
        let read = |name: &str, shape: &[usize]| {
            file.tensor_shaped(name, shape, &[Dtype::F32, Dtype::F16], "the config expects")
        };
        let mut params = vec![0.0; layout.len];
        for (name, shape, off) in &layout.tensors {
            let v = read(name, shape)?;
            params[*off..off + v.len()].copy_from_slice(&v);
        }
        let kk = config.k * 3;
        let fd = if config.shape_feature {
            config.feature_dim
        } else {
            0
        };
        let shapes = [kk, kk, kk, kk, fd, fd];
        let mut nv: Vec<Vec<f64>> = Vec::new();
        for (i, (name, n)) in NORM_TENSORS.iter().zip(shapes).enumerate() {
            if i >= 4 && !config.shape_feature {
                // Without cross-attention the feature statistics are unused (older files kept them).
                nv.push(Vec::new());
                continue;
            }
            nv.push(read(name, &[n])?);
        }
        let known: std::collections::HashSet<&str> = layout
            .tensors
            .iter()
            .map(|t| t.0.as_str())
            .chain(NORM_TENSORS)
            .collect();
        if let Some(extra) = file.names().into_iter().find(|n| !known.contains(&n[..])) {
            return Err(fail(format!("unexpected tensor `{extra}` for this config (a checkpoint of another architecture?)")));
        }
        for s in [1usize, 3, 5] {
            if nv[s].iter().any(|&x| x <= 0.0) {
                return Err(fail(format!(
                    "normalization `{}` has a non-positive entry",
                    NORM_TENSORS[s]
                )));
            }
        }
        let mut it = nv.into_iter();
        let norm = Normalization {
            delta_mean: it.next().unwrap(),
            delta_std: it.next().unwrap(),
            c0_mean: it.next().unwrap(),
            c0_std: it.next().unwrap(),
            feature_mean: it.next().unwrap(),
            feature_std: it.next().unwrap(),
        };
        let training = (file.meta("training"))
            .and_then(|s| serde_json::from_str(s).ok())
            .unwrap_or(serde_json::Value::Null);
        let alignment = match file.meta("alignment") {
            None => AlignRecipe::LEGACY,
            Some(s) => AlignRecipe::from_json(s).map_err(fail)?,
        };
        Ok(Self {
            layout,
            params,
            norm,
            labels,
            template_fingerprint: get("template_fingerprint")?.to_string(),
            schedule,
            training,
            alignment,
        })
    }

    pub fn config(&self) -> &Config {
        &self.layout.config
    }

    /// The index of an action label (case-insensitive), or `None`.
    pub fn action_index(&self, label: &str) -> Option<usize> {
        self.labels
            .iter()
            .position(|l| l.eq_ignore_ascii_case(label))
    }
}
