// basis_project.wgsl — project positions onto the basis for whole sequences:
//   C = Φᵀ (M ∘ V),   C[a, d] = Σ_i Φ[i, a] · M[i] · V[i, d]   (a reduction over N).
//
// Φ: N × K row-major f32; M: the N lumped masses; V: N × D row-major f32; C: K × D row-major.
//
// Bindings (group 0):
//   0  params  uniform  Params
//   1  phi     storage  array<f32>, rows · K    (a row range of Φ, bound at an offset)
//   2  mass    storage  array<f32>, rows        (the same row range of M)
//   3  v       storage  array<f32>, rows · D    (the same row range of V)
//   4  coeffs  storage  array<f32>, K · D       (read_write; written by the first range,
//                                                accumulated by the others)
//
// Dispatch: one workgroup of 256 invocations per output (a, d), on a 2-D grid (groups_x ×
// ceil(K·D / groups_x)); the invocations stride over the rows and reduce in workgroup memory.

struct Params {
    rows: u32,
    k: u32,
    d: u32,
    groups_x: u32,
    accumulate: u32,  // 0: C = partial, 1: C += partial
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> phi: array<f32>;
@group(0) @binding(2) var<storage, read> mass: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read_write> coeffs: array<f32>;

var<workgroup> partial: array<f32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let o = wg.y * params.groups_x + wg.x;   // output index a · D + d (uniform per workgroup)
    let valid = o < params.k * params.d;
    var acc = 0.0;
    if (valid) {
        let a = o / params.d;
        let c = o % params.d;
        for (var r = li; r < params.rows; r = r + 256u) {
            acc = acc + phi[r * params.k + a] * mass[r] * v[r * params.d + c];
        }
    }
    partial[li] = acc;
    workgroupBarrier();
    for (var s = 128u; s > 0u; s = s >> 1u) {
        if (li < s) {
            partial[li] = partial[li] + partial[li + s];
        }
        workgroupBarrier();
    }
    if (li == 0u && valid) {
        if (params.accumulate == 1u) {
            coeffs[o] = coeffs[o] + partial[0];
        } else {
            coeffs[o] = partial[0];
        }
    }
}
