//! Sampler benchmark: a whole DDIM sample (η = 1, guidance 1) of the shipped model size at
//! batch 1, 16 and 64, on the GPU (`gpu::sampler`, the first wgpu adapter: Mesa lavapipe on a
//! machine without a GPU) and on the CPU reference (`denoiser::diffusion::sample`), printing
//! ms per step, samples/s, achieved GFLOP/s (napkin count: `Layout::forward_flops`, the
//! linears and attention products) and the GPU/CPU ratio.
//!
//! `cargo run --release --bin bench-sampler -- [--model assets/denoiser.safetensors] [--steps 20] [--batches 1,16,64] [--f16] [--gemv-rows 32] [--no-subgroups]`
//! (`--f16`: the weight matrices stored as f16 on the GPU; `--gemv-rows N`: linears of at most
//! N rows use `linear.wgsl`'s `gemv` entry, 0 the tiled kernel only; `--no-subgroups`: the plain
//! LayerNorm and attention where the adapter has subgroups).

use std::time::Instant;

use spectralflow::denoiser::diffusion::{sample, Conditions};
use spectralflow::denoiser::rng::Rng;
use spectralflow::denoiser::{Model, Sampler};
use spectralflow::gpu::denoiser::{GpuDenoiser, WeightStorage};
use spectralflow::gpu::Gpu;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let opt = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let path = opt("--model").unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/assets/denoiser.safetensors").into()
    });
    let m = Model::load(std::path::Path::new(&path)).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(2)
    });
    let steps: usize = opt("--steps").and_then(|s| s.parse().ok()).unwrap_or(20);
    let batches: Vec<usize> = opt("--batches")
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or(vec![1, 16, 64]);
    let gpu = Gpu::new().unwrap_or_else(|e| {
        eprintln!("bench-sampler: no wgpu adapter ({e})");
        std::process::exit(2)
    });
    let c = m.layout.config.clone();
    println!(
        "model: {} parameters, k {} T {} width {}, {} layers; DDIM {steps} steps, η 1, guidance 1",
        m.layout.len,
        c.k,
        c.frames,
        c.width(),
        c.layers
    );
    println!(
        "GPU adapter: {}; CPU: {} threads",
        gpu.adapter,
        rayon::current_num_threads()
    );
    let storage = if args.iter().any(|a| a == "--f16") {
        WeightStorage::F16
    } else {
        WeightStorage::F32
    };
    println!("GPU weight storage: {storage:?}");
    // The subgroup variants wherever the adapter has subgroups (also on a software adapter,
    // unlike the default), unless --no-subgroups.
    let subgroups = gpu.subgroups && !args.iter().any(|a| a == "--no-subgroups");
    println!("subgroup variants: {subgroups}");
    let mut den =
        GpuDenoiser::with_variants(&gpu, &m.layout, &m.params, storage, subgroups).unwrap();
    den.gemv_rows = opt("--gemv-rows")
        .and_then(|s| s.parse().ok())
        .unwrap_or(spectralflow::gpu::denoiser::GEMV_ROWS);
    println!(
        "linears of at most {} rows use the gemv kernel",
        den.gemv_rows
    );
    let sampler = Sampler::Ddim { steps, eta: 1.0 };
    println!("| batch | GPU ms/step | GPU samples/s | GPU GFLOP/s | CPU ms/step | CPU samples/s | CPU GFLOP/s | GPU/CPU speed |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|");
    for &b in &batches {
        let mut r = Rng::new(b as u64);
        let cond = Conditions {
            c0: (0..b * c.k * 3).map(|_| r.gaussian()).collect(),
            action: (0..b).map(|i| i % c.actions).collect(),
            feature: (0..b * c.k * c.feature_dim).map(|_| r.gaussian()).collect(),
        };
        let flops = m.layout.forward_flops(b) * steps as f64;
        // Warm-up (pipelines, buffers), then one timed sample each.
        let _ = spectralflow::gpu::sampler::sample(
            &gpu,
            &den,
            &m.schedule,
            &cond,
            Sampler::Ddim { steps: 2, eta: 1.0 },
            1.0,
            1,
            &mut |_| {},
        )
        .unwrap();
        let t0 = Instant::now();
        let _ = spectralflow::gpu::sampler::sample(
            &gpu,
            &den,
            &m.schedule,
            &cond,
            sampler,
            1.0,
            1,
            &mut |_| {},
        )
        .unwrap();
        let g = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let _ = sample(
            &m.layout,
            &m.params,
            &m.schedule,
            &cond,
            sampler,
            1.0,
            &mut Rng::new(1),
            &mut |_| {},
        );
        let cpu = t0.elapsed().as_secs_f64();
        println!(
            "| {b} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2}× |",
            1e3 * g / steps as f64,
            b as f64 / g * (steps as f64 / 50.0),
            flops / g / 1e9,
            1e3 * cpu / steps as f64,
            b as f64 / cpu * (steps as f64 / 50.0),
            flops / cpu / 1e9,
            cpu / g
        );
    }
    println!("(samples/s are for 50-step samples, scaled from the timed {steps}-step runs)");
}
