//! Gradient checks of the denoiser's CPU reference: every layer's backward and the whole
//! model + loss against central finite differences in f64 (relative error ≤ 1e-6 per tensor).

use spectralflow::denoiser::diffusion::{
    edge_length_loss, eps_from_x0, loss, loss_x0, loss_x0_weighted, smoothness, LossWeights,
    Schedule, X0Weighting,
};
use spectralflow::denoiser::layers::*;
use spectralflow::denoiser::model::Prediction;
use spectralflow::denoiser::rng::Rng;
use spectralflow::denoiser::{Config, Inputs, Layout};

const H: f64 = 1e-3;
const TOL: f64 = 1e-6;

fn randn(n: usize, seed: u64) -> Vec<f64> {
    let mut r = Rng::new(seed);
    (0..n).map(|_| r.gaussian()).collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// ‖a − b‖ / max(‖a‖, ‖b‖, tiny).
fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let n = dot(a, a).sqrt().max(dot(b, b).sqrt()).max(1e-300);
    d / n
}

/// Fourth-order central differences of `f` at `x` along every coordinate
/// (`(−f(x+2h) + 8f(x+h) − 8f(x−h) + f(x−2h)) / 12h`: truncation O(h⁴), rounding O(ε/h)).
fn numeric(x: &[f64], f: &mut dyn FnMut(&[f64]) -> f64) -> Vec<f64> {
    let mut x = x.to_vec();
    (0..x.len())
        .map(|i| {
            let o = x[i];
            let mut at = |d: f64| {
                x[i] = o + d;
                f(&x)
            };
            let v = (-at(2.0 * H) + 8.0 * at(H) - 8.0 * at(-H) + at(-2.0 * H)) / (12.0 * H);
            x[i] = o;
            v
        })
        .collect()
}

fn check(name: &str, analytic: &[f64], numeric: &[f64]) {
    let e = rel(analytic, numeric);
    assert!(
        dot(numeric, numeric) > 0.0,
        "{name}: the numerical gradient is zero, the check would prove nothing"
    );
    assert!(
        e <= TOL,
        "{name}: relative error {e:.3e} > {TOL:e} (norm {:.2e})",
        dot(numeric, numeric).sqrt()
    );
    eprintln!(
        "{name}: relative error {e:.2e} (norm {:.2e})",
        dot(numeric, numeric).sqrt()
    );
}

#[test]
fn linear_gradients() {
    let (n, i, o) = (5, 4, 3);
    let (x, w, b, r) = (
        randn(n * i, 1),
        randn(i * o, 2),
        randn(o, 3),
        randn(n * o, 4),
    );
    let f = |x: &[f64], w: &[f64], b: &[f64]| {
        let mut y = vec![0.0; n * o];
        linear_forward(&mut y, x, w, Some(b), n, i, o);
        dot(&y, &r)
    };
    let (mut dx, mut dw, mut db) = (vec![0.0; n * i], vec![0.0; i * o], vec![0.0; o]);
    linear_backward(Some(&mut dx), &mut dw, Some(&mut db), &r, &x, &w, n, i, o);
    check("linear dx", &dx, &numeric(&x, &mut |x| f(x, &w, &b)));
    check("linear dw", &dw, &numeric(&w, &mut |w| f(&x, w, &b)));
    check("linear db", &db, &numeric(&b, &mut |b| f(&x, &w, b)));
    // A hand-computed case: [1 2] · [[1 0 2], [0 1 −1]] + [0.5 0 0] = [1.5 2 0].
    let mut y = vec![0.0; 3];
    linear_forward(
        &mut y,
        &[1.0, 2.0],
        &[1.0, 0.0, 2.0, 0.0, 1.0, -1.0],
        Some(&[0.5, 0.0, 0.0]),
        1,
        2,
        3,
    );
    assert_eq!(y, vec![1.5, 2.0, 0.0]);
}

