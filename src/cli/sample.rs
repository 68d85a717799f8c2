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

use std::path::PathBuf;
use std::time::Instant;

use crate::util::tensors::TensorWriter;
use clap::ValueEnum;
use serde_json::json;

use super::progress::Progress;
use super::CliError;
use crate::denoiser::Sampler;
use crate::gpu::backend::{Backend, Preference};
use crate::mesh::Mesh;
use crate::pipeline::{Animator, Chain, MotionRequest};

pub use crate::denoiser::diffusion::ShapeFeature as ShapeFeatureArg;

/// `animator` with the descriptors `features` names (`--features`) when no stored alignment
/// fits `mesh`.
pub(crate) fn with_descriptors(
    animator: Animator,
    mesh: &Mesh,
    features: Option<&str>,
) -> Result<Animator, CliError> {
    Ok(if animator.has_stored_alignment(mesh) {
        animator
    } else {
        animator.with_descriptor(crate::pipeline::descriptor(features)?)
    })
}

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
    /// Classifier-free guidance scale of every window (1: conditional only; 0: unconditional),
    /// unless `--rest-guidance` or `--rollout-guidance` says otherwise for theirs. Not given:
    /// 1 for a window drawn from a real frame (`eval`'s first: in distribution 1.5 raised the
    /// FID from 1.25× to 3.99× the real floor), 1.5 from a rest pose and in later windows.
    #[arg(long)]
    pub guidance: Option<f64>,
    /// The guidance scale of the first window, the one drawn from the mesh's rest pose
    /// (`sample`, `animate`, `eval-mesh`; default `--guidance`, else
    /// `pipeline::DEFAULT_REST_GUIDANCE`, 1.5: from the rest pose 1 lets the shipped model's
    /// walk fade on unseen bodies). `eval` starts from real first frames and does not use it.
    #[arg(long)]
    pub rest_guidance: Option<f64>,
    /// The guidance scale of each window after the first, drawn from the motion's own last
    /// frame (default `--guidance`, else `pipeline::DEFAULT_ROLLOUT_GUIDANCE`, 1.5: at 1 the
    /// shipped model's walk fades there on unseen bodies; docs/evaluation.md "Where windows join").
    #[arg(long)]
    pub rollout_guidance: Option<f64>,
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
    /// ARAP energy stays above `--isometry-target` (docs/evaluation.md, "The motion diagnosis").
    #[arg(long, default_value_t = 10.0)]
    pub isometry: f64,
    /// The ARAP kind's bound on a motion's mean ARAP energy (0: μ fixed). 0.03 is the real run's
    /// and jump's in the training data (0.031); with the shipped model O1 it keeps every farm
    /// file within 3× of its real motion's ARAP (0.06: the farm Horse 5.2×) at the same
    /// recognition, FID and RMSE (docs/method.md "The shipped model"; 0.06 was P4's).
    #[arg(long, default_value_t = 0.03)]
    pub isometry_target: f64,
    /// The ARAP kind's bound for a motion the model drew crumpled (0: `--isometry-target` for
    /// every motion): above `--isometry-onset` the bound falls inversely with the drawn energy,
    /// down to this (`IsometryOptions::bound_for`; docs/evaluation.md "Holding crumpled draws tighter").
    #[arg(long, default_value_t = 0.02)]
    pub isometry_strict: f64,
    /// The drawn ARAP energy above which the bound tightens toward `--isometry-strict`, for a
    /// motion whose condition lies in range (`--isometry-held-onset` for the others). 0.1 lets
    /// 97% of F3's in-distribution draws keep `--isometry-target`; 0.05 for every motion costs
    /// the shipped model's in-distribution FID 1.22× → 1.37× the real floor for nothing the
    /// held onset does not give (docs/evaluation.md "Holding crumpled draws tighter", "Holding bodies off
    /// the data tighter").
    #[arg(long, default_value_t = 0.1)]
    pub isometry_onset: f64,
    /// `--isometry-onset` for a motion whose condition `--condition-clamp` held in range (the
    /// body or its pose off the model's data): 0.05 holds every farm file within 3× of its
    /// real motion's ARAP, where 0.1 (the rule before session 22: one onset for every motion)
    /// leaves the Cow at 3.9× (docs/evaluation.md "Holding bodies off the data tighter").
    #[arg(long, default_value_t = 0.05)]
    pub isometry_held_onset: f64,
    /// The energy `--isometry` restores: the ARAP energy on every edge of the mesh (`arap`), or
    /// the lengths of 768 sampled edges (`edge-lengths`, the restoration before session 13;
    /// its μ was 0.01).
    #[arg(long, value_enum, default_value_t = crate::reconstruct::isometry::IsometryKind::Arap)]
    pub isometry_kind: crate::reconstruct::isometry::IsometryKind,
    /// Past the model's window: chain the windows as drawn and restore the whole motion at the
    /// end (`raw`), or start each window from the restored last frame of the one before
    /// (`restored`: less distortion from the rest pose, lower recognition; docs/evaluation.md "Rollouts").
    #[arg(long, value_enum, default_value_t = Chain::Raw)]
    pub chain: Chain,
    /// Past the model's window: ease each later window in over this many frames, so that its
    /// first step carries on the step before it and the jolt the model draws there is spread
    /// out (`denoiser::diffusion::ease_seam`; 0: joined as drawn; docs/evaluation.md "Where windows join").
    #[arg(long, default_value_t = crate::denoiser::diffusion::DEFAULT_SEAM_EASE)]
    pub seam_ease: usize,
    /// Past the model's window, for a gait (walk, run, swim, fly): the guidance scales a later
    /// window may be drawn at so that it keeps the pace of the window before it (within
    /// `--pace-tolerance`), tried from the rollout guidance on
    /// (`denoiser::diffusion::draw_at_pace`; docs/evaluation.md "Keeping the pace"). Default 1,1.5,2,2.5,
    /// unless `--guidance` or `--rollout-guidance` fixes the scale.
    #[arg(long, value_delimiter = ',', conflicts_with = "no_pace")]
    pub pace_scales: Option<Vec<f64>>,
    /// The factor within which a later window's pace counts as kept (≥ 1).
    #[arg(long, default_value_t = crate::denoiser::diffusion::DEFAULT_PACE_TOLERANCE)]
    pub pace_tolerance: f64,
    /// Draw every later window at the rollout guidance, whatever its pace.
    #[arg(long)]
    pub no_pace: bool,
    /// Hold each entry of the denoiser's normalized condition (the first frame's coefficients,
    /// in training standard deviations) within ±Z (0: as it is). Some bodies' rest coefficients
    /// lie 17–18 deviations out (the farm Sheep, the Pug) and the model's motion for them
    /// crumples (`denoiser::diffusion::clamp_condition`; docs/evaluation.md "Holding the condition in range").
    #[arg(long, default_value_t = crate::denoiser::diffusion::DEFAULT_CONDITION_CLAMP)]
    pub condition_clamp: f64,
}

