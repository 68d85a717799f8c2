//! Geodesic distances along mesh edges (Dijkstra), for evaluating point maps: the mean
//! geodesic error of a map against a ground truth, on the target scaled to unit area — the
//! measure of the shape-matching literature (ULRSSM's own evaluation uses the same edge
//! Dijkstra; the heat method gives slightly smaller values).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use rayon::prelude::*;

/// The edge graph of a triangle mesh: neighbours and Euclidean edge lengths per vertex.
pub struct EdgeGraph {
    pub offsets: Vec<usize>,
    pub neighbours: Vec<(u32, f64)>,
}

impl EdgeGraph {
    pub fn new(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> EdgeGraph {
        let n = vertices.len();
        let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
        for f in faces {
            for r in 0..3 {
                let (a, b) = (f[r], f[(r + 1) % 3]);
                adj[a as usize].push(b);
                adj[b as usize].push(a);
            }
        }
        let mut offsets = Vec::with_capacity(n + 1);
        let mut neighbours = Vec::new();
        offsets.push(0);
        for (i, a) in adj.iter_mut().enumerate() {
            a.sort_unstable();
            a.dedup();
            for &j in a.iter() {
                let (p, q) = (vertices[i], vertices[j as usize]);
                let d =
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                neighbours.push((j, d));
            }
            offsets.push(neighbours.len());
        }
        EdgeGraph {
            offsets,
            neighbours,
        }
    }

    /// Distances from `source` to every vertex (infinite where unreachable).
    pub fn distances_from(&self, source: usize) -> Vec<f64> {
        let n = self.offsets.len() - 1;
        let mut dist = vec![f64::INFINITY; n];
        let mut heap = BinaryHeap::new();
        dist[source] = 0.0;
        heap.push(Reverse((0u64, source as u32)));
        while let Some(Reverse((dbits, v))) = heap.pop() {
            let d = f64::from_bits(dbits);
            if d > dist[v as usize] {
                continue;
            }
            for &(w, l) in &self.neighbours[self.offsets[v as usize]..self.offsets[v as usize + 1]]
            {
                let nd = d + l;
                if nd < dist[w as usize] {
                    dist[w as usize] = nd;
                    // Non-negative f64 order = the order of their bit patterns.
                    heap.push(Reverse((nd.to_bits(), w)));
                }
            }
        }
        dist
    }
}

/// Per-query geodesic errors `d(pred[i], truth[i])` on the target mesh (`vertices`, `faces`)
/// scaled to unit total area. Unreachable pairs (another component) count as the largest
/// finite distance.
pub fn geodesic_errors(
    vertices: &[[f64; 3]],
    faces: &[[u32; 3]],
    pred: &[u32],
    truth: &[u32],
) -> Vec<f64> {
    assert_eq!(pred.len(), truth.len());
    let area: f64 = faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| glam::DVec3::from(vertices[i as usize]));
            0.5 * (b - a).cross(c - a).length()
        })
        .sum();
    let scale = 1.0 / area.sqrt();
    let g = EdgeGraph::new(vertices, faces);
    let mut sources: Vec<u32> = truth.to_vec();
    sources.sort_unstable();
    sources.dedup();
    let mut by_source: Vec<Vec<usize>> = vec![Vec::new(); sources.len()];
    for (i, t) in truth.iter().enumerate() {
        by_source[sources.binary_search(t).unwrap()].push(i);
    }
    let parts: Vec<Vec<(usize, f64)>> = sources
        .par_iter()
        .zip(by_source.par_iter())
        .map(|(&s, queries)| {
            let d = g.distances_from(s as usize);
            let far = d
                .iter()
                .cloned()
                .filter(|x| x.is_finite())
                .fold(0.0, f64::max);
            queries
                .iter()
                .map(|&q| {
                    (
                        q,
                        if d[pred[q] as usize].is_finite() {
                            d[pred[q] as usize]
                        } else {
                            far
                        } * scale,
                    )
                })
                .collect()
        })
        .collect();
    let mut out = vec![0.0; pred.len()];
    for (q, e) in parts.into_iter().flatten() {
        out[q] = e;
    }
    out
}
