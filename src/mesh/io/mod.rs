//! Mesh readers and writers. [`load_raw`] picks the reader from the file name: `.obj`, `.off`,
//! `.ply`, `.glb`, `.gltf`, each text format also as `.gz`.

pub(crate) mod gltf;
pub mod gltf_check;
mod obj;
mod off;
mod ply;
mod write_obj;

use std::io::Read;
use std::path::{Path, PathBuf};

pub use write_obj::write_obj;

use super::RawMesh;

/// Everything that can go wrong reading or writing a mesh. Each message names the file, the
/// place in it and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {place}: expected {expected}", path.display())]
    Format {
        path: PathBuf,
        place: String,
        expected: String,
    },
    #[error("{}: unsupported mesh format (expected .obj, .off, .ply, .glb or .gltf, optionally .gz-compressed)", path.display())]
    Unsupported { path: PathBuf },
}

impl MeshError {
    pub fn format(path: &Path, place: impl Into<String>, expected: impl Into<String>) -> MeshError {
        MeshError::Format {
            path: path.to_path_buf(),
            place: place.into(),
            expected: expected.into(),
        }
    }

    pub fn io(path: &Path, source: std::io::Error) -> MeshError {
        MeshError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Reads a mesh file as it is (no welding).
pub fn load_raw(path: &Path) -> Result<RawMesh, MeshError> {
    format_of(path)?;
    let bytes = std::fs::read(path).map_err(|e| MeshError::io(path, e))?;
    parse_raw(path, bytes)
}

/// The format named by `path`'s extension (`obj`, `off`, `ply`, `glb`, `gltf`, each optionally
/// `.gz`) and whether it is gzip'd.
fn format_of(path: &Path) -> Result<(String, bool), MeshError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    let (inner, gz) = match name.strip_suffix(".gz") {
        Some(s) => (s.to_string(), true),
        None => (name.clone(), false),
    };
    let ext = inner.rsplit('.').next().unwrap_or("").to_string();
    if !matches!(ext.as_str(), "obj" | "off" | "ply" | "glb" | "gltf") || inner == ext {
        return Err(MeshError::Unsupported {
            path: path.to_path_buf(),
        });
    }
    Ok((ext, gz))
}

/// The most bytes a gzip'd mesh may inflate to: 256 MiB (`util::limits`), or
/// `SPECTRALFLOW_MAX_INFLATED` bytes.
pub fn max_inflated_bytes() -> u64 {
    std::env::var("SPECTRALFLOW_MAX_INFLATED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(crate::util::limits::DEFAULT_MAX_INFLATED_BYTES)
}

/// As [`load_raw`], from the file's bytes in memory (`path` names the format and the errors;
/// an OBJ's `mtllib` is looked up beside it): how the binary reads the demo template it
/// carries (`crate::assets`).
pub fn parse_raw(path: &Path, bytes: Vec<u8>) -> Result<RawMesh, MeshError> {
    let (ext, gz) = format_of(path)?;
    let bytes = if gz {
        let cap = max_inflated_bytes();
        let mut out = Vec::new();
        flate2::read::GzDecoder::new(&bytes[..])
            .take(cap + 1)
            .read_to_end(&mut out)
            .map_err(|e| {
                MeshError::format(path, "gzip stream", format!("a valid gzip file ({e})"))
            })?;
        if out.len() as u64 > cap {
            return Err(MeshError::format(
                path,
                "gzip stream",
                format!(
                    "at most {cap} bytes once inflated (SPECTRALFLOW_MAX_INFLATED raises the cap)"
                ),
            ));
        }
        out
    } else {
        bytes
    };
    if bytes.is_empty() {
        return Err(MeshError::format(
            path,
            "start of file",
            "mesh data, found an empty file",
        ));
    }
    let mut raw = match ext.as_str() {
        "obj" => obj::read(path, &bytes)?,
        "off" => off::read(path, &bytes)?,
        "ply" => ply::read(path, &bytes)?,
        _ => gltf::read(path, &bytes)?,
    };
    raw.source = path.to_path_buf();
    if raw.triangle_groups.len() != raw.triangles.len() {
        raw.triangle_groups = vec![0; raw.triangles.len()];
    }
    if raw.groups.is_empty() {
        raw.groups.push(String::new());
    }
    Ok(raw)
}

/// Refuses a polygon of fewer than 3 or more than [`crate::util::limits::MAX_POLYGON_CORNERS`]
/// corners.
pub(crate) fn check_polygon(
    path: &Path,
    place: impl FnOnce() -> String,
    corners: usize,
) -> Result<(), MeshError> {
    let max = crate::util::limits::MAX_POLYGON_CORNERS;
    if corners < 3 {
        return Err(MeshError::format(
            path,
            place(),
            format!("a face with at least 3 corners, found {corners}"),
        ));
    }
    if corners > max {
        return Err(MeshError::format(path, place(), format!("a face of at most {max} corners (a larger polygon, fan-triangulated, is slivers the eigensolver cannot resolve: triangulate it first), found {corners}")));
    }
    Ok(())
}

/// Fan-triangulates a polygon given by its corner indices.
pub(crate) fn fan(poly: &[u32], out: &mut Vec<[u32; 3]>) {
    for i in 1..poly.len().saturating_sub(1) {
        out.push([poly[0], poly[i], poly[i + 1]]);
    }
}

/// Parses a finite f64 or reports where and what was expected.
pub(crate) fn parse_f64(
    path: &Path,
    place: impl Fn() -> String,
    tok: Option<&str>,
    what: &str,
) -> Result<f64, MeshError> {
    let t =
        tok.ok_or_else(|| MeshError::format(path, place(), format!("{what}, found end of line")))?;
    let v: f64 = t
        .parse()
        .map_err(|_| MeshError::format(path, place(), format!("{what} (a number), found '{t}'")))?;
    if !v.is_finite() {
        return Err(MeshError::format(
            path,
            place(),
            format!("{what} to be finite, found '{t}'"),
        ));
    }
    Ok(v)
}
