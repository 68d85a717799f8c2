//! Basis decode `V = Φ C` and projection `C = Φᵀ(M ∘ V)` for whole sequences
//! (`shaders/basis_decode.wgsl`, `shaders/basis_project.wgsl`). Row ranges keep every binding
//! under the device's storage-binding limit (lavapipe: 128 MiB), so a 560k-vertex mesh × 25
//! frames × 3 (168 MB) works. Φ is stored in f32 or as packed halves ([`BasisStorage`]).
//! CPU references: [`decode_cpu`], [`project_cpu`] (on [`round_f16`] of Φ for the f16 variant).

use super::{dispatch, grid, range_binding, variant_source, Gpu, GpuError};

const DECODE: &str = include_str!("../../shaders/basis_decode.wgsl");
const PROJECT: &str = include_str!("../../shaders/basis_project.wgsl");

/// How the basis Φ is stored on the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BasisStorage {
    /// N × K f32, row-major.
    F32,
    /// IEEE half floats packed two to a `u32`, each row padded to an even width
    /// ([`pack_f16`]), unpacked in the kernel (`unpack2x16float`, core WGSL: every device has
    /// it): half the bytes of Φ, resident and read per call (a 560k-vertex k = 128 basis is
    /// 287 MB in f32, 143 MB in f16); arithmetic stays f32, and the result differs from f32
    /// storage by Φ's rounding (relative 2⁻¹¹ per entry).
    F16,
}

/// A basis Φ (N × K) in a device buffer, stored as `storage` says.
#[derive(Clone, Copy)]
pub struct Phi<'a> {
    pub buffer: &'a wgpu::Buffer,
    pub storage: BasisStorage,
}

impl BasisStorage {
    /// 4-byte elements per row of Φ.
    fn row_words(self, k: usize) -> usize {
        match self {
            BasisStorage::F32 => k,
            BasisStorage::F16 => half_row_width(k) / 2,
        }
    }
}

/// The f16 variant's row width in halves: K rounded up to even (the kernels' `kp`).
fn half_row_width(k: usize) -> usize {
    k.div_ceil(2) * 2
}

/// Φ (N × K f32, row-major) as the f16 variant stores it: rows padded to even width, halves
/// packed two to a `u32`, the lower half first.
pub fn pack_f16(phi: &[f32], n: usize, k: usize) -> Vec<u32> {
    let kp = half_row_width(k);
    let h = |i: usize, a: usize| {
        if a < k {
            half::f16::from_f32(phi[i * k + a]).to_bits() as u32
        } else {
            0
        }
    };
    (0..n)
        .flat_map(|i| (0..kp / 2).map(move |p| h(i, 2 * p) | (h(i, 2 * p + 1) << 16)))
        .collect()
}

/// Φ rounded to f16 and back: what the f16 variant computes with (its CPU reference's input).
pub fn round_f16(phi: &[f32]) -> Vec<f32> {
    phi.iter()
        .map(|&x| half::f16::from_f32(x).to_f32())
        .collect()
}

/// The kernels' sources for `storage` (the f16 variants built once from the files' `F16` blocks).
fn sources(storage: BasisStorage) -> (&'static str, &'static str, &'static str, &'static str) {
    static F16: std::sync::OnceLock<(String, String)> = std::sync::OnceLock::new();
    match storage {
        BasisStorage::F32 => ("basis_decode", DECODE, "basis_project", PROJECT),
        BasisStorage::F16 => {
            let (d, p) = F16.get_or_init(|| {
                let f32_phi = "@group(0) @binding(1) var<storage, read> phi: array<f32>;\nfn phi_at(r: u32, a: u32) -> f32 {\n    return phi[r * params.k + a];\n}";
                (variant_source("basis_decode.wgsl", DECODE, f32_phi, "F16"), variant_source("basis_project.wgsl", PROJECT, f32_phi, "F16"))
            });
            ("basis_decode_f16", d, "basis_project_f16", p)
        }
    }
}

