// basis_project.wgsl — project positions onto the basis for whole sequences:
//   C = Φᵀ (M ∘ V),   C[a, d] = Σ_i Φ[i, a] · M[i] · V[i, d]   (a reduction over N).
//
// Φ: N × K row-major f32; M: the N lumped masses; V: N × D row-major f32; C: K × D row-major.
// Two entry points, dispatched one after the other:
//
// `partial`: workgroup w (of G = groups_x) walks the row tiles w, w + G, w + 2G, … of TILE = 32
// rows; each tile of Φ and M ∘ V is staged in workgroup memory (coalesced loads), then each of
// the 256 invocations accumulates its outputs o = li, li + 256, … < K · D over the tile. The
// workgroup's sums go to partials[w · K · D + o].
// `combine`: one invocation per output o sums the G partials (and, when `accumulate` is 1, adds
// the previous C: the wrapper calls it once per row range of N).
//
// Bindings (group 0):
//   0  params    uniform  Params
//   1  phi       storage  array<f32>, rows · K    (a row range of Φ, bound at an offset)
//   2  mass      storage  array<f32>, rows        (the same row range of M)
//   3  v         storage  array<f32>, rows · D    (the same row range of V)
//   4  partials  storage  array<f32>, G · K · D   (read_write)
//   5  coeffs    storage  array<f32>, K · D       (read_write)
//
// Dispatch: `partial` with (G, 1, 1) workgroups of 256; `combine` with ceil(K·D / 256)
// workgroups of 256. Workgroup memory: TILE · (K + D) floats, so K + D ≤ 224.
//
// f16-storage variant (`gpu::basis::BasisStorage::F16`): as in basis_decode.wgsl, the `phi`
// binding and `phi_at` swapped for the `F16-BEGIN` block at the end (Φ as packed halves, rows
// padded to the even width KP).

const TILE: u32 = 32u;
const MAXW: u32 = 224u;   // K + D at most

struct Params {
    rows: u32,
    k: u32,
    d: u32,
    groups_x: u32,    // G
    accumulate: u32,  // combine: 0 → C = Σ partials, 1 → C += Σ partials
    kp: u32,          // K rounded up to even (the f16 variant's row width)
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> phi: array<f32>;
fn phi_at(r: u32, a: u32) -> f32 {
    return phi[r * params.k + a];
}

@group(0) @binding(2) var<storage, read> mass: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;
@group(0) @binding(5) var<storage, read_write> coeffs: array<f32>;

var<workgroup> tile: array<f32, 7168>;   // TILE · MAXW: Φ rows (K wide) then M∘V rows (D wide)

@compute @workgroup_size(256)
fn partial(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let k = params.k;
    let d = params.d;
    let outputs = k * d;
    // Up to 16 outputs per invocation (K · D ≤ 4096); more are rejected by the wrapper.
    var acc: array<f32, 16>;
    for (var s = 0u; s < 16u; s = s + 1u) {
        acc[s] = 0.0;
    }
    let tiles = (params.rows + TILE - 1u) / TILE;
    for (var t = wg.x; t < tiles; t = t + params.groups_x) {
        let r0 = t * TILE;
        let nrow = min(TILE, params.rows - r0);
        workgroupBarrier();
        // Stage Φ[r0 .. r0 + nrow, :] and (M ∘ V)[r0 .. r0 + nrow, :].
        for (var e = li; e < nrow * k; e = e + 256u) {
            tile[e] = phi_at(r0 + e / k, e % k);
        }
        let vbase = TILE * k;
        for (var e = li; e < nrow * d; e = e + 256u) {
            let r = e / d;
            tile[vbase + e] = mass[r0 + r] * v[r0 * d + e];
        }
        workgroupBarrier();
        for (var s = 0u; s < 16u; s = s + 1u) {
            let o = li + s * 256u;
            if (o < outputs) {
                let a = o / d;
                let c = o % d;
                var sum = 0.0;
                for (var r = 0u; r < nrow; r = r + 1u) {
                    sum = sum + tile[r * k + a] * tile[vbase + r * d + c];
                }
                acc[s] = acc[s] + sum;
            }
        }
    }
    for (var s = 0u; s < 16u; s = s + 1u) {
        let o = li + s * 256u;
        if (o < outputs) {
            partials[wg.x * outputs + o] = acc[s];
        }
    }
}

@compute @workgroup_size(256)
fn combine(@builtin(global_invocation_id) gid: vec3<u32>) {
    let o = gid.x;
    let outputs = params.k * params.d;
    if (o >= outputs) {
        return;
    }
    var sum = 0.0;
    for (var w = 0u; w < params.groups_x; w = w + 1u) {
        sum = sum + partials[w * outputs + o];
    }
    if (params.accumulate == 1u) {
        coeffs[o] = coeffs[o] + sum;
    } else {
        coeffs[o] = sum;
    }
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
