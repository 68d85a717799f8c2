//! `spectralflow sample --model MODEL --mesh MESH --action ACTION [--frames 25] [--steps 50]
//! [--sampler ddim|ddpm] [--eta 0] [--guidance S] [--samples N] [--seed S]
//! [--features PATH.pth|wks] [--out FILE.safetensors] [--json]`
//!
//! The mesh is prepared exactly as the data set builder prepares a rest mesh (weld, normalize,
//! L and M, the k-basis aligned to the built-in template, Eq. 3 reconstruction in the template's
//! frame): its coefficients are `Ĉ_0` and its alignment gives the shape feature `f`. The
//! denoiser then draws `ΔĈ` for the action; the output holds `delta` `[N, F, k, 3]`
//! (de-normalized `ΔĈ_t`), `coefficients` `[N, F, k, 3]` (`Ĉ_t = Ĉ_0 + ΔĈ_t`) and `c0`
//! `[k, 3]`. Decoding them to meshes is `spectralflow animate`'s job.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::ValueEnum;
use safetensors::tensor::{Dtype, TensorView};
use serde_json::json;

use super::align::descriptor_from_arg;
use super::progress::Progress;
use super::CliError;
use crate::align::cache::CachedAlignment;
use crate::align::{AlignError, AlignOptions, Descriptor, Template};
use crate::data::dataset::{fingerprint, prepare, prepare_with, BuildOptions, Prepared};
use crate::denoiser::diffusion::sample_f32;
use crate::denoiser::rng::Rng;
use crate::denoiser::{Conditions, Model, Sampler};
use crate::gpu::backend::{Backend, Preference};
use crate::mesh::{Mesh, WeldOptions};

pub use crate::denoiser::diffusion::{condition_on_shape, FeatureUse, ShapeFeature as ShapeFeatureArg};

#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum SamplerArg {
    Ddim,
    Ddpm,
}

/// How motions are drawn (`sample`, `animate`, `eval`, `eval-mesh`): the sampler, its steps
/// and η, guidance, the seed and anchoring.
#[derive(clap::Args, Debug)]
pub struct SamplerArgs {
    /// DDIM steps (ignored by ddpm, which takes all of the schedule's).
    #[arg(long, default_value_t = 50)]
    pub steps: usize,
    #[arg(long, value_enum, default_value_t = SamplerArg::Ddim)]
    pub sampler: SamplerArg,
    /// DDIM η (1: DDPM-like variance, the default; 0: deterministic, which drifted off the
    /// data with the first, ε-predicting model; the x₀ model samples the same either way).
    #[arg(long, default_value_t = 1.0)]
    pub eta: f64,
    /// Classifier-free guidance scale (1: conditional only, the default — with the first model
    /// 2 raised the held-out vertex error from 0.17 to 0.23; 0: unconditional).
    #[arg(long, default_value_t = 1.0)]
    pub guidance: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Keep the network's own first frame instead of re-referencing the motion to the given
    /// shape (`ΔĈ_t − ΔĈ_0`; see `denoiser::diffusion::anchor_first_frame`).
    #[arg(long)]
    pub no_anchor: bool,
    /// The shape feature the denoiser is conditioned on: the mesh's own (`own`), or the
    /// training mean (`mean`: no shape conditioning; spot's own makes the shipped model diverge).
    #[arg(long, value_enum, default_value_t = ShapeFeatureArg::Own)]
    pub shape_feature: ShapeFeatureArg,
    /// Restore the first frame's isometry in every generated frame with this weight μ on staying
    /// near the sample (`reconstruct::isometry`; 0: off), then smooth in time. With the default
    /// ARAP kind μ is the weakest weight tried: it is lowered tenfold while the motion's mean
    /// ARAP energy stays above `--isometry-target` (README, "The motion diagnosis").
    #[arg(long, default_value_t = 10.0)]
    pub isometry: f64,
    /// The ARAP kind's bound on a motion's mean ARAP energy (0: μ fixed). 0.06 is twice the real
    /// run's and jump's in the training data (0.031); against 0.02, 0.04 and 0.08 it keeps ARAP
    /// within 2.1× of the real motion's on the held-out animals at the best in-distribution
    /// recognition and FID (README "The motion diagnosis").
    #[arg(long, default_value_t = 0.06)]
    pub isometry_target: f64,
    /// The energy `--isometry` restores: the ARAP energy on every edge of the mesh (`arap`), or
    /// the lengths of 768 sampled edges (`edge-lengths`, the restoration before session 13;
    /// its μ was 0.01).
    #[arg(long, value_enum, default_value_t = crate::reconstruct::isometry::IsometryKind::Arap)]
    pub isometry_kind: crate::reconstruct::isometry::IsometryKind,
}

