//! `spectralflow animate [MESH] --action ACTION [--frames 25] [--seed S] [--steps 50]
//! [--guidance G] [--model MODEL] --out FILE.glb [--skinned FILE.glb] [--obj-dir DIR]
//! [--preview FILE.gif] [--json]`
//!
//! The whole product, as [`crate::pipeline::Animator::animate`] does it (load and weld the
//! mesh, its basis, the alignment to the template or the stored one, `Ĉ_0`, sampling,
//! `V̂_t = φ̃(Ĉ_0 + ΔĈ_t)`, the deformation graph on the full-resolution mesh, skinning), then
//! the exports on the input's own topology and frame. With no MESH it animates
//! `assets/template-quadruped.obj` with the shipped model. This file parses and prints.

use std::path::PathBuf;
use std::time::Instant;

use serde_json::json;

use super::progress::Progress;
use super::sample::SamplingArgs;
use super::CliError;
use crate::pipeline::{AnimateRequest, Animator, MeshInput, HIGH_CONDITION};
use crate::util::write::Staging;

#[derive(clap::Args, Debug)]
pub struct AnimateArgs {
    /// The static mesh to animate (OBJ, OFF, PLY, glTF/GLB, gzip'd text formats); default: the
    /// demo template in assets/.
    pub mesh: Option<PathBuf>,
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// Playback rate of the clip (the training data's rate).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Stored alignments to use for the mesh they were made for.
    #[arg(long, default_value = "assets/template-alignment.safetensors")]
    pub alignment: PathBuf,
    /// Deformation-graph nodes.
    #[arg(long, default_value_t = 128)]
    pub nodes: usize,
    /// The GLB with one morph target per frame.
    #[arg(long)]
    pub out: PathBuf,
    /// The skinned GLB (default: OUT with `-skinned` before `.glb`).
    #[arg(long)]
    pub skinned: Option<PathBuf>,
    /// Also write the frames as OBJ files into this folder.
    #[arg(long)]
    pub obj_dir: Option<PathBuf>,
    /// Render a preview: an animated GIF (`.gif`) or PNG frames (`.png`: `<stem>_0000.png`, …).
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Render a contact sheet: `--sheet-frames` frames side by side in one PNG.
    #[arg(long)]
    pub sheet: Option<PathBuf>,
    /// Frames on the contact sheet (evenly spaced, the first and the last included).
    #[arg(long, default_value_t = 8)]
    pub sheet_frames: usize,
    /// Export a seamless loop instead of the whole motion: the stretch after the first window
    /// where the motion comes back to itself (`animate::cycle`), its small residual spread over
    /// it; looping actions only; searched in 73 frames (three windows) unless `--frames` says.
    #[arg(long = "loop")]
    pub cycle: bool,
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: &AnimateArgs) -> Result<(), CliError> {
    let total = Instant::now();
    let sa = &a.sampling;
    let progress = Progress::new(a.json);
    let mesh_path = a
        .mesh
        .clone()
        .unwrap_or_else(|| PathBuf::from(crate::pipeline::DEFAULT_MESH));
    if a.out
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.eq_ignore_ascii_case("glb"))
        != Some(true)
    {
        return Err(CliError::Usage(format!(
            "--out {}: the output must be a .glb file",
            a.out.display()
        )));
    }
    let skinned_path = a.skinned.clone().unwrap_or_else(|| {
        a.out.with_file_name(format!(
            "{}-skinned.glb",
            a.out.file_stem().unwrap_or_default().to_string_lossy()
        ))
    });
    if let Some(p) = &a.preview {
        if !matches!(
            p.extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase)
                .as_deref(),
            Some("gif" | "png")
        ) {
            return Err(CliError::Usage(format!(
                "--preview {}: the preview must be a .gif or .png file",
                p.display()
            )));
        }
    }
    if let Some(p) = &a.sheet {
        if p.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.eq_ignore_ascii_case("png"))
            != Some(true)
        {
            return Err(CliError::Usage(format!(
                "--sheet {}: the contact sheet must be a .png file",
                p.display()
            )));
        }
    }
    if let Some(d) = a.obj_dir.as_ref().filter(|d| d.exists() && !d.is_dir()) {
        return Err(CliError::Usage(format!(
            "--obj-dir {}: exists and is not a folder",
            d.display()
        )));
    }
    let request = AnimateRequest {
        motion: sa.draw.request(&sa.action, sa.frames, 1)?,
        nodes: a.nodes,
        fps: a.fps,
        cycle: a.cycle,
        software_sampler: sa.gpu,
        weight_storage: sa.storage(),
    };

    // Load (the model first: a bad action or frame count fails before any file is written).
    let t = Instant::now();
    progress.stage(&format!("loading {}", sa.model.display()));
    let animator =
        Animator::load(&sa.model)?.with_alignments(super::load_alignments(&a.alignment)?);
    animator.check(&request)?;
    // Output folders are made as needed (the files themselves are written atomically).
    for p in [
        Some(&a.out),
        Some(&skinned_path),
        a.preview.as_ref(),
        a.sheet.as_ref(),
    ]
    .into_iter()
    .flatten()
    {
        if let Some(d) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).map_err(|source| CliError::Write {
                path: d.to_path_buf(),
                source,
            })?;
        }
    }
    progress.stage(&format!("loading {}", mesh_path.display()));
    let input = MeshInput::load(&mesh_path)?;
    let animator = sa.descriptors_for(animator, &input.mesh)?;
    let seconds_load = t.elapsed().as_secs_f64();

    // One device for everything: sampling (hardware adapters, or any with --gpu), decode,
    // skinning and the preview.
    let backend = super::sample::backend(sa.cpu, sa.gpu, a.json)?;
    super::sample::sampling_device(&backend, sa.gpu, sa.storage(), a.json);
    let anim = animator.animate(&input, &request, &backend, &progress)?;

    // Exports, staged beside their targets and moved into place together at the end: all of
    // them appear, or (on an error or an interrupt) none.
    let t = Instant::now();
    progress.stage("export");
    let mut stage = Staging::new();
    let staging = |p: &std::path::Path| {
        let path = p.to_path_buf();
        move |source| CliError::Write { path, source }
    };
    anim.write_glb_morph(&stage.file(&a.out).map_err(staging(&a.out))?)?;
    anim.write_glb_skinned(&stage.file(&skinned_path).map_err(staging(&skinned_path))?)?;
    let objs = match &a.obj_dir {
        Some(dir) => {
            let files = anim.write_obj(&stage.folder(dir).map_err(staging(dir))?)?;
            stage.adopt(&files)
        }
        None => Vec::new(),
    };
    let seconds_export = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut previews = Vec::new();
    let mut renderer = None;
    // The staged path of an output whose renderer may write several files beside it.
    let mut staged_in_folder = |p: &std::path::Path| -> Result<std::path::PathBuf, CliError> {
        Ok(stage
            .folder(p.parent().unwrap_or(std::path::Path::new(".")))
            .map_err(staging(p))?
            .join(p.file_name().unwrap_or_default()))
    };
    let preview_at = a
        .preview
        .as_ref()
        .map(|p| staged_in_folder(p))
        .transpose()?;
    let sheet_at = a.sheet.as_ref().map(|p| staged_in_folder(p)).transpose()?;
    if let Some(p) = &preview_at {
        progress.stage("preview");
        let (files, r) = anim.render_preview(&backend, p)?;
        (previews, renderer) = (stage.adopt(&files), Some(r));
    }
    let mut sheet_shown = Vec::new();
    if let Some(p) = &sheet_at {
        progress.stage("contact sheet");
        let (shown, r) = anim.render_sheet(&backend, p, a.sheet_frames)?;
        stage.adopt(std::slice::from_ref(p));
        (sheet_shown, renderer) = (shown, Some(r));
    }
    stage.commit().map_err(|source| CliError::Write {
        path: a.out.clone(),
        source,
    })?;
    if renderer == Some(crate::animate::preview::Renderer::Cpu) && !a.json {
        eprintln!("preview: no wgpu adapter, drawn by the CPU rasterizer (animate::raster)");
    }
    let seconds_preview = t.elapsed().as_secs_f64();
    progress.finish();
    let (frames, nfile, m) = (
        anim.frame_count(),
        anim.raw.positions.len(),
        anim.node_count(),
    );
    let tm = anim.timings;
    let report = json!({
        "action": anim.action, "frames": frames, "vertices": nfile, "welded_vertices": anim.welded_vertices, "nodes": m,
        "out": a.out.display().to_string(), "skinned": skinned_path.display().to_string(),
        "obj": objs.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "preview": previews.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "preview_renderer": renderer,
        "sheet": a.sheet.as_ref().map(|p| json!({"path": p.display().to_string(), "frames": sheet_shown})),
        "loop": anim.cycle,
        "alignment": if anim.stored_alignment { "stored" } else { "computed" },
        "descriptor_similarity": anim.descriptor_similarity, "condition_number": anim.condition_number, "low_confidence": anim.low_confidence(), "shape_feature": anim.motion.feature_use, "isometry": anim.motion.isometry,
        "chain": request.motion.chain, "seam_ease": request.motion.seam_ease, "pace": request.motion.pace, "window_guidance": anim.motion.window_guidance, "condition_clamp": request.motion.condition_clamp, "condition_clamped": anim.motion.condition_clamped,
        "backend": anim.backend,
        "sampler_device": anim.motion.device,
        "peak_rss_mib": crate::util::alloc::peak_rss_mib(),
        "seconds": {"load": seconds_load, "basis": tm.basis, "align": tm.align, "sample": tm.sample, "graph": tm.graph, "export": seconds_export, "preview": seconds_preview, "total": total.elapsed().as_secs_f64()},
    });
    if a.json {
        println!("{report}");
    } else {
        if anim.motion.condition_clamped > 0 {
            eprintln!("note: {} of the {} entries of {}'s rest coefficients lie more than {} training standard deviations out; the model was shown them held at that bound (--condition-clamp)", anim.motion.condition_clamped, 3 * anim.motion.k, mesh_path.display(), request.motion.condition_clamp.unwrap_or(0.0));
        }
        if anim.low_confidence() {
            eprintln!("warning: low correspondence confidence: the functional map of {} to the template has condition number {:.0} (> {HIGH_CONDITION}); the motion may not fit its shape", mesh_path.display(), anim.condition_number);
        }
        println!(
            "`{}`: {frames} frames{} × {nfile} vertices, {m} graph nodes ({}) → {} and {}{}{} in {:.1} s",
            anim.action,
            anim.cycle.map(|l| format!(" (a loop of frames {}–{}, closing within {:.1}% of the motion's spread)", l.start, l.start + l.period - 1, 100.0 * l.closure)).unwrap_or_default(),
            anim.backend,
            a.out.display(),
            skinned_path.display(),
            a.obj_dir.as_ref().map(|d| format!(", {}/", d.display())).unwrap_or_default(),
            a.preview.as_ref().map(|p| format!(", {}", p.display())).unwrap_or_default(),
            total.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
