// attention_subgroup.wgsl — multi-head softmax attention, the subgroup variant of
// attention.wgsl (used where the device has `Features::SUBGROUP`): the same result,
// out = softmax(q kᵀ / √hd) v per batch and head, f32, but one workgroup of 64 per query row
// instead of one invocation: invocation j scores key j (tk ≤ 64), the row's max and sum are
// reduced with subgroupMax / subgroupAdd and the subgroups' partials combined in workgroup
// memory, and invocation c then forms output channel c from the 64 probabilities staged there.
// At batch 1 the plain kernel has only B · heads · tq = 100 busy invocations; this one spreads
// each row over 64 lanes.
//
// q: B · tq rows, k and v: B · tk rows, out: B · tq rows; every row has d = heads · hd entries
// (head h in columns h·hd … (h+1)·hd − 1), row-major.
//
// Bindings (group 0):
//   0  params  uniform  Params
//   1  q       storage  array<f32>  (read; B · tq · d)
//   2  k       storage  array<f32>  (read; B · tk · d)
//   3  v       storage  array<f32>  (read; B · tk · d)
//   4  out     storage  array<f32>  (read_write; B · tq · d)
//
// Dispatch: one workgroup of 64 per (batch, head, query) row, (rows, 1, 1) from row0 (the
// wrapper splits the rows into dispatches of at most 65,535).

struct Params {
    b: u32,
    tq: u32,
    tk: u32,
    heads: u32,
    hd: u32,
    row0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> k: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

var<workgroup> part: array<f32, 64>;
var<workgroup> prob: array<f32, 64>;

fn reduce_max(x: f32, sid: u32, lane: u32, count: u32) -> f32 {
    let s = subgroupMax(x);
    if (lane == 0u) {
        part[sid] = s;
    }
    workgroupBarrier();
    var m = -3.0e38;
    for (var i = 0u; i < count; i = i + 1u) {
        m = max(m, part[i]);
    }
    workgroupBarrier();
    return m;
}

fn reduce_add(x: f32, sid: u32, lane: u32, count: u32) -> f32 {
    let s = subgroupAdd(x);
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
    let id = p.row0 + wg.x;
    if (id >= p.b * p.heads * p.tq) {
        return;
    }
    let t = id % p.tq;
    let h = (id / p.tq) % p.heads;
    let b = id / (p.tq * p.heads);
    let d = p.heads * p.hd;
    let qo = (b * p.tq + t) * d + h * p.hd;
    var s = -3.0e38;
    if (li < p.tk) {
        let ko = (b * p.tk + li) * d + h * p.hd;
        var acc = 0.0;
        for (var c = 0u; c < p.hd; c = c + 1u) {
            acc = acc + q[qo + c] * k[ko + c];
        }
        s = acc * inverseSqrt(f32(p.hd));
    }
    let mx = reduce_max(s, sid, lane, count);
    var e = 0.0;
    if (li < p.tk) {
        e = exp(s - mx);
    }
    prob[li] = e;
    // reduce_add's barriers also publish `prob` to the whole workgroup.
    let inv = 1.0 / reduce_add(e, sid, lane, count);
    for (var c = li; c < p.hd; c = c + 64u) {
        var acc = 0.0;
        for (var j = 0u; j < p.tk; j = j + 1u) {
            acc = acc + prob[j] * v[(b * p.tk + j) * d + h * p.hd + c];
        }
        out[qo + c] = acc * inv;
    }
}
