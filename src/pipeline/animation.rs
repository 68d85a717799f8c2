//! An animated mesh ([`Animation`]): the frames on the input's own topology and frame, the
//! deformation graph's skeleton that plays them, and the exports.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::json;

use super::{AnimateRequest, Animator, MeshInput, Motion, Observer, PipelineError, HIGH_CONDITION};
use crate::align::orient::Similarity;
use crate::animate::cycle::{cut_loop, find_loop, Loop, LoopOptions};
use crate::animate::preview::Renderer;
use crate::animate::{carry, decode_lowfreq, DeformationGraph, GraphOptions, Influences};
use crate::data::dataset::Prepared;
use crate::export::glb::{quaternion, write_morph, write_skinned, Scene, Skeleton};
use crate::export::topology::ExportTopology;
use crate::gpu::backend::Backend;
use crate::gpu::skin::SkinInput;
use crate::mesh::normalize::Normalization;
use crate::mesh::RawMesh;

/// Wall time of each stage, in seconds.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Timings {
    /// `L`, `M` and the eigenbasis.
    pub basis: f64,
    /// The alignment to the template (with the template's side on first use).
    pub align: f64,
    /// Sampling, the restoration and (with a loop) its cut.
    pub sample: f64,
    /// Decode, the deformation graph and the skinning.
    pub graph: f64,
}

/// An animated mesh: every frame of the input file's vertices (its own frame and order), the
/// skeleton of the deformation graph that plays them in the skinned export, and how it was
/// made. Made by [`Animator::animate`].
pub struct Animation {
    /// The action's label.
    pub action: String,
    pub fps: f64,
    /// The input as read: the exports keep its topology, seams and order.
    pub raw: RawMesh,
    pub source: PathBuf,
    /// Per frame, the file's vertices (`raw.positions`' order and frame).
    pub frames: Vec<Vec<[f64; 3]>>,
    /// The spectral motion that was decoded (after the loop cut, one sample).
    pub motion: Motion,
    /// Graph nodes at rest, in the file's frame (the skinned export's joints).
    pub joints: Vec<[f64; 3]>,
    /// Frames × nodes: each node's rotation (row-major 3 × 3) and translation in the file's
    /// frame: a file vertex `x` goes to `Σ_j w_j (R_j (x − g_j) + g_j + t_j)`.
    pub rotations: Vec<[f64; 9]>,
    pub translations: Vec<[f64; 3]>,
    /// Each file vertex's nodes and weights (they sum to one).
    pub influences: Influences,
    /// The loop cut from the motion ([`AnimateRequest::cycle`]).
    pub cycle: Option<Loop>,
    /// Whether the alignment was the stored one (else computed).
    pub stored_alignment: bool,
    /// The functional map's condition number and the descriptors' agreement (see
    /// [`HIGH_CONDITION`]).
    pub condition_number: f64,
    pub descriptor_similarity: Option<f64>,
    pub welded_vertices: usize,
    /// Where the skinning ran, and the sampler.
    pub backend: String,
    pub timings: Timings,
    seed: u64,
    sampler: String,
    guidance: f64,
    rest_guidance: f64,
    rollout_guidance: f64,
    seam_ease: usize,
    pace: Option<crate::denoiser::diffusion::Pace>,
    condition_clamp: Option<f64>,
    model: String,
    normalization: Normalization,
    orientation: Similarity,
}

/// The skinning inputs of an [`Animation`] in the file's frame, as the GPU kernel takes them
/// ([`SkinData::input`], `gpu::skin`): a host skins them into its own buffers.
pub struct SkinData {
    pub rest: Vec<[f32; 3]>,
    pub neighbours: Vec<u32>,
    pub weights: Vec<f32>,
    pub k: usize,
    pub nodes: Vec<[f32; 3]>,
    pub rotations: Vec<[f32; 9]>,
    pub translations: Vec<[f32; 3]>,
    pub frames: usize,
    pub faces: Vec<[u32; 3]>,
}

