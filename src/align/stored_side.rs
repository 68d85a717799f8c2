//! A template's descriptor side stored beside it (`assets/template-side.safetensors` for the
//! demo template): the part of [`Template::new`](super::Template::new) that is the same for
//! every input — the template's 128 feature eigenpairs and its network descriptors, 0.7–0.95 s
//! on the 2-core build VM — read instead of recomputed. It holds what the map needs of that
//! side (positions, eigenvalues, eigenvectors, mass, descriptors), not the operators the
//! network ran on, and serves only the template it was made from (mesh fingerprint) under the
//! network it was made with (weights fingerprint); anything else computes the side afresh.
//! The descriptors and the eigenvectors are stored in f32, which they are by construction (the
//! network runs in f32; the eigenvectors are rounded to it), so a stored side equals a fresh one
//! bit for bit and the maps are the same.
//! (The stored geometry's faces, operators and centre are left empty: the map never reads
//! them.)

use std::path::Path;

use faer::Mat;

use super::features::FeatureGeometry;
use super::DescriptorSide;
use crate::util::tensors::{row_major, Dtype, TensorError, TensorFile, TensorWriter};
use crate::util::Csr;

/// The format tag in the metadata.
/// (`-1`, before 2026-12-22's f32 network, held f64 descriptors of the f64 forward pass.)
pub const FORMAT: &str = "spectralflow-template-side-2";

/// The default file beside the demo template.
pub const DEFAULT_PATH: &str = "assets/template-side.safetensors";

/// Writes the side of the template with fingerprint `template` under the network with weights
/// fingerprint `network`.
pub fn save(
    path: &Path,
    side: &DescriptorSide,
    template: &str,
    network: &str,
) -> Result<(), TensorError> {
    let g = &side.geometry;
    let verts: Vec<f64> = (g.verts.iter()).flat_map(|v| v.map(|x| x as f64)).collect();
    let evecs = row_major(g.evecs.as_ref());
    let features = row_major(side.features.as_ref());
    TensorWriter::new()
        .f32("verts", &[g.verts.len(), 3], &verts)
        .f64("evals", &[g.evals.len()], &g.evals)
        .f32("evecs", &[g.evecs.nrows(), g.evecs.ncols()], &evecs)
        .f64("mass", &[g.mass.len()], &g.mass)
        .f32(
            "features",
            &[side.features.nrows(), side.features.ncols()],
            &features,
        )
        .meta("format", FORMAT)
        .meta("template_fingerprint", template)
        .meta("network_fingerprint", network)
        .meta("scale", g.scale.to_string())
        .write(path)
}

/// The stored side at `path` if it was made for template `template` under network `network`;
/// `Ok(None)` when it was made for another (then the caller computes it).
pub fn load(
    path: &Path,
    template: &str,
    network: &str,
) -> Result<Option<DescriptorSide>, TensorError> {
    let file = TensorFile::open(path)?;
    file.check_format(FORMAT)?;
    if file.require_meta("template_fingerprint")? != template
        || file.require_meta("network_fingerprint")? != network
    {
        return Ok(None);
    }
    let verts = file.tensor_of_rank("verts", 2, &[Dtype::F32], "")?;
    let n = verts.shape[0];
    let evals = file.tensor_of_rank("evals", 1, &[Dtype::F64], "")?.data;
    let k = evals.len();
    let evecs = file.tensor_shaped("evecs", &[n, k], &[Dtype::F32], "expected")?;
    let mass = file.tensor_shaped("mass", &[n], &[Dtype::F64], "expected")?;
    let features = file.tensor_of_rank("features", 2, &[Dtype::F32], "")?;
    let c = features.shape[1];
    if verts.shape[1] != 3 || features.shape[0] != n || k == 0 || k > n {
        return Err(file.error(format!(
            "shapes verts {:?}, evals [{k}], features {:?}: expected [n, 3], [k ≤ n], [n, C]",
            verts.shape, features.shape
        )));
    }
    let scale = (file.meta("scale").and_then(|s| s.parse::<f64>().ok()))
        .filter(|s| s.is_finite() && *s > 0.0)
        .ok_or_else(|| file.error("metadata `scale`: expected a positive number"))?;
    let empty = Csr::from_triplets(n, n, &[]);
    let geometry = FeatureGeometry {
        verts: (verts.data.chunks_exact(3))
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect(),
        faces: Vec::new(),
        centre: [0.0; 3],
        scale,
        mass,
        laplacian: empty.clone(),
        evals,
        evecs: Mat::from_fn(n, k, |i, j| evecs[i * k + j]),
        normals: Vec::new(),
        frames: Vec::new(),
        grad_x: empty.clone(),
        grad_y: empty,
        components: 1,
    };
    Ok(Some(DescriptorSide {
        geometry,
        features: Mat::from_fn(n, c, |i, j| features.data[i * c + j]),
        seconds: 0.0,
    }))
}
