//! The embedded deformation graph (paper §3.3 end, Appendix A.1; Sumner et al. 2007) that
//! carries the low-frequency motion `V̂_t = φ̃ Ĉ_t` to the full-resolution mesh.
//!
//! - **Nodes**: `m` vertices by farthest-point sampling in geodesic distance (first node: the
//!   vertex farthest from vertex 0; each next one the vertex farthest from all nodes so far).
//! - **Geodesic distance**: Dijkstra on the graph of the Laplacian's off-diagonal pattern with
//!   Euclidean edge lengths — the mesh edges, the edges the intrinsic-Delaunay flips add (a
//!   slightly shorter path across a flipped quad) and the component bridges, so eyes and antlers
//!   that are separate pieces are reached from the body and move with it.
//! - **Neighbours** `N(i)`: each vertex's `K` geodesically nearest nodes (one multi-source
//!   Dijkstra that settles `K` labels per vertex; memory linear in `n·K`).
//! - **Weights** (Eq. 13): `exp(−d²/2σ²)` normalized over `N(i)`, with `σ` the farthest-point
//!   sampling's covering radius `r` (every vertex lies within `r` of a node, so its nearest node
//!   always weighs at least `e^{-1/2}` of the largest possible weight, and a vertex between
//!   nodes blends them smoothly).
//! - **Node transforms**: for node `j`, the weighted Kabsch fit (SVD, proper rotation) of its
//!   influence region — the vertices with `j ∈ N(i)`, weighted by `w_ij` — from `V̂_0` to
//!   `V̂_t`, with `t_j = ĉ_t − g_j − R_j (ĉ_0 − g_j)` from the weighted centroids, so a rigid
//!   motion of `V̂` is reproduced exactly by Eq. (12).
//! - **Skinning** (Eq. 12): [`DeformationGraph::skin_cpu`] here, `shaders/skin.wgsl` through
//!   [`super::carry`] on the GPU.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use faer::Mat;
use rayon::prelude::*;

use crate::util::csr::Csr;

/// How the graph is built.
#[derive(Clone, Debug)]
pub struct GraphOptions {
    /// Nodes `m` (at most the vertex count).
    pub nodes: usize,
    /// Nodes per vertex `K` (4: the four joint influences glTF skinning, three.js and Bevy
    /// take per vertex, so the skinned export carries Eq. 12 exactly).
    pub k: usize,
    /// `σ` as a multiple of the covering radius.
    pub sigma_factor: f64,
}

impl Default for GraphOptions {
    fn default() -> Self {
        Self {
            nodes: 128,
            k: 4,
            sigma_factor: 1.0,
        }
    }
}

/// A rigid transform of a node: `x ↦ R (x − g) + g + t`, `R` row-major.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NodeTransform {
    pub r: [f64; 9],
    pub t: [f64; 3],
}

impl NodeTransform {
    pub const IDENTITY: NodeTransform = NodeTransform {
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        t: [0.0; 3],
    };
}

/// The graph: node vertices and positions, each vertex's `K` nodes, distances and weights.
#[derive(Clone, Debug)]
pub struct DeformationGraph {
    /// The vertex each node sits on.
    pub node_vertices: Vec<u32>,
    /// `g_j` (the rest positions of the node vertices).
    pub nodes: Vec<[f64; 3]>,
    pub k: usize,
    /// `n × K` node indices (a vertex that reaches fewer than `K` nodes repeats its first with
    /// weight 0).
    pub neighbours: Vec<u32>,
    /// `n × K` geodesic distances (∞ on padded entries).
    pub distances: Vec<f64>,
    /// `n × K` weights of Eq. 13, summing to one per vertex.
    pub weights: Vec<f64>,
    /// The covering radius `r` and the `σ` used.
    pub radius: f64,
    pub sigma: f64,
    /// Influence regions: for node `j`, `(vertex, w_ij)` pairs in `region_ptr[j]..region_ptr[j+1]`.
    region_ptr: Vec<usize>,
    region: Vec<(u32, f64)>,
}

/// The adjacency of a symmetric sparse pattern with Euclidean edge lengths.
struct Edges {
    ptr: Vec<usize>,
    adj: Vec<(u32, f64)>,
}

