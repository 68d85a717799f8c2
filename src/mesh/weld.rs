//! Welding: game assets and glTF files duplicate a vertex for every face or material that uses
//! it (the Khronos Fox: 1728 file vertices, 290 positions). A Laplacian built on such a soup
//! sees disconnected triangles, so vertices are merged by position first.
//!
//! Policy:
//! - two referenced file vertices merge when they are within `tolerance · diag` of each other,
//!   `diag` the bounding-box diagonal (a hash grid of that cell size, first occurrence wins, so
//!   the result depends only on the file);
//! - a face whose welded corners repeat or whose area is below `1e-14 · diag²` is degenerate
//!   and dropped; a face with the same vertex set as an earlier one (double-sided assets) is a
//!   duplicate and dropped;
//! - vertices no kept face references are dropped from the surface; the weld map sends each to
//!   its nearest kept vertex, so outputs on the file's topology still move it.

use std::collections::HashMap;

use super::{MeshError, RawMesh};
use crate::util::KdTree;

/// Welding options.
#[derive(Clone, Copy, Debug)]
pub struct WeldOptions {
    /// Merge distance relative to the bounding-box diagonal (0 merges exact duplicates only).
    pub tolerance: f64,
}

impl Default for WeldOptions {
    fn default() -> Self {
        Self { tolerance: 1e-6 }
    }
}

/// What welding and cleaning did, counted.
#[derive(Clone, Debug, Default)]
pub struct WeldReport {
    pub file_vertices: usize,
    pub file_faces: usize,
    /// File vertices merged into another one.
    pub merged: usize,
    /// File vertices that no kept face references.
    pub unreferenced: usize,
    pub degenerate_faces: usize,
    pub duplicate_faces: usize,
    /// Per file vertex: does a kept face reference it?
    pub referenced: Vec<bool>,
}

pub(crate) struct Welded {
    pub vertices: Vec<[f64; 3]>,
    pub faces: Vec<[u32; 3]>,
    pub weld_map: Vec<u32>,
    pub report: WeldReport,
}

