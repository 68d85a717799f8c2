//! OBJ output on the file's own topology: the vertices in the input's order and frame, the
//! input's triangles, its texture coordinates and vertex colours when it had them.

use std::io::Write;
use std::path::Path;

use super::MeshError;
use crate::mesh::RawMesh;
use crate::util::write::write_atomic;

/// Writes `positions` (one per file vertex of `raw`) with `raw`'s triangles and attributes to
/// `path`, atomically.
pub fn write_obj(path: &Path, raw: &RawMesh, positions: &[[f64; 3]]) -> Result<(), MeshError> {
    assert_eq!(
        positions.len(),
        raw.positions.len(),
        "write_obj: one position per file vertex"
    );
    write_atomic(path, |w: &mut dyn Write| {
        writeln!(w, "# written by spectralflow from {}", raw.source.display())?;
        for (i, p) in positions.iter().enumerate() {
            match &raw.colors {
                Some(c) => writeln!(
                    w,
                    "v {} {} {} {} {} {}",
                    p[0], p[1], p[2], c[i][0], c[i][1], c[i][2]
                )?,
                None => writeln!(w, "v {} {} {}", p[0], p[1], p[2])?,
            }
        }
        let has_uv = !raw.texcoords.is_empty();
        for t in &raw.texcoords {
            // OBJ's origin is the image's bottom-left corner.
            writeln!(
                w,
                "vt {} {}",
                t[0],
                if raw.texcoords_top_left {
                    1.0 - t[1]
                } else {
                    t[1]
                }
            )?;
        }
        let mut group = u32::MAX;
        for (f, t) in raw.triangles.iter().enumerate() {
            let g = raw.triangle_groups.get(f).copied().unwrap_or(0);
            if g != group && raw.groups.len() > 1 {
                writeln!(w, "usemtl {}", raw.groups[g as usize].replace(' ', "_"))?;
            }
            group = g;
            if has_uv {
                let uv = match &raw.triangle_texcoords {
                    Some(tt) => tt[f],
                    None => *t,
                };
                writeln!(
                    w,
                    "f {}/{} {}/{} {}/{}",
                    t[0] + 1,
                    uv[0] + 1,
                    t[1] + 1,
                    uv[1] + 1,
                    t[2] + 1,
                    uv[2] + 1
                )?;
            } else {
                writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
            }
        }
        Ok(())
    })
    .map_err(|e| MeshError::io(path, e))
}
