//! The denoiser's forward pass in WGSL (`shaders/linear.wgsl`, `layernorm.wgsl`,
//! `attention.wgsl`, `embed.wgsl`): the same computation as [`Layout::forward`] (the f64 CPU
//! reference), in f32, recorded as one command buffer.
//!
//! The parameters are uploaded once into one storage buffer with the layout's own offsets
//! ([`GpuDenoiser::new`]); a forward for batch `B` allocates its activations
//! ([`Activations`], reusable across calls of the same batch) and records every dispatch into
//! the caller's encoder ([`GpuDenoiser::record_forward`]), so a sampler can chain many steps
//! with no readback. [`GpuDenoiser::forward`] is the convenience that uploads inputs, submits
//! and reads `ε̂` back.
//!
//! Dispatch plan per block (n = B·T rows of d = k·coef_dim): LayerNorm → q, k, v linears →
//! fused attention → output linear accumulated into the residual; the same for the
//! cross-attention to the k shape tokens; LayerNorm → fc linear with GELU → proj linear
//! accumulated. Before the blocks: the input assembly, the per-coefficient input projection,
//! positional rows, the timestep embedding and its two linears (SiLU fused), the action rows,
//! the per-sample add, the shape-token projection and its positional rows.

use crate::denoiser::model::{Inputs, Layout, Lin, Norm, Prediction};

use super::{Gpu, GpuError};

const LINEAR: &str = include_str!("../../shaders/linear.wgsl");
const LAYERNORM: &str = include_str!("../../shaders/layernorm.wgsl");
const LAYERNORM_SUBGROUP: &str = include_str!("../../shaders/layernorm_subgroup.wgsl");
const ATTENTION: &str = include_str!("../../shaders/attention.wgsl");
const ATTENTION_SUBGROUP: &str = include_str!("../../shaders/attention_subgroup.wgsl");
const EMBED: &str = include_str!("../../shaders/embed.wgsl");

/// How the linears' weight matrices are stored on the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightStorage {
    /// f32, as the CPU reference computes (rounded from f64).
    F32,
    /// IEEE half floats packed two to a `u32`, unpacked in the kernel (`unpack2x16float`, core
    /// WGSL: every device has it): half the bytes of the matrices read per step; arithmetic
    /// stays f32. Exact for a model stored in f16 (`train --f16`).
    F16,
}

/// The model's parameters on the device, with its layout.
pub struct GpuDenoiser {
    pub layout: Layout,
    pub storage: WeightStorage,
    /// LayerNorms use `layernorm_subgroup.wgsl`, attention `attention_subgroup.wgsl` and the
    /// small-batch linears `linear.wgsl`'s `gemv_subgroup` entry.
    pub subgroups: bool,
    /// Linears of at most this many rows run `linear.wgsl`'s `gemv` entry (W read once per 32
    /// rows) instead of the tiled `main` (W read once per 16 rows, a 16 × 16 tile per
    /// workgroup); default [`GEMV_ROWS`], 0 turns it off.
    pub gemv_rows: usize,
    weights: wgpu::Buffer,
    /// The parameters as packed halves (F16 storage only).
    half: Option<wgpu::Buffer>,
    /// The band projection `T × T` of a band-limited x₀ model (`Config::band_limit`).
    band: Option<wgpu::Buffer>,
}

/// The default [`GpuDenoiser::gemv_rows`]: one `gemv` workgroup row covers 32 rows, so up to
/// 32 rows W is read exactly once.
pub const GEMV_ROWS: usize = 32;

/// The source of `linear.wgsl`'s variant for `storage` and `subgroups`, with its pipeline name.
/// The f16-storage variant swaps its `wload` for the one in the file's `F16-BEGIN … F16-END`
/// comment block; the subgroup variant appends the `gemv_subgroup` entry of its
/// `SUBGROUP-BEGIN … SUBGROUP-END` block (so the shared declarations live once, in the file,
/// and a device without subgroups never compiles that entry). Each is built once.
pub fn linear_source(storage: WeightStorage, subgroups: bool) -> (&'static str, &'static str) {
    static SRC: [std::sync::OnceLock<String>; 4] = [const { std::sync::OnceLock::new() }; 4];
    let slot = (storage == WeightStorage::F16) as usize * 2 + subgroups as usize;
    let name = [
        "linear",
        "linear_subgroup",
        "linear_f16",
        "linear_f16_subgroup",
    ][slot];
    let src = SRC[slot].get_or_init(|| {
        let mut src = LINEAR.to_string();
        if storage == WeightStorage::F16 {
            src = super::variant_source(
                "linear.wgsl",
                &src,
                "fn wload(i: u32) -> f32 {\n    return weights[i];\n}",
                "F16",
            );
        }
        if subgroups {
            src = super::variant_source("linear.wgsl", &src, "", "SUBGROUP");
        }
        src
    });
    (name, src)
}