impl Edges {
    fn new(vertices: &[[f64; 3]], pattern: &Csr) -> Edges {
        let mut ptr = Vec::with_capacity(vertices.len() + 1);
        let mut adj = Vec::with_capacity(pattern.nnz());
        ptr.push(0);
        for i in 0..vertices.len() {
            for &j in &pattern.col_idx[pattern.row_ptr[i]..pattern.row_ptr[i + 1]] {
                if j as usize != i {
                    let (p, q) = (vertices[i], vertices[j as usize]);
                    adj.push((
                        j,
                        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
                            .sqrt(),
                    ));
                }
            }
            ptr.push(adj.len());
        }
        Edges { ptr, adj }
    }

    fn of(&self, v: usize) -> &[(u32, f64)] {
        &self.adj[self.ptr[v]..self.ptr[v + 1]]
    }

    /// Lowers `dist` to the distance from `source` where that is smaller, expanding only where
    /// it did (the incremental step of farthest-point sampling).
    fn lower_from(&self, source: usize, dist: &mut [f64]) {
        let mut heap = BinaryHeap::new();
        dist[source] = 0.0;
        heap.push(Reverse((0u64, source as u32)));
        while let Some(Reverse((bits, v))) = heap.pop() {
            let d = f64::from_bits(bits);
            if d > dist[v as usize] {
                continue;
            }
            for &(w, l) in self.of(v as usize) {
                let nd = d + l;
                if nd < dist[w as usize] {
                    dist[w as usize] = nd;
                    // Non-negative f64s order as their bit patterns.
                    heap.push(Reverse((nd.to_bits(), w)));
                }
            }
        }
    }
}

/// Why a graph could not be built or fitted.
#[derive(Debug, thiserror::Error)]
pub enum GraphError {
    #[error("deformation graph: {0}")]
    Input(String),
}

impl DeformationGraph {
    /// Builds the graph on rest positions `vertices` with the edge pattern of `pattern` (the
    /// Laplacian).
    pub fn build(
        vertices: &[[f64; 3]],
        pattern: &Csr,
        opts: &GraphOptions,
    ) -> Result<DeformationGraph, GraphError> {
        let n = vertices.len();
        if n == 0 || pattern.nrows != n {
            return Err(GraphError::Input(format!(
                "{n} vertices and a {}-row edge pattern",
                pattern.nrows
            )));
        }
        if opts.nodes == 0
            || opts.k == 0
            || !(opts.sigma_factor > 0.0 && opts.sigma_factor.is_finite())
        {
            return Err(GraphError::Input(format!(
                "nodes {}, K {}, σ factor {}: all must be positive",
                opts.nodes, opts.k, opts.sigma_factor
            )));
        }
        let m = opts.nodes.min(n);
        let k = opts.k.min(m);
        let edges = Edges::new(vertices, pattern);
        // Farthest-point sampling. Unreached vertices (another component when bridging is off)
        // stay at ∞ and so are taken next: every piece gets nodes.
        let mut dist = vec![f64::INFINITY; n];
        edges.lower_from(0, &mut dist);
        let far = |d: &[f64]| -> usize {
            let mut best = 0;
            for i in 1..d.len() {
                if d[i] > d[best] {
                    best = i;
                }
            }
            best
        };
        let first = far(&dist);
        dist.iter_mut().for_each(|d| *d = f64::INFINITY);
        let mut node_vertices = Vec::with_capacity(m);
        let mut next = first;
        for _ in 0..m {
            node_vertices.push(next as u32);
            edges.lower_from(next, &mut dist);
            next = far(&dist);
        }
        let radius = dist[next].max(1e-12);
        // K nearest nodes per vertex: Dijkstra with (distance, vertex, node) labels, K settled
        // labels per vertex.
        let mut labels: Vec<(u32, f64)> = vec![(u32::MAX, f64::INFINITY); n * k];
        let mut count = vec![0u8; n];
        let has = |labels: &[(u32, f64)], count: &[u8], v: usize, j: u32| {
            labels[v * k..v * k + count[v] as usize]
                .iter()
                .any(|l| l.0 == j)
        };
        let mut heap = BinaryHeap::new();
        for (j, &v) in node_vertices.iter().enumerate() {
            heap.push(Reverse((0u64, v, j as u32)));
        }
        while let Some(Reverse((bits, v, j))) = heap.pop() {
            let (vu, d) = (v as usize, f64::from_bits(bits));
            if count[vu] as usize >= k || has(&labels, &count, vu, j) {
                continue;
            }
            labels[vu * k + count[vu] as usize] = (j, d);
            count[vu] += 1;
            for &(w, l) in edges.of(vu) {
                let wu = w as usize;
                if (count[wu] as usize) < k && !has(&labels, &count, wu, j) {
                    heap.push(Reverse(((d + l).to_bits(), w, j)));
                }
            }
        }
        let sigma = radius * opts.sigma_factor;
        let mut neighbours = vec![0u32; n * k];
        let mut distances = vec![f64::INFINITY; n * k];
        let mut weights = vec![0.0f64; n * k];
        for v in 0..n {
            let c = count[v] as usize;
            if c == 0 {
                return Err(GraphError::Input(format!("vertex {v} reaches no node")));
            }
            let row = &labels[v * k..v * k + c];
            // Relative to the nearest, so far vertices do not underflow to 0/0.
            let d0 = row[0].1;
            let e: Vec<f64> = row
                .iter()
                .map(|&(_, d)| (-(d * d - d0 * d0) / (2.0 * sigma * sigma)).exp())
                .collect();
            let s: f64 = e.iter().sum();
            for s_ in 0..k {
                let (j, d, w) = if s_ < c {
                    (row[s_].0, row[s_].1, e[s_] / s)
                } else {
                    (row[0].0, f64::INFINITY, 0.0)
                };
                neighbours[v * k + s_] = j;
                distances[v * k + s_] = d;
                weights[v * k + s_] = w;
            }
        }
        // Influence regions (node → its vertices and weights).
        let mut region_ptr = vec![0usize; m + 1];
        for (s, &j) in neighbours.iter().enumerate() {
            if weights[s] > 0.0 {
                region_ptr[j as usize + 1] += 1;
            }
        }
        for j in 0..m {
            region_ptr[j + 1] += region_ptr[j];
        }
        let mut fill = region_ptr.clone();
        let mut region = vec![(0u32, 0.0f64); region_ptr[m]];
        for (s, &j) in neighbours.iter().enumerate() {
            if weights[s] > 0.0 {
                region[fill[j as usize]] = ((s / k) as u32, weights[s]);
                fill[j as usize] += 1;
            }
        }
        let nodes = node_vertices
            .iter()
            .map(|&v| vertices[v as usize])
            .collect();
        Ok(DeformationGraph {
            node_vertices,
            nodes,
            k,
            neighbours,
            distances,
            weights,
            radius,
            sigma,
            region_ptr,
            region,
        })
    }

    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    pub fn vertex_count(&self) -> usize {
        self.neighbours.len() / self.k
    }

