//! Basis decode `V = Φ C` and projection `C = Φᵀ(M ∘ V)` for whole sequences
//! (`shaders/basis_decode.wgsl`, `shaders/basis_project.wgsl`). Row ranges keep every binding
//! under the device's storage-binding limit (lavapipe: 128 MiB), so a 560k-vertex mesh × 25
//! frames × 3 (168 MB) works. CPU references: [`decode_cpu`], [`project_cpu`].

use super::{dispatch, grid, range_binding, Gpu, GpuError};

const DECODE: &str = include_str!("../../shaders/basis_decode.wgsl");
const PROJECT: &str = include_str!("../../shaders/basis_project.wgsl");

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DecodeParams {
    rows: u32,
    k: u32,
    d: u32,
    groups_x: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ProjectParams {
    rows: u32,
    k: u32,
    d: u32,
    groups_x: u32,
    accumulate: u32,
    _pad: [u32; 3],
}

/// Rows per range: a multiple of 64 (so every binding offset is a multiple of 256 bytes) whose
/// widest binding (`rows × max(K, D)` floats) fits `limit` bytes.
fn rows_per_range(n: usize, width: usize, limit: u64) -> usize {
    let by_limit = (limit / (4 * width.max(1) as u64)) as usize;
    let rows = (by_limit / 64 * 64).max(64);
    rows.min(n.div_ceil(64) * 64)
}

/// Records `V = Φ C`: `phi` N × K, `coeffs` K × D, `v` N × D (all row-major f32).
pub fn record_decode(gpu: &Gpu, enc: &mut wgpu::CommandEncoder, phi: &wgpu::Buffer, coeffs: &wgpu::Buffer, v: &wgpu::Buffer, n: usize, k: usize, d: usize) -> Result<(), GpuError> {
    check(phi, n * k, "Φ")?;
    check(coeffs, k * d, "C")?;
    check(v, n * d, "V")?;
    let pipeline = gpu.pipeline("basis_decode", DECODE)?;
    let limit = gpu.device.limits().max_storage_buffer_binding_size;
    let step = rows_per_range(n, k.max(d), limit);
    let layout = pipeline.get_bind_group_layout(0);
    let mut r0 = 0;
    while r0 < n {
        let rows = step.min(n - r0);
        let total = (rows * d) as u32;
        let (gx, gy) = grid(total.div_ceil(64));
        let params = gpu.upload_uniform("basis_decode.params", &DecodeParams { rows: rows as u32, k: k as u32, d: d as u32, groups_x: gx });
        let bind = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("basis_decode"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: params.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: range_binding(phi, r0 * k, rows * k) },
                wgpu::BindGroupEntry { binding: 2, resource: range_binding(coeffs, 0, k * d) },
                wgpu::BindGroupEntry { binding: 3, resource: range_binding(v, r0 * d, rows * d) },
            ],
        });
        dispatch(enc, "basis_decode", &pipeline, &bind, (gx, gy));
        r0 += rows;
    }
    Ok(())
}

/// Records `C = Φᵀ (M ∘ V)`: `phi` N × K, `mass` N, `v` N × D, `coeffs` K × D. Needs
/// `K · D ≤ 4096` and `K + D ≤ 224` (the kernel's per-invocation outputs and tile width).
#[allow(clippy::too_many_arguments)]
pub fn record_project(gpu: &Gpu, enc: &mut wgpu::CommandEncoder, phi: &wgpu::Buffer, mass: &wgpu::Buffer, v: &wgpu::Buffer, coeffs: &wgpu::Buffer, n: usize, k: usize, d: usize) -> Result<(), GpuError> {
    check(phi, n * k, "Φ")?;
    check(mass, n, "M")?;
    check(v, n * d, "V")?;
    check(coeffs, k * d, "C")?;
    if k * d > 4096 || k + d > 224 {
        return Err(GpuError::Shape { op: "basis_project", detail: format!("K = {k}, D = {d}: the kernel handles K·D ≤ 4096 and K + D ≤ 224") });
    }
    let partial = gpu.pipeline_entry("basis_project", PROJECT, "partial")?;
    let combine = gpu.pipeline_entry("basis_project", PROJECT, "combine")?;
    let limit = gpu.device.limits().max_storage_buffer_binding_size;
    let step = rows_per_range(n, k.max(d), limit);
    // Workgroups of the partial pass: enough to fill a GPU, each walking several 32-row tiles.
    let groups = n.div_ceil(32).clamp(1, 512);
    let partials = gpu.zeros_f32("basis_project.partials", groups * k * d);
    let mut r0 = 0;
    while r0 < n {
        let rows = step.min(n - r0);
        let params = gpu.upload_uniform(
            "basis_project.params",
            &ProjectParams { rows: rows as u32, k: k as u32, d: d as u32, groups_x: groups as u32, accumulate: (r0 > 0) as u32, _pad: [0; 3] },
        );
        let pb = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("basis_project.partial"),
            layout: &partial.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: params.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: range_binding(phi, r0 * k, rows * k) },
                wgpu::BindGroupEntry { binding: 2, resource: range_binding(mass, r0, rows) },
                wgpu::BindGroupEntry { binding: 3, resource: range_binding(v, r0 * d, rows * d) },
                wgpu::BindGroupEntry { binding: 4, resource: partials.as_entire_binding() },
            ],
        });
        let cb = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("basis_project.combine"),
            layout: &combine.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: params.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 4, resource: partials.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 5, resource: range_binding(coeffs, 0, k * d) },
            ],
        });
        dispatch(enc, "basis_project.partial", &partial, &pb, (groups as u32, 1));
        dispatch(enc, "basis_project.combine", &combine, &cb, (((k * d) as u32).div_ceil(256), 1));
        r0 += rows;
    }
    Ok(())
}