impl SamplerArgs {
    /// The restoration asked for, if any.
    pub fn isometry(&self) -> Option<crate::reconstruct::isometry::IsometryOptions> {
        (self.isometry > 0.0).then(|| crate::reconstruct::isometry::IsometryOptions { mu: self.isometry, target: self.isometry_target, kind: self.isometry_kind, ..Default::default() })
    }
}

/// Restores the first frame's isometry (as `opts.kind` says) in each of the `samples` motions of
/// `delta` (`[samples, T, k, 3]`, offsets from `prep.c_star`) on `mesh`; returns the mean report
/// (and the smallest μ the ARAP kind ended with).
pub(crate) fn restore_isometry(prep: &Prepared, mesh: &Mesh, delta: &mut [f64], samples: usize, opts: Option<crate::reconstruct::isometry::IsometryOptions>) -> Option<crate::reconstruct::isometry::IsometryReport> {
    use crate::reconstruct::isometry::{restore_edge_lengths, ArapRestoration, IsometryKind, IsometryReport};
    use rayon::prelude::*;
    let opts = opts?;
    let basis = prep.alignment.aligned.as_ref();
    let k = basis.ncols();
    let c0: Vec<f64> = (0..k).flat_map(|r| (0..3).map(move |c| (r, c))).map(|(r, c)| prep.c_star[(r, c)]).collect();
    let per = delta.len() / samples.max(1);
    let reports: Vec<IsometryReport> = match opts.kind {
        IsometryKind::EdgeLengths => {
            let rows = crate::data::dataset::edge_rows(&mesh.faces, basis);
            delta.par_chunks_exact_mut(per).map(|d| restore_edge_lengths(rows.as_ref(), prep.gram.as_ref(), &c0, d, &opts)).collect()
        }
        IsometryKind::Arap => {
            let arap = ArapRestoration::new(basis, &mesh.faces, prep.gram.as_ref(), &c0);
            delta.par_chunks_exact_mut(per).map(|d| arap.restore(&c0, d, &opts)).collect()
        }
    };
    let n = reports.len().max(1) as f64;
    Some(IsometryReport {
        before: reports.iter().map(|r| r.before).sum::<f64>() / n,
        after: reports.iter().map(|r| r.after).sum::<f64>() / n,
        mu: reports.iter().filter_map(|r| r.mu).reduce(f64::min),
    })
}

impl SamplerArgs {
    /// The sampler, after checking the options.
    pub(crate) fn sampler(&self) -> Result<Sampler, CliError> {
        if !(self.guidance.is_finite() && self.eta.is_finite() && self.eta >= 0.0) || self.steps == 0 {
            return Err(CliError::Usage("--guidance must be finite, --eta ≥ 0, --steps ≥ 1".into()));
        }
        if !(self.isometry.is_finite() && self.isometry >= 0.0 && self.isometry_target.is_finite() && self.isometry_target >= 0.0) {
            return Err(CliError::Usage(format!("--isometry {} and --isometry-target {}: both must be finite and ≥ 0", self.isometry, self.isometry_target)));
        }
        Ok(match self.sampler {
            SamplerArg::Ddim => Sampler::Ddim { steps: self.steps, eta: self.eta },
            SamplerArg::Ddpm => Sampler::Ddpm,
        })
    }
}

