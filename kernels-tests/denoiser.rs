//! The WGSL denoiser forward (`src/gpu/denoiser.rs`: linear, layernorm, attention, embed
//! kernels) against the f64 CPU reference `Layout::forward`, on the shipped model and on small
//! random models that exercise the other paths (no shape tokens, the ε-skip, shapes that are no
//! multiple of the 16-wide tiles). Tolerance: f32 against f64 through 4 blocks,
//! `max |gpu − cpu| ≤ 2e-5 · max |cpu|` (measured on lavapipe: 2e-7 – 7e-7; printed by each test).

use spectralflow::denoiser::model::{Config, Inputs, Layout, Prediction};
use spectralflow::denoiser::rng::Rng;
use spectralflow::denoiser::Model;
use spectralflow::gpu::denoiser::GpuDenoiser;

use super::{gpu, subgroup_gpu};

/// `(x, c0, features, timesteps, actions, t_embed)` inputs of one batch, as [`inputs`] draws them.
type BatchInputs = (Vec<f64>, Vec<f64>, Vec<f64>, Vec<usize>, Vec<f64>, Vec<f64>);

/// Random inputs for batch `b`: x and c0 standard normal, features ~N(0, 1), timesteps spread
/// over the schedule, actions cycling through the vocabulary and its "no action" row.
fn inputs(cfg: &Config, b: usize, seed: u64) -> BatchInputs {
    let mut r = Rng::new(seed);
    let (k, t) = (cfg.k, cfg.frames);
    let x: Vec<f64> = (0..b * t * k * 3).map(|_| r.gaussian()).collect();
    let c0: Vec<f64> = (0..b * cfg.condition_width())
        .map(|_| r.gaussian())
        .collect();
    let ts: Vec<f64> = (0..b).map(|i| ((i * 997 + 13) % 1000) as f64).collect();
    let act: Vec<usize> = (0..b).map(|i| i % (cfg.actions + 1)).collect();
    let feat: Vec<f64> = if cfg.shape_feature {
        (0..b * k * cfg.feature_dim).map(|_| r.gaussian()).collect()
    } else {
        Vec::new()
    };
    let skip: Vec<f64> = if cfg.eps_skip {
        (0..b).map(|i| 0.3 + 0.1 * i as f64).collect()
    } else {
        spectralflow::denoiser::Schedule::ddpm().skip(cfg, &ts)
    };
    (x, c0, ts, act, feat, skip)
}

/// The output scales of an x₀-skip model at timesteps `ts` (else empty).
fn scales(cfg: &Config, ts: &[f64]) -> Vec<f64> {
    spectralflow::denoiser::Schedule::ddpm().out_scale(cfg, ts)
}

/// `max |ref|`: the scale every tolerance below is relative to.
fn max_abs(want: &[f64]) -> f64 {
    want.iter().fold(0.0f64, |m, v| m.max(v.abs()))
}

/// `max |gpu − ref|` of a device result against a reference.
fn max_err<A: Copy + Into<f64>, B: Copy + Into<f64>>(got: &[A], want: &[B]) -> f64 {
    got.iter()
        .zip(want)
        .map(|(&a, &b)| (a.into() - b.into()).abs())
        .fold(0.0, f64::max)
}

fn check(name: &str, layout: &Layout, params: &[f64], b: usize, seed: u64) {
    let Some(g) = gpu() else { return };
    let (x, c0, ts, act, feat, skip) = inputs(&layout.config, b, seed);
    let scale = scales(&layout.config, &ts);
    let inp = Inputs {
        x: &x,
        c0: &c0,
        t: &ts,
        action: &act,
        feature: &feat,
        skip: &skip,
        out_scale: &scale,
    };
    let want = layout.forward(params, &inp).out;
    let den = GpuDenoiser::new(g, layout, params).unwrap();
    let got = den.forward(g, &inp).unwrap();
    assert_eq!(got.len(), want.len());
    let scale = max_abs(&want);
    let err = max_err(&got, &want);
    eprintln!(
        "{name}: batch {b}, max |gpu − cpu| = {err:.2e} ({:.2e} of max |ε̂| = {scale:.3})",
        err / scale
    );
    assert!(
        err <= 2e-5 * scale,
        "{name}: GPU forward off the CPU reference by {err:.3e} (max |ε̂| {scale:.3})"
    );
}

