// attention.wgsl — multi-head softmax attention, fused (scores, softmax and the weighted sum in
// one pass per query row), f32:  out = softmax(q kᵀ / √hd) v  per batch and head.
//
// q: B · tq rows, k and v: B · tk rows, out: B · tq rows; every row has d = heads · hd entries
// (head h in columns h·hd … (h+1)·hd − 1), row-major. Self-attention over frames (tk = tq = T)
// and cross-attention to the k shape tokens (tk = k) use the same kernel. tk ≤ 64.
//
// Bindings (group 0):
//   0  params  uniform  Params
//   1  q       storage  array<f32>  (read; B · tq · d)
//   2  k       storage  array<f32>  (read; B · tk · d)
//   3  v       storage  array<f32>  (read; B · tk · d)
//   4  out     storage  array<f32>  (read_write; B · tq · d)
//
// Dispatch: one invocation per (batch, head, query) row, workgroups of 64 over
// ceil(B · heads · tq / 64) (x) — the wrapper keeps that under 65,535.

struct Params {
    b: u32,
    tq: u32,
    tk: u32,
    heads: u32,
    hd: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> k: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let id = gid.x;
    if (id >= p.b * p.heads * p.tq) {
        return;
    }
    let t = id % p.tq;
    let h = (id / p.tq) % p.heads;
    let b = id / (p.tq * p.heads);
    let d = p.heads * p.hd;
    let qo = (b * p.tq + t) * d + h * p.hd;
    let scale = inverseSqrt(f32(p.hd));
    var s: array<f32, 64>;
    var mx = -3.0e38;
    for (var j = 0u; j < p.tk; j = j + 1u) {
        let ko = (b * p.tk + j) * d + h * p.hd;
        var acc = 0.0;
        for (var c = 0u; c < p.hd; c = c + 1u) {
            acc = acc + q[qo + c] * k[ko + c];
        }
        s[j] = acc * scale;
        mx = max(mx, s[j]);
    }
    var sum = 0.0;
    for (var j = 0u; j < p.tk; j = j + 1u) {
        s[j] = exp(s[j] - mx);
        sum = sum + s[j];
    }
    let inv = 1.0 / sum;
    for (var c = 0u; c < p.hd; c = c + 1u) {
        var acc = 0.0;
        for (var j = 0u; j < p.tk; j = j + 1u) {
            acc = acc + s[j] * v[(b * p.tk + j) * d + h * p.hd + c];
        }
        out[qo + c] = acc * inv;
    }
}
