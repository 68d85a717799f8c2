//! Wavefront OBJ: `v x y z [r g b]`, `vt u v`, `f` with `v`, `v/vt`, `v//vn`, `v/vt/vn`
//! corners (negative indices relative to the end), polygons fan-triangulated, `usemtl` groups,
//! `\` line continuations. Vertices keep the file's order; unreferenced ones are kept (the weld
//! step counts them).
//!
//! We parse OBJ ourselves rather than through tobj: tobj renumbers vertices per object in order
//! of first use and drops unreferenced ones, and every output of this project must be written
//! back in the file's own vertex order.

use std::path::Path;

use super::{fan, parse_f64, MeshError};
use crate::mesh::RawMesh;

pub(super) fn read(path: &Path, bytes: &[u8]) -> Result<RawMesh, MeshError> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let line = bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1;
        MeshError::format(path, format!("line {line}"), "UTF-8 text (an OBJ file)")
    })?;
    let mut raw = RawMesh::default();
    let mut colors: Vec<[f32; 3]> = Vec::new();
    let mut any_uv_face = false;
    let mut tri_uv: Vec<[u32; 3]> = Vec::new();
    let mut group = 0u32;
    raw.groups.push(String::new());
    let mut poly: Vec<u32> = Vec::new();
    let mut poly_uv: Vec<u32> = Vec::new();
    let mut tris: Vec<[u32; 3]> = Vec::new();
    let mut pending = String::new();
    let mut start_line = 0usize;
    let mut mtllibs: Vec<String> = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        if pending.is_empty() {
            start_line = ln + 1;
        }
        if let Some(stripped) = line.strip_suffix('\\') {
            pending.push_str(stripped);
            pending.push(' ');
            continue;
        }
        pending.push_str(line);
        let full = std::mem::take(&mut pending);
        let content = full.split('#').next().unwrap_or("");
        let mut toks = content.split_whitespace();
        let Some(key) = toks.next() else { continue };
        let place = || format!("line {start_line}");
        match key {
            "v" => {
                let x = parse_f64(path, place, toks.next(), "x coordinate")?;
                let y = parse_f64(path, place, toks.next(), "y coordinate")?;
                let z = parse_f64(path, place, toks.next(), "z coordinate")?;
                raw.positions.push([x, y, z]);
                let rest: Vec<&str> = toks.collect();
                if rest.len() >= 3 {
                    let c: Vec<f32> = rest[..3].iter().filter_map(|t| t.parse().ok()).collect();
                    if c.len() == 3 {
                        colors.resize(raw.positions.len() - 1, [1.0; 3]);
                        colors.push([c[0], c[1], c[2]]);
                    }
                }
            }
            "vt" => {
                let u = parse_f64(path, place, toks.next(), "u texture coordinate")?;
                let v = toks
                    .next()
                    .and_then(|t| t.parse::<f64>().ok())
                    .unwrap_or(0.0);
                raw.texcoords.push([u as f32, v as f32]);
            }
            "f" => {
                poly.clear();
                poly_uv.clear();
                for tok in toks {
                    let mut parts = tok.split('/');
                    let vi = resolve(
                        path,
                        start_line,
                        parts.next(),
                        raw.positions.len(),
                        "vertex",
                        tok,
                    )?;
                    poly.push(vi);
                    if let Some(t) = parts.next().filter(|s| !s.is_empty()) {
                        poly_uv.push(resolve(
                            path,
                            start_line,
                            Some(t),
                            raw.texcoords.len(),
                            "texture coordinate",
                            tok,
                        )?);
                    }
                }
                super::check_polygon(path, place, poly.len())?;
                let before = tris.len();
                fan(&poly, &mut tris);
                for _ in before..tris.len() {
                    raw.triangle_groups.push(group);
                }
                if poly_uv.len() == poly.len() {
                    any_uv_face = true;
                    let mut t = Vec::new();
                    fan(&poly_uv, &mut t);
                    tri_uv.extend(t);
                } else {
                    tri_uv.extend(std::iter::repeat_n([u32::MAX; 3], tris.len() - before));
                }
            }
            "usemtl" => {
                let name = toks.collect::<Vec<_>>().join(" ");
                group = match raw.groups.iter().position(|g| *g == name) {
                    Some(i) => i as u32,
                    None => {
                        raw.groups.push(name);
                        (raw.groups.len() - 1) as u32
                    }
                };
            }
            "mtllib" => mtllibs.push(toks.collect::<Vec<_>>().join(" ")),
            _ => {} // vn, o, g, s, l, p...: not needed for the surface
        }
    }
    raw.triangles = tris;
    // Materials of the `usemtl` groups from the `mtllib` files beside the OBJ (a missing or
    // unreadable library only loses the materials: the surface does not need them).
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut library = Vec::new();
    for lib in &mtllibs {
        if let Ok(text) = std::fs::read_to_string(dir.join(lib)) {
            library.extend(parse_mtl(&text, dir));
        }
    }
    raw.materials = raw
        .groups
        .iter()
        .map(|g| {
            library
                .iter()
                .find(|m: &&crate::mesh::Material| m.name == *g)
                .cloned()
        })
        .collect();
    if !colors.is_empty() {
        colors.resize(raw.positions.len(), [1.0; 3]);
        raw.colors = Some(colors);
    }
    if any_uv_face {
        for t in &mut tri_uv {
            if t[0] == u32::MAX {
                *t = [0; 3];
            }
        }
        if raw.texcoords.is_empty() {
            raw.texcoords.push([0.0; 2]);
        }
        raw.triangle_texcoords = Some(tri_uv);
    }
    Ok(raw)
}

