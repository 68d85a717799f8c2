//! Connected components and the weak bridges that join them.
//!
//! A mesh whose eyes, antlers or hooves are separate pieces has one zero eigenvalue per piece,
//! and its low-frequency eigenvectors are piecewise constant: each piece would move on its own.
//! We join the pieces into one connected operator with **bridge edges**: the components are
//! linked along a minimum spanning tree of their closest-vertex distances (Borůvka rounds), and
//! for every tree link the `bridge_vertices` vertices of the smaller piece nearest to the other
//! piece are each joined to their nearest vertex in the other piece, with the (dimensionless)
//! cotangent-like weight `bridge_weight`. A piece of mass `m` tied by `b` bridges of weight `w`
//! gains a relative-motion frequency of about `b·w/m`, far above the low spectrum for small
//! pieces, so they move with the body. The mass matrix is not changed.

use crate::util::kdtree::{box_box_dist2, KdTree};

/// Union-find with path halving.
pub struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    pub fn new(n: usize) -> Self {
        Self {
            parent: (0..n as u32).collect(),
        }
    }
    pub fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let p = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = p;
            x = p;
        }
        x
    }
    pub fn union(&mut self, a: u32, b: u32) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        self.parent[hi as usize] = lo;
        true
    }
}

/// Component id (0-based, in order of lowest vertex) of every vertex.
pub fn components(n: usize, faces: &[[u32; 3]]) -> (Vec<u32>, usize) {
    let mut uf = UnionFind::new(n);
    for f in faces {
        uf.union(f[0], f[1]);
        uf.union(f[1], f[2]);
    }
    let mut id = vec![u32::MAX; n];
    let mut label = vec![u32::MAX; n];
    let mut count = 0u32;
    for v in 0..n {
        let r = uf.find(v as u32) as usize;
        if label[r] == u32::MAX {
            label[r] = count;
            count += 1;
        }
        id[v] = label[r];
    }
    (id, count as usize)
}

/// One bridge edge `(a, b)` with its weight.
pub type Bridge = (u32, u32, f64);

/// The bridge edges joining all components of the mesh into one.
pub fn bridges(
    vertices: &[[f64; 3]],
    comp: &[u32],
    ncomp: usize,
    bridge_vertices: usize,
    weight: f64,
) -> Vec<Bridge> {
    if ncomp <= 1 {
        return Vec::new();
    }
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); ncomp];
    for (v, &c) in comp.iter().enumerate() {
        members[c as usize].push(v as u32);
    }
    let trees: Vec<KdTree> = members.iter().map(|m| KdTree::new(vertices, m)).collect();
    let boxes: Vec<([f64; 3], [f64; 3])> = trees
        .iter()
        .map(|t| t.bounds().expect("non-empty component"))
        .collect();
    let mut uf = UnionFind::new(ncomp);
    let mut links: Vec<(u32, u32)> = Vec::new();
    let mut groups = ncomp;
    while groups > 1 {
        // Borůvka: for every group, its closest link to another group.
        let mut best: Vec<Option<(f64, u32, u32)>> = vec![None; ncomp];
        for a in 0..ncomp {
            let ga = uf.find(a as u32) as usize;
            for b in 0..ncomp {
                if uf.find(b as u32) as usize == ga {
                    continue;
                }
                let bound = best[ga].map(|e| e.0).unwrap_or(f64::INFINITY);
                if box_box_dist2(boxes[a].0, boxes[a].1, boxes[b].0, boxes[b].1) >= bound {
                    continue;
                }
                // Exact closest pair between components a and b (query the smaller set).
                let (small, large) = if members[a].len() <= members[b].len() {
                    (a, b)
                } else {
                    (b, a)
                };
                let mut d_best = bound;
                let mut found = false;
                for &v in &members[small] {
                    if let Some((_, d2)) = trees[large].nearest_within(vertices[v as usize], d_best)
                    {
                        d_best = d2;
                        found = true;
                    }
                }
                if found {
                    best[ga] = Some((d_best, a as u32, b as u32));
                }
            }
        }
        let mut merged_any = false;
        for e in best.into_iter().flatten() {
            if uf.union(e.1, e.2) {
                links.push((e.1, e.2));
                groups -= 1;
                merged_any = true;
            }
        }
        if !merged_any {
            break;
        }
    }
    let mut out = Vec::new();
    for (a, b) in links {
        let (small, large) = if members[a as usize].len() <= members[b as usize].len() {
            (a as usize, b as usize)
        } else {
            (b as usize, a as usize)
        };
        // Vertices of the small piece ordered by distance to the large one.
        let mut cand: Vec<(f64, u32, u32)> = members[small]
            .iter()
            .filter_map(|&v| {
                trees[large]
                    .nearest(vertices[v as usize])
                    .map(|(u, d2)| (d2, v, u))
            })
            .collect();
        cand.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        for &(_, v, u) in cand.iter().take(bridge_vertices.max(1)) {
            out.push((v, u, weight));
        }
    }
    out
}