#[test]
fn shipped_denoiser_forward_matches_the_cpu_reference() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser.safetensors");
    let m = Model::load(&path).unwrap();
    check("shipped model", &m.layout, &m.params, 3, 1);
    check("shipped model", &m.layout, &m.params, 1, 2);
}

#[test]
fn small_models_without_shape_tokens_and_with_the_skip_match() {
    let base = odd_config();
    for (name, cfg) in [
        ("odd shapes", base.clone()),
        (
            "no shape tokens",
            Config {
                shape_feature: false,
                ..base.clone()
            },
        ),
        (
            "eps skip",
            Config {
                eps_skip: true,
                ..base.clone()
            },
        ),
        (
            "x0, first frame as a condition",
            Config {
                prediction: Prediction::X0,
                first_frame_condition: true,
                ..base.clone()
            },
        ),
        (
            "x0, no shape tokens",
            Config {
                prediction: Prediction::X0,
                shape_feature: false,
                ..base.clone()
            },
        ),
        (
            "x0 with the x0 skip",
            Config {
                prediction: Prediction::X0,
                first_frame_condition: true,
                x0_skip: true,
                ..base.clone()
            },
        ),
        (
            "x0 skip, band-limited",
            Config {
                prediction: Prediction::X0,
                first_frame_condition: true,
                x0_skip: true,
                band_limit: 4,
                ..base.clone()
            },
        ),
        (
            "first frame as a condition",
            Config {
                first_frame_condition: true,
                ..base.clone()
            },
        ),
        (
            "x0, motion history",
            Config {
                prediction: Prediction::X0,
                first_frame_condition: true,
                history: vec![1, 4],
                ..base.clone()
            },
        ),
    ] {
        let layout = Layout::new(&cfg);
        let params = lively(&layout);
        check(name, &layout, &params, 5, 4);
    }
}

/// A small ε model whose sizes are no multiple of the kernels' tiles (k 6, T 7, d 3, 3 heads).
fn odd_config() -> Config {
    Config {
        k: 6,
        frames: 7,
        coef_dim: 3,
        layers: 2,
        heads: 3,
        mlp_ratio: 2,
        feature_dim: 5,
        actions: 4,
        shape_feature: true,
        eps_skip: false,
        prediction: Default::default(),
        first_frame_condition: false,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    }
}

/// Parameters larger than the initialization (whose scales are tiny), so every layer matters.
fn lively(layout: &Layout) -> Vec<f64> {
    let mut r = Rng::new(9);
    layout
        .init(3)
        .iter()
        .map(|p| p + 0.2 * r.gaussian())
        .collect()
}

#[test]
fn bad_inputs_are_errors_naming_the_op() {
    let Some(g) = gpu() else { return };
    let cfg = Config {
        k: 4,
        frames: 5,
        coef_dim: 2,
        layers: 1,
        heads: 2,
        mlp_ratio: 2,
        feature_dim: 3,
        actions: 2,
        shape_feature: true,
        eps_skip: false,
        prediction: Default::default(),
        first_frame_condition: false,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    };
    let layout = Layout::new(&cfg);
    let params = layout.init(1);
    let den = GpuDenoiser::new(g, &layout, &params).unwrap();
    let (x, c0, ts, act, feat, _) = inputs(&cfg, 2, 3);
    let short = &x[..x.len() - 1];
    let e = den
        .forward(
            g,
            &Inputs {
                x: short,
                c0: &c0,
                t: &ts,
                action: &act,
                feature: &feat,
                skip: &[],
                out_scale: &[],
            },
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("denoiser"), "{e}");
    let e = den
        .forward(
            g,
            &Inputs {
                x: &x,
                c0: &c0,
                t: &ts,
                action: &[0, 7],
                feature: &feat,
                skip: &[],
                out_scale: &[],
            },
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("action index 7"), "{e}");
    assert!(GpuDenoiser::new(g, &layout, &params[1..]).is_err());
}

