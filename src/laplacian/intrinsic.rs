//! The intrinsic triangulation the cotangent weights are computed on (in the spirit of Sharp &
//! Crane 2020, "A Laplacian for Nonmanifold Triangle Meshes", without its tufted cover):
//!
//! 1. **Mollification** (their §4.5): every edge length is increased by the smallest `ε ≥ 0`
//!    that makes every triangle satisfy the triangle inequality with margin `δ = 1e-5 · mean
//!    edge length`. Slivers and zero-area faces get a small positive area, so no cotangent is
//!    infinite or NaN.
//! 2. **Intrinsic Delaunay flips**: an interior edge whose opposite angles sum to more than π is
//!    replaced by the other diagonal of its two triangles, its length found by laying the pair
//!    out in the plane. Flips repeat until every flippable edge is Delaunay. The geometry (the
//!    metric) is unchanged; only the triangulation is. On the result every flippable edge has a
//!    non-negative cotangent weight, so `L` is a weighted graph Laplacian with non-negative
//!    weights: PSD, diagonally dominant, with the maximum principle.
//!
//! Edges with more than two faces (non-manifold) or whose two faces disagree in orientation are
//! not flipped; their weights may stay negative, but `L` remains PSD, being a sum of per-triangle
//! P1 stiffness matrices, each PSD on a valid (mollified) triangle.

const NONE: u32 = u32::MAX;

/// Halfedge `h = 3f + c` of face `f` runs from corner `c` to corner `c + 1` (mod 3); the corner
/// opposite it is `c + 2`.
pub struct IntrinsicTriangulation {
    /// Tail vertex of each halfedge.
    pub tail: Vec<u32>,
    /// Opposite halfedge across a flippable (manifold, consistently oriented) edge, or NONE.
    pub twin: Vec<u32>,
    /// Intrinsic length of each halfedge's edge.
    pub len: Vec<f64>,
    /// How much every length was increased by mollification.
    pub mollify_eps: f64,
    /// Number of Delaunay flips performed.
    pub flips: usize,
    /// Number of edges that cannot be flipped (boundary, non-manifold, inconsistent orientation).
    pub unflippable_edges: usize,
}

#[inline]
fn next(h: usize) -> usize {
    if h % 3 == 2 {
        h - 2
    } else {
        h + 1
    }
}

#[inline]
fn prev(h: usize) -> usize {
    if h % 3 == 0 {
        h + 2
    } else {
        h - 1
    }
}

impl IntrinsicTriangulation {
    /// Builds the halfedge structure and the mollified lengths of `faces` over `vertices`.
    pub fn new(vertices: &[[f64; 3]], faces: &[[u32; 3]], mollify_factor: f64) -> Self {
        let nh = faces.len() * 3;
        let mut tail = vec![0u32; nh];
        let mut len = vec![0f64; nh];
        for (f, t) in faces.iter().enumerate() {
            for c in 0..3 {
                let (a, b) = (t[c] as usize, t[(c + 1) % 3] as usize);
                tail[3 * f + c] = t[c];
                let (p, q) = (vertices[a], vertices[b]);
                len[3 * f + c] =
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
            }
        }
        // Twins: group halfedges by undirected edge — bucketed by the edge's lower vertex
        // (a counting sort, O(n)), each bucket of a few halfedges sorted by (upper vertex,
        // halfedge), so equal edges sit side by side in halfedge order.
        let nv = vertices.len();
        let mut start = vec![0usize; nv + 1];
        for h in 0..nh {
            start[tail[h].min(tail[next(h)]) as usize + 1] += 1;
        }
        for v in 0..nv {
            start[v + 1] += start[v];
        }
        let mut keyed: Vec<(u32, u32)> = vec![(0, 0); nh];
        let mut fill = start.clone();
        for h in 0..nh {
            let (a, b) = (tail[h], tail[next(h)]);
            let lo = a.min(b) as usize;
            keyed[fill[lo]] = (a.max(b), h as u32);
            fill[lo] += 1;
        }
        let mut twin = vec![NONE; nh];
        let mut unflippable = 0usize;
        for v in 0..nv {
            let bucket = &mut keyed[start[v]..start[v + 1]];
            bucket.sort_unstable();
            let mut i = 0;
            while i < bucket.len() {
                let mut j = i;
                while j < bucket.len() && bucket[j].0 == bucket[i].0 {
                    j += 1;
                }
                if j - i == 2 {
                    let (h1, h2) = (bucket[i].1 as usize, bucket[i + 1].1 as usize);
                    if tail[h1] != tail[h2] {
                        twin[h1] = h2 as u32;
                        twin[h2] = h1 as u32;
                    } else {
                        unflippable += 1;
                    }
                } else {
                    unflippable += 1;
                }
                i = j;
            }
        }
        // Mollification.
        let mean = if nh > 0 {
            len.iter().sum::<f64>() / nh as f64
        } else {
            0.0
        };
        let delta = mollify_factor * mean;
        let mut eps = 0.0f64;
        for f in 0..faces.len() {
            let l = [len[3 * f], len[3 * f + 1], len[3 * f + 2]];
            for c in 0..3 {
                eps = eps.max(delta - (l[(c + 1) % 3] + l[(c + 2) % 3] - l[c]));
            }
        }
        if eps > 0.0 {
            for l in &mut len {
                *l += eps;
            }
        }
        // Shared edges must carry the same length on both halfedges (they do: same endpoints).
        IntrinsicTriangulation {
            tail,
            twin,
            len,
            mollify_eps: eps,
            flips: 0,
            unflippable_edges: unflippable,
        }
    }

