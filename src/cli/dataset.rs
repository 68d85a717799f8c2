//! `spectralflow dataset build --source PATH... --out FILE [--k 32] [--frames 25] [--fps F]
//! [--features PATH.pth|wks] [--template MESH] [--holdout NAME,...] [--augment N] [--seed S]
//! [--vocabulary FILE] [--json]`
//! and `spectralflow dataset stats FILE [--json]`.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde_json::json;

use super::align::descriptor_from_arg;
use super::progress::Progress;
use super::CliError;
use crate::align::{AlignOptions, Template};
use crate::data::actions::Vocabulary;
use crate::data::dataset::{build, BuildOptions};
use crate::mesh::{Mesh, WeldOptions};
use crate::util::tensors::{Dtype, TensorFile};

#[derive(clap::Subcommand, Debug)]
pub enum DatasetCommand {
    /// Build a spectral data set from animated sources.
    Build(Box<BuildArgs>),
    /// Summarize a built data set.
    Stats(StatsArgs),
}

#[derive(clap::Args, Debug)]
pub struct BuildArgs {
    /// Animated .glb/.gltf files, .anime files, folders of OBJ frames, or folders of such files.
    #[arg(long, required = true, num_args = 1..)]
    pub source: Vec<PathBuf>,
    /// Output .safetensors file.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 32)]
    pub k: usize,
    /// Window length T.
    #[arg(long, default_value_t = 25)]
    pub frames: usize,
    /// Sampling rate of glTF clips (frames per second).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Descriptors for the alignment (default smal.pth, see `align`).
    #[arg(long)]
    pub features: Option<String>,
    /// The reference template (default: the project's, assets/template-quadruped.obj).
    #[arg(long)]
    pub template: Option<PathBuf>,
    /// Identities (file-stem prefixes, case-insensitive) held out for validation.
    #[arg(long, value_delimiter = ',')]
    pub holdout: Vec<String>,
    /// Identities (file-stem prefixes, case-insensitive) left out entirely.
    #[arg(long, value_delimiter = ',')]
    pub exclude: Vec<String>,
    /// `BODY=RIG` (file stems in one source folder, repeatable): BODY takes RIG's clips by joint
    /// name instead of the automatic pairing (or its own clips).
    #[arg(long = "rig", value_name = "BODY=RIG")]
    pub rigs: Vec<String>,
    /// Augmented identities per skinned glTF source (segment lengths and girth scaled at random).
    #[arg(long, default_value_t = 0)]
    pub augment: usize,
    /// Seed of the augmentation.
    #[arg(long, default_value_t = 0x5eed)]
    pub seed: u64,
    /// A `pattern = label` file that overrides the clip-name rules.
    #[arg(long)]
    pub vocabulary: Option<PathBuf>,
    /// ZoomOut's extrinsic weight in every alignment (`align --zoomout-extrinsic`; stored in the
    /// data set and in a model trained on it, so `eval` and `animate` align meshes the same way;
    /// 0: intrinsic only, the data of models before O1; 0.5: the shipped model's, docs/method.md
    /// "ZoomOut with an extrinsic term").
    #[arg(long, default_value_t = crate::align::DEFAULT_ZOOMOUT_EXTRINSIC, value_parser = super::align::nonnegative_weight)]
    pub zoomout_extrinsic: f64,
    /// The alignments' `T` (`align --basis-transform`; stored in the data set like the
    /// extrinsic weight; `orthogonal`: the shipped model's data, `fmap`: the models' before O1).
    #[arg(long, default_value = crate::align::DEFAULT_BASIS_TRANSFORM.name(), value_parser = super::align::basis_transform)]
    pub basis_transform: crate::align::BasisTransform,
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct StatsArgs {
    pub file: PathBuf,
    #[arg(long)]
    pub json: bool,
}

pub fn run(c: &DatasetCommand) -> Result<(), CliError> {
    match c {
        DatasetCommand::Build(a) => run_build(a),
        DatasetCommand::Stats(a) => run_stats(a),
    }
}

fn run_build(a: &BuildArgs) -> Result<(), CliError> {
    if a.frames < 2 || !(a.fps > 0.0 && a.fps.is_finite()) || a.k == 0 {
        return Err(CliError::Usage(format!(
            "--frames must be ≥ 2, --fps > 0 and --k ≥ 1 (found {}, {}, {})",
            a.frames, a.fps, a.k
        )));
    }
    let progress = Progress::new(a.json);
    let descriptor = descriptor_from_arg(a.features.as_deref())?;
    let vocabulary = match &a.vocabulary {
        Some(p) => Vocabulary::with_file(p).map_err(|e| CliError::Failed(e.to_string()))?,
        None => Vocabulary::default(),
    };
    // The default template is built in: the same mesh as assets/template-quadruped.obj.
    let (template_path, tmesh) = match &a.template {
        Some(p) => (p.clone(), Mesh::load(p, &WeldOptions::default())?.1),
        None => (
            PathBuf::from("assets/template-quadruped.obj"),
            crate::mesh::template::quadruped_mesh(),
        ),
    };
    progress.stage(&format!("template {}", template_path.display()));
    let mut rigs = Vec::new();
    for r in &a.rigs {
        let (b, g) = r
            .split_once('=')
            .filter(|(b, g)| !b.trim().is_empty() && !g.trim().is_empty())
            .ok_or_else(|| {
                CliError::Usage(format!("--rig {r}: expected BODY=RIG (two file stems)"))
            })?;
        rigs.push((b.trim().to_string(), g.trim().to_string()));
    }
    let opts = BuildOptions {
        k: a.k,
        frames: a.frames,
        fps: a.fps,
        holdout: a.holdout.clone(),
        exclude: a.exclude.clone(),
        augment: a.augment,
        seed: a.seed,
        rigs,
        align: AlignOptions {
            k: a.k,
            zoomout_extrinsic: a.zoomout_extrinsic,
            basis_transform: a.basis_transform,
            ..Default::default()
        },
        ..Default::default()
    };
    let template =
        Template::build(tmesh, &descriptor, &opts.align).map_err(|source| CliError::Align {
            path: template_path.clone(),
            source,
        })?;
    let ds = build(
        &a.source,
        &template,
        &descriptor,
        &vocabulary,
        &opts,
        &mut |msg, f| {
            progress.stage(msg);
            progress.fraction(f);
        },
    )
    .map_err(|e| CliError::Failed(e.to_string()))?;
    progress.stage(&format!("writing {}", a.out.display()));
    ds.save(&a.out)?;
    progress.finish();
    let unknown: Vec<String> = ds
        .clips
        .iter()
        .filter(|c| c.action.is_none())
        .map(|c| format!("{}:{}", c.identity, c.clip))
        .collect();
    let bytes = std::fs::metadata(&a.out).map(|m| m.len()).unwrap_or(0);
    let report = json!({
        "out": a.out.display().to_string(),
        "identities": ds.identities.len(),
        "clips": ds.clips.len(),
        "windows": ds.windows.len(),
        "validation_windows": ds.windows.iter().filter(|w| ds.identities[w.identity].validation).count(),
        "unknown_clips": unknown,
        "notes": ds.notes,
        "k": ds.k, "frames": ds.frames, "fps": ds.fps,
        "rms_error_max": ds.clips.iter().map(|c| c.rms_error).fold(0.0, f64::max),
        "bytes": bytes,
        "seconds": ds.seconds,
    });
    if a.json {
        println!("{report}");
    } else {
        println!(
            "{} identities, {} clips, {} windows of {} frames → {} ({:.1} MB) in {:.1} s",
            ds.identities.len(),
            ds.clips.len(),
            ds.windows.len(),
            ds.frames,
            a.out.display(),
            bytes as f64 / 1e6,
            ds.seconds
        );
        for n in &ds.notes {
            eprintln!("note: {n}");
        }
        if !unknown.is_empty() {
            eprintln!("warning: {} clip(s) have no action label and were left out: {} (add rules with --vocabulary)", unknown.len(), unknown.join(", "));
        }
    }
    Ok(())
}

fn run_stats(a: &StatsArgs) -> Result<(), CliError> {
    let file = TensorFile::open(&a.file)?;
    let bad = |what: String| CliError::Failed(format!("{}: {what}", a.file.display()));
    if file.meta("format") != Some("spectralflow-dataset-1") {
        return Err(bad(
            "not a spectralflow data set (metadata format ≠ spectralflow-dataset-1)".into(),
        ));
    }
    let meta = file.metadata();
    let ints = |name: &str| -> Result<Vec<i64>, CliError> {
        let t = file.tensor(name, &[Dtype::I64], "")?;
        Ok(t.data.into_iter().map(|x| x as i64).collect())
    };
    let labels: Vec<String> =
        serde_json::from_str(meta.get("vocabulary").map(String::as_str).unwrap_or("[]"))
            .map_err(|e| bad(format!("vocabulary: {e}")))?;
    let idents: Vec<serde_json::Value> =
        serde_json::from_str(meta.get("identities").map(String::as_str).unwrap_or("[]"))
            .map_err(|e| bad(format!("identities: {e}")))?;
    let clips: Vec<serde_json::Value> =
        serde_json::from_str(meta.get("clips").map(String::as_str).unwrap_or("[]"))
            .map_err(|e| bad(format!("clips: {e}")))?;
    let (wa, wi, ws) = (
        ints("window_action")?,
        ints("window_identity")?,
        ints("window_split")?,
    );
    if wa.len() != wi.len() || wa.len() != ws.len() {
        return Err(bad(format!(
            "window_action, window_identity and window_split have {}, {} and {} entries",
            wa.len(),
            wi.len(),
            ws.len()
        )));
    }
    for (name, v, n) in [
        ("window_action", &wa, labels.len()),
        ("window_identity", &wi, idents.len()),
    ] {
        if let Some(i) = v.iter().position(|&x| x < 0 || x as usize >= n) {
            return Err(bad(format!(
                "`{name}` entry {i} is {}, expected an index below {n}",
                v[i]
            )));
        }
    }
    let mut by_action: BTreeMap<String, usize> = BTreeMap::new();
    let mut by_identity: BTreeMap<String, usize> = BTreeMap::new();
    for (&act, &id) in wa.iter().zip(&wi) {
        *by_action
            .entry(
                labels
                    .get(act as usize)
                    .cloned()
                    .unwrap_or_else(|| format!("#{act}")),
            )
            .or_insert(0) += 1;
        *by_identity
            .entry(
                idents
                    .get(id as usize)
                    .and_then(|v| v["name"].as_str())
                    .unwrap_or("?")
                    .to_string(),
            )
            .or_insert(0) += 1;
    }
    // Per source folder (an identity's source file's parent folder, or the source itself when
    // it is a folder of frames): windows and the mean reconstruction error of its clips.
    let folder_of = |src: &str| {
        let p = std::path::Path::new(src);
        let dir = if p.extension().is_some() {
            p.parent().unwrap_or(p)
        } else {
            p
        };
        dir.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| src.to_string())
    };
    let source_of_identity: BTreeMap<String, String> = idents
        .iter()
        .filter_map(|v| {
            Some((
                v["name"].as_str()?.to_string(),
                folder_of(v["source"].as_str()?),
            ))
        })
        .collect();
    let mut by_source: BTreeMap<String, usize> = BTreeMap::new();
    for &id in &wi {
        let name = idents
            .get(id as usize)
            .and_then(|v| v["name"].as_str())
            .unwrap_or("?");
        *by_source
            .entry(
                source_of_identity
                    .get(name)
                    .cloned()
                    .unwrap_or_else(|| "?".into()),
            )
            .or_insert(0) += 1;
    }
    let mut err_by_source: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for c in &clips {
        let src = c["identity"]
            .as_str()
            .and_then(|n| source_of_identity.get(n))
            .cloned()
            .unwrap_or_else(|| "?".into());
        let e = err_by_source.entry(src).or_insert((0.0, 0));
        e.0 += c["rms_error"].as_f64().unwrap_or(0.0);
        e.1 += 1;
    }
    let mut errs: Vec<f64> = clips
        .iter()
        .filter_map(|c| c["rms_error"].as_f64())
        .collect();
    errs.sort_by(f64::total_cmp);
    let q = |p: f64| {
        if errs.is_empty() {
            0.0
        } else {
            errs[((errs.len() - 1) as f64 * p).round() as usize]
        }
    };
    let mut err_by_action: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for c in &clips {
        let a = c["action"].as_str().unwrap_or("(unlabelled)").to_string();
        let e = err_by_action.entry(a).or_insert((0.0, 0));
        e.0 += c["rms_error"].as_f64().unwrap_or(0.0);
        e.1 += 1;
    }
    let report = json!({
        "file": a.file.display().to_string(),
        "k": meta.get("k"), "frames": meta.get("frames"), "fps": meta.get("fps"),
        "template_fingerprint": meta.get("template_fingerprint"), "features": meta.get("features"),
        "identities": idents.len(), "sequences": clips.len(), "windows": wa.len(),
        "validation_windows": ws.iter().filter(|&&s| s == 1).count(),
        "windows_per_action": by_action, "windows_per_identity": by_identity,
        "rms_error": {"min": q(0.0), "median": q(0.5), "p90": q(0.9), "max": q(1.0)},
        "rms_error_per_action": err_by_action.iter().map(|(k, (s, n))| (k.clone(), s / *n as f64)).collect::<BTreeMap<_, _>>(),
        "windows_per_source": by_source,
        "rms_error_per_source": err_by_source.iter().map(|(k, (s, n))| (k.clone(), s / *n as f64)).collect::<BTreeMap<_, _>>(),
    });
    if a.json {
        println!("{report}");
    } else {
        println!(
            "{}: {} identities, {} sequences, {} windows ({} validation)",
            a.file.display(),
            idents.len(),
            clips.len(),
            wa.len(),
            report["validation_windows"]
        );
        println!("windows per action: {by_action:?}");
        println!("windows per identity: {by_identity:?}");
        println!("reconstruction rms error (template units): min {:.4}, median {:.4}, p90 {:.4}, max {:.4}", q(0.0), q(0.5), q(0.9), q(1.0));
        for (k, (s, n)) in &err_by_action {
            println!("  {k}: mean {:.4} over {n} sequences", s / *n as f64);
        }
        println!("per source folder (windows, mean reconstruction rms error):");
        for (k, (s, n)) in &err_by_source {
            println!(
                "  {k}: {} windows, {:.4} over {n} sequences",
                by_source.get(k).copied().unwrap_or(0),
                s / *n as f64
            );
        }
    }
    Ok(())
}