/// The first `n` Gaussians of the GPU stream for `seed` (the `init` entry) against the CPU's
/// `Rng::gaussian`.
#[test]
fn gpu_noise_is_the_cpu_stream() {
    use spectralflow::denoiser::diffusion::Conditions;
    use spectralflow::denoiser::{Sampler, Schedule};
    let Some(g) = gpu() else { return };
    // A sampler with zero steps of denoising is not possible; read the noise through a
    // 1-step DDIM with η = 0 on a model whose output is 0 (all parameters 0): then
    // x₀ = x_T / √ᾱ_t exactly, so x_T = x₀ · √ᾱ_t.
    let cfg = Config {
        k: 4,
        frames: 6,
        coef_dim: 2,
        layers: 1,
        heads: 2,
        mlp_ratio: 2,
        feature_dim: 3,
        actions: 2,
        shape_feature: false,
        eps_skip: false,
        prediction: Default::default(),
        first_frame_condition: false,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    };
    let layout = Layout::new(&cfg);
    let zeros = vec![0.0; layout.len];
    let den = GpuDenoiser::new(g, &layout, &zeros).unwrap();
    let schedule = Schedule::linear(1000, 1e-4, 0.02);
    let b = 7;
    let cond = Conditions {
        c0: vec![0.0; b * 4 * 3],
        action: vec![0; b],
        feature: Vec::new(),
    };
    for seed in [0u64, 42, 0xdead_beef_cafe_f00d] {
        let x0 = spectralflow::gpu::sampler::sample(
            g,
            &den,
            &schedule,
            &cond,
            Sampler::Ddim { steps: 1, eta: 0.0 },
            1.0,
            seed,
            &mut |_| {},
        )
        .unwrap();
        let a = schedule.alpha_bar[0].sqrt();
        let mut rng = Rng::new(seed);
        let worst = x0
            .iter()
            .map(|&v| (v as f64 * a - rng.gaussian()).abs())
            .fold(0.0, f64::max);
        assert!(
            worst < 2e-5,
            "seed {seed:#x}: GPU noise off the CPU stream by {worst:.2e}"
        );
    }
}

/// A whole 5-step DDIM sample (η = 1: noise every step) and a guided one, GPU against CPU (5
/// steps, not 50: every step runs the same kernels, and on lavapipe each forward of the shipped
/// model takes seconds).
#[test]
fn ddim_sample_matches_the_cpu_sampler() {
    use spectralflow::denoiser::diffusion::{sample, Conditions};
    use spectralflow::denoiser::Sampler;
    let Some(g) = gpu() else { return };
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser.safetensors");
    let m = Model::load(&path).unwrap();
    let cfg = m.layout.config.clone();
    let b = 2;
    let (_, c0, _, act, feat, _) = inputs(&cfg, b, 5);
    let cond = Conditions {
        c0,
        action: act.iter().map(|a| a % cfg.actions).collect(),
        feature: feat,
    };
    let den = GpuDenoiser::new(g, &m.layout, &m.params).unwrap();
    // Tolerances: η = 1 measured 1.2e-5 relative on lavapipe over 10 steps (1.2e-6 over 5); the
    // deterministic guided run extrapolates and amplifies rounding, measured 9.5e-5 (5.2e-6).
    for (sampler, guidance, tol) in [
        (Sampler::Ddim { steps: 5, eta: 1.0 }, 1.0, 1e-4),
        (Sampler::Ddim { steps: 5, eta: 0.0 }, 2.0, 3e-4),
    ] {
        let want = sample(
            &m.layout,
            &m.params,
            &m.schedule,
            &cond,
            sampler,
            guidance,
            &mut Rng::new(11),
            &mut |_| {},
        );
        let got = spectralflow::gpu::sampler::sample(
            g,
            &den,
            &m.schedule,
            &cond,
            sampler,
            guidance,
            11,
            &mut |_| {},
        )
        .unwrap();
        let scale = max_abs(&want);
        let err = max_err(&got, &want);
        eprintln!("{sampler:?}, guidance {guidance}: max |gpu − cpu| = {err:.2e} ({:.2e} of max |x₀| = {scale:.3})", err / scale);
        assert!(
            err <= tol * scale,
            "{sampler:?} guidance {guidance}: off by {err:.2e} (max |x₀| {scale:.3})"
        );
    }
}