/// Resolves a 1-based (or negative, relative) OBJ index against a table of `len` entries.
fn resolve(
    path: &Path,
    line: usize,
    tok: Option<&str>,
    len: usize,
    what: &str,
    corner: &str,
) -> Result<u32, MeshError> {
    let place = format!("line {line}");
    let t = tok.filter(|s| !s.is_empty()).ok_or_else(|| {
        MeshError::format(
            path,
            place.clone(),
            format!("a {what} index in face corner '{corner}'"),
        )
    })?;
    let i: i64 = t.parse().map_err(|_| {
        MeshError::format(
            path,
            place.clone(),
            format!("an integer {what} index, found '{t}'"),
        )
    })?;
    let idx = if i > 0 {
        i - 1
    } else if i < 0 {
        len as i64 + i
    } else {
        -1
    };
    if idx < 0 || idx >= len as i64 {
        return Err(MeshError::format(
            path,
            place,
            format!("a {what} index in 1..={len} (or -{len}..=-1), found {i}: {len} {what}s are defined before this face"),
        ));
    }
    Ok(idx as u32)
}

/// `newmtl` entries of an MTL file: `Kd` (sRGB, converted to linear), `d` / `Tr`, `map_Kd`
/// (PNG or JPEG, relative to `dir`; options before the file name are skipped).
fn parse_mtl(text: &str, dir: &Path) -> Vec<crate::mesh::Material> {
    let mut out: Vec<crate::mesh::Material> = Vec::new();
    let linear = |c: f32| {
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    for line in text.lines() {
        let content = line.split('#').next().unwrap_or("");
        let mut toks = content.split_whitespace();
        let Some(key) = toks.next() else { continue };
        let rest: Vec<&str> = toks.collect();
        if key == "newmtl" {
            out.push(crate::mesh::Material::flat(&rest.join(" "), [1.0; 4]));
            continue;
        }
        let Some(m) = out.last_mut() else { continue };
        let num = |i: usize| rest.get(i).and_then(|t| t.parse::<f32>().ok());
        match key {
            "Kd" => {
                if let (Some(r), Some(g), Some(b)) = (num(0), num(1), num(2)) {
                    m.base_color[..3].copy_from_slice(&[linear(r), linear(g), linear(b)]);
                }
            }
            "d" => {
                if let Some(d) = num(0) {
                    m.base_color[3] = d;
                }
            }
            "Tr" => {
                if let Some(t) = num(0) {
                    m.base_color[3] = 1.0 - t;
                }
            }
            "map_Kd" => {
                if let Some(file) = rest.last() {
                    if let Ok(bytes) = std::fs::read(dir.join(file)) {
                        if let Some(mime) = crate::mesh::Image::sniff(&bytes) {
                            m.base_color_texture = Some(crate::mesh::Image {
                                mime: mime.into(),
                                bytes,
                            });
                        }
                    }
                }
            }
            _ => {}
        }
    }
    for m in &mut out {
        if m.base_color[3] < 1.0 {
            m.alpha_mode = "BLEND".into();
        }
    }
    out
}
