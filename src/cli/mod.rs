//! The `spectralflow` command line. Each subcommand is a file here; with `--json` a command
//! prints exactly one JSON object on stdout and nothing else, and progress goes to stderr only
//! when stderr is a terminal.

pub mod align;
pub mod animate;
pub mod dataset;
pub mod eval;
pub mod progress;
pub mod reconstruct;
pub mod sample;
pub mod spectrum;
pub mod train;

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

use crate::laplacian::{LaplacianKind, LaplacianOptions};
use crate::mesh::WeldOptions;

/// Animate static meshes from action labels in the Laplacian spectral domain.
#[derive(Parser, Debug)]
#[command(name = "spectralflow", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// The k lowest eigenpairs of L φ = λ M φ of a mesh (normalized to the unit sphere).
    #[command(
        after_help = "Example:\n  spectralflow spectrum ../shared/data/static/spot/spot_triangulated.obj --k 32 --out spot-k32.safetensors"
    )]
    Spectrum(spectrum::SpectrumArgs),
    /// Regularized spectral reconstruction (paper Eq. 3-5) of a mesh or a pose of it.
    #[command(
        after_help = "Example:\n  spectralflow reconstruct assets/template-quadruped.obj --k 32 --out reconstructed.obj"
    )]
    Reconstruct(reconstruct::ReconstructArgs),
    /// Align a mesh's eigenbasis to a template (paper §3.1): correspondences, T, S, orientation.
    #[command(
        after_help = "Example:\n  spectralflow align ../shared/data/quaternius-animals/Horse.glb --template assets/template-quadruped.obj --features wks --out horse-aligned.safetensors"
    )]
    Align(align::AlignArgs),
    /// Build or inspect a spectral training data set (aligned ΔC windows).
    #[command(
        after_help = "Example:\n  spectralflow dataset build --source ../shared/data/quaternius-animals --holdout wolf --out D.safetensors"
    )]
    Dataset {
        #[command(subcommand)]
        command: dataset::DatasetCommand,
    },
    /// Train the spectral diffusion model on a data set (DDPM, paper §3.3).
    #[command(
        after_help = "Example:\n  spectralflow train --dataset D.safetensors --out my-model.safetensors --steps 6000"
    )]
    Train(train::TrainArgs),
    /// Generate spectral motion for a mesh and an action with a trained model.
    #[command(
        after_help = "Example:\n  spectralflow sample --mesh ../shared/data/quaternius-animals/Horse.glb --action walk --samples 4 --out horse-walk.safetensors"
    )]
    Sample(sample::SampleArgs),
    /// Animate a static mesh from an action label: GLB (morph targets and skinned), OBJ
    /// frames, a preview GIF.
    #[command(
        after_help = "Example:\n  spectralflow animate --action walk --out walk.glb --preview walk.gif"
    )]
    Animate(animate::AnimateArgs),
    /// Train the action recognizer that `eval` measures recognition, FID and diversity with.
    #[command(
        after_help = "Example:\n  spectralflow train-recognizer --dataset D.safetensors --out my-recognizer.safetensors"
    )]
    TrainRecognizer(eval::TrainRecognizerArgs),
    /// Evaluate a model on a data set's held-out species: recognition, FID, diversity,
    /// multimodality, vertex error, smoothness, ARAP, RMSE, with the real data's ceilings.
    #[command(
        after_help = "Example:\n  spectralflow eval --dataset D.safetensors --samples 3 --windows-per-pair 2 --report report/"
    )]
    Eval(eval::EvalArgs),
    /// Evaluate a model's motion on any mesh (no ground truth): recognition, ARAP, RMSE and the
    /// correspondence confidence.
    #[command(
        after_help = "Example:\n  spectralflow eval-mesh ../shared/data/quaternius-animals/Wolf.glb --action all --samples 6"
    )]
    EvalMesh(eval::EvalMeshArgs),
    /// List the actions a model knows, which of them loop (chained past one window, `--loop`)
    /// and which hold their last pose.
    #[command(after_help = "Example:\n  spectralflow actions --json")]
    Actions(ActionsArgs),
}

#[derive(clap::Args, Debug)]
pub struct ActionsArgs {
    /// The model whose vocabulary to list.
    #[arg(long, default_value = "assets/denoiser.safetensors")]
    pub model: PathBuf,
    /// The recognizer whose training record says which actions the data had clips of.
    #[arg(long, default_value = "assets/recognizer.safetensors")]
    pub recognizer: PathBuf,
    #[arg(long)]
    pub json: bool,
}

/// `spectralflow actions`: the model's labels, each with whether it loops, and what a motion
/// past one window does with it.
fn run_actions(a: &ActionsArgs) -> Result<(), CliError> {
    let model = load_model(&a.model)?;
    // The actions the training data had clips of (the recognizer's record; the model's
    // vocabulary is the whole canonical set).
    let with_clips: Option<Vec<String>> = load_recognizer(&a.recognizer).ok().and_then(|r| {
        r.training["actions"].as_array().map(|v| {
            v.iter()
                .filter_map(|x| x.as_str().map(str::to_string))
                .collect()
        })
    });
    let rows: Vec<serde_json::Value> = model
        .labels
        .iter()
        .map(|l| serde_json::json!({"action": l, "looping": crate::data::actions::is_cyclic(l), "has_training_clips": with_clips.as_ref().map(|c| c.contains(l))}))
        .collect();
    if a.json {
        println!(
            "{}",
            serde_json::json!({"model": a.model.display().to_string(), "window": model.config().frames, "actions": rows})
        );
    } else {
        println!(
            "{} ({} frames per window):",
            a.model.display(),
            model.config().frames
        );
        for r in &rows {
            let clips = if r["has_training_clips"].as_bool() == Some(false) {
                " (no training clip: its motion is not learned)"
            } else {
                ""
            };
            println!(
                "  {:<8} {}{clips}",
                r["action"].as_str().unwrap_or(""),
                if r["looping"].as_bool() == Some(true) {
                    "looping: chained past one window, --loop cuts a cycle"
                } else {
                    "one-shot: holds its last pose past one window"
                }
            );
        }
    }
    Ok(())
}

