// layernorm_subgroup.wgsl — LayerNorm over rows, the subgroup variant of layernorm.wgsl (used
// where the device has `Features::SUBGROUP`): the same result, y = (x − μ) / √(σ² + ε) · g + β,
// ε = 1e-5, f32, with each row sum reduced by subgroupAdd within subgroups and the subgroups'
// partial sums added in workgroup memory (one barrier per sum instead of log2(64) of them).
//
// x, y: n × c row-major activations; g, β: c each, inside the weights buffer at g_off, b_off.
//
// Bindings (group 0):
//   0  params   uniform  Params
//   1  weights  storage  array<f32>  (read)
//   2  x        storage  array<f32>  (read; n · c)
//   3  y        storage  array<f32>  (read_write; n · c)
//
// Dispatch: one workgroup of 64 per row, (rows, 1, 1) from row0 (the wrapper splits n into
// dispatches of at most 65,535 rows).

struct Params {
    n: u32,
    c: u32,
    g_off: u32,
    b_off: u32,
    row0: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(2) var<storage, read> x: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

var<workgroup> part: array<f32, 64>;

fn reduce(v: f32, sid: u32, lane: u32, count: u32) -> f32 {
    let s = subgroupAdd(v);
    if (lane == 0u) {
        part[sid] = s;
    }
    workgroupBarrier();
    var total = 0.0;
    for (var i = 0u; i < count; i = i + 1u) {
        total = total + part[i];
    }
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(64)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
    @builtin(subgroup_id) sid: u32,
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(num_subgroups) count: u32,
) {
    let r = p.row0 + wg.x;
    if (r >= p.n) {
        return;
    }
    let base = r * p.c;
    var s = 0.0;
    for (var j = li; j < p.c; j = j + 64u) {
        s = s + x[base + j];
    }
    let mean = reduce(s, sid, lane, count) / f32(p.c);
    var v = 0.0;
    for (var j = li; j < p.c; j = j + 64u) {
        let d = x[base + j] - mean;
        v = v + d * d;
    }
    let rstd = inverseSqrt(reduce(v, sid, lane, count) / f32(p.c) + 1e-5);
    for (var j = li; j < p.c; j = j + 64u) {
        y[base + j] = (x[base + j] - mean) * rstd * weights[p.g_off + j] + weights[p.b_off + j];
    }
}
