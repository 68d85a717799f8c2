//! CPU denoiser benchmark, the `f64` reference and the fast `f32` path side by side: one
//! forward (a sampler step) at batch 1 and 16, and one training step (forward + loss +
//! backward) at batch 32, at the shipped size and at wider coefficient widths. Prints ms per
//! call, windows/s, GFLOP/s (napkin count: 2 × multiply-adds of the linears and attention; a
//! training step counted as 3× the forward) and the fast path's speed-up over the reference.
//! The fast path also runs in `f64`, to separate what the structure (shards, buffers, attention
//! as products) buys from what `f32` buys.
//!
//! `cargo run --release --bin bench-denoiser -- [--model assets/denoiser.safetensors] [--coef-dims 4,8,16] [--shard 8] [--steps 50]`

use std::time::Instant;

use spectralflow::denoiser::diffusion::{loss_x0, LossWeights};
use spectralflow::denoiser::fast::{Engine, SHARD};
use spectralflow::denoiser::layers::Real;
use spectralflow::denoiser::rng::Rng;
use spectralflow::denoiser::{Config, Inputs, Layout, Model};

struct Data {
    x: Vec<f64>,
    c0: Vec<f64>,
    f: Vec<f64>,
    t: Vec<f64>,
    a: Vec<usize>,
}
impl Data {
    fn new(c: &Config, b: usize, rng: &mut Rng) -> Self {
        Data {
            x: (0..b * c.frames * c.k * 3)
                .map(|_| rng.gaussian())
                .collect(),
            c0: (0..b * c.k * 3).map(|_| rng.gaussian()).collect(),
            f: (0..b * c.k * c.feature_dim)
                .map(|_| rng.gaussian())
                .collect(),
            t: (0..b).map(|i| (i * 31 % 1000) as f64).collect(),
            a: vec![0; b],
        }
    }
    fn inputs(&self) -> Inputs<'_> {
        Inputs {
            x: &self.x,
            c0: &self.c0,
            t: &self.t,
            action: &self.a,
            feature: &self.f,
            skip: &[],
            out_scale: &[],
        }
    }
}

/// Median seconds per call of `f`, over enough calls for about `budget` seconds (after two
/// warm-up calls). The median, not the mean: this VM's timings have outliers of 2×.
fn time(budget: f64, mut f: impl FnMut()) -> f64 {
    f();
    let t0 = Instant::now();
    f();
    let once = t0.elapsed().as_secs_f64().max(1e-6);
    let reps = ((budget / once) as usize).clamp(5, 500);
    let mut s: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    s.sort_by(f64::total_cmp);
    s[reps / 2]
}

fn fast_step<T: Real>(
    e: &mut Engine<T>,
    d: &Data,
    c: &Config,
    grad: &mut [f64],
    out: &mut Vec<f64>,
) {
    e.forward(&d.inputs(), out);
    let (_, dout) = loss_x0(out, &d.x, d.t.len(), c.frames, &LossWeights::default());
    e.backward(&dout, grad);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let opt = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let sample_steps: usize = opt("--steps").and_then(|s| s.parse().ok()).unwrap_or(50);
    let mut models: Vec<(String, Layout, Vec<f64>)> = Vec::new();
    if let Some(p) = opt("--model") {
        let m = Model::load(std::path::Path::new(&p)).unwrap_or_else(|e| {
            eprintln!("{e}");
            std::process::exit(2)
        });
        models.push((p, m.layout, m.params));
    } else {
        let dims: Vec<usize> = opt("--coef-dims")
            .unwrap_or_else(|| "4,8,16".into())
            .split(',')
            .filter_map(|s| s.trim().parse().ok())
            .collect();
        for d in dims {
            let cfg = Config {
                coef_dim: d,
                ..spectralflow::cli::train::default_config(32, 25, 13, 128)
            };
            let l = Layout::new(&cfg);
            let p = l.init(1);
            models.push((format!("default config, d = {d}"), l, p));
        }
    }
    let shard: usize = opt("--shard").and_then(|s| s.parse().ok()).unwrap_or(SHARD);
    println!(
        "threads: {}; fast path: {shard} samples per shard",
        rayon::current_num_threads()
    );
    let mut rng = Rng::new(7);
    for (name, layout, params) in &models {
        let c = layout.config.clone();
        println!(
            "\n{name}: k {} T {} d {} (width {}), {} layers, {} heads, {} parameters, shape feature {}, prediction {:?}",
            c.k,
            c.frames,
            c.coef_dim,
            c.width(),
            c.layers,
            c.heads,
            layout.len,
            c.shape_feature,
            c.prediction
        );
        let mut e32 = Engine::<f32>::new(layout, shard);
        e32.set_params(params);
        let mut e64 = Engine::<f64>::new(layout, shard);
        e64.set_params(params);
        let mut out = Vec::new();
        for b in [1usize, 16] {
            let d = Data::new(&c, b, &mut rng);
            let flops = layout.forward_flops(b);
            let s_ref = time(1.0, || {
                std::hint::black_box(layout.forward(params, &d.inputs()));
            });
            let s32 = time(1.0, || e32.forward(&d.inputs(), &mut out));
            println!(
                "forward batch {b:>2}:   f64 reference {:8.2} ms {:6.1} GFLOP/s | f32 fast {:8.2} ms {:6.1} GFLOP/s | ×{:.1}  → {sample_steps}-step sample on f32: {:.2} samples/s",
                s_ref * 1e3,
                flops / s_ref / 1e9,
                s32 * 1e3,
                flops / s32 / 1e9,
                s_ref / s32,
                b as f64 / (s32 * sample_steps as f64)
            );
        }
        let b = 32;
        let d = Data::new(&c, b, &mut rng);
        let flops = 3.0 * layout.forward_flops(b);
        let mut grad = vec![0.0; layout.len];
        // Interleaved: one step of each path per round, medians over the rounds, so that the
        // VM's slow phases hit all three alike.
        let mut ts = [Vec::new(), Vec::new(), Vec::new()];
        let mut round = |i: usize, f: &mut dyn FnMut()| {
            let t0 = Instant::now();
            f();
            ts[i].push(t0.elapsed().as_secs_f64());
        };
        let t_start = Instant::now();
        let mut rounds = 0;
        while rounds < 5 || (t_start.elapsed().as_secs_f64() < 8.0 && rounds < 200) {
            round(0, &mut || {
                let acts = layout.forward(params, &d.inputs());
                let (_, dout) = loss_x0(&acts.out, &d.x, b, c.frames, &LossWeights::default());
                layout.backward(params, &acts, &dout, &mut grad);
            });
            round(1, &mut || fast_step(&mut e64, &d, &c, &mut grad, &mut out));
            round(2, &mut || fast_step(&mut e32, &d, &c, &mut grad, &mut out));
            rounds += 1;
        }
        let [s_ref, s64, s32] = ts.map(|mut v| {
            v.remove(0); // warm-up
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        });
        let row = |what: &str, s: f64| {
            println!("training step batch {b} {what:<16} {:8.1} ms {:7.1} windows/s {:6.1} GFLOP/s  ×{:.1} the reference", s * 1e3, b as f64 / s, flops / s / 1e9, s_ref / s)
        };
        row("f64 reference", s_ref);
        row("f64 fast path", s64);
        row("f32 fast path", s32);
    }
}
