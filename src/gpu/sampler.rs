//! The whole reverse-diffusion loop on the GPU (`shaders/sampler.wgsl` with the denoiser of
//! [`super::denoiser`]): the weights uploaded once, the activations, the forward's bind groups
//! and its pooled parameters made once for the batch ([`super::denoiser::ForwardPlan`]) (conditional and unconditional passes stacked into one batch of 2B when guidance ≠ 1),
//! the starting noise and every step's noise made on the GPU from the seed by the CPU sampler's
//! own counter-based generator, every step encoded with no readback between them (submitted
//! in chunks of [`CHUNK`] steps so progress can be shown), one readback at the end.
//!
//! It follows [`crate::denoiser::diffusion::sample_with`] step for step — the same timesteps,
//! the same per-step coefficients (computed on the host in f64), the same Gaussian for the
//! same place in the stream (the j-th number of the CPU's `Rng` is Box–Muller on SplitMix64
//! outputs 2j and 2j + 1; the GPU keeps the top 24 of their bits, the CPU 53) — so a GPU and a
//! CPU run of one seed agree to f32 rounding carried through the steps.

use crate::denoiser::diffusion::{previous, timesteps};
use crate::denoiser::{Conditions, Sampler, Schedule};

use super::denoiser::GpuDenoiser;
use super::{Gpu, GpuError};

const SAMPLER: &str = include_str!("../../shaders/sampler.wgsl");
/// Steps per submission.
pub const CHUNK: usize = 25;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct StepParams {
    len: u32,
    groups_x: u32,
    seed_lo: u32,
    seed_hi: u32,
    stream_lo: u32,
    stream_hi: u32,
    guided: u32,
    noise: u32,
    guidance: f32,
    sqrt_ab: f32,
    sqrt_1mab: f32,
    ca: f32,
    cx: f32,
    ce: f32,
    cz: f32,
    _p0: u32,
}

