//! `spectralflow train-recognizer`, `spectralflow eval` and `spectralflow eval-mesh`: the
//! action recognizer's training, a model's evaluation on a data set's held-out species (with
//! `--report DIR` a markdown page with tables and plots), and the measures that need no ground
//! truth on any mesh.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::ValueEnum;
use serde_json::json;

use super::progress::Progress;
use super::sample::{backend, sampling_device, SamplerArgs};
use super::CliError;
use crate::denoiser::train::TrainingSet;
use crate::denoiser::{Model, Sampler};
use crate::eval::identities::{
    fig8_windows, prepped, reprepare, template_and_descriptor, trajectories, Prepped,
};
use crate::eval::recognizer::{train, Recognizer, RecognizerTraining};
use crate::eval::report::{write_report, Fig8, ReportInputs};
use crate::eval::{evaluate, EvalOptions, MeshDecoder};
use crate::pipeline::Animator;

fn usage(e: impl std::fmt::Display) -> CliError {
    CliError::Usage(e.to_string())
}

fn failed(e: impl std::fmt::Display) -> CliError {
    CliError::Failed(e.to_string())
}

fn open_set(path: &Path) -> Result<TrainingSet, CliError> {
    TrainingSet::open(path).map_err(failed)
}

#[derive(clap::Args, Debug)]
pub struct TrainRecognizerArgs {
    /// Data set file (`spectralflow dataset build`); trained on its training split, scored on
    /// its held-out species.
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long, default_value = "assets/recognizer.safetensors")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1500)]
    pub steps: usize,
    #[arg(long, default_value_t = 128)]
    pub batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 64)]
    pub hidden: usize,
    #[arg(long, default_value_t = 64)]
    pub features: usize,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    #[arg(long, default_value_t = 250)]
    pub eval_every: usize,
    /// Decoupled weight decay of the matrices.
    #[arg(long, default_value_t = 0.05)]
    pub weight_decay: f64,
    /// Gaussian noise (standard deviation, in normalized units) added to the inputs in training.
    #[arg(long, default_value_t = 0.3)]
    pub noise: f64,
    /// CSV log (default: OUT with `.csv`, `-training.csv` for the default name).
    #[arg(long)]
    pub log: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

pub fn run_train_recognizer(args: &TrainRecognizerArgs) -> Result<(), CliError> {
    let t0 = Instant::now();
    let progress = Progress::new(args.json);
    progress.stage(&format!("reading {}", args.dataset.display()));
    let set = open_set(&args.dataset)?;
    if args.steps == 0
        || args.batch == 0
        || args.eval_every == 0
        || !(args.lr > 0.0 && args.lr.is_finite())
    {
        return Err(usage(
            "--steps, --batch and --eval-every must be ≥ 1 and --lr positive",
        ));
    }
    let opts = RecognizerTraining {
        steps: args.steps,
        batch: args.batch,
        lr: args.lr,
        hidden: args.hidden,
        features: args.features,
        seed: args.seed,
        eval_every: args.eval_every,
        weight_decay: args.weight_decay,
        noise: args.noise,
    };
    progress.stage(&format!(
        "training the recognizer ({} windows)",
        set.train.len()
    ));
    let (rec, log) = train(&set, &opts, &mut |row, f| {
        progress.message(&format!(
            "step {}: train acc {:.3}, held-out acc {:.3}",
            row.step, row.train_accuracy, row.heldout_accuracy
        ));
        progress.fraction(f);
    })
    .map_err(failed)?;
    rec.save(&args.out).map_err(failed)?;
    let log_path = args.log.clone().unwrap_or_else(|| {
        let s = args.out.with_extension("").display().to_string();
        PathBuf::from(format!(
            "{}-training.csv",
            s.trim_end_matches(".safetensors")
        ))
    });
    let mut csv = String::from("step,train_loss,train_accuracy,heldout_loss,heldout_accuracy\n");
    for r in &log {
        csv += &format!(
            "{},{:.6},{:.4},{:.6},{:.4}\n",
            r.step, r.train_loss, r.train_accuracy, r.heldout_loss, r.heldout_accuracy
        );
    }
    crate::util::write::write_atomic(&log_path, |w| w.write_all(csv.as_bytes())).map_err(
        |source| CliError::Write {
            path: log_path.clone(),
            source,
        },
    )?;
    progress.finish();
    let last = log.last().expect("at least one row");
    let report = json!({"out": args.out.display().to_string(), "log": log_path.display().to_string(), "parameters": rec.params.len(), "train_windows": set.train.len(), "heldout_windows": set.heldout.len(),
        "train_accuracy": last.train_accuracy, "heldout_accuracy": last.heldout_accuracy, "heldout_loss": last.heldout_loss, "seconds": t0.elapsed().as_secs_f64()});
    if args.json {
        println!("{report}");
    } else {
        println!("recognizer ({} parameters) → {}: held-out accuracy {:.3} (loss {:.3}) on {} windows, last train accuracy {:.3}; {:.1} s", rec.params.len(), args.out.display(), last.heldout_accuracy, last.heldout_loss, set.heldout.len(), last.train_accuracy, t0.elapsed().as_secs_f64());
    }
    Ok(())
}

