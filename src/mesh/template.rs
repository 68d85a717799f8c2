//! The project's reference template: a deterministic, procedural quadruped (body, neck, head,
//! ears, four two-segment legs, tail) — the spectral frame `φ_ref` every shape is aligned to
//! and the demo mesh of `assets/`. Made here, from nothing third-party.
//!
//! **Orientation** is that of the data: +Y up, facing +Z, left/right along X (the Quaternius
//! animals and the Khronos Fox, in their glTF frames, all stand that way), feet on `y = 0`,
//! body length about 2 units.
//!
//! **Construction.** A signed distance field of round cones (capsules whose radius varies
//! along the segment), blended by a polynomial smooth minimum so the parts join in fillets; the
//! zero set is meshed by surface nets on a regular grid (one vertex per sign-changing cell, one
//! quad per sign-changing edge, split along its shorter diagonal), then each vertex is projected
//! onto the zero set by Newton steps along the field's gradient. Surface nets give a closed,
//! consistently oriented surface as long as no part is thinner than about 1.5 grid cells (a
//! thinner one can meet a grid face in its ambiguous saddle configuration and make an edge with
//! four faces: a 0.035-radius tail tip did at h = 0.04); the tail and ear tips are sized for
//! that, and `tests/assets.rs` checks the shipped mesh is watertight, manifold, genus 0, one
//! component and reproducible. Own code rather than an
//! iso-surface crate: it is short, and the template's exact bytes must not change with a
//! dependency's version.