impl SkinData {
    pub fn input(&self) -> SkinInput<'_> {
        SkinInput {
            rest: &self.rest,
            neighbours: &self.neighbours,
            weights: &self.weights,
            k: self.k,
            nodes: &self.nodes,
            rotations: &self.rotations,
            translations: &self.translations,
            frames: self.frames,
            faces: &self.faces,
        }
    }
}

/// The rest of [`Animator::animate`] once the motion is drawn: the loop, the decode, the graph
/// and the skinning.
pub(super) fn carry_motion(
    animator: &Animator,
    input: &MeshInput,
    prep: &Prepared,
    mut motion: Motion,
    request: &AnimateRequest,
    backend: &Backend,
    seconds_sample: f64,
    observer: &dyn Observer,
) -> Result<Animation, PipelineError> {
    let t = Instant::now();
    let cfg = animator.model.config();
    let (k, window) = (cfg.k, cfg.frames);
    let m = k * 3;
    let (mesh, raw, path) = (&input.mesh, &input.raw, &input.path);
    let cycle = match request.cycle {
        false => None,
        true => {
            let frames = motion.frames;
            let opts = LoopOptions {
                skip: window,
                min_period: super::LOOP_MIN_PERIOD,
                max_period: (2 * window).min(frames.saturating_sub(window + 2)),
                velocity_weight: 0.5,
            };
            let lp = find_loop(&motion.delta, frames, m, &opts).ok_or_else(|| PipelineError::option("loop", &motion.action, format!("no loop of {} to {} frames after frame {window} in {frames} frames (a motion that does not move?)", super::LOOP_MIN_PERIOD, frames - window - 1)))?;
            motion.delta = cut_loop(&motion.delta, m, &lp);
            motion.frames = motion.delta.len() / m;
            Some(lp)
        }
    };
    let seconds_sample = seconds_sample + t.elapsed().as_secs_f64();
    let frames = motion.frames;
    let coeffs: Vec<f64> = motion
        .delta
        .iter()
        .enumerate()
        .map(|(i, d)| d + motion.c0[i % m])
        .collect();

    // Decode, graph, skinning.
    let t = Instant::now();
    observer.stage("deformation graph");
    let al = &prep.alignment;
    let (low_rest, low) = decode_lowfreq(
        backend,
        al.aligned.as_ref(),
        &al.orientation,
        prep.c_star.as_ref(),
        &coeffs,
    )?;
    let graph = DeformationGraph::build(
        &mesh.vertices,
        &prep.ops.laplacian,
        &GraphOptions {
            nodes: request.nodes,
            ..Default::default()
        },
    )
    .map_err(|source| PipelineError::Graph {
        path: path.clone(),
        source,
    })?;
    // Skin the file's own vertices (normalized), each with its welded vertex's nodes.
    let norm = mesh.normalization;
    let x_file: Vec<[f64; 3]> = raw.positions.iter().map(|&p| norm.apply(p)).collect();
    let influences = graph.influences(Some(&mesh.weld_map));
    let carried = carry(
        backend,
        &graph,
        &influences,
        &x_file,
        &raw.triangles,
        &low_rest,
        &low,
    )
    .map_err(|source| PipelineError::Carry {
        path: path.clone(),
        source,
    })?;
    let nfile = raw.positions.len();
    let positions: Vec<Vec<[f64; 3]>> = (0..frames)
        .map(|f| {
            carried.positions[f * nfile..(f + 1) * nfile]
                .iter()
                .map(|&p| norm.invert(p))
                .collect()
        })
        .collect();
    if positions.iter().flatten().flatten().any(|c| !c.is_finite()) {
        return Err(PipelineError::NonFinitePositions { path: path.clone() });
    }
    let s = norm.scale;
    let joints: Vec<[f64; 3]> = graph.nodes.iter().map(|&g| norm.invert(g)).collect();
    let rotations = carried.transforms.iter().map(|tr| tr.r).collect();
    let translations = carried
        .transforms
        .iter()
        .map(|tr| tr.t.map(|c| c / s))
        .collect();
    let (seed, sampler, guidance) = (
        request.motion.seed,
        format!("{:?}", request.motion.sampler),
        request.motion.guidance,
    );
    let (rest_guidance, rollout_guidance) = (
        request.motion.rest_guidance(),
        request.motion.rollout_guidance(),
    );
    Ok(Animation {
        action: motion.action.clone(),
        fps: request.fps,
        raw: raw.clone(),
        source: path.clone(),
        frames: positions,
        motion,
        joints,
        rotations,
        translations,
        influences,
        cycle,
        stored_alignment: animator.has_stored_alignment(mesh),
        condition_number: al.condition_number,
        descriptor_similarity: al.descriptor_similarity,
        welded_vertices: mesh.vertex_count(),
        backend: carried.backend,
        timings: Timings {
            basis: prep.seconds_basis,
            align: prep.seconds_align,
            sample: seconds_sample,
            graph: t.elapsed().as_secs_f64(),
        },
        seed,
        sampler,
        guidance,
        rest_guidance,
        rollout_guidance,
        seam_ease: request.motion.seam_ease,
        pace: request.motion.pace.clone(),
        condition_clamp: request.motion.condition_clamp,
        model: animator.model_path.display().to_string(),
        normalization: norm,
        orientation: al.orientation,
    })
}

