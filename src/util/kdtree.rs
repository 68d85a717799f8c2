//! A static 3-d tree over points, for nearest-vertex queries: component bridging, welding,
//! unreferenced vertices, the alignment's proxy meshes and orientation (the deformation graph
//! finds its nodes' neighbours by Dijkstra over the mesh instead).

/// Static k-d tree (k = 3) built by median splits; leaves hold up to `LEAF` points.
pub struct KdTree {
    points: Vec<[f64; 3]>,
    /// Point ids in tree order.
    ids: Vec<u32>,
    nodes: Vec<Node>,
}

#[derive(Clone, Copy)]
struct Node {
    /// Range of `ids` covered.
    begin: u32,
    end: u32,
    /// Children (u32::MAX for a leaf), split axis and value.
    left: u32,
    right: u32,
    axis: u8,
    split: f64,
    lo: [f64; 3],
    hi: [f64; 3],
}

const LEAF: usize = 12;

impl KdTree {
    /// Builds the tree over `points[i]` for each `i` in `ids`.
    pub fn new(points: &[[f64; 3]], ids: &[u32]) -> KdTree {
        let mut t = KdTree {
            points: points.to_vec(),
            ids: ids.to_vec(),
            nodes: Vec::new(),
        };
        if !ids.is_empty() {
            t.build(0, ids.len());
        }
        t
    }

    fn build(&mut self, begin: usize, end: usize) -> u32 {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for &i in &self.ids[begin..end] {
            let p = self.points[i as usize];
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let me = self.nodes.len() as u32;
        self.nodes.push(Node {
            begin: begin as u32,
            end: end as u32,
            left: u32::MAX,
            right: u32::MAX,
            axis: 0,
            split: 0.0,
            lo,
            hi,
        });
        if end - begin > LEAF {
            let axis = (0..3)
                .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
                .unwrap();
            let mid = (begin + end) / 2;
            let pts = &self.points;
            self.ids[begin..end].select_nth_unstable_by(mid - begin, |&a, &b| {
                pts[a as usize][axis].total_cmp(&pts[b as usize][axis])
            });
            let split = self.points[self.ids[mid] as usize][axis];
            let l = self.build(begin, mid);
            let r = self.build(mid, end);
            let n = &mut self.nodes[me as usize];
            n.left = l;
            n.right = r;
            n.axis = axis as u8;
            n.split = split;
        }
        me
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// The nearest point to `q` with squared distance below `bound2`: `(id, squared distance)`.
    pub fn nearest_within(&self, q: [f64; 3], bound2: f64) -> Option<(u32, f64)> {
        if self.nodes.is_empty() {
            return None;
        }
        let mut best: Option<(u32, f64)> = None;
        let mut best2 = bound2;
        let mut stack = vec![0u32];
        while let Some(ni) = stack.pop() {
            let n = &self.nodes[ni as usize];
            if box_dist2(q, n.lo, n.hi) >= best2 {
                continue;
            }
            if n.left == u32::MAX {
                for &i in &self.ids[n.begin as usize..n.end as usize] {
                    let d2 = dist2(q, self.points[i as usize]);
                    if d2 < best2 {
                        best2 = d2;
                        best = Some((i, d2));
                    }
                }
            } else {
                // Visit the nearer child first (pushed last).
                let (near, far) = if q[n.axis as usize] < n.split {
                    (n.left, n.right)
                } else {
                    (n.right, n.left)
                };
                stack.push(far);
                stack.push(near);
            }
        }
        best
    }

    /// The nearest point to `q`.
    pub fn nearest(&self, q: [f64; 3]) -> Option<(u32, f64)> {
        self.nearest_within(q, f64::INFINITY)
    }

    /// The `k` nearest points to `q`, nearest first.
    pub fn k_nearest(&self, q: [f64; 3], k: usize) -> Vec<(u32, f64)> {
        let mut best: Vec<(u32, f64)> = Vec::with_capacity(k + 1);
        if self.nodes.is_empty() || k == 0 {
            return best;
        }
        let mut stack = vec![0u32];
        while let Some(ni) = stack.pop() {
            let n = &self.nodes[ni as usize];
            let worst = if best.len() == k {
                best[k - 1].1
            } else {
                f64::INFINITY
            };
            if box_dist2(q, n.lo, n.hi) >= worst {
                continue;
            }
            if n.left == u32::MAX {
                for &i in &self.ids[n.begin as usize..n.end as usize] {
                    let d2 = dist2(q, self.points[i as usize]);
                    let worst = if best.len() == k {
                        best[k - 1].1
                    } else {
                        f64::INFINITY
                    };
                    if d2 < worst {
                        let pos = best.partition_point(|e| e.1 <= d2);
                        best.insert(pos, (i, d2));
                        best.truncate(k);
                    }
                }
            } else {
                let (near, far) = if q[n.axis as usize] < n.split {
                    (n.left, n.right)
                } else {
                    (n.right, n.left)
                };
                stack.push(far);
                stack.push(near);
            }
        }
        best
    }

    /// Bounding box of all points in the tree.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        self.nodes.first().map(|n| (n.lo, n.hi))
    }
}

pub fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// Squared distance from `q` to the box [lo, hi].
pub fn box_dist2(q: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> f64 {
    let mut s = 0.0;
    for a in 0..3 {
        let d = if q[a] < lo[a] {
            lo[a] - q[a]
        } else if q[a] > hi[a] {
            q[a] - hi[a]
        } else {
            0.0
        };
        s += d * d;
    }
    s
}

/// Squared distance between two boxes.
pub fn box_box_dist2(alo: [f64; 3], ahi: [f64; 3], blo: [f64; 3], bhi: [f64; 3]) -> f64 {
    let mut s = 0.0;
    for a in 0..3 {
        let d = if ahi[a] < blo[a] {
            blo[a] - ahi[a]
        } else if bhi[a] < alo[a] {
            alo[a] - bhi[a]
        } else {
            0.0
        };
        s += d * d;
    }
    s
}
