//! The diffusion model end to end on synthetic data: the samplers against closed-form
//! distributions, overfitting a handful of windows and sampling them back, exact resumption,
//! the model file's checks.

mod common;

use spectralflow::denoiser::diffusion::{sample, sample_with, Schedule};
use spectralflow::denoiser::rng::Rng;
use spectralflow::denoiser::train::{synthetic_set, Clip, TrainOptions, Trainer, TrainingSet};
use spectralflow::denoiser::{Conditions, Config, Model, Sampler};

/// For x₀ ~ N(μ, s²) per entry, E[ε | x_t] = √(1−ᾱ)(x_t − √ᾱ μ)/(ᾱ s² + 1 − ᾱ): with this exact
/// predictor every sampler must return N(μ, s²).
#[test]
fn samplers_draw_the_data_distribution_with_the_exact_noise_predictor() {
    let sched = Schedule::ddpm();
    let (mu, s) = (0.7, 0.3);
    let n = 40_000;
    // (DDIM with 100 steps has a 4.5% low std here — its discretization error; 250 steps: < 2%.)
    for sampler in [
        Sampler::Ddpm,
        Sampler::Ddim {
            steps: 1000,
            eta: 0.0,
        },
        Sampler::Ddim {
            steps: 250,
            eta: 0.0,
        },
    ] {
        let mut eps = |x: &[f64], t: f64| -> Vec<f64> {
            let ab = sched.alpha_bar[t as usize];
            x.iter()
                .map(|xt| (1.0 - ab).sqrt() * (xt - ab.sqrt() * mu) / (ab * s * s + 1.0 - ab))
                .collect()
        };
        let mut rng = Rng::new(3);
        let x = sample_with(&mut eps, n, &sched, sampler, &mut rng, &mut |_| {});
        let mean = x.iter().sum::<f64>() / n as f64;
        let std = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        eprintln!("{sampler:?}: mean {mean:.4} (μ {mu}), std {std:.4} (s {s})");
        assert!(
            (mean - mu).abs() < 4.0 * s / (n as f64).sqrt() + 2e-3,
            "{sampler:?}: mean {mean}"
        );
        assert!((std / s - 1.0).abs() < 0.03, "{sampler:?}: std {std}");
    }
    // DDIM with η = 1 over all N steps is DDPM with σ² = β̃ (Song et al. 2021, §4.1): two
    // implementations of one update, the same noise draws, the same samples.
    let mut eps = |x: &[f64], t: f64| -> Vec<f64> {
        let ab = sched.alpha_bar[t as usize];
        x.iter()
            .map(|xt| (1.0 - ab).sqrt() * (xt - ab.sqrt() * mu) / (ab * s * s + 1.0 - ab))
            .collect()
    };
    let a = sample_with(
        &mut eps,
        1000,
        &sched,
        Sampler::Ddpm,
        &mut Rng::new(5),
        &mut |_| {},
    );
    let b = sample_with(
        &mut eps,
        1000,
        &sched,
        Sampler::Ddim {
            steps: 1000,
            eta: 1.0,
        },
        &mut Rng::new(5),
        &mut |_| {},
    );
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-9,
        "DDIM(η=1, all steps) differs from DDPM by {worst}"
    );
    // A wrong schedule is caught: the same predictor under a schedule with other β gives another std.
    let other = Schedule::linear(1000, 1e-4, 0.03);
    let mut eps = |x: &[f64], t: f64| -> Vec<f64> {
        let ab = sched.alpha_bar[t as usize];
        x.iter()
            .map(|xt| (1.0 - ab).sqrt() * (xt - ab.sqrt() * mu) / (ab * s * s + 1.0 - ab))
            .collect()
    };
    let x = sample_with(
        &mut eps,
        n,
        &other,
        Sampler::Ddpm,
        &mut Rng::new(3),
        &mut |_| {},
    );
    let mean = x.iter().sum::<f64>() / n as f64;
    let std = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    assert!(
        (std / s - 1.0).abs() > 0.05 || (mean - mu).abs() > 0.02,
        "a mismatched schedule should not reproduce the distribution"
    );
}