/// Options shared by every command that builds a basis.
#[derive(clap::Args, Debug, Clone)]
pub struct GeometryArgs {
    /// Number of eigenpairs.
    #[arg(long, default_value_t = 32)]
    pub k: usize,
    /// Which cotangent Laplacian.
    #[arg(long, value_enum, default_value_t = LaplacianArg::IntrinsicDelaunay)]
    pub laplacian: LaplacianArg,
    /// Weld tolerance relative to the bounding-box diagonal.
    #[arg(long, default_value_t = 1e-6)]
    pub weld_tol: f64,
    /// Do not join separate connected components with bridge edges.
    #[arg(long)]
    pub no_bridges: bool,
    /// Accept an eigenbasis that did not converge (its residuals above the tolerance) instead
    /// of failing; the JSON and the summary then carry a warning.
    #[arg(long)]
    pub best_effort: bool,
    /// Print one JSON object on stdout and nothing else.
    #[arg(long)]
    pub json: bool,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum LaplacianArg {
    IntrinsicDelaunay,
    Cotan,
}

impl GeometryArgs {
    pub fn laplacian_options(&self) -> LaplacianOptions {
        LaplacianOptions {
            kind: match self.laplacian {
                LaplacianArg::IntrinsicDelaunay => LaplacianKind::IntrinsicDelaunay,
                LaplacianArg::Cotan => LaplacianKind::Cotan,
            },
            bridge_components: !self.no_bridges,
            ..Default::default()
        }
    }
    /// The weld options, checked (`--weld-tol` finite and in [0, 1)).
    pub fn weld_options(&self) -> Result<WeldOptions, CliError> {
        if !(self.weld_tol.is_finite() && (0.0..1.0).contains(&self.weld_tol)) {
            return Err(CliError::Usage(format!(
                "--weld-tol {}: expected a fraction of the bounding-box diagonal in [0, 1)",
                self.weld_tol
            )));
        }
        Ok(WeldOptions {
            tolerance: self.weld_tol,
        })
    }
}

/// Errors of the command line: any layer's error, with its message.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Mesh(#[from] crate::mesh::MeshError),
    #[error(transparent)]
    Spectrum(#[from] crate::spectrum::SpectrumError),
    #[error(transparent)]
    Reconstruct(#[from] crate::reconstruct::ReconstructError),
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
    #[error(transparent)]
    Checkpoint(#[from] crate::align::checkpoint::CheckpointError),
    #[error("{}: {source}", path.display())]
    Align {
        path: PathBuf,
        source: crate::align::AlignError,
    },
    #[error("{}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Pipeline(#[from] crate::pipeline::PipelineError),
    #[error(transparent)]
    Tensors(#[from] crate::util::tensors::TensorError),
    /// A command line that asks for something impossible (exit code 2).
    #[error("{0}")]
    Usage(String),
    /// A failure that no other variant names: a file's content, a diverged run (exit code 1).
    #[error("{0}")]
    Failed(String),
}

impl CliError {
    /// The process's exit code: 2 for a usage error (an option, an action, a frame count), 1
    /// for a failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            CliError::Usage(_) => 2,
            CliError::Pipeline(e) if e.is_usage() => 2,
            _ => 1,
        }
    }
}

/// Reads the model at `path`, or the built-in copy when `path` is the default one and absent.
pub(crate) fn load_model(path: &std::path::Path) -> Result<crate::denoiser::Model, CliError> {
    Ok(crate::pipeline::load_model(path)?)
}

/// Reads the recognizer at `path`, or the built-in copy as [`load_model`] does.
pub(crate) fn load_recognizer(
    path: &std::path::Path,
) -> Result<crate::eval::recognizer::Recognizer, CliError> {
    Ok(crate::pipeline::load_recognizer(path)?)
}

/// The stored alignments at `path` (or the built-in copy of the default path); `None` when
/// there is no such file.
pub(crate) fn load_alignments(
    path: &std::path::Path,
) -> Result<Option<crate::align::cache::CachedAlignment>, CliError> {
    Ok(crate::pipeline::load_alignments(path)?)
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Actions(a) => run_actions(&a),
        Command::Spectrum(a) => spectrum::run(&a),
        Command::Reconstruct(a) => reconstruct::run(&a),
        Command::Align(a) => align::run(&a),
        Command::Dataset { command } => dataset::run(&command),
        Command::Train(a) => train::run(&a),
        Command::Sample(a) => sample::run(&a),
        Command::Animate(a) => animate::run(&a),
        Command::TrainRecognizer(a) => eval::run_train_recognizer(&a),
        Command::Eval(a) => eval::run_eval(&a),
        Command::EvalMesh(a) => eval::run_eval_mesh(&a),
    }
}