/// What `sample` and `animate` share: the model, the action and how to sample.
#[derive(clap::Args, Debug)]
pub struct SamplingArgs {
    /// Trained denoiser (`spectralflow train`; default model: assets/denoiser.safetensors).
    #[arg(long, default_value = "assets/denoiser.safetensors")]
    pub model: PathBuf,
    /// Action label (one of the model's vocabulary).
    #[arg(long)]
    pub action: String,
    /// Frames to output (default: two windows for a looping action, 49 frames for a 25-frame
    /// model; one window for a one-shot action). Up to the
    /// model's window from one draw; more chain windows, each drawn from the last frame of the
    /// one before (at most `denoiser::diffusion::MAX_FRAMES`).
    #[arg(long)]
    pub frames: Option<usize>,
    #[command(flatten)]
    pub draw: SamplerArgs,
    /// Descriptors for the alignment (as `align`; must be what the training data used).
    #[arg(long)]
    pub features: Option<String>,
    /// Run on the CPU reference even when a GPU adapter exists.
    #[arg(long, conflicts_with = "gpu")]
    pub cpu: bool,
    /// Sample on the wgpu adapter even when it is a software one (lavapipe: about 30× slower
    /// than the CPU reference here); by default the sampler runs on a hardware GPU or the CPU.
    #[arg(long)]
    pub gpu: bool,
    /// On the GPU, store the denoiser's weight matrices as f16 (half the bytes read per step;
    /// arithmetic stays f32; exact for a model trained with `--f16`).
    #[arg(long)]
    pub f16_weights: bool,
}

/// Windows a looping action's motion spans when `--frames` is not given (a one-shot action's:
/// one): the first, from the rest pose, moves into the action (a still rest pose gives the
/// model no phase to go on); the second carries its cycle on (README, "Rollouts"). Two, not more: on bodies the model never saw, distortion gathers and the motion
/// fades from the third window on.
pub const DEFAULT_WINDOWS: usize = 2;

impl SamplingArgs {
    /// Loads the model and checks the options against it: the model, the action's index and
    /// the frame count.
    pub(crate) fn load(&self) -> Result<(Model, usize, usize), CliError> {
        let model = super::load_model(&self.model)?;
        let cfg = model.config();
        let action = model.action_index(&self.action).ok_or_else(|| CliError::Usage(format!("unknown action `{}`: {} knows {}", self.action, self.model.display(), model.labels.join(", "))))?;
        // Default: two windows of a looping action; one window of a one-shot one (it would only
        // hold its last pose after it).
        let windows = if crate::data::actions::is_cyclic(&model.labels[action]) { DEFAULT_WINDOWS } else { 1 };
        let frames = self.frames.unwrap_or(crate::denoiser::diffusion::rollout_frames(windows - 1, cfg.frames));
        if frames > cfg.frames && cfg.frames < 2 {
            return Err(CliError::Usage(format!("--frames {frames}: this model draws {} frame per window and cannot chain windows", cfg.frames)));
        }
        if frames == 0 || frames > crate::denoiser::diffusion::MAX_FRAMES {
            return Err(CliError::Usage(format!("--frames {frames}: expected 1 to {} (the model draws {} frames per window; longer motions chain windows)", crate::denoiser::diffusion::MAX_FRAMES, cfg.frames)));
        }
        self.draw.sampler()?;
        Ok((model, action, frames))
    }

    pub(crate) fn storage(&self) -> crate::gpu::denoiser::WeightStorage {
        if self.f16_weights {
            crate::gpu::denoiser::WeightStorage::F16
        } else {
            crate::gpu::denoiser::WeightStorage::F32
        }
    }

    /// The sampler (the options were checked by [`SamplingArgs::load`]).
    pub(crate) fn sampler(&self) -> Result<Sampler, CliError> {
        self.draw.sampler()
    }
}