/// The f16-storage variant of `linear.wgsl` (see [`linear_source`]).
pub fn linear_f16_source() -> &'static str {
    linear_source(WeightStorage::F16, false).1
}

/// The activation buffers of one batch size.
pub struct Activations {
    pub batch: usize,
    /// Inputs: `x` `[B, T, k, 3]`, `c0` `[B, 1 + H, k, 3]` (the first frame and its history), `t` `[B]`, `action` `[B]` (u32),
    /// `feature` `[B, k, C]`, `skip` `[B]` (`[2B]`: the (√ᾱ, 1/√(1−ᾱ)) pairs of
    /// [`GpuDenoiser::x0_to_eps`] for an x₀ model).
    pub x: wgpu::Buffer,
    pub c0: wgpu::Buffer,
    pub t: wgpu::Buffer,
    pub action: wgpu::Buffer,
    pub feature: wgpu::Buffer,
    pub skip: wgpu::Buffer,
    /// Output `ε̂` (x̂₀ for an x₀ model) `[B, T, k, 3]`.
    pub out: wgpu::Buffer,
    xin: wgpu::Buffer,
    h: wgpu::Buffer,
    ln: wgpu::Buffer,
    q: wgpu::Buffer,
    k: wgpu::Buffer,
    v: wgpu::Buffer,
    att: wgpu::Buffer,
    fc: wgpu::Buffer,
    tsin: wgpu::Buffer,
    t1: wgpu::Buffer,
    cond: wgpu::Buffer,
    feat: wgpu::Buffer,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct LinearParams {
    n: u32,
    i: u32,
    o: u32,
    flags: u32,
    x_off: u32,
    w_off: u32,
    b_off: u32,
    y_off: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params8([u32; 8]);

/// A linear's epilogue.
#[derive(Clone, Copy)]
enum Act {
    None = 0,
    Gelu = 1,
    Silu = 2,
}

const BIAS: u32 = 1;
const ACCUMULATE: u32 = 8;

impl GpuDenoiser {
    /// Uploads `params` (the flat layout of `layout`) as f32.
    pub fn new(gpu: &Gpu, layout: &Layout, params: &[f64]) -> Result<GpuDenoiser, GpuError> {
        Self::with_storage(gpu, layout, params, WeightStorage::F32)
    }

    /// Uploads `params` with the linears' matrices stored as `storage` says, using the subgroup
    /// variants where a hardware device has subgroups. (On lavapipe, whose subgroups are its
    /// 8-wide SIMD emulated, the plain kernels were faster: batch 1, DDIM 10, 46–49 ms/step
    /// against 67–84.)
    pub fn with_storage(
        gpu: &Gpu,
        layout: &Layout,
        params: &[f64],
        storage: WeightStorage,
    ) -> Result<GpuDenoiser, GpuError> {
        Self::with_variants(gpu, layout, params, storage, gpu.subgroups && !gpu.software)
    }

    /// As [`with_storage`](Self::with_storage), choosing the subgroup variants explicitly (an
    /// error on a device without subgroups).
    pub fn with_variants(
        gpu: &Gpu,
        layout: &Layout,
        params: &[f64],
        storage: WeightStorage,
        subgroups: bool,
    ) -> Result<GpuDenoiser, GpuError> {
        if subgroups && !gpu.subgroups {
            return Err(GpuError::Kernel {
                kernel: "layernorm_subgroup",
                reason: format!("{} has no subgroup operations", gpu.adapter),
            });
        }
        if params.len() != layout.len {
            return Err(GpuError::Shape {
                op: "denoiser",
                detail: format!("{} parameters for a layout of {}", params.len(), layout.len),
            });
        }
        let c = &layout.config;
        if c.frames > 64 || c.k > 64 {
            return Err(GpuError::Shape {
                op: "attention",
                detail: format!(
                    "T = {} and k = {}: the attention kernel takes at most 64 keys",
                    c.frames, c.k
                ),
            });
        }
        let w: Vec<f32> = params.iter().map(|&x| x as f32).collect();
        // Compile every pipeline now, so a broken kernel fails here with its name.
        for (name, src, entry) in PIPELINES {
            gpu.pipeline_entry(name, src, entry)?;
        }
        let half = match storage {
            WeightStorage::F32 => None,
            WeightStorage::F16 => {
                let (name, src) = linear_source(storage, false);
                gpu.pipeline_entry(name, src, "main")?;
                gpu.pipeline_entry(name, src, "gemv")?;
                let mut packed: Vec<u32> = params
                    .chunks(2)
                    .map(|c| {
                        let lo = half::f16::from_f64(c[0]).to_bits() as u32;
                        let hi = c
                            .get(1)
                            .map(|&x| half::f16::from_f64(x).to_bits() as u32)
                            .unwrap_or(0);
                        lo | (hi << 16)
                    })
                    .collect();
                packed.push(0);
                Some(gpu.upload("denoiser.weights_f16", &packed))
            }
        };
        if subgroups {
            gpu.pipeline_entry("layernorm_subgroup", LAYERNORM_SUBGROUP, "main")?;
            gpu.pipeline_entry("attention_subgroup", ATTENTION_SUBGROUP, "main")?;
            let (name, src) = linear_source(storage, true);
            gpu.pipeline_entry(name, src, "gemv_subgroup")?;
        }
        let band = (c.band_limit > 0).then(|| {
            let p: Vec<f32> = crate::denoiser::model::band_projection(c.frames, c.band_limit)
                .iter()
                .map(|&v| v as f32)
                .collect();
            gpu.upload("denoiser.band", &p)
        });
        Ok(GpuDenoiser {
            layout: layout.clone(),
            storage,
            subgroups,
            gemv_rows: GEMV_ROWS,
            weights: gpu.upload("denoiser.weights", &w),
            half,
            band,
        })
    }

    /// Activation buffers for batch `b`.
    pub fn activations(&self, gpu: &Gpu, b: usize) -> Activations {
        let c = &self.layout.config;
        let (k, t, d) = (c.k, c.frames, c.width());
        let n = b * t;
        let f = |label: &str, len: usize| gpu.zeros_f32(label, len);
        Activations {
            batch: b,
            x: f("den.x", n * k * 3),
            c0: f("den.c0", b * c.condition_width()),
            t: f("den.t", b),
            action: f("den.action", b),
            feature: f("den.feature", b * k * c.feature_dim.max(1)),
            skip: f("den.skip", 2 * b),
            out: f("den.out", n * k * 3),
            xin: f("den.xin", n * k * 6),
            h: f("den.h", n * d),
            ln: f("den.ln", n * d),
            q: f("den.q", n * d),
            k: f("den.k", n.max(b * k) * d),
            v: f("den.v", n.max(b * k) * d),
            att: f("den.att", n * d),
            fc: f("den.fc", n * c.mlp_ratio * d),
            tsin: f("den.tsin", b * d),
            t1: f("den.t1", b * d),
            cond: f("den.cond", b * d),
            feat: f("den.feat", b * k * d),
        }
    }

    /// Writes the inputs of one forward into `a` (f32; actions as u32).
    pub fn write_inputs(
        &self,
        gpu: &Gpu,
        a: &Activations,
        inp: &Inputs<'_>,
    ) -> Result<(), GpuError> {
        let c = &self.layout.config;
        let (k, t, b) = (c.k, c.frames, a.batch);
        let bad = |d: String| {
            Err(GpuError::Shape {
                op: "denoiser",
                detail: d,
            })
        };
        if inp.x.len() != b * t * k * 3
            || inp.c0.len() != b * c.condition_width()
            || inp.t.len() != b
            || inp.action.len() != b
        {
            return bad(format!(
                "batch {b}: x {}, c0 {}, t {}, action {} (expected {}, {}, {b}, {b})",
                inp.x.len(),
                inp.c0.len(),
                inp.t.len(),
                inp.action.len(),
                b * t * k * 3,
                b * c.condition_width()
            ));
        }
        if self.layout.feature.is_some() && inp.feature.len() != b * k * c.feature_dim {
            return bad(format!(
                "feature has {} values, expected B·k·C = {}",
                inp.feature.len(),
                b * k * c.feature_dim
            ));
        }
        if !inp.skip.is_empty() && inp.skip.len() != b {
            return bad(format!("skip has {} values, expected {b}", inp.skip.len()));
        }
        if c.x0_skip && (inp.skip.len() != b || inp.out_scale.len() != b) {
            return bad(format!(
                "an x₀-skip model needs skip and out_scale of {b} values, got {} and {}",
                inp.skip.len(),
                inp.out_scale.len()
            ));
        }
        if let Some(&ac) = inp.action.iter().find(|&&x| x > c.actions) {
            return bad(format!(
                "action index {ac} > {} (the \"no action\" row)",
                c.actions
            ));
        }
        let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        gpu.queue
            .write_buffer(&a.x, 0, bytemuck::cast_slice(&f32s(inp.x)));
        gpu.queue
            .write_buffer(&a.c0, 0, bytemuck::cast_slice(&f32s(inp.c0)));
        gpu.queue
            .write_buffer(&a.t, 0, bytemuck::cast_slice(&f32s(inp.t)));
        let acts: Vec<u32> = inp.action.iter().map(|&x| x as u32).collect();
        gpu.queue
            .write_buffer(&a.action, 0, bytemuck::cast_slice(&acts));
        if self.layout.feature.is_some() {
            gpu.queue
                .write_buffer(&a.feature, 0, bytemuck::cast_slice(&f32s(inp.feature)));
        }
        if c.x0_skip {
            // The (√ᾱ, 1/√(1−ᾱ)) pairs the sampler keeps there for an x₀ model.
            let pairs: Vec<f32> = inp
                .skip
                .iter()
                .zip(inp.out_scale)
                .flat_map(|(&s, &o)| [s as f32, (1.0 / o) as f32])
                .collect();
            gpu.queue
                .write_buffer(&a.skip, 0, bytemuck::cast_slice(&pairs));
        } else if !inp.skip.is_empty() {
            gpu.queue
                .write_buffer(&a.skip, 0, bytemuck::cast_slice(&f32s(inp.skip)));
        }
        Ok(())
    }

    /// Records one forward pass over the inputs in `a` into `enc`; `ε̂` lands in `a.out`.
    /// `skip`: whether `a.skip` holds the ε-skip coefficients to add. (A caller running many
    /// forwards over the same buffers builds the [`ForwardPlan`] once and replays it.)
    pub fn record_forward(
        &self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        a: &Activations,
        skip: bool,
    ) -> Result<(), GpuError> {
        self.plan(gpu, a, skip)?.record(enc);
        Ok(())
    }

    /// Every dispatch of one forward over the buffers of `a`, with their parameters pooled in
    /// one uniform buffer (a 256-byte slot each) and their bind groups made once.
    pub fn plan(&self, gpu: &Gpu, a: &Activations, skip: bool) -> Result<ForwardPlan, GpuError> {
        let mut plan: Vec<Planned<'_>> = Vec::new();
        let enc = &mut plan;
        let l = &self.layout;
        let c = &l.config;
        let (k, t, d, b) = (c.k, c.frames, c.width(), a.batch);
        let (heads, hd) = (c.heads, d / c.heads);
        let n = b * t;
        let w = &self.weights;
        // Input: [x_t | Ĉ_0] per coefficient, projected 6 → coef_dim, rows of d per frame (x_t
        // alone, 3 → coef_dim, when Ĉ_0 is a per-sample condition).
        if c.first_frame_condition {
            self.linear(gpu, enc, &l.input, n * k, &a.x, &a.h, Act::None, false)?;
        } else {
            self.embed(
                gpu,
                enc,
                "assemble",
                [(n * k * 6) as u32, k as u32, t as u32, 1, 0, 0],
                &a.x,
                &a.c0,
                &a.action,
                &a.xin,
            )?;
            self.linear(gpu, enc, &l.input, n * k, &a.xin, &a.h, Act::None, false)?;
        }
        self.embed(
            gpu,
            enc,
            "add_rows",
            [(n * d) as u32, d as u32, 1, t as u32, l.pos as u32, 0],
            w,
            &a.t,
            &a.action,
            &a.h,
        )?;
        // Conditioning vector per sample: MLP(sinusoid(t)) + action row.
        self.embed(
            gpu,
            enc,
            "timestep",
            [(b * d) as u32, d as u32, 1, 1, 0, 0],
            w,
            &a.t,
            &a.action,
            &a.tsin,
        )?;
        self.linear(gpu, enc, &l.time1, b, &a.tsin, &a.t1, Act::Silu, false)?;
        self.linear(gpu, enc, &l.time2, b, &a.t1, &a.cond, Act::None, false)?;
        self.embed(
            gpu,
            enc,
            "add_action",
            [(b * d) as u32, d as u32, 1, 1, l.action as u32, 0],
            w,
            &a.t,
            &a.action,
            &a.cond,
        )?;
        if let Some(ff) = &l.first_frame {
            self.linear(gpu, enc, ff, b, &a.c0, &a.cond, Act::None, true)?;
        }
        self.embed(
            gpu,
            enc,
            "add_rows",
            [(n * d) as u32, d as u32, t as u32, b as u32, 0, 0],
            &a.cond,
            &a.t,
            &a.action,
            &a.h,
        )?;
        // Shape tokens.
        if let Some((lin, fpos)) = &l.feature {
            self.linear(gpu, enc, lin, b * k, &a.feature, &a.feat, Act::None, false)?;
            self.embed(
                gpu,
                enc,
                "add_rows",
                [(b * k * d) as u32, d as u32, 1, k as u32, *fpos as u32, 0],
                w,
                &a.t,
                &a.action,
                &a.feat,
            )?;
        }
        for blk in &l.blocks {
            self.layernorm(gpu, enc, &blk.ln1, n, d, &a.h, &a.ln)?;
            self.linear(gpu, enc, &blk.q, n, &a.ln, &a.q, Act::None, false)?;
            self.linear(gpu, enc, &blk.k, n, &a.ln, &a.k, Act::None, false)?;
            self.linear(gpu, enc, &blk.v, n, &a.ln, &a.v, Act::None, false)?;
            self.attention(gpu, enc, b, t, t, heads, hd, a)?;
            self.linear(gpu, enc, &blk.o, n, &a.att, &a.h, Act::None, true)?;
            if let Some(cr) = &blk.cross {
                self.layernorm(gpu, enc, &cr.ln, n, d, &a.h, &a.ln)?;
                self.linear(gpu, enc, &cr.q, n, &a.ln, &a.q, Act::None, false)?;
                self.linear(gpu, enc, &cr.k, b * k, &a.feat, &a.k, Act::None, false)?;
                self.linear(gpu, enc, &cr.v, b * k, &a.feat, &a.v, Act::None, false)?;
                self.attention(gpu, enc, b, t, k, heads, hd, a)?;
                self.linear(gpu, enc, &cr.o, n, &a.att, &a.h, Act::None, true)?;
            }
            self.layernorm(gpu, enc, &blk.ln3, n, d, &a.h, &a.ln)?;
            self.linear(gpu, enc, &blk.fc, n, &a.ln, &a.fc, Act::Gelu, false)?;
            self.linear(gpu, enc, &blk.proj, n, &a.fc, &a.h, Act::None, true)?;
        }
        self.layernorm(gpu, enc, &l.lnf, n, d, &a.h, &a.ln)?;
        // A band-limited model's output goes through `xin` (free after the input projection)
        // and is projected into `out`.
        let pre = if self.band.is_some() { &a.xin } else { &a.out };
        self.linear(gpu, enc, &l.output, n, &a.ln, pre, Act::None, false)?;
        if c.x0_skip {
            self.embed(
                gpu,
                enc,
                "x0_skip",
                [(n * k * 3) as u32, 1, 1, 1, 0, (t * k * 3) as u32],
                &a.x,
                &a.skip,
                &a.action,
                pre,
            )?;
        }
        if let Some(band) = &self.band {
            self.embed(
                gpu,
                enc,
                "band",
                [
                    (n * k * 3) as u32,
                    (k * 3) as u32,
                    t as u32,
                    1,
                    0,
                    (t * k * 3) as u32,
                ],
                pre,
                band,
                &a.action,
                &a.out,
            )?;
        }
        if c.prediction == Prediction::X0 {
            self.embed(
                gpu,
                enc,
                "pin_first",
                [
                    (b * k * 3) as u32,
                    (k * 3) as u32,
                    1,
                    1,
                    0,
                    (t * k * 3) as u32,
                ],
                &a.x,
                &a.skip,
                &a.action,
                &a.out,
            )?;
        }
        if skip {
            self.embed(
                gpu,
                enc,
                "skip",
                [(n * k * 3) as u32, 1, 1, 1, 0, (t * k * 3) as u32],
                &a.x,
                &a.skip,
                &a.action,
                &a.out,
            )?;
        }
        Ok(ForwardPlan::build(gpu, plan))
    }

    /// For an x₀ model: the dispatch that turns the forward's x̂₀ in `a.out` into
    /// `ε̂ = (x_t − √ᾱ x̂₀)/√(1−ᾱ)` in place, with `a.skip` holding the (√ᾱ, 1/√(1−ᾱ)) pair of
    /// each sample (as [`crate::denoiser::diffusion::eps_from_x0`] on the CPU).
    pub fn x0_to_eps(&self, gpu: &Gpu, a: &Activations) -> Result<ForwardPlan, GpuError> {
        let c = &self.layout.config;
        let per = c.frames * c.k * 3;
        let mut plan = Vec::new();
        self.embed(
            gpu,
            &mut plan,
            "x0_eps",
            [(a.batch * per) as u32, 1, 1, 1, 0, per as u32],
            &a.x,
            &a.skip,
            &a.action,
            &a.out,
        )?;
        Ok(ForwardPlan::build(gpu, plan))
    }

    /// One forward: uploads the inputs, runs, reads `ε̂` back (`[B, T, k, 3]`, f32; x̂₀ for
    /// an x₀ model, as the CPU's [`Layout::forward`]).
    pub fn forward(&self, gpu: &Gpu, inp: &Inputs<'_>) -> Result<Vec<f32>, GpuError> {
        let a = self.activations(gpu, inp.t.len());
        self.write_inputs(gpu, &a, inp)?;
        let mut enc = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("denoiser"),
            });
        self.record_forward(
            gpu,
            &mut enc,
            &a,
            self.layout.config.eps_skip && !inp.skip.is_empty(),
        )?;
        gpu.queue.submit([enc.finish()]);
        let c = &self.layout.config;
        gpu.read_f32("denoiser.out", &a.out, a.batch * c.frames * c.k * 3)
    }