fn check(buf: &wgpu::Buffer, floats: usize, what: &str) -> Result<(), GpuError> {
    if buf.size() < (floats * 4) as u64 {
        return Err(GpuError::Shape { op: "basis", detail: format!("{what} needs {} bytes, the buffer has {}", floats * 4, buf.size()) });
    }
    Ok(())
}

/// Convenience: `V = Φ C` with uploads and readback.
pub fn decode(gpu: &Gpu, phi: &[f32], coeffs: &[f32], n: usize, k: usize, d: usize) -> Result<Vec<f32>, GpuError> {
    if phi.len() != n * k || coeffs.len() != k * d {
        return Err(GpuError::Shape { op: "basis_decode", detail: format!("Φ has {} values (N·K = {}), C has {} (K·D = {})", phi.len(), n * k, coeffs.len(), k * d) });
    }
    let (pb, cb, vb) = (gpu.upload("Φ", phi), gpu.upload("C", coeffs), gpu.zeros_f32("V", n * d));
    let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("basis_decode") });
    record_decode(gpu, &mut enc, &pb, &cb, &vb, n, k, d)?;
    gpu.queue.submit([enc.finish()]);
    gpu.read_f32("V", &vb, n * d)
}

/// Convenience: `C = Φᵀ(M ∘ V)` with uploads and readback.
pub fn project(gpu: &Gpu, phi: &[f32], mass: &[f32], v: &[f32], n: usize, k: usize, d: usize) -> Result<Vec<f32>, GpuError> {
    if phi.len() != n * k || mass.len() != n || v.len() != n * d {
        return Err(GpuError::Shape { op: "basis_project", detail: format!("Φ has {} values (N·K = {}), M {} (N = {n}), V {} (N·D = {})", phi.len(), n * k, mass.len(), v.len(), n * d) });
    }
    let (pb, mb, vb, cb) = (gpu.upload("Φ", phi), gpu.upload("M", mass), gpu.upload("V", v), gpu.zeros_f32("C", k * d));
    let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("basis_project") });
    record_project(gpu, &mut enc, &pb, &mb, &vb, &cb, n, k, d)?;
    gpu.queue.submit([enc.finish()]);
    gpu.read_f32("C", &cb, k * d)
}

/// CPU reference of `V = Φ C` (f64 accumulation).
pub fn decode_cpu(phi: &[f32], coeffs: &[f32], n: usize, k: usize, d: usize) -> Vec<f64> {
    let mut v = vec![0.0f64; n * d];
    for i in 0..n {
        for a in 0..k {
            let p = phi[i * k + a] as f64;
            for c in 0..d {
                v[i * d + c] += p * coeffs[a * d + c] as f64;
            }
        }
    }
    v
}

/// CPU reference of `C = Φᵀ(M ∘ V)` (f64 accumulation).
pub fn project_cpu(phi: &[f32], mass: &[f32], v: &[f32], n: usize, k: usize, d: usize) -> Vec<f64> {
    let mut c = vec![0.0f64; k * d];
    for i in 0..n {
        for a in 0..k {
            let w = phi[i * k + a] as f64 * mass[i] as f64;
            for j in 0..d {
                c[a * d + j] += w * v[i * d + j] as f64;
            }
        }
    }
    c
}
