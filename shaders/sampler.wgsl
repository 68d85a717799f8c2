// sampler.wgsl — the reverse-diffusion update on the GPU, with the noise made here from the
// seed by the same counter-based generator as the CPU sampler (SplitMix64 output i is a pure
// function of (seed, i); the j-th Gaussian is Box–Muller on outputs 2j and 2j + 1), so GPU and
// CPU runs of one seed draw the same numbers (to f32 rounding).
//
//   init     x[i] = z(stream + i) — the starting noise.
//   update   ε = ε_u + g (ε_c − ε_u) (or ε_c when g = 1; ε_c = eps[i], ε_u = eps[len + i]),
//            x̂₀ = (x − √(1−ᾱ_t) ε) / √ᾱ_t, then
//            x ← ca · x̂₀ + cx · x + ce · ε + cz · z(stream + i)
//            — DDPM's posterior (ca = √ᾱ_{t−1} β_t/(1−ᾱ_t), cx = √(1−β_t)(1−ᾱ_{t−1})/(1−ᾱ_t),
//            ce = 0, cz = √β̃_t) or DDIM's step (ca = √ᾱ_prev, cx = 0, ce = √(1−ᾱ_prev−σ²),
//            cz = σ), the coefficients computed on the host in f64 per step.
//
// Bindings (group 0):
//   0  params  uniform  Params
//   1  eps     storage  array<f32>  (read; len, or 2·len with guidance: conditional first)
//   2  x       storage  array<f32>  (read_write; len: the state)
//
// Dispatch: one invocation per entry of x, workgroups of 64 on a 2-D grid
// (groups_x × ceil(len / 64 / groups_x)).

struct Params {
    len: u32,
    groups_x: u32,
    seed_lo: u32,
    seed_hi: u32,
    stream_lo: u32,     // index of the first Gaussian of this step in the stream (u64)
    stream_hi: u32,
    guided: u32,        // 1: eps holds [conditional; unconditional]
    noise: u32,         // 1: add cz · z
    guidance: f32,
    sqrt_ab: f32,       // √ᾱ_t
    sqrt_1mab: f32,     // √(1 − ᾱ_t)
    ca: f32,
    cx: f32,
    ce: f32,
    cz: f32,
    _p0: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> eps: array<f32>;
@group(0) @binding(2) var<storage, read_write> x: array<f32>;

// 64-bit unsigned arithmetic on (lo, hi) pairs.
fn add64(a: vec2<u32>, b: vec2<u32>) -> vec2<u32> {
    let lo = a.x + b.x;
    let carry = select(0u, 1u, lo < a.x);
    return vec2<u32>(lo, a.y + b.y + carry);
}

// The full 64-bit product of two u32.
fn mul32(a: u32, b: u32) -> vec2<u32> {
    let a0 = a & 0xffffu;
    let a1 = a >> 16u;
    let b0 = b & 0xffffu;
    let b1 = b >> 16u;
    let p00 = a0 * b0;
    let p01 = a0 * b1;
    let p10 = a1 * b0;
    let p11 = a1 * b1;
    let mid = (p00 >> 16u) + (p01 & 0xffffu) + (p10 & 0xffffu);
    let lo = (p00 & 0xffffu) | (mid << 16u);
    let hi = p11 + (p01 >> 16u) + (p10 >> 16u) + (mid >> 16u);
    return vec2<u32>(lo, hi);
}

// The low 64 bits of a · b.
fn mul64(a: vec2<u32>, b: vec2<u32>) -> vec2<u32> {
    let ll = mul32(a.x, b.x);
    return vec2<u32>(ll.x, ll.y + a.x * b.y + a.y * b.x);
}

fn xorshr(z: vec2<u32>, s: u32) -> vec2<u32> {
    // z ^ (z >> s), 0 < s < 32.
    let lo = (z.x >> s) | (z.y << (32u - s));
    let hi = z.y >> s;
    return vec2<u32>(z.x ^ lo, z.y ^ hi);
}

// SplitMix64 output i (src/util/rng.rs: SplitMix64::at).
fn splitmix(i: vec2<u32>) -> vec2<u32> {
    let gamma = vec2<u32>(0x7f4a7c15u, 0x9e3779b9u);
    var z = add64(vec2<u32>(p.seed_lo, p.seed_hi), mul64(add64(i, vec2<u32>(1u, 0u)), gamma));
    z = mul64(xorshr(z, 30u), vec2<u32>(0x1ce4e5b9u, 0xbf58476du));
    z = mul64(xorshr(z, 27u), vec2<u32>(0x133111ebu, 0x94d049bbu));
    return xorshr(z, 31u);
}

// Uniform in [0, 1) from the top 24 bits (the CPU uses the top 53).
fn unit(i: vec2<u32>) -> f32 {
    return f32(splitmix(i).y >> 8u) * (1.0 / 16777216.0);
}

// The j-th standard normal of the stream: Box–Muller on outputs 2j, 2j + 1 (Rng::gaussian).
fn gaussian(j: vec2<u32>) -> f32 {
    let i0 = vec2<u32>(j.x << 1u, (j.y << 1u) | (j.x >> 31u));
    let u1 = 1.0 - unit(i0);
    let u2 = unit(add64(i0, vec2<u32>(1u, 0u)));
    return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}

fn index(wg: vec3<u32>, li: u32) -> u32 {
    return (wg.y * p.groups_x + wg.x) * 64u + li;
}

@compute @workgroup_size(64)
fn init(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.len) {
        return;
    }
    x[i] = gaussian(add64(vec2<u32>(p.stream_lo, p.stream_hi), vec2<u32>(i, 0u)));
}

@compute @workgroup_size(64)
fn update(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.len) {
        return;
    }
    var e = eps[i];
    if (p.guided == 1u) {
        let u = eps[p.len + i];
        e = u + p.guidance * (e - u);
    }
    let xt = x[i];
    let x0 = (xt - p.sqrt_1mab * e) / p.sqrt_ab;
    var next = p.ca * x0 + p.cx * xt + p.ce * e;
    if (p.noise == 1u) {
        next = next + p.cz * gaussian(add64(vec2<u32>(p.stream_lo, p.stream_hi), vec2<u32>(i, 0u)));
    }
    x[i] = next;
}
