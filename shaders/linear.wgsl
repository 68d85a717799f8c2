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
// Dispatch: 16 × 16 workgroups over (ceil(o / 16), ceil(n / 16)); each invocation computes one
// output entry; the i dimension is walked in 16-wide tiles of X and W staged in workgroup memory.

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

// The f16-storage variant's loader (the wrapper substitutes it, with its binding, for `wload`
// above):
// F16-BEGIN
// @group(0) @binding(4) var<storage, read> wh: array<u32>;
// fn wload(i: u32) -> f32 {
//     let pair = unpack2x16float(wh[i >> 1u]);
//     return select(pair.x, pair.y, (i & 1u) == 1u);
// }
// F16-END
