//! The fast CPU path ([`spectralflow::denoiser::fast`]) against the `f64` reference: in `f64`
//! it is the same function to rounding (the restructuring — shards, reused buffers, attention
//! as products, SIMD dispatch — changes nothing); in `f32` its output and its gradient per named
//! tensor agree within an `f32` tolerance; and a short `f32` training run follows the `f64`
//! run's loss curve.

use spectralflow::denoiser::diffusion::{loss, loss_x0, LossWeights, Schedule};
use spectralflow::denoiser::fast::Engine;
use spectralflow::denoiser::layers::{
    attention_backward, attention_backward_fast, attention_forward, attention_forward_fast,
    AttnShape, Real,
};
use spectralflow::denoiser::model::Prediction;
use spectralflow::denoiser::rng::Rng;
use spectralflow::denoiser::train::{synthetic_set, Clip, Precision, TrainOptions, Trainer};
use spectralflow::denoiser::{Config, Inputs, Layout};

fn randn(n: usize, seed: u64) -> Vec<f64> {
    let mut r = Rng::new(seed);
    (0..n).map(|_| r.gaussian()).collect()
}

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt();
    let n: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    d / n.max(1e-300)
}

/// Every variant of the architecture the trainer can build.
fn configs() -> Vec<(&'static str, Config)> {
    let base = Config {
        k: 6,
        frames: 7,
        coef_dim: 4,
        layers: 2,
        heads: 3,
        mlp_ratio: 2,
        feature_dim: 5,
        actions: 3,
        shape_feature: true,
        eps_skip: false,
        prediction: Prediction::X0,
        first_frame_condition: true,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    };
    vec![
        (
            "x0 with the x0 skip",
            Config {
                x0_skip: true,
                ..base.clone()
            },
        ),
        (
            "x0 skip, band-limited",
            Config {
                x0_skip: true,
                band_limit: 4,
                ..base.clone()
            },
        ),
        ("x0, first-frame condition, shape feature", base.clone()),
        (
            "x0, motion history",
            Config {
                history: vec![2, 5],
                ..base.clone()
            },
        ),
        (
            "x0, no shape feature",
            Config {
                shape_feature: false,
                ..base.clone()
            },
        ),
        (
            "eps with skip, first frame as tokens",
            Config {
                prediction: Prediction::Eps,
                eps_skip: true,
                first_frame_condition: false,
                ..base.clone()
            },
        ),
    ]
}

struct Case {
    x: Vec<f64>,
    x0: Vec<f64>,
    eps: Vec<f64>,
    c0: Vec<f64>,
    f: Vec<f64>,
    t: Vec<usize>,
    tf: Vec<f64>,
    a: Vec<usize>,
    skip: Vec<f64>,
    scale: Vec<f64>,
}

impl Case {
    /// A batch of 11 (uneven shards of 4), timesteps over the whole schedule.
    fn new(c: &Config, sched: &Schedule) -> Self {
        let b = 11;
        let m = c.frames * c.k * 3;
        let t: Vec<usize> = (0..b).map(|i| (i * 97 + 3) % 1000).collect();
        let tf: Vec<f64> = t.iter().map(|&s| s as f64).collect();
        let mut x0 = randn(b * m, 2);
        for s in x0.chunks_mut(m) {
            s[..c.k * 3].fill(0.0);
        }
        Case {
            x: randn(b * m, 1),
            x0,
            eps: randn(b * m, 3),
            c0: randn(b * c.condition_width(), 4),
            f: randn(b * c.k * c.feature_dim, 5),
            skip: sched.skip(c, &tf),
            scale: sched.out_scale(c, &tf),
            t,
            tf,
            a: (0..b).map(|i| i % (c.actions + 1)).collect(),
        }
    }
    fn inputs(&self) -> Inputs<'_> {
        Inputs {
            x: &self.x,
            c0: &self.c0,
            t: &self.tf,
            action: &self.a,
            feature: &self.f,
            skip: &self.skip,
            out_scale: &self.scale,
        }
    }
    fn loss(&self, c: &Config, sched: &Schedule, out: &[f64]) -> Vec<f64> {
        let lw = LossWeights {
            lambda_smooth: 0.1,
            ..Default::default()
        };
        match c.prediction {
            Prediction::X0 => loss_x0(out, &self.x0, self.t.len(), c.frames, &lw).1,
            Prediction::Eps => loss(out, &self.eps, &self.x, &self.t, sched, c.frames, &lw).1,
        }
    }
}

