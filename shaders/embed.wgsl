// embed.wgsl — the denoiser's embeddings and row-broadcast adds, f32. Entry points:
//
//   assemble    xin[(r·k + j)·6 + c] = x[(r·k + j)·3 + c] (c < 3), c0[((r / T)·k + j)·3 + c − 3]
//               — each coefficient's [x_t | Ĉ_0] input (n = B·T rows of k coefficients).
//   timestep    y[s·dim + i] = sin(t_s ω_i), y[s·dim + dim/2 + i] = cos(t_s ω_i),
//               ω_i = 10000^(−i/(dim/2)) — the sinusoidal timestep embedding.
//   add_rows    y[r·d + j] += src[src_off + ((r / div) % modulo)·d + j] — positional tables
//               (div 1, modulo T) and per-sample vectors (div T, modulo B).
//   add_action  y[s·d + j] += src[src_off + idx[s]·d + j] — the action embedding rows.
//   skip        y[i] += scal[i / per] · x[i] — the optional ε-skip, `per` = T·k·3.
//   pin_first   y[(i / d)·per + i % d] = 0 — an x₀ model's frame 0 (d = k·3 entries of each
//               sample's first frame, `per` = T·k·3).
//   x0_eps      y[i] = (x[i] − aux[2s] · y[i]) · aux[2s + 1], s = i / per — ε̂ from x̂₀ with
//               aux = (√ᾱ, 1/√(1−ᾱ)) per sample.
//   x0_skip     y[i] = aux[2s] · x[i] + y[i] / aux[2s + 1], s = i / per — the x₀ skip
//               x̂₀ = √ᾱ x_t + √(1−ᾱ) · network, from the same (√ᾱ, 1/√(1−ᾱ)) pairs.
//   band        y[s·per + f·d + j] = Σ_u aux[f·div + u] · src[s·per + u·d + j] — the band
//               projection (aux = P, div × div, div = T frames, d = k·3 entries a frame).
//
// Bindings (group 0), the same layout for every entry point:
//   0  params  uniform  Params
//   1  src     storage  array<f32>  (read; x for assemble / skip, the weights or an activation)
//   2  aux     storage  array<f32>  (read; c0 for assemble, t for timestep, skip / x0_eps scales)
//   3  idx     storage  array<u32>  (read; action indices for add_action)
//   4  y       storage  array<f32>  (read_write)
//
// Dispatch: one invocation per output entry, workgroups of 64 on a 2-D grid
// (groups_x × ceil(total / 64 / groups_x)).

struct Params {
    total: u32,     // output entries this dispatch writes
    d: u32,         // row width (d; dim for timestep; k for assemble)
    div: u32,       // T for assemble
    modulo: u32,
    src_off: u32,
    per: u32,
    groups_x: u32,
    _p0: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> aux: array<f32>;
@group(0) @binding(3) var<storage, read> idx: array<u32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

fn index(wg: vec3<u32>, li: u32) -> u32 {
    return (wg.y * p.groups_x + wg.x) * 64u + li;
}

@compute @workgroup_size(64)
fn assemble(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.total) {
        return;
    }
    let c = i % 6u;
    let rj = i / 6u;          // r·k + j
    let j = rj % p.d;
    let r = rj / p.d;
    if (c < 3u) {
        y[i] = src[rj * 3u + c];
    } else {
        y[i] = aux[((r / p.div) * p.d + j) * 3u + c - 3u];
    }
}

@compute @workgroup_size(64)
fn timestep(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.total) {
        return;
    }
    let half = p.d / 2u;
    let s = i / p.d;
    let c = i % p.d;
    let f = c % half;
    let w = exp(-9.210340371976184 * f32(f) / f32(half));
    let a = aux[s] * w;
    if (c < half) {
        y[i] = sin(a);
    } else {
        y[i] = cos(a);
    }
}

@compute @workgroup_size(64)
fn add_rows(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.total) {
        return;
    }
    let r = i / p.d;
    let j = i % p.d;
    y[i] = y[i] + src[p.src_off + ((r / p.div) % p.modulo) * p.d + j];
}

@compute @workgroup_size(64)
fn add_action(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.total) {
        return;
    }
    let s = i / p.d;
    let j = i % p.d;
    y[i] = y[i] + src[p.src_off + idx[s] * p.d + j];
}

@compute @workgroup_size(64)
fn skip(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.total) {
        return;
    }
    y[i] = y[i] + aux[i / p.per] * src[i];
}

@compute @workgroup_size(64)
fn pin_first(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.total) {
        return;
    }
    y[(i / p.d) * p.per + i % p.d] = 0.0;
}

@compute @workgroup_size(64)
fn x0_eps(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.total) {
        return;
    }
    let s = i / p.per;
    y[i] = (src[i] - aux[2u * s] * y[i]) * aux[2u * s + 1u];
}

@compute @workgroup_size(64)
fn band(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.total) {
        return;
    }
    let s = i / p.per;
    let f = (i % p.per) / p.d;
    let j = i % p.d;
    var acc = 0.0;
    for (var u = 0u; u < p.div; u = u + 1u) {
        acc = acc + aux[f * p.div + u] * src[s * p.per + u * p.d + j];
    }
    y[i] = acc;
}

@compute @workgroup_size(64)
fn x0_skip(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = index(wg, li);
    if (i >= p.total) {
        return;
    }
    let s = i / p.per;
    y[i] = aux[2u * s] * src[i] + y[i] / aux[2u * s + 1u];
}
