// linear.wgsl — the denoiser's dense layer:  Y = act(X · W + b)  (or Y += …), f32.
//
// X: n × i row-major activations, W: i × o row-major and b: o, both inside the one weights
// buffer at the offsets the model's layout gives (`Layout` in src/denoiser/model.rs).
// Epilogue, by `flags`: bit 0 adds the bias; bits 1–2 pick the activation (0 none, 1 GELU in
// its tanh form, 2 SiLU); bit 3 accumulates into Y (residual branches) instead of overwriting.
//
// f16-storage variant (`gpu::denoiser::WeightStorage::F16`): the wrapper swaps `wload` for the
// one in the WGSL comment block at the end of this file, reading W from binding 4 — every
// parameter as IEEE half floats packed two to a u32 (unpack2x16float, core WGSL: no device
// feature needed) — which halves the bytes of W read per call; the bias stays f32.
//
// Bindings (group 0):
//   0  params   uniform  Params
//   1  weights  storage  array<f32>  (read; every parameter of the model)
//   2  x        storage  array<f32>  (read; n · i from x_off)
//   3  y        storage  array<f32>  (read_write; n · o from y_off)
//   4  wh       storage  array<u32>  (read; f16 variant only: the parameters as packed halves)
//
// Entry points:
//   main  the tiled kernel for many rows. Dispatch: 16 × 16 workgroups over
//         (ceil(o / 16), ceil(n / 16)); each invocation computes one output entry; the i
//         dimension is walked in 16-wide tiles of X and W staged in workgroup memory, so each
//         entry of W is read ceil(n / 16) times.
//   gemv  the small-batch kernel (n ≤ 32 rows: one sample's 25 frame tokens, the timestep rows,
//         the k shape tokens). Dispatch: 64 × 1 workgroups over (ceil(o / 64), ceil(n / 32));
//         each invocation owns one output column and keeps its 32 rows' sums in registers; the
//         rows' X is staged 64 inputs at a time in workgroup memory, and W is streamed once per
//         32 rows, the 64 invocations of a workgroup reading 64 consecutive entries of a W row
//         (coalesced) — the layer is bound by reading W, which this reads once.
//   gemv_subgroup  (subgroup variant only, appended from the block at the end of the file) the
//         same dispatch and result as `gemv`, X passed between lanes by subgroupShuffle instead
//         of through workgroup memory.

struct Params {
    n: u32,
    i: u32,
    o: u32,
    flags: u32,
    x_off: u32,
    w_off: u32,
    b_off: u32,
    y_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(2) var<storage, read> x: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

// W's entry i (the f32 path).
fn wload(i: u32) -> f32 {
    return weights[i];
}

var<workgroup> xs: array<array<f32, 16>, 16>;
var<workgroup> ws: array<array<f32, 16>, 16>;

const GELU_K: f32 = 0.7978845608028654;

fn act(v: f32, kind: u32) -> f32 {
    if (kind == 1u) {
        let u = GELU_K * (v + 0.044715 * v * v * v);
        // tanh(u) = 1 − 2 / (e^{2u} + 1), clamped so e^{2u} stays finite.
        let e = exp(2.0 * clamp(u, -15.0, 15.0));
        return 0.5 * v * (1.0 + (1.0 - 2.0 / (e + 1.0)));
    }
    if (kind == 2u) {
        return v / (1.0 + exp(-clamp(v, -80.0, 80.0)));
    }
    return v;
}

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let row = wg.y * 16u + lid.y;
    let col = wg.x * 16u + lid.x;
    var acc = 0.0;
    let tiles = (p.i + 15u) / 16u;
    for (var t = 0u; t < tiles; t = t + 1u) {
        let xi = t * 16u + lid.x;
        if (row < p.n && xi < p.i) {
            xs[lid.y][lid.x] = x[p.x_off + row * p.i + xi];
        } else {
            xs[lid.y][lid.x] = 0.0;
        }
        let wi = t * 16u + lid.y;
        if (col < p.o && wi < p.i) {
            ws[lid.y][lid.x] = wload(p.w_off + wi * p.o + col);
        } else {
            ws[lid.y][lid.x] = 0.0;
        }
        workgroupBarrier();
        for (var s = 0u; s < 16u; s = s + 1u) {
            acc = acc + xs[lid.y][s] * ws[s][lid.x];
        }
        workgroupBarrier();
    }
    if (row >= p.n || col >= p.o) {
        return;
    }
    if ((p.flags & 1u) != 0u) {
        acc = acc + weights[p.b_off + col];
    }
    acc = act(acc, (p.flags >> 1u) & 3u);
    let at = p.y_off + row * p.o + col;
    if ((p.flags & 8u) != 0u) {
        y[at] = y[at] + acc;
    } else {
        y[at] = acc;
    }
}

var<workgroup> xg: array<array<f32, 64>, 32>;

