// vertex_normals.wgsl — per-vertex normals of every skinned frame: the normalized sum of the
// (area-weighted) normals of the faces around each vertex.
//
// Bindings (group 0):
//   0  params     uniform  Params
//   1  faces      storage  array<u32>, T_f · 3   triangles (vertex indices)
//   2  vf_ptr     storage  array<u32>, N + 1     vertex → incident faces, CSR row pointers
//   3  vf_idx     storage  array<u32>, Σ deg     incident face indices
//   4  positions  storage  array<f32>, F · S     frame f's positions at f · S (as skin.wgsl)
//   5  normals    storage  array<f32>, F · S     (read_write) same layout
//
// Dispatch: one invocation per (frame, vertex), i = f · N + v, workgroups of 64 on a 2-D grid.
// A vertex with zero total normal (isolated or degenerate fan) gets (0, 0, 0).

struct Params {
    n: u32,
    frames: u32,
    stride: u32,
    groups_x: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> faces: array<u32>;
@group(0) @binding(2) var<storage, read> vf_ptr: array<u32>;
@group(0) @binding(3) var<storage, read> vf_idx: array<u32>;
@group(0) @binding(4) var<storage, read> positions: array<f32>;
@group(0) @binding(5) var<storage, read_write> normals: array<f32>;

fn pos(base: u32, v: u32) -> vec3<f32> {
    return vec3<f32>(positions[base + 3u * v], positions[base + 3u * v + 1u], positions[base + 3u * v + 2u]);
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = (wg.y * params.groups_x + wg.x) * 64u + li;
    if (i >= params.frames * params.n) {
        return;
    }
    let f = i / params.n;
    let v = i % params.n;
    let base = f * params.stride;
    var acc = vec3<f32>(0.0, 0.0, 0.0);
    for (var q = vf_ptr[v]; q < vf_ptr[v + 1u]; q = q + 1u) {
        let t = vf_idx[q] * 3u;
        let a = pos(base, faces[t]);
        let b = pos(base, faces[t + 1u]);
        let c = pos(base, faces[t + 2u]);
        acc = acc + cross(b - a, c - a);
    }
    let len = length(acc);
    var nrm = vec3<f32>(0.0, 0.0, 0.0);
    if (len > 0.0) {
        nrm = acc / len;
    }
    let o = base + 3u * v;
    normals[o] = nrm.x;
    normals[o + 1u] = nrm.y;
    normals[o + 2u] = nrm.z;
}