impl SamplerArgs {
    /// The restoration asked for, if any.
    pub fn isometry(&self) -> Option<crate::reconstruct::isometry::IsometryOptions> {
        (self.isometry > 0.0).then(|| crate::reconstruct::isometry::IsometryOptions {
            mu: self.isometry,
            target: self.isometry_target,
            strict: self.isometry_strict,
            onset: self.isometry_onset,
            held_onset: self.isometry_held_onset,
            kind: self.isometry_kind,
            ..Default::default()
        })
    }

    /// The guidance of a window drawn from a real frame (`--guidance`, 1 when not given).
    pub fn guidance(&self) -> f64 {
        self.guidance.unwrap_or(1.0)
    }

    /// The guidance of the first window, drawn from the rest pose.
    pub fn rest_guidance(&self) -> f64 {
        self.rest_guidance
            .or(self.guidance)
            .unwrap_or(crate::pipeline::DEFAULT_REST_GUIDANCE)
    }

    /// The guidance of each window after the first.
    pub fn rollout_guidance(&self) -> f64 {
        self.rollout_guidance
            .or(self.guidance)
            .unwrap_or(crate::pipeline::DEFAULT_ROLLOUT_GUIDANCE)
    }

    /// The bound `--condition-clamp` asks for (`None`: 0, off).
    pub fn condition_clamp(&self) -> Option<f64> {
        (self.condition_clamp != 0.0).then_some(self.condition_clamp)
    }