#[derive(clap::Args, Debug)]
pub struct SampleArgs {
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// The static mesh to animate.
    #[arg(long)]
    pub mesh: PathBuf,
    /// Samples to draw.
    #[arg(long, default_value_t = 1)]
    pub samples: usize,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &SampleArgs) -> Result<(), CliError> {
    let t0 = Instant::now();
    let a = &args.sampling;
    let progress = Progress::new(args.json);
    progress.stage(&format!("loading {}", a.model.display()));
    let (model, action, frames) = a.load()?;
    let cfg = model.config().clone();
    if args.samples == 0 {
        return Err(CliError::Usage("--samples must be ≥ 1".into()));
    }
    let descriptor = descriptor_from_arg(a.features.as_deref())?;
    progress.stage(&format!("preparing {}", args.mesh.display()));
    let (_, mesh) = Mesh::load(&args.mesh, &WeldOptions::default())?;
    let prep = prepare_for_model(&model, &a.model, &args.mesh, &mesh, Some(&descriptor), None, &progress)?;
    let sampler = a.sampler()?;
    let n = args.samples;
    let ts = Instant::now();
    let backend = backend(a.cpu, a.gpu, args.json)?;
    let device = sampling_device(&backend, a.gpu, args.json);
    let (c0, mut delta, feature_use) = generate(&model, &prep, action, frames, sampler, a.draw.guidance, n, a.draw.seed, !a.draw.no_anchor, a.draw.shape_feature, device.map(|g| (g, a.storage())), &progress)?;
    let isometry = restore_isometry(&prep, &mesh, &mut delta, n, a.draw.isometry());
    let k = cfg.k;
    let seconds_sampling = ts.elapsed().as_secs_f64();
    let coeffs: Vec<f64> = delta.iter().enumerate().map(|(i, d)| d + c0[i % (k * 3)]).collect();
    let bytes = |v: &[f64]| -> Vec<u8> { v.iter().flat_map(|x| (*x as f32).to_le_bytes()).collect() };
    let (bd, bc, b0) = (bytes(&delta), bytes(&coeffs), bytes(&c0));
    let tensors = vec![
        ("delta", TensorView::new(Dtype::F32, vec![n, frames, k, 3], &bd).unwrap()),
        ("coefficients", TensorView::new(Dtype::F32, vec![n, frames, k, 3], &bc).unwrap()),
        ("c0", TensorView::new(Dtype::F32, vec![k, 3], &b0).unwrap()),
    ];
    let meta: HashMap<String, String> = [
        ("format", "spectralflow-motion-1".to_string()),
        ("model", a.model.display().to_string()),
        ("mesh", args.mesh.display().to_string()),
        ("action", model.labels[action].clone()),
        ("sampler", format!("{sampler:?}")),
        ("guidance", a.draw.guidance.to_string()),
        ("seed", a.draw.seed.to_string()),
        ("template_fingerprint", model.template_fingerprint.clone()),
        ("orientation", serde_json::to_string(&json!({"rotation": prep.alignment.orientation.rotation, "scale": prep.alignment.orientation.scale, "translation": prep.alignment.orientation.translation})).unwrap()),
    ]
    .into_iter()
    .map(|(x, y)| (x.to_string(), y))
    .collect();
    let out = safetensors::tensor::serialize(tensors, Some(meta)).map_err(|e| CliError::Usage(e.to_string()))?;
    crate::util::write::write_atomic(&args.out, |w| w.write_all(&out)).map_err(|source| CliError::Write { path: args.out.clone(), source })?;
    progress.finish();
    // Motion size: RMS of ΔĈ per frame, in the template's units (coefficients).
    let rms = (delta.iter().map(|d| d * d).sum::<f64>() / delta.len() as f64).sqrt();
    let report = json!({
        "out": args.out.display().to_string(), "sampler_device": device.map(|g| g.adapter.clone()).unwrap_or_else(|| "cpu".into()), "action": model.labels[action], "samples": n, "frames": frames, "k": k,
        "sampler": format!("{sampler:?}"), "guidance": a.draw.guidance, "seed": a.draw.seed,
        "condition_number": prep.alignment.condition_number, "delta_rms": rms, "shape_feature": feature_use, "isometry": isometry,
        "seconds_sampling": seconds_sampling, "seconds_total": t0.elapsed().as_secs_f64(),
    });
    if args.json {
        println!("{report}");
    } else {
        println!("{n} sample(s) of `{}`, {frames} frames × k {k}: ΔĈ rms {rms:.4}; sampling {seconds_sampling:.2} s, total {:.2} s → {}", model.labels[action], t0.elapsed().as_secs_f64(), args.out.display());
    }
    Ok(())
}

