// csr_spmm_subgroup.wgsl — batched sparse mat-vec  Y = A X, the subgroup variant of
// csr_spmm.wgsl (devices with `Features::SUBGROUP`): the same result, but one subgroup per row
// instead of one invocation per output. The subgroup's lanes load the row's non-zeros (column
// index and value) once, a subgroup-wide chunk at a time, and pass each to every lane with
// subgroupShuffle; lane c then forms output column c (and c + S, c + 2S… for C wider than the
// subgroup size S). The plain kernel makes every one of a row's C invocations read the row's
// indices and values itself; here they are read once per row. The sum runs over the row's
// non-zeros in the same order as the plain kernel.
//
// A: N × N' sparse in CSR form, f32 values. X: N' × C dense, row-major. Y: N × C, row-major.
//
// Bindings (group 0):
//   0  params   uniform  Params
//   1  row_ptr  storage  array<u32>, N + 1
//   2  col_idx  storage  array<u32>, nnz
//   3  values   storage  array<f32>, nnz
//   4  x        storage  array<f32>, N' · C
//   5  y        storage  array<f32>, N · C   (read_write)
//
// Dispatch: workgroups of 64 invocations, each taking ROWS = 8 consecutive rows, its subgroups
// taking them in turn (8 subgroups of 8 lanes: one row each; 2 of 32: four each), on a 2-D grid
// (groups_x × ceil(ceil(N / 8) / groups_x)) past the 65,535 limit. Every lane of a subgroup
// stays in its loops to the end (the shuffles need the whole subgroup); lanes past C only skip
// their loads and stores.

const ROWS: u32 = 8u;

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
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(subgroup_id) sid: u32,
    @builtin(num_subgroups) count: u32,
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(subgroup_size) sg: u32,
) {
    let first = (wg.y * params.groups_x + wg.x) * ROWS;
    let width = min(sg, 64u);
    let c_cols = params.cols;
    for (var rr = sid; rr < ROWS; rr = rr + count) {
        let r = first + rr;
        if (r >= params.rows) {
            break;
        }
        let start = row_ptr[r];
        let end = row_ptr[r + 1u];
        for (var c0 = 0u; c0 < c_cols; c0 = c0 + width) {
            let c = c0 + lane;
            var acc = 0.0;
            for (var q0 = start; q0 < end; q0 = q0 + width) {
                var my_col = 0u;
                var my_val = 0.0;
                if (q0 + lane < end) {
                    my_col = col_idx[q0 + lane];
                    my_val = values[q0 + lane];
                }
                let len = min(width, end - q0);
                for (var j = 0u; j < len; j = j + 1u) {
                    let col = subgroupShuffle(my_col, j);
                    let val = subgroupShuffle(my_val, j);
                    if (c < c_cols) {
                        acc = acc + val * x[col * c_cols + c];
                    }
                }
            }
            if (c < c_cols) {
                y[r * c_cols + c] = acc;
            }
        }
    }
}
