//! `spectralflow animate [MESH] --action ACTION [--frames 25] [--seed S] [--steps 50]
//! [--guidance G] [--model MODEL] --out FILE.glb [--skinned FILE.glb] [--obj-dir DIR]
//! [--preview FILE.gif] [--json]`
//!
//! The whole product: load and weld the mesh, its basis, the alignment to the template (or the
//! stored one when the mesh is the one it was stored for: the demo template needs no network),
//! `Ĉ_0`, sampling, `V̂_t = φ̃(Ĉ_0 + ΔĈ_t)`, the deformation graph on the full-resolution
//! mesh, skinning, and the exports on the input's own topology and frame. With no MESH it
//! animates `assets/template-quadruped.obj` with the shipped model.

use std::path::PathBuf;
use std::time::Instant;

use serde_json::json;

use super::align::descriptor_from_arg;
use super::progress::Progress;
use super::sample::{generate, prepare_for_model, SamplingArgs};
use super::CliError;
use crate::animate::cycle::{cut_loop, find_loop, LoopOptions};
use crate::animate::{carry, decode_lowfreq, DeformationGraph, GraphOptions, Influences};
use crate::export::glb::{quaternion, write_morph, write_skinned, Scene, Skeleton};
use crate::export::topology::ExportTopology;
use crate::export::write_obj_sequence;
use crate::mesh::{Mesh, WeldOptions};