#[test]
fn layernorm_gradients() {
    let (n, c) = (4, 6);
    let (x, g, b, r) = (randn(n * c, 5), randn(c, 6), randn(c, 7), randn(n * c, 8));
    let f = |x: &[f64], g: &[f64], b: &[f64]| {
        let (mut y, mut m, mut s) = (vec![0.0; n * c], vec![0.0; n], vec![0.0; n]);
        layernorm_forward(&mut y, &mut m, &mut s, x, g, b, c);
        dot(&y, &r)
    };
    let (mut y, mut m, mut s) = (vec![0.0; n * c], vec![0.0; n], vec![0.0; n]);
    layernorm_forward(&mut y, &mut m, &mut s, &x, &g, &b, c);
    // Each row of y with g = 1, b = 0 has mean 0 and variance var/(var+ε).
    let (mut dx, mut dg, mut db) = (vec![0.0; n * c], vec![0.0; c], vec![0.0; c]);
    layernorm_backward(&mut dx, &mut dg, &mut db, &r, &x, &m, &s, &g, c);
    check("layernorm dx", &dx, &numeric(&x, &mut |x| f(x, &g, &b)));
    check("layernorm dg", &dg, &numeric(&g, &mut |g| f(&x, g, &b)));
    check("layernorm db", &db, &numeric(&b, &mut |b| f(&x, &g, b)));
}

#[test]
fn activation_gradients() {
    let x = randn(40, 9);
    let r = randn(40, 10);
    for (name, fwd, bwd) in [
        (
            "gelu",
            gelu_forward as fn(&mut [f64], &[f64]),
            gelu_backward as fn(&mut [f64], &[f64], &[f64]),
        ),
        ("silu", silu_forward, silu_backward),
    ] {
        let mut dx = vec![0.0; x.len()];
        bwd(&mut dx, &x, &r);
        let num = numeric(&x, &mut |x| {
            let mut y = vec![0.0; x.len()];
            fwd(&mut y, x);
            dot(&y, &r)
        });
        check(name, &dx, &num);
    }
    // GELU(0) = 0, GELU(x) → x for large x, SiLU(1) = 1/(1+e⁻¹).
    let mut y = vec![0.0f64; 3];
    gelu_forward(&mut y, &[0.0, 10.0, -10.0]);
    assert!(y[0] == 0.0 && (y[1] - 10.0).abs() < 1e-12 && y[2].abs() < 1e-12);
    silu_forward(&mut y[..1], &[1.0]);
    assert!((y[0] - 1.0 / (1.0 + (-1.0f64).exp())).abs() < 1e-15);
}

