// layernorm.wgsl — LayerNorm over rows:  y = (x − μ) / √(σ² + ε) · g + β,  ε = 1e-5, f32.
//
// x, y: n × c row-major activations; g, β: c each, inside the weights buffer at g_off, b_off.
// Mean and variance in two passes over the row (the centred sum of squares, as the CPU
// reference computes it).
//
// Bindings (group 0):
//   0  params   uniform  Params
//   1  weights  storage  array<f32>  (read)
//   2  x        storage  array<f32>  (read; n · c)
//   3  y        storage  array<f32>  (read_write; n · c)
//
// Dispatch: one workgroup of 64 per row, (n, 1, 1) (n ≤ 65,535 rows per dispatch; the wrapper
// splits larger ones); the row's sums are tree-reduced in workgroup memory.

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

fn reduce(li: u32) -> f32 {
    workgroupBarrier();
    for (var s = 32u; s > 0u; s = s >> 1u) {
        if (li < s) {
            part[li] = part[li] + part[li + s];
        }
        workgroupBarrier();
    }
    let total = part[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let r = p.row0 + wg.x;
    if (r >= p.n) {
        return;
    }
    let base = r * p.c;
    var s = 0.0;
    for (var j = li; j < p.c; j = j + 64u) {
        s = s + x[base + j];
    }
    part[li] = s;
    let mean = reduce(li) / f32(p.c);
    var v = 0.0;
    for (var j = li; j < p.c; j = j + 64u) {
        let d = x[base + j] - mean;
        v = v + d * d;
    }
    part[li] = v;
    let rstd = inverseSqrt(reduce(li) / f32(p.c) + 1e-5);
    for (var j = li; j < p.c; j = j + 64u) {
        y[base + j] = (x[base + j] - mean) * rstd * weights[p.g_off + j] + weights[p.b_off + j];
    }
}
