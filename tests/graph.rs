//! The deformation graph (`src/animate/graph.rs`) against independent references: geodesic
//! K-nearest nodes against brute-force Dijkstra from every node, Eq. 13 weights by hand, a
//! rigid motion reproduced exactly, a smooth bend reproduced closely, the GPU carry against the
//! CPU one, and the preview's silhouette against a CPU rasterization.

mod common;

use spectralflow::align::geodesic::EdgeGraph;
use spectralflow::animate::preview::{camera, render_frames, PreviewOptions, BACKGROUND};
use spectralflow::animate::{carry, DeformationGraph, GraphOptions};
use spectralflow::gpu::backend::Backend;
use spectralflow::laplacian::{LaplacianKind, LaplacianOptions, Operators};
use spectralflow::mesh::{shapes, Mesh, WeldOptions};

/// A welded, normalized mesh.
fn mesh(v: Vec<[f64; 3]>, f: Vec<[u32; 3]>) -> Mesh {
    Mesh::from_triangles(v, f, &WeldOptions::default())
        .unwrap()
        .1
}

/// An elongated blob (ellipsoid with bumps): a shape a smooth bend visibly deforms.
fn blob() -> Mesh {
    let (v, f) = shapes::icosphere(4);
    let v = v
        .into_iter()
        .map(|p| {
            [
                0.35 * p[0] * (1.0 + 0.1 * (3.0 * p[1]).sin()),
                1.2 * p[1],
                0.35 * p[2],
            ]
        })
        .collect();
    mesh(v, f)
}

fn rotation(axis: [f64; 3], angle: f64) -> [f64; 9] {
    let l = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let [x, y, z] = axis.map(|a| a / l);
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    ]
}

fn apply(r: &[f64; 9], p: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|a| r[3 * a] * p[0] + r[3 * a + 1] * p[1] + r[3 * a + 2] * p[2])
}