/// Reference output and gradient, and the engine's, at a weight scale where every path
/// carries signal (GPT-2's init leaves attention nearly uniform).
fn both<T: Real>(c: &Config) -> (Layout, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let sched = Schedule::ddpm();
    let lay = Layout::new(c);
    let p: Vec<f64> = randn(lay.len, 9).iter().map(|v| 0.25 * v).collect();
    let case = Case::new(c, &sched);
    let a = lay.forward(&p, &case.inputs());
    let dout = case.loss(c, &sched, &a.out);
    let mut g_ref = vec![0.0; lay.len];
    lay.backward(&p, &a, &dout, &mut g_ref);
    let mut e = Engine::<T>::new(&lay, 4);
    e.set_params(&p);
    let mut out = Vec::new();
    e.forward(&case.inputs(), &mut out);
    // The loss gradient of the reference's output, so that only the backward differs.
    let mut g = vec![0.0; lay.len];
    e.backward(&dout, &mut g);
    (lay, a.out, out, g_ref, g)
}

#[test]
fn the_fast_path_in_f64_is_the_reference() {
    for (name, c) in configs() {
        let (lay, out_ref, out, g_ref, g) = both::<f64>(&c);
        let (eo, eg) = (rel(&out, &out_ref), rel(&g, &g_ref));
        eprintln!("{name}: f64 fast vs reference: output {eo:.2e}, gradient {eg:.2e}");
        assert!(
            eo < 1e-12 && eg < 1e-11,
            "{name}: output {eo:e}, gradient {eg:e}"
        );
        // Every named tensor gets its gradient (none silently dropped by the shard reduction),
        // but the keys' biases: softmax is shift-invariant, their exact gradient is 0 and both
        // paths' are rounding noise.
        let total: f64 = g_ref.iter().map(|v| v * v).sum::<f64>().sqrt();
        for (t, shape, off) in &lay.tensors {
            let n: usize = shape.iter().product();
            let r = &g_ref[*off..off + n];
            if t.ends_with("k.bias") {
                assert!(
                    r.iter().map(|v| v * v).sum::<f64>().sqrt() < 1e-12 * total,
                    "{name}: {t}"
                );
            } else {
                assert!(rel(&g[*off..off + n], r) < 1e-9, "{name}: tensor {t}");
            }
        }
    }
}

/// The tolerance: f32 rounds each operation to 2⁻²⁴ ≈ 6e-8 relative; errors of independent
/// roundings add in quadrature, so a chain of a few hundred of them (two blocks forward and
/// back, sums of up to 96 terms) should stay near 1e-6 norm-wise. Measured here: output and
/// whole gradient 1–2e-7, the worst tensor (a query weight, the product of two softmax
/// derivatives) 1e-5. The bars, 1e-5 and 1e-4, leave 10× for other shapes and seeds while a
/// real error (a dropped term, a wrong shard boundary) shows at 1e-2 or more.
#[test]
fn the_f32_path_agrees_with_the_reference_per_named_tensor() {
    for (name, c) in configs() {
        let (lay, out_ref, out, g_ref, g) = both::<f32>(&c);
        let (eo, eg) = (rel(&out, &out_ref), rel(&g, &g_ref));
        eprintln!("{name}: f32 vs f64: output {eo:.2e}, gradient {eg:.2e}");
        assert!(
            eo < 1e-5 && eg < 1e-5,
            "{name}: output {eo:e}, gradient {eg:e}"
        );
        assert!(eo > 0.0, "the f32 path ran in f64");
        let total: f64 = g_ref.iter().map(|v| v * v).sum::<f64>().sqrt();
        let mut worst = (0.0, String::new());
        for (t, shape, off) in &lay.tensors {
            let n: usize = shape.iter().product();
            let r = &g_ref[*off..off + n];
            let norm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm < 1e-6 * total {
                // The keys' biases: softmax is shift-invariant, their gradient is rounding noise.
                continue;
            }
            let e = rel(&g[*off..off + n], r);
            if e > worst.0 {
                worst = (e, t.clone());
            }
        }
        eprintln!("{name}: worst tensor {} at {:.2e}", worst.1, worst.0);
        assert!(
            worst.0 < 1e-4,
            "{name}: tensor {} differs by {:e}",
            worst.1,
            worst.0
        );
    }
}

