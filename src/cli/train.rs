//! `spectralflow train --dataset FILE --out MODEL.safetensors [--steps N] [--batch B]
//! [--resume CKPT] [--seed S] [--checkpoint FILE] [--checkpoint-every N] [--log FILE.csv]
//! [--eval-every N] [architecture flags] [--json]`
//!
//! Trains the denoiser on a data set from `spectralflow dataset build`. Every `--checkpoint-every`
//! steps the full training state goes to the checkpoint (default `MODEL.ckpt.safetensors`); a
//! killed run continues exactly with `--resume`. Every `--eval-every` steps the EMA weights are
//! scored on a fixed subset of training windows and on all held-out windows, and a row goes to
//! the CSV log (default `MODEL.csv`). The output holds the EMA weights.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::json;

use super::progress::Progress;
use super::CliError;
use crate::denoiser::diffusion::X0Weighting;
use crate::denoiser::model::Prediction;
use crate::denoiser::train::{Balance, Precision, TrainOptions, Trainer, TrainingSet};
use crate::denoiser::{Config, LossWeights};

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Data set file (`spectralflow dataset build`).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Where the trained model (EMA weights) goes.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 10000)]
    pub steps: usize,
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Continue from a checkpoint (its options win, except --steps).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    #[arg(long, default_value_t = 0x5eed)]
    pub seed: u64,
    /// Checkpoint file (default: OUT with `.ckpt.safetensors`).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    #[arg(long, default_value_t = 250)]
    pub checkpoint_every: usize,
    /// CSV log of train and held-out loss (default: OUT with `.csv`).
    #[arg(long)]
    pub log: Option<PathBuf>,
    #[arg(long, default_value_t = 250)]
    pub eval_every: usize,
    /// Peak learning rate (paper: 2e-4, for 150 epochs on 5 GPUs; in an 800-step trial on the
    /// shared data 6e-4 reached held-out 0.175 against 0.204 for 2e-4, so 5e-4).
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f64,
    #[arg(long, default_value_t = 0.01)]
    pub weight_decay: f64,
    #[arg(long, default_value_t = 300)]
    pub warmup: usize,
    /// λ_smooth of Eq. 10.
    #[arg(long, default_value_t = 0.1)]
    pub lambda_smooth: f64,
    /// Weight of the edge-length (isometry) loss on decoded frames (x₀ models; the data set
    /// must have `edge_basis`).
    #[arg(long, default_value_t = 0.0)]
    pub lambda_edge: f64,
    /// Probability of conditioning a sample on its identity's rest pose instead of its first
    /// frame (`TrainOptions::p_rest`), so that motion can start from a bind pose.
    #[arg(long, default_value_t = 0.0)]
    pub p_rest: f64,
    /// What a `--p-rest` sample learns to do from the rest pose: the drawn window's motion
    /// (`window`), its clip's opening window's (`clip-start`), whichever of the two starts
    /// nearer the rest pose (`nearer`), or the opening where the clip itself opens from the rest
    /// pose and the drawn window elsewhere (`rest-opening`; `TrainOptions::rest_from`).
    #[arg(long, value_enum, default_value_t = crate::denoiser::train::RestFrom::Window)]
    pub rest_from: crate::denoiser::train::RestFrom,
    /// The share of the `--p-rest` samples whose window `--rest-from` chooses; the others keep
    /// the drawn window (`TrainOptions::rest_share`).
    #[arg(long, default_value_t = 1.0)]
    pub rest_share: f64,
    /// Gaussian noise on the normalized first-frame condition (`TrainOptions::c0_noise`).
    #[arg(long, default_value_t = 0.0)]
    pub c0_noise: f64,
    /// Probability of training a sample with the mean shape feature (`TrainOptions::p_feature_drop`).
    #[arg(long, default_value_t = 0.0)]
    pub p_feature_drop: f64,
    /// Probability of dropping the action (classifier-free guidance).
    #[arg(long, default_value_t = 0.1)]
    pub p_uncond: f64,
    /// No time-offset / speed augmentation.
    #[arg(long)]
    pub no_augment: bool,
    /// Channels per coefficient (token width k·d).
    #[arg(long, default_value_t = 8)]
    pub coef_dim: usize,
    #[arg(long, default_value_t = 4)]
    pub layers: usize,
    #[arg(long, default_value_t = 4)]
    pub heads: usize,
    #[arg(long, default_value_t = 2)]
    pub mlp_ratio: usize,
    /// Train without the shape feature (ablation).
    #[arg(long)]
    pub no_shape_feature: bool,
    /// Add the fixed skip `√(1−ᾱ_t) x_t` into ε̂ (see `Config::eps_skip`; off by default).
    #[arg(long)]
    pub eps_skip: bool,
    /// What the network predicts: the noise (`eps`, the paper) or the clean offsets (`x0`).
    #[arg(long, value_enum, default_value = "x0")]
    pub prediction: Prediction,
    /// x₀ models: `x̂₀ = √ᾱ_t x_t + √(1−ᾱ_t)·network` (`Config::x0_skip`), so the prediction
    /// reads its noisy input at low noise by construction.
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub x0_skip: bool,
    /// x₀ models: project x̂₀ onto the N lowest temporal frequencies of the window
    /// (`Config::band_limit`; 0: off).
    #[arg(long, default_value_t = 0)]
    pub band_limit: usize,
    /// Motion history in the condition: the offsets of the frames these many frames before
    /// each window's first one (ascending, comma-separated, each below the window's frames;
    /// `Config::history`), so that a window drawn from a mid-motion frame knows which way the
    /// motion goes. Needs `--first-frame condition`. Empty: none (the shipped F3).
    #[arg(long, value_delimiter = ',')]
    pub history: Vec<usize>,
    /// x₀ models: the loss's weight per timestep, `uniform` (MDM) or `v` (`1/(1−ᾱ_t)`, the
    /// v-prediction loss: low-noise steps trained to denoise).
    #[arg(long, value_enum, default_value = "uniform")]
    pub x0_weighting: X0Weighting,
    /// How the first-frame coefficients enter: one per-sample condition (`condition`,
    /// `Config::first_frame_condition`) or three of each coefficient's six inputs (`token`, the
    /// first shipped model's way).
    #[arg(long, value_enum, default_value = "condition")]
    pub first_frame: FirstFrameArg,
    /// How batches draw windows: `none` (uniformly) or `action` (each action equally often).
    #[arg(long, value_enum, default_value = "action")]
    pub balance: Balance,
    /// The arithmetic of the forward and backward passes: `f32` (the fast path: batch shards in
    /// parallel, about 4× the reference's windows per second at the shipped size on the 2-core
    /// build VM) or `f64` (the reference). A resumed run keeps its checkpoint's.
    #[arg(long, value_enum, default_value = "f32")]
    pub precision: Precision,
    /// Store the weights as f16.
    #[arg(long)]
    pub f16: bool,
    #[arg(long)]
    pub json: bool,
}