pub(crate) fn weld(raw: &RawMesh, opts: &WeldOptions) -> Result<Welded, MeshError> {
    let src = &raw.source;
    let n = raw.positions.len();
    if n == 0 {
        return Err(MeshError::format(
            src,
            "vertices",
            "at least 3 vertices, found none",
        ));
    }
    if raw.triangles.is_empty() {
        return Err(MeshError::format(
            src,
            "faces",
            format!("at least one face; the file has {n} vertices and no faces"),
        ));
    }
    for (i, p) in raw.positions.iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            return Err(MeshError::format(
                src,
                format!("vertex {i}"),
                format!("finite coordinates, found {:?}", p),
            ));
        }
    }
    for (f, t) in raw.triangles.iter().enumerate() {
        for &v in t {
            if v as usize >= n {
                return Err(MeshError::format(
                    src,
                    format!("face {f}"),
                    format!("vertex indices below {n}, found {v}"),
                ));
            }
        }
    }
    let mut used = vec![false; n];
    for t in &raw.triangles {
        for &v in t {
            used[v as usize] = true;
        }
    }
    let (lo, hi) = bounds(
        raw.positions
            .iter()
            .zip(&used)
            .filter(|e| *e.1)
            .map(|e| *e.0),
    );
    let diag = ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt();
    let tol = opts.tolerance.max(0.0) * diag;

    // 1. Merge by position (hash grid of cell `tol`; exact bit match when tol == 0).
    let mut rep = vec![u32::MAX; n]; // file vertex -> provisional welded id
    let mut reps: Vec<[f64; 3]> = Vec::new();
    let mut merged = 0usize;
    if tol > 0.0 {
        let cell = |p: [f64; 3]| -> [i64; 3] {
            [
                ((p[0] - lo[0]) / tol).floor() as i64,
                ((p[1] - lo[1]) / tol).floor() as i64,
                ((p[2] - lo[2]) / tol).floor() as i64,
            ]
        };
        let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        for i in 0..n {
            if !used[i] {
                continue;
            }
            let p = raw.positions[i];
            let c = cell(p);
            let mut found = None;
            'search: for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                            for &w in list {
                                let q = reps[w as usize];
                                let d2 = (p[0] - q[0]).powi(2)
                                    + (p[1] - q[1]).powi(2)
                                    + (p[2] - q[2]).powi(2);
                                if d2 <= tol * tol {
                                    found = Some(w);
                                    break 'search;
                                }
                            }
                        }
                    }
                }
            }
            match found {
                Some(w) => {
                    rep[i] = w;
                    merged += 1;
                }
                None => {
                    let w = reps.len() as u32;
                    reps.push(p);
                    grid.entry(c).or_default().push(w);
                    rep[i] = w;
                }
            }
        }
    } else {
        let mut exact: HashMap<[u64; 3], u32> = HashMap::new();
        for i in 0..n {
            if !used[i] {
                continue;
            }
            let p = raw.positions[i];
            let key = [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()];
            match exact.get(&key) {
                Some(&w) => {
                    rep[i] = w;
                    merged += 1;
                }
                None => {
                    let w = reps.len() as u32;
                    reps.push(p);
                    exact.insert(key, w);
                    rep[i] = w;
                }
            }
        }
    }

    // 2. Faces: drop degenerate and duplicate ones.
    let min_area = 1e-14 * diag * diag;
    let mut seen: HashMap<[u32; 3], ()> = HashMap::with_capacity(raw.triangles.len());
    let mut faces = Vec::with_capacity(raw.triangles.len());
    let (mut degenerate, mut duplicate) = (0usize, 0usize);
    for t in &raw.triangles {
        let w = [rep[t[0] as usize], rep[t[1] as usize], rep[t[2] as usize]];
        if w[0] == w[1]
            || w[1] == w[2]
            || w[0] == w[2]
            || area(
                reps[w[0] as usize],
                reps[w[1] as usize],
                reps[w[2] as usize],
            ) <= min_area
        {
            degenerate += 1;
            continue;
        }
        let mut key = w;
        key.sort_unstable();
        if seen.insert(key, ()).is_some() {
            duplicate += 1;
            continue;
        }
        faces.push(w);
    }
    if faces.is_empty() {
        return Err(MeshError::format(
            src,
            "faces",
            format!(
                "at least one face with positive area; all {} faces are degenerate",
                raw.triangles.len()
            ),
        ));
    }

    // 3. Compact welded vertices to those kept faces reference.
    let mut keep = vec![u32::MAX; reps.len()];
    let mut vertices = Vec::new();
    for f in &mut faces {
        for v in f.iter_mut() {
            if keep[*v as usize] == u32::MAX {
                keep[*v as usize] = vertices.len() as u32;
                vertices.push(reps[*v as usize]);
            }
            *v = keep[*v as usize];
        }
    }
    // Renumber so welded order follows first occurrence in the file (stable, documented).
    let mut order: Vec<u32> = vec![u32::MAX; vertices.len()];
    let mut next = 0u32;
    let mut referenced = vec![false; n];
    for i in 0..n {
        if rep[i] != u32::MAX {
            let k = keep[rep[i] as usize];
            if k != u32::MAX {
                referenced[i] = true;
                if order[k as usize] == u32::MAX {
                    order[k as usize] = next;
                    next += 1;
                }
            }
        }
    }
    let mut ordered = vec![[0.0; 3]; vertices.len()];
    for (k, &o) in order.iter().enumerate() {
        ordered[o as usize] = vertices[k];
    }
    for f in &mut faces {
        for v in f.iter_mut() {
            *v = order[*v as usize];
        }
    }
    let vertices = ordered;

    // 4. Weld map; unreferenced file vertices go to their nearest kept vertex.
    let mut weld_map = vec![u32::MAX; n];
    let mut unreferenced = 0usize;
    for i in 0..n {
        if referenced[i] {
            weld_map[i] = order[keep[rep[i] as usize] as usize];
        }
    }
    if weld_map.contains(&u32::MAX) {
        let ids: Vec<u32> = (0..vertices.len() as u32).collect();
        let tree = KdTree::new(&vertices, &ids);
        for i in 0..n {
            if weld_map[i] == u32::MAX {
                unreferenced += 1;
                weld_map[i] = tree.nearest(raw.positions[i]).map(|e| e.0).unwrap_or(0);
            }
        }
    }
    Ok(Welded {
        vertices,
        faces,
        weld_map,
        report: WeldReport {
            file_vertices: n,
            file_faces: raw.triangles.len(),
            merged,
            unreferenced,
            degenerate_faces: degenerate,
            duplicate_faces: duplicate,
            referenced,
        },
    })
}

/// Axis-aligned bounding box `(lo, hi)` of the points.
pub(crate) fn bounds(points: impl Iterator<Item = [f64; 3]>) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

/// Triangle area.
pub fn area(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let x = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    0.5 * (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()
}
