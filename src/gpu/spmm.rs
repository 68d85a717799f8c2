//! Batched CSR mat-vec `Y = A X` on the GPU (`shaders/csr_spmm.wgsl`, and its subgroup variant
//! `shaders/csr_spmm_subgroup.wgsl`); CPU reference:
//! [`Csr::mul_dense`](crate::util::Csr::mul_dense).

use super::{dispatch, grid, range_binding, Gpu, GpuError};
use crate::util::Csr;

const SOURCE: &str = include_str!("../../shaders/csr_spmm.wgsl");
const SUBGROUP: &str = include_str!("../../shaders/csr_spmm_subgroup.wgsl");

/// Which kernel computes `Y = A X`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpmmKernel {
    /// `csr_spmm.wgsl`: one invocation per output entry (every device).
    Plain,
    /// `csr_spmm_subgroup.wgsl`: one subgroup per row, the row's non-zeros read once and
    /// shuffled to the lanes, which take the columns (devices with subgroups).
    Subgroup,
}

impl SpmmKernel {
    /// The default for `c` columns on `gpu`: the subgroup kernel on a device with subgroups
    /// once a row has at least [`SUBGROUP_MIN_COLS`] columns to share its non-zeros with, the
    /// plain one otherwise. (On lavapipe at 75 columns it took 0.52–0.61 of the plain kernel's
    /// time; at 3 columns the two were within 30 % either way: docs/gpu.md, "GPU engine".)
    pub fn default_for(gpu: &Gpu, c: usize) -> SpmmKernel {
        if gpu.subgroups && c >= SUBGROUP_MIN_COLS {
            SpmmKernel::Subgroup
        } else {
            SpmmKernel::Plain
        }
    }
}

/// Below this many columns most of a subgroup's lanes would idle: the plain kernel is used.
pub const SUBGROUP_MIN_COLS: usize = 8;

/// The kernel's uniform parameters (matches `Params` in the WGSL).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    rows: u32,
    cols: u32,
    groups_x: u32,
    _pad: u32,
}

/// A CSR matrix resident on the GPU (f32 values).
pub struct GpuCsr {
    pub rows: usize,
    pub cols: usize,
    row_ptr: wgpu::Buffer,
    col_idx: wgpu::Buffer,
    values: wgpu::Buffer,
}

impl GpuCsr {
    pub fn upload(gpu: &Gpu, a: &Csr) -> GpuCsr {
        let row_ptr: Vec<u32> = a.row_ptr.iter().map(|&p| p as u32).collect();
        let values: Vec<f32> = a.values.iter().map(|&v| v as f32).collect();
        GpuCsr {
            rows: a.nrows,
            cols: a.ncols,
            row_ptr: gpu.upload("csr.row_ptr", &row_ptr),
            col_idx: gpu.upload("csr.col_idx", &a.col_idx),
            values: gpu.upload("csr.values", &values),
        }
    }
}

/// Records `Y = A X` into `encoder` with the default kernel ([`SpmmKernel::default_for`]).
/// `x` holds `A.cols × c` f32 row-major, `y` `A.rows × c`.
pub fn record(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    a: &GpuCsr,
    x: &wgpu::Buffer,
    y: &wgpu::Buffer,
    c: usize,
) -> Result<(), GpuError> {
    record_with(gpu, encoder, a, x, y, c, SpmmKernel::default_for(gpu, c))
}