    /// How later windows of a gait keep their pace: off with `--no-pace`, and by default when
    /// `--guidance` or `--rollout-guidance` fixes the scale and `--pace-scales` is not given.
    pub fn pace(&self) -> Option<crate::denoiser::diffusion::Pace> {
        let scales = match (
            &self.pace_scales,
            self.no_pace,
            self.guidance.or(self.rollout_guidance),
        ) {
            (_, true, _) => return None,
            (Some(s), _, _) => s.clone(),
            (None, _, Some(_)) => return None,
            (None, _, None) => crate::denoiser::diffusion::DEFAULT_PACE_SCALES.to_vec(),
        };
        Some(crate::denoiser::diffusion::Pace {
            scales,
            tolerance: self.pace_tolerance,
        })
    }

    /// The sampler the options name.
    pub fn sampler(&self) -> Sampler {
        match self.sampler {
            SamplerArg::Ddim => Sampler::Ddim {
                steps: self.steps,
                eta: self.eta,
            },
            SamplerArg::Ddpm => Sampler::Ddpm,
        }
    }

    /// The library's request for `action` with these options (`frames`: the count asked for),
    /// checked.
    pub fn request(
        &self,
        action: &str,
        frames: Option<usize>,
        samples: usize,
    ) -> Result<MotionRequest, CliError> {
        if !(self.isometry.is_finite() && self.isometry >= 0.0) {
            return Err(CliError::Usage(format!(
                "--isometry {}: expected a finite weight ≥ 0",
                self.isometry
            )));
        }
        let r = MotionRequest {
            action: action.to_string(),
            frames,
            samples,
            sampler: self.sampler(),
            guidance: self.guidance(),
            rest_guidance: Some(self.rest_guidance()),
            rollout_guidance: Some(self.rollout_guidance()),
            seed: self.seed,
            anchor: !self.no_anchor,
            shape_feature: self.shape_feature,
            isometry: self.isometry(),
            chain: self.chain,
            seam_ease: self.seam_ease,
            pace: self.pace(),
            condition_clamp: self.condition_clamp(),
        };
        r.check()?;
        Ok(r)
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
    /// Accept the mesh's eigenbasis when it did not converge instead of failing.
    #[arg(long)]
    pub best_effort: bool,
    /// On the GPU, store the denoiser's weight matrices as f16 (half the bytes read per step;
    /// arithmetic stays f32; exact for a model trained with `--f16`).
    #[arg(long)]
    pub f16_weights: bool,
}

impl SamplingArgs {
    /// `animator` with the descriptors of `--features` when no stored alignment fits `mesh`.
    pub(crate) fn descriptors_for(
        &self,
        animator: Animator,
        mesh: &Mesh,
    ) -> Result<Animator, CliError> {
        with_descriptors(
            animator.with_best_effort(self.best_effort),
            mesh,
            self.features.as_deref(),
        )
    }