    /// The node transforms that carry the low-frequency rest shape `rest` (`V̂_0`) to `frame`
    /// (`V̂_t`): weighted Kabsch per influence region.
    pub fn fit(
        &self,
        rest: &[[f64; 3]],
        frame: &[[f64; 3]],
    ) -> Result<Vec<NodeTransform>, GraphError> {
        let n = self.vertex_count();
        if rest.len() != n || frame.len() != n {
            return Err(GraphError::Input(format!(
                "fit: {} and {} positions for a graph of {n} vertices",
                rest.len(),
                frame.len()
            )));
        }
        if let Some(i) = rest
            .iter()
            .chain(frame)
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(GraphError::Input(format!(
                "fit: position {} is not finite",
                i % n
            )));
        }
        Ok((0..self.node_count())
            .into_par_iter()
            .map(|j| self.fit_node(j, rest, frame))
            .collect())
    }

    fn fit_node(&self, j: usize, rest: &[[f64; 3]], frame: &[[f64; 3]]) -> NodeTransform {
        let region = &self.region[self.region_ptr[j]..self.region_ptr[j + 1]];
        let g = self.nodes[j];
        let (mut c0, mut ct, mut ws) = ([0.0f64; 3], [0.0f64; 3], 0.0);
        for &(v, w) in region {
            for a in 0..3 {
                c0[a] += w * rest[v as usize][a];
                ct[a] += w * frame[v as usize][a];
            }
            ws += w;
        }
        if ws <= 0.0 {
            // A node that influences nothing (only possible with K < the nodes a vertex can
            // see): follow its own vertex.
            let v = self.node_vertices[j] as usize;
            let t = [0, 1, 2].map(|a| frame[v][a] - rest[v][a]);
            return NodeTransform {
                r: NodeTransform::IDENTITY.r,
                t,
            };
        }
        c0 = c0.map(|c| c / ws);
        ct = ct.map(|c| c / ws);
        // H = Σ w (p − c0)(q − ct)ᵀ.
        let mut h = Mat::<f64>::zeros(3, 3);
        for &(v, w) in region {
            let p = [0, 1, 2].map(|a| rest[v as usize][a] - c0[a]);
            let q = [0, 1, 2].map(|a| frame[v as usize][a] - ct[a]);
            for a in 0..3 {
                for b in 0..3 {
                    h[(a, b)] += w * p[a] * q[b];
                }
            }
        }
        let scale: f64 = (0..3).map(|a| h[(a, a)].abs()).sum::<f64>();
        let r = if scale > 0.0 { kabsch(&h) } else { None }.unwrap_or(NodeTransform::IDENTITY.r);
        let rc = matvec(&r, [c0[0] - g[0], c0[1] - g[1], c0[2] - g[2]]);
        let t = [0, 1, 2].map(|a| ct[a] - g[a] - rc[a]);
        NodeTransform { r, t }
    }

    /// The influences (`K` nodes and weights) of the graph's own vertices, or, with `map`, of
    /// other points each taking those of vertex `map[i]` (a file vertex its welded vertex's).
    pub fn influences(&self, map: Option<&[u32]>) -> Influences {
        let k = self.k;
        match map {
            None => Influences {
                k,
                neighbours: self.neighbours.clone(),
                weights: self.weights.clone(),
            },
            Some(map) => Influences {
                k,
                neighbours: map
                    .iter()
                    .flat_map(|&v| {
                        self.neighbours[v as usize * k..(v as usize + 1) * k]
                            .iter()
                            .copied()
                    })
                    .collect(),
                weights: map
                    .iter()
                    .flat_map(|&v| {
                        self.weights[v as usize * k..(v as usize + 1) * k]
                            .iter()
                            .copied()
                    })
                    .collect(),
            },
        }
    }

    /// Eq. (12) on the CPU for points `x` with influences `inf` (one row per point) and one
    /// frame's node transforms.
    pub fn skin_cpu(
        &self,
        inf: &Influences,
        x: &[[f64; 3]],
        transforms: &[NodeTransform],
    ) -> Vec<[f64; 3]> {
        let k = inf.k;
        x.par_iter()
            .enumerate()
            .map(|(i, xi)| {
                let mut y = [0.0f64; 3];
                for s in 0..k {
                    let w = inf.weights[i * k + s];
                    if w == 0.0 {
                        continue;
                    }
                    let j = inf.neighbours[i * k + s] as usize;
                    let (g, tr) = (self.nodes[j], &transforms[j]);
                    let r = matvec(&tr.r, [xi[0] - g[0], xi[1] - g[1], xi[2] - g[2]]);
                    for a in 0..3 {
                        y[a] += w * (r[a] + g[a] + tr.t[a]);
                    }
                }
                y
            })
            .collect()
    }
}