/// The model's template, rebuilt and checked against the fingerprint the model was trained
/// with.
pub(crate) fn model_template(model: &Model, model_path: &Path) -> Result<Mesh, CliError> {
    let tmesh = crate::mesh::template::quadruped_mesh();
    if !model.template_fingerprint.is_empty() && fingerprint(&tmesh) != model.template_fingerprint {
        return Err(CliError::Usage(format!("{}: trained on a template with fingerprint {}, the built-in template is {}", model_path.display(), model.template_fingerprint, fingerprint(&tmesh))));
    }
    Ok(tmesh)
}

/// The data set builder's defaults at `k` eigenpairs: how training meshes were prepared.
pub(crate) fn build_options(k: usize) -> BuildOptions {
    BuildOptions { k, align: AlignOptions { k, ..Default::default() }, ..Default::default() }
}

/// The template's side of the alignment (its descriptors and basis) for `opts`.
pub(crate) fn build_template(tmesh: Mesh, descriptor: &Descriptor, opts: &BuildOptions) -> Result<Template, CliError> {
    Template::build(tmesh, descriptor, &opts.align).map_err(|source| CliError::Align { path: "built-in template".into(), source })
}

/// Prepares `mesh` (loaded from `path`) as the model's training data was prepared: the cached
/// alignment when `cache` holds one for this very mesh, else the template's descriptors with
/// `descriptor` (an error when there is none).
pub(crate) fn prepare_for_model(model: &Model, model_path: &Path, path: &Path, mesh: &Mesh, descriptor: Option<&Descriptor>, cache: Option<&CachedAlignment>, progress: &Progress) -> Result<Prepared, CliError> {
    let cfg = model.config();
    let opts = build_options(cfg.k);
    let tmesh = model_template(model, model_path)?;
    let fp = fingerprint(mesh);
    let prep = match cache.filter(|c| c.fingerprint == fp) {
        Some(c) => prepare_with(mesh, &opts, |_, basis| c.alignment(basis).map_err(AlignError::Cached)),
        None => {
            let descriptor = descriptor.ok_or_else(|| CliError::Usage(format!("{}: no stored alignment for this mesh and no correspondence network (see --features)", path.display())))?;
            progress.stage("template descriptors");
            let t = std::time::Instant::now();
            let template = build_template(tmesh, descriptor, &opts)?;
            let seconds_template = t.elapsed().as_secs_f64();
            progress.stage(&format!("aligning {}", path.display()));
            // The template's side counts as alignment time.
            prepare(mesh, &template, descriptor, &opts).map(|mut p| {
                p.seconds_align += seconds_template;
                p
            })
        }
    }
    .map_err(|e| CliError::Usage(e.at(path).to_string()))?;
    let f = &prep.alignment.shape_feature;
    if cfg.shape_feature && f.ncols() != cfg.feature_dim {
        return Err(CliError::Usage(format!("the shape feature has {} channels, the model expects {} (other --features than the training data?)", f.ncols(), cfg.feature_dim)));
    }
    Ok(prep)
}