#[test]
fn attention_gradients_and_a_hand_case() {
    let (b, tq, tk, heads, hd) = (2, 3, 4, 2, 3);
    let dm = heads * hd;
    let (q, k, v, r) = (
        randn(b * tq * dm, 11),
        randn(b * tk * dm, 12),
        randn(b * tk * dm, 13),
        randn(b * tq * dm, 14),
    );
    let f = |q: &[f64], k: &[f64], v: &[f64]| {
        let (mut o, mut a) = (vec![0.0; b * tq * dm], vec![0.0; b * heads * tq * tk]);
        attention_forward(
            &mut o,
            &mut a,
            q,
            k,
            v,
            AttnShape {
                batch: b,
                tq,
                tk,
                heads,
                hd,
            },
        );
        dot(&o, &r)
    };
    let (mut o, mut a) = (vec![0.0; b * tq * dm], vec![0.0; b * heads * tq * tk]);
    attention_forward(
        &mut o,
        &mut a,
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
    let (mut dq, mut dk, mut dv) = (vec![0.0; q.len()], vec![0.0; k.len()], vec![0.0; v.len()]);
    attention_backward(
        &mut dq,
        &mut dk,
        &mut dv,
        &r,
        &a,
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
    check("attention dq", &dq, &numeric(&q, &mut |q| f(q, &k, &v)));
    check("attention dk", &dk, &numeric(&k, &mut |k| f(&q, k, &v)));
    check("attention dv", &dv, &numeric(&v, &mut |v| f(&q, &k, v)));
    // Hand case: one head of one channel, q = 0 → uniform weights → the mean of v.
    let (mut o1, mut a1) = (vec![0.0; 1], vec![0.0; 2]);
    attention_forward(
        &mut o1,
        &mut a1,
        &[0.0],
        &[3.0, -1.0],
        &[2.0, 4.0],
        AttnShape {
            batch: 1,
            tq: 1,
            tk: 2,
            heads: 1,
            hd: 1,
        },
    );
    assert_eq!((o1[0], a1[0], a1[1]), (3.0, 0.5, 0.5));
    // q = 1, k = (ln 3, 0): weights 3/4, 1/4.
    attention_forward(
        &mut o1,
        &mut a1,
        &[1.0],
        &[3f64.ln(), 0.0],
        &[2.0, 4.0],
        AttnShape {
            batch: 1,
            tq: 1,
            tk: 2,
            heads: 1,
            hd: 1,
        },
    );
    assert!((a1[0] - 0.75).abs() < 1e-15 && (o1[0] - 2.5).abs() < 1e-14);
}

#[test]
fn smoothness_and_loss_gradients() {
    let (b, t, m) = (2, 5, 3);
    let x = randn(b * t * m, 15);
    let w = vec![0.7, 1.3];
    let mut g = vec![0.0; x.len()];
    smoothness(&x, &w, t, m, 1.0, 0.5, Some((&mut g, 1.0)));
    check(
        "smoothness",
        &g,
        &numeric(&x, &mut |x| smoothness(x, &w, t, m, 1.0, 0.5, None)),
    );
    // Hand case: a linear ramp has no acceleration; velocity 1 per frame.
    let ramp: Vec<f64> = (0..4).map(|f| f as f64).collect();
    assert_eq!(smoothness(&ramp, &[1.0], 4, 1, 1.0, 0.0, None), 1.0);
    assert_eq!(smoothness(&ramp, &[1.0], 4, 1, 0.0, 1.0, None), 0.0);
    let sched = Schedule::ddpm();
    let (eps_hat, eps, x_t) = (
        randn(b * t * m, 16),
        randn(b * t * m, 17),
        randn(b * t * m, 18),
    );
    let steps = [3usize, 700];
    let lw = LossWeights {
        lambda_smooth: 0.3,
        alpha: 1.0,
        beta: 0.7,
        lambda_edge: 0.0,
        ..Default::default()
    };
    let (_, grad) = loss(&eps_hat, &eps, &x_t, &steps, &sched, t, &lw);
    check(
        "loss dε̂",
        &grad,
        &numeric(&eps_hat, &mut |e| {
            loss(e, &eps, &x_t, &steps, &sched, t, &lw).0.total
        }),
    );
}

fn tiny(shape_feature: bool) -> Config {
    Config {
        k: 3,
        frames: 4,
        coef_dim: 2,
        layers: 2,
        heads: 2,
        mlp_ratio: 2,
        feature_dim: 3,
        actions: 2,
        shape_feature,
        eps_skip: true,
        prediction: Default::default(),
        first_frame_condition: false,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    }
}

/// The whole model and loss: every parameter, per named tensor, against central differences.
fn whole_model(cfg: Config) {
    let x0_model = cfg.prediction == Prediction::X0;
    let lay = Layout::new(&cfg);
    // Larger-than-init weights so that every path carries a real gradient (queries and keys
    // larger still, so that attention is far from uniform).
    let mut p: Vec<f64> = randn(lay.len, 19).iter().map(|x| 0.3 * x).collect();
    for (name, shape, off) in &lay.tensors {
        if name.contains(".q.") || name.contains(".k.") {
            let n: usize = shape.iter().product();
            p[*off..off + n].iter_mut().for_each(|v| *v *= 3.0);
        }
    }
    let b = 2;
    let (k, t) = (cfg.k, cfg.frames);
    let x = randn(b * t * k * 3, 20);
    let eps = randn(b * t * k * 3, 21);
    let c0 = randn(b * cfg.condition_width(), 22);
    let feature = randn(b * k * cfg.feature_dim, 23);
    let steps = [5usize, 420];
    let tf: Vec<f64> = steps.iter().map(|&s| s as f64).collect();
    let action = [1usize, cfg.null_action()];
    let sched = Schedule::ddpm();
    let skip = sched.skip(&cfg, &tf);
    let scale = sched.out_scale(&cfg, &tf);
    assert!(skip.iter().all(|&c| c > 0.0));
    assert_eq!(scale.len(), if cfg.x0_skip { b } else { 0 });
    let lw = LossWeights {
        lambda_smooth: 0.1,
        alpha: 1.0,
        beta: 1.0,
        lambda_edge: 0.0,
        ..Default::default()
    };
    // An x₀ model's target: clean offsets whose first frame is zero.
    let mut x0 = randn(b * t * k * 3, 24);
    for s in 0..b {
        x0[s * t * k * 3..(s * t + 1) * k * 3].fill(0.0);
    }
    let the_loss = |out: &[f64]| {
        if x0_model {
            loss_x0(out, &x0, b, t, &lw)
        } else {
            loss(out, &eps, &x, &steps, &sched, t, &lw)
        }
    };
    let objective = |p: &[f64]| {
        let a = lay.forward(
            p,
            &Inputs {
                x: &x,
                c0: &c0,
                t: &tf,
                action: &action,
                feature: &feature,
                skip: &skip,
                out_scale: &scale,
            },
        );
        the_loss(&a.out).0.total
    };
    let a = lay.forward(
        &p,
        &Inputs {
            x: &x,
            c0: &c0,
            t: &tf,
            action: &action,
            feature: &feature,
            skip: &skip,
            out_scale: &scale,
        },
    );
    if x0_model {
        // Frame 0 of x̂₀ is pinned to the known zero offset.
        for s in 0..b {
            assert!(a.out[s * t * k * 3..(s * t + 1) * k * 3]
                .iter()
                .all(|&v| v == 0.0));
        }
        assert!(a.out.iter().any(|&v| v != 0.0));
    }
    let (_, dout) = the_loss(&a.out);
    let mut grad = vec![0.0; lay.len];
    lay.backward(&p, &a, &dout, &mut grad);
    let num = numeric(&p, &mut |q| objective(q));
    for (name, shape, off) in &lay.tensors {
        let n: usize = shape.iter().product();
        if name.ends_with(".k.bias") {
            // A key bias adds q·b to every score of a query: softmax is blind to it, the exact
            // gradient is 0 — and both sides must say so.
            assert!(
                grad[*off..off + n]
                    .iter()
                    .chain(&num[*off..off + n])
                    .all(|g| g.abs() < 1e-9),
                "{name}: gradient should vanish"
            );
        } else if name != "action_embedding" {
            check(name, &grad[*off..off + n], &num[*off..off + n]);
        } else {
            // Only the rows of the actions in the batch get a gradient; the unused row's is 0.
            let d = cfg.width();
            check(
                name,
                &grad[off + d..off + 3 * d],
                &num[off + d..off + 3 * d],
            );
            assert!(grad[*off..off + d].iter().all(|&g| g == 0.0));
        }
    }
    let e = rel(&grad, &num);
    assert!(e <= TOL, "whole model: {e:.3e}");
    eprintln!(
        "whole model ({} parameters): relative error {e:.2e}",
        lay.len
    );
}

#[test]
fn whole_model_gradients_with_shape_feature() {
    whole_model(tiny(true));
}

#[test]
fn whole_model_gradients_without_shape_feature() {
    whole_model(tiny(false));
}

/// x₀ prediction with the first frame as a per-sample condition (the `first_frame` tensor and
/// the 3 → d input), with and without the shape feature.
#[test]
fn whole_model_gradients_x0_with_first_frame_condition() {
    for sf in [true, false] {
        whole_model(Config {
            prediction: Prediction::X0,
            first_frame_condition: true,
            eps_skip: false,
            ..tiny(sf)
        });
    }
}

/// The same with the x₀ skip (`x̂₀ = √ᾱ x_t + √(1−ᾱ)·network`): the output scale enters the
/// backward.
#[test]
fn whole_model_gradients_x0_skip() {
    whole_model(Config {
        prediction: Prediction::X0,
        first_frame_condition: true,
        eps_skip: false,
        x0_skip: true,
        ..tiny(true)
    });
}

/// The same with x̂₀ projected onto the lowest temporal frequencies (`band_limit`): the
/// projection enters the backward (as its own transpose).
#[test]
fn whole_model_gradients_x0_skip_band_limited() {
    whole_model(Config {
        prediction: Prediction::X0,
        first_frame_condition: true,
        eps_skip: false,
        x0_skip: true,
        band_limit: 3,
        ..tiny(true)
    });
}

/// The same with a motion history in the condition (`Config::history`: the first-frame map
/// reads `[Ĉ_0 | history]`).
#[test]
fn whole_model_gradients_with_motion_history() {
    whole_model(Config {
        prediction: Prediction::X0,
        first_frame_condition: true,
        eps_skip: false,
        history: vec![1, 3],
        ..tiny(true)
    });
}

/// The band projection against its definition: symmetric and idempotent, rank = band − 1 (the
/// frame-0 constraint takes one), frame 0 of every output zero; a DCT mode above the band is
/// removed entirely, and a sequence made of in-band modes with frame 0 zero is kept exactly.
#[test]
fn band_projection_keeps_the_band_and_removes_the_rest() {
    use spectralflow::denoiser::model::band_projection;
    let (t, kb) = (25, 10);
    let p = band_projection(t, kb);
    let at = |a: usize, b: usize| p[a * t + b];
    let mut trace = 0.0;
    for a in 0..t {
        trace += at(a, a);
        assert!(at(0, a).abs() < 1e-14, "row 0 must vanish");
        for b in 0..t {
            assert!((at(a, b) - at(b, a)).abs() < 1e-14);
            let pp: f64 = (0..t).map(|c| at(a, c) * at(c, b)).sum();
            assert!((pp - at(a, b)).abs() < 1e-13, "P² ≠ P at ({a}, {b})");
        }
    }
    assert!((trace - (kb - 1) as f64).abs() < 1e-12, "rank {trace}");
    let mode = |j: usize| -> Vec<f64> {
        (0..t)
            .map(|n| (std::f64::consts::PI / t as f64 * (n as f64 + 0.5) * j as f64).cos())
            .collect()
    };
    let apply = |x: &[f64]| -> Vec<f64> {
        (0..t)
            .map(|a| (0..t).map(|b| at(a, b) * x[b]).sum())
            .collect()
    };
    // Mode 17 (above the band) is orthogonal to every in-band mode: nothing of it survives.
    assert!(apply(&mode(17)).iter().all(|v| v.abs() < 1e-13));
    // In-band: 2·mode(3) − mode(0)·(2·mode(3)[0]/mode(0)[0]) has frame 0 zero and stays as it is.
    let (m0, m3) = (mode(0), mode(3));
    let x: Vec<f64> = (0..t)
        .map(|n| 2.0 * m3[n] - m0[n] * 2.0 * m3[0] / m0[0])
        .collect();
    assert!(x[0].abs() < 1e-15);
    for (a, b) in apply(&x).iter().zip(&x) {
        assert!((a - b).abs() < 1e-13);
    }
}

/// The x₀ skip by hand: `x̂₀ = √ᾱ_t x_t + √(1−ᾱ_t) · (the network's output without it)`, frame
/// 0 pinned to zero, so at t = 0 the prediction is almost the noisy input itself; an ε model
/// may not have it.
#[test]
fn the_x0_skip_mixes_the_input_and_the_network_by_the_schedule() {
    let cfg = Config {
        prediction: Prediction::X0,
        first_frame_condition: true,
        eps_skip: false,
        x0_skip: true,
        ..tiny(true)
    };
    let lay = Layout::new(&cfg);
    let p = lay.init(3);
    let (b, per, m) = (2, cfg.frames * cfg.k * 3, cfg.k * 3);
    let x = randn(b * per, 30);
    let c0 = randn(b * cfg.k * 3, 31);
    let f = randn(b * cfg.k * cfg.feature_dim, 32);
    let (t, a) = ([0.0, 700.0], [0usize, 1]);
    let sched = Schedule::ddpm();
    let plain = lay
        .forward(
            &p,
            &Inputs {
                x: &x,
                c0: &c0,
                t: &t,
                action: &a,
                feature: &f,
                skip: &[],
                out_scale: &[],
            },
        )
        .out;
    let (skip, scale) = (sched.skip(&cfg, &t), sched.out_scale(&cfg, &t));
    assert_eq!(
        (skip[1], scale[1]),
        (
            sched.alpha_bar[700].sqrt(),
            (1.0 - sched.alpha_bar[700]).sqrt()
        )
    );
    let with = lay
        .forward(
            &p,
            &Inputs {
                x: &x,
                c0: &c0,
                t: &t,
                action: &a,
                feature: &f,
                skip: &skip,
                out_scale: &scale,
            },
        )
        .out;
    for i in 0..x.len() {
        let want = if (i % per) < m {
            0.0
        } else {
            skip[i / per] * x[i] + scale[i / per] * plain[i]
        };
        assert!(
            (with[i] - want).abs() < 1e-14,
            "entry {i}: {} against {want}",
            with[i]
        );
    }
    // At t = 0 (ᾱ = 1 − 1e-4) the prediction is the input to within 1% of the network's output.
    for i in m..per {
        assert!((with[i] - x[i]).abs() <= 0.011 * plain[i].abs() + 1e-4 * x[i].abs());
    }
    assert!(Config {
        prediction: Prediction::Eps,
        ..cfg.clone()
    }
    .validate()
    .is_err());
}

#[test]
fn edge_length_loss_gradient_and_hand_cases() {
    let (b, t, k) = (2, 3, 4);
    let m = k * 3;
    let (x0_hat, x0, c0) = (randn(b * t * m, 50), randn(b * t * m, 51), randn(b * m, 52));
    let rows_a = randn(5 * k, 53);
    let rows_b = randn(3 * k, 54);
    let rows: Vec<&[f64]> = vec![&rows_a, &rows_b];
    let std: Vec<f64> = (0..m).map(|i| 0.5 + 0.1 * i as f64).collect();
    let mean: Vec<f64> = (0..m).map(|i| 0.01 * i as f64).collect();
    let w = [0.8, 0.3];
    let mut g = vec![0.0; x0_hat.len()];
    edge_length_loss(
        &x0_hat,
        &x0,
        &c0,
        &rows,
        &std,
        &mean,
        &w,
        t,
        k,
        Some((&mut g, 1.0)),
    );
    check(
        "edge loss dx̂₀",
        &g,
        &numeric(&x0_hat, &mut |x| {
            edge_length_loss(x, &x0, &c0, &rows, &std, &mean, &w, t, k, None)
        }),
    );
    // The truth itself costs nothing; so does a rigid rotation of the whole shape (lengths kept).
    assert_eq!(
        edge_length_loss(&x0, &x0, &c0, &rows, &std, &mean, &w, t, k, None),
        0.0
    );
    // Hand case: one edge row picking coefficient 0, c0 = (1, 0, 0), truth offset 0, prediction
    // offset (1, 0, 0) (std 1, mean 0): ℓ̂ = 2, ℓ = 1, ℓ̄ = 1 → ((2 − 1)/1)² over T·E = 1.
    let row = [1.0, 0.0];
    let c0h = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let (xh, xt) = ([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0; 6]);
    let l = edge_length_loss(
        &xh,
        &xt,
        &c0h,
        &[&row],
        &[1.0; 6],
        &[0.0; 6],
        &[1.0],
        1,
        2,
        None,
    );
    assert!((l - 1.0).abs() < 1e-15, "{l}");
    // A rotation by 90° about z of the same edge keeps its length: no loss.
    let xr = [-1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
    assert!(
        edge_length_loss(
            &xr,
            &xt,
            &c0h,
            &[&row],
            &[1.0; 6],
            &[0.0; 6],
            &[1.0],
            1,
            2,
            None
        )
        .abs()
            < 1e-15
    );
}

#[test]
fn x0_loss_gradient_and_hand_case() {
    let (b, t, m) = (2, 5, 3);
    let (x0_hat, x0) = (randn(b * t * m, 40), randn(b * t * m, 41));
    let lw = LossWeights {
        lambda_smooth: 0.3,
        alpha: 1.0,
        beta: 0.7,
        lambda_edge: 0.0,
        ..Default::default()
    };
    let (_, grad) = loss_x0(&x0_hat, &x0, b, t, &lw);
    check(
        "loss_x0 dx̂₀",
        &grad,
        &numeric(&x0_hat, &mut |e| loss_x0(e, &x0, b, t, &lw).0.total),
    );
    // Hand case: a prediction off by a constant c has L_diff = c² and no velocity error.
    let off: Vec<f64> = x0.iter().map(|v| v + 0.5).collect();
    let (parts, _) = loss_x0(&off, &x0, b, t, &lw);
    assert!((parts.diffusion - 0.25).abs() < 1e-14 && parts.smooth.abs() < 1e-24);
    // Per-sample weights (the v weighting 1/(1−ᾱ_t)): the gradient by finite differences, and
    // by hand the weighted loss is the weighted mean of the samples' unweighted losses.
    let sched = Schedule::ddpm();
    let sw: Vec<f64> = [3usize, 800]
        .iter()
        .map(|&s| X0Weighting::V.at(&sched, s))
        .collect();
    assert!(
        (sw[0] - 1.0 / (1.0 - sched.alpha_bar[3])).abs() < 1e-9 && sw[0] > 1000.0 && sw[1] < 1.01
    );
    let (_, grad) = loss_x0_weighted(&x0_hat, &x0, &sw, t, &lw);
    check(
        "loss_x0_weighted dx̂₀",
        &grad,
        &numeric(&x0_hat, &mut |e| {
            loss_x0_weighted(e, &x0, &sw, t, &lw).0.total
        }),
    );
    let per = t * m;
    let one = |s: usize| {
        loss_x0(
            &x0_hat[s * per..(s + 1) * per],
            &x0[s * per..(s + 1) * per],
            1,
            t,
            &lw,
        )
        .0
        .total
    };
    let want = (sw[0] * one(0) + sw[1] * one(1)) / 2.0;
    let got = loss_x0_weighted(&x0_hat, &x0, &sw, t, &lw).0.total;
    assert!((got - want).abs() <= 1e-12 * want, "{got} against {want}");
    // ε̂ from x̂₀ inverts the sampler's x̂₀ from ε̂.
    let sched = Schedule::ddpm();
    let x_t = randn(b * t * m, 42);
    let tt = [7.0, 640.0];
    let mut e = x0_hat.clone();
    eps_from_x0(&mut e, &x_t, &tt, &sched);
    for (i, (ei, xi)) in e.iter().zip(&x_t).enumerate() {
        let ab = sched.alpha_bar[tt[i / (t * m)] as usize];
        assert!(((xi - (1.0 - ab).sqrt() * ei) / ab.sqrt() - x0_hat[i]).abs() < 1e-12);
    }
}

#[test]
fn layout_names_and_sizes() {
    let cfg = Config {
        k: 32,
        frames: 25,
        coef_dim: 4,
        layers: 4,
        heads: 4,
        mlp_ratio: 4,
        feature_dim: 128,
        actions: 13,
        shape_feature: true,
        eps_skip: true,
        prediction: Default::default(),
        first_frame_condition: false,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    };
    let lay = Layout::new(&cfg);
    let d = 128;
    // Hand count: per block 2 LN (·2D) ×3 + 8 D×D linears + MLP (D·4D + 4D + 4D·D + D).
    let block = 3 * 2 * d + 8 * (d * d + d) + (d * 4 * d + 4 * d) + (4 * d * d + d);
    let top = (6 * 4 + 4)
        + 25 * d
        + 2 * (d * d + d)
        + 14 * d
        + (128 * d + d)
        + 32 * d
        + 2 * d
        + (d * 96 + 96);
    assert_eq!(lay.len, top + 4 * block);
    let total: usize = lay
        .tensors
        .iter()
        .map(|(_, s, _)| s.iter().product::<usize>())
        .sum();
    assert_eq!(total, lay.len);
    let mut names: Vec<&str> = lay.tensors.iter().map(|t| t.0.as_str()).collect();
    names.sort();
    names.dedup();
    assert_eq!(names.len(), lay.tensors.len(), "tensor names are unique");
}

#[test]
fn fast_exp_and_tanh_match_libm() {
    let mut worst = (0.0f64, 0.0f64);
    for i in 0..=200_000 {
        let x = -700.0 + 1400.0 * i as f64 / 200_000.0;
        let e = (exp(x) - x.exp()).abs() / x.exp();
        worst.0 = worst.0.max(e);
        let u = -20.0 + 40.0 * i as f64 / 200_000.0;
        worst.1 = worst.1.max((tanh(u) - u.tanh()).abs());
    }
    assert!(worst.0 < 1e-15, "exp relative error {:e}", worst.0);
    assert!(worst.1 < 1e-15, "tanh absolute error {:e}", worst.1);
    assert_eq!(exp(0.0), 1.0);
    assert_eq!(exp(-1e6), exp(-708.0));
}

#[test]
fn the_eps_skip_adds_exactly_its_share_of_the_input() {
    let cfg = tiny(true);
    let lay = Layout::new(&cfg);
    let p = lay.init(3);
    let b = 2;
    let x = randn(b * cfg.frames * cfg.k * 3, 30);
    let c0 = randn(b * cfg.k * 3, 31);
    let f = randn(b * cfg.k * cfg.feature_dim, 32);
    let (t, a) = ([10.0, 900.0], [0usize, 1]);
    let plain = lay
        .forward(
            &p,
            &Inputs {
                x: &x,
                c0: &c0,
                t: &t,
                action: &a,
                feature: &f,
                skip: &[],
                out_scale: &[],
            },
        )
        .out;
    let sched = Schedule::ddpm();
    let skip = sched.skip(&cfg, &t);
    assert!((skip[0] - (1.0 - sched.alpha_bar[10]).sqrt()).abs() < 1e-15);
    let with = lay
        .forward(
            &p,
            &Inputs {
                x: &x,
                c0: &c0,
                t: &t,
                action: &a,
                feature: &f,
                skip: &skip,
                out_scale: &[],
            },
        )
        .out;
    let per = x.len() / b;
    for i in 0..x.len() {
        assert!((with[i] - plain[i] - skip[i / per] * x[i]).abs() < 1e-14);
    }
    // A config without the skip gets none.
    assert!(sched
        .skip(
            &Config {
                eps_skip: false,
                ..cfg
            },
            &t
        )
        .is_empty());
}
