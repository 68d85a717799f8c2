// skin.wgsl — embedded-deformation-graph skinning (paper Appendix A.1, Eq. 12) for every vertex
// and every frame:
//   y_i^t = Σ_{s < K} w_is [ R_{j}^t (x_i − g_j) + g_j + t_j^t ],   j = nbr[i, s]
//
// Bindings (group 0):
//   0  params   uniform  Params
//   1  rest     storage  array<f32>, N · 3      rest positions x_i
//   2  nbr      storage  array<u32>, N · K      node indices (padded entries carry weight 0)
//   3  weight   storage  array<f32>, N · K      w_is, summing to 1 over s
//   4  nodes    storage  array<f32>, G · 3      node positions g_j
//   5  rot      storage  array<f32>, F_all · G · 9  per-frame node rotations, row-major 3 × 3
//   6  trans    storage  array<f32>, F_all · G · 3  per-frame node translations
//   7  out      storage  array<f32>, F · S      (read_write) frame f's N · 3 positions start
//                                               at f · S, S = N · 3 rounded up to 64 floats
//
// F is the number of frames in this dispatch, starting at frame `first` of the sequence: the
// wrapper binds that frame range of `out` at a 256-byte-aligned offset (S is a multiple of 64).
// Dispatch: one invocation per (frame, vertex), i = f · N + v, workgroups of 64 on a 2-D grid
// (groups_x × ceil(F · N / 64 / groups_x)).

struct Params {
    n: u32,          // N
    k: u32,          // K
    g: u32,          // G
    frames: u32,     // F
    stride: u32,     // S
    groups_x: u32,
    first: u32,      // first frame of this dispatch in rot / trans
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> rest: array<f32>;
@group(0) @binding(2) var<storage, read> nbr: array<u32>;
@group(0) @binding(3) var<storage, read> weight: array<f32>;
@group(0) @binding(4) var<storage, read> nodes: array<f32>;
@group(0) @binding(5) var<storage, read> rot: array<f32>;
@group(0) @binding(6) var<storage, read> trans: array<f32>;
@group(0) @binding(7) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = (wg.y * params.groups_x + wg.x) * 64u + li;
    if (i >= params.frames * params.n) {
        return;
    }
    let f = i / params.n;
    let v = i % params.n;
    let x = vec3<f32>(rest[3u * v], rest[3u * v + 1u], rest[3u * v + 2u]);
    var y = vec3<f32>(0.0, 0.0, 0.0);
    for (var s = 0u; s < params.k; s = s + 1u) {
        let w = weight[v * params.k + s];
        if (w == 0.0) {
            continue;
        }
        let j = nbr[v * params.k + s];
        let gj = vec3<f32>(nodes[3u * j], nodes[3u * j + 1u], nodes[3u * j + 2u]);
        let r = ((params.first + f) * params.g + j) * 9u;
        let d = x - gj;
        let rd = vec3<f32>(
            rot[r] * d.x + rot[r + 1u] * d.y + rot[r + 2u] * d.z,
            rot[r + 3u] * d.x + rot[r + 4u] * d.y + rot[r + 5u] * d.z,
            rot[r + 6u] * d.x + rot[r + 7u] * d.y + rot[r + 8u] * d.z,
        );
        let t = ((params.first + f) * params.g + j) * 3u;
        y = y + w * (rd + gj + vec3<f32>(trans[t], trans[t + 1u], trans[t + 2u]));
    }
    let o = f * params.stride + 3u * v;
    out[o] = y.x;
    out[o + 1u] = y.y;
    out[o + 2u] = y.z;
}
