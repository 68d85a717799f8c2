//! DeformingThings4D `.anime` files (layout: `../shared/reference/dt4d-anime.md`): little-endian
//! `nf, nv, nt` (i32), frame 1's positions (f32 × 3nv), triangles (i32 × 3nt), then the offsets
//! of frames 2…nf from frame 1 (f32 × 3nv each). Names are `<identity>_<Action>.anime`.

use std::path::Path;

use super::Sequence;
use crate::mesh::{MeshError, RawMesh};
use crate::util::write::write_atomic;

/// The identity and action of a DT4D file name: `bear3EP_Agression.anime` → (`bear3EP`,
/// `Agression`); the identity is everything before the last `_`.
pub fn split_name(path: &Path) -> (String, String) {
    let stem = super::identity_of(path);
    match stem.rsplit_once('_') {
        Some((a, b)) => (a.to_string(), b.to_string()),
        None => (stem.clone(), stem),
    }
}

/// Reads an `.anime` file (frames are given no rate: `fps` is the caller's, DT4D's is 30).
pub fn read(path: &Path, fps: f64) -> Result<Sequence, MeshError> {
    let b = std::fs::read(path).map_err(|source| MeshError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if b.len() < 12 {
        return Err(MeshError::format(
            path,
            "header",
            format!(
                "12 bytes (frames, vertices, triangles as int32), the file has {}",
                b.len()
            ),
        ));
    }
    let i32_at = |o: usize| i32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
    let (nf, nv, nt) = (i32_at(0), i32_at(4), i32_at(8));
    if nf < 1 || nv < 1 || nt < 1 {
        return Err(MeshError::format(
            path,
            "header",
            format!("positive frame, vertex and triangle counts, found {nf}, {nv}, {nt}"),
        ));
    }
    let (nf, nv, nt) = (nf as usize, nv as usize, nt as usize);
    let expected = 12u128 + 12 * nv as u128 + 12 * nt as u128 + 12 * (nf as u128 - 1) * nv as u128;
    if b.len() as u128 != expected {
        return Err(MeshError::format(path, "length", format!("{expected} bytes for {nf} frames, {nv} vertices and {nt} triangles, the file has {}", b.len())));
    }
    let f32_at = |o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]) as f64;
    let read_vec3 = |o: usize, what: &str| -> Result<Vec<[f64; 3]>, MeshError> {
        (0..nv)
            .map(|v| {
                let p = [
                    f32_at(o + 12 * v),
                    f32_at(o + 12 * v + 4),
                    f32_at(o + 12 * v + 8),
                ];
                if p.iter().all(|x| x.is_finite()) {
                    Ok(p)
                } else {
                    Err(MeshError::format(
                        path,
                        format!("{what}, vertex {v}"),
                        format!("finite values, found {p:?}"),
                    ))
                }
            })
            .collect()
    };
    let first = read_vec3(12, "frame 1")?;
    let to = 12 + 12 * nv;
    let mut triangles = Vec::with_capacity(nt);
    for t in 0..nt {
        let tri = [
            i32_at(to + 12 * t),
            i32_at(to + 12 * t + 4),
            i32_at(to + 12 * t + 8),
        ];
        if tri.iter().any(|&i| i < 0 || i as usize >= nv) {
            return Err(MeshError::format(
                path,
                format!("triangle {t}"),
                format!("vertex indices in 0..{nv}, found {tri:?}"),
            ));
        }
        triangles.push(tri.map(|i| i as u32));
    }
    let mut frames = vec![first.clone()];
    let oo = to + 12 * nt;
    for k in 0..nf - 1 {
        let off = read_vec3(oo + 12 * nv * k, &format!("offsets of frame {}", k + 2))?;
        frames.push(
            first
                .iter()
                .zip(&off)
                .map(|(p, d)| [p[0] + d[0], p[1] + d[1], p[2] + d[2]])
                .collect(),
        );
    }
    let (identity, clip) = split_name(path);
    let topology = RawMesh {
        source: path.to_path_buf(),
        positions: first,
        triangle_groups: vec![0; triangles.len()],
        triangles,
        groups: vec!["default".into()],
        ..Default::default()
    };
    Ok(Sequence {
        source: path.to_path_buf(),
        identity,
        clip,
        fps,
        topology,
        frames,
    })
}

/// Writes frames of one topology as an `.anime` file (atomically).
pub fn write(path: &Path, triangles: &[[u32; 3]], frames: &[Vec<[f64; 3]>]) -> std::io::Result<()> {
    let nv = frames.first().map_or(0, |f| f.len());
    let mut b = Vec::with_capacity(12 + 12 * nv * frames.len() + 12 * triangles.len());
    for x in [frames.len() as i32, nv as i32, triangles.len() as i32] {
        b.extend_from_slice(&x.to_le_bytes());
    }
    for p in &frames[0] {
        for &x in p {
            b.extend_from_slice(&(x as f32).to_le_bytes());
        }
    }
    for t in triangles {
        for &i in t {
            b.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    for f in &frames[1..] {
        for (p, q) in f.iter().zip(&frames[0]) {
            for d in 0..3 {
                b.extend_from_slice(&((p[d] - q[d]) as f32).to_le_bytes());
            }
        }
    }
    write_atomic(path, |w| w.write_all(&b))
}
