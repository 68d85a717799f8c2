//! Deformation-graph skinning (paper Appendix A.1, Eq. 12) and per-frame vertex normals on the
//! GPU (`shaders/skin.wgsl`, `shaders/vertex_normals.wgsl`); CPU references [`skin_cpu`],
//! [`normals_cpu`]. Frames are laid out with a stride rounded up to 64 floats so that any frame
//! range can be bound at a 256-byte-aligned offset; the wrappers dispatch frame ranges that stay
//! under the device's storage-binding limit (560k vertices × 25 frames × 3 floats = 168 MB).

use super::{dispatch, grid, range_binding, Gpu, GpuError};

const SKIN: &str = include_str!("../../shaders/skin.wgsl");
const NORMALS: &str = include_str!("../../shaders/vertex_normals.wgsl");

/// The inputs of Eq. (12): rest positions, K neighbour nodes and weights per vertex, node
/// positions, and per-frame node rotations (row-major 3 × 3) and translations.
pub struct SkinInput<'a> {
    pub rest: &'a [[f32; 3]],
    /// N × K node indices.
    pub neighbours: &'a [u32],
    /// N × K weights (padded entries 0).
    pub weights: &'a [f32],
    pub k: usize,
    pub nodes: &'a [[f32; 3]],
    /// F × G rotations.
    pub rotations: &'a [[f32; 9]],
    /// F × G translations.
    pub translations: &'a [[f32; 3]],
    pub frames: usize,
    /// Triangles, for the normals.
    pub faces: &'a [[u32; 3]],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct SkinParams {
    n: u32,
    k: u32,
    g: u32,
    frames: u32,
    stride: u32,
    groups_x: u32,
    first: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct NormalParams {
    n: u32,
    frames: u32,
    stride: u32,
    groups_x: u32,
}

/// Positions and normals of every frame, `frames × N` each.
#[derive(Debug)]
pub struct Skinned {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
}

impl SkinInput<'_> {
    fn check(&self) -> Result<(), GpuError> {
        let (n, g) = (self.rest.len(), self.nodes.len());
        let bad = |d: String| {
            Err(GpuError::Shape {
                op: "skin",
                detail: d,
            })
        };
        if self.neighbours.len() != n * self.k || self.weights.len() != n * self.k {
            return bad(format!(
                "N = {n}, K = {}: neighbours {} and weights {} must be N·K",
                self.k,
                self.neighbours.len(),
                self.weights.len()
            ));
        }
        if self.rotations.len() != self.frames * g || self.translations.len() != self.frames * g {
            return bad(format!(
                "F = {}, G = {g}: rotations {} and translations {} must be F·G",
                self.frames,
                self.rotations.len(),
                self.translations.len()
            ));
        }
        if let Some(j) = self.neighbours.iter().find(|&&j| j as usize >= g) {
            return bad(format!("node index {j} ≥ G = {g}"));
        }
        if let Some(v) = self.faces.iter().flatten().find(|&&v| v as usize >= n) {
            return bad(format!("face vertex {v} ≥ N = {n}"));
        }
        Ok(())
    }
}

/// Skins every frame and recomputes its normals on the GPU.
pub fn skin(gpu: &Gpu, inp: &SkinInput<'_>) -> Result<Skinned, GpuError> {
    skin_with(gpu, inp, true)
}

/// Skins every frame on the GPU, without the normals (`Skinned::normals` is empty): for a
/// caller that computes its own, on another vertex set.
pub fn skin_positions(gpu: &Gpu, inp: &SkinInput<'_>) -> Result<Vec<[f32; 3]>, GpuError> {
    Ok(skin_with(gpu, inp, false)?.positions)
}

/// Floats per frame in the skinning output (`3·N` rounded up to 64, so that every frame starts
/// at a 256-byte-aligned offset): frame `f`, vertex `v`, axis `c` is at `f·stride + 3v + c`.
pub fn frame_stride(n: usize) -> usize {
    (3 * n).div_ceil(64) * 64
}