/// DDPM (all of a 100-step schedule's steps, noise at every step but the last) on a small random
/// model. (The shipped schedule has 1,000; on lavapipe each step's dispatches cost about 0.2 s,
/// and the loop is the same at any length.)
#[test]
fn ddpm_sample_matches_the_cpu_sampler() {
    use spectralflow::denoiser::diffusion::{sample, Conditions};
    use spectralflow::denoiser::{Sampler, Schedule};
    let Some(g) = gpu() else { return };
    let cfg = Config {
        k: 4,
        frames: 5,
        coef_dim: 2,
        layers: 1,
        heads: 2,
        mlp_ratio: 2,
        feature_dim: 3,
        actions: 2,
        shape_feature: true,
        eps_skip: true,
        prediction: Default::default(),
        first_frame_condition: false,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    };
    let layout = Layout::new(&cfg);
    let params: Vec<f64> = {
        let mut r = Rng::new(2);
        layout
            .init(5)
            .iter()
            .map(|p| p + 0.1 * r.gaussian())
            .collect()
    };
    let schedule = Schedule::linear(100, 1e-3, 0.2);
    let (_, c0, _, _, feat, _) = inputs(&cfg, 3, 8);
    let cond = Conditions {
        c0,
        action: vec![0, 1, 2],
        feature: feat,
    };
    let den = GpuDenoiser::new(g, &layout, &params).unwrap();
    let want = sample(
        &layout,
        &params,
        &schedule,
        &cond,
        Sampler::Ddpm,
        1.5,
        &mut Rng::new(3),
        &mut |_| {},
    );
    let got = spectralflow::gpu::sampler::sample(
        g,
        &den,
        &schedule,
        &cond,
        Sampler::Ddpm,
        1.5,
        3,
        &mut |_| {},
    )
    .unwrap();
    let scale = max_abs(&want);
    let err = max_err(&got, &want);
    eprintln!("DDPM 100 steps, guidance 1.5: max |gpu − cpu| = {err:.2e} ({:.2e} of max |x₀| = {scale:.3})", err / scale);
    assert!(
        err <= 1e-4 * scale,
        "DDPM: off by {err:.2e} (max |x₀| {scale:.3})"
    );
}

/// An x₀ model (first frame as a condition; plain, with the x₀ skip, and band-limited) sampled on the GPU — x̂₀ turned into ε̂ there —
/// against the CPU sampler, DDIM η = 1 and guided η = 0.
#[test]
fn x0_model_samples_match_the_cpu_sampler() {
    use spectralflow::denoiser::diffusion::{sample, Conditions};
    use spectralflow::denoiser::{Sampler, Schedule};
    let Some(g) = gpu() else { return };
    let plain = Config {
        k: 4,
        frames: 5,
        coef_dim: 2,
        layers: 1,
        heads: 2,
        mlp_ratio: 2,
        feature_dim: 3,
        actions: 2,
        shape_feature: true,
        eps_skip: false,
        prediction: Prediction::X0,
        first_frame_condition: true,
        x0_skip: false,
        band_limit: 0,
        history: Vec::new(),
    };
    for cfg in [
        plain.clone(),
        Config {
            x0_skip: true,
            ..plain.clone()
        },
        Config {
            x0_skip: true,
            band_limit: 3,
            ..plain
        },
    ] {
        let layout = Layout::new(&cfg);
        let params: Vec<f64> = {
            let mut r = Rng::new(4);
            layout
                .init(6)
                .iter()
                .map(|p| p + 0.1 * r.gaussian())
                .collect()
        };
        let schedule = Schedule::ddpm();
        let (_, c0, _, _, feat, _) = inputs(&cfg, 3, 9);
        let cond = Conditions {
            c0,
            action: vec![0, 1, 2],
            feature: feat,
        };
        let den = GpuDenoiser::new(g, &layout, &params).unwrap();
        for (sampler, guidance) in [
            (
                Sampler::Ddim {
                    steps: 10,
                    eta: 1.0,
                },
                1.0,
            ),
            (
                Sampler::Ddim {
                    steps: 10,
                    eta: 0.0,
                },
                2.0,
            ),
        ] {
            let want = sample(
                &layout,
                &params,
                &schedule,
                &cond,
                sampler,
                guidance,
                &mut Rng::new(12),
                &mut |_| {},
            );
            let got = spectralflow::gpu::sampler::sample(
                g,
                &den,
                &schedule,
                &cond,
                sampler,
                guidance,
                12,
                &mut |_| {},
            )
            .unwrap();
            let scale = max_abs(&want);
            let err = max_err(&got, &want);
            eprintln!("x0 model (x0 skip {}, band {}), {sampler:?}, guidance {guidance}: max |gpu − cpu| = {err:.2e} ({:.2e} of max |x₀| = {scale:.3})", cfg.x0_skip, cfg.band_limit, err / scale);
            assert!(
                err <= 1e-4 * scale,
                "x0 {sampler:?} guidance {guidance}: off by {err:.2e} (max |x₀| {scale:.3})"
            );
            // Frame 0 of every sample is the pinned zero offset, up to the last step's ε-round trip.
            let per = cfg.frames * cfg.k * 3;
            for s in 0..3 {
                let f0 = &got[s * per..s * per + cfg.k * 3];
                assert!(
                    f0.iter().all(|v| (v.abs() as f64) <= 1e-4 * scale),
                    "frame 0 of sample {s}: {f0:?}"
                );
            }
        }
    }
}