/// How `eval` and `eval-mesh` sample.
#[derive(clap::Args, Debug)]
pub struct GenerationArgs {
    /// Trained denoiser.
    #[arg(long, default_value = "assets/denoiser.safetensors")]
    pub model: PathBuf,
    /// Action recognizer (`spectralflow train-recognizer`).
    #[arg(long, default_value = "assets/recognizer.safetensors")]
    pub recognizer: PathBuf,
    #[command(flatten)]
    pub draw: SamplerArgs,
    /// Samples per evaluated window (eval) or per action (eval-mesh).
    #[arg(long, default_value_t = 10)]
    pub samples: usize,
    /// Which window of a rollout to judge: 1 is the model's draw from each real window's first
    /// frame (eval) or from the mesh's rest pose (eval-mesh); 2, 3, … each window after it,
    /// drawn from the last frame of the one before (how `animate` makes motions longer than a
    /// window), judged relative to its own first frame; past 1 only the looping actions
    /// (`data::actions::CYCLIC`), which are the ones chained.
    #[arg(long, default_value_t = 1)]
    pub window: usize,
    /// Descriptors for the alignments (as `align`; what the training data used).
    #[arg(long)]
    pub features: Option<String>,
    /// Print one JSON object on stdout and nothing else.
    #[arg(long)]
    pub json: bool,
}

impl GenerationArgs {
    fn sampler(&self) -> Result<Sampler, CliError> {
        self.draw.request("", None, self.samples)?;
        Ok(self.draw.sampler())
    }
    fn load(&self) -> Result<(Model, Recognizer), CliError> {
        let model = super::load_model(&self.model)?;
        let rec = super::load_recognizer(&self.recognizer)?;
        if rec.config.labels != model.labels
            || rec.config.k != model.config().k
            || rec.config.frames != model.config().frames
        {
            return Err(failed(format!(
                "{} (k {}, T {}) and {} (k {}, T {}) have other vocabularies or sizes",
                self.recognizer.display(),
                rec.config.k,
                rec.config.frames,
                self.model.display(),
                model.config().k,
                model.config().frames
            )));
        }
        Ok((model, rec))
    }
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq)]
pub enum Split {
    Val,
    Train,
}

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    pub gen: GenerationArgs,
    /// Data set file (`spectralflow dataset build`).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Which windows: the held-out species (val) or the training ones (train).
    #[arg(long, value_enum, default_value_t = Split::Val)]
    pub split: Split,
    /// Windows evaluated per (identity, action) pair, evenly spaced among its windows.
    #[arg(long, default_value_t = 3)]
    pub windows_per_pair: usize,
    /// Use at most this many of the split's windows (every n-th), e.g. for the training split.
    #[arg(long)]
    pub max_windows: Option<usize>,
    /// Skip ARAP and RMSE (they re-align each identity's rest mesh from its source, which needs
    /// the data set's source files and the correspondence network).
    #[arg(long)]
    pub no_meshes: bool,
    /// The data set builder's `--seed` (augmented identities are rebuilt with it).
    #[arg(long, default_value_t = 0x5eed)]
    pub augment_seed: u64,
    /// Write a markdown report with tables and plots into this folder.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// The denoiser's training log, plotted in the report.
    #[arg(long, default_value = "assets/denoiser-training.csv")]
    pub training_log: PathBuf,
    /// The action plotted in the report's Fig. 8 analogue (default: walk when three or more
    /// species have it, else the action with the most species).
    #[arg(long)]
    pub pca_action: Option<String>,
}