    fn linear<'b>(
        &'b self,
        gpu: &Gpu,
        enc: &mut Vec<Planned<'b>>,
        lin: &Lin,
        n: usize,
        x: &'b wgpu::Buffer,
        y: &'b wgpu::Buffer,
        act: Act,
        accumulate: bool,
    ) -> Result<(), GpuError> {
        let gemv = n <= self.gemv_rows;
        // Small batches: the gemv entry, its subgroup form where the variants are on.
        let (entry, label) = match (gemv, self.subgroups) {
            (false, _) => ("main", "linear"),
            (true, false) => ("gemv", "linear_gemv"),
            (true, true) => ("gemv_subgroup", "linear_gemv_subgroup"),
        };
        let (name, src) = linear_source(self.storage, gemv && self.subgroups);
        let pipe = gpu.pipeline_entry(name, src, entry)?;
        let flags = BIAS | ((act as u32) << 1) | if accumulate { ACCUMULATE } else { 0 };
        let p = LinearParams {
            n: n as u32,
            i: lin.i as u32,
            o: lin.o as u32,
            flags,
            x_off: 0,
            w_off: lin.off as u32,
            b_off: (lin.off + lin.i * lin.o) as u32,
            y_off: 0,
        };
        let groups = if gemv {
            (lin.o.div_ceil(64) as u32, n.div_ceil(32) as u32)
        } else {
            (lin.o.div_ceil(16) as u32, n.div_ceil(16) as u32)
        };
        if groups.1 > 65_535 {
            return Err(GpuError::Shape {
                op: "linear",
                detail: format!("{n} rows: at most 1,048,560 per dispatch"),
            });
        }
        let mut buffers = vec![(1, &self.weights), (2, x), (3, y)];
        if let Some(h) = &self.half {
            buffers.push((4, h));
        }
        enc.push(Planned {
            label,
            pipe,
            params: bytemuck::bytes_of(&p).to_vec(),
            buffers,
            groups,
        });
        Ok(())
    }

    fn layernorm<'b>(
        &'b self,
        gpu: &Gpu,
        enc: &mut Vec<Planned<'b>>,
        norm: &Norm,
        n: usize,
        c: usize,
        x: &'b wgpu::Buffer,
        y: &'b wgpu::Buffer,
    ) -> Result<(), GpuError> {
        let pipe = if self.subgroups {
            gpu.pipeline_entry("layernorm_subgroup", LAYERNORM_SUBGROUP, "main")?
        } else {
            gpu.pipeline_entry("layernorm", LAYERNORM, "main")?
        };
        let mut row0 = 0;
        while row0 < n {
            let rows = (n - row0).min(65_535);
            let params = Params8([
                n as u32,
                c as u32,
                norm.off as u32,
                (norm.off + norm.c) as u32,
                row0 as u32,
                0,
                0,
                0,
            ]);
            enc.push(Planned {
                label: "layernorm",
                pipe: pipe.clone(),
                params: bytemuck::bytes_of(&params).to_vec(),
                buffers: vec![(1, &self.weights), (2, x), (3, y)],
                groups: (rows as u32, 1),
            });
            row0 += rows;
        }
        Ok(())
    }

    fn attention<'b>(
        &'b self,
        gpu: &Gpu,
        enc: &mut Vec<Planned<'b>>,
        b: usize,
        tq: usize,
        tk: usize,
        heads: usize,
        hd: usize,
        a: &'b Activations,
    ) -> Result<(), GpuError> {
        let rows = b * heads * tq;
        if self.subgroups {
            if tk > 64 {
                return Err(GpuError::Shape {
                    op: "attention_subgroup",
                    detail: format!("{tk} keys (at most 64)"),
                });
            }
            let pipe = gpu.pipeline_entry("attention_subgroup", ATTENTION_SUBGROUP, "main")?;
            let mut row0 = 0;
            while row0 < rows {
                let n = (rows - row0).min(65_535);
                let params = Params8([
                    b as u32,
                    tq as u32,
                    tk as u32,
                    heads as u32,
                    hd as u32,
                    row0 as u32,
                    0,
                    0,
                ]);
                enc.push(Planned {
                    label: "attention_subgroup",
                    pipe: pipe.clone(),
                    params: bytemuck::bytes_of(&params).to_vec(),
                    buffers: vec![(1, &a.q), (2, &a.k), (3, &a.v), (4, &a.att)],
                    groups: (n as u32, 1),
                });
                row0 += n;
            }
            return Ok(());
        }
        let pipe = gpu.pipeline_entry("attention", ATTENTION, "main")?;
        let groups = rows.div_ceil(64);
        if groups > 65_535 || tk > 64 {
            return Err(GpuError::Shape {
                op: "attention",
                detail: format!("{rows} query rows (at most 4,194,240) and {tk} keys (at most 64)"),
            });
        }
        let params = Params8([
            b as u32,
            tq as u32,
            tk as u32,
            heads as u32,
            hd as u32,
            0,
            0,
            0,
        ]);
        enc.push(Planned {
            label: "attention",
            pipe,
            params: bytemuck::bytes_of(&params).to_vec(),
            buffers: vec![(1, &a.q), (2, &a.k), (3, &a.v), (4, &a.att)],
            groups: (groups as u32, 1),
        });
        Ok(())
    }

    /// An `embed.wgsl` entry over `fields[0]` outputs: `[total, d, div, modulo, src_off, per]`.
    fn embed<'b>(
        &'b self,
        gpu: &Gpu,
        enc: &mut Vec<Planned<'b>>,
        entry: &'static str,
        fields: [u32; 6],
        src: &'b wgpu::Buffer,
        aux: &'b wgpu::Buffer,
        idx: &'b wgpu::Buffer,
        y: &'b wgpu::Buffer,
    ) -> Result<(), GpuError> {
        let pipe = gpu.pipeline_entry("embed", EMBED, entry)?;
        let (gx, gy) = super::grid(fields[0].div_ceil(64));
        let params = Params8([
            fields[0], fields[1], fields[2], fields[3], fields[4], fields[5], gx, 0,
        ]);
        // Auto layouts keep only the bindings an entry point uses.
        let buffers: Vec<(u32, &'b wgpu::Buffer)> = match entry {
            "assemble" | "skip" | "x0_eps" | "x0_skip" | "band" => vec![(1, src), (2, aux), (4, y)],
            "pin_first" => vec![(4, y)],
            "timestep" => vec![(2, aux), (4, y)],
            "add_rows" => vec![(1, src), (4, y)],
            _ => vec![(1, src), (3, idx), (4, y)],
        };
        enc.push(Planned {
            label: entry,
            pipe,
            params: bytemuck::bytes_of(&params).to_vec(),
            buffers,
            groups: (gx, gy),
        });
        Ok(())
    }
}