/// Skins every frame on the GPU into `out`, a buffer the caller owns (a host engine's vertex
/// or storage buffer, made with `STORAGE` usage and at least `frames · frame_stride(N) · 4`
/// bytes), laid out as [`frame_stride`] says; submitted on the queue, not waited for. Returns
/// the stride.
pub fn skin_into(gpu: &Gpu, inp: &SkinInput<'_>, out: &wgpu::Buffer) -> Result<usize, GpuError> {
    inp.check()?;
    let stride = frame_stride(inp.rest.len());
    let need = (inp.frames * stride * 4) as u64;
    if out.size() < need || !out.usage().contains(wgpu::BufferUsages::STORAGE) {
        return Err(GpuError::Shape { op: "skin_into", detail: format!("the output buffer has {} bytes and usage {:?}; {} frames of {} vertices need {need} bytes and STORAGE", out.size(), out.usage(), inp.frames, inp.rest.len()) });
    }
    record_skin(gpu, inp, out, None)?;
    Ok(stride)
}

fn skin_with(gpu: &Gpu, inp: &SkinInput<'_>, with_normals: bool) -> Result<Skinned, GpuError> {
    inp.check()?;
    let n = inp.rest.len();
    let stride = frame_stride(n);
    let out = gpu.scratch("skin.out", inp.frames * stride);
    let nrm = with_normals.then(|| gpu.scratch("normals.out", inp.frames * stride));
    record_skin(gpu, inp, &out, nrm.as_deref())?;
    let unpad = |flat: Vec<f32>| -> Vec<[f32; 3]> {
        (0..inp.frames)
            .flat_map(|f| (0..n).map(move |v| (f, v)))
            .map(|(f, v)| {
                let o = f * stride + 3 * v;
                [flat[o], flat[o + 1], flat[o + 2]]
            })
            .collect()
    };
    let positions = unpad(gpu.read_f32("skin.out", &out, inp.frames * stride)?);
    let normals = match &nrm {
        Some(nrm) => unpad(gpu.read_f32("normals.out", nrm, inp.frames * stride)?),
        None => Vec::new(),
    };
    Ok(Skinned { positions, normals })
}

/// Uploads the inputs, records the skinning (and with `normals` the vertex normals) of every
/// frame into `out` (and `normals`), in frame ranges under the binding limit, and submits.
fn record_skin(
    gpu: &Gpu,
    inp: &SkinInput<'_>,
    out: &wgpu::Buffer,
    normals_out: Option<&wgpu::Buffer>,
) -> Result<(), GpuError> {
    let n = inp.rest.len();
    let g = inp.nodes.len();
    let stride = frame_stride(n);
    let limit = gpu.device.limits().max_storage_buffer_binding_size as usize;
    let per_range = (limit / (4 * stride)).max(1);
    let flat3 = |a: &[[f32; 3]]| a.iter().flatten().copied().collect::<Vec<f32>>();
    let rest = gpu.upload_pooled("skin.rest", &flat3(inp.rest));
    let nbr = gpu.upload_pooled("skin.nbr", inp.neighbours);
    let wts = gpu.upload_pooled("skin.weights", inp.weights);
    let nodes = gpu.upload_pooled("skin.nodes", &flat3(inp.nodes));
    let rot: Vec<f32> = inp.rotations.iter().flatten().copied().collect();
    let rot = gpu.upload_pooled("skin.rot", &rot);
    let trans = gpu.upload_pooled("skin.trans", &flat3(inp.translations));
    let skin_pipe = gpu.pipeline("skin", SKIN)?;
    // The normals' inputs: faces, vertex → incident faces (CSR), the output and the pipeline.
    let normals = if let Some(nrm) = normals_out {
        // Vertex → incident faces.
        let mut ptr = vec![0u32; n + 1];
        for t in inp.faces {
            for &v in t {
                ptr[v as usize + 1] += 1;
            }
        }
        for i in 0..n {
            ptr[i + 1] += ptr[i];
        }
        let mut fill = ptr.clone();
        let mut idx = vec![0u32; ptr[n] as usize];
        for (f, t) in inp.faces.iter().enumerate() {
            for &v in t {
                idx[fill[v as usize] as usize] = f as u32;
                fill[v as usize] += 1;
            }
        }
        let faces: Vec<u32> = inp.faces.iter().flatten().copied().collect();
        let faces = gpu.upload_pooled("normals.faces", &faces);
        let vf_ptr = gpu.upload_pooled("normals.vf_ptr", &ptr);
        let vf_idx = gpu.upload_pooled("normals.vf_idx", &idx);
        Some((
            faces,
            vf_ptr,
            vf_idx,
            nrm,
            gpu.pipeline("vertex_normals", NORMALS)?,
        ))
    } else {
        None
    };
    let mut enc = gpu
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("skin"),
        });
    let mut f0 = 0;
    while f0 < inp.frames {
        let frames = per_range.min(inp.frames - f0);
        let (gx, gy) = grid(((frames * n) as u32).div_ceil(64));
        let sp = gpu.upload_uniform(
            "skin.params",
            &SkinParams {
                n: n as u32,
                k: inp.k as u32,
                g: g as u32,
                frames: frames as u32,
                stride: stride as u32,
                groups_x: gx,
                first: f0 as u32,
                _pad: 0,
            },
        );
        let sb = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("skin"),
            layout: &skin_pipe.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: sp.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: rest.binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: nbr.binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: wts.binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: nodes.binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 5,
                    resource: rot.binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 6,
                    resource: trans.binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 7,
                    resource: range_binding(out, f0 * stride, frames * stride),
                },
            ],
        });
        dispatch(&mut enc, "skin", &skin_pipe, &sb, (gx, gy));
        if let Some((faces, vf_ptr, vf_idx, nrm, norm_pipe)) = &normals {
            let np = gpu.upload_uniform(
                "normals.params",
                &NormalParams {
                    n: n as u32,
                    frames: frames as u32,
                    stride: stride as u32,
                    groups_x: gx,
                },
            );
            let nb = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("vertex_normals"),
                layout: &norm_pipe.get_bind_group_layout(0),
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: np.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: faces.binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: vf_ptr.binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: vf_idx.binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 4,
                        resource: range_binding(out, f0 * stride, frames * stride),
                    },
                    wgpu::BindGroupEntry {
                        binding: 5,
                        resource: range_binding(nrm, f0 * stride, frames * stride),
                    },
                ],
            });
            dispatch(&mut enc, "vertex_normals", norm_pipe, &nb, (gx, gy));
        }
        f0 += frames;
    }
    gpu.queue.submit([enc.finish()]);
    Ok(())
}

