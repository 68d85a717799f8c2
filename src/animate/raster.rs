//! The preview's CPU renderer, for machines with no wgpu adapter at all: the same picture as
//! `shaders/preview.wgsl` — the camera of [`super::preview::camera`], flat two-sided Lambert
//! shading of the mesh, the checkered ground, depth-tested, drawn at twice the size and
//! box-filtered — by scanline-free half-space rasterization (pixel centres inside all three
//! edges), triangles clipped to the near and far planes in clip space as the GPU clips them.
//! `tests/graph.rs` checks its silhouette against the GPU's.

use glam::{Vec3, Vec4};

use super::preview::{PreviewOptions, BACKGROUND};

/// A vertex in clip space with its world position (for the ground's checker).
#[derive(Clone, Copy)]
struct ClipVertex {
    clip: Vec4,
    world: Vec3,
}

impl ClipVertex {
    fn lerp(self, o: ClipVertex, t: f32) -> ClipVertex {
        ClipVertex {
            clip: self.clip + (o.clip - self.clip) * t,
            world: self.world + (o.world - self.world) * t,
        }
    }
}

/// Clips a convex polygon to `0 ≤ z ≤ w` (wgpu's depth range) and `w > 0`.
fn clip_polygon(poly: Vec<ClipVertex>) -> Vec<ClipVertex> {
    let planes: [fn(Vec4) -> f32; 3] = [|c| c.z, |c| c.w - c.z, |c| c.w - 1e-6];
    let mut out = poly;
    for plane in planes {
        if out.is_empty() {
            break;
        }
        let input = std::mem::take(&mut out);
        for i in 0..input.len() {
            let (a, b) = (input[i], input[(i + 1) % input.len()]);
            let (da, db) = (plane(a.clip), plane(b.clip));
            if da >= 0.0 {
                out.push(a);
            }
            if (da >= 0.0) != (db >= 0.0) {
                out.push(a.lerp(b, da / (da - db)));
            }
        }
    }
    out
}

/// Renders every frame as [`super::preview::render_frames`] does on the GPU: RGBA8 images of
/// `opts.width × opts.height`.
pub fn render_frames_cpu(
    frames: &[Vec<[f64; 3]>],
    triangles: &[[u32; 3]],
    opts: &PreviewOptions,
) -> Vec<Vec<u8>> {
    use rayon::prelude::*;
    let (w, h) = ((opts.width * 2) as usize, (opts.height * 2) as usize);
    let (view_proj, light) = super::preview::camera(frames, w as f32 / h as f32);
    let (ground, cell) = super::preview::ground(frames);
    frames
        .par_iter()
        .map(|f| {
            let world: Vec<Vec3> = f
                .iter()
                .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
                .collect();
            let vertex = |p: Vec3| ClipVertex {
                clip: view_proj * p.extend(1.0),
                world: p,
            };
            let mut color = vec![
                [
                    BACKGROUND[0] as f32 / 255.0,
                    BACKGROUND[1] as f32 / 255.0,
                    BACKGROUND[2] as f32 / 255.0
                ];
                w * h
            ];
            let mut depth = vec![1.0f32; w * h];
            // `shade(world) → rgb` for a polygon's pixels.
            let mut draw = |poly: Vec<ClipVertex>, shade: &dyn Fn(Vec3) -> [f32; 3]| {
                let poly = clip_polygon(poly);
                if poly.len() < 3 {
                    return;
                }
                // Screen position, depth, 1/w and world/w per vertex.
                let s: Vec<(f32, f32, f32, f32, Vec3)> = poly
                    .iter()
                    .map(|v| {
                        let iw = 1.0 / v.clip.w;
                        (
                            (v.clip.x * iw * 0.5 + 0.5) * w as f32,
                            (0.5 - 0.5 * v.clip.y * iw) * h as f32,
                            v.clip.z * iw,
                            iw,
                            v.world * iw,
                        )
                    })
                    .collect();
                for k in 1..s.len() - 1 {
                    let (a, b, c) = (s[0], s[k], s[k + 1]);
                    let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
                    if area.abs() < 1e-12 {
                        continue;
                    }
                    let x0 = a.0.min(b.0).min(c.0).floor().max(0.0) as usize;
                    let x1 = (a.0.max(b.0).max(c.0).ceil().max(0.0) as usize).min(w);
                    let y0 = a.1.min(b.1).min(c.1).floor().max(0.0) as usize;
                    let y1 = (a.1.max(b.1).max(c.1).ceil().max(0.0) as usize).min(h);
                    for y in y0..y1 {
                        for x in x0..x1 {
                            let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                            let e = |u: (f32, f32), v: (f32, f32)| {
                                ((v.0 - u.0) * (py - u.1) - (v.1 - u.1) * (px - u.0)) / area
                            };
                            let (l0, l1, l2) = (
                                e((b.0, b.1), (c.0, c.1)),
                                e((c.0, c.1), (a.0, a.1)),
                                e((a.0, a.1), (b.0, b.1)),
                            );
                            if l0 < 0.0 || l1 < 0.0 || l2 < 0.0 {
                                continue;
                            }
                            let z = l0 * a.2 + l1 * b.2 + l2 * c.2;
                            let i = y * w + x;
                            if z < depth[i] {
                                depth[i] = z;
                                let iw = l0 * a.3 + l1 * b.3 + l2 * c.3;
                                color[i] = shade((a.4 * l0 + b.4 * l1 + c.4 * l2) / iw);
                            }
                        }
                    }
                }
            };
            for t in triangles {
                let [a, b, c] = t.map(|i| world[i as usize]);
                let n = (b - a).cross(c - a).normalize_or_zero();
                let lit = 0.25 + 0.75 * n.dot(light).abs();
                let rgb = [0.86 * lit, 0.55 * lit, 0.30 * lit];
                draw(vec![vertex(a), vertex(b), vertex(c)], &|_| rgb);
            }
            if opts.ground {
                let checker = |p: Vec3| {
                    let k = (p.x / cell).floor() + (p.z / cell).floor();
                    let odd = (k - 2.0 * (k / 2.0).floor()).abs();
                    let mix = |u: f32, v: f32| u + (v - u) * odd;
                    [mix(0.78, 0.66), mix(0.80, 0.68), mix(0.82, 0.71)]
                };
                draw(ground.iter().map(|&p| vertex(p)).collect(), &checker);
            }
            // To RGBA8 as a unorm target stores it, then the GPU path's box filter.
            let byte = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5).floor() as u8;
            let target: Vec<u8> = color
                .iter()
                .flat_map(|c| [byte(c[0]), byte(c[1]), byte(c[2]), 255])
                .collect();
            super::preview::downsample_2x(&target, w * 4, opts.width as usize, opts.height as usize)
        })
        .collect()
}
