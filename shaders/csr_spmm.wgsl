// csr_spmm.wgsl — batched sparse mat-vec  Y = A X.
//
// A: N × N' sparse in CSR form (the cotangent Laplacian, the mass...), f32 values.
// X: N' × C dense, row-major (C columns side by side: 3 for xyz, 3·T for T frames, K...).
// Y: N × C dense, row-major.
//
// Bindings (group 0):
//   0  params   uniform  Params
//   1  row_ptr  storage  array<u32>, N + 1   (row r's non-zeros are row_ptr[r] .. row_ptr[r+1])
//   2  col_idx  storage  array<u32>, nnz
//   3  values   storage  array<f32>, nnz
//   4  x        storage  array<f32>, N' · C
//   5  y        storage  array<f32>, N · C   (read_write)
//
// Dispatch: one invocation per output entry (r, c), linear index i = r · C + c, in workgroups
// of 64; the workgroup grid is 2-D (groups_x × ceil(total / groups_x)) so that more than
// 65,535 workgroups fit the per-dimension limit. Invocations past N · C return at once.

struct Params {
    rows: u32,      // N
    cols: u32,      // C
    groups_x: u32,  // workgroups along x in the dispatch grid
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> row_ptr: array<u32>;
@group(0) @binding(2) var<storage, read> col_idx: array<u32>;
@group(0) @binding(3) var<storage, read> values: array<f32>;
@group(0) @binding(4) var<storage, read> x: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = (wg.y * params.groups_x + wg.x) * 64u + li;
    if (i >= params.rows * params.cols) {
        return;
    }
    let r = i / params.cols;
    let c = i % params.cols;
    var acc = 0.0;
    for (var q = row_ptr[r]; q < row_ptr[r + 1u]; q = q + 1u) {
        acc = acc + values[q] * x[col_idx[q] * params.cols + c];
    }
    y[i] = acc;
}