    pub(crate) fn storage(&self) -> crate::gpu::denoiser::WeightStorage {
        if self.f16_weights {
            crate::gpu::denoiser::WeightStorage::F16
        } else {
            crate::gpu::denoiser::WeightStorage::F32
        }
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
    let request = a.draw.request(&a.action, a.frames, args.samples)?;
    progress.stage(&format!("loading {}", a.model.display()));
    // The model and the request are checked before the mesh is read.
    let animator = Animator::load(&a.model)?;
    animator.frames(animator.action(&a.action)?, a.frames)?;
    progress.stage(&format!("preparing {}", args.mesh.display()));
    let input = crate::pipeline::MeshInput::load(&args.mesh)?;
    let animator = a.descriptors_for(animator, &input.mesh)?;
    let prep = animator.prepare(&input.mesh, &args.mesh, &progress)?;
    let ts = Instant::now();
    let backend = backend(a.cpu, a.gpu, args.json)?;
    let device = sampling_device(&backend, a.gpu, a.storage(), args.json);
    let motion = animator.sample(&prep, &input.mesh, &request, device, &progress)?;
    let seconds_sampling = ts.elapsed().as_secs_f64();
    let (n, frames, k) = (motion.samples, motion.frames, motion.k);
    let (c0, delta) = (&motion.c0, &motion.delta);
    let coeffs: Vec<f64> = delta
        .iter()
        .enumerate()
        .map(|(i, d)| d + c0[i % (k * 3)])
        .collect();
    let sampler = request.sampler;
    let orientation = &prep.alignment.orientation;
    let orientation = json!({"rotation": orientation.rotation, "scale": orientation.scale, "translation": orientation.translation});
    TensorWriter::new()
        .f32("delta", &[n, frames, k, 3], delta)
        .f32("coefficients", &[n, frames, k, 3], &coeffs)
        .f32("c0", &[k, 3], c0)
        .meta("format", "spectralflow-motion-1")
        .meta("model", a.model.display().to_string())
        .meta("mesh", args.mesh.display().to_string())
        .meta("action", motion.action.clone())
        .meta("sampler", format!("{sampler:?}"))
        .meta("guidance", request.guidance.to_string())
        .meta("rest_guidance", request.rest_guidance().to_string())
        .meta("rollout_guidance", request.rollout_guidance().to_string())
        .meta("seam_ease", request.seam_ease.to_string())
        .meta("pace", serde_json::to_string(&request.pace).unwrap())
        .meta(
            "window_guidance",
            serde_json::to_string(&motion.window_guidance).unwrap(),
        )
        .meta(
            "condition_clamp",
            serde_json::to_string(&request.condition_clamp).unwrap(),
        )
        .meta("seed", a.draw.seed.to_string())
        .meta(
            "template_fingerprint",
            animator.model.template_fingerprint.clone(),
        )
        .meta("orientation", orientation.to_string())
        .write(&args.out)?;
    progress.finish();
    // Motion size: RMS of ΔĈ per frame, in the template's units (coefficients).
    let rms = (delta.iter().map(|d| d * d).sum::<f64>() / delta.len() as f64).sqrt();
    let report = json!({
        "out": args.out.display().to_string(), "sampler_device": motion.device, "action": motion.action, "samples": n, "frames": frames, "k": k,
        "sampler": format!("{sampler:?}"), "guidance": request.guidance, "rest_guidance": request.rest_guidance(), "rollout_guidance": request.rollout_guidance(), "seed": a.draw.seed, "chain": request.chain, "seam_ease": request.seam_ease, "pace": request.pace, "window_guidance": motion.window_guidance, "condition_clamp": request.condition_clamp, "condition_clamped": motion.condition_clamped,
        "condition_number": prep.alignment.condition_number, "delta_rms": rms, "shape_feature": motion.feature_use, "isometry": motion.isometry,
        "seconds_sampling": seconds_sampling, "seconds_total": t0.elapsed().as_secs_f64(),
    });
    if args.json {
        println!("{report}");
    } else {
        println!("{n} sample(s) of `{}`, {frames} frames × k {k}: ΔĈ rms {rms:.4}; sampling {seconds_sampling:.2} s, total {:.2} s → {}", motion.action, t0.elapsed().as_secs_f64(), args.out.display());
    }
    Ok(())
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
    let chosen = Backend::select(pref)?;
    if !quiet {
        eprintln!("{}", chosen.note);
    }
    Ok(chosen.backend)
}

/// Where the sampler runs on `backend` ([`crate::pipeline::sampler_device`]: a hardware
/// adapter, or any adapter with `--gpu`, else the CPU). Says which on stderr unless `quiet`.
pub(crate) fn sampling_device(
    backend: &Backend,
    gpu: bool,
    storage: crate::gpu::denoiser::WeightStorage,
    quiet: bool,
) -> crate::pipeline::SamplerDevice<'_> {
    let device = crate::pipeline::sampler_device(backend, gpu, storage);
    if !quiet {
        match (backend, device) {
            (_, Some((g, _))) => eprintln!("sampler: GPU, {}", g.adapter),
            (Backend::Gpu(g), None) => eprintln!(
                "sampler: CPU ({} is a software adapter; --gpu to use it)",
                g.adapter
            ),
            (Backend::Cpu, None) => {}
        }
    }
    device
}
