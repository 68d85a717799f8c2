//! Procedural meshes: icospheres, flat grids and midpoint subdivision. Used by tests with known
//! answers (a sphere's spectrum, a grid's stencil) and by benchmarks that need large meshes.

/// Splits every triangle into four at its edge midpoints (positions only; no smoothing), so the
/// surface is unchanged and the vertex count grows about fourfold.
pub fn subdivide(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let mut v = vertices.to_vec();
    let mut mid = std::collections::HashMap::with_capacity(faces.len() * 2);
    let mut midpoint = |a: u32, b: u32, v: &mut Vec<[f64; 3]>| -> u32 {
        let key = (a.min(b), a.max(b));
        *mid.entry(key).or_insert_with(|| {
            let (p, q) = (v[a as usize], v[b as usize]);
            v.push([
                (p[0] + q[0]) / 2.0,
                (p[1] + q[1]) / 2.0,
                (p[2] + q[2]) / 2.0,
            ]);
            (v.len() - 1) as u32
        })
    };
    let mut f = Vec::with_capacity(faces.len() * 4);
    for t in faces {
        let ab = midpoint(t[0], t[1], &mut v);
        let bc = midpoint(t[1], t[2], &mut v);
        let ca = midpoint(t[2], t[0], &mut v);
        f.push([t[0], ab, ca]);
        f.push([ab, t[1], bc]);
        f.push([ca, bc, t[2]]);
        f.push([ab, bc, ca]);
    }
    (v, f)
}

/// An icosphere of radius 1: the icosahedron subdivided `level` times, projected to the sphere
/// (10·4^level + 2 vertices).
pub fn icosphere(level: u32) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<[f64; 3]> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let project = |v: &mut Vec<[f64; 3]>| {
        for p in v.iter_mut() {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            *p = [p[0] / r, p[1] / r, p[2] / r];
        }
    };
    project(&mut v);
    for _ in 0..level {
        let (nv, nf) = subdivide(&v, &f);
        v = nv;
        f = nf;
        project(&mut v);
    }
    (v, f)
}

/// A flat `nx × ny`-vertex grid of spacing `h` in the z = 0 plane, each square split along the
/// same diagonal (right isosceles triangles).
pub fn grid(nx: usize, ny: usize, h: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let mut v = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            v.push([i as f64 * h, j as f64 * h, 0.0]);
        }
    }
    let id = |i: usize, j: usize| (j * nx + i) as u32;
    let mut f = Vec::new();
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            f.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            f.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    (v, f)
}