/// Every generated variant of `linear.wgsl` (f32/f16 storage × plain/subgroup) validates with
/// naga without a device, with exactly the entry points it should have.
#[test]
fn linear_variants_validate_with_naga() {
    use spectralflow::gpu::denoiser::{linear_source, WeightStorage};
    for storage in [WeightStorage::F32, WeightStorage::F16] {
        for subgroups in [false, true] {
            let (name, src) = linear_source(storage, subgroups);
            let module = naga::front::wgsl::parse_str(src)
                .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
            // unpack2x16float is core WebGPU; naga names it a capability (its GLSL ES backend lacks it).
            let mut caps = naga::valid::Capabilities::empty();
            if storage == WeightStorage::F16 {
                caps |= naga::valid::Capabilities::SHADER_FLOAT16_IN_FLOAT32;
            }
            if subgroups {
                caps |= naga::valid::Capabilities::SUBGROUP;
            }
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps)
                .validate(&module)
                .unwrap_or_else(|e| panic!("{name}: {e:?}"));
            let mut entries: Vec<&str> = module
                .entry_points
                .iter()
                .map(|e| e.name.as_str())
                .collect();
            entries.sort();
            let want: &[&str] = if subgroups {
                &["gemv", "gemv_subgroup", "main"]
            } else {
                &["gemv", "main"]
            };
            assert_eq!(entries, want, "{name}: entry points");
            let f16_loader = src
                .lines()
                .any(|l| l.trim_start().starts_with("let pair = unpack2x16float"));
            assert_eq!(
                f16_loader,
                storage == WeightStorage::F16,
                "{name}: the f16 loader"
            );
        }
    }
}

/// The f16-storage variant: its generated source validates, and its forward equals the CPU
/// reference run on the same weights rounded to f16 (and stays near the f32 model).
#[test]
fn f16_weight_storage_matches_the_cpu_on_half_weights() {
    use spectralflow::gpu::denoiser::WeightStorage;
    let src = spectralflow::gpu::denoiser::linear_f16_source();
    assert!(src.contains("unpack2x16float") && !src.contains("return weights[i];"));
    let Some(g) = gpu() else { return };
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser.safetensors");
    let m = Model::load(&path).unwrap();
    let (x, c0, ts, act, feat, skip) = inputs(&m.layout.config, 2, 6);
    let scale = scales(&m.layout.config, &ts);
    let inp = Inputs {
        x: &x,
        c0: &c0,
        t: &ts,
        action: &act,
        feature: &feat,
        skip: &skip,
        out_scale: &scale,
    };
    let half = half_matrices(&m.layout, &m.params);
    let want = m.layout.forward(&half, &inp).out;
    let full = m.layout.forward(&m.params, &inp).out;
    let den = GpuDenoiser::with_storage(g, &m.layout, &m.params, WeightStorage::F16).unwrap();
    let got = den.forward(g, &inp).unwrap();
    let scale = max_abs(&want);
    let err = max_err(&got, &want);
    let drift = max_err(&full, &want);
    eprintln!("f16 storage: max |gpu − cpu(f16 weights)| = {err:.2e} ({:.2e} of max |ε̂|); f16 vs f32 weights on the CPU: {drift:.2e}", err / scale);
    assert!(
        err <= 2e-5 * scale,
        "f16 storage off the CPU on half weights by {err:.2e}"
    );
    assert!(drift <= 2e-2 * scale, "half weights move ε̂ by {drift:.2e}");
}