/// Draws `samples` motions of `frames` frames for a prepared mesh (past the model's window a
/// looping action chains windows, a one-shot one holds its last frame: [`DEFAULT_WINDOWS`],
/// `denoiser::diffusion::rollout`): returns `Ĉ_0` (`[k·3]`) and
/// the de-normalized `ΔĈ` (`[samples, frames, k, 3]`). With `gpu`, the whole loop runs there
/// (`gpu::sampler`, the same noise stream for the same seed); otherwise the CPU reference.
#[allow(clippy::too_many_arguments)]
pub(crate) fn generate(model: &Model, prep: &Prepared, action: usize, frames: usize, sampler: Sampler, guidance: f64, samples: usize, seed: u64, anchor: bool, shape_feature: ShapeFeatureArg, gpu: Option<(&crate::gpu::Gpu, crate::gpu::denoiser::WeightStorage)>, progress: &Progress) -> Result<(Vec<f64>, Vec<f64>, FeatureUse), CliError> {
    let cfg = model.config();
    let k = cfg.k;
    let c0: Vec<f64> = (0..k).flat_map(|r| (0..3).map(move |c| (r, c))).map(|(r, c)| prep.c_star[(r, c)]).collect();
    let f = &prep.alignment.shape_feature;
    let feature: Vec<f64> = if cfg.shape_feature { (0..k).flat_map(|r| (0..f.ncols()).map(move |c| (r, c))).map(|(r, c)| f[(r, c)]).collect() } else { Vec::new() };
    let n = samples;
    let mut fnorm = feature.clone();
    model.norm.norm_feature(&mut fnorm);
    let used = condition_on_shape(&mut fnorm, cfg.shape_feature, shape_feature);
    let window = cfg.frames;
    let m = k * 3;
    let den = match gpu {
        Some((g, storage)) => Some(crate::gpu::denoiser::GpuDenoiser::with_storage(g, &model.layout, &model.params, storage)?),
        None => None,
    };
    let on = gpu.map(|(g, _)| format!(" on {}", g.adapter)).unwrap_or_default();
    // Looping actions chain windows; one-shot ones hold their last frame past the first window.
    let drawn = if crate::data::actions::is_cyclic(&model.labels[action]) { frames } else { frames.min(window) };
    let windows = crate::denoiser::diffusion::rollout_windows(drawn, window);
    // One window for every sample, each from its own first frame (`c0s`, `[n, k·3]`, not
    // normalized): the de-normalized ΔĈ relative to that frame.
    let draw = |w: usize, c0s: &[f64], seed: u64| -> Result<Vec<f64>, CliError> {
        let part = if windows > 1 { format!(", window {} of {windows}", w + 1) } else { String::new() };
        progress.stage(&format!("sampling {n} × {frames} frames ({sampler:?}, guidance {guidance}){on}{part}"));
        let mut c0n = c0s.to_vec();
        for s in 0..n {
            model.norm.norm_c0(&mut c0n[s * m..(s + 1) * m]);
        }
        let cond = Conditions { c0: c0n, action: vec![action; n], feature: fnorm.repeat(n) };
        let mut x: Vec<f64> = match (gpu, &den) {
            (Some((g, _)), Some(den)) => crate::gpu::sampler::sample(g, den, &model.schedule, &cond, sampler, guidance, seed, &mut |f| progress.fraction(f))?.into_iter().map(|v| v as f64).collect(),
            _ => {
                let mut rng = Rng::new(seed);
                sample_f32(&model.layout, &model.params, &model.schedule, &cond, sampler, guidance, &mut rng, &mut |f| progress.fraction(f))
            }
        };
        model.norm.denorm_delta(&mut x);
        if anchor {
            crate::denoiser::diffusion::anchor_first_frame(&mut x, window, m);
        }
        Ok(x)
    };
    let mut delta = crate::denoiser::diffusion::rollout(&c0.repeat(n), n, drawn, window, seed, draw)?;
    if drawn < frames {
        delta = crate::denoiser::diffusion::hold_last(&delta, n, drawn, frames, m);
    }
    if delta.iter().any(|v| !v.is_finite()) {
        return Err(CliError::Usage("the sampler produced non-finite values (a broken model file?)".into()));
    }
    Ok((c0, delta, used))
}

/// The device the command's GPU work runs on: none with `--cpu`; with `--gpu` the wgpu adapter
/// (an error without one); by default the adapter if there is one. Says which on stderr
/// unless `quiet`.
pub(crate) fn backend(cpu: bool, gpu: bool, quiet: bool) -> Result<Backend, CliError> {
    let pref = if cpu {
        Preference::Cpu
    } else if gpu {
        Preference::Gpu
    } else {
        Preference::Auto
    };
    Ok(Backend::choose(pref, quiet)?)
}

/// Where the sampler runs on `backend`: a hardware adapter, or any adapter with `--gpu`;
/// otherwise the CPU (a software adapter such as lavapipe is correct but slower than the CPU
/// reference). Says which on stderr unless `quiet`.
pub(crate) fn sampling_device(backend: &Backend, gpu: bool, quiet: bool) -> Option<&crate::gpu::Gpu> {
    match backend {
        Backend::Gpu(g) if gpu || !g.software => {
            if !quiet {
                eprintln!("sampler: GPU, {}", g.adapter);
            }
            Some(g.as_ref())
        }
        Backend::Gpu(g) => {
            if !quiet {
                eprintln!("sampler: CPU ({} is a software adapter; --gpu to use it)", g.adapter);
            }
            None
        }
        Backend::Cpu => None,
    }
}