@compute @workgroup_size(64)
fn gemv(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let col = wg.x * 64u + lid.x;
    let r0 = wg.y * 32u;
    let rows = min(32u, p.n - r0);
    var acc: array<f32, 32>;
    for (var r = 0u; r < 32u; r = r + 1u) {
        acc[r] = 0.0;
    }
    let chunks = (p.i + 63u) / 64u;
    for (var c = 0u; c < chunks; c = c + 1u) {
        let i0 = c * 64u;
        let xi = i0 + lid.x;
        for (var r = 0u; r < 32u; r = r + 1u) {
            if (r < rows && xi < p.i) {
                xg[r][lid.x] = x[p.x_off + (r0 + r) * p.i + xi];
            } else {
                xg[r][lid.x] = 0.0;
            }
        }
        workgroupBarrier();
        if (col < p.o) {
            let len = min(64u, p.i - i0);
            for (var j = 0u; j < len; j = j + 1u) {
                let w = wload(p.w_off + (i0 + j) * p.o + col);
                for (var r = 0u; r < rows; r = r + 1u) {
                    acc[r] = acc[r] + xg[r][j] * w;
                }
            }
        }
        workgroupBarrier();
    }
    if (col >= p.o) {
        return;
    }
    var bias = 0.0;
    if ((p.flags & 1u) != 0u) {
        bias = weights[p.b_off + col];
    }
    for (var r = 0u; r < rows; r = r + 1u) {
        let v = act(acc[r] + bias, (p.flags >> 1u) & 3u);
        let at = p.y_off + (r0 + r) * p.o + col;
        if ((p.flags & 8u) != 0u) {
            y[at] = y[at] + v;
        } else {
            y[at] = v;
        }
    }
}

// The f16-storage variant's loader (the wrapper substitutes it, with its binding, for `wload`
// above):
// F16-BEGIN
// @group(0) @binding(4) var<storage, read> wh: array<u32>;
// fn wload(i: u32) -> f32 {
//     let pair = unpack2x16float(wh[i >> 1u]);
//     return select(pair.x, pair.y, (i & 1u) == 1u);
// }
// F16-END

// The subgroup variant's small-batch entry (`gpu::denoiser::linear_source` appends it, for a
// device with `Features::SUBGROUP`): `gemv` without workgroup memory or barriers. Each lane
// loads X for its own input column of the chunk (a subgroup-wide chunk of the i dimension, in
// registers: 32 rows), and the rows' inputs reach every lane by subgroupShuffle; W is still
// streamed once, 64 consecutive entries of a row per workgroup. The sums run over i in the
// same order as `gemv`. Every lane stays to the end (the shuffles need the whole subgroup);
// lanes past o only skip their loads and stores.
// SUBGROUP-BEGIN
// @compute @workgroup_size(64)
// fn gemv_subgroup(
//     @builtin(workgroup_id) wg: vec3<u32>,
//     @builtin(local_invocation_id) lid: vec3<u32>,
//     @builtin(subgroup_invocation_id) lane: u32,
//     @builtin(subgroup_size) sg: u32,
// ) {
//     let col = wg.x * 64u + lid.x;
//     let r0 = wg.y * 32u;
//     let rows = min(32u, p.n - r0);
//     let width = min(sg, 64u);
//     var acc: array<f32, 32>;
//     var xr: array<f32, 32>;
//     for (var r = 0u; r < 32u; r = r + 1u) {
//         acc[r] = 0.0;
//     }
//     for (var i0 = 0u; i0 < p.i; i0 = i0 + width) {
//         let xi = i0 + lane;
//         for (var r = 0u; r < rows; r = r + 1u) {
//             xr[r] = 0.0;
//             if (xi < p.i) {
//                 xr[r] = x[p.x_off + (r0 + r) * p.i + xi];
//             }
//         }
//         let len = min(width, p.i - i0);
//         for (var j = 0u; j < len; j = j + 1u) {
//             var w = 0.0;
//             if (col < p.o) {
//                 w = wload(p.w_off + (i0 + j) * p.o + col);
//             }
//             for (var r = 0u; r < rows; r = r + 1u) {
//                 acc[r] = acc[r] + subgroupShuffle(xr[r], j) * w;
//             }
//         }
//     }
//     if (col >= p.o) {
//         return;
//     }
//     var bias = 0.0;
//     if ((p.flags & 1u) != 0u) {
//         bias = weights[p.b_off + col];
//     }
//     for (var r = 0u; r < rows; r = r + 1u) {
//         let v = act(acc[r] + bias, (p.flags >> 1u) & 3u);
//         let at = p.y_off + (r0 + r) * p.o + col;
//         if ((p.flags & 8u) != 0u) {
//             y[at] = y[at] + v;
//         } else {
//             y[at] = v;
//         }
//     }
// }
// SUBGROUP-END