/// CPU reference of Eq. (12) for every frame (f64 accumulation).
pub fn skin_cpu(inp: &SkinInput<'_>) -> Vec<[f64; 3]> {
    let (n, g) = (inp.rest.len(), inp.nodes.len());
    let mut out = Vec::with_capacity(inp.frames * n);
    for f in 0..inp.frames {
        for v in 0..n {
            let x = inp.rest[v].map(|c| c as f64);
            let mut y = [0.0f64; 3];
            for s in 0..inp.k {
                let w = inp.weights[v * inp.k + s] as f64;
                if w == 0.0 {
                    continue;
                }
                let j = inp.neighbours[v * inp.k + s] as usize;
                let gj = inp.nodes[j].map(|c| c as f64);
                let r = inp.rotations[f * g + j].map(|c| c as f64);
                let t = inp.translations[f * g + j].map(|c| c as f64);
                let d = [x[0] - gj[0], x[1] - gj[1], x[2] - gj[2]];
                for a in 0..3 {
                    y[a] += w
                        * (r[3 * a] * d[0]
                            + r[3 * a + 1] * d[1]
                            + r[3 * a + 2] * d[2]
                            + gj[a]
                            + t[a]);
                }
            }
            out.push(y);
        }
    }
    out
}

/// CPU reference of the per-frame vertex normals (normalized sum of face cross products).
pub fn normals_cpu(positions: &[[f64; 3]], n: usize, faces: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let frames = positions.len() / n.max(1);
    let mut out = vec![[0.0f64; 3]; positions.len()];
    for f in 0..frames {
        let p = &positions[f * n..(f + 1) * n];
        let o = &mut out[f * n..(f + 1) * n];
        for t in faces {
            let (a, b, c) = (p[t[0] as usize], p[t[1] as usize], p[t[2] as usize]);
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let x = [
                u[1] * w[2] - u[2] * w[1],
                u[2] * w[0] - u[0] * w[2],
                u[0] * w[1] - u[1] * w[0],
            ];
            for &v in t {
                for k in 0..3 {
                    o[v as usize][k] += x[k];
                }
            }
        }
        for v in o.iter_mut() {
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if l > 0.0 {
                *v = [v[0] / l, v[1] / l, v[2] / l];
            }
        }
    }
    out
}