/// Per point, `K` node indices and weights (Eq. 12's `N(i)` and `w_ij`), `n × K` row-major.
#[derive(Clone, Debug)]
pub struct Influences {
    pub k: usize,
    pub neighbours: Vec<u32>,
    pub weights: Vec<f64>,
}

fn matvec(r: &[f64; 9], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|a| r[3 * a] * v[0] + r[3 * a + 1] * v[1] + r[3 * a + 2] * v[2])
}

/// The proper rotation `R` minimizing `Σ w |R p − q|²` from `H = Σ w p qᵀ`: with `H = U Σ Vᵀ`,
/// `R = V diag(1, 1, det(V Uᵀ)) Uᵀ`.
pub(crate) fn kabsch(h: &Mat<f64>) -> Option<[f64; 9]> {
    let svd = h.svd().ok()?;
    let (u, v) = (svd.U(), svd.V());
    let vut = v * u.transpose();
    let det = vut[(0, 0)] * (vut[(1, 1)] * vut[(2, 2)] - vut[(1, 2)] * vut[(2, 1)])
        - vut[(0, 1)] * (vut[(1, 0)] * vut[(2, 2)] - vut[(1, 2)] * vut[(2, 0)])
        + vut[(0, 2)] * (vut[(1, 0)] * vut[(2, 1)] - vut[(1, 1)] * vut[(2, 0)]);
    let d = if det < 0.0 { -1.0 } else { 1.0 };
    let mut r = [0.0f64; 9];
    for a in 0..3 {
        for b in 0..3 {
            r[3 * a + b] =
                v[(a, 0)] * u[(b, 0)] + v[(a, 1)] * u[(b, 1)] + d * v[(a, 2)] * u[(b, 2)];
        }
    }
    r.iter().all(|x| x.is_finite()).then_some(r)
}