#[test]
fn attention_as_products_is_the_per_token_loops() {
    let (b, tq, tk, heads, hd) = (3, 5, 7, 2, 4);
    let dm = heads * hd;
    let (q, k, v, dout) = (
        randn(b * tq * dm, 1),
        randn(b * tk * dm, 2),
        randn(b * tk * dm, 3),
        randn(b * tq * dm, 4),
    );
    let q: Vec<f64> = q.iter().map(|x| 2.0 * x).collect();
    let (mut o1, mut a1, mut o2, mut a2) = (
        vec![0.0; b * tq * dm],
        vec![0.0; b * heads * tq * tk],
        vec![0.0; b * tq * dm],
        vec![0.0; b * heads * tq * tk],
    );
    attention_forward(
        &mut o1,
        &mut a1,
        &q,
        &k,
        &v,
        AttnShape {
            batch: b,
            tq,
            tk,
            heads,
            hd,
        },
    );
    attention_forward_fast(
        &mut o2,
        &mut a2,
        &q,
        &k,
        &v,
        AttnShape {
            batch: b,
            tq,
            tk,
            heads,
            hd,
        },
    );
    assert!(rel(&o2, &o1) < 1e-14 && rel(&a2, &a1) < 1e-14);
    let z = || vec![0.0; b * tq * dm];
    let zk = || vec![0.0; b * tk * dm];
    let (mut dq1, mut dk1, mut dv1) = (z(), zk(), zk());
    let (mut dq2, mut dk2, mut dv2) = (z(), zk(), zk());
    attention_backward(
        &mut dq1,
        &mut dk1,
        &mut dv1,
        &dout,
        &a1,
        &q,
        &k,
        &v,
        AttnShape {
            batch: b,
            tq,
            tk,
            heads,
            hd,
        },
    );
    attention_backward_fast(
        &mut dq2,
        &mut dk2,
        &mut dv2,
        &mut vec![0.0; tq * tk],
        &dout,
        &a1,
        &q,
        &k,
        &v,
        AttnShape {
            batch: b,
            tq,
            tk,
            heads,
            hd,
        },
    );
    for (n, x, y) in [("dq", &dq2, &dq1), ("dk", &dk2, &dk1), ("dv", &dv2, &dv1)] {
        assert!(rel(x, y) < 1e-13, "{n}: {:e}", rel(x, y));
    }
}

/// A short run in each precision from the same seed on the same draws: the f32 loss curve
/// stays on the f64 one and both fall. Measured: the per-step gap at most 2e-7 relative over
/// 150 steps; the bars are 1e-3 (worst) and 1e-4 (mean).
#[test]
fn an_f32_training_run_follows_the_f64_run() {
    let (k, t) = (5, 8);
    let mut clips = Vec::new();
    for id in 0..3 {
        for action in 0..2 {
            let frames = (0..20)
                .map(|f| {
                    (0..k * 3)
                        .map(|j| {
                            (0.4 + 0.2 * id as f64)
                                * ((f as f64 * 0.3 * (1.0 + action as f64)) + j as f64).sin()
                                / (1.0 + j as f64 / 4.0)
                        })
                        .collect()
                })
                .collect();
            clips.push(Clip {
                identity: id,
                action,
                frames,
                cyclic: false,
                free: false,
            });
        }
    }
    let c_star = (0..3)
        .map(|i| (0..k * 3).map(|j| (i * j) as f64 * 0.05).collect())
        .collect();
    let feature = (0..3)
        .map(|i| (0..k * 4).map(|j| ((i + j) as f64 * 0.4).cos()).collect())
        .collect();
    let set = synthetic_set(
        k,
        t,
        vec!["walk".into(), "jump".into()],
        c_star,
        feature,
        4,
        clips,
        2,
    );
    let cfg = Config {
        k,
        frames: t,
        coef_dim: 4,
        layers: 2,
        heads: 2,
        mlp_ratio: 2,
        feature_dim: 4,
        actions: 2,
        shape_feature: true,
        eps_skip: false,
        prediction: Prediction::X0,
        first_frame_condition: true,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    };
    let steps = 150;
    let curve = |precision| {
        let opts = TrainOptions {
            steps,
            batch: 16,
            lr: 2e-3,
            warmup: 20,
            precision,
            ..Default::default()
        };
        let mut tr = Trainer::new(&set, &cfg, &opts).unwrap();
        (0..steps)
            .map(|_| tr.step(&set).loss.total)
            .collect::<Vec<f64>>()
    };
    let (l64, l32) = (curve(Precision::F64), curve(Precision::F32));
    let gaps: Vec<f64> = l64
        .iter()
        .zip(&l32)
        .map(|(a, b)| (a - b).abs() / a)
        .collect();
    let worst = gaps.iter().cloned().fold(0.0, f64::max);
    let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
    let (first, last) = (
        l64[..10].iter().sum::<f64>() / 10.0,
        l64[steps - 10..].iter().sum::<f64>() / 10.0,
    );
    let last32 = l32[steps - 10..].iter().sum::<f64>() / 10.0;
    eprintln!("loss f64 {first:.4} → {last:.4}, f32 → {last32:.4}; per-step gap worst {worst:.2e}, mean {mean:.2e}");
    assert!(
        last < 0.7 * first && last32 < 0.7 * first,
        "training did not learn: {first} → {last} / {last32}"
    );
    assert!(
        worst < 1e-3 && mean < 1e-4,
        "the f32 curve leaves the f64 one: worst {worst}, mean {mean}"
    );
    assert!(worst > 0.0, "the two runs are the same computation");
}
