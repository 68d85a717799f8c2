//! PLY (Stanford polygon format): `ascii`, `binary_little_endian` and `binary_big_endian`.
//! The `vertex` element's `x y z` (and `red green blue`, `s t` / `u v` / `texture_u
//! texture_v` when present) and the `face` element's `vertex_indices` / `vertex_index` list are
//! read; other elements and properties are skipped. Polygons are fan-triangulated.

use std::path::Path;

use super::{fan, MeshError};
use crate::mesh::RawMesh;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Ty {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Ty {
    fn parse(s: &str) -> Option<Ty> {
        Some(match s {
            "char" | "int8" => Ty::I8,
            "uchar" | "uint8" => Ty::U8,
            "short" | "int16" => Ty::I16,
            "ushort" | "uint16" => Ty::U16,
            "int" | "int32" => Ty::I32,
            "uint" | "uint32" => Ty::U32,
            "float" | "float32" => Ty::F32,
            "double" | "float64" => Ty::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Ty::I8 | Ty::U8 => 1,
            Ty::I16 | Ty::U16 => 2,
            Ty::I32 | Ty::U32 | Ty::F32 => 4,
            Ty::F64 => 8,
        }
    }
}

struct Prop {
    name: String,
    ty: Ty,
    /// `Some(count type)` for a list property.
    list: Option<Ty>,
}

struct Element {
    name: String,
    count: usize,
    props: Vec<Prop>,
}

#[derive(Clone, Copy, PartialEq)]
enum Format {
    Ascii,
    Le,
    Be,
}

pub(super) fn read(path: &Path, bytes: &[u8]) -> Result<RawMesh, MeshError> {
    // Header: text lines up to "end_header".
    let end = find(bytes, b"end_header")
        .ok_or_else(|| MeshError::format(path, "header", "a PLY header ending in 'end_header'"))?;
    let mut body = end + b"end_header".len();
    // The header ends with one newline (\n or \r\n).
    if bytes.get(body) == Some(&b'\r') {
        body += 1;
    }
    if bytes.get(body) == Some(&b'\n') {
        body += 1;
    }
    let header = std::str::from_utf8(&bytes[..end])
        .map_err(|_| MeshError::format(path, "header", "an ASCII PLY header"))?;
    let mut lines = header.lines().enumerate();
    match lines.next() {
        Some((_, l)) if l.trim() == "ply" => {}
        _ => return Err(MeshError::format(path, "line 1", "the magic word 'ply'")),
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for (i, line) in lines {
        let place = || format!("header line {}", i + 1);
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.first().copied() {
            Some("format") => {
                format = Some(match t.get(1).copied() {
                    Some("ascii") => Format::Ascii,
                    Some("binary_little_endian") => Format::Le,
                    Some("binary_big_endian") => Format::Be,
                    other => {
                        return Err(MeshError::format(
                            path,
                            place(),
                            format!(
                            "format ascii, binary_little_endian or binary_big_endian, found `{}`",
                            other.unwrap_or("")
                        ),
                        ))
                    }
                })
            }
            Some("element") => {
                let name = t
                    .get(1)
                    .ok_or_else(|| MeshError::format(path, place(), "an element name"))?
                    .to_string();
                let count = t
                    .get(2)
                    .and_then(|s| s.parse().ok())
                    .ok_or_else(|| MeshError::format(path, place(), "an element count"))?;
                elements.push(Element {
                    name,
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let el = elements.last_mut().ok_or_else(|| {
                    MeshError::format(path, place(), "'element' before 'property'")
                })?;
                let bad = || {
                    MeshError::format(path, place(), format!("a property type (char, uchar, short, ushort, int, uint, float, double or their sized names), found '{line}'"))
                };
                if t.get(1) == Some(&"list") {
                    let ct = t.get(2).and_then(|s| Ty::parse(s)).ok_or_else(bad)?;
                    let it = t.get(3).and_then(|s| Ty::parse(s)).ok_or_else(bad)?;
                    let name = t.get(4).ok_or_else(bad)?.to_string();
                    el.props.push(Prop {
                        name,
                        ty: it,
                        list: Some(ct),
                    });
                } else {
                    let ty = t.get(1).and_then(|s| Ty::parse(s)).ok_or_else(bad)?;
                    let name = t.get(2).ok_or_else(bad)?.to_string();
                    el.props.push(Prop {
                        name,
                        ty,
                        list: None,
                    });
                }
            }
            _ => {} // comment, obj_info
        }
    }
    let format = format.ok_or_else(|| MeshError::format(path, "header", "a 'format' line"))?;
    let mut src = Source {
        path,
        bytes,
        pos: body,
        format,
        line_toks: Vec::new(),
        tok: 0,
    };
    let mut raw = RawMesh::default();
    let mut colors = Vec::new();
    let mut uvs = Vec::new();
    for el in &elements {
        let is_vertex = el.name == "vertex";
        let is_face = el.name == "face";
        let find = |n: &[&str]| el.props.iter().position(|p| n.contains(&p.name.as_str()));
        let (xi, yi, zi) = (find(&["x"]), find(&["y"]), find(&["z"]));
        let (ri, gi, bi) = (
            find(&["red", "r"]),
            find(&["green", "g"]),
            find(&["blue", "b"]),
        );
        let (ui, vi) = (
            find(&["s", "u", "texture_u"]),
            find(&["t", "v", "texture_v"]),
        );
        let fi = find(&["vertex_indices", "vertex_index"]);
        if is_vertex && (xi.is_none() || yi.is_none() || zi.is_none()) {
            return Err(MeshError::format(
                path,
                "header",
                "vertex properties x, y and z",
            ));
        }
        let mut vals = vec![0f64; el.props.len()];
        let mut list: Vec<u32> = Vec::new();
        for r in 0..el.count {
            let place = |p: &Prop| {
                format!(
                    "element '{}' {} of {}, property '{}'",
                    el.name, r, el.count, p.name
                )
            };
            for (pi, p) in el.props.iter().enumerate() {
                match p.list {
                    None => vals[pi] = src.scalar(p.ty, &place(p))?,
                    Some(ct) => {
                        let k = src.scalar(ct, &place(p))?;
                        if !(0.0..=1e6).contains(&k) || k.fract() != 0.0 {
                            return Err(MeshError::format(
                                path,
                                place(p),
                                format!("a list length, found {k}"),
                            ));
                        }
                        let k = k as usize;
                        if is_face && Some(pi) == fi {
                            list.clear();
                            for _ in 0..k {
                                let v = src.scalar(p.ty, &place(p))?;
                                if v < 0.0 || v.fract() != 0.0 {
                                    return Err(MeshError::format(
                                        path,
                                        place(p),
                                        format!("a vertex index, found {v}"),
                                    ));
                                }
                                list.push(v as u32);
                            }
                        } else {
                            for _ in 0..k {
                                src.scalar(p.ty, &place(p))?;
                            }
                        }
                    }
                }
            }
            if is_vertex {
                let p = [vals[xi.unwrap()], vals[yi.unwrap()], vals[zi.unwrap()]];
                if !p.iter().all(|c| c.is_finite()) {
                    return Err(MeshError::format(
                        path,
                        format!("vertex {r}"),
                        format!("finite coordinates, found {p:?}"),
                    ));
                }
                raw.positions.push(p);
                if let (Some(ri), Some(gi), Some(bi)) = (ri, gi, bi) {
                    let s = if el.props[ri].ty == Ty::U8 {
                        1.0 / 255.0
                    } else {
                        1.0
                    };
                    colors.push([
                        (vals[ri] * s) as f32,
                        (vals[gi] * s) as f32,
                        (vals[bi] * s) as f32,
                    ]);
                }
                if let (Some(ui), Some(vi)) = (ui, vi) {
                    uvs.push([vals[ui] as f32, vals[vi] as f32]);
                }
            }
            if is_face {
                super::check_polygon(path, || format!("face {r}"), list.len())?;
                fan(&list, &mut raw.triangles);
            }
        }
    }
    let nv = raw.positions.len();
    if let Some(bad) = raw.triangles.iter().flatten().find(|&&v| v as usize >= nv) {
        return Err(MeshError::format(
            path,
            "face element",
            format!("vertex indices in 0..{nv}, found {bad}"),
        ));
    }
    if colors.len() == nv && nv > 0 {
        raw.colors = Some(colors);
    }
    if uvs.len() == nv && nv > 0 {
        raw.texcoords = uvs;
    }
    Ok(raw)
}

struct Source<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    pos: usize,
    format: Format,
    line_toks: Vec<&'a str>,
    tok: usize,
}

impl<'a> Source<'a> {
    fn scalar(&mut self, ty: Ty, place: &str) -> Result<f64, MeshError> {
        match self.format {
            Format::Ascii => {
                while self.tok >= self.line_toks.len() {
                    if self.pos >= self.bytes.len() {
                        return Err(MeshError::format(
                            self.path,
                            place,
                            "more data, found end of file (truncated?)",
                        ));
                    }
                    let rest = &self.bytes[self.pos..];
                    let nl = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
                    let line = std::str::from_utf8(&rest[..nl])
                        .map_err(|_| MeshError::format(self.path, place, "ASCII numbers"))?;
                    self.pos += nl + 1;
                    self.line_toks = line.split_whitespace().collect();
                    self.tok = 0;
                }
                let t = self.line_toks[self.tok];
                self.tok += 1;
                t.parse().map_err(|_| {
                    MeshError::format(self.path, place, format!("a number, found '{t}'"))
                })
            }
            Format::Le | Format::Be => {
                let n = ty.size();
                if self.pos + n > self.bytes.len() {
                    return Err(MeshError::format(
                        self.path,
                        place,
                        format!("{n} more bytes at byte {}, found end of file (the file is truncated: {} bytes)", self.pos, self.bytes.len()),
                    ));
                }
                let mut b = [0u8; 8];
                b[..n].copy_from_slice(&self.bytes[self.pos..self.pos + n]);
                if self.format == Format::Be {
                    b[..n].reverse();
                }
                self.pos += n;
                Ok(match ty {
                    Ty::I8 => b[0] as i8 as f64,
                    Ty::U8 => b[0] as f64,
                    Ty::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
                    Ty::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
                    Ty::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Ty::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Ty::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Ty::F64 => f64::from_le_bytes(b),
                })
            }
        }
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}