/// How the first frame enters the denoiser (`train --first-frame`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum FirstFrameArg {
    Condition,
    Token,
}

/// The shipped architecture for a data set's sizes: x₀ prediction with the first frame as a
/// per-sample condition, d = 8 (token width 256 at k = 32), 4 blocks,
/// 4 heads, MLP ×2 — 3.43 M parameters at k = 32, C = 128.
pub fn default_config(k: usize, frames: usize, actions: usize, feature_dim: usize) -> Config {
    Config {
        k,
        frames,
        coef_dim: 8,
        layers: 4,
        heads: 4,
        mlp_ratio: 2,
        feature_dim,
        actions,
        shape_feature: true,
        eps_skip: false,
        prediction: Prediction::X0,
        first_frame_condition: true,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    }
}

fn with_ext(p: &Path, ext: &str) -> PathBuf {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    p.with_file_name(format!("{stem}.{ext}"))
}

pub fn run(a: &TrainArgs) -> Result<(), CliError> {
    let t0 = Instant::now();
    let err = |e: crate::denoiser::train::TrainError| CliError::Failed(e.to_string());
    for (flag, v) in [
        ("--p-rest", a.p_rest),
        ("--rest-share", a.rest_share),
        ("--p-feature-drop", a.p_feature_drop),
        ("--p-uncond", a.p_uncond),
    ] {
        if !(0.0..=1.0).contains(&v) {
            return Err(CliError::Usage(format!(
                "{flag} {v}: expected a probability in [0, 1]"
            )));
        }
    }
    let set = TrainingSet::open(&a.dataset).map_err(err)?;
    if a.lambda_edge > 0.0 && set.edges.is_empty() {
        return Err(CliError::Usage(format!("--lambda-edge {}: {} has no `edge_basis` (rebuild it with this version of `spectralflow dataset build`)", a.lambda_edge, a.dataset.display())));
    }
    if a.lambda_edge > 0.0 && a.prediction != Prediction::X0 && a.resume.is_none() {
        return Err(CliError::Usage(
            "--lambda-edge needs --prediction x0 (the loss is on the predicted clean frames)"
                .into(),
        ));
    }
    if a.batch == 0 || a.steps == 0 {
        return Err(CliError::Usage(format!(
            "--batch {} and --steps {}: both must be at least 1",
            a.batch, a.steps
        )));
    }
    let ckpt = a
        .checkpoint
        .clone()
        .unwrap_or_else(|| with_ext(&a.out, "ckpt.safetensors"));
    let log = a.log.clone().unwrap_or_else(|| with_ext(&a.out, "csv"));
    let mut tr = match &a.resume {
        Some(p) => Trainer::resume(p, &set, Some(a.steps)).map_err(err)?,
        None => {
            let cfg = Config {
                coef_dim: a.coef_dim,
                layers: a.layers,
                heads: a.heads,
                mlp_ratio: a.mlp_ratio,
                shape_feature: !a.no_shape_feature,
                eps_skip: a.eps_skip,
                prediction: a.prediction,
                first_frame_condition: a.first_frame == FirstFrameArg::Condition,
                x0_skip: a.x0_skip && a.prediction == Prediction::X0,
                band_limit: if a.prediction == Prediction::X0 {
                    a.band_limit
                } else {
                    0
                },
                history: a.history.clone(),
                ..default_config(set.k, set.frames, set.labels.len(), set.feature_dim)
            };
            let opts = TrainOptions {
                steps: a.steps,
                batch: a.batch.max(1),
                lr: a.lr,
                weight_decay: a.weight_decay,
                warmup: a.warmup,
                p_uncond: a.p_uncond,
                loss: LossWeights {
                    lambda_smooth: a.lambda_smooth,
                    lambda_edge: a.lambda_edge,
                    x0_weighting: a.x0_weighting,
                    ..Default::default()
                },
                augment: !a.no_augment,
                seed: a.seed,
                balance: a.balance,
                p_rest: a.p_rest,
                rest_from: a.rest_from,
                rest_share: a.rest_share,
                c0_noise: a.c0_noise,
                p_feature_drop: a.p_feature_drop,
                precision: a.precision,
                ..Default::default()
            };
            Trainer::new(&set, &cfg, &opts).map_err(err)?
        }
    };
    // The log: a fresh run starts it; a resumed run keeps the rows up to its step.
    let header = "step,lr,loss,diffusion,smooth,grad_norm,train_eval_loss,train_eval_diffusion,heldout_loss,heldout_diffusion,heldout_smooth,seconds";
    let mut rows: Vec<String> = Vec::new();
    if a.resume.is_some() {
        if let Ok(text) = std::fs::read_to_string(&log) {
            rows = text
                .lines()
                .skip(1)
                .filter(|l| {
                    l.split(',')
                        .next()
                        .and_then(|s| s.parse::<usize>().ok())
                        .is_some_and(|s| s <= tr.step)
                })
                .map(str::to_string)
                .collect();
        }
    }
    let write_log = |rows: &[String]| -> Result<(), CliError> {
        crate::util::write::write_atomic(&log, |f| {
            writeln!(f, "{header}")?;
            for r in rows {
                writeln!(f, "{r}")?;
            }
            Ok(())
        })
        .map_err(|source| CliError::Write {
            path: log.clone(),
            source,
        })
    };
    let train_eval: Vec<_> = (0..set.train.len())
        .step_by((set.train.len() / 64).max(1))
        .map(|i| set.train[i])
        .collect();
    let progress = Progress::new(a.json);
    progress.stage(&format!(
        "training {} parameters on {} windows ({} held out)",
        tr.layout.len,
        set.train.len(),
        set.heldout.len()
    ));
    let start_step = tr.step;
    let mut last = None;
    let mut ema_loss = None::<f64>;
    while tr.step < tr.opts.steps {
        let r = tr.step(&set);
        if !r.loss.total.is_finite() {
            return Err(CliError::Failed(format!(
                "training diverged at step {}: loss {}",
                r.step, r.loss.total
            )));
        }
        ema_loss = Some(ema_loss.map_or(r.loss.total, |e| 0.98 * e + 0.02 * r.loss.total));
        progress.fraction(tr.step as f64 / tr.opts.steps as f64);
        progress.message(&format!(
            "step {}/{} loss {:.4} lr {:.2e}",
            tr.step,
            tr.opts.steps,
            ema_loss.unwrap(),
            r.lr
        ));
        if tr.step % a.eval_every.max(1) == 0 || tr.step == tr.opts.steps {
            let te = tr.evaluate_ema(&set, &train_eval, 2);
            let he = tr.evaluate_ema(&set, &set.heldout, 2);
            // No held-out windows: empty cells, not zeros.
            let held = if set.heldout.is_empty() {
                ",,".to_string()
            } else {
                format!("{:.6},{:.6},{:.6}", he.total, he.diffusion, he.smooth)
            };
            rows.push(format!(
                "{},{:.3e},{:.6},{:.6},{:.6},{:.4},{:.6},{:.6},{held},{:.1}",
                r.step,
                r.lr,
                r.loss.total,
                r.loss.diffusion,
                r.loss.smooth,
                r.grad_norm,
                te.total,
                te.diffusion,
                t0.elapsed().as_secs_f64()
            ));
            write_log(&rows)?;
            last = Some((te, he));
        }
        if tr.step % a.checkpoint_every.max(1) == 0 || tr.step == tr.opts.steps {
            tr.save_checkpoint(&ckpt).map_err(err)?;
        }
    }
    let info = json!({
        "dataset": a.dataset.display().to_string(),
        "steps": tr.step,
        "options": tr.opts,
        "train_windows": set.train.len(),
        "heldout_windows": set.heldout.len(),
        "final_train_eval_loss": last.map(|l| l.0.total),
        "final_heldout_loss": last.filter(|_| !set.heldout.is_empty()).map(|l| l.1.total),
        "final_heldout_diffusion": last.filter(|_| !set.heldout.is_empty()).map(|l| l.1.diffusion),
        "seconds_this_run": t0.elapsed().as_secs_f64(),
    });
    let model = tr.model(&set, info.clone());
    model
        .save(&a.out, a.f16)
        .map_err(|e| CliError::Failed(e.to_string()))?;
    progress.finish();
    let report = json!({
        "out": a.out.display().to_string(), "checkpoint": ckpt.display().to_string(), "log": log.display().to_string(),
        "parameters": tr.layout.len, "steps_this_run": tr.step - start_step, "info": info,
    });
    if a.json {
        println!("{report}");
    } else {
        println!(
            "trained {} parameters, steps {}..{} in {:.1} s → {}",
            tr.layout.len,
            start_step,
            tr.step,
            t0.elapsed().as_secs_f64(),
            a.out.display()
        );
        if let Some((te, he)) = last.filter(|_| !set.heldout.is_empty()) {
            println!("EMA loss: train windows {:.5} (diffusion {:.5}), held-out {:.5} (diffusion {:.5}, smooth {:.5})", te.total, te.diffusion, he.total, he.diffusion, he.smooth);
        }
        println!("log {}, checkpoint {}", log.display(), ckpt.display());
    }
    Ok(())
}