/// One dispatch being planned: its pipeline, parameter bytes, storage bindings (binding 0 is
/// the parameters) and workgroups.
struct Planned<'b> {
    label: &'static str,
    pipe: wgpu::ComputePipeline,
    params: Vec<u8>,
    buffers: Vec<(u32, &'b wgpu::Buffer)>,
    groups: (u32, u32),
}

/// A forward pass ready to record any number of times: pipelines, bind groups (made once, over
/// one activation set) and workgroup counts; every dispatch's parameters live in one uniform
/// buffer, a 256-byte slot each (WebGPU's uniform offset alignment).
pub struct ForwardPlan {
    dispatches: Vec<(
        &'static str,
        wgpu::ComputePipeline,
        wgpu::BindGroup,
        (u32, u32),
    )>,
    _params: wgpu::Buffer,
}

const SLOT: usize = 256;

impl ForwardPlan {
    fn build(gpu: &Gpu, planned: Vec<Planned<'_>>) -> ForwardPlan {
        use wgpu::util::DeviceExt;
        let mut bytes = vec![0u8; planned.len().max(1) * SLOT];
        for (i, p) in planned.iter().enumerate() {
            bytes[i * SLOT..i * SLOT + p.params.len()].copy_from_slice(&p.params);
        }
        let params = gpu
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("denoiser.params"),
                contents: &bytes,
                usage: wgpu::BufferUsages::UNIFORM,
            });
        let dispatches = planned
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let mut entries = vec![wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &params,
                        offset: (i * SLOT) as u64,
                        size: std::num::NonZeroU64::new(p.params.len() as u64),
                    }),
                }];
                entries.extend(p.buffers.iter().map(|(b, buf)| wgpu::BindGroupEntry {
                    binding: *b,
                    resource: buf.as_entire_binding(),
                }));
                let bind = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some(p.label),
                    layout: &p.pipe.get_bind_group_layout(0),
                    entries: &entries,
                });
                (p.label, p.pipe.clone(), bind, p.groups)
            })
            .collect();
        ForwardPlan {
            dispatches,
            _params: params,
        }
    }

    /// Records every dispatch into `enc`, in one compute pass.
    pub fn record(&self, enc: &mut wgpu::CommandEncoder) {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("denoiser"),
            timestamp_writes: None,
        });
        for (_, pipe, bind, groups) in &self.dispatches {
            pass.set_pipeline(pipe);
            pass.set_bind_group(0, bind, &[]);
            pass.dispatch_workgroups(groups.0, groups.1, 1);
        }
    }

    /// Dispatches per forward.
    pub fn len(&self) -> usize {
        self.dispatches.len()
    }

    /// The kernel of each dispatch, in order (`linear`, `linear_gemv`, `layernorm`, …).
    pub fn labels(&self) -> Vec<&'static str> {
        self.dispatches.iter().map(|d| d.0).collect()
    }

    pub fn is_empty(&self) -> bool {
        self.dispatches.is_empty()
    }
}

const PIPELINES: [(&str, &str, &str); 13] = [
    ("linear", LINEAR, "main"),
    ("linear", LINEAR, "gemv"),
    ("layernorm", LAYERNORM, "main"),
    ("attention", ATTENTION, "main"),
    ("embed", EMBED, "assemble"),
    ("embed", EMBED, "timestep"),
    ("embed", EMBED, "add_rows"),
    ("embed", EMBED, "add_action"),
    ("embed", EMBED, "skip"),
    ("embed", EMBED, "pin_first"),
    ("embed", EMBED, "x0_eps"),
    ("embed", EMBED, "x0_skip"),
    ("embed", EMBED, "band"),
];