/// The parameters as the f16-storage variant computes with them: the matrices rounded to f16
/// (it reads every matrix through W), biases, norms and tables kept.
fn half_matrices(layout: &Layout, params: &[f64]) -> Vec<f64> {
    let mut half = params.to_vec();
    for (name, shape, off) in &layout.tensors {
        if name.ends_with(".weight") && shape.len() == 2 {
            half[*off..off + shape[0] * shape[1]]
                .iter_mut()
                .for_each(|p| *p = half::f16::from_f64(*p).to_f64());
        }
    }
    half
}

/// The subgroup variants (LayerNorm and attention reduced with subgroupAdd / subgroupMax, the
/// small-batch linears' inputs passed by subgroupShuffle) against the plain kernels and the
/// CPU, where the device has subgroups: the shipped model at batch 3 and 1 (also with f16
/// storage, against the CPU on the half weights), and an odd-sized one (7 keys, head width 6,
/// 3 heads, widths 18 and 36: chunks of the i dimension cut short) at batch 2 and 1.
#[test]
fn subgroup_variant_matches_the_plain_kernels() {
    let Some(g) = subgroup_gpu() else { return };
    use spectralflow::gpu::denoiser::WeightStorage;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser.safetensors");
    let m = Model::load(&path).unwrap();
    let odd = odd_config();
    let odd_layout = Layout::new(&odd);
    let odd_params = lively(&odd_layout);
    for (name, layout, params, b, storage) in [
        ("shipped", &m.layout, &m.params, 3, WeightStorage::F32),
        ("shipped", &m.layout, &m.params, 1, WeightStorage::F32),
        (
            "shipped, f16 storage",
            &m.layout,
            &m.params,
            1,
            WeightStorage::F16,
        ),
        ("odd sizes", &odd_layout, &odd_params, 2, WeightStorage::F32),
        ("odd sizes", &odd_layout, &odd_params, 1, WeightStorage::F32),
    ] {
        let (x, c0, ts, act, feat, skip) = inputs(&layout.config, b, 12);
        let scale = scales(&layout.config, &ts);
        let inp = Inputs {
            x: &x,
            c0: &c0,
            t: &ts,
            action: &act,
            feature: &feat,
            skip: &skip,
            out_scale: &scale,
        };
        let stored: Vec<f64> = match storage {
            WeightStorage::F32 => params.clone(),
            WeightStorage::F16 => half_matrices(layout, params),
        };
        let want = layout.forward(&stored, &inp).out;
        let plain = GpuDenoiser::with_variants(g, layout, params, storage, false)
            .unwrap()
            .forward(g, &inp)
            .unwrap();
        let sub = GpuDenoiser::with_variants(g, layout, params, storage, true).unwrap();
        assert!(sub.subgroups);
        let labels = sub
            .plan(g, &sub.activations(g, b), layout.config.eps_skip)
            .unwrap()
            .labels();
        assert!(
            labels.contains(&"attention_subgroup") && !labels.contains(&"attention"),
            "{name}: the subgroup plan runs {labels:?}"
        );
        // Batch 1: every linear of at most GEMV_ROWS rows takes the subgroup gemv.
        let small = labels
            .iter()
            .filter(|l| **l == "linear_gemv_subgroup")
            .count();
        assert!(
            !labels.contains(&"linear_gemv") && (b > 1 || small > 0),
            "{name}, batch {b}: linears ran {labels:?}"
        );
        let got = sub.forward(g, &inp).unwrap();
        let scale = max_abs(&want);
        let err = max_err(&got, &want);
        let vs_plain = max_err(&got, &plain);
        eprintln!("subgroup variants, {name}, batch {b}: max |gpu − cpu| = {err:.2e} ({:.2e} of max |ε̂|), vs the plain kernels {vs_plain:.2e}", err / scale);
        assert!(
            err <= 2e-5 * scale,
            "{name}: subgroup variants off the CPU by {err:.2e}"
        );
        // (The other tests run the default: these variants on a hardware adapter with
        // subgroups, the plain kernels on a software one such as lavapipe; both are checked here.)
        let perr = max_err(&plain, &want);
        eprintln!(
            "plain kernels, {name}, batch {b}: {:.2e} of max |ε̂|",
            perr / scale
        );
        assert!(
            perr <= 2e-5 * scale,
            "{name}: plain kernels off the CPU by {perr:.2e}"
        );
    }
}

