// basis_decode.wgsl — decode spectral coefficients for whole sequences:  V = Φ C.
//
// Φ: N × K basis, row-major f32 (row i = the K basis values at vertex i).
// C: K × D coefficients, row-major f32 (D = 3·T: the x, y, z columns of T frames side by side).
// V: N × D positions, row-major f32.
//
// Bindings (group 0):
//   0  params  uniform  Params
//   1  phi     storage  array<f32>, rows · K    (a row range of Φ: the caller binds at an offset)
//   2  coeffs  storage  array<f32>, K · D
//   3  v       storage  array<f32>, rows · D    (read_write; the same row range of V)
//
// Dispatch: one invocation per output entry (r, d), i = r · D + d, workgroups of 64 on a 2-D
// grid (groups_x × ceil(total / groups_x)) to pass the 65,535 limit. The wrapper splits N into
// row ranges whose bindings stay under the device's storage-binding limit.
//
// f16-storage variant (`gpu::basis::BasisStorage::F16`): the wrapper swaps the `phi` binding
// and `phi_at` for the ones in the `F16-BEGIN` block at the end — Φ as IEEE halves packed two
// to a u32 (unpack2x16float, core WGSL), each row padded to the even width KP — which halves
// the bytes of Φ read; arithmetic stays f32.

struct Params {
    rows: u32,      // rows in this range
    k: u32,         // K
    d: u32,         // D
    groups_x: u32,
    kp: u32,        // K rounded up to even (the f16 variant's row width)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> phi: array<f32>;
fn phi_at(r: u32, a: u32) -> f32 {
    return phi[r * params.k + a];
}

@group(0) @binding(2) var<storage, read> coeffs: array<f32>;
@group(0) @binding(3) var<storage, read_write> v: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = (wg.y * params.groups_x + wg.x) * 64u + li;
    if (i >= params.rows * params.d) {
        return;
    }
    let r = i / params.d;
    let c = i % params.d;
    var acc = 0.0;
    for (var a = 0u; a < params.k; a = a + 1u) {
        acc = acc + phi_at(r, a) * coeffs[a * params.d + c];
    }
    v[i] = acc;
}

// The f16-storage variant's Φ (the wrapper substitutes it for the binding and `phi_at` above):
// F16-BEGIN
// @group(0) @binding(1) var<storage, read> phi: array<u32>;
// fn phi_at(r: u32, a: u32) -> f32 {
//     let i = r * params.kp + a;
//     let pair = unpack2x16float(phi[i >> 1u]);
//     return select(pair.x, pair.y, (i & 1u) == 1u);
// }
// F16-END