fn tiny_config(shape_feature: bool) -> Config {
    Config {
        k: 4,
        frames: 8,
        coef_dim: 4,
        layers: 2,
        heads: 2,
        mlp_ratio: 2,
        feature_dim: 4,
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

/// Two identities × two actions, one window each: smooth, distinct motions.
fn handful() -> TrainingSet {
    let (k, t) = (4, 8);
    let mut clips = Vec::new();
    for id in 0..2 {
        for action in 0..2 {
            let frames = (0..t)
                .map(|f| {
                    (0..k * 3)
                        .map(|j| {
                            let ph = f as f64 / (t - 1) as f64
                                * std::f64::consts::PI
                                * (1.0 + action as f64);
                            (0.5 + 0.3 * id as f64)
                                * (ph + j as f64 * 0.7).sin()
                                * (1.0 / (1.0 + j as f64 / 3.0))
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
    let c_star = vec![
        (0..k * 3).map(|j| j as f64 * 0.1).collect(),
        (0..k * 3).map(|j| -(j as f64) * 0.05).collect(),
    ];
    let feature = vec![
        (0..k * 4).map(|j| (j as f64 * 0.3).cos()).collect(),
        (0..k * 4).map(|j| (j as f64 * 0.5).sin()).collect(),
    ];
    synthetic_set(
        k,
        t,
        vec!["walk".into(), "jump".into()],
        c_star,
        feature,
        4,
        clips,
        8,
    )
}

fn overfit_options(steps: usize) -> TrainOptions {
    use spectralflow::denoiser::LossWeights;
    TrainOptions {
        steps,
        batch: 8,
        lr: 3e-3,
        warmup: 50,
        p_uncond: 0.0,
        augment: false,
        ema_decay: 0.99,
        weight_decay: 0.0,
        loss: LossWeights {
            lambda_smooth: 0.0,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// Mean diffusion loss over the training windows at timesteps drawn uniformly from `lo..1000`
/// (fixed noise).
fn loss_from(tr: &mut Trainer, set: &TrainingSet, params: &[f64], lo: usize) -> f64 {
    let b = tr.batch_of(set, &set.train, &[], None);
    let mut rng = Rng::new(77);
    let mut acc = 0.0;
    for _ in 0..64 {
        let t: Vec<usize> = (0..set.train.len())
            .map(|_| lo + rng.below(1000 - lo))
            .collect();
        let eps: Vec<f64> = (0..b.x0.len()).map(|_| rng.gaussian()).collect();
        acc += tr.loss_and_grad(params, &b, &t, &eps, None).diffusion / 64.0;
    }
    acc
}

/// The normalized conditions of a stored window, as the model was trained on them.
fn conditions_of(
    set: &TrainingSet,
    model: &Model,
    w: &spectralflow::denoiser::train::WindowRef,
) -> Conditions {
    let mut c0 = set.first_frame(w);
    model.norm.norm_c0(&mut c0);
    let clip = &set.clips[w.clip];
    let mut f = set.feature[clip.identity].clone();
    model.norm.norm_feature(&mut f);
    Conditions {
        c0,
        action: vec![clip.action],
        feature: f,
    }
}

#[test]
fn overfits_a_handful_of_windows_and_samples_them_back() {
    let set = handful();
    assert_eq!(set.train.len(), 4);
    // The pure ε objective (λ_smooth = 0): its minimum is exactly the data's noise.
    // The shipped parameterization (no skip).
    let cfg = Config {
        coef_dim: 16,
        layers: 1,
        eps_skip: false,
        ..tiny_config(true)
    };
    let mut tr = Trainer::new(
        &set,
        &cfg,
        &TrainOptions {
            lr: 2e-3,
            ..overfit_options(8000)
        },
    )
    .unwrap();
    let p0 = tr.params.clone();
    let (before, before50) = (
        tr.evaluate(&set, &set.train, &p0, 16).diffusion,
        loss_from(&mut tr, &set, &p0, 50),
    );
    while tr.step < tr.opts.steps {
        tr.step(&set);
    }
    let ema = tr.ema.clone();
    let (after, after50) = (
        tr.evaluate(&set, &set.train, &ema, 16).diffusion,
        loss_from(&mut tr, &set, &ema, 50),
    );
    eprintln!(
        "diffusion loss, t uniform: {before:.4} → {after:.5}; t ≥ 50: {before50:.4} → {after50:.5}"
    );
    // Against the trivial predictor ε̂ = 0 (loss E[ε²] = 1): over all t the fall is bounded by
    // the first steps, where x_t ≈ x₀ and ε̂ needs a gain of 1/√(1−ᾱ) (up to 100) on the
    // residual; from t = 50 on it is more than two orders. (With `eps_skip` the model starts
    // at the unit-Gaussian predictor, loss ≈ 0.3; hence also ≥ 10× below its own start.)
    assert!(
        after < 1.0 / 30.0,
        "loss {after} is not 30× below the trivial predictor's 1"
    );
    assert!(
        after50 < 1.0 / 100.0,
        "loss (t ≥ 50) {after50} is not 100× below the trivial predictor's 1"
    );
    assert!(
        after < before / 10.0,
        "loss fell only from {before} to {after}"
    );
    // Sampling with the training schedule reproduces each window from its conditions.
    let model = tr.model(&set, serde_json::Value::Null);
    for w in &set.train {
        let truth = set.window(w);
        let cond = conditions_of(&set, &model, w);
        for sampler in [
            Sampler::Ddim {
                steps: 50,
                eta: 0.0,
            },
            Sampler::Ddpm,
        ] {
            let mut x = sample(
                &model.layout,
                &model.params,
                &model.schedule,
                &cond,
                sampler,
                1.0,
                &mut Rng::new(11),
                &mut |_| {},
            );
            model.norm.denorm_delta(&mut x);
            let err = (x
                .iter()
                .zip(&truth)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                / truth.len() as f64)
                .sqrt();
            let scale = (truth.iter().map(|a| a * a).sum::<f64>() / truth.len() as f64).sqrt();
            eprintln!("window {w:?} {sampler:?}: rms error {err:.4} of rms {scale:.4}");
            // Measured: DDPM ≈ 1% of the scale, DDIM(50, η 0) 1.5–4% (14% with `eps_skip`).
            let bound = if sampler == Sampler::Ddpm { 0.05 } else { 0.2 };
            assert!(
                err < bound * scale,
                "{sampler:?}: sample differs from its window by {err} (scale {scale})"
            );
        }
    }
}

/// The x₀ parameterization with the first frame as a condition (the shipped kind): trained on
/// the handful, its samples reproduce each window, and frame 0 is exactly the zero offset.
#[test]
fn an_x0_model_overfits_the_handful_and_samples_it_back() {
    use spectralflow::denoiser::model::Prediction;
    let set = handful();
    let cfg = Config {
        coef_dim: 16,
        layers: 1,
        eps_skip: false,
        prediction: Prediction::X0,
        first_frame_condition: true,
        ..tiny_config(true)
    };
    let mut tr = Trainer::new(
        &set,
        &cfg,
        &TrainOptions {
            lr: 2e-3,
            ..overfit_options(6000)
        },
    )
    .unwrap();
    // x₀ models scale the offsets about zero: the first frame stays 0 when normalized.
    assert!(tr.norm.delta_mean.iter().all(|&m| m == 0.0));
    let p0 = tr.params.clone();
    let before = tr.evaluate(&set, &set.train, &p0, 16).diffusion;
    while tr.step < tr.opts.steps {
        tr.step(&set);
    }
    let after = tr.evaluate_ema(&set, &set.train, 16).diffusion;
    eprintln!("x0 loss, t uniform: {before:.4} → {after:.5}");
    assert!(
        after < before / 10.0,
        "x0 loss fell only from {before} to {after}"
    );
    let model = tr.model(&set, serde_json::Value::Null);
    for w in &set.train {
        let truth = set.window(w);
        let cond = conditions_of(&set, &model, w);
        for sampler in [
            Sampler::Ddim {
                steps: 50,
                eta: 1.0,
            },
            Sampler::Ddim {
                steps: 50,
                eta: 0.0,
            },
        ] {
            let mut x = sample(
                &model.layout,
                &model.params,
                &model.schedule,
                &cond,
                sampler,
                1.0,
                &mut Rng::new(11),
                &mut |_| {},
            );
            model.norm.denorm_delta(&mut x);
            let m = set.k * 3;
            assert!(
                x[..m].iter().all(|v| v.abs() < 1e-9),
                "frame 0 is not the zero offset: {:?}",
                &x[..m]
            );
            let err = (x
                .iter()
                .zip(&truth)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                / truth.len() as f64)
                .sqrt();
            let scale = (truth.iter().map(|a| a * a).sum::<f64>() / truth.len() as f64).sqrt();
            eprintln!("x0 window {w:?} {sampler:?}: rms error {err:.4} of rms {scale:.4}");
            assert!(
                err < 0.1 * scale,
                "{sampler:?}: sample differs from its window by {err} (scale {scale})"
            );
        }
    }
}

#[test]
fn a_resumed_run_continues_exactly() {
    use spectralflow::denoiser::train::Precision;
    let set = handful();
    let cfg = tiny_config(true);
    let dir = common::temp_dir("resume");
    let mut finals = Vec::new();
    // Bit-exact within each precision (the f32 path's shards have a fixed size, so its sums run
    // in one order whatever the thread count).
    for precision in [Precision::F64, Precision::F32] {
        // Every random option of the trainer on, so that each draws from the stream.
        let opts = TrainOptions {
            augment: true,
            p_uncond: 0.2,
            balance: spectralflow::denoiser::train::Balance::Action,
            p_rest: 0.3,
            c0_noise: 0.2,
            p_feature_drop: 0.3,
            precision,
            ..overfit_options(40)
        };
        let mut straight = Trainer::new(&set, &cfg, &opts).unwrap();
        for _ in 0..40 {
            straight.step(&set);
        }
        let ckpt = dir.join(format!("run-{precision:?}.ckpt.safetensors"));
        let mut first = Trainer::new(&set, &cfg, &opts).unwrap();
        for _ in 0..17 {
            first.step(&set);
        }
        first.save_checkpoint(&ckpt).unwrap();
        drop(first);
        let mut resumed = Trainer::resume(&ckpt, &set, None).unwrap();
        assert_eq!((resumed.step, resumed.opts.precision), (17, precision));
        while resumed.step < 40 {
            resumed.step(&set);
        }
        assert_eq!(
            resumed.params, straight.params,
            "{precision:?}: parameters differ after resuming"
        );
        assert_eq!(
            resumed.ema, straight.ema,
            "{precision:?}: EMA differs after resuming"
        );
        // And a different seed gives a different run (the check above is not vacuous).
        let mut other = Trainer::new(
            &set,
            &cfg,
            &TrainOptions {
                seed: 99,
                ..opts.clone()
            },
        )
        .unwrap();
        for _ in 0..40 {
            other.step(&set);
        }
        assert_ne!(other.params, straight.params);
        finals.push(straight.params);
    }
    // The two precisions are two computations (the f32 run is not the f64 one).
    assert_ne!(finals[0], finals[1]);
    // A checkpoint of another file type is refused with its name.
    std::fs::write(dir.join("junk.safetensors"), b"not a checkpoint").unwrap();
    let e = Trainer::resume(&dir.join("junk.safetensors"), &set, None)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("junk.safetensors"), "{e}");
}

fn trained_tiny() -> (TrainingSet, Model) {
    let set = handful();
    let mut tr = Trainer::new(&set, &tiny_config(true), &overfit_options(5)).unwrap();
    for _ in 0..5 {
        tr.step(&set);
    }
    let m = tr.model(&set, serde_json::json!({"note": "test"}));
    (set, m)
}

/// Named tensors as `(name, shape, little-endian bytes)`.
type Tensors = Vec<(String, Vec<usize>, Vec<u8>)>;

/// Rewrites a safetensors file: `edit` gets the tensors and metadata.
fn rewrite(
    path: &std::path::Path,
    out: &std::path::Path,
    edit: &mut dyn FnMut(&mut Tensors, &mut std::collections::HashMap<String, String>),
) {
    use safetensors::tensor::{Dtype, TensorView};
    let bytes = std::fs::read(path).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut ts: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.shape().to_vec(), t.data().to_vec()))
        .collect();
    edit(&mut ts, &mut meta);
    let views: Vec<(String, TensorView)> = ts
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), d).unwrap(),
            )
        })
        .collect();
    std::fs::write(
        out,
        safetensors::tensor::serialize(views, Some(meta)).unwrap(),
    )
    .unwrap();
}

#[test]
fn model_files_round_trip_and_bad_ones_are_refused() {
    let (_, m) = trained_tiny();
    let dir = common::temp_dir("weights");
    let p32 = dir.join("m32.safetensors");
    let p16 = dir.join("m16.safetensors");
    m.save(&p32, false).unwrap();
    m.save(&p16, true).unwrap();
    let a = Model::load(&p32).unwrap();
    let b = Model::load(&p16).unwrap();
    assert_eq!(a.layout.config, m.layout.config);
    assert_eq!(a.labels, m.labels);
    assert_eq!(a.training["note"], "test");
    for ((x, y), z) in m.params.iter().zip(&a.params).zip(&b.params) {
        assert_eq!(*y, *x as f32 as f64);
        assert!((z - x).abs() <= 1e-3 * x.abs() + 1e-7, "f16 {z} vs {x}");
    }
    assert!(std::fs::metadata(&p16).unwrap().len() < std::fs::metadata(&p32).unwrap().len());
    for (x, y) in m.norm.delta_std.iter().zip(&a.norm.delta_std) {
        assert_eq!(*y, *x as f32 as f64);
    }
    // The alignment recipe travels with the model; a file without one is an older model's
    // (intrinsic ZoomOut, the functional map); a broken one is an error naming the file.
    let recipe = spectralflow::align::AlignRecipe {
        zoomout_extrinsic: 0.5,
        basis_transform: spectralflow::align::BasisTransform::Orthogonal,
    };
    assert_eq!(a.alignment, m.alignment);
    let pr = dir.join("recipe.safetensors");
    Model {
        alignment: recipe,
        ..m.clone()
    }
    .save(&pr, false)
    .unwrap();
    assert_eq!(Model::load(&pr).unwrap().alignment, recipe);
    let old = dir.join("old.safetensors");
    rewrite(&pr, &old, &mut |_, meta| {
        meta.remove("alignment");
    });
    assert_eq!(
        Model::load(&old).unwrap().alignment,
        spectralflow::align::AlignRecipe::LEGACY
    );
    for bad in [
        r#"{"zoomout_extrinsic":-1,"basis_transform":"fmap"}"#,
        r#"{"zoomout_extrinsic":0.5,"basis_transform":"svd"}"#,
        "not json",
    ] {
        let q = dir.join("bad-recipe.safetensors");
        rewrite(&pr, &q, &mut |_, meta| {
            meta.insert("alignment".into(), bad.into());
        });
        let e = Model::load(&q).unwrap_err().to_string();
        assert!(
            e.contains("bad-recipe.safetensors") && e.contains("alignment"),
            "{bad}: {e}"
        );
    }
    // Truncated.
    let bytes = std::fs::read(&p32).unwrap();
    let cut = dir.join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = Model::load(&cut).unwrap_err().to_string();
    assert!(
        e.contains("cut.safetensors") && e.contains("not a safetensors"),
        "{e}"
    );
    // A missing tensor.
    let miss = dir.join("missing.safetensors");
    rewrite(&p32, &miss, &mut |ts, _| {
        ts.retain(|t| t.0 != "blocks.1.mlp.fc.weight")
    });
    let e = Model::load(&miss).unwrap_err().to_string();
    assert!(e.contains("missing tensor `blocks.1.mlp.fc.weight`"), "{e}");
    // A checkpoint of another size: the config says 3 layers, the tensors are of 2.
    let other = dir.join("other.safetensors");
    rewrite(&p32, &other, &mut |_, meta| {
        let mut c: Config = serde_json::from_str(&meta["config"]).unwrap();
        c.coef_dim = 6;
        meta.insert("config".into(), serde_json::to_string(&c).unwrap());
    });
    let e = Model::load(&other).unwrap_err().to_string();
    assert!(
        e.contains("has shape") && e.contains("the config expects"),
        "{e}"
    );
    let more = dir.join("more.safetensors");
    rewrite(&p32, &more, &mut |_, meta| {
        let mut c: Config = serde_json::from_str(&meta["config"]).unwrap();
        c.layers = 1;
        meta.insert("config".into(), serde_json::to_string(&c).unwrap());
    });
    let e = Model::load(&more).unwrap_err().to_string();
    assert!(e.contains("unexpected tensor `blocks.1."), "{e}");
    // Non-finite weights.
    let nan = dir.join("nan.safetensors");
    rewrite(&p32, &nan, &mut |ts, _| {
        let t = ts.iter_mut().find(|t| t.0 == "output.weight").unwrap();
        t.2[..4].copy_from_slice(&f32::NAN.to_le_bytes());
    });
    let e = Model::load(&nan).unwrap_err().to_string();
    assert!(e.contains("`output.weight` entry 0 is not finite"), "{e}");
    // Not a model at all.
    let ds = dir.join("vocab.safetensors");
    rewrite(&p32, &ds, &mut |_, meta| {
        meta.insert("format".into(), "spectralflow-dataset-1".into());
    });
    let e = Model::load(&ds).unwrap_err().to_string();
    assert!(e.contains("expected `spectralflow-denoiser-1`"), "{e}");
}

#[test]
fn guidance_one_is_the_conditional_model_and_zero_ignores_the_action() {
    let (set, m) = trained_tiny();
    let w = set.train[0];
    let mut c0 = set.first_frame(&w);
    m.norm.norm_c0(&mut c0);
    let f = set.feature[0].clone();
    let x: Vec<f64> = (0..8 * 4 * 3).map(|i| (i as f64 * 0.37).sin()).collect();
    let cond = |a: usize| Conditions {
        c0: c0.clone(),
        action: vec![a],
        feature: f.clone(),
    };
    use spectralflow::denoiser::diffusion::guided_eps;
    let g1 = guided_eps(&m.layout, &m.params, &m.schedule, &x, 300.0, &cond(1), 1.0);
    let direct = m
        .layout
        .forward(
            &m.params,
            &spectralflow::denoiser::Inputs {
                x: &x,
                c0: &c0,
                t: &[300.0],
                action: &[1],
                feature: &f,
                skip: &m.schedule.skip(m.config(), &[300.0]),
                out_scale: &m.schedule.out_scale(m.config(), &[300.0]),
            },
        )
        .out;
    assert_eq!(g1, direct);
    // s = 0: the unconditional prediction, whatever the action.
    let a = guided_eps(&m.layout, &m.params, &m.schedule, &x, 300.0, &cond(0), 0.0);
    let b = guided_eps(&m.layout, &m.params, &m.schedule, &x, 300.0, &cond(1), 0.0);
    for (p, q) in a.iter().zip(&b) {
        assert!((p - q).abs() < 1e-12);
    }
    // s = 3 extrapolates: ε_u + 3(ε_c − ε_u).
    let u = m
        .layout
        .forward(
            &m.params,
            &spectralflow::denoiser::Inputs {
                x: &x,
                c0: &c0,
                t: &[300.0],
                action: &[m.config().null_action()],
                feature: &f,
                skip: &m.schedule.skip(m.config(), &[300.0]),
                out_scale: &m.schedule.out_scale(m.config(), &[300.0]),
            },
        )
        .out;
    let g3 = guided_eps(&m.layout, &m.params, &m.schedule, &x, 300.0, &cond(1), 3.0);
    for ((g, c), u) in g3.iter().zip(&direct).zip(&u) {
        assert!((g - (u + 3.0 * (c - u))).abs() < 1e-12);
    }
}

/// Windows counted by hand: a 25-frame model gives 25 frames from one window and 24 more from
/// each next one (it shares its first frame with the frame before it).
#[test]
fn rollout_window_counts() {
    use spectralflow::denoiser::diffusion::{rollout_frames, rollout_windows, window_seed};
    for (frames, windows) in [(1, 1), (25, 1), (26, 2), (49, 2), (50, 3), (73, 3), (74, 4)] {
        assert_eq!(rollout_windows(frames, 25), windows, "{frames} frames");
        // The last window reaches `frames`, the one before it does not.
        assert!(
            rollout_frames(windows - 1, 25) >= frames
                && (windows == 1 || rollout_frames(windows - 2, 25) < frames)
        );
    }
    assert_eq!((rollout_frames(0, 25), rollout_frames(2, 25)), (25, 73));
    assert_eq!(window_seed(7, 0), 7, "one window keeps the caller's seed");
    assert_ne!(window_seed(7, 1), window_seed(7, 2));
}

/// A rollout chains each window onto the last frame drawn, sample by sample: checked against a
/// draw whose output is a known function of its first frames, its seed and the frame (with a
/// frame 0 that is not zero, as an unanchored draw's is).
#[test]
fn a_rollout_draws_each_window_from_the_last_frame_before_it() {
    use spectralflow::denoiser::diffusion::{rollout, window_seed};
    // Each sample starts from its own first frame, `[n, m]`.
    let (c0, n, window, frames, seed) = (vec![1.0, -2.0, 3.0, 0.5], 2usize, 4usize, 10usize, 5u64);
    let m = c0.len() / n;
    // x[s, f, j] = 0.1·first[s, j] + seed/1e6 + (s + 1)·f·(j + 1) + 0.5
    let value = |first: f64, seed: u64, s: usize, f: usize, j: usize| {
        0.1 * first + (seed % 1000) as f64 * 1e-3 + ((s + 1) * f * (j + 1)) as f64 + 0.5
    };
    let mut calls = Vec::new();
    // Motion history at lags 1 and 3: window 0 gets the given one, later windows the drawn frames'.
    let (lags, history0) = ([1usize, 3], vec![0.25, -0.5, 1.5, 2.0, 3.0, 4.0, -1.0, 7.0]);
    let mut hists = Vec::new();
    let delta = rollout(
        &c0,
        &history0,
        &lags,
        n,
        frames,
        window,
        0,
        seed,
        |w, firsts: &[f64], hist: &[f64], sd| -> Result<Vec<f64>, ()> {
            calls.push((w, firsts.to_vec(), sd));
            hists.push(hist.to_vec());
            Ok((0..n)
                .flat_map(|s| (0..window).flat_map(move |f| (0..m).map(move |j| (s, f, j))))
                .map(|(s, f, j)| value(firsts[s * m + j], sd, s, f, j))
                .collect())
        },
    )
    .unwrap();
    assert_eq!(delta.len(), n * frames * m);
    assert_eq!(calls.len(), 3, "4 + 3 + 3 frames");
    let at = |s: usize, f: usize, j: usize| delta[(s * frames + f) * m + j];
    for ((w, firsts, sd), hist) in calls.iter().zip(&hists) {
        assert_eq!(*sd, window_seed(seed, *w));
        // Window w starts where the frames before it end: frame 0, 3 and 6.
        let start = if *w == 0 { 0 } else { 3 * w };
        for s in 0..n {
            for (li, &l) in lags.iter().enumerate() {
                for j in 0..m {
                    let want = if *w == 0 {
                        history0[s * 2 * m + li * m + j]
                    } else {
                        at(s, start - l, j) - at(s, start, j)
                    };
                    assert!(
                        (hist[s * 2 * m + li * m + j] - want).abs() < 1e-12,
                        "window {w} sample {s} lag {l}: history {} vs {want}",
                        hist[s * 2 * m + li * m + j]
                    );
                }
            }
        }
        for s in 0..n {
            for j in 0..m {
                let last = if *w == 0 { 0.0 } else { at(s, start, j) };
                assert!(
                    (firsts[s * m + j] - (c0[s * m + j] + last)).abs() < 1e-12,
                    "window {w} sample {s}: first frame"
                );
                for f in 0..window.min(frames - start) {
                    // Window 0 as drawn; later ones relative to their own frame 0, added to the last frame.
                    let want = if *w == 0 {
                        value(firsts[s * m + j], *sd, s, f, j)
                    } else {
                        last + value(firsts[s * m + j], *sd, s, f, j)
                            - value(firsts[s * m + j], *sd, s, 0, j)
                    };
                    assert!(
                        (at(s, start + f, j) - want).abs() < 1e-9,
                        "window {w} sample {s} frame {f} entry {j}: {} vs {want}",
                        at(s, start + f, j)
                    );
                }
            }
        }
    }
    // One window cut short is window 0's first frames.
    let short = rollout(
        &c0,
        &[],
        &[],
        n,
        3,
        window,
        0,
        seed,
        |_, firsts: &[f64], _: &[f64], sd| -> Result<Vec<f64>, ()> {
            Ok((0..n)
                .flat_map(|s| (0..window).flat_map(move |f| (0..m).map(move |j| (s, f, j))))
                .map(|(s, f, j)| value(firsts[s * m + j], sd, s, f, j))
                .collect())
        },
    )
    .unwrap();
    assert_eq!(short.len(), n * 3 * m);
    assert!((short[(3 + 2) * m + 1] - value(c0[m + 1], seed, 1, 2, 1)).abs() < 1e-12);
}

/// Easing a later window in: its first step becomes the step into the seam, the excess of the
/// step it drew fades out with raised-cosine weights (computed by hand), and from `ease` frames
/// after the seam on it is as drawn; in a rollout every later window is joined so.
#[test]
fn a_later_window_is_eased_in_from_the_step_before_it() {
    use spectralflow::denoiser::diffusion::{ease_seam, rollout};
    let m = 2;
    // Frames 0–3 step by (1, −1); the window from frame 3 jolts by (5, 2), then steps (0.5, 0.5).
    let mut drawn = vec![0.0; 11 * m];
    for f in 0..=10 {
        let (a, b) = if f <= 3 {
            (f as f64, -(f as f64))
        } else {
            (8.0 + 0.5 * (f - 4) as f64, -1.0 + 0.5 * (f - 4) as f64)
        };
        drawn[f * m] = a;
        drawn[f * m + 1] = b;
    }
    let mut d = drawn.clone();
    ease_seam(&mut d, m, 3, 7, 5);
    // Excess (5, 2) − (1, −1) = (4, 3), removed with weights 1, (1 + cos π/4)/2, 1/2, (1 − cos π/4)/2.
    let w = [
        1.0,
        0.853_553_390_593,
        0.5,
        0.146_446_609_407,
        0.0,
        0.0,
        0.0,
    ];
    for f in 0..=10 {
        let wf = if f <= 3 { 0.0 } else { w[f - 4] };
        for (j, e) in [4.0, 3.0].iter().enumerate() {
            assert!(
                (d[f * m + j] - (drawn[f * m + j] - wf * e)).abs() < 1e-9,
                "frame {f} entry {j}: {} vs {}",
                d[f * m + j],
                drawn[f * m + j] - wf * e
            );
        }
    }
    assert!(
        (d[4 * m] - d[3 * m] - 1.0).abs() < 1e-12
            && (d[4 * m + 1] - d[3 * m + 1] + 1.0).abs() < 1e-12,
        "the first step carries on the one before"
    );
    // Off, or a window cut short: nothing past what it adds is touched.
    for ease in [0, 1] {
        let mut e = drawn.clone();
        ease_seam(&mut e, m, 3, 7, ease);
        assert_eq!(e, drawn);
    }
    let mut e = drawn.clone();
    ease_seam(&mut e, m, 3, 2, 5);
    assert_eq!(&e[..4 * m], &drawn[..4 * m]);
    assert!((e[5 * m] - (drawn[5 * m] - w[1] * 4.0)).abs() < 1e-9 && e[6 * m..] == drawn[6 * m..]);

    // A rollout of 3 windows of 5 frames whose draws jolt at their first step: each later
    // window's first step is the step before it, and from `ease` frames after its seam on the
    // motion steps as the un-eased rollout does.
    let (n, window, frames, ease) = (2usize, 5usize, 13usize, 3usize);
    let c0 = vec![0.0; n * m];
    let draw = |_: usize, _: &[f64], _: &[f64], sd: u64| -> Result<Vec<f64>, ()> {
        Ok((0..n * window * m)
            .map(|i| {
                let (s, f, j) = (i / (window * m), (i / m) % window, i % m);
                if f == 0 {
                    0.0
                } else {
                    3.0 + (sd % 7) as f64 + (s + j + 1) as f64 * f as f64
                }
            })
            .collect())
    };
    let (plain, eased) = (
        rollout(&c0, &[], &[], n, frames, window, 0, 9, draw).unwrap(),
        rollout(&c0, &[], &[], n, frames, window, ease, 9, draw).unwrap(),
    );
    let step = |x: &[f64], s: usize, f: usize, j: usize| {
        x[(s * frames + f + 1) * m + j] - x[(s * frames + f) * m + j]
    };
    for s in 0..n {
        for j in 0..m {
            for seam in [4, 8] {
                assert!(
                    (step(&eased, s, seam, j) - step(&eased, s, seam - 1, j)).abs() < 1e-9,
                    "sample {s} entry {j}: the step at seam {seam}"
                );
                assert!(
                    (step(&plain, s, seam, j) - step(&plain, s, seam - 1, j)).abs() > 1.0,
                    "the draws jolt"
                );
                for f in seam + ease..(seam + 4).min(frames - 1) {
                    assert!(
                        (step(&eased, s, f, j) - step(&plain, s, f, j)).abs() < 1e-9,
                        "sample {s} frame {f}: as drawn past the easing"
                    );
                }
            }
        }
    }
}

/// The pace of a window is its mean step decoded through the body's Gram matrix (computed by
/// hand), and `draw_at_pace` keeps each gait sample's pace: it tries larger scales while a
/// sample is too slow and smaller ones while one is too fast, in that order, keeps for each
/// sample the draw nearest its target, leaves a sample with no target at the first draw and
/// draws once when every sample is within the tolerance.
#[test]
fn a_later_gait_window_is_drawn_at_the_scale_that_keeps_its_pace() {
    use spectralflow::denoiser::diffusion::{draw_at_pace, pace, Pace};
    // k = 2: three frames stepping (3, 0, 0 | 4, 0, 0) each, Gram diag(1, 4): each step decodes
    // to √(3² · 1 + 4² · 4) = √73; a still frame pair counts as a zero step.
    let k = 2;
    let gram = [1.0, 0.0, 0.0, 4.0];
    let step = [3.0, 0.0, 0.0, 4.0, 0.0, 0.0];
    let x: Vec<f64> = (0..3)
        .flat_map(|f| step.iter().map(move |v| v * f as f64))
        .collect();
    assert!((pace(&x, k, &gram) - 73f64.sqrt()).abs() < 1e-12);
    let held: Vec<f64> = [&x[..], &x[12..]].concat();
    assert!((pace(&held, k, &gram) - 2.0 * 73f64.sqrt() / 3.0).abs() < 1e-12);
    assert_eq!(pace(&x[..6], k, &gram), 0.0);

    // Four samples, one entry per frame, two frames: sample s drawn at guidance g steps by g·b_s,
    // so its pace is g·b_s. Targets: sample 0 kept at 1.5, sample 1 needs 2.5, sample 2 needs 1,
    // sample 3 is no gait (its pace is far off, but it keeps the first draw).
    let b = [1.0, 1.0, 1.0, 5.0];
    let per = 2;
    let calls = std::cell::RefCell::new(Vec::new());
    let draw = |g: f64| -> Result<Vec<f64>, ()> {
        calls.borrow_mut().push(g);
        Ok(b.iter().flat_map(|&bs| [0.0, g * bs]).collect())
    };
    let measure = |_: usize, w: &[f64]| (w[1] - w[0]).abs();
    let p = Pace {
        scales: vec![1.0, 1.5, 2.0, 2.5],
        tolerance: 1.2,
    };
    let target = [Some(1.5), Some(2.5), Some(1.0), None];
    let (x, chosen) = draw_at_pace(4, per, 1.5, &target, &p, measure, draw).unwrap();
    assert_eq!(chosen, vec![1.5, 2.5, 1.0, 1.5]);
    assert_eq!(
        *calls.borrow(),
        vec![1.5, 2.0, 2.5, 1.0],
        "up while one is slow (2 is 0.8× the target: still slow), then down"
    );
    assert_eq!(x, vec![0.0, 1.5, 0.0, 2.5, 0.0, 1.0, 0.0, 7.5]);
    // Within the tolerance (×1.2) nothing more is drawn; a scale set with nothing above the start
    // leaves the slow sample at the nearest draw it has.
    calls.borrow_mut().clear();
    let (_, chosen) = draw_at_pace(
        4,
        per,
        1.5,
        &[Some(1.7), Some(1.3), None, None],
        &p,
        measure,
        draw,
    )
    .unwrap();
    assert_eq!((chosen, calls.borrow().clone()), (vec![1.5; 4], vec![1.5]));
    calls.borrow_mut().clear();
    let low = Pace {
        scales: vec![1.0, 1.5],
        tolerance: 1.2,
    };
    let (_, chosen) = draw_at_pace(
        4,
        per,
        1.5,
        &[Some(3.0), None, None, None],
        &low,
        measure,
        draw,
    )
    .unwrap();
    assert_eq!((chosen, calls.borrow().clone()), (vec![1.5; 4], vec![1.5]));
    // Over- and undershoot: the nearer by ratio wins (target 2.2: 2 is ×0.91, 2.5 ×1.14).
    calls.borrow_mut().clear();
    let (_, chosen) = draw_at_pace(
        4,
        per,
        1.5,
        &[Some(2.2), None, None, None],
        &Pace {
            scales: vec![2.0, 2.5],
            tolerance: 1.05,
        },
        measure,
        draw,
    )
    .unwrap();
    assert_eq!(
        (chosen[0], calls.borrow().clone()),
        (2.0, vec![1.5, 2.0, 2.5])
    );
    // The walk and run keep their pace; idling and grazing do not.
    use spectralflow::data::actions::is_gait;
    assert!(
        is_gait("walk")
            && is_gait("run")
            && !is_gait("idle")
            && !is_gait("eat")
            && !is_gait("jump")
    );
}

/// One-shot actions go past their window by holding each sample's last frame.
#[test]
fn a_held_motion_repeats_each_samples_last_frame() {
    use spectralflow::denoiser::diffusion::hold_last;
    // Two samples of 3 frames × 2 entries: sample s frame f entry j = 10s + 2f + j.
    let d: Vec<f64> = (0..2)
        .flat_map(|s| (0..3).flat_map(move |f| (0..2).map(move |j| (10 * s + 2 * f + j) as f64)))
        .collect();
    let h = hold_last(&d, 2, 3, 5, 2);
    assert_eq!(
        h,
        vec![
            0., 1., 2., 3., 4., 5., 4., 5., 4., 5., 10., 11., 12., 13., 14., 15., 14., 15., 14.,
            15.
        ]
    );
    assert_eq!(hold_last(&d, 2, 3, 3, 2), d);
    use spectralflow::data::actions::{is_cyclic, ACTIONS, CYCLIC};
    assert!(
        CYCLIC.iter().all(|l| ACTIONS.contains(l)),
        "the looping labels are canonical ones"
    );
    assert!(
        is_cyclic("walk")
            && is_cyclic("run")
            && !is_cyclic("death")
            && !is_cyclic("jump")
            && !is_cyclic("moonwalk")
    );
}

/// A window's motion history is the offset of the frames its lags before its first one: exact
/// on stored windows (clamped at a clip's start, wrapped round a loop, none for a clip stored as
/// one window), and on augmented ones at the window's own resampled time; `make_batch` puts it
/// after the first frame, normalized as offsets.
#[test]
fn motion_history_is_the_offset_of_the_frames_before_a_window() {
    use spectralflow::denoiser::train::{make_batch, WindowRef};
    let (k, t) = (2, 6);
    let m = k * 3;
    let v: Vec<f64> = (0..m).map(|j| 0.1 + 0.05 * j as f64).collect();
    // Clip 0: linear in time, 60 frames; clip 1: a 12-frame loop; clip 2: stored as one window.
    let linear: Vec<Vec<f64>> = (0..60)
        .map(|f| v.iter().map(|x| f as f64 * x).collect())
        .collect();
    let looped: Vec<Vec<f64>> = (0..12)
        .map(|f| {
            (0..m)
                .map(|j| (f as f64 / 12.0 * std::f64::consts::TAU + j as f64).sin())
                .collect()
        })
        .collect();
    let fixed: Vec<Vec<f64>> = (0..t).map(|f| vec![f as f64; m]).collect();
    let clips = vec![
        Clip {
            identity: 0,
            action: 0,
            frames: linear.clone(),
            cyclic: false,
            free: true,
        },
        Clip {
            identity: 0,
            action: 0,
            frames: looped.clone(),
            cyclic: true,
            free: true,
        },
        Clip {
            identity: 0,
            action: 0,
            frames: fixed,
            cyclic: false,
            free: false,
        },
    ];
    let c_star = vec![vec![0.3; m]];
    let set = synthetic_set(
        k,
        t,
        vec!["walk".into()],
        c_star.clone(),
        vec![vec![0.0; k]],
        1,
        clips,
        1,
    );
    let lags = [2usize, 5];
    let diff = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x - y).collect::<Vec<f64>>();
    // Stored windows.
    let h = set.history(&WindowRef { clip: 0, start: 10 }, &lags);
    assert_eq!(
        h,
        [diff(&linear[8], &linear[10]), diff(&linear[5], &linear[10])].concat()
    );
    let h = set.history(&WindowRef { clip: 0, start: 3 }, &lags);
    assert_eq!(
        h,
        [diff(&linear[1], &linear[3]), diff(&linear[0], &linear[3])].concat(),
        "clamped at the clip's first frame"
    );
    let h = set.history(&WindowRef { clip: 1, start: 1 }, &lags);
    assert_eq!(
        h,
        [diff(&looped[11], &looped[1]), diff(&looped[8], &looped[1])].concat(),
        "wrapped round the loop"
    );
    assert!(
        set.history(&WindowRef { clip: 2, start: 0 }, &lags)
            .iter()
            .all(|&x| x == 0.0),
        "a clip stored as one window has no frames before it"
    );
    assert!(set
        .history(&WindowRef { clip: 0, start: 10 }, &[])
        .is_empty());
    // Augmented windows of the linear clip: the start and the speed are read back from the
    // first frame and the first step, and the history must be the frames `lag · speed` before.
    let mut rng = Rng::new(3);
    let mut clamped = 0;
    for _ in 0..200 {
        let (delta, c0, hist) =
            set.augmented_with_history(&WindowRef { clip: 0, start: 0 }, &mut rng, &lags);
        let start = (c0[0] - c_star[0][0]) / v[0];
        let speed = delta[m] / v[0];
        assert!((0.79..1.26).contains(&speed), "speed {speed}");
        for (li, &l) in lags.iter().enumerate() {
            let back = (start - l as f64 * speed).max(0.0);
            clamped += usize::from(start < l as f64 * speed);
            for j in 0..m {
                let want = (back - start) * v[j];
                assert!(
                    (hist[li * m + j] - want).abs() < 1e-9,
                    "lag {l} entry {j}: {} vs {want}",
                    hist[li * m + j]
                );
            }
        }
    }
    assert!(
        clamped < 40,
        "most draws start past the lags ({clamped} clamped)"
    );
    // In a batch: [first frame normalized as Ĉ_0 | history normalized as offsets].
    let cfg = Config {
        prediction: spectralflow::denoiser::model::Prediction::X0,
        first_frame_condition: true,
        eps_skip: false,
        history: lags.to_vec(),
        ..tiny_config(false)
    };
    let cfg = Config {
        k,
        frames: t,
        ..cfg
    };
    assert_eq!(cfg.condition_width(), 3 * m);
    let norm = set.normalization_for(true);
    let w = WindowRef { clip: 0, start: 10 };
    let b = make_batch(&set, &[w], &norm, &cfg, None);
    assert_eq!(b.c0.len(), 3 * m);
    let mut first = set.first_frame(&w);
    norm.norm_c0(&mut first);
    let mut hist = set.history(&w, &lags);
    norm.norm_delta(&mut hist);
    assert_eq!(b.c0, [first, hist].concat());
}

/// A rest-pose sample learns a window that opens its clip or starts near the rest pose:
/// `Start::ClipStart` resamples from frame 0 (linear clip: the first frame is the clip's, each
/// step the drawn speed; a loop from its frame 0; a clip stored as one window its stored window),
/// `Start::NearerRest` keeps the draw when its first frame lies nearer the rest pose than frame 0
/// does and opens the clip otherwise, the rest opening only for a clip that opens at rest, the
/// default draw is unchanged, and `make_batch_from` swaps in the chosen window.
#[test]
fn a_rest_pose_sample_learns_a_window_that_opens_its_clip_or_starts_near_rest() {
    use spectralflow::denoiser::train::{make_batch, make_batch_from, Start, WindowRef};
    let (k, t) = (2, 6);
    let m = k * 3;
    let v: Vec<f64> = (0..m).map(|j| 0.1 + 0.05 * j as f64).collect();
    let linear: Vec<Vec<f64>> = (0..60)
        .map(|f| v.iter().map(|x| 1.0 + f as f64 * x).collect())
        .collect();
    let looped: Vec<Vec<f64>> = (0..12)
        .map(|f| {
            (0..m)
                .map(|j| (f as f64 / 12.0 * std::f64::consts::TAU + j as f64).sin())
                .collect()
        })
        .collect();
    let fixed: Vec<Vec<f64>> = (0..t + 4).map(|f| vec![(f * f) as f64; m]).collect();
    // Frame f is (f − 10)·v from the rest pose: frame 0 lies at 10|v|, frames 1..19 nearer.
    let dip: Vec<Vec<f64>> = (0..60)
        .map(|f| v.iter().map(|x| (f as f64 - 10.0) * x).collect())
        .collect();
    let clips = vec![
        Clip {
            identity: 0,
            action: 0,
            frames: linear.clone(),
            cyclic: false,
            free: true,
        },
        Clip {
            identity: 0,
            action: 0,
            frames: looped.clone(),
            cyclic: true,
            free: true,
        },
        Clip {
            identity: 0,
            action: 0,
            frames: fixed,
            cyclic: false,
            free: false,
        },
        Clip {
            identity: 0,
            action: 0,
            frames: dip,
            cyclic: false,
            free: true,
        },
    ];
    let c_star = vec![vec![0.3; m]];
    let set = synthetic_set(
        k,
        t,
        vec!["eat".into()],
        c_star.clone(),
        vec![vec![0.0; k]],
        1,
        clips,
        1,
    );
    let mut rng = Rng::new(11);
    for _ in 0..50 {
        let (delta, c0, _) = set.augmented_from(
            &WindowRef { clip: 0, start: 30 },
            &mut rng,
            &[],
            Start::ClipStart,
        );
        for j in 0..m {
            assert!(
                (c0[j] - (c_star[0][j] + linear[0][j])).abs() < 1e-12,
                "the first frame is the clip's frame 0"
            );
        }
        let speed = delta[m] / v[0];
        assert!((0.79..1.26).contains(&speed), "speed {speed}");
        for f in 0..t {
            for j in 0..m {
                assert!(
                    (delta[f * m + j] - f as f64 * speed * v[j]).abs() < 1e-9,
                    "frame {f} entry {j}"
                );
            }
        }
        let (_, c0, _) = set.augmented_from(
            &WindowRef { clip: 1, start: 7 },
            &mut rng,
            &[],
            Start::ClipStart,
        );
        for j in 0..m {
            assert!(
                (c0[j] - (c_star[0][j] + looped[0][j])).abs() < 1e-12,
                "a loop opens at its frame 0"
            );
        }
    }
    let stored = WindowRef { clip: 2, start: 3 };
    let opening = WindowRef { clip: 2, start: 0 };
    let (delta, c0, _) = set.augmented_from(&stored, &mut rng, &[], Start::ClipStart);
    assert_eq!(
        (delta, c0),
        (set.window(&opening), set.first_frame(&opening))
    );
    // The stored clip's frame 0 is the rest pose itself: nearer than any other.
    assert_eq!(set.stored_from(&stored, Start::NearerRest).start, 0);
    assert_eq!(
        set.stored_from(&WindowRef { clip: 3, start: 15 }, Start::NearerRest)
            .start,
        15,
        "frame 15 lies nearer the rest pose than frame 0"
    );
    assert_eq!(
        set.stored_from(&WindowRef { clip: 3, start: 25 }, Start::NearerRest)
            .start,
        0,
        "frame 25 lies farther"
    );
    // Nearer: the same draw as the default where its start (read back from the first frame) is
    // nearer the rest pose than frame 0, the clip's opening elsewhere.
    let (mut a, mut b) = (Rng::new(5), Rng::new(5));
    let (mut kept, mut opened) = (0, 0);
    for _ in 0..200 {
        let w = WindowRef { clip: 3, start: 12 };
        let drawn = set.augmented_from(&w, &mut a, &[], Start::Drawn);
        let near = set.augmented_from(&w, &mut b, &[], Start::NearerRest);
        let start = (drawn.1[0] - c_star[0][0]) / v[0] + 10.0;
        if (start - 10.0).abs() < 10.0 {
            assert_eq!(
                near, drawn,
                "start {start} is nearer the rest pose than frame 0"
            );
            kept += 1;
        } else {
            assert!(
                (near.1[0] - (c_star[0][0] - 10.0 * v[0])).abs() < 1e-12,
                "start {start}: the clip's frame 0"
            );
            opened += 1;
        }
    }
    assert!(
        kept > 20 && opened > 20,
        "both cases drawn ({kept} kept, {opened} opened)"
    );
    // Rest opening: a clip whose frame 0 is within a tenth of its farthest frame's distance
    // from the rest pose opens there (the stored clip: frame 0 is the rest pose; the linear one:
    // |1| against |1 + 59v|, 0.066 of it); the dip (10|v| against 49|v|) and the loop do not.
    assert_eq!(
        (0..4).map(|c| set.opens_at_rest(c)).collect::<Vec<_>>(),
        [true, false, true, false]
    );
    assert_eq!(set.stored_from(&stored, Start::RestOpening).start, 0);
    assert_eq!(
        set.stored_from(&WindowRef { clip: 3, start: 25 }, Start::RestOpening)
            .start,
        25,
        "the dip keeps frame 25, which nearer opens"
    );
    for (clip, like) in [(0, Start::ClipStart), (1, Start::Drawn), (3, Start::Drawn)] {
        let (mut a, mut b) = (Rng::new(9), Rng::new(9));
        for _ in 0..20 {
            let w = WindowRef { clip, start: 4 };
            assert_eq!(
                set.augmented_from(&w, &mut a, &[], Start::RestOpening),
                set.augmented_from(&w, &mut b, &[], like),
                "clip {clip}"
            );
        }
    }
    // Without a choice the draw is `augmented_with_history`'s, random number for random number.
    let (mut a, mut b) = (Rng::new(5), Rng::new(5));
    for _ in 0..20 {
        let w = WindowRef { clip: 0, start: 12 };
        assert_eq!(
            set.augmented_from(&w, &mut a, &[], Start::Drawn),
            set.augmented_with_history(&w, &mut b, &[])
        );
    }
    // In a batch: the window is replaced by the chosen one, the other kept.
    let cfg = Config {
        prediction: spectralflow::denoiser::model::Prediction::X0,
        first_frame_condition: true,
        eps_skip: false,
        ..tiny_config(false)
    };
    let cfg = Config {
        k,
        frames: t,
        ..cfg
    };
    let norm = set.normalization_for(true);
    let ws = [
        WindowRef { clip: 0, start: 20 },
        WindowRef { clip: 0, start: 20 },
        WindowRef { clip: 3, start: 30 },
    ];
    let b = make_batch_from(
        &set,
        &ws,
        &[Start::ClipStart, Start::Drawn, Start::NearerRest],
        &norm,
        &cfg,
        None,
    );
    let want = make_batch(
        &set,
        &[
            WindowRef { clip: 0, start: 0 },
            ws[1],
            WindowRef { clip: 3, start: 0 },
        ],
        &norm,
        &cfg,
        None,
    );
    assert_eq!((b.x0, b.c0), (want.x0, want.c0));
}

/// A history needs the first frame as a condition and lags a rollout's previous window holds.
#[test]
fn motion_history_lags_are_validated() {
    let ok = Config {
        prediction: spectralflow::denoiser::model::Prediction::X0,
        first_frame_condition: true,
        eps_skip: false,
        history: vec![2, 4],
        ..tiny_config(false)
    };
    assert!(ok.validate().is_ok());
    assert_eq!(ok.condition_width(), 3 * ok.k * 3);
    for (bad, why) in [
        (vec![4, 2], "descending"),
        (vec![0], "zero"),
        (vec![8], "the window's length"),
        (vec![2, 2], "repeated"),
    ] {
        assert!(
            Config {
                history: bad,
                ..ok.clone()
            }
            .validate()
            .is_err(),
            "{why}"
        );
    }
    let e = Config {
        first_frame_condition: false,
        ..ok.clone()
    }
    .validate()
    .unwrap_err();
    assert!(e.contains("first frame"), "{e}");
}