/// The small-batch `gemv` entry of `linear.wgsl` (used up to `GEMV_ROWS` rows) against the
/// tiled `main` and the CPU: batch 1 of the shipped model (25 frame rows, 1 timestep row, 32
/// shape-token rows: every linear but the input one takes it), odd sizes (7 rows, widths 18 and
/// 36, off both kernels' tiles), a threshold that sends 50-row linears through it (two workgroup
/// rows), and the f16-storage variant.
#[test]
fn gemv_linears_match_the_tiled_kernel_and_the_cpu() {
    let Some(g) = gpu() else { return };
    use spectralflow::gpu::denoiser::WeightStorage;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser.safetensors");
    let m = Model::load(&path).unwrap();
    let odd = odd_config();
    let odd_layout = Layout::new(&odd);
    let odd_params = lively(&odd_layout);
    for (name, layout, params, b, gemv_rows, storage) in [
        (
            "shipped, batch 1",
            &m.layout,
            &m.params,
            1,
            spectralflow::gpu::denoiser::GEMV_ROWS,
            WeightStorage::F32,
        ),
        (
            "shipped, batch 2 through gemv",
            &m.layout,
            &m.params,
            2,
            64,
            WeightStorage::F32,
        ),
        (
            "odd sizes, batch 1",
            &odd_layout,
            &odd_params,
            1,
            spectralflow::gpu::denoiser::GEMV_ROWS,
            WeightStorage::F32,
        ),
        (
            "shipped, batch 1, f16 storage",
            &m.layout,
            &m.params,
            1,
            spectralflow::gpu::denoiser::GEMV_ROWS,
            WeightStorage::F16,
        ),
    ] {
        let (x, c0, ts, act, feat, skip) = inputs(&layout.config, b, 21);
        let scale = scales(&layout.config, &ts);
        let inp = Inputs {
            x: &x,
            c0: &c0,
            t: &ts,
            action: &act,
            feature: &feat,
            skip: &skip,
            out_scale: &scale,
        };
        // The CPU reference on the weights as the device stores them.
        let stored: Vec<f64> = match storage {
            WeightStorage::F32 => params.clone(),
            WeightStorage::F16 => half_matrices(layout, params),
        };
        let want = layout.forward(&stored, &inp).out;
        let mut den = GpuDenoiser::with_variants(g, layout, params, storage, false).unwrap();
        den.gemv_rows = gemv_rows;
        let got = den.forward(g, &inp).unwrap();
        let acts = den.activations(g, b);
        let count = |d: &GpuDenoiser, label: &str| {
            d.plan(g, &acts, layout.config.eps_skip)
                .unwrap()
                .labels()
                .iter()
                .filter(|l| **l == label)
                .count()
        };
        // Every linear but the per-coefficient input projection (k·T·b rows) goes through gemv.
        let linears = count(&den, "linear") + count(&den, "linear_gemv");
        assert_eq!(
            (count(&den, "linear"), count(&den, "linear_gemv")),
            (1, linears - 1),
            "{name}: which kernel each linear ran"
        );
        den.gemv_rows = 0;
        assert_eq!(count(&den, "linear_gemv"), 0);
        let tiled = den.forward(g, &inp).unwrap();
        let scale = max_abs(&want);
        let err = max_err(&got, &want);
        let vs_tiled = max_err(&got, &tiled);
        eprintln!("{name}: gemv max |gpu − cpu| = {err:.2e} ({:.2e} of max |ε̂|), vs the tiled kernel {vs_tiled:.2e}", err / scale);
        assert!(
            err <= 2e-5 * scale,
            "{name}: gemv path off the CPU by {err:.2e} (max |ε̂| {scale:.3})"
        );
        let terr = max_err(&tiled, &want);
        assert!(
            terr <= 2e-5 * scale,
            "{name}: tiled path off the CPU by {terr:.2e}"
        );
    }
}