/// Above this condition number of the functional map `T` the aligned basis is nearly singular
/// and the correspondence to the template is reported as low-confidence (measured values in the
/// README: well-matched animals 10–30, a shapeless blob 124; some animals, the low-poly fox,
/// exceed it too — the flag means "the alignment is unreliable", whatever the shape is).
const HIGH_CONDITION: f64 = 100.0;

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
    let mesh_path = a.mesh.clone().unwrap_or_else(|| PathBuf::from("assets/template-quadruped.obj"));
    if a.out.extension().and_then(|e| e.to_str()).map(|e| e.eq_ignore_ascii_case("glb")) != Some(true) {
        return Err(CliError::Usage(format!("--out {}: the output must be a .glb file", a.out.display())));
    }
    let skinned_path = a.skinned.clone().unwrap_or_else(|| a.out.with_file_name(format!("{}-skinned.glb", a.out.file_stem().unwrap_or_default().to_string_lossy())));
    if let Some(p) = &a.sheet {
        if p.extension().and_then(|e| e.to_str()).map(|e| e.eq_ignore_ascii_case("png")) != Some(true) {
            return Err(CliError::Usage(format!("--sheet {}: the contact sheet must be a .png file", p.display())));
        }
    }
    if !(a.fps > 0.0 && a.fps.is_finite()) {
        return Err(CliError::Usage(format!("--fps {}: must be positive", a.fps)));
    }

    // Load (the model first: a bad action or frame count fails before any file is written).
    let t = Instant::now();
    progress.stage(&format!("loading {}", sa.model.display()));
    let (model, action, frames) = sa.load()?;
    let cfg = model.config().clone();
    // `--loop` searches three windows unless told otherwise (a gait cycle spans up to two).
    let frames = if a.cycle && sa.frames.is_none() { crate::denoiser::diffusion::rollout_frames(LOOP_WINDOWS - 1, cfg.frames) } else { frames };
    if a.cycle {
        if !crate::data::actions::is_cyclic(&model.labels[action]) {
            return Err(CliError::Usage(format!("--loop: `{}` is a one-shot action (loops exist for {})", model.labels[action], crate::data::actions::CYCLIC.join(", "))));
        }
        if frames < cfg.frames + LOOP_MIN_PERIOD + 2 {
            return Err(CliError::Usage(format!("--loop needs --frames ≥ {} (the first window of {} frames moves into the action; a loop of at least {LOOP_MIN_PERIOD} frames comes after it)", cfg.frames + LOOP_MIN_PERIOD + 2, cfg.frames)));
        }
    }

    // Output folders are made as needed (the files themselves are written atomically).
    for p in [Some(&a.out), Some(&skinned_path), a.preview.as_ref(), a.sheet.as_ref()].into_iter().flatten() {
        if let Some(d) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).map_err(|source| CliError::Write { path: d.to_path_buf(), source })?;
        }
    }
    progress.stage(&format!("loading {}", mesh_path.display()));
    let (raw, mesh) = match crate::assets::built_in(&mesh_path) {
        Some(bytes) => Mesh::from_bytes(&mesh_path, bytes.to_vec(), &WeldOptions::default())?,
        None => Mesh::load(&mesh_path, &WeldOptions::default())?,
    };
    let cache = super::load_alignments(&a.alignment)?;
    let seconds_load = t.elapsed().as_secs_f64();

    // Basis and alignment (the network only when no stored alignment fits this mesh).
    let fp = crate::data::dataset::fingerprint(&mesh);
    let cached = cache.as_ref().is_some_and(|c| c.fingerprint == fp);
    let descriptor = if cached { None } else { Some(descriptor_from_arg(sa.features.as_deref())?) };
    progress.stage(&format!("basis of {} ({} vertices)", mesh_path.display(), mesh.vertex_count()));
    let prep = prepare_for_model(&model, &sa.model, &mesh_path, &mesh, descriptor.as_ref(), cache.as_ref(), &progress)?;
    let al = &prep.alignment;

    // Sampling.
    let t = Instant::now();
    let sampler = sa.sampler()?;
    // One device for everything: sampling (hardware adapters, or any with --gpu), decode,
    // skinning and the preview.
    let backend = super::sample::backend(sa.cpu, sa.gpu, a.json)?;
    let device = super::sample::sampling_device(&backend, sa.gpu, a.json);
    let (_, mut delta, feature_use) = generate(&model, &prep, action, frames, sampler, sa.draw.guidance, 1, sa.draw.seed, !sa.draw.no_anchor, sa.draw.shape_feature, device.map(|g| (g, sa.storage())), &progress)?;
    let isometry = super::sample::restore_isometry(&prep, &mesh, &mut delta, 1, sa.draw.isometry());
    // `--loop`: the looping stretch after the first window.
    let cycle = match a.cycle {
        false => None,
        true => {
            let lp = find_loop(&delta, frames, cfg.k * 3, &loop_options(cfg.frames, frames)).ok_or_else(|| CliError::Usage(format!("--loop: no loop of {} to {} frames after frame {} in {frames} frames (a motion that does not move?)", LOOP_MIN_PERIOD, frames - cfg.frames - 1, cfg.frames)))?;
            delta = cut_loop(&delta, cfg.k * 3, &lp);
            Some(lp)
        }
    };
    let frames = delta.len() / (cfg.k * 3);
    let k = cfg.k;
    let coeffs: Vec<f64> = delta.iter().enumerate().map(|(i, d)| d + prep.c_star[((i / 3) % k, i % 3)]).collect();
    let seconds_sample = t.elapsed().as_secs_f64();

    // Decode, graph, skinning.
    let t = Instant::now();
    progress.stage("deformation graph");
    let (low_rest, low) = decode_lowfreq(&backend, al.aligned.as_ref(), &al.orientation, prep.c_star.as_ref(), &coeffs)?;
    let graph = DeformationGraph::build(&mesh.vertices, &prep.ops.laplacian, &GraphOptions { nodes: a.nodes, ..Default::default() }).map_err(|e| CliError::Usage(format!("{}: {e}", mesh_path.display())))?;
    // Skin the file's own vertices (normalized), each with its welded vertex's nodes.
    let x_file: Vec<[f64; 3]> = raw.positions.iter().map(|&p| mesh.normalization.apply(p)).collect();
    let file_inf = graph.influences(Some(&mesh.weld_map));
    let carried = carry(&backend, &graph, &file_inf, &x_file, &raw.triangles, &low_rest, &low).map_err(|e| CliError::Usage(format!("{}: {e}", mesh_path.display())))?;
    let nfile = raw.positions.len();
    let frames_file: Vec<Vec<[f64; 3]>> = (0..frames).map(|f| carried.positions[f * nfile..(f + 1) * nfile].iter().map(|&p| mesh.normalization.invert(p)).collect()).collect();
    if frames_file.iter().flatten().flatten().any(|c| !c.is_finite()) {
        return Err(CliError::Usage(format!("{}: the deformation produced non-finite positions", mesh_path.display())));
    }
    let seconds_graph = t.elapsed().as_secs_f64();

    // Exports.
    let t = Instant::now();
    progress.stage("export");
    let top = ExportTopology::new(&raw);
    let rest32: Vec<[f32; 3]> = top.gather(&raw.positions).iter().map(|p| p.map(|c| c as f32)).collect();
    let confidence = al.descriptor_similarity;
    let low_confidence = al.condition_number > HIGH_CONDITION;
    let extras = json!({
        "action": model.labels[action], "seed": sa.draw.seed, "sampler": format!("{sampler:?}"), "guidance": sa.draw.guidance,
        "model": sa.model.display().to_string(), "source": mesh_path.display().to_string(),
        "descriptor_similarity": confidence, "condition_number": al.condition_number,
    });
    let scene = Scene { topology: &top, rest: &rest32, name: &model.labels[action], fps: a.fps, extras };
    let morph: Vec<[f32; 3]> = frames_file.iter().flat_map(|f| top.gather(f)).map(|p| p.map(|c| c as f32)).collect();
    write_morph(&a.out, &scene, &morph).map_err(|source| CliError::Write { path: a.out.clone(), source })?;
    let m = graph.node_count();
    let s = mesh.normalization.scale;
    let joints: Vec<[f32; 3]> = graph.nodes.iter().map(|&g| mesh.normalization.invert(g).map(|c| c as f32)).collect();
    let mut translations = Vec::with_capacity(frames * m);
    let mut rotations: Vec<[f32; 4]> = Vec::with_capacity(frames * m);
    for f in 0..frames {
        for j in 0..m {
            let tr = &carried.transforms[f * m + j];
            let g = mesh.normalization.invert(graph.nodes[j]);
            translations.push([0, 1, 2].map(|c| (g[c] + tr.t[c] / s) as f32));
            let mut q = quaternion(&tr.r);
            // Keep consecutive keys in one hemisphere so interpolation takes the short way.
            if f > 0 {
                let p = rotations[(f - 1) * m + j];
                if (0..4).map(|c| p[c] as f64 * q[c]).sum::<f64>() < 0.0 {
                    q = q.map(|c| -c);
                }
            }
            rotations.push(q.map(|c| c as f32));
        }
    }
    let (influences, weights) = skin_attributes(&file_inf, &top);
    let skel = Skeleton { joints: &joints, influences: &influences, weights: &weights, translations: &translations, rotations: &rotations, frames };
    write_skinned(&skinned_path, &scene, &skel).map_err(|source| CliError::Write { path: skinned_path.clone(), source })?;
    let objs = match &a.obj_dir {
        Some(dir) => write_obj_sequence(dir, &model.labels[action], &raw, &frames_file)?,
        None => Vec::new(),
    };
    let seconds_export = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut previews = Vec::new();
    let mut renderer = None;
    if let Some(p) = &a.preview {
        progress.stage("preview");
        let (files, r) = crate::animate::preview::render_preview(&backend, p, &frames_file_oriented(&frames_file, &mesh, al), &raw.triangles, a.fps).map_err(|e| CliError::Usage(format!("{}: {e}", p.display())))?;
        (previews, renderer) = (files, Some(r));
    }
    let mut sheet_shown = Vec::new();
    if let Some(p) = &a.sheet {
        progress.stage("contact sheet");
        let (shown, r) = crate::animate::preview::render_sheet(&backend, p, &frames_file_oriented(&frames_file, &mesh, al), &raw.triangles, a.sheet_frames, 4).map_err(|e| CliError::Usage(format!("{}: {e}", p.display())))?;
        (sheet_shown, renderer) = (shown, Some(r));
    }
    if renderer == Some(crate::animate::preview::Renderer::Cpu) && !a.json {
        eprintln!("preview: no wgpu adapter, drawn by the CPU rasterizer (animate::raster)");
    }
    let seconds_preview = t.elapsed().as_secs_f64();
    progress.finish();
    let report = json!({
        "action": model.labels[action], "frames": frames, "vertices": nfile, "welded_vertices": mesh.vertex_count(), "nodes": m,
        "out": a.out.display().to_string(), "skinned": skinned_path.display().to_string(),
        "obj": objs.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "preview": previews.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "preview_renderer": renderer,
        "sheet": a.sheet.as_ref().map(|p| json!({"path": p.display().to_string(), "frames": sheet_shown})),
        "loop": cycle,
        "alignment": if cached { "stored" } else { "computed" },
        "descriptor_similarity": confidence, "condition_number": al.condition_number, "low_confidence": low_confidence, "shape_feature": feature_use, "isometry": isometry,
        "backend": carried.backend,
        "sampler_device": device.map(|g| g.adapter.clone()).unwrap_or_else(|| "cpu".into()),
        "peak_rss_mib": crate::util::alloc::peak_rss_mib(),
        "seconds": {"load": seconds_load, "basis": prep.seconds_basis, "align": prep.seconds_align, "sample": seconds_sample, "graph": seconds_graph, "export": seconds_export, "preview": seconds_preview, "total": total.elapsed().as_secs_f64()},
    });
    if a.json {
        println!("{report}");
    } else {
        if low_confidence {
            eprintln!("warning: low correspondence confidence: the functional map of {} to the template has condition number {:.0} (> {HIGH_CONDITION}); the motion may not fit its shape", mesh_path.display(), al.condition_number);
        }
        println!(
            "`{}`: {frames} frames{} × {nfile} vertices, {m} graph nodes ({}) → {} and {}{}{} in {:.1} s",
            model.labels[action],
            cycle.map(|l| format!(" (a loop of frames {}–{}, closing within {:.1}% of the motion's spread)", l.start, l.start + l.period - 1, 100.0 * l.closure)).unwrap_or_default(),
            carried.backend,
            a.out.display(),
            skinned_path.display(),
            a.obj_dir.as_ref().map(|d| format!(", {}/", d.display())).unwrap_or_default(),
            a.preview.as_ref().map(|p| format!(", {}", p.display())).unwrap_or_default(),
            total.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// Windows `--loop` draws when `--frames` is not given: the first moves into the action, the
/// loop is sought in the two after it.
const LOOP_WINDOWS: usize = 3;

/// The shortest loop `--loop` cuts: 0.4 s at 30 fps.
const LOOP_MIN_PERIOD: usize = 12;

/// `--loop`'s search: starts after the first window, loops of [`LOOP_MIN_PERIOD`] to two
/// windows' frames (a gait cycle of the training clips spans one to two windows).
fn loop_options(window: usize, frames: usize) -> LoopOptions {
    LoopOptions { skip: window, min_period: LOOP_MIN_PERIOD, max_period: (2 * window).min(frames.saturating_sub(window + 2)), velocity_weight: 0.5 }
}

/// Each frame moved into the template's frame (the preview's canonical, upright view).
fn frames_file_oriented(frames: &[Vec<[f64; 3]>], mesh: &Mesh, al: &crate::align::Alignment) -> Vec<Vec<[f64; 3]>> {
    frames.iter().map(|f| f.iter().map(|&p| al.orientation.apply(mesh.normalization.apply(p))).collect()).collect()
}

/// `JOINTS_0` / `WEIGHTS_0` per export vertex from the graph over file vertices (weights in
/// f32 renormalized to sum to one).
fn skin_attributes(file_graph: &Influences, top: &ExportTopology) -> (Vec<[u32; 4]>, Vec<[f32; 4]>) {
    let k = file_graph.k;
    let mut inf = Vec::with_capacity(top.vertex_count());
    let mut wts = Vec::with_capacity(top.vertex_count());
    for &v in &top.file_vertex {
        let v = v as usize;
        let mut j = [0u32; 4];
        let mut w = [0f32; 4];
        for s in 0..k.min(4) {
            if file_graph.weights[v * k + s] > 0.0 {
                j[s] = file_graph.neighbours[v * k + s];
                w[s] = file_graph.weights[v * k + s] as f32;
            }
        }
        let sum: f32 = w.iter().sum();
        w = w.map(|x| x / sum);
        inf.push(j);
        wts.push(w);
    }
    (inf, wts)
}