/// The f16-storage variants' sources (decode, projection), for validation.
pub fn f16_sources() -> (&'static str, &'static str) {
    let (_, d, _, p) = sources(BasisStorage::F16);
    (d, p)
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DecodeParams {
    rows: u32,
    k: u32,
    d: u32,
    groups_x: u32,
    kp: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ProjectParams {
    rows: u32,
    k: u32,
    d: u32,
    groups_x: u32,
    accumulate: u32,
    kp: u32,
    _pad: [u32; 2],
}

/// Rows per range: a multiple of 64 (so every binding offset is a multiple of 256 bytes) whose
/// widest binding (`rows × max(K, D)` floats) fits `limit` bytes.
fn rows_per_range(n: usize, width: usize, limit: u64) -> usize {
    let by_limit = (limit / (4 * width.max(1) as u64)) as usize;
    let rows = (by_limit / 64 * 64).max(64);
    rows.min(n.div_ceil(64) * 64)
}

/// Records `V = Φ C`: `phi` N × K (row-major, f32 or packed halves), `coeffs` K × D, `v` N × D
/// (row-major f32).
pub fn record_decode(
    gpu: &Gpu,
    enc: &mut wgpu::CommandEncoder,
    phi: Phi<'_>,
    coeffs: &wgpu::Buffer,
    v: &wgpu::Buffer,
    n: usize,
    k: usize,
    d: usize,
) -> Result<(), GpuError> {
    let kw = phi.storage.row_words(k);
    check(phi.buffer, n * kw, "Φ")?;
    check(coeffs, k * d, "C")?;
    check(v, n * d, "V")?;
    let (name, src, _, _) = sources(phi.storage);
    let pipeline = gpu.pipeline(name, src)?;
    let limit = gpu.device.limits().max_storage_buffer_binding_size;
    let step = rows_per_range(n, k.max(d), limit);
    let layout = pipeline.get_bind_group_layout(0);
    let mut r0 = 0;
    while r0 < n {
        let rows = step.min(n - r0);
        let total = (rows * d) as u32;
        let (gx, gy) = grid(total.div_ceil(64));
        let params = gpu.upload_uniform(
            "basis_decode.params",
            &DecodeParams {
                rows: rows as u32,
                k: k as u32,
                d: d as u32,
                groups_x: gx,
                kp: half_row_width(k) as u32,
                _pad: [0; 3],
            },
        );
        let bind = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("basis_decode"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: params.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: range_binding(phi.buffer, r0 * kw, rows * kw),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: range_binding(coeffs, 0, k * d),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: range_binding(v, r0 * d, rows * d),
                },
            ],
        });
        dispatch(enc, "basis_decode", &pipeline, &bind, (gx, gy));
        r0 += rows;
    }
    Ok(())
}

/// Records `C = Φᵀ (M ∘ V)`: `phi` N × K (f32 or packed halves), `mass` N, `v` N × D, `coeffs`
/// K × D. Needs `K · D ≤ 4096` and `K + D ≤ 224` (the kernel's per-invocation outputs and tile
/// width).
pub fn record_project(
    gpu: &Gpu,
    enc: &mut wgpu::CommandEncoder,
    phi: Phi<'_>,
    mass: &wgpu::Buffer,
    v: &wgpu::Buffer,
    coeffs: &wgpu::Buffer,
    n: usize,
    k: usize,
    d: usize,
) -> Result<(), GpuError> {
    let kw = phi.storage.row_words(k);
    check(phi.buffer, n * kw, "Φ")?;
    check(mass, n, "M")?;
    check(v, n * d, "V")?;
    check(coeffs, k * d, "C")?;
    if k * d > 4096 || k + d > 224 {
        return Err(GpuError::Shape {
            op: "basis_project",
            detail: format!("K = {k}, D = {d}: the kernel handles K·D ≤ 4096 and K + D ≤ 224"),
        });
    }
    let (_, _, name, src) = sources(phi.storage);
    let partial = gpu.pipeline_entry(name, src, "partial")?;
    let combine = gpu.pipeline_entry(name, src, "combine")?;
    let limit = gpu.device.limits().max_storage_buffer_binding_size;
    let step = rows_per_range(n, k.max(d), limit);
    // Workgroups of the partial pass: enough to fill a GPU, each walking several 32-row tiles.
    let groups = n.div_ceil(32).clamp(1, 512);
    // Scratch that only these kernels write: back to the pool once recorded (see `gpu::pool`).
    let partials = gpu.scratch("basis_project.partials", groups * k * d);
    let mut r0 = 0;
    while r0 < n {
        let rows = step.min(n - r0);
        let params = gpu.upload_uniform(
            "basis_project.params",
            &ProjectParams {
                rows: rows as u32,
                k: k as u32,
                d: d as u32,
                groups_x: groups as u32,
                accumulate: (r0 > 0) as u32,
                kp: half_row_width(k) as u32,
                _pad: [0; 2],
            },
        );
        let pb = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("basis_project.partial"),
            layout: &partial.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: params.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: range_binding(phi.buffer, r0 * kw, rows * kw),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: range_binding(mass, r0, rows),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: range_binding(v, r0 * d, rows * d),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: partials.binding(),
                },
            ],
        });
        let cb = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("basis_project.combine"),
            layout: &combine.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: params.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: partials.binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 5,
                    resource: range_binding(coeffs, 0, k * d),
                },
            ],
        });
        dispatch(
            enc,
            "basis_project.partial",
            &partial,
            &pb,
            (groups as u32, 1),
        );
        dispatch(
            enc,
            "basis_project.combine",
            &combine,
            &cb,
            (((k * d) as u32).div_ceil(256), 1),
        );
        r0 += rows;
    }
    Ok(())
}