#[test]
fn nearest_nodes_and_weights_match_brute_force_dijkstra() {
    let m = blob();
    // The plain cotangent Laplacian of one component: its off-diagonal pattern is exactly the
    // mesh's edges, so the edge-Dijkstra of `align::geodesic` is an independent reference.
    let ops = Operators::build(
        &m,
        &LaplacianOptions {
            kind: LaplacianKind::Cotan,
            ..Default::default()
        },
    );
    let opts = GraphOptions {
        nodes: 40,
        k: 4,
        sigma_factor: 1.0,
    };
    let g = DeformationGraph::build(&m.vertices, &ops.laplacian, &opts).unwrap();
    assert_eq!(g.node_count(), 40);
    let eg = EdgeGraph::new(&m.vertices, &m.faces);
    let from_nodes: Vec<Vec<f64>> = g
        .node_vertices
        .iter()
        .map(|&v| eg.distances_from(v as usize))
        .collect();
    // Covering radius: every vertex within r of a node, and r attained.
    let nearest: Vec<f64> = (0..m.vertex_count())
        .map(|i| {
            from_nodes
                .iter()
                .map(|d| d[i])
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let r = nearest.iter().cloned().fold(0.0, f64::max);
    assert!(
        (r - g.radius).abs() < 1e-12,
        "radius {} vs brute force {r}",
        g.radius
    );
    // Farthest-point property: each node was the farthest vertex from the nodes before it.
    for j in 1..g.node_count() {
        let dj = (0..j)
            .map(|q| from_nodes[q][g.node_vertices[j] as usize])
            .fold(f64::INFINITY, f64::min);
        let max = (0..m.vertex_count())
            .map(|i| {
                (0..j)
                    .map(|q| from_nodes[q][i])
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max);
        assert!(
            (dj - max).abs() < 1e-12,
            "node {j}: {dj} from the earlier nodes, the farthest vertex is at {max}"
        );
    }
    for i in 0..m.vertex_count() {
        let mut all: Vec<(f64, u32)> = from_nodes
            .iter()
            .enumerate()
            .map(|(j, d)| (d[i], j as u32))
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0));
        let row = &g.distances[i * 4..i * 4 + 4];
        for s in 0..4 {
            assert!(
                (row[s] - all[s].0).abs() < 1e-12,
                "vertex {i}: distance {s} is {}, brute force {}",
                row[s],
                all[s].0
            );
        }
        // Eq. 13 by hand.
        let e: Vec<f64> = row
            .iter()
            .map(|d| (-d * d / (2.0 * g.sigma * g.sigma)).exp())
            .collect();
        let sum: f64 = e.iter().sum();
        for s in 0..4 {
            assert!(
                (g.weights[i * 4 + s] - e[s] / sum).abs() < 1e-12,
                "vertex {i} weight {s}"
            );
        }
    }
}

#[test]
fn rigid_motion_is_reproduced_exactly() {
    let m = blob();
    let ops = Operators::build(&m, &LaplacianOptions::default());
    let g = DeformationGraph::build(&m.vertices, &ops.laplacian, &GraphOptions::default()).unwrap();
    // The low-frequency shape: a smoothed copy (so V̂_0 ≠ x, as in the pipeline).
    let low0: Vec<[f64; 3]> = m
        .vertices
        .iter()
        .map(|p| [p[0] * 0.97, p[1] * 1.01 + 0.01, p[2] * 0.98])
        .collect();
    let r = rotation([0.3, 1.0, -0.4], 0.9);
    let b = [0.2, -0.5, 0.35];
    let low1: Vec<[f64; 3]> = low0
        .iter()
        .map(|&p| {
            let q = apply(&r, p);
            [q[0] + b[0], q[1] + b[1], q[2] + b[2]]
        })
        .collect();
    let tr = g.fit(&low0, &low1).unwrap();
    let y = g.skin_cpu(&g.influences(None), &m.vertices, &tr);
    let worst = m
        .vertices
        .iter()
        .zip(&y)
        .map(|(x, y)| {
            let q = apply(&r, *x);
            (0..3)
                .map(|a| (q[a] + b[a] - y[a]).abs())
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max);
    assert!(worst < 1e-12, "rigid motion off by {worst}");
}

/// Relative RMS error of the graph (with `nodes` nodes) reproducing a bend about z whose angle
/// grows with height (0.8 rad from bottom to top).
fn bend_error(m: &Mesh, nodes: usize) -> f64 {
    let ops = Operators::build(m, &LaplacianOptions::default());
    let g = DeformationGraph::build(
        &m.vertices,
        &ops.laplacian,
        &GraphOptions {
            nodes,
            ..Default::default()
        },
    )
    .unwrap();
    let bend = |p: [f64; 3]| -> [f64; 3] { apply(&rotation([0.0, 0.0, 1.0], 0.4 * p[1]), p) };
    let low1: Vec<[f64; 3]> = m.vertices.iter().map(|&p| bend(p)).collect();
    let tr = g.fit(&m.vertices, &low1).unwrap();
    let y = g.skin_cpu(&g.influences(None), &m.vertices, &tr);
    let sq = |a: &[[f64; 3]], b: &[[f64; 3]]| {
        a.iter()
            .zip(b)
            .map(|(a, b)| (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f64>())
            .sum::<f64>()
    };
    (sq(&y, &low1) / sq(&m.vertices, &low1)).sqrt()
}

#[test]
fn smooth_bend_is_reproduced_closely_and_better_with_more_nodes() {
    let m = blob();
    let (e128, e512) = (bend_error(&m, 128), bend_error(&m, 512));
    eprintln!(
        "bend: relative RMS error {:.2}% with 128 nodes, {:.2}% with 512",
        100.0 * e128,
        100.0 * e512
    );
    assert!(
        e128 < 0.03,
        "128 nodes reproduce the bend to {:.2}% of its displacement",
        100.0 * e128
    );
    assert!(
        e512 < 0.6 * e128,
        "4× the nodes: {:.2}% → {:.2}%",
        100.0 * e128,
        100.0 * e512
    );
}

#[test]
fn separate_components_all_reach_k_nodes() {
    // Two spheres side by side, not touching: the bridges of the Laplacian join them.
    let (v, f) = shapes::icosphere(3);
    let n = v.len() as u32;
    let mut vv: Vec<[f64; 3]> = v.iter().map(|p| [p[0] - 1.5, p[1], p[2]]).collect();
    vv.extend(v.iter().map(|p| [0.5 * p[0] + 0.8, 0.5 * p[1], 0.5 * p[2]]));
    let mut ff = f.clone();
    ff.extend(f.iter().map(|t| t.map(|i| i + n)));
    let m = mesh(vv, ff);
    let ops = Operators::build(&m, &LaplacianOptions::default());
    assert_eq!(ops.components, 2);
    let g = DeformationGraph::build(
        &m.vertices,
        &ops.laplacian,
        &GraphOptions {
            nodes: 30,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(
        g.distances.iter().all(|d| d.is_finite()),
        "every vertex reaches K nodes through the bridges"
    );
    let on_small = g.node_vertices.iter().filter(|&&v| v >= n).count();
    assert!(
        on_small > 0 && on_small < 30,
        "{on_small} of 30 nodes on the small sphere"
    );
    // Without bridges, farthest-point sampling still seeds both pieces.
    let ops = Operators::build(
        &m,
        &LaplacianOptions {
            bridge_components: false,
            ..Default::default()
        },
    );
    let g = DeformationGraph::build(
        &m.vertices,
        &ops.laplacian,
        &GraphOptions {
            nodes: 30,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(g.node_vertices.iter().any(|&v| v >= n) && g.node_vertices.iter().any(|&v| v < n));
    for i in 0..m.vertex_count() {
        let w: f64 = g.weights[i * g.k..(i + 1) * g.k].iter().sum();
        assert!((w - 1.0).abs() < 1e-12, "vertex {i}: weights sum to {w}");
    }
}

#[test]
fn gpu_carry_matches_cpu_carry() {
    let Some(g) = common::gpu() else { return };
    let m = blob();
    let ops = Operators::build(&m, &LaplacianOptions::default());
    let graph =
        DeformationGraph::build(&m.vertices, &ops.laplacian, &GraphOptions::default()).unwrap();
    let frames: Vec<Vec<[f64; 3]>> = (0..5)
        .map(|f| {
            m.vertices
                .iter()
                .map(|&p| apply(&rotation([0.0, 0.0, 1.0], 0.1 * f as f64 * p[1]), p))
                .collect()
        })
        .collect();
    let inf = graph.influences(None);
    let cpu = carry(
        &Backend::Cpu,
        &graph,
        &inf,
        &m.vertices,
        &m.faces,
        &m.vertices,
        &frames,
    )
    .unwrap();
    let gpu = carry(
        &Backend::Gpu(Box::new(g)),
        &graph,
        &inf,
        &m.vertices,
        &m.faces,
        &m.vertices,
        &frames,
    )
    .unwrap();
    assert_eq!(
        cpu.transforms, gpu.transforms,
        "the fit runs on the host either way"
    );
    let worst = cpu
        .positions
        .iter()
        .zip(&gpu.positions)
        .map(|(a, b)| (0..3).map(|c| (a[c] - b[c]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    assert!(
        worst < 2e-6,
        "GPU skinning off the CPU reference by {worst}"
    );
}

/// Is pixel centre `(px, py)` inside the projected triangle `a b c` (screen coordinates)?
fn inside(p: [f64; 2], a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> bool {
    let e =
        |u: [f64; 2], v: [f64; 2]| (v[0] - u[0]) * (p[1] - u[1]) - (v[1] - u[1]) * (p[0] - u[0]);
    let (d0, d1, d2) = (e(a, b), e(b, c), e(c, a));
    (d0 >= 0.0 && d1 >= 0.0 && d2 >= 0.0) || (d0 <= 0.0 && d1 <= 0.0 && d2 <= 0.0)
}

#[test]
fn preview_silhouette_matches_cpu_rasterization() {
    let Some(g) = common::gpu() else { return };
    let m = blob();
    let frames = vec![m.vertices.clone()];
    let opts = PreviewOptions {
        width: 96,
        height: 64,
        ground: false,
    };
    let img = &render_frames(&g, &frames, &m.faces, &opts).unwrap()[0];
    // CPU: project with the same camera at the render's (2×) resolution, mark covered pixel
    // centres, then 2 × 2 blocks fully covered / empty.
    let (w, h) = (2 * opts.width as usize, 2 * opts.height as usize);
    let (vp, _) = camera(&frames, w as f32 / h as f32);
    let screen: Vec<[f64; 2]> = m
        .vertices
        .iter()
        .map(|p| {
            let c = vp * glam::Vec4::new(p[0] as f32, p[1] as f32, p[2] as f32, 1.0);
            [
                ((c.x / c.w) as f64 * 0.5 + 0.5) * w as f64,
                (0.5 - 0.5 * (c.y / c.w) as f64) * h as f64,
            ]
        })
        .collect();
    let mut cover = vec![false; w * h];
    for t in &m.faces {
        let [a, b, c] = t.map(|i| screen[i as usize]);
        let (x0, x1) = (
            a[0].min(b[0]).min(c[0]).floor().max(0.0) as usize,
            (a[0].max(b[0]).max(c[0]).ceil() as usize).min(w),
        );
        let (y0, y1) = (
            a[1].min(b[1]).min(c[1]).floor().max(0.0) as usize,
            (a[1].max(b[1]).max(c[1]).ceil() as usize).min(h),
        );
        for y in y0..y1 {
            for x in x0..x1 {
                if inside([x as f64 + 0.5, y as f64 + 0.5], a, b, c) {
                    cover[y * w + x] = true;
                }
            }
        }
    }
    let (mut both, mut either, mut disagree) = (0, 0, 0);
    for y in 0..opts.height as usize {
        for x in 0..opts.width as usize {
            let n = [(0, 0), (1, 0), (0, 1), (1, 1)]
                .iter()
                .filter(|(dx, dy)| cover[(2 * y + dy) * w + 2 * x + dx])
                .count();
            if n != 0 && n != 4 {
                continue; // an edge pixel: partly covered.
            }
            let px = &img[(y * opts.width as usize + x) * 4..][..3];
            let gpu_bg = px
                .iter()
                .zip(BACKGROUND)
                .all(|(a, b)| (*a as i32 - b as i32).abs() <= 1);
            let cpu_in = n == 4;
            both += (cpu_in && !gpu_bg) as usize;
            either += (cpu_in || !gpu_bg) as usize;
            disagree += (cpu_in == gpu_bg) as usize;
        }
    }
    let iou = both as f64 / either as f64;
    assert!(
        either > 200,
        "the mesh covers {either} pixels: the camera frames it"
    );
    assert!(
        iou > 0.99 && disagree <= 2,
        "silhouette IoU {iou:.4}, {disagree} interior pixels disagree"
    );
}

/// The CPU rasterizer (for machines with no adapter) draws the GPU's picture: the same
/// silhouette (IoU > 0.99; measured 1.0 on lavapipe) and, with and without the ground, all but
/// 0.5% of the pixels within 8 levels of the GPU's (measured: every pixel).
#[test]
fn cpu_preview_matches_the_gpu_render() {
    use spectralflow::animate::raster::render_frames_cpu;
    let Some(g) = common::gpu() else { return };
    let m = blob();
    // Two frames, the second moved, so the camera frames a motion.
    let moved: Vec<[f64; 3]> = m
        .vertices
        .iter()
        .map(|p| [p[0] + 0.3, p[1] + 0.1 * p[0], p[2]])
        .collect();
    let frames = vec![m.vertices.clone(), moved];
    for ground in [false, true] {
        let opts = PreviewOptions {
            width: 96,
            height: 64,
            ground,
        };
        let (gpu, cpu) = (
            render_frames(&g, &frames, &m.faces, &opts).unwrap(),
            render_frames_cpu(&frames, &m.faces, &opts),
        );
        for (a, b) in gpu.iter().zip(&cpu) {
            let bg = |img: &[u8], i: usize| {
                img[i * 4..i * 4 + 3]
                    .iter()
                    .zip(BACKGROUND)
                    .all(|(x, y)| (*x as i32 - y as i32).abs() <= 1)
            };
            let n = a.len() / 4;
            if !ground {
                let both = (0..n).filter(|&i| !bg(a, i) && !bg(b, i)).count();
                let either = (0..n).filter(|&i| !bg(a, i) || !bg(b, i)).count();
                let edge = (0..n).filter(|&i| bg(a, i) != bg(b, i)).count();
                let iou = both as f64 / either as f64;
                eprintln!("silhouette IoU {iou:.4}, {edge} of {either} pixels differ");
                assert!(
                    either > 200 && iou > 0.99,
                    "silhouette IoU {iou:.4} ({edge} pixels differ of {either})"
                );
            }
            let off = (0..n)
                .filter(|&i| (0..3).any(|c| (a[i * 4 + c] as i32 - b[i * 4 + c] as i32).abs() > 8))
                .count();
            eprintln!("ground {ground}: {off} of {n} pixels differ by more than 8 levels");
            assert!(
                (off as f64) < 0.005 * n as f64,
                "ground {ground}: {off} of {n} pixels differ by more than 8 levels"
            );
        }
    }
}

#[test]
fn non_manifold_input_still_carries_a_rigid_motion_exactly() {
    // A sphere with a fin: three extra triangles hinged on one sphere edge, so that edge has
    // three faces, plus a vertex shared by two fans (a bow-tie).
    let (mut v, mut f) = shapes::icosphere(3);
    let [a, b, _] = f[0];
    let (pa, pb) = (v[a as usize], v[b as usize]);
    let tip = v.len() as u32;
    v.push([
        1.6 * (pa[0] + pb[0]) / 2.0,
        1.6 * (pa[1] + pb[1]) / 2.0,
        1.6 * (pa[2] + pb[2]) / 2.0,
    ]);
    f.push([a, b, tip]);
    let (t2, t3) = (tip + 1, tip + 2);
    v.push([pa[0] * 1.3 + 0.1, pa[1] * 1.3, pa[2] * 1.3]);
    v.push([pa[0] * 1.3, pa[1] * 1.3 + 0.1, pa[2] * 1.3]);
    f.push([a, t2, t3]);
    let m = mesh(v, f);
    let ops = Operators::build(&m, &LaplacianOptions::default());
    let g = DeformationGraph::build(
        &m.vertices,
        &ops.laplacian,
        &GraphOptions {
            nodes: 40,
            ..Default::default()
        },
    )
    .unwrap();
    let r = rotation([1.0, 0.2, 0.3], -0.7);
    let moved: Vec<[f64; 3]> = m
        .vertices
        .iter()
        .map(|&p| {
            let q = apply(&r, p);
            [q[0] - 0.3, q[1] + 0.1, q[2]]
        })
        .collect();
    let tr = g.fit(&m.vertices, &moved).unwrap();
    let y = g.skin_cpu(&g.influences(None), &m.vertices, &tr);
    let worst = y
        .iter()
        .zip(&moved)
        .map(|(a, b)| (0..3).map(|c| (a[c] - b[c]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-12,
        "non-manifold mesh: rigid motion off by {worst}"
    );
}
