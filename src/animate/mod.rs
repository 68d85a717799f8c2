//! From generated coefficients to full-resolution motion (paper §3.3 end, Appendix A.1).
//!
//! - [`decode_lowfreq`]: `V̂_t = φ̃ Ĉ_t` for every frame (the `basis_decode` kernel on the GPU),
//!   moved from the template's frame back to the mesh's normalized frame.
//! - [`graph`]: the embedded deformation graph built on the full-resolution rest mesh, its node
//!   transforms fitted from `V̂_0 → V̂_t`, Eq. 12.
//! - [`carry`]: the two together for a whole sequence, skinning on the GPU (`shaders/skin.wgsl`)
//!   or the CPU reference.
//! - [`preview`]: a headless wgpu rendering of the result to an animated GIF.
//! - [`raster`]: the preview's CPU renderer, where no wgpu adapter exists.
//! - [`cycle`]: a seamless loop cut from a looping action's rollout (`animate --loop`).

pub mod cycle;
pub mod graph;
pub mod preview;
pub mod raster;

use faer::{Mat, MatRef};

pub use graph::{DeformationGraph, GraphError, GraphOptions, Influences, NodeTransform};

use crate::align::orient::Similarity;
use crate::gpu::backend::Backend;
use crate::gpu::skin::{skin_positions, SkinInput};
use crate::gpu::GpuError;

/// The decoded low-frequency shapes: `(rest, frames)`, each a list of vertex positions.
pub type Decoded = (Vec<[f64; 3]>, Vec<Vec<[f64; 3]>>);

/// `V̂` for the rest coefficients `c0` (k × 3) and `frames` coefficient sets (each k × 3,
/// row-major `[frames, k, 3]`): returns the rest shape and each frame, in the mesh's normalized
/// frame (`orientation` maps that frame to the template's, where the coefficients live).
pub fn decode_lowfreq(
    backend: &Backend,
    aligned: MatRef<'_, f64>,
    orientation: &Similarity,
    c0: MatRef<'_, f64>,
    frames: &[f64],
) -> Result<Decoded, GpuError> {
    let k = aligned.ncols();
    let nf = frames.len() / (3 * k);
    // All frames in one product: k × 3(F + 1).
    let c = Mat::from_fn(k, 3 * (nf + 1), |r, col| {
        let (f, a) = (col / 3, col % 3);
        if f == 0 {
            c0[(r, a)]
        } else {
            frames[((f - 1) * k + r) * 3 + a]
        }
    });
    let v = backend.decode(aligned, c.as_ref())?;
    let back = orientation.inverse();
    let frame = |f: usize| -> Vec<[f64; 3]> {
        (0..v.nrows())
            .map(|i| back.apply([v[(i, 3 * f)], v[(i, 3 * f + 1)], v[(i, 3 * f + 2)]]))
            .collect()
    };
    Ok((frame(0), (1..=nf).map(frame).collect()))
}

/// A carried sequence: per frame the full-resolution positions (normalized frame), the node
/// transforms, and where it ran.
pub struct Carried {
    /// `frames × n`.
    pub positions: Vec<[f64; 3]>,
    /// `frames × m`.
    pub transforms: Vec<NodeTransform>,
    pub frames: usize,
    pub backend: String,
}

/// Why a sequence could not be carried.
#[derive(Debug, thiserror::Error)]
pub enum CarryError {
    #[error(transparent)]
    Graph(#[from] GraphError),
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

/// Fits the node transforms of every frame of `low` against `low_rest` (both on the graph's
/// vertices) and skins the points `x` with influences `inf` (the graph's own vertices, or the
/// file's vertices through the weld map) and them; `faces` over `x` serve the GPU normals.
pub fn carry(
    backend: &Backend,
    graph: &DeformationGraph,
    inf: &Influences,
    x: &[[f64; 3]],
    faces: &[[u32; 3]],
    low_rest: &[[f64; 3]],
    low: &[Vec<[f64; 3]>],
) -> Result<Carried, CarryError> {
    if inf.neighbours.len() != x.len() * inf.k {
        return Err(GraphError::Input(format!(
            "{} points and influences for {}",
            x.len(),
            inf.neighbours.len() / inf.k.max(1)
        ))
        .into());
    }
    let mut transforms = Vec::with_capacity(low.len() * graph.node_count());
    for f in low {
        transforms.extend(graph.fit(low_rest, f)?);
    }
    let frames = low.len();
    let n = x.len();
    let positions: Vec<[f64; 3]> = match backend {
        Backend::Cpu => (0..frames)
            .flat_map(|f| {
                graph.skin_cpu(
                    inf,
                    x,
                    &transforms[f * graph.node_count()..(f + 1) * graph.node_count()],
                )
            })
            .collect(),
        Backend::Gpu(gpu) => {
            // The normalized frame is centred at the origin: f32 keeps ~7 digits of it.
            let rest: Vec<[f32; 3]> = x.iter().map(|p| p.map(|c| c as f32)).collect();
            let weights: Vec<f32> = inf.weights.iter().map(|&w| w as f32).collect();
            let nodes: Vec<[f32; 3]> = graph.nodes.iter().map(|p| p.map(|c| c as f32)).collect();
            let rotations: Vec<[f32; 9]> =
                transforms.iter().map(|t| t.r.map(|c| c as f32)).collect();
            let translations: Vec<[f32; 3]> =
                transforms.iter().map(|t| t.t.map(|c| c as f32)).collect();
            let out = skin_positions(
                gpu,
                &SkinInput {
                    rest: &rest,
                    neighbours: &inf.neighbours,
                    weights: &weights,
                    k: inf.k,
                    nodes: &nodes,
                    rotations: &rotations,
                    translations: &translations,
                    frames,
                    faces,
                },
            )?;
            out.iter().map(|p| p.map(|c| c as f64)).collect()
        }
    };
    debug_assert_eq!(positions.len(), frames * n);
    Ok(Carried {
        positions,
        transforms,
        frames,
        backend: backend.name(),
    })
}