/// As [`record`], with the kernel chosen (the subgroup one is an error on a device without
/// subgroups).
pub fn record_with(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    a: &GpuCsr,
    x: &wgpu::Buffer,
    y: &wgpu::Buffer,
    c: usize,
    kernel: SpmmKernel,
) -> Result<(), GpuError> {
    if kernel == SpmmKernel::Subgroup && !gpu.subgroups {
        return Err(GpuError::Kernel {
            kernel: "csr_spmm_subgroup",
            reason: format!("{} has no subgroup operations", gpu.adapter),
        });
    }
    let need_x = (a.cols * c * 4) as u64;
    let need_y = (a.rows * c * 4) as u64;
    if x.size() < need_x || y.size() < need_y {
        return Err(GpuError::Shape {
            op: "csr_spmm",
            detail: format!(
                "A is {} × {}, C = {c}: X needs {need_x} bytes (has {}), Y needs {need_y} (has {})",
                a.rows,
                a.cols,
                x.size(),
                y.size()
            ),
        });
    }
    let limit = gpu.device.limits().max_storage_buffer_binding_size;
    if need_x > limit || need_y > limit {
        return Err(GpuError::Shape {
            op: "csr_spmm",
            detail: format!("X ({need_x} bytes) or Y ({need_y} bytes) exceeds the device's {limit}-byte storage binding: record fewer columns at a time (`run` splits them)"),
        });
    }
    let total = a.rows * c;
    if total > u32::MAX as usize {
        return Err(GpuError::Shape {
            op: "csr_spmm",
            detail: format!("{total} outputs exceed the kernel's 32-bit index"),
        });
    }
    let (pipeline, groups) = match kernel {
        SpmmKernel::Plain => (
            gpu.pipeline("csr_spmm", SOURCE)?,
            (total as u32).div_ceil(64),
        ),
        // 8 rows per workgroup.
        SpmmKernel::Subgroup => (
            gpu.pipeline("csr_spmm_subgroup", SUBGROUP)?,
            (a.rows as u32).div_ceil(8),
        ),
    };
    let (gx, gy) = grid(groups);
    let params = gpu.upload_uniform(
        "csr_spmm.params",
        &Params {
            rows: a.rows as u32,
            cols: c as u32,
            groups_x: gx,
            _pad: 0,
        },
    );
    let layout = pipeline.get_bind_group_layout(0);
    let bind = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("csr_spmm"),
        layout: &layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: params.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: a.row_ptr.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 2,
                resource: a.col_idx.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 3,
                resource: a.values.as_entire_binding(),
            },
            // Exactly the floats used: a larger buffer (a pooled one) may pass the binding limit.
            wgpu::BindGroupEntry {
                binding: 4,
                resource: range_binding(x, 0, a.cols * c),
            },
            wgpu::BindGroupEntry {
                binding: 5,
                resource: range_binding(y, 0, a.rows * c),
            },
        ],
    });
    dispatch(encoder, "csr_spmm", &pipeline, &bind, (gx, gy));
    Ok(())
}

/// Convenience: uploads `x` (`A.cols × c`, row-major), runs, waits and returns `Y` (its
/// buffers from the pool, so repeated calls of one size allocate nothing). When `X`
/// or `Y` would exceed the device's storage-binding limit (560k vertices × 75 columns is
/// 168 MB; lavapipe binds 128 MiB), the columns are processed in groups that fit.
pub fn run(gpu: &Gpu, a: &GpuCsr, x: &[f32], c: usize) -> Result<Vec<f32>, GpuError> {
    run_with(gpu, a, x, c, SpmmKernel::default_for(gpu, c))
}

/// As [`run`], with the kernel chosen.
pub fn run_with(
    gpu: &Gpu,
    a: &GpuCsr,
    x: &[f32],
    c: usize,
    kernel: SpmmKernel,
) -> Result<Vec<f32>, GpuError> {
    if x.len() != a.cols * c {
        return Err(GpuError::Shape {
            op: "csr_spmm",
            detail: format!("X has {} values, expected {} × {c}", x.len(), a.cols),
        });
    }
    let limit = gpu.device.limits().max_storage_buffer_binding_size as usize;
    let width = (limit / (4 * a.rows.max(a.cols).max(1))).clamp(1, c.max(1));
    let mut y = vec![0.0f32; a.rows * c];
    let mut c0 = 0;
    while c0 < c {
        let w = width.min(c - c0);
        // Columns c0 .. c0 + w of X, row-major.
        let xs: Vec<f32> = if w == c {
            x.to_vec()
        } else {
            (0..a.cols)
                .flat_map(|i| x[i * c + c0..i * c + c0 + w].iter().copied())
                .collect()
        };
        let xb = gpu.upload_pooled("csr_spmm.x", &xs);
        let yb = gpu.scratch("csr_spmm.y", a.rows * w);
        let mut enc = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("csr_spmm"),
            });
        record_with(gpu, &mut enc, a, &xb, &yb, w, kernel)?;
        gpu.queue.submit([enc.finish()]);
        let ys = gpu.read_f32("csr_spmm.y", &yb, a.rows * w)?;
        for i in 0..a.rows {
            y[i * c + c0..i * c + c0 + w].copy_from_slice(&ys[i * w..(i + 1) * w]);
        }
        c0 += w;
    }
    Ok(y)
}
