//! The product as a library: a mesh and an action label in, an animation out — what
//! `spectralflow animate` does, for a host that calls it instead of the command line.
//!
//! ```no_run
//! use spectralflow::pipeline::{AnimateRequest, Animator, MeshInput, Quiet};
//! use spectralflow::gpu::backend::{Backend, Preference};
//!
//! // Load once: the shipped model (compiled in), its template and the stored alignment.
//! let animator = Animator::load(spectralflow::pipeline::DEFAULT_MODEL.as_ref())?
//!     .with_alignments(spectralflow::pipeline::load_alignments(spectralflow::pipeline::DEFAULT_ALIGNMENT.as_ref())?);
//! let input = MeshInput::load(spectralflow::pipeline::DEFAULT_MESH.as_ref())?;
//! let backend = Backend::select(Preference::Auto)?.backend;
//! let animation = animator.animate(&input, &AnimateRequest::new("walk"), &backend, &Quiet)?;
//! animation.write_glb_morph("walk.glb".as_ref())?;
//! animation.write_glb_skinned("walk-skinned.glb".as_ref())?;
//! # Ok::<(), spectralflow::pipeline::PipelineError>(())
//! ```
//!
//! - [`Animator`]: the model (checked against the built-in template), the stored alignments and
//!   the correspondence descriptors, loaded once; [`Animator::prepare`] (basis, alignment,
//!   `Ĉ_0`), [`Animator::sample`] (spectral motion `ΔĈ`), [`Animator::animate`] (the whole
//!   product, on the input's own topology).
//! - [`Animation`] ([`animation`]): the frames, the deformation graph's skeleton, timings and
//!   the correspondence confidence, with the exports (GLB morph and skinned, OBJ frames,
//!   preview, contact sheet) and the skinning inputs for a host's own GPU buffers.
//! - Errors are [`PipelineError`]; nothing here prints: progress goes to an [`Observer`].

pub mod animation;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

pub use animation::{Animation, SkinData, Timings};

use crate::align::cache::{CacheError, CachedAlignment};
use crate::align::checkpoint::CheckpointError;
use crate::align::features::ulrssm::UlrssmNet;
use crate::align::{AlignError, AlignOptions, Descriptor, Template};
use crate::data::dataset::{
    fingerprint, prepare, prepare_with, BuildOptions, DatasetError, Prepared,
};
use crate::denoiser::diffusion::{
    condition_on_shape, draw_at_pace, pace, sample_f32, FeatureUse, Pace, ShapeFeature,
};
use crate::denoiser::rng::Rng;
use crate::denoiser::{Conditions, Model, Sampler};
use crate::gpu::backend::Backend;
use crate::gpu::denoiser::WeightStorage;
use crate::gpu::{Gpu, GpuError};
use crate::mesh::{Mesh, MeshError, RawMesh, WeldOptions};
use crate::reconstruct::isometry::{
    restore_edge_lengths, ArapRestoration, IsometryKind, IsometryOptions, IsometryReport,
};

/// The shipped denoiser's path (compiled in: [`crate::assets`]).
pub const DEFAULT_MODEL: &str = "assets/denoiser.safetensors";
/// The shipped action recognizer's path.
pub const DEFAULT_RECOGNIZER: &str = "assets/recognizer.safetensors";
/// The stored alignment of the demo mesh.
pub const DEFAULT_ALIGNMENT: &str = "assets/template-alignment.safetensors";
/// The demo mesh: the procedural template.
pub const DEFAULT_MESH: &str = "assets/template-quadruped.obj";

/// Above this condition number of the functional map `T` the aligned basis is nearly singular
/// and the correspondence to the template is reported as low-confidence (measured values in the
/// docs/cli.md "Correspondence confidence": well-matched animals 10–30, a shapeless blob 124; some animals, the low-poly fox,
/// exceed it too — the flag means "the alignment is unreliable", whatever the shape is).
pub const HIGH_CONDITION: f64 = 100.0;

/// The guidance of the window drawn from a rest pose ([`MotionRequest::rest_guidance`]) by
/// default: with the shipped model (P4, docs/evaluation.md "What a motion from the rest pose learns") 1.5
/// keeps the unseen Wolf's and the farm Cow's walk from their rest poses (at 1 they fade to a
/// few small steps), and every mesh measured eats; 2 overshoots the Horse's stride (RMSE 1.6×
/// the real walks').
pub const DEFAULT_REST_GUIDANCE: f64 = 1.5;

/// The guidance of each later window of a rollout, drawn from the motion's own last frame
/// ([`MotionRequest::rollout_guidance`]) by default: with the shipped model (P4, its second
/// window from each mesh's rest pose, docs/evaluation.md "Where windows join") 1.5 keeps the walk of the
/// unseen Cow (recognized 0% → 100%) and Wolf (0% → 50%), all looping actions of the five
/// meshes 71/50/42/33/25% → 79/75/62/100/54%. Windows drawn from a real frame (`eval`) keep
/// guidance 1: there 1.5 raised the in-distribution FID from 1.25× to 3.99× the real floor.
pub const DEFAULT_ROLLOUT_GUIDANCE: f64 = 1.5;

/// The largest classifier-free guidance scale a request may ask for: past it the
/// extrapolation `ε_u + s(ε_c − ε_u)` leaves the data by orders of magnitude (a scale of 10³⁰
/// once wrote coordinates of 10³¹); 2 already distorted the shipped models' motion.
pub const MAX_GUIDANCE: f64 = crate::util::limits::MAX_GUIDANCE;