/// One round cone: from `a` (radius `ra`) to `b` (radius `rb`).
#[derive(Clone, Copy, Debug)]
struct Part {
    a: [f64; 3],
    b: [f64; 3],
    ra: f64,
    rb: f64,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Part {
    /// Distance-like field: distance to the segment minus the interpolated radius.
    fn field(&self, p: [f64; 3]) -> f64 {
        let ab = sub(self.b, self.a);
        let t = (dot(sub(p, self.a), ab) / dot(ab, ab)).clamp(0.0, 1.0);
        let c = [
            self.a[0] + t * ab[0],
            self.a[1] + t * ab[1],
            self.a[2] + t * ab[2],
        ];
        let d = sub(p, c);
        dot(d, d).sqrt() - (self.ra + t * (self.rb - self.ra))
    }
}

/// Polynomial smooth minimum with blend width `k`.
fn smin(a: f64, b: f64, k: f64) -> f64 {
    let h = (0.5 + 0.5 * (b - a) / k).clamp(0.0, 1.0);
    b + (a - b) * h - k * h * (1.0 - h)
}

fn parts() -> Vec<Part> {
    let p = |a: [f64; 3], b: [f64; 3], ra: f64, rb: f64| Part { a, b, ra, rb };
    let mut v = vec![
        // torso: haunches to chest
        p([0.0, 1.00, -0.58], [0.0, 1.06, 0.55], 0.30, 0.33),
        // neck and head
        p([0.0, 1.18, 0.62], [0.0, 1.52, 0.92], 0.17, 0.12),
        p([0.0, 1.58, 0.92], [0.0, 1.44, 1.32], 0.15, 0.08),
        // tail
        p([0.0, 1.12, -0.78], [0.0, 0.82, -1.10], 0.075, 0.06),
    ];
    // The right side only (x > 0): the field folds x to |x|, so the shape is exactly mirror
    // symmetric.
    for side in [1.0f64] {
        // ears
        v.push(p(
            [side * 0.07, 1.68, 0.95],
            [side * 0.10, 1.84, 0.92],
            0.05,
            0.035,
        ));
        for (z, lean) in [(0.42, 0.04), (-0.42, -0.05)] {
            let x = side * 0.17;
            // upper and lower leg, knee slightly bent, hoof on y = 0
            v.push(p([x, 0.98, z], [x, 0.52, z + lean], 0.12, 0.075));
            v.push(p([x, 0.52, z + lean], [x, 0.04, z], 0.07, 0.045));
        }
    }
    v
}

/// The template's field: negative inside; mirror symmetric in x by construction.
fn field(parts: &[Part], p: [f64; 3]) -> f64 {
    let p = [p[0].abs(), p[1], p[2]];
    let mut d = parts[0].field(p);
    for q in &parts[1..] {
        d = smin(d, q.field(p), 0.06);
    }
    d
}

/// The procedural quadruped at grid spacing `h` (0.04 gives about 4,700 vertices).
pub fn quadruped(h: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let parts = parts();
    let f = |p: [f64; 3]| field(&parts, p);
    let (lo, hi) = ([-0.56, -0.12, -1.32], [0.56, 2.04, 1.60]);
    let dims: [usize; 3] = std::array::from_fn(|d| ((hi[d] - lo[d]) / h).ceil() as usize + 1);
    let at = |i: usize, j: usize, k: usize| {
        [
            lo[0] + i as f64 * h,
            lo[1] + j as f64 * h,
            lo[2] + k as f64 * h,
        ]
    };
    let idx = |i: usize, j: usize, k: usize| (k * dims[1] + j) * dims[0] + i;
    let values: Vec<f64> = (0..dims[2])
        .flat_map(|k| (0..dims[1]).flat_map(move |j| (0..dims[0]).map(move |i| (i, j, k))))
        .map(|(i, j, k)| f(at(i, j, k)))
        .collect();
    // One vertex per cell whose corners change sign: the mean of its edges' crossings.
    let cells = [dims[0] - 1, dims[1] - 1, dims[2] - 1];
    let cidx = |i: usize, j: usize, k: usize| (k * cells[1] + j) * cells[0] + i;
    let mut cell_vertex = vec![u32::MAX; cells[0] * cells[1] * cells[2]];
    let mut verts: Vec<[f64; 3]> = Vec::new();
    const EDGES: [([usize; 3], [usize; 3]); 12] = [
        ([0, 0, 0], [1, 0, 0]),
        ([0, 1, 0], [1, 1, 0]),
        ([0, 0, 1], [1, 0, 1]),
        ([0, 1, 1], [1, 1, 1]),
        ([0, 0, 0], [0, 1, 0]),
        ([1, 0, 0], [1, 1, 0]),
        ([0, 0, 1], [0, 1, 1]),
        ([1, 0, 1], [1, 1, 1]),
        ([0, 0, 0], [0, 0, 1]),
        ([1, 0, 0], [1, 0, 1]),
        ([0, 1, 0], [0, 1, 1]),
        ([1, 1, 0], [1, 1, 1]),
    ];
    for k in 0..cells[2] {
        for j in 0..cells[1] {
            for i in 0..cells[0] {
                let mut sum = [0.0; 3];
                let mut n = 0;
                for (a, b) in EDGES {
                    let (va, vb) = (
                        values[idx(i + a[0], j + a[1], k + a[2])],
                        values[idx(i + b[0], j + b[1], k + b[2])],
                    );
                    if (va < 0.0) != (vb < 0.0) {
                        let t = va / (va - vb);
                        let (pa, pb) = (
                            at(i + a[0], j + a[1], k + a[2]),
                            at(i + b[0], j + b[1], k + b[2]),
                        );
                        for d in 0..3 {
                            sum[d] += pa[d] + t * (pb[d] - pa[d]);
                        }
                        n += 1;
                    }
                }
                if n > 0 {
                    cell_vertex[cidx(i, j, k)] = verts.len() as u32;
                    verts.push(sum.map(|s| s / n as f64));
                }
            }
        }
    }
    // One quad per sign-changing grid edge, between the four cells around it, wound so the
    // normal points out of the solid (from negative to positive values).
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let mut quad = |q: [u32; 4], flip: bool, verts: &[[f64; 3]]| {
        let q = if flip { [q[0], q[3], q[2], q[1]] } else { q };
        let d02 = dot(
            sub(verts[q[0] as usize], verts[q[2] as usize]),
            sub(verts[q[0] as usize], verts[q[2] as usize]),
        );
        let d13 = dot(
            sub(verts[q[1] as usize], verts[q[3] as usize]),
            sub(verts[q[1] as usize], verts[q[3] as usize]),
        );
        if d02 <= d13 {
            faces.push([q[0], q[1], q[2]]);
            faces.push([q[0], q[2], q[3]]);
        } else {
            faces.push([q[0], q[1], q[3]]);
            faces.push([q[1], q[2], q[3]]);
        }
    };
    for k in 1..cells[2] {
        for j in 1..cells[1] {
            for i in 1..cells[0] {
                let v0 = values[idx(i, j, k)];
                // x edge (i,j,k)-(i+1,j,k): cells around it vary in j, k.
                for axis in 0..3 {
                    let (di, dj, dk) = match axis {
                        0 => (1, 0, 0),
                        1 => (0, 1, 0),
                        _ => (0, 0, 1),
                    };
                    if i + di >= dims[0] || j + dj >= dims[1] || k + dk >= dims[2] {
                        continue;
                    }
                    let v1 = values[idx(i + di, j + dj, k + dk)];
                    if (v0 < 0.0) == (v1 < 0.0) {
                        continue;
                    }
                    let c = |a: usize, b: usize, cc: usize| cell_vertex[cidx(a, b, cc)];
                    let q = match axis {
                        0 => [
                            c(i, j - 1, k - 1),
                            c(i, j, k - 1),
                            c(i, j, k),
                            c(i, j - 1, k),
                        ],
                        1 => [
                            c(i - 1, j, k - 1),
                            c(i - 1, j, k),
                            c(i, j, k),
                            c(i, j, k - 1),
                        ],
                        _ => [
                            c(i - 1, j - 1, k),
                            c(i, j - 1, k),
                            c(i, j, k),
                            c(i - 1, j, k),
                        ],
                    };
                    if q.contains(&u32::MAX) {
                        continue;
                    }
                    quad(q, v0 >= 0.0, &verts);
                }
            }
        }
    }
    // Project onto the zero set: Newton steps along the central-difference gradient.
    let e = h * 1e-3;
    for v in verts.iter_mut() {
        for _ in 0..4 {
            let fv = f(*v);
            let g: [f64; 3] = std::array::from_fn(|d| {
                let (mut a, mut b) = (*v, *v);
                a[d] += e;
                b[d] -= e;
                (f(a) - f(b)) / (2.0 * e)
            });
            let g2 = dot(g, g);
            if g2 < 1e-12 {
                break;
            }
            let step = (fv / g2).clamp(-0.5 * h, 0.5 * h);
            for d in 0..3 {
                v[d] -= step * g[d];
            }
        }
    }
    (verts, faces)
}

/// The built-in template welded into a [`Mesh`] (the mesh of `assets/template-quadruped.obj`),
/// as every command uses it when no `--template` is given.
pub fn quadruped_mesh() -> crate::mesh::Mesh {
    let (v, f) = quadruped(0.04);
    crate::mesh::Mesh::from_triangles(v, f, &crate::mesh::WeldOptions::default())
        .expect("the procedural template is a valid mesh (tests/assets.rs)")
        .1
}

/// The template as OBJ text (the file `assets/template-quadruped.obj`): 6 decimals.
pub fn quadruped_obj() -> String {
    let (v, f) = quadruped(0.04);
    let mut s = String::from("# spectralflow reference template: procedural quadruped (+Y up, facing +Z), made by src/mesh/template.rs\n");
    for p in &v {
        s.push_str(&format!("v {:.6} {:.6} {:.6}\n", p[0], p[1], p[2]));
    }
    for t in &f {
        s.push_str(&format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1));
    }
    s
}
