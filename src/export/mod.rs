//! Writing an animation where standard tools play it: GLB with morph targets, a skinned GLB
//! whose skeleton is the deformation graph ([`glb`]), and OBJ sequences, all on the input's own
//! topology ([`topology`]) and in the input's frame.

pub mod glb;
pub mod topology;

use std::path::{Path, PathBuf};

use crate::mesh::io::write_obj;
use crate::mesh::{MeshError, RawMesh};

/// Writes `frames` (each one position per file vertex of `raw`, the input's frame) as
/// `dir/<stem>_0000.obj`, … and returns the paths. The folder is created if needed.
pub fn write_obj_sequence(
    dir: &Path,
    stem: &str,
    raw: &RawMesh,
    frames: &[Vec<[f64; 3]>],
) -> Result<Vec<PathBuf>, MeshError> {
    std::fs::create_dir_all(dir).map_err(|e| MeshError::io(dir, e))?;
    let mut out = Vec::with_capacity(frames.len());
    for (f, p) in frames.iter().enumerate() {
        let path = dir.join(format!("{stem}_{f:04}.obj"));
        write_obj(&path, raw, p)?;
        out.push(path);
    }
    Ok(out)
}