    /// Cotangent of the angle opposite halfedge `h` in its face.
    pub fn cot_opposite(&self, h: usize) -> f64 {
        let a = self.len[h];
        let b = self.len[next(h)];
        let c = self.len[prev(h)];
        let area = heron(a, b, c);
        (b * b + c * c - a * a) / (4.0 * area)
    }

    /// Area of face `f` from its intrinsic lengths.
    pub fn face_area(&self, f: usize) -> f64 {
        heron(self.len[3 * f], self.len[3 * f + 1], self.len[3 * f + 2])
    }

    /// Flips edges until every flippable edge is Delaunay (or a safety cap is reached).
    pub fn make_delaunay(&mut self) {
        let nh = self.tail.len();
        let mut queue: Vec<u32> = (0..nh as u32)
            .filter(|&h| {
                self.twin[h as usize] != NONE && (h as usize) < self.twin[h as usize] as usize
            })
            .collect();
        queue.reverse();
        let mut in_queue = vec![false; nh];
        for &h in &queue {
            in_queue[h as usize] = true;
        }
        let cap = 20 * nh + 1000;
        let mut steps = 0usize;
        while let Some(h) = queue.pop() {
            let h = h as usize;
            in_queue[h] = false;
            steps += 1;
            if steps > cap {
                break;
            }
            let t = self.twin[h];
            if t == NONE {
                continue;
            }
            let t = t as usize;
            if self.cot_opposite(h) + self.cot_opposite(t) >= -1e-12 {
                continue;
            }
            if let Some(outer) = self.flip(h) {
                for o in outer {
                    let o = o as usize;
                    let canon = if self.twin[o] != NONE {
                        o.min(self.twin[o] as usize)
                    } else {
                        o
                    };
                    if self.twin[canon] != NONE && !in_queue[canon] {
                        in_queue[canon] = true;
                        queue.push(canon as u32);
                    }
                }
            }
        }
    }

    /// Flips the edge of halfedge `h`; returns the four outer halfedges of the quad, or `None`
    /// when the flip is not possible here.
    fn flip(&mut self, h: usize) -> Option<[u32; 4]> {
        let t = self.twin[h] as usize;
        let (fa, fb) = (h / 3, t / 3);
        if fa == fb {
            return None;
        }
        let (a1, a2) = (next(h), prev(h)); // j->k, k->i
        let (b1, b2) = (next(t), prev(t)); // i->l, l->j
        let (i, j) = (self.tail[h], self.tail[t]);
        let k = self.tail[a2];
        let l = self.tail[b2];
        if k == l || i == j {
            return None;
        }
        let outer = [self.twin[a1], self.twin[a2], self.twin[b1], self.twin[b2]];
        for &o in &outer {
            if o != NONE && (o as usize / 3 == fa || o as usize / 3 == fb) {
                return None;
            }
        }
        let (l_ij, l_jk, l_ki, l_il, l_lj) = (
            self.len[h],
            self.len[a1],
            self.len[a2],
            self.len[b1],
            self.len[b2],
        );
        // Lay out i = (0,0), j = (l_ij, 0); k above, l below the x axis.
        let kx = (l_ij * l_ij + l_ki * l_ki - l_jk * l_jk) / (2.0 * l_ij);
        let ky = (l_ki * l_ki - kx * kx).max(0.0).sqrt();
        let lx = (l_ij * l_ij + l_il * l_il - l_lj * l_lj) / (2.0 * l_ij);
        let ly = -(l_il * l_il - lx * lx).max(0.0).sqrt();
        let l_kl = ((kx - lx).powi(2) + (ky - ly).powi(2)).sqrt();
        // The new triangles must be valid.
        let ok = |a: f64, b: f64, c: f64| a + b > c && b + c > a && c + a > b;
        if !(l_kl > 0.0 && l_kl.is_finite() && ok(l_ki, l_il, l_kl) && ok(l_lj, l_jk, l_kl)) {
            return None;
        }
        let (sa, sb) = (3 * fa, 3 * fb);
        let (t_a1, t_a2, t_b1, t_b2) = (outer[0], outer[1], outer[2], outer[3]);
        // Face A' = (k, i, l), face B' = (l, j, k).
        let set = |s: &mut Self, slot: usize, tail: u32, len: f64, twin: u32| {
            s.tail[slot] = tail;
            s.len[slot] = len;
            s.twin[slot] = twin;
            if twin != NONE {
                s.twin[twin as usize] = slot as u32;
            }
        };
        set(self, sa, k, l_ki, t_a2);
        set(self, sa + 1, i, l_il, t_b1);
        set(self, sb, l, l_lj, t_b2);
        set(self, sb + 1, j, l_jk, t_a1);
        self.tail[sa + 2] = l;
        self.len[sa + 2] = l_kl;
        self.tail[sb + 2] = k;
        self.len[sb + 2] = l_kl;
        self.twin[sa + 2] = (sb + 2) as u32;
        self.twin[sb + 2] = (sa + 2) as u32;
        self.flips += 1;
        Some([sa as u32, (sa + 1) as u32, sb as u32, (sb + 1) as u32])
    }
}

/// Triangle area from side lengths (Kahan's stable form of Heron's formula), never below a
/// tiny positive floor.
pub fn heron(a: f64, b: f64, c: f64) -> f64 {
    let mut s = [a, b, c];
    s.sort_by(|x, y| y.total_cmp(x)); // a >= b >= c
    let (a, b, c) = (s[0], s[1], s[2]);
    let p = (a + (b + c)) * (c - (a - b)) * (c + (a - b)) * (a + (b - c));
    0.25 * p.max(0.0).sqrt().max(1e-300)
}