/// Draws `x₀` (`[B, T, k, 3]`, normalized, f32) for the batch of `cond` — the GPU twin of
/// [`crate::denoiser::diffusion::sample`] with `Rng::new(seed)`.
pub fn sample(
    gpu: &Gpu,
    den: &GpuDenoiser,
    schedule: &Schedule,
    cond: &Conditions,
    sampler: Sampler,
    guidance: f64,
    seed: u64,
    progress: &mut dyn FnMut(f64),
) -> Result<Vec<f32>, GpuError> {
    let c = &den.layout.config;
    let (k, t) = (c.k, c.frames);
    let b = cond.action.len();
    let len = b * t * k * 3;
    let bad = |d: String| {
        Err(GpuError::Shape {
            op: "sampler",
            detail: d,
        })
    };
    if b == 0
        || cond.c0.len() != b * c.condition_width()
        || (den.layout.feature.is_some() && cond.feature.len() != b * k * c.feature_dim)
    {
        return bad(format!(
            "{b} samples: c0 {} (expected B·(1+H)·k·3), feature {} (expected B·k·C)",
            cond.c0.len(),
            cond.feature.len()
        ));
    }
    if !guidance.is_finite() {
        return bad(format!("guidance {guidance}"));
    }
    let guided = guidance != 1.0;
    let fb = if guided { 2 * b } else { b };
    let acts = den.activations(gpu, fb);
    // Conditions, stacked [conditional; unconditional] when guided.
    let twice = |v: &[f64]| -> Vec<f32> {
        let mut o: Vec<f32> = v.iter().map(|&x| x as f32).collect();
        if guided {
            o.extend_from_within(..);
        }
        o
    };
    gpu.queue
        .write_buffer(&acts.c0, 0, bytemuck::cast_slice(&twice(&cond.c0)));
    if den.layout.feature.is_some() {
        gpu.queue.write_buffer(
            &acts.feature,
            0,
            bytemuck::cast_slice(&twice(&cond.feature)),
        );
    }
    let mut actions: Vec<u32> = cond.action.iter().map(|&a| a as u32).collect();
    if let Some(&a) = cond.action.iter().find(|&&a| a > c.actions) {
        return bad(format!("action index {a} > {}", c.actions));
    }
    if guided {
        actions.extend(std::iter::repeat_n(c.null_action() as u32, b));
    }
    gpu.queue
        .write_buffer(&acts.action, 0, bytemuck::cast_slice(&actions));
    // Per-step timestep and skip rows, copied into the forward's inputs before each step.
    let steps = timesteps(schedule, sampler);
    let t_rows: Vec<f32> = steps
        .iter()
        .flat_map(|&s| std::iter::repeat_n(s as f32, fb))
        .collect();
    let t_table = gpu.upload("sampler.t", &t_rows);
    let skip = c.eps_skip;
    let x0 = c.prediction == crate::denoiser::model::Prediction::X0;
    // Per step: the ε-skip's √(1−ᾱ) per sample, or an x₀ model's (√ᾱ, 1/√(1−ᾱ)) pairs.
    let skip_rows: Vec<f32> = if x0 {
        steps
            .iter()
            .flat_map(|&s| {
                std::iter::repeat_n(
                    [
                        schedule.alpha_bar[s].sqrt() as f32,
                        (1.0 / (1.0 - schedule.alpha_bar[s]).sqrt()) as f32,
                    ],
                    fb,
                )
                .flatten()
            })
            .collect()
    } else {
        steps
            .iter()
            .flat_map(|&s| std::iter::repeat_n((1.0 - schedule.alpha_bar[s]).sqrt() as f32, fb))
            .collect()
    };
    let per_step = if x0 { 2 * fb } else { fb };
    let skip_table = gpu.upload("sampler.skip", &skip_rows);
    let state = gpu.zeros_f32("sampler.x", len);
    let init = gpu.pipeline_entry("sampler", SAMPLER, "init")?;
    let update = gpu.pipeline_entry("sampler", SAMPLER, "update")?;
    let (gx, gy) = super::grid((len as u32).div_ceil(64));
    let base = StepParams {
        len: len as u32,
        groups_x: gx,
        seed_lo: seed as u32,
        seed_hi: (seed >> 32) as u32,
        stream_lo: 0,
        stream_hi: 0,
        guided: guided as u32,
        noise: 0,
        guidance: guidance as f32,
        sqrt_ab: 1.0,
        sqrt_1mab: 0.0,
        ca: 0.0,
        cx: 0.0,
        ce: 0.0,
        cz: 0.0,
        _p0: 0,
    };
    let bind_state = |pipe: &wgpu::ComputePipeline, u: &wgpu::Buffer, with_eps: bool| {
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: u.as_entire_binding(),
        }];
        if with_eps {
            entries.push(wgpu::BindGroupEntry {
                binding: 1,
                resource: acts.out.as_entire_binding(),
            });
        }
        entries.push(wgpu::BindGroupEntry {
            binding: 2,
            resource: state.as_entire_binding(),
        });
        gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("sampler"),
            layout: &pipe.get_bind_group_layout(0),
            entries: &entries,
        })
    };
    let pass =
        |enc: &mut wgpu::CommandEncoder, pipe: &wgpu::ComputePipeline, bind: &wgpu::BindGroup| {
            let mut p = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("sampler"),
                timestamp_writes: None,
            });
            p.set_pipeline(pipe);
            p.set_bind_group(0, bind, &[]);
            p.dispatch_workgroups(gx, gy, 1);
        };
    let mut enc = gpu
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("sampler"),
        });
    // x_T: Gaussians 0 … len − 1 of the stream.
    let u = gpu.upload_uniform("sampler.init", &base);
    pass(&mut enc, &init, &bind_state(&init, &u, false));
    let ab = |s: isize| {
        if s < 0 {
            1.0
        } else {
            schedule.alpha_bar[s as usize]
        }
    };
    let bytes = (len * 4) as u64;
    // The forward's dispatches and bind groups, made once and replayed every step.
    let plan = den.plan(gpu, &acts, skip)?;
    let to_eps = if x0 {
        Some(den.x0_to_eps(gpu, &acts)?)
    } else {
        None
    };
    for (i, &s) in steps.iter().enumerate() {
        // The forward's inputs: the state (twice when guided), this step's t and skip.
        enc.copy_buffer_to_buffer(&state, 0, &acts.x, 0, bytes);
        if guided {
            enc.copy_buffer_to_buffer(&state, 0, &acts.x, bytes, bytes);
        }
        enc.copy_buffer_to_buffer(&t_table, (i * fb * 4) as u64, &acts.t, 0, (fb * 4) as u64);
        if skip || x0 {
            enc.copy_buffer_to_buffer(
                &skip_table,
                (i * per_step * 4) as u64,
                &acts.skip,
                0,
                (per_step * 4) as u64,
            );
        }
        plan.record(&mut enc);
        if let Some(p) = &to_eps {
            p.record(&mut enc);
        }
        // This step's update, with the CPU sampler's coefficients.
        let (a_t, prev) = (ab(s as isize), previous(&steps, i, sampler));
        let a_p = ab(prev);
        let mut p = base;
        p.sqrt_ab = a_t.sqrt() as f32;
        p.sqrt_1mab = (1.0 - a_t).sqrt() as f32;
        match sampler {
            Sampler::Ddpm => {
                let beta = schedule.beta[s];
                p.ca = (a_p.sqrt() * beta / (1.0 - a_t)) as f32;
                p.cx = ((1.0 - beta).sqrt() * (1.0 - a_p) / (1.0 - a_t)) as f32;
                p.cz = if s > 0 {
                    (beta * (1.0 - a_p) / (1.0 - a_t)).sqrt() as f32
                } else {
                    0.0
                };
                p.noise = (s > 0) as u32;
            }
            Sampler::Ddim { eta, .. } => {
                let sigma = eta
                    * ((1.0 - a_p) / (1.0 - a_t) * (1.0 - a_t / a_p))
                        .max(0.0)
                        .sqrt();
                p.ca = a_p.sqrt() as f32;
                p.ce = (1.0 - a_p - sigma * sigma).max(0.0).sqrt() as f32;
                p.cz = sigma as f32;
                p.noise = (prev >= 0 && sigma > 0.0) as u32;
            }
        }
        // The CPU draws this step's Gaussians after the len starting ones and len per earlier
        // step (every step but the last draws).
        let stream = (len * (1 + i)) as u64;
        p.stream_lo = stream as u32;
        p.stream_hi = (stream >> 32) as u32;
        let u = gpu.upload_uniform("sampler.step", &p);
        pass(&mut enc, &update, &bind_state(&update, &u, true));
        if (i + 1) % CHUNK == 0 || i + 1 == steps.len() {
            gpu.queue.submit([std::mem::replace(
                &mut enc,
                gpu.device
                    .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                        label: Some("sampler"),
                    }),
            )
            .finish()]);
            if i + 1 < steps.len() {
                gpu.device
                    .poll(wgpu::PollType::wait_indefinitely())
                    .map_err(|e| GpuError::Readback("sampler".into(), e.to_string()))?;
            }
            progress((i + 1) as f64 / steps.len() as f64);
        }
    }
    gpu.read_f32("sampler.x", &state, len)
}
