//! OFF (Object File Format): `[C][N]OFF`, then `nv nf ne`, `nv` vertex lines, `nf` face lines
//! `n i0 … i(n-1) [colour]`; `#` comments. Polygons are fan-triangulated.

use std::path::Path;

use super::{fan, parse_f64, MeshError};
use crate::mesh::RawMesh;

pub(super) fn read(path: &Path, bytes: &[u8]) -> Result<RawMesh, MeshError> {
    let text = std::str::from_utf8(bytes).map_err(|_| {
        MeshError::format(
            path,
            "header",
            "an ASCII OFF file (binary OFF is not supported)",
        )
    })?;
    // Tokens with their line numbers, comments removed.
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.split('#').next().unwrap_or("")))
        .filter(|(_, l)| !l.trim().is_empty());
    let (hl, header) = lines
        .next()
        .ok_or_else(|| MeshError::format(path, "line 1", "an 'OFF' header"))?;
    let mut htoks = header.split_whitespace();
    let magic = htoks.next().unwrap_or("");
    if !magic.ends_with("OFF") || magic.len() > 6 {
        return Err(MeshError::format(
            path,
            format!("line {hl}"),
            format!("an 'OFF' header, found '{magic}'"),
        ));
    }
    let has_color = magic.contains('C');
    let has_normal = magic.contains('N');
    let mut counts: Vec<&str> = htoks.collect();
    let mut cl = hl;
    if counts.is_empty() {
        let (l, c) = lines.next().ok_or_else(|| {
            MeshError::format(
                path,
                format!("line {}", hl + 1),
                "the counts 'vertices faces edges'",
            )
        })?;
        counts = c.split_whitespace().collect();
        cl = l;
    }
    let count = |i: usize, what: &str| -> Result<usize, MeshError> {
        let t = counts.get(i).ok_or_else(|| {
            MeshError::format(path, format!("line {cl}"), format!("the number of {what}"))
        })?;
        t.parse().map_err(|_| {
            MeshError::format(
                path,
                format!("line {cl}"),
                format!("the number of {what} (a non-negative integer), found '{t}'"),
            )
        })
    };
    let nv = count(0, "vertices")?;
    let nf = count(1, "faces")?;
    let mut raw = RawMesh::default();
    // A header cannot make us reserve more than the file could hold (a vertex line has at
    // least 6 bytes).
    raw.positions.reserve(nv.min(bytes.len() / 6));
    let mut colors = Vec::new();
    for i in 0..nv {
        let (l, line) = lines.next().ok_or_else(|| {
            MeshError::format(path, "end of file", format!("{nv} vertices, found {i}"))
        })?;
        let mut t = line.split_whitespace();
        let place = || format!("line {l} (vertex {i})");
        let x = parse_f64(path, place, t.next(), "x coordinate")?;
        let y = parse_f64(path, place, t.next(), "y coordinate")?;
        let z = parse_f64(path, place, t.next(), "z coordinate")?;
        raw.positions.push([x, y, z]);
        if has_normal {
            t.next();
            t.next();
            t.next();
        }
        if has_color {
            let c: Vec<f32> = t.take(3).filter_map(|s| s.parse().ok()).collect();
            if c.len() == 3 {
                let s = if c.iter().any(|&v| v > 1.0) {
                    1.0 / 255.0
                } else {
                    1.0
                };
                colors.push([c[0] * s, c[1] * s, c[2] * s]);
            }
        }
    }
    let mut poly = Vec::new();
    for f in 0..nf {
        let (l, line) = lines.next().ok_or_else(|| {
            MeshError::format(path, "end of file", format!("{nf} faces, found {f}"))
        })?;
        let mut t = line.split_whitespace();
        let place = format!("line {l} (face {f})");
        let k: usize = t
            .next()
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| MeshError::format(path, place.clone(), "the face's corner count"))?;
        super::check_polygon(path, || place.clone(), k)?;
        poly.clear();
        for c in 0..k {
            let s = t.next().ok_or_else(|| {
                MeshError::format(
                    path,
                    place.clone(),
                    format!("{k} vertex indices, found {c}"),
                )
            })?;
            let v: usize = s.parse().map_err(|_| {
                MeshError::format(path, place.clone(), format!("a vertex index, found '{s}'"))
            })?;
            if v >= nv {
                return Err(MeshError::format(
                    path,
                    place.clone(),
                    format!("vertex indices in 0..{nv}, found {v}"),
                ));
            }
            poly.push(v as u32);
        }
        fan(&poly, &mut raw.triangles);
    }
    if colors.len() == nv && nv > 0 {
        raw.colors = Some(colors);
    }
    Ok(raw)
}