fn check(buf: &wgpu::Buffer, floats: usize, what: &str) -> Result<(), GpuError> {
    if buf.size() < (floats * 4) as u64 {
        return Err(GpuError::Shape {
            op: "basis",
            detail: format!(
                "{what} needs {} bytes, the buffer has {}",
                floats * 4,
                buf.size()
            ),
        });
    }
    Ok(())
}

/// Φ uploaded as `storage` says, from the pool.
fn upload_phi<'a>(
    gpu: &'a Gpu,
    phi: &[f32],
    n: usize,
    k: usize,
    storage: BasisStorage,
) -> super::Pooled<'a> {
    match storage {
        BasisStorage::F32 => gpu.upload_pooled("Φ", phi),
        BasisStorage::F16 => gpu.upload_pooled("Φ.f16", &pack_f16(phi, n, k)),
    }
}

/// Convenience: `V = Φ C` with uploads and readback (pooled buffers), Φ stored as `storage`.
pub fn decode(
    gpu: &Gpu,
    phi: &[f32],
    coeffs: &[f32],
    n: usize,
    k: usize,
    d: usize,
    storage: BasisStorage,
) -> Result<Vec<f32>, GpuError> {
    if phi.len() != n * k || coeffs.len() != k * d {
        return Err(GpuError::Shape {
            op: "basis_decode",
            detail: format!(
                "Φ has {} values (N·K = {}), C has {} (K·D = {})",
                phi.len(),
                n * k,
                coeffs.len(),
                k * d
            ),
        });
    }
    let (pb, cb, vb) = (
        upload_phi(gpu, phi, n, k, storage),
        gpu.upload_pooled("C", coeffs),
        gpu.scratch("V", n * d),
    );
    let mut enc = gpu
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("basis_decode"),
        });
    record_decode(
        gpu,
        &mut enc,
        Phi {
            buffer: &pb,
            storage,
        },
        &cb,
        &vb,
        n,
        k,
        d,
    )?;
    gpu.queue.submit([enc.finish()]);
    gpu.read_f32("V", &vb, n * d)
}

/// Convenience: `C = Φᵀ(M ∘ V)` with uploads and readback (pooled buffers), Φ stored as
/// `storage`.
pub fn project(
    gpu: &Gpu,
    phi: &[f32],
    mass: &[f32],
    v: &[f32],
    n: usize,
    k: usize,
    d: usize,
    storage: BasisStorage,
) -> Result<Vec<f32>, GpuError> {
    if phi.len() != n * k || mass.len() != n || v.len() != n * d {
        return Err(GpuError::Shape {
            op: "basis_project",
            detail: format!(
                "Φ has {} values (N·K = {}), M {} (N = {n}), V {} (N·D = {})",
                phi.len(),
                n * k,
                mass.len(),
                v.len(),
                n * d
            ),
        });
    }
    let (pb, mb, vb, cb) = (
        upload_phi(gpu, phi, n, k, storage),
        gpu.upload_pooled("M", mass),
        gpu.upload_pooled("V", v),
        gpu.scratch("C", k * d),
    );
    let mut enc = gpu
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("basis_project"),
        });
    record_project(
        gpu,
        &mut enc,
        Phi {
            buffer: &pb,
            storage,
        },
        &mb,
        &vb,
        &cb,
        n,
        k,
        d,
    )?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The packed layout: row i's entry a at half 2·(i·KP/2) + a, the lower half first, rows
    /// padded with zero halves; unpacking gives `round_f16`.
    #[test]
    fn packed_halves_hold_the_rounded_basis() {
        let (n, k) = (5, 3);
        let phi: Vec<f32> = (0..n * k)
            .map(|i| (i as f32 * 0.37 - 2.0).sin() * 1.5)
            .collect();
        let packed = pack_f16(&phi, n, k);
        assert_eq!(packed.len(), n * 2);
        let rounded = round_f16(&phi);
        for i in 0..n {
            for a in 0..4 {
                let h = (packed[i * 2 + a / 2] >> (16 * (a % 2))) & 0xffff;
                let x = half::f16::from_bits(h as u16).to_f32();
                if a < k {
                    assert_eq!(x, rounded[i * k + a], "row {i} entry {a}");
                    assert!(
                        (x - phi[i * k + a]).abs() <= phi[i * k + a].abs() * 2f32.powi(-11),
                        "row {i} entry {a}: rounding"
                    );
                } else {
                    assert_eq!(h, 0, "row {i}: padding");
                }
            }
        }
    }
}