pub fn run_eval(args: &EvalArgs) -> Result<(), CliError> {
    let t0 = Instant::now();
    let g = &args.gen;
    let progress = Progress::new(g.json);
    let sampler = g.sampler()?;
    progress.stage("loading the model, the recognizer and the data set");
    let (model, rec) = g.load()?;
    let set = open_set(&args.dataset)?;
    if set.alignment != model.alignment {
        return Err(failed(format!("{} was aligned with {}, but {} was trained on data aligned with {}: its coefficients would not mean what the model learned", args.dataset.display(), set.alignment.describe(), g.model.display(), model.alignment.describe())));
    }
    let mut windows = match args.split {
        Split::Val => set.heldout.clone(),
        Split::Train => set.train.clone(),
    };
    if windows.is_empty() {
        return Err(failed(format!(
            "{}: the {:?} split has no windows",
            args.dataset.display(),
            args.split
        )));
    }
    if let Some(m) = args.max_windows.filter(|&m| m > 0 && m < windows.len()) {
        let step = windows.len().div_ceil(m);
        windows = windows.into_iter().step_by(step).collect();
    }
    // Checked before the long part.
    let pca_action = match &args.pca_action {
        Some(name) => Some(
            set.labels
                .iter()
                .position(|l| l.eq_ignore_ascii_case(name))
                .ok_or_else(|| {
                    usage(format!(
                        "--pca-action `{name}`: the data set knows {}",
                        set.labels.join(", ")
                    ))
                })?,
        ),
        None => None,
    };
    let opts = EvalOptions {
        samples: g.samples,
        windows_per_pair: args.windows_per_pair,
        sampler,
        guidance: g.draw.guidance(),
        rollout_guidance: g.draw.rollout_guidance(),
        seed: g.draw.seed,
        shape_feature: g.draw.shape_feature,
        anchor: !g.draw.no_anchor,
        isometry: g.draw.isometry(),
        window: g.window,
        chain: g.draw.chain,
        seam_ease: g.draw.seam_ease,
        pace: g.draw.pace(),
        condition_clamp: g.draw.condition_clamp(),
        ..Default::default()
    };
    // Meshes for ARAP / RMSE (and the report's Fig. 8).
    let mut prepared = BTreeMap::<usize, Prepped>::new();
    let mut skipped = Vec::new();
    let needs_fig8 = args.report.is_some();
    let mut fig8_by_action = BTreeMap::new();
    if !args.no_meshes || needs_fig8 {
        progress.stage("template descriptors");
        let (template, descriptor, bopts) = template_and_descriptor(g.features.as_deref(), set.k)?;
        let mut wanted: Vec<usize> = if args.no_meshes {
            Vec::new()
        } else {
            windows
                .iter()
                .map(|w| set.clips[w.clip].identity)
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect()
        };
        if needs_fig8 {
            fig8_by_action = fig8_windows(&set);
            wanted.extend(fig8_by_action.values().flatten().map(|x| x.0));
            wanted.sort();
            wanted.dedup();
        }
        for (i, &id) in wanted.iter().enumerate() {
            progress.stage(&format!(
                "re-aligning {} ({}/{})",
                set.identities[id],
                i + 1,
                wanted.len()
            ));
            match reprepare(&set, id, &template, &descriptor, &bopts, args.augment_seed) {
                Ok((mesh, prep)) => {
                    prepared.insert(id, prepped(&mesh, prep));
                }
                Err(why) => skipped.push(json!({"identity": set.identities[id], "reason": why})),
            }
        }
    }
    let decoders: BTreeMap<usize, &MeshDecoder> = if args.no_meshes {
        BTreeMap::new()
    } else {
        let split_ids: std::collections::BTreeSet<usize> =
            windows.iter().map(|w| set.clips[w.clip].identity).collect();
        prepared
            .iter()
            .filter(|(id, _)| split_ids.contains(id))
            .map(|(&id, p)| (id, &p.decoder))
            .collect()
    };
    let ev = evaluate(
        &model,
        &rec,
        &set,
        &windows,
        &decoders,
        &opts,
        &mut |msg, f| {
            progress.message(msg);
            progress.fraction(f);
        },
    )
    .map_err(failed)?;
    let mut report_path = None;
    if let Some(dir) = &args.report {
        progress.stage(&format!("writing the report into {}", dir.display()));
        let plotted = match pca_action {
            Some(a) => Some(a),
            None => set
                .labels
                .iter()
                .position(|l| l == "walk")
                .filter(|a| fig8_by_action.get(a).is_some_and(|v| v.len() >= 3))
                .or_else(|| {
                    fig8_by_action
                        .iter()
                        .max_by_key(|(_, v)| v.len())
                        .map(|(a, _)| *a)
                }),
        };
        let fig8 = plotted.map(|plotted| {
            let mut per_action = Vec::new();
            for (&a, ws) in &fig8_by_action {
                let species: Vec<crate::eval::report::SpeciesTrajectory> = ws
                    .iter()
                    .filter_map(|(id, w)| {
                        let (aligned, raw) = trajectories(&set, w, prepared.get(id)?);
                        Some((set.identities[*id].clone(), aligned, raw))
                    })
                    .collect();
                per_action.push((set.labels[a].clone(), species));
            }
            Fig8 {
                plotted: set.labels[plotted].clone(),
                per_action,
            }
        });
        let denoiser_log = std::fs::read_to_string(&args.training_log).ok();
        let inputs = ReportInputs {
            evaluation: &ev,
            model: &g.model,
            recognizer: &rec,
            recognizer_path: &g.recognizer,
            dataset: &args.dataset,
            split: format!("{:?}", args.split).to_lowercase(),
            denoiser_log: denoiser_log.as_deref(),
            fig8,
            command: std::env::args().collect::<Vec<_>>().join(" "),
        };
        // Staged and moved into the folder together: a failure leaves no half report.
        let write = |source| CliError::Write {
            path: dir.clone(),
            source,
        };
        let mut stage = crate::util::write::Staging::new();
        let staged = stage.folder(dir).map_err(write)?;
        let md = write_report(&staged, &inputs).map_err(write)?;
        let files: Vec<PathBuf> = std::fs::read_dir(&staged)
            .map_err(write)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .collect();
        stage.adopt(&files);
        stage.commit().map_err(write)?;
        report_path = Some(dir.join(md.file_name().unwrap_or_default()));
    }
    progress.finish();
    if ev.isometry_skipped > 0 && !g.json {
        let need = match opts.isometry.map(|o| o.kind) {
            Some(crate::reconstruct::isometry::IsometryKind::Arap) => {
                "its identity's mesh (not with --no-meshes)"
            }
            _ => "the data set's edge rows (rebuild it with this version of `dataset build`)",
        };
        eprintln!("warning: the --isometry restoration was not applied to {} of the samples: it needs {need}", ev.isometry_skipped);
    }
    let mut out = serde_json::to_value(&ev).expect("serializable");
    out["mesh_skipped"] = json!(skipped);
    out["model"] = json!(g.model.display().to_string());
    out["dataset"] = json!(args.dataset.display().to_string());
    out["split"] = json!(format!("{:?}", args.split).to_lowercase());
    out["sampler"] = json!(format!("{sampler:?}"));
    out["report"] = json!(report_path.map(|p| p.display().to_string()));
    out["seconds_total"] = json!(t0.elapsed().as_secs_f64());
    if g.json {
        println!("{out}");
    } else {
        print!("{}", crate::eval::report::summary_table(&ev));
        for s in &skipped {
            eprintln!("no ARAP/RMSE for {}: {}", s["identity"], s["reason"]);
        }
        println!(
            "{} windows of {} identities, {} samples; {:.1} s",
            ev.overall.windows,
            ev.identities.len(),
            ev.overall.samples,
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct EvalMeshArgs {
    /// Any mesh (OBJ, OFF, PLY, glTF/GLB, gzip'd text formats).
    pub mesh: PathBuf,
    /// An action of the model's vocabulary, or `all` (every action the recognizer was trained on).
    #[arg(long)]
    pub action: String,
    #[command(flatten)]
    pub gen: GenerationArgs,
    /// Stored alignments to use for the mesh they were made for.
    #[arg(long, default_value = "assets/template-alignment.safetensors")]
    pub alignment: PathBuf,
    /// Run the sampler on the wgpu adapter even when it is a software one.
    #[arg(long, conflicts_with = "cpu")]
    pub gpu: bool,
    /// The CPU reference even when a GPU adapter exists.
    #[arg(long)]
    pub cpu: bool,
}

pub fn run_eval_mesh(args: &EvalMeshArgs) -> Result<(), CliError> {
    let t0 = Instant::now();
    let g = &args.gen;
    let progress = Progress::new(g.json);
    let request = g.draw.request("", None, g.samples)?;
    let (model, rec) = g.load()?;
    let animator = Animator::new(model, &g.model)?;
    let model = &animator.model;
    let present: Vec<String> = rec.training["actions"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|v| v.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_else(|| model.labels.clone());
    let actions: Vec<usize> = if args.action.eq_ignore_ascii_case("all") {
        present
            .iter()
            .filter_map(|l| model.action_index(l))
            .collect()
    } else {
        vec![animator
            .action(&args.action)
            .map_err(|e| usage(format!("{e} (or `all`)")))?]
    };
    // Past the first window only looping actions chain windows (one-shot ones hold a pose).
    let actions: Vec<usize> = if g.window > 1 {
        let cyclic: Vec<usize> = actions
            .iter()
            .copied()
            .filter(|&a| crate::data::actions::is_cyclic(&model.labels[a]))
            .collect();
        if cyclic.is_empty() {
            return Err(usage(format!("--window {}: `{}` is a one-shot action, held past its first window (windows after the first exist for {})", g.window, args.action, crate::data::actions::CYCLIC.join(", "))));
        }
        cyclic
    } else {
        actions
    };
    progress.stage(&format!("preparing {}", args.mesh.display()));
    let input = crate::pipeline::MeshInput::load(&args.mesh)?;
    let animator = super::sample::with_descriptors(
        animator.with_alignments(super::load_alignments(&args.alignment).ok().flatten()),
        &input.mesh,
        g.features.as_deref(),
    )?;
    let prep = animator.prepare(&input.mesh, &args.mesh, &progress)?;
    let backend = backend(args.cpu, args.gpu, g.json)?;
    let device = sampling_device(
        &backend,
        args.gpu,
        crate::gpu::denoiser::WeightStorage::F32,
        g.json,
    );
    let ev = crate::eval::mesh::evaluate_mesh(
        &animator,
        &prep,
        &input.mesh,
        &rec,
        &actions,
        g.window,
        &request,
        device,
        &progress,
    )?;
    progress.finish();
    let al = &prep.alignment;
    let mut out = serde_json::to_value(&ev).expect("serializable");
    let meta = json!({
        "mesh": args.mesh.display().to_string(), "vertices": input.mesh.vertex_count(), "model": g.model.display().to_string(), "recognizer": g.recognizer.display().to_string(),
        "sampler": format!("{:?}", request.sampler), "guidance": request.guidance, "rest_guidance": request.rest_guidance(), "rollout_guidance": request.rollout_guidance(), "seed": g.draw.seed, "samples_per_action": g.samples, "window": g.window, "chain": request.chain, "seam_ease": request.seam_ease, "pace": request.pace, "condition_clamp": request.condition_clamp,
        "correspondence": {"condition_number": al.condition_number, "descriptor_similarity": al.descriptor_similarity, "symmetry_flip": al.symmetry_flip},
        "seconds": t0.elapsed().as_secs_f64(),
    });
    for (k, v) in meta.as_object().expect("an object") {
        out[k] = v.clone();
    }
    if g.json {
        println!("{out}");
    } else {
        println!("{}: {} vertices, T condition number {:.1}, rest coefficients |z| max {:.1} (rms {:.2}) against the training shapes", args.mesh.display(), input.mesh.vertex_count(), al.condition_number, ev.rest_coefficients_z.max, ev.rest_coefficients_z.rms);
        println!(
            "{:<8} {:>8} {:>8} {:>8}  predicted",
            "action", "recog.", "ARAP", "RMSE"
        );
        for (name, v) in &ev.per_action {
            println!(
                "{:<8} {:>8.3} {:>8.4} {:>8.4}  {:?}",
                name, v.recognition_accuracy, v.arap, v.rmse, v.predicted
            );
        }
        println!(
            "overall: recognition {:.3}, ARAP {:.4}, RMSE {:.4}; {:.1} s",
            ev.recognition_accuracy,
            ev.arap,
            ev.rmse,
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
