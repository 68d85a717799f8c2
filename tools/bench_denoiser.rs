//! CPU denoiser benchmark: one forward (a sampler step) at batch 1 and 16, and one training step
//! (forward + backward + AdamW) at the training batch, for a model file or the default config.
//! Prints ms per call, samples/s, GFLOP/s (napkin count: 2 × multiply-adds of the linears and
//! attention; the backward counted as 2× the forward).
//!
//! `cargo run --release --bin bench-denoiser -- [--model assets/denoiser.safetensors] [--steps 50]`

use std::time::Instant;

use spectralflow::denoiser::diffusion::{loss, LossWeights, Schedule};
use spectralflow::denoiser::rng::Rng;
use spectralflow::denoiser::{Config, Inputs, Layout, Model};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let opt = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    let (layout, params) = match opt("--model") {
        Some(p) => {
            let m = Model::load(std::path::Path::new(&p)).unwrap_or_else(|e| {
                eprintln!("{e}");
                std::process::exit(2)
            });
            (m.layout, m.params)
        }
        None => {
            let l = Layout::new(&spectralflow::cli::train::default_config(32, 25, 13, 128));
            let p = l.init(1);
            (l, p)
        }
    };
    let sample_steps: usize = opt("--steps").and_then(|s| s.parse().ok()).unwrap_or(50);
    let c: Config = layout.config.clone();
    println!("denoiser: k {} T {} d {} (width {}), {} layers, {} heads, {} parameters, shape feature {}", c.k, c.frames, c.coef_dim, c.width(), c.layers, c.heads, layout.len, c.shape_feature);
    println!("threads: {}", rayon::current_num_threads());
    let mut rng = Rng::new(7);
    for b in [1usize, 16] {
        let x: Vec<f64> = (0..b * c.frames * c.k * 3).map(|_| rng.gaussian()).collect();
        let c0: Vec<f64> = (0..b * c.k * 3).map(|_| rng.gaussian()).collect();
        let f: Vec<f64> = (0..b * c.k * c.feature_dim).map(|_| rng.gaussian()).collect();
        let t = vec![500.0; b];
        let a = vec![0usize; b];
        let skip = vec![0.5; t.len()];
        let inp = Inputs { x: &x, c0: &c0, t: &t, action: &a, feature: &f, skip: &skip };
        let _ = layout.forward(&params, &inp);
        let reps = if b == 1 { 200 } else { 40 };
        let t0 = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(layout.forward(&params, &inp));
        }
        let s = t0.elapsed().as_secs_f64() / reps as f64;
        let gf = layout.forward_flops(b) / s / 1e9;
        println!(
            "forward  batch {b:>2}: {:8.3} ms  {:7.1} denoiser evals/s  {:6.2} GFLOP/s  → {sample_steps}-step DDIM sample: {:.3} s per batch, {:.2} samples/s (half that with guidance ≠ 1)",
            s * 1e3,
            b as f64 / s,
            gf,
            s * sample_steps as f64,
            b as f64 / (s * sample_steps as f64)
        );
    }
    let b = 32;
    let sched = Schedule::ddpm();
    let x: Vec<f64> = (0..b * c.frames * c.k * 3).map(|_| rng.gaussian()).collect();
    let eps: Vec<f64> = (0..x.len()).map(|_| rng.gaussian()).collect();
    let c0: Vec<f64> = (0..b * c.k * 3).map(|_| rng.gaussian()).collect();
    let f: Vec<f64> = (0..b * c.k * c.feature_dim).map(|_| rng.gaussian()).collect();
    let steps: Vec<usize> = (0..b).map(|i| i * 31).collect();
    let t: Vec<f64> = steps.iter().map(|&s| s as f64).collect();
    let a = vec![0usize; b];
    let skip = vec![0.5; t.len()];
    let inp = Inputs { x: &x, c0: &c0, t: &t, action: &a, feature: &f, skip: &skip };
    let mut grad = vec![0.0; layout.len];
    let reps = 10;
    let t0 = Instant::now();
    for _ in 0..reps {
        let acts = layout.forward(&params, &inp);
        let (_, d) = loss(&acts.out, &eps, &x, &steps, &sched, c.frames, &LossWeights::default());
        layout.backward(&params, &acts, &d, &mut grad);
    }
    let s = t0.elapsed().as_secs_f64() / reps as f64;
    println!("training step batch {b}: {:8.1} ms  {:6.1} windows/s  {:6.2} GFLOP/s (forward + backward ≈ 3× forward)", s * 1e3, b as f64 / s, 3.0 * layout.forward_flops(b) / s / 1e9);
}