impl Animation {
    /// Frames in the animation.
    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }

    /// Deformation-graph nodes (the skinned export's joints).
    pub fn node_count(&self) -> usize {
        self.joints.len()
    }

    /// Whether the correspondence to the template is unreliable ([`HIGH_CONDITION`]).
    pub fn low_confidence(&self) -> bool {
        self.condition_number > HIGH_CONDITION
    }

    /// The exports' `asset.extras`: how the animation was made.
    fn extras(&self) -> serde_json::Value {
        json!({
            "action": self.action, "seed": self.seed, "sampler": self.sampler, "guidance": self.guidance, "rest_guidance": self.rest_guidance, "rollout_guidance": self.rollout_guidance, "seam_ease": self.seam_ease,
            "pace": self.pace, "window_guidance": self.motion.window_guidance, "condition_clamp": self.condition_clamp,
            "model": self.model, "source": self.source.display().to_string(),
            "descriptor_similarity": self.descriptor_similarity, "condition_number": self.condition_number,
        })
    }

    fn scene<'a>(&'a self, top: &'a ExportTopology, rest: &'a [[f32; 3]]) -> Scene<'a> {
        Scene {
            topology: top,
            rest,
            name: &self.action,
            fps: self.fps,
            extras: self.extras(),
        }
    }

    /// A GLB with one morph target per frame (written atomically).
    pub fn write_glb_morph(&self, path: &Path) -> Result<(), PipelineError> {
        let top = ExportTopology::new(&self.raw);
        let rest = f32s(&top.gather(&self.raw.positions));
        let morph: Vec<[f32; 3]> = self
            .frames
            .iter()
            .flat_map(|f| top.gather(f))
            .map(|p| p.map(|c| c as f32))
            .collect();
        write_morph(path, &self.scene(&top, &rest), &morph).map_err(|source| PipelineError::Write {
            path: path.to_path_buf(),
            source,
        })
    }

    /// A skinned GLB: the deformation graph's nodes as joints, four influences per vertex, a
    /// key per frame (written atomically).
    pub fn write_glb_skinned(&self, path: &Path) -> Result<(), PipelineError> {
        let top = ExportTopology::new(&self.raw);
        let rest = f32s(&top.gather(&self.raw.positions));
        let m = self.node_count();
        let frames = self.frame_count();
        let joints = f32s(&self.joints);
        let mut translations = Vec::with_capacity(frames * m);
        let mut rotations: Vec<[f32; 4]> = Vec::with_capacity(frames * m);
        for f in 0..frames {
            for j in 0..m {
                let g = self.joints[j];
                let t = self.translations[f * m + j];
                translations.push([0, 1, 2].map(|c| (g[c] + t[c]) as f32));
                let mut q = quaternion(&self.rotations[f * m + j]);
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
        let (influences, weights) = skin_attributes(&self.influences, &top);
        let skel = Skeleton {
            joints: &joints,
            influences: &influences,
            weights: &weights,
            translations: &translations,
            rotations: &rotations,
            frames,
        };
        write_skinned(path, &self.scene(&top, &rest), &skel).map_err(|source| {
            PipelineError::Write {
                path: path.to_path_buf(),
                source,
            }
        })
    }

    /// The frames as OBJ files in `dir` (`<action>_0000.obj`, …), the file's own topology.
    pub fn write_obj(&self, dir: &Path) -> Result<Vec<PathBuf>, PipelineError> {
        Ok(crate::export::write_obj_sequence(
            dir,
            &self.action,
            &self.raw,
            &self.frames,
        )?)
    }

    /// Each frame moved into the template's frame (the preview's canonical, upright view).
    pub fn oriented_frames(&self) -> Vec<Vec<[f64; 3]>> {
        self.frames
            .iter()
            .map(|f| {
                f.iter()
                    .map(|&p| self.orientation.apply(self.normalization.apply(p)))
                    .collect()
            })
            .collect()
    }

    /// An animated GIF (`.gif`) or PNG frames (`.png`: `<stem>_0000.png`, …) of the frames, by
    /// the GPU renderer on `backend`'s adapter or the CPU rasterizer without one.
    pub fn render_preview(
        &self,
        backend: &Backend,
        path: &Path,
    ) -> Result<(Vec<PathBuf>, Renderer), PipelineError> {
        crate::animate::preview::render_preview(
            backend,
            path,
            &self.oriented_frames(),
            &self.raw.triangles,
            self.fps,
        )
        .map_err(|source| PipelineError::Preview {
            path: path.to_path_buf(),
            source,
        })
    }

    /// A contact sheet: `count` frames (evenly spaced, the first and last included) side by
    /// side in one PNG, four to a row; returns the frames shown.
    pub fn render_sheet(
        &self,
        backend: &Backend,
        path: &Path,
        count: usize,
    ) -> Result<(Vec<usize>, Renderer), PipelineError> {
        crate::animate::preview::render_sheet(
            backend,
            path,
            &self.oriented_frames(),
            &self.raw.triangles,
            count,
            4,
        )
        .map_err(|source| PipelineError::Preview {
            path: path.to_path_buf(),
            source,
        })
    }

    /// The skinning inputs in the file's frame, for a host that skins on its own device
    /// (`gpu::skin::skin_into`): the result is [`Animation::frames`] to f32 rounding.
    pub fn skin_data(&self) -> SkinData {
        let k = self.influences.k;
        SkinData {
            rest: f32s(&self.raw.positions),
            neighbours: self.influences.neighbours.clone(),
            weights: self.influences.weights.iter().map(|&w| w as f32).collect(),
            k,
            nodes: f32s(&self.joints),
            rotations: self.rotations.iter().map(|r| r.map(|c| c as f32)).collect(),
            translations: f32s(&self.translations),
            frames: self.frame_count(),
            faces: self.raw.triangles.clone(),
        }
    }
}

fn f32s(v: &[[f64; 3]]) -> Vec<[f32; 3]> {
    v.iter().map(|p| p.map(|c| c as f32)).collect()
}

/// `JOINTS_0` / `WEIGHTS_0` per export vertex from the graph over file vertices (weights in
/// f32 renormalized to sum to one).
fn skin_attributes(
    file_graph: &Influences,
    top: &ExportTopology,
) -> (Vec<[u32; 4]>, Vec<[f32; 4]>) {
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