/// Windows a looping action's motion spans when no frame count is asked for (a one-shot
/// action's: one): the first, from the rest pose, moves into the action (a still rest pose
/// gives the model no phase to go on); the second carries its cycle on (docs/evaluation.md, "Rollouts").
/// Two, not more: on bodies the model never saw, distortion gathers and the motion fades from
/// the third window on.
pub const DEFAULT_WINDOWS: usize = 2;

/// Why the pipeline stopped. Every variant names the file or the option at fault.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A model or recognizer file that cannot be read (file and tensor named).
    #[error(transparent)]
    Tensors(#[from] crate::util::tensors::TensorError),
    #[error(transparent)]
    Alignments(#[from] CacheError),
    #[error(transparent)]
    Network(#[from] CheckpointError),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error(transparent)]
    Prepare(#[from] DatasetError),
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error("built-in template: {0}")]
    Template(AlignError),
    #[error("{}: trained on a template with fingerprint {model}, the built-in template is {built_in}", path.display())]
    TemplateMismatch {
        path: PathBuf,
        model: String,
        built_in: String,
    },
    #[error("{}: no stored alignment for this mesh made with the model's alignment recipe, and no correspondence network given", path.display())]
    NoDescriptor { path: PathBuf },
    #[error("the default correspondence network {} is not there: pass --features PATH/TO/smal.pth (ULRSSM, MIT licence), set SPECTRALFLOW_MODELS, or use --features wks", path.display())]
    NoNetwork { path: PathBuf },
    #[error("{}: the shape feature has {got} channels, the model expects {expected} (other descriptors than the training data?)", path.display())]
    FeatureWidth {
        path: PathBuf,
        got: usize,
        expected: usize,
    },
    #[error("unknown action `{action}`: {} knows {}", model.display(), known.join(", "))]
    UnknownAction {
        model: PathBuf,
        action: String,
        known: Vec<String>,
    },
    /// A request option out of its range (`option` is the command line's flag name).
    #[error("--{option} {value}: {expected}")]
    Option {
        option: &'static str,
        value: String,
        expected: String,
    },
    #[error("{}: the sampler produced non-finite values (a broken model file?)", model.display())]
    NonFinite { model: PathBuf },
    #[error("{}: {source}", path.display())]
    Graph {
        path: PathBuf,
        source: crate::animate::GraphError,
    },
    #[error("{}: {source}", path.display())]
    Carry {
        path: PathBuf,
        source: crate::animate::CarryError,
    },
    #[error("{}: the deformation produced non-finite positions", path.display())]
    NonFinitePositions { path: PathBuf },
    #[error("{}: {source}", path.display())]
    Preview {
        path: PathBuf,
        source: crate::animate::preview::PreviewError,
    },
    #[error("{}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

impl PipelineError {
    /// Whether the request itself was at fault (an option, an action, a frame count): the
    /// command line exits with 2 for these, 1 for the rest.
    pub fn is_usage(&self) -> bool {
        matches!(
            self,
            PipelineError::UnknownAction { .. } | PipelineError::Option { .. }
        )
    }

    fn option(
        option: &'static str,
        value: impl std::fmt::Display,
        expected: impl Into<String>,
    ) -> PipelineError {
        PipelineError::Option {
            option,
            value: value.to_string(),
            expected: expected.into(),
        }
    }
}

/// Where long stages report: a stage's name, then the fraction done of iterative ones. The
/// command line draws an indicatif bar from it; [`Quiet`] ignores both.
pub trait Observer: Sync {
    fn stage(&self, _message: &str) {}
    fn fraction(&self, _done: f64) {}
}

/// An observer that ignores everything.
pub struct Quiet;

impl Observer for Quiet {}

/// Reads the model at `path`, or the built-in copy when `path` is the default one and absent
/// ([`crate::assets`]).
pub fn load_model(path: &Path) -> Result<Model, PipelineError> {
    Ok(match crate::assets::built_in(path) {
        Some(bytes) => Model::from_bytes(bytes, path)?,
        None => Model::load(path)?,
    })
}

/// Reads the recognizer at `path`, or the built-in copy as [`load_model`] does.
pub fn load_recognizer(path: &Path) -> Result<crate::eval::recognizer::Recognizer, PipelineError> {
    use crate::eval::recognizer::Recognizer;
    Ok(match crate::assets::built_in(path) {
        Some(bytes) => Recognizer::from_bytes(bytes, path)?,
        None => Recognizer::load(path)?,
    })
}

/// The stored alignments at `path` (or the built-in copy of the default path); `None` when
/// there is no such file.
pub fn load_alignments(path: &Path) -> Result<Option<CachedAlignment>, PipelineError> {
    if !path.exists() && crate::assets::built_in(path).is_none() {
        return Ok(None);
    }
    let bytes = crate::assets::read(path).map_err(|e| CacheError {
        path: path.to_path_buf(),
        what: e.to_string(),
    })?;
    Ok(Some(CachedAlignment::from_bytes(&bytes, path)?))
}

/// Where the shared models are: `SPECTRALFLOW_MODELS`, else `../shared/models`.
pub fn models_dir() -> PathBuf {
    std::env::var("SPECTRALFLOW_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from("../shared/models"))
}

/// The descriptor a `--features` value names: `wks`, a ULRSSM checkpoint's path, or (`None`)
/// the default network `models_dir()/ulrssm/smal.pth`.
pub fn descriptor(features: Option<&str>) -> Result<Descriptor, PipelineError> {
    match features {
        Some("wks") => Ok(Descriptor::Wks),
        Some(path) => Ok(Descriptor::Network(Box::new(UlrssmNet::open(Path::new(
            path,
        ))?))),
        None => {
            let path = models_dir().join("ulrssm/smal.pth");
            if !path.exists() {
                return Err(PipelineError::NoNetwork { path });
            }
            Ok(Descriptor::Network(Box::new(UlrssmNet::open(&path)?)))
        }
    }
}

/// The data set builder's defaults at `k` eigenpairs: how training meshes were prepared.
pub fn build_options(k: usize) -> BuildOptions {
    BuildOptions {
        k,
        align: AlignOptions {
            k,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// The template's side of the alignment (its descriptors and basis) for `opts`. With the
/// network descriptor, the side stored in `assets/template-side.safetensors` (the working
/// directory's; [`crate::align::stored_side`]) is read instead of computed when it was made
/// from this template under these weights; a stored side of another template or network is
/// passed over, a broken file is an error naming it.
pub fn build_template(
    tmesh: Mesh,
    descriptor: &Descriptor,
    opts: &BuildOptions,
) -> Result<Template, PipelineError> {
    let path = Path::new(crate::align::stored_side::DEFAULT_PATH);
    if let (Descriptor::Network(net), true) = (descriptor, path.is_file()) {
        let fp = crate::data::dataset::fingerprint(&tmesh);
        if let Some(side) = crate::align::stored_side::load(path, &fp, &net.fingerprint)? {
            return Template::build_with_side(tmesh, side, &opts.align)
                .map_err(PipelineError::Template);
        }
    }
    Template::build(tmesh, descriptor, &opts.align).map_err(PipelineError::Template)
}

/// A mesh to animate: the file as read ([`RawMesh`], whose topology the exports keep) and its
/// welded, normalized version ([`Mesh`], which the pipeline works on).
pub struct MeshInput {
    pub path: PathBuf,
    pub raw: RawMesh,
    pub mesh: Mesh,
}

impl MeshInput {
    /// Reads any supported mesh file (OBJ, OFF, PLY, glTF/GLB, gzip'd text formats); the demo
    /// mesh's default path is compiled in.
    pub fn load(path: &Path) -> Result<MeshInput, PipelineError> {
        let (raw, mesh) = match crate::assets::built_in(path) {
            Some(bytes) => Mesh::from_bytes(path, bytes.to_vec(), &WeldOptions::default())?,
            None => Mesh::load(path, &WeldOptions::default())?,
        };
        Ok(MeshInput {
            path: path.to_path_buf(),
            raw,
            mesh,
        })
    }

    /// A mesh the host already holds (`name` labels it in errors and exports).
    pub fn from_raw(raw: RawMesh, name: &str) -> Result<MeshInput, PipelineError> {
        let mesh = Mesh::from_raw(&raw, &WeldOptions::default())?;
        Ok(MeshInput {
            path: PathBuf::from(name),
            raw,
            mesh,
        })
    }
}

/// How the windows of a rollout past the model's window are conditioned (docs/evaluation.md, "Rollouts":
/// measured on five meshes, session 16).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Chain {
    /// The windows are chained as drawn and the whole motion restored at the end (the
    /// default): the better recognized of the two.
    Raw,
    /// Each window is restored (the isometry restoration) as soon as it is drawn, and the next
    /// one starts from its restored last frame: less distortion against the rest pose in
    /// windows 2–3, but less motion and lower recognition on the farm Zebra.
    Restored,
}

/// What to draw: the action, how many frames and samples, and how to sample them. The
/// defaults ([`MotionRequest::new`]) are the command line's.
#[derive(Clone, Debug)]
pub struct MotionRequest {
    /// An action of the model's vocabulary.
    pub action: String,
    /// Frames per sample (`None`: [`DEFAULT_WINDOWS`] windows for a looping action, one for a
    /// one-shot one). Past the model's window a looping action chains windows, a one-shot one
    /// holds its last frame.
    pub frames: Option<usize>,
    pub samples: usize,
    pub sampler: Sampler,
    /// Classifier-free guidance scale (1: conditional only): of the windows `rest_guidance` and
    /// `rollout_guidance` leave to it.
    pub guidance: f64,
    /// The scale for the first window, the one drawn from the mesh's rest pose (`None`:
    /// `guidance`; default [`DEFAULT_REST_GUIDANCE`]). No training window starts from a rest
    /// pose, so there the action's part of the prediction is weakest.
    pub rest_guidance: Option<f64>,
    /// The scale for each window after the first, the ones drawn from the motion's own last
    /// frame (`None`: `guidance`; default [`DEFAULT_ROLLOUT_GUIDANCE`]): on bodies it never saw
    /// the model's walk fades there at 1.
    pub rollout_guidance: Option<f64>,
    pub seed: u64,
    /// Re-reference each window to its given first frame (`ΔĈ_t − ΔĈ_0`).
    pub anchor: bool,
    pub shape_feature: ShapeFeature,
    /// The isometry restoration (`reconstruct::isometry`; `None`: off).
    pub isometry: Option<IsometryOptions>,
    pub chain: Chain,
    /// The frames over which each later window of a rollout is eased in from the step before it
    /// ([`crate::denoiser::diffusion::ease_seam`]; 0: joined as drawn; default
    /// [`crate::denoiser::diffusion::DEFAULT_SEAM_EASE`]).
    pub seam_ease: usize,
    /// How each later window of a gait ([`crate::data::actions::is_gait`]) keeps the pace of the
    /// window before it: the rollout guidance is its first try, the other scales are tried
    /// while a sample is too slow or too fast
    /// ([`crate::denoiser::diffusion::draw_at_pace`]; `None`: every later window at the rollout
    /// guidance).
    pub pace: Option<Pace>,
    /// The bound, in training standard deviations, each entry of a window's normalized
    /// condition is held within ([`crate::denoiser::diffusion::clamp_condition`]; default
    /// [`crate::denoiser::diffusion::DEFAULT_CONDITION_CLAMP`]; `None`: as it is).
    pub condition_clamp: Option<f64>,
}

impl MotionRequest {
    pub fn new(action: &str) -> MotionRequest {
        MotionRequest {
            action: action.to_string(),
            frames: None,
            samples: 1,
            sampler: Sampler::Ddim {
                steps: 50,
                eta: 1.0,
            },
            guidance: 1.0,
            rest_guidance: Some(DEFAULT_REST_GUIDANCE),
            rollout_guidance: Some(DEFAULT_ROLLOUT_GUIDANCE),
            seed: 0,
            anchor: true,
            shape_feature: ShapeFeature::Own,
            isometry: Some(IsometryOptions::default()),
            chain: Chain::Raw,
            seam_ease: crate::denoiser::diffusion::DEFAULT_SEAM_EASE,
            pace: Some(Pace::default()),
            condition_clamp: Some(crate::denoiser::diffusion::DEFAULT_CONDITION_CLAMP),
        }
    }

    /// The guidance of the first window, the one drawn from the rest pose.
    pub fn rest_guidance(&self) -> f64 {
        self.rest_guidance.unwrap_or(self.guidance)
    }

    /// The guidance of each window after the first.
    pub fn rollout_guidance(&self) -> f64 {
        self.rollout_guidance.unwrap_or(self.guidance)
    }

    /// Checks the options that do not depend on the model.
    pub fn check(&self) -> Result<(), PipelineError> {
        if self.samples == 0 {
            return Err(PipelineError::option("samples", 0, "expected at least 1"));
        }
        for (name, g) in [
            ("guidance", Some(self.guidance)),
            ("rest-guidance", self.rest_guidance),
            ("rollout-guidance", self.rollout_guidance),
        ] {
            if let Some(g) = g.filter(|g| !(g.is_finite() && (0.0..=MAX_GUIDANCE).contains(g))) {
                return Err(PipelineError::option(name, g, format!("expected a scale in [0, {MAX_GUIDANCE}] (1: conditional only; 0: unconditional)")));
            }
        }
        if let Some(z) = self
            .condition_clamp
            .filter(|z| !(z.is_finite() && *z > 0.0))
        {
            return Err(PipelineError::option(
                "condition-clamp",
                z,
                "expected a bound > 0 (standard deviations)",
            ));
        }
        if let Some(p) = &self.pace {
            if let Some(g) = p
                .scales
                .iter()
                .find(|g| !(g.is_finite() && (0.0..=MAX_GUIDANCE).contains(*g)))
            {
                return Err(PipelineError::option(
                    "pace-scales",
                    g,
                    format!("expected scales in [0, {MAX_GUIDANCE}]"),
                ));
            }
            if !(p.tolerance.is_finite() && p.tolerance >= 1.0) {
                return Err(PipelineError::option(
                    "pace-tolerance",
                    p.tolerance,
                    "expected a factor ≥ 1",
                ));
            }
        }
        match self.sampler {
            Sampler::Ddim { steps, eta } => {
                if steps == 0 {
                    return Err(PipelineError::option("steps", steps, "expected at least 1"));
                }
                if !(eta.is_finite() && eta >= 0.0) {
                    return Err(PipelineError::option(
                        "eta",
                        eta,
                        "expected a finite value ≥ 0",
                    ));
                }
            }
            Sampler::Ddpm => {}
        }
        if let Some(iso) = &self.isometry {
            if !(iso.mu.is_finite() && iso.mu >= 0.0) {
                return Err(PipelineError::option(
                    "isometry",
                    iso.mu,
                    "expected a finite weight ≥ 0",
                ));
            }
            if !(iso.target.is_finite() && iso.target >= 0.0) {
                return Err(PipelineError::option(
                    "isometry-target",
                    iso.target,
                    "expected a finite bound ≥ 0",
                ));
            }
            if !(iso.strict.is_finite() && iso.strict >= 0.0) {
                return Err(PipelineError::option(
                    "isometry-strict",
                    iso.strict,
                    "expected a finite bound ≥ 0",
                ));
            }
            if !(iso.onset.is_finite() && iso.onset >= 0.0) {
                return Err(PipelineError::option(
                    "isometry-onset",
                    iso.onset,
                    "expected a finite energy ≥ 0",
                ));
            }
            if !(iso.held_onset.is_finite() && iso.held_onset >= 0.0) {
                return Err(PipelineError::option(
                    "isometry-held-onset",
                    iso.held_onset,
                    "expected a finite energy ≥ 0",
                ));
            }
        }
        Ok(())
    }
}

/// Drawn spectral motion: `samples` motions of `frames` frames.
#[derive(Clone, Debug)]
pub struct Motion {
    /// The action's label.
    pub action: String,
    /// `Ĉ_0`, `[k, 3]` flattened.
    pub c0: Vec<f64>,
    /// De-normalized `ΔĈ`, `[samples, frames, k, 3]`, relative to `c0`.
    pub delta: Vec<f64>,
    pub samples: usize,
    pub frames: usize,
    pub k: usize,
    /// Which shape feature conditioned the samples.
    pub feature_use: FeatureUse,
    /// The restoration's mean report (`None`: not asked for).
    pub isometry: Option<IsometryReport>,
    /// The guidance each window of each sample was drawn at (`[samples][windows]`): the rest
    /// and rollout guidance, or the scale [`MotionRequest::pace`] chose.
    pub window_guidance: Vec<Vec<f64>>,
    /// How many entries of the rest pose's normalized condition [`MotionRequest::condition_clamp`]
    /// moved (0: the body's rest coefficients lie within the bound).
    pub condition_clamped: usize,
    /// The adapter the sampler ran on, or `cpu`.
    pub device: String,
}

/// The sampler's device: a GPU and how it stores the weights, or `None` for the CPU reference.
pub type SamplerDevice<'a> = Option<(&'a Gpu, WeightStorage)>;

/// The device the sampler runs on for `backend`: a hardware adapter, or any adapter with
/// `software_too`; otherwise the CPU (a software adapter such as lavapipe is correct but slower
/// than the CPU reference).
pub fn sampler_device(
    backend: &Backend,
    software_too: bool,
    storage: WeightStorage,
) -> SamplerDevice<'_> {
    match backend {
        Backend::Gpu(g) if software_too || !g.software => Some((g.as_ref(), storage)),
        _ => None,
    }
}

/// The model, its template and the means of aligning a mesh to it, loaded once.
pub struct Animator {
    pub model: Model,
    /// Where the model came from (named in errors and in the exports' metadata).
    pub model_path: PathBuf,
    alignments: Option<CachedAlignment>,
    descriptor: Option<Descriptor>,
    template_mesh: Mesh,
    /// The template's side of the alignment, built on first use.
    template: Mutex<Option<Arc<Template>>>,
    best_effort: bool,
}

impl Animator {
    /// An animator for `model`, after checking that the built-in template is the one it was
    /// trained with.
    pub fn new(model: Model, model_path: &Path) -> Result<Animator, PipelineError> {
        let template_mesh = crate::mesh::template::quadruped_mesh();
        let built_in = fingerprint(&template_mesh);
        if !model.template_fingerprint.is_empty() && built_in != model.template_fingerprint {
            return Err(PipelineError::TemplateMismatch {
                path: model_path.to_path_buf(),
                model: model.template_fingerprint.clone(),
                built_in,
            });
        }
        Ok(Animator {
            model,
            model_path: model_path.to_path_buf(),
            alignments: None,
            descriptor: None,
            template_mesh,
            template: Mutex::new(None),
            best_effort: false,
        })
    }

    /// [`load_model`] then [`Animator::new`].
    pub fn load(model_path: &Path) -> Result<Animator, PipelineError> {
        Animator::new(load_model(model_path)?, model_path)
    }

    /// Stored alignments, used for the mesh they were made for (no network needed).
    pub fn with_alignments(mut self, alignments: Option<CachedAlignment>) -> Animator {
        self.alignments = alignments;
        self
    }

    /// The descriptors meshes without a stored alignment are aligned with (they must be what
    /// the training data used).
    pub fn with_descriptor(mut self, descriptor: Descriptor) -> Animator {
        self.descriptor = Some(descriptor);
        *self.template.lock().unwrap() = None;
        self
    }

    /// Accept a mesh's eigenbasis that did not converge instead of failing with
    /// `SpectrumError::NotConverged` (`--best-effort`).
    pub fn with_best_effort(mut self, best_effort: bool) -> Animator {
        self.best_effort = best_effort;
        self
    }

    /// Whether a stored alignment fits `mesh` (then no descriptor is needed).
    pub fn has_stored_alignment(&self, mesh: &Mesh) -> bool {
        self.alignments
            .as_ref()
            .is_some_and(|c| self.stored_alignment_fits(c, mesh))
    }

    /// A stored alignment serves `mesh` when it was made for this very mesh with the model's
    /// alignment recipe.
    fn stored_alignment_fits(&self, c: &CachedAlignment, mesh: &Mesh) -> bool {
        c.fingerprint == fingerprint(mesh) && c.recipe == self.model.alignment
    }

    /// The index of an action label.
    pub fn action(&self, label: &str) -> Result<usize, PipelineError> {
        self.model
            .action_index(label)
            .ok_or_else(|| PipelineError::UnknownAction {
                model: self.model_path.clone(),
                action: label.to_string(),
                known: self.model.labels.clone(),
            })
    }

    /// The frames a request gets (its own count, or the action's default), checked.
    pub fn frames(&self, action: usize, frames: Option<usize>) -> Result<usize, PipelineError> {
        let window = self.model.config().frames;
        let windows = if crate::data::actions::is_cyclic(&self.model.labels[action]) {
            DEFAULT_WINDOWS
        } else {
            1
        };
        let frames = frames.unwrap_or(crate::denoiser::diffusion::rollout_frames(
            windows - 1,
            window,
        ));
        if frames > window && window < 2 {
            return Err(PipelineError::option(
                "frames",
                frames,
                format!("this model draws {window} frame per window and cannot chain windows"),
            ));
        }
        if frames == 0 || frames > crate::denoiser::diffusion::MAX_FRAMES {
            return Err(PipelineError::option("frames", frames, format!("expected 1 to {} (the model draws {window} frames per window; longer motions chain windows)", crate::denoiser::diffusion::MAX_FRAMES)));
        }
        Ok(frames)
    }

    fn template(
        &self,
        descriptor: &Descriptor,
        opts: &BuildOptions,
    ) -> Result<Arc<Template>, PipelineError> {
        let mut t = self.template.lock().unwrap();
        if let Some(t) = t.as_ref() {
            return Ok(t.clone());
        }
        let built = Arc::new(build_template(
            self.template_mesh.clone(),
            descriptor,
            opts,
        )?);
        *t = Some(built.clone());
        Ok(built)
    }

    /// Prepares `mesh` (from `path`) as the model's training data was prepared: its basis, the
    /// stored alignment when one fits this very mesh, else the alignment to the template
    /// through the descriptors; `Ĉ_0` and the shape feature.
    pub fn prepare(
        &self,
        mesh: &Mesh,
        path: &Path,
        observer: &dyn Observer,
    ) -> Result<Prepared, PipelineError> {
        let cfg = self.model.config();
        let mut opts = BuildOptions {
            best_effort: self.best_effort,
            ..build_options(cfg.k)
        };
        // Aligned as the model's training data was.
        self.model.alignment.apply(&mut opts.align);
        let prep = match self
            .alignments
            .as_ref()
            .filter(|c| self.stored_alignment_fits(c, mesh))
        {
            Some(c) => prepare_with(mesh, &opts, |_, basis| {
                c.alignment(basis).map_err(AlignError::Cached)
            }),
            None => {
                let descriptor =
                    self.descriptor
                        .as_ref()
                        .ok_or_else(|| PipelineError::NoDescriptor {
                            path: path.to_path_buf(),
                        })?;
                observer.stage("template descriptors");
                let t = std::time::Instant::now();
                let template = self.template(descriptor, &opts)?;
                let seconds_template = t.elapsed().as_secs_f64();
                observer.stage(&format!("aligning {}", path.display()));
                // The template's side counts as alignment time.
                prepare(mesh, &template, descriptor, &opts).map(|mut p| {
                    p.seconds_align += seconds_template;
                    p
                })
            }
        }
        .map_err(|e| e.at(path))?;
        let f = &prep.alignment.shape_feature;
        if cfg.shape_feature && f.ncols() != cfg.feature_dim {
            return Err(PipelineError::FeatureWidth {
                path: path.to_path_buf(),
                got: f.ncols(),
                expected: cfg.feature_dim,
            });
        }
        Ok(prep)
    }

    /// Draws `request.samples` motions for a prepared mesh (past the model's window a looping
    /// action chains windows, a one-shot one holds its last frame:
    /// `denoiser::diffusion::rollout`), restored as the request says. With a GPU `device` the
    /// whole sampling loop runs there (`gpu::sampler`, the same noise stream for the same
    /// seed); otherwise the CPU reference.
    pub fn sample(
        &self,
        prep: &Prepared,
        mesh: &Mesh,
        request: &MotionRequest,
        device: SamplerDevice<'_>,
        observer: &dyn Observer,
    ) -> Result<Motion, PipelineError> {
        request.check()?;
        let action = self.action(&request.action)?;
        let frames = self.frames(action, request.frames)?;
        let model = &self.model;
        let cfg = model.config();
        let k = cfg.k;
        let m = k * 3;
        let n = request.samples;
        let c0 = prep.rest_coefficients();
        let f = &prep.alignment.shape_feature;
        let mut fnorm: Vec<f64> = if cfg.shape_feature {
            (0..k)
                .flat_map(|r| (0..f.ncols()).map(move |c| (r, c)))
                .map(|(r, c)| f[(r, c)])
                .collect()
        } else {
            Vec::new()
        };
        model.norm.norm_feature(&mut fnorm);
        let feature_use = condition_on_shape(&mut fnorm, cfg.shape_feature, request.shape_feature);
        let window = cfg.frames;
        let den = match device {
            Some((g, storage)) => Some(crate::gpu::denoiser::GpuDenoiser::with_storage(
                g,
                &model.layout,
                &model.params,
                storage,
            )?),
            None => None,
        };
        let on = device
            .map(|(g, _)| format!(" on {}", g.adapter))
            .unwrap_or_default();
        let restorer = request
            .isometry
            .map(|opts| Restorer::new(prep, mesh, c0.clone(), opts));
        let per_window = restorer.is_some() && request.chain == Chain::Restored;
        let mut reports = Vec::new();
        // Looping actions chain windows; one-shot ones hold their last frame past the first.
        let drawn = if crate::data::actions::is_cyclic(&model.labels[action]) {
            frames
        } else {
            frames.min(window)
        };
        let windows = crate::denoiser::diffusion::rollout_windows(drawn, window);
        let sampler = request.sampler;
        // One window for every sample, each from its own first frame (`firsts`, `[n, k·3]`,
        // not normalized): the de-normalized ΔĈ relative to that frame.
        // (With the model's motion history: `history`, `[n, H·k·3]`, still for the rest pose.)
        // Later windows of a gait keep the pace of the window before (`draw_at_pace`).
        let gait = crate::data::actions::is_gait(&model.labels[action]);
        let gram: Vec<f64> = (0..k)
            .flat_map(|r| (0..k).map(move |c| (r, c)))
            .map(|(r, c)| prep.gram[(r, c)])
            .collect();
        let mut paces = vec![0.0; n];
        let mut window_guidance = vec![Vec::new(); n];
        let mut clamped = 0;
        // Which samples had an entry of a window's condition held in range (sticky).
        let mut held = vec![false; n];
        let draw = |w: usize,
                    firsts: &[f64],
                    history: &[f64],
                    seed: u64|
         -> Result<Vec<f64>, PipelineError> {
            let part = if windows > 1 {
                format!(", window {} of {windows}", w + 1)
            } else {
                String::new()
            };
            let mut c0n = model.norm.condition(firsts, history, n);
            if let Some(z) = request.condition_clamp {
                let moved = crate::denoiser::diffusion::clamp_conditions(&mut c0n, n, z);
                if w == 0 {
                    clamped = moved.iter().sum::<usize>() / n;
                }
                held.iter_mut().zip(&moved).for_each(|(h, &m)| *h |= m > 0);
            }
            let cond = Conditions {
                c0: c0n,
                action: vec![action; n],
                feature: fnorm.repeat(n),
            };
            let draw_at = |guidance: f64| -> Result<Vec<f64>, PipelineError> {
                observer.stage(&format!(
                    "sampling {n} × {frames} frames ({sampler:?}, guidance {guidance}){on}{part}"
                ));
                let mut x: Vec<f64> = match (device, &den) {
                    (Some((g, _)), Some(den)) => crate::gpu::sampler::sample(
                        g,
                        den,
                        &model.schedule,
                        &cond,
                        sampler,
                        guidance,
                        seed,
                        &mut |f| observer.fraction(f),
                    )?
                    .into_iter()
                    .map(|v| v as f64)
                    .collect(),
                    _ => {
                        let mut rng = Rng::new(seed);
                        sample_f32(
                            &model.layout,
                            &model.params,
                            &model.schedule,
                            &cond,
                            sampler,
                            guidance,
                            &mut rng,
                            &mut |f| observer.fraction(f),
                        )
                    }
                };
                model.norm.denorm_delta(&mut x);
                if request.anchor {
                    crate::denoiser::diffusion::anchor_first_frame(&mut x, window, m);
                }
                Ok(x)
            };
            // The first window starts from the rest pose.
            let (mut x, chosen) = match (w, &request.pace) {
                (0, _) => (
                    draw_at(request.rest_guidance())?,
                    vec![request.rest_guidance(); n],
                ),
                (_, Some(p)) if gait => {
                    let target: Vec<Option<f64>> = paces.iter().map(|&p| Some(p)).collect();
                    draw_at_pace(
                        n,
                        window * m,
                        request.rollout_guidance(),
                        &target,
                        p,
                        |_, x| pace(x, k, &gram),
                        draw_at,
                    )?
                }
                _ => (
                    draw_at(request.rollout_guidance())?,
                    vec![request.rollout_guidance(); n],
                ),
            };
            for s in 0..n {
                paces[s] = pace(&x[s * window * m..(s + 1) * window * m], k, &gram);
                window_guidance[s].push(chosen[s]);
            }
            if per_window {
                if x.iter().any(|v| !v.is_finite()) {
                    return Err(PipelineError::NonFinite {
                        model: self.model_path.clone(),
                    });
                }
                // Each sample's window relative to the rest pose, restored, and back.
                // (Window 0 as drawn: frame 0 is the rest pose, or the unanchored draw's own.)
                let r = restorer
                    .as_ref()
                    .expect("per-window restoration has a restorer");
                for s in 0..n {
                    let xs = &mut x[s * window * m..(s + 1) * window * m];
                    let base: Vec<f64> = (0..m)
                        .map(|j| {
                            if w == 0 {
                                0.0
                            } else {
                                firsts[s * m + j] - c0[j] - xs[j]
                            }
                        })
                        .collect();
                    xs.iter_mut()
                        .enumerate()
                        .for_each(|(i, v)| *v += base[i % m]);
                    reports.push(r.restore(xs, held[s]));
                    xs.iter_mut()
                        .enumerate()
                        .for_each(|(i, v)| *v -= base[i % m]);
                }
            }
            Ok(x)
        };
        let mut delta = crate::denoiser::diffusion::rollout(
            &c0.repeat(n),
            &[],
            &cfg.history,
            n,
            drawn,
            window,
            request.seam_ease,
            request.seed,
            draw,
        )?;
        if drawn < frames {
            delta = crate::denoiser::diffusion::hold_last(&delta, n, drawn, frames, m);
        }
        if delta.iter().any(|v| !v.is_finite()) {
            return Err(PipelineError::NonFinite {
                model: self.model_path.clone(),
            });
        }
        if let (Some(r), false) = (&restorer, per_window) {
            use rayon::prelude::*;
            // The samples in parallel (the edge-length kind is sequential inside).
            reports = delta
                .par_chunks_exact_mut(frames * m)
                .zip(held.par_iter())
                .map(|(d, &h)| r.restore(d, h))
                .collect();
        }
        let isometry = restorer.map(|_| mean_report(&reports));
        Ok(Motion {
            action: model.labels[action].clone(),
            c0,
            delta,
            samples: n,
            frames,
            k,
            feature_use,
            isometry,
            window_guidance,
            condition_clamped: clamped,
            device: device
                .map(|(g, _)| g.adapter.clone())
                .unwrap_or_else(|| "cpu".into()),
        })
    }
}

/// The isometry restoration of one mesh's motions, set up once.
enum Restorer<'a> {
    Arap {
        arap: ArapRestoration,
        c0: Vec<f64>,
        opts: IsometryOptions,
    },
    EdgeLengths {
        rows: faer::Mat<f64>,
        gram: faer::MatRef<'a, f64>,
        c0: Vec<f64>,
        opts: IsometryOptions,
    },
}

impl<'a> Restorer<'a> {
    /// The restoration of motions offset from `c0` (the rest coefficients, `[k·3]`).
    fn new(prep: &'a Prepared, mesh: &Mesh, c0: Vec<f64>, opts: IsometryOptions) -> Restorer<'a> {
        let basis = prep.alignment.aligned.as_ref();
        match opts.kind {
            IsometryKind::Arap => Restorer::Arap {
                arap: ArapRestoration::new(basis, &mesh.faces, prep.gram.as_ref(), &c0),
                c0,
                opts,
            },
            IsometryKind::EdgeLengths => Restorer::EdgeLengths {
                rows: crate::data::dataset::edge_rows(&mesh.faces, basis),
                gram: prep.gram.as_ref(),
                c0,
                opts,
            },
        }
    }

    /// Restores one motion (`[T, k·3]`, offsets from the rest pose; frame 0 kept) in place;
    /// `held`: its condition was held in range ([`IsometryOptions::held`]).
    fn restore(&self, delta: &mut [f64], held: bool) -> IsometryReport {
        let pick = |o: &IsometryOptions| if held { o.held() } else { *o };
        match self {
            Restorer::Arap { arap, c0, opts } => arap.restore(c0, delta, &pick(opts)),
            Restorer::EdgeLengths {
                rows,
                gram,
                c0,
                opts,
            } => restore_edge_lengths(rows.as_ref(), *gram, c0, delta, &pick(opts)),
        }
    }
}

/// The mean of restoration reports, with the smallest μ any ended with.
fn mean_report(reports: &[IsometryReport]) -> IsometryReport {
    let n = reports.len().max(1) as f64;
    IsometryReport {
        before: reports.iter().map(|r| r.before).sum::<f64>() / n,
        after: reports.iter().map(|r| r.after).sum::<f64>() / n,
        mu: reports.iter().filter_map(|r| r.mu).reduce(f64::min),
    }
}

/// What [`Animator::animate`] is asked for: the motion and how it is carried and played.
#[derive(Clone, Debug)]
pub struct AnimateRequest {
    /// One sample is animated (`motion.samples` is ignored).
    pub motion: MotionRequest,
    /// Deformation-graph nodes.
    pub nodes: usize,
    /// Playback rate (the training data's: 30).
    pub fps: f64,
    /// Export a seamless loop instead of the whole motion ([`crate::animate::cycle`]): the
    /// stretch after the first window where the motion comes back to itself; looping actions
    /// only; searched in [`LOOP_WINDOWS`] windows unless `motion.frames` says.
    pub cycle: bool,
    /// Sample on a software adapter too (lavapipe: about 30× slower than the CPU reference);
    /// by default the sampler runs on a hardware GPU or the CPU.
    pub software_sampler: bool,
    /// How the GPU sampler stores the weight matrices.
    pub weight_storage: WeightStorage,
}

impl AnimateRequest {
    pub fn new(action: &str) -> AnimateRequest {
        AnimateRequest {
            motion: MotionRequest::new(action),
            nodes: 128,
            fps: 30.0,
            cycle: false,
            software_sampler: false,
            weight_storage: WeightStorage::F32,
        }
    }
}

/// Windows [`AnimateRequest::cycle`] draws when no frame count is given: the first moves into
/// the action, the loop is sought in the two after it.
pub const LOOP_WINDOWS: usize = 3;

/// The shortest loop [`AnimateRequest::cycle`] cuts: 0.4 s at 30 fps.
pub const LOOP_MIN_PERIOD: usize = 12;

impl Animator {
    /// Checks what of an animation request can be checked before any work: the action, the
    /// frame count, the loop and the playback rate. Returns the action's index and the frames
    /// to draw.
    pub fn check(&self, request: &AnimateRequest) -> Result<(usize, usize), PipelineError> {
        request.motion.check()?;
        if !(request.fps > 0.0 && request.fps.is_finite()) {
            return Err(PipelineError::option(
                "fps",
                request.fps,
                "expected a positive rate",
            ));
        }
        if request.nodes == 0 {
            return Err(PipelineError::option("nodes", 0, "expected at least 1"));
        }
        let action = self.action(&request.motion.action)?;
        let window = self.model.config().frames;
        // A loop is searched in three windows unless told otherwise (a gait cycle spans up to two).
        let frames = match (request.cycle, request.motion.frames) {
            (true, None) => crate::denoiser::diffusion::rollout_frames(LOOP_WINDOWS - 1, window),
            _ => self.frames(action, request.motion.frames)?,
        };
        if request.cycle {
            if !crate::data::actions::is_cyclic(&self.model.labels[action]) {
                return Err(PipelineError::option(
                    "loop",
                    &self.model.labels[action],
                    format!(
                        "a one-shot action (loops exist for {})",
                        crate::data::actions::CYCLIC.join(", ")
                    ),
                ));
            }
            if frames < window + LOOP_MIN_PERIOD + 2 {
                return Err(PipelineError::option("frames", frames, format!("--loop needs --frames ≥ {} (the first window of {window} frames moves into the action; a loop of at least {LOOP_MIN_PERIOD} frames comes after it)", window + LOOP_MIN_PERIOD + 2)));
            }
        }
        Ok((action, frames))
    }

    /// The whole product for one mesh: basis and alignment, one sample of the motion, the
    /// deformation graph carrying it to the full-resolution mesh, on the input's own topology
    /// and frame. `backend` runs the decode, the skinning and (on a hardware adapter) the
    /// sampler; see [`Animation`] for the exports.
    pub fn animate(
        &self,
        input: &MeshInput,
        request: &AnimateRequest,
        backend: &Backend,
        observer: &dyn Observer,
    ) -> Result<Animation, PipelineError> {
        use std::time::Instant;
        let (_, frames) = self.check(request)?;
        let mut motion_request = request.motion.clone();
        motion_request.samples = 1;
        motion_request.frames = Some(frames);
        let (mesh, path) = (&input.mesh, &input.path);
        observer.stage(&format!(
            "basis of {} ({} vertices)",
            path.display(),
            mesh.vertex_count()
        ));
        let prep = self.prepare(mesh, path, observer)?;
        let t = Instant::now();
        let device = sampler_device(backend, request.software_sampler, request.weight_storage);
        let motion = self.sample(&prep, mesh, &motion_request, device, observer)?;
        animation::carry_motion(
            self,
            input,
            &prep,
            motion,
            request,
            backend,
            t.elapsed().as_secs_f64(),
            observer,
        )
    }
}
