//! The evaluation metrics on cases with known answers, and the action recognizer's backward
//! against finite differences and its training on a separable synthetic task.

mod common;

use spectralflow::denoiser::train::{synthetic_set, Clip};
use spectralflow::eval::metrics::{
    cotangent_edges, diversity, frechet_distance, frechet_distance_weighted, multimodality,
    rigid_rmse, Arap,
};
use spectralflow::eval::recognizer::{
    score, train, Recognizer, RecognizerConfig, RecognizerTraining,
};
use spectralflow::mesh::shapes::{grid, icosphere};

/// A rotation about a unit axis by `angle` (Rodrigues), applied with a translation.
fn rigid(p: &[[f64; 3]], axis: [f64; 3], angle: f64, t: [f64; 3]) -> Vec<[f64; 3]> {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let (x, y, z) = (axis[0] / n, axis[1] / n, axis[2] / n);
    let (c, s) = (angle.cos(), angle.sin());
    let r = [
        [
            c + x * x * (1.0 - c),
            x * y * (1.0 - c) - z * s,
            x * z * (1.0 - c) + y * s,
        ],
        [
            y * x * (1.0 - c) + z * s,
            c + y * y * (1.0 - c),
            y * z * (1.0 - c) - x * s,
        ],
        [
            z * x * (1.0 - c) - y * s,
            z * y * (1.0 - c) + x * s,
            c + z * z * (1.0 - c),
        ],
    ];
    p.iter()
        .map(|v| [0, 1, 2].map(|a| r[a][0] * v[0] + r[a][1] * v[1] + r[a][2] * v[2] + t[a]))
        .collect()
}

#[test]
fn arap_of_a_rigid_motion_is_zero() {
    let (v, f) = icosphere(2);
    let arap = Arap::new(&v, &f);
    let moved = rigid(&v, [0.3, -1.0, 0.5], 1.1, [0.4, -2.0, 3.0]);
    let e = arap.energy(&moved);
    assert!(e.abs() < 1e-20, "ARAP of a rigid motion: {e:e}");
    // A non-rigid bump is not free.
    let mut bumped = v.clone();
    bumped[7] = [bumped[7][0] * 1.3, bumped[7][1] * 1.3, bumped[7][2] * 1.3];
    assert!(arap.energy(&bumped) > 1e-4);
}

#[test]
fn arap_of_a_uniform_scaling_is_s_minus_one_squared() {
    let (v, f) = icosphere(2);
    let arap = Arap::new(&v, &f);
    for s in [0.5, 1.2, 2.0] {
        let scaled: Vec<[f64; 3]> = v.iter().map(|p| p.map(|x| s * x)).collect();
        let e = arap.energy(&scaled);
        assert!(
            (e - (s - 1.0f64).powi(2)).abs() < 1e-12,
            "s = {s}: {e} vs {}",
            (s - 1.0f64).powi(2)
        );
    }
}

#[test]
fn arap_of_a_stretch_on_a_flat_grid_matches_the_hand_computation() {
    // On a grid of right isosceles triangles the diagonals' cotangent weights are 0 and the
    // axis edges' 1 (½ on the boundary), so half the weighted squared edge length lies along x.
    // Stretching x by s leaves every one-ring's best rotation the identity (its S_i is diagonal
    // and positive) and costs (s − 1)² of the x half: (s − 1)² / 2.
    let (v, f) = grid(6, 6, 0.1);
    for (i, j, w) in cotangent_edges(&v, &f) {
        let (a, b) = (v[i as usize], v[j as usize]);
        let diagonal = (a[0] - b[0]).abs() > 1e-9 && (a[1] - b[1]).abs() > 1e-9;
        let boundary =
            |p: [f64; 3]| p[0] < 1e-9 || p[1] < 1e-9 || p[0] > 0.5 - 1e-9 || p[1] > 0.5 - 1e-9;
        let on_boundary = !diagonal
            && ((a[0] - b[0]).abs() < 1e-9
                && boundary(a)
                && boundary(b)
                && (a[0] < 1e-9 || a[0] > 0.5 - 1e-9)
                || (a[1] - b[1]).abs() < 1e-9 && (a[1] < 1e-9 || a[1] > 0.5 - 1e-9));
        let expected = if diagonal {
            0.0
        } else if on_boundary {
            0.5
        } else {
            1.0
        };
        assert!(
            (w - expected).abs() < 1e-12,
            "edge {i}-{j}: weight {w}, expected {expected}"
        );
    }
    let arap = Arap::new(&v, &f);
    for s in [1.1, 1.5, 0.7] {
        let stretched: Vec<[f64; 3]> = v.iter().map(|p| [s * p[0], p[1], p[2]]).collect();
        let e = arap.energy(&stretched);
        let hand = (s - 1.0f64).powi(2) / 2.0;
        assert!(
            (e - hand).abs() < 1e-12,
            "s = {s}: ARAP {e}, hand computation {hand}"
        );
    }
}

#[test]
fn rmse_after_a_rigid_motion_is_zero_and_of_a_scaling_is_known() {
    let (v, _) = icosphere(2);
    let moved = rigid(&v, [1.0, 2.0, -0.5], -2.3, [5.0, 1.0, -1.0]);
    let e = rigid_rmse(&v, &moved);
    assert!(e < 1e-12, "RMSE after a rigid motion: {e:e}");
    // Scaling by s about the centroid (the icosphere's is the origin) and moving rigidly: the
    // rotation is recovered, the residual is |s − 1| × the RMS radius (1 on the unit sphere).
    let s = 1.25;
    let scaled: Vec<[f64; 3]> = v.iter().map(|p| p.map(|x| s * x)).collect();
    let moved = rigid(&scaled, [0.0, 1.0, 1.0], 0.7, [0.0, -3.0, 2.0]);
    let e = rigid_rmse(&v, &moved);
    assert!((e - 0.25).abs() < 1e-12, "RMSE of a 1.25 scaling: {e}");
}

#[test]
fn fid_of_a_set_with_itself_is_zero_and_of_known_gaussians_matches_the_formula() {
    let mut rng = spectralflow::denoiser::rng::Rng::new(3);
    let a: Vec<Vec<f64>> = (0..200)
        .map(|_| (0..6).map(|_| rng.gaussian()).collect())
        .collect();
    let self_fid = frechet_distance(&a, &a).unwrap();
    assert!(
        self_fid.abs() < 1e-9,
        "FID of a set with itself: {self_fid:e}"
    );
    // Sets of ±σ_d around μ_d per axis (every sign pattern): exactly mean μ and diagonal
    // covariance σ²; FID = |μ_a − μ_b|² + Σ_d (σ_a,d − σ_b,d)².
    let corners = |mu: [f64; 2], sd: [f64; 2]| -> Vec<Vec<f64>> {
        [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)]
            .iter()
            .map(|(x, y)| vec![mu[0] + x * sd[0], mu[1] + y * sd[1]])
            .collect()
    };
    let (ma, sa, mb, sb) = ([1.0, 2.0], [0.5, 3.0], [-1.0, 2.5], [2.0, 1.0]);
    let fid = frechet_distance(&corners(ma, sa), &corners(mb, sb)).unwrap();
    let hand = (ma[0] - mb[0]).powi(2)
        + (ma[1] - mb[1]).powi(2)
        + (sa[0] - sb[0]).powi(2)
        + (sa[1] - sb[1]).powi(2);
    assert!(
        (fid - hand).abs() < 1e-9,
        "FID {fid} vs hand computation {hand}"
    );
    assert!(frechet_distance(&a, &[]).is_none());
}

#[test]
fn weighted_fid_equals_fid_of_the_set_with_rows_repeated() {
    let mut rng = spectralflow::denoiser::rng::Rng::new(11);
    let a: Vec<Vec<f64>> = (0..40)
        .map(|_| (0..5).map(|_| rng.gaussian()).collect())
        .collect();
    let b: Vec<Vec<f64>> = (0..30)
        .map(|_| (0..5).map(|_| 0.5 + 2.0 * rng.gaussian()).collect())
        .collect();
    let wb: Vec<f64> = (0..b.len()).map(|i| (i % 4) as f64).collect();
    let repeated: Vec<Vec<f64>> = b
        .iter()
        .zip(&wb)
        .flat_map(|(r, &w)| std::iter::repeat_n(r.clone(), w as usize))
        .collect();
    let weighted = frechet_distance_weighted(&a, &vec![1.0; a.len()], &b, &wb).unwrap();
    let plain = frechet_distance(&a, &repeated).unwrap();
    assert!(
        (weighted - plain).abs() < 1e-9 * (1.0 + plain),
        "weighted {weighted} vs repeated rows {plain}"
    );
    // Weights are relative: scaling them all changes nothing; all zero is no distribution.
    let scaled: Vec<f64> = wb.iter().map(|w| 2.5 * w).collect();
    assert!(
        (frechet_distance_weighted(&a, &vec![1.0; a.len()], &b, &scaled).unwrap() - plain).abs()
            < 1e-9 * (1.0 + plain)
    );
    assert!(frechet_distance_weighted(&a, &vec![1.0; a.len()], &b, &vec![0.0; b.len()]).is_none());
}

#[test]
fn diversity_and_multimodality_on_known_sets() {
    let same = vec![vec![1.0, 2.0]; 10];
    assert_eq!(diversity(&same, 50, 1), Some(0.0));
    // Two points 5 apart: every pair of distinct samples is those two.
    let two = vec![vec![0.0, 0.0], vec![3.0, 4.0]];
    assert!((diversity(&two, 37, 2).unwrap() - 5.0).abs() < 1e-12);
    // Two actions, each a single repeated motion: diverse overall, no multimodality.
    let feats: Vec<Vec<f64>> = (0..20)
        .map(|i| {
            if i % 2 == 0 {
                vec![0.0, 0.0]
            } else {
                vec![6.0, 8.0]
            }
        })
        .collect();
    let actions: Vec<usize> = (0..20).map(|i| i % 2).collect();
    assert_eq!(multimodality(&feats, &actions, 20, 3), Some(0.0));
    let d = diversity(&feats, 2000, 4).unwrap();
    // Distinct pairs: 100 of the 190 unordered pairs differ (distance 10) → mean 10·100/190.
    assert!((d - 10.0 * 100.0 / 190.0).abs() < 0.4, "diversity {d}");
}

fn tiny() -> Recognizer {
    let cfg = RecognizerConfig {
        k: 2,
        frames: 6,
        hidden: 3,
        features: 4,
        labels: vec!["a".into(), "b".into(), "c".into()],
    };
    let mut r = Recognizer::init(cfg, vec![0.5, 1.0, 2.0, 1.5, 0.7, 1.1], 11);
    // Non-zero biases, so their gradients are exercised too.
    let mut rng = spectralflow::denoiser::rng::Rng::new(5);
    for p in r.params.iter_mut() {
        *p += 0.1 * rng.gaussian();
    }
    r
}

#[test]
fn recognizer_gradient_matches_finite_differences() {
    let r = tiny();
    let mut rng = spectralflow::denoiser::rng::Rng::new(9);
    let b = 3;
    let x: Vec<f64> = (0..b * 6 * 6).map(|_| rng.gaussian()).collect();
    let labels = vec![0, 2, 1];
    let input = r.inputs(&x);
    let act = r.forward_with(&r.params, &input);
    let mut grad = vec![0.0; r.params.len()];
    r.loss_backward(&r.params, &act, &labels, Some(&mut grad));
    let h = 1e-6;
    let mut worst: f64 = 0.0;
    for i in 0..r.params.len() {
        let (mut p, mut m) = (r.params.clone(), r.params.clone());
        p[i] += h;
        m[i] -= h;
        let lp = r.loss_backward(&p, &r.forward_with(&p, &input), &labels, None);
        let lm = r.loss_backward(&m, &r.forward_with(&m, &input), &labels, None);
        let fd = (lp - lm) / (2.0 * h);
        let err = (fd - grad[i]).abs() / (1e-6 + fd.abs().max(grad[i].abs()));
        assert!(
            err < 1e-5 || (fd - grad[i]).abs() < 1e-9,
            "parameter {i}: backward {} vs finite difference {fd}",
            grad[i]
        );
        worst = worst.max(err);
    }
    eprintln!(
        "recognizer backward: worst relative error {worst:.1e} over {} parameters",
        r.params.len()
    );
}

#[test]
fn recognizer_learns_a_separable_task_and_survives_a_round_trip() {
    // Two actions on k = 2: a sinusoid in coefficient 0's x, and a linear drift in 1's y; the
    // amplitudes vary per clip. A working classifier separates them on unseen clips.
    let (k, t) = (2, 8);
    let clip = |action: usize, amp: f64, phase: f64| -> Clip {
        let frames = (0..40)
            .map(|f| {
                let mut c = vec![0.0; k * 3];
                if action == 0 {
                    c[0] = amp * (0.5 * f as f64 + phase).sin();
                } else {
                    c[4] = amp * 0.05 * f as f64 + 0.02 * (f as f64 + phase).sin();
                }
                c
            })
            .collect();
        Clip {
            identity: 0,
            action,
            frames,
            cyclic: false,
            free: true,
        }
    };
    let clips: Vec<Clip> = (0..12)
        .map(|i| clip(i % 2, 0.5 + 0.1 * i as f64, i as f64))
        .collect();
    let mut set = synthetic_set(
        k,
        t,
        vec!["wave".into(), "drift".into()],
        vec![vec![0.0; k * 3]],
        vec![vec![0.0; k]],
        1,
        clips,
        4,
    );
    // Hold out the last four clips' windows.
    let (tr, held): (Vec<_>, Vec<_>) = set.train.iter().partition(|w| w.clip < 8);
    set.train = tr;
    set.heldout = held;
    let opts = RecognizerTraining {
        steps: 300,
        batch: 16,
        hidden: 8,
        features: 8,
        eval_every: 100,
        ..Default::default()
    };
    let (rec, log) = train(&set, &opts, &mut |_, _| {}).unwrap();
    let (acc, loss) = score(&rec, &set, &set.heldout);
    assert!(
        acc > 0.95 && loss < 0.3,
        "held-out accuracy {acc}, loss {loss}"
    );
    assert_eq!(log.len(), 3);
    assert!(
        log[2].train_loss < log[0].train_loss,
        "training loss did not fall: {:?}",
        log.iter().map(|r| r.train_loss).collect::<Vec<_>>()
    );
    let dir = common::temp_dir("recognizer");
    let path = dir.join("rec.safetensors");
    rec.save(&path).unwrap();
    let back = Recognizer::load(&path).unwrap();
    assert_eq!(back.config, rec.config);
    let x: Vec<f64> = set.heldout.iter().flat_map(|w| set.window(w)).collect();
    let ((fa, pa), (fb, pb)) = (rec.classify(&x), back.classify(&x));
    assert_eq!(pa, pb);
    for (a, b) in fa.iter().flatten().zip(fb.iter().flatten()) {
        assert!(
            (a - b).abs() < 1e-4 * (1.0 + a.abs()),
            "features after the f32 round trip: {a} vs {b}"
        );
    }
    // A broken file is refused with its name.
    std::fs::write(dir.join("bad.safetensors"), b"not a tensor file").unwrap();
    let err = Recognizer::load(&dir.join("bad.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("bad.safetensors") && err.contains("safetensors"),
        "{err}"
    );
}

/// A synthetic set of two identities × two actions named `labels` (identity 1 held out), a
/// recognizer trained on it and a small random denoiser.
fn eval_fixture(
    labels: [&str; 2],
) -> (
    spectralflow::denoiser::train::TrainingSet,
    Recognizer,
    spectralflow::denoiser::Model,
) {
    use spectralflow::denoiser::{Config, Layout, Model, Normalization, Schedule};
    let (k, t) = (2, 8);
    let clip = |identity: usize, action: usize, amp: f64| -> Clip {
        let frames = (0..20)
            .map(|f| {
                (0..k * 3)
                    .map(|j| {
                        amp * ((0.4 + 0.3 * action as f64) * f as f64 + j as f64).sin()
                            * if action == 0 {
                                1.0
                            } else {
                                (j as f64 + 1.0) / 3.0
                            }
                    })
                    .collect()
            })
            .collect();
        Clip {
            identity,
            action,
            frames,
            cyclic: false,
            free: true,
        }
    };
    let clips: Vec<Clip> = (0..12)
        .map(|i| clip(i / 6, i % 2, 0.3 + 0.05 * i as f64))
        .collect();
    let mut set = synthetic_set(
        k,
        t,
        labels.iter().map(|l| l.to_string()).collect(),
        vec![vec![0.1; k * 3]; 2],
        vec![vec![0.0; k]; 2],
        1,
        clips,
        3,
    );
    set.gram = vec![vec![1.0, 0.0, 0.0, 1.0]; 2];
    let (tr, held): (Vec<_>, Vec<_>) = set
        .train
        .iter()
        .partition(|w| set.clips[w.clip].identity == 0);
    set.train = tr;
    set.heldout = held;
    set.validation = vec![false, true];
    let (rec, _) = train(
        &set,
        &RecognizerTraining {
            steps: 100,
            batch: 16,
            hidden: 8,
            features: 8,
            eval_every: 100,
            ..Default::default()
        },
        &mut |_, _| {},
    )
    .unwrap();
    let cfg = Config {
        k,
        frames: t,
        coef_dim: 4,
        layers: 1,
        heads: 2,
        mlp_ratio: 2,
        feature_dim: 1,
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
    let params = layout.init(1);
    let model = Model {
        norm: Normalization::identity(&cfg),
        layout,
        params,
        labels: set.labels.clone(),
        template_fingerprint: String::new(),
        schedule: Schedule::ddpm(),
        training: serde_json::Value::Null,
        alignment: spectralflow::align::AlignRecipe::LEGACY,
    };
    (set, rec, model)
}

/// `evaluate --window 2` judges the second window of each rollout: only the looping action's
/// windows (walk, not jump) are evaluated, the real side is the same windows window 1 started
/// from, and the judged motion is another one (its own first frame, its own ΔĈ).
#[test]
fn evaluate_judges_a_later_window_of_looping_actions_only() {
    use spectralflow::denoiser::Sampler;
    use spectralflow::eval::{evaluate, EvalOptions};
    let (set, rec, model) = eval_fixture(["walk", "jump"]);
    let windows = set.heldout.clone();
    let opts = |window| EvalOptions {
        samples: 3,
        windows_per_pair: 2,
        sampler: Sampler::Ddim { steps: 4, eta: 1.0 },
        window,
        ..Default::default()
    };
    let (one, two) = (
        evaluate(
            &model,
            &rec,
            &set,
            &windows,
            &Default::default(),
            &opts(1),
            &mut |_, _| {},
        )
        .unwrap(),
        evaluate(
            &model,
            &rec,
            &set,
            &windows,
            &Default::default(),
            &opts(2),
            &mut |_, _| {},
        )
        .unwrap(),
    );
    assert_eq!(
        one.per_action.keys().cloned().collect::<Vec<_>>(),
        vec!["jump".to_string(), "walk".to_string()]
    );
    assert_eq!(
        two.per_action.keys().cloned().collect::<Vec<_>>(),
        vec!["walk".to_string()],
        "jump is one-shot: not chained"
    );
    // One (identity, action) pair × 2 windows × 3 samples; the real side: walk's windows only.
    let walk: Vec<_> = windows
        .iter()
        .filter(|w| set.labels[set.clips[w.clip].action] == "walk")
        .copied()
        .collect();
    assert_eq!(
        (
            two.overall.samples,
            two.overall.windows,
            two.overall.matched.windows
        ),
        (6, walk.len(), 2)
    );
    let (w1, w2) = (&one.per_action["walk"], &two.per_action["walk"]);
    assert_eq!(
        w1.matched.gt_recognition_accuracy,
        w2.matched.gt_recognition_accuracy
    );
    assert_eq!(w1.gt_smoothness.velocity, w2.gt_smoothness.velocity);
    // Anchored windows start at zero offset either way; the motion judged is not window 1's.
    assert!(w2.first_frame_offset.is_some());
    assert_ne!(w1.vertex_error.mean, w2.vertex_error.mean);
    assert_ne!(w1.smoothness.velocity, w2.smoothness.velocity);
    assert!(evaluate(
        &model,
        &rec,
        &set,
        &windows,
        &Default::default(),
        &opts(0),
        &mut |_, _| {}
    )
    .is_err());
    // Only one-shot actions past window 1: nothing to evaluate, said so.
    let jump: Vec<_> = windows
        .iter()
        .filter(|w| set.labels[set.clips[w.clip].action] == "jump")
        .copied()
        .collect();
    let e = evaluate(
        &model,
        &rec,
        &set,
        &jump,
        &Default::default(),
        &opts(2),
        &mut |_, _| {},
    )
    .err()
    .unwrap();
    assert!(e.contains("looping"), "{e}");
}

/// `evaluate` on a synthetic set with a small random denoiser: every real-data measure it
/// reports equals an independent computation, and the sample count follows the protocol.
#[test]
fn evaluate_reports_the_real_windows_measures_exactly() {
    use spectralflow::denoiser::Sampler;
    use spectralflow::eval::{evaluate, EvalOptions};
    let (set, rec, model) = eval_fixture(["a", "b"]);
    let (k, t) = (2, 8);
    let opts = EvalOptions {
        samples: 3,
        windows_per_pair: 2,
        sampler: Sampler::Ddim { steps: 4, eta: 1.0 },
        ..Default::default()
    };
    let windows = set.heldout.clone();
    let ev = evaluate(
        &model,
        &rec,
        &set,
        &windows,
        &Default::default(),
        &opts,
        &mut |_, _| {},
    )
    .unwrap();
    // Identity 1 has both actions, each with more than two windows: 2 pairs × 2 windows × 3.
    assert_eq!(ev.overall.samples, 12);
    assert_eq!(ev.overall.windows, windows.len());
    let (acc, _) = score(&rec, &set, &windows);
    assert!((ev.overall.gt_recognition_accuracy.unwrap() - acc).abs() < 1e-12);
    // Eq. 11's velocity term of the real windows, by hand.
    let vel: f64 = windows
        .iter()
        .map(|w| {
            let x = set.window(w);
            let m = k * 3;
            (0..t - 1)
                .flat_map(|f| (0..m).map(move |j| (f, j)))
                .map(|(f, j)| (x[(f + 1) * m + j] - x[f * m + j]).powi(2))
                .sum::<f64>()
                / ((t - 1) * m) as f64
        })
        .sum::<f64>()
        / windows.len() as f64;
    assert!((ev.overall.gt_smoothness.velocity.unwrap() - vel).abs() < 1e-12 * (1.0 + vel));
    // "No motion" vertex error with G = I over the evaluated windows: √(mean_t |ΔĈ_t|²); the
    // evaluated windows of a pair are evenly spaced: indices 0 and len/2.
    let mut stat = Vec::new();
    for a in 0..2 {
        let ws: Vec<_> = windows
            .iter()
            .filter(|w| set.clips[w.clip].action == a)
            .copied()
            .collect();
        for j in [0, ws.len() / 2] {
            let x = set.window(&ws[j]);
            stat.push((x.iter().map(|v| v * v).sum::<f64>() / t as f64).sqrt());
        }
    }
    let expected = stat.iter().sum::<f64>() / stat.len() as f64;
    assert!(
        (ev.overall.vertex_error.no_motion.unwrap() - expected).abs() < 1e-12,
        "{:?} vs {expected}",
        ev.overall.vertex_error.no_motion
    );
    // The confusion of the real windows sums to the windows, its diagonal to the accuracy.
    let total: usize = ev.gt_confusion.iter().flatten().sum();
    let diag: usize = (0..2).map(|a| ev.gt_confusion[a][a]).sum();
    assert_eq!(total, windows.len());
    assert!((diag as f64 / total as f64 - acc).abs() < 1e-12);
    assert_eq!(
        ev.per_action.keys().cloned().collect::<Vec<_>>(),
        vec!["a".to_string(), "b".to_string()]
    );
    // Best of N never exceeds the mean of N.
    assert!(ev.overall.vertex_error.best.unwrap() <= ev.overall.vertex_error.mean.unwrap() + 1e-15);
    assert!(ev.overall.fid.unwrap() >= 0.0 && ev.overall.gt_fid.unwrap() >= 0.0);
    // The like-for-like reference: the four windows the samples started from.
    let chosen: Vec<_> = (0..2)
        .flat_map(|a| {
            let ws: Vec<_> = windows
                .iter()
                .filter(|w| set.clips[w.clip].action == a)
                .copied()
                .collect();
            [ws[0], ws[ws.len() / 2]]
        })
        .collect();
    assert_eq!(ev.overall.matched.windows, 4);
    let (chosen_acc, _) = score(&rec, &set, &chosen);
    assert!((ev.overall.matched.gt_recognition_accuracy.unwrap() - chosen_acc).abs() < 1e-12);
    // Per window: the four chosen windows in order, the recognizer's own label of each real
    // window, three samples each whose labels tally to the samples' confusion matrix.
    assert_eq!(
        ev.per_window
            .iter()
            .map(|w| (w.clip, w.start))
            .collect::<Vec<_>>(),
        chosen.iter().map(|w| (w.clip, w.start)).collect::<Vec<_>>()
    );
    let mut tally = vec![vec![0usize; 2]; 2];
    for (r, w) in ev.per_window.iter().zip(&chosen) {
        let (_, pred) = rec.classify(&set.window(w));
        assert_eq!(r.real_label, set.labels[pred[0]]);
        assert_eq!(r.action, set.labels[set.clips[w.clip].action]);
        assert_eq!(
            (r.sample_labels.len(), r.sample_rmse.len(), r.clip_frames),
            (3, 3, set.clips[w.clip].frames.len())
        );
        let a = set.clips[w.clip].action;
        r.sample_labels
            .iter()
            .for_each(|l| tally[a][set.labels.iter().position(|x| x == l).unwrap()] += 1);
    }
    assert_eq!(
        tally,
        ev.confusion
            .iter()
            .map(|row| row[..2].to_vec())
            .collect::<Vec<_>>()
    );
    // Within one action the mixture weights are uniform: the weighted FID is the plain one.
    for m in ev.per_action.values() {
        assert!(
            (m.matched.fid.unwrap() - m.fid.unwrap()).abs() < 1e-9 * (1.0 + m.fid.unwrap()),
            "{:?} vs {:?}",
            m.matched.fid,
            m.fid
        );
        assert!(
            (m.matched.gt_fid.unwrap() - m.gt_fid.unwrap()).abs()
                < 1e-9 * (1.0 + m.gt_fid.unwrap())
        );
    }
}

fn run_cli(args: &[&str]) -> serde_json::Value {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "spectralflow {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stdout)))
}

/// `eval --report` with the shipped model and recognizer on a data set of the Quaternius Fox
/// and Wolf (held out) built here: every key of the contract, the rest meshes re-aligned to the
/// stored coefficients, real motion that is near-isometric, and a report whose plots decode; a
/// data set of another alignment recipe is refused.
#[test]
fn eval_cli_on_a_held_out_species_writes_the_contract_and_the_report() {
    let (Some(data), Some(_)) = (common::shared_data(), common::shared_models()) else {
        return;
    };
    let d = common::temp_dir("eval-cli");
    let ds = d.join("ds.safetensors");
    let q = data.join("quaternius-animals");
    run_cli(&[
        "dataset",
        "build",
        "--source",
        q.join("Fox.glb").to_str().unwrap(),
        q.join("Wolf.glb").to_str().unwrap(),
        "--holdout",
        "wolf",
        "--out",
        ds.to_str().unwrap(),
        "--json",
    ]);
    let report = d.join("report");
    let j = run_cli(&[
        "eval",
        "--dataset",
        ds.to_str().unwrap(),
        "--samples",
        "2",
        "--windows-per-pair",
        "1",
        "--steps",
        "5",
        "--report",
        report.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(j["identities"], serde_json::json!(["Wolf"]));
    assert_eq!(
        j["mesh_skipped"],
        serde_json::json!([]),
        "the Wolf's rest mesh must re-align to its stored coefficients"
    );
    let o = &j["overall"];
    for key in [
        "recognition_accuracy",
        "gt_recognition_accuracy",
        "fid",
        "gt_fid",
        "diversity",
        "gt_diversity",
        "multimodality",
        "gt_multimodality",
        "arap",
        "gt_arap",
        "rmse",
        "gt_rmse",
    ] {
        assert!(
            o[key].as_f64().is_some_and(|v| v.is_finite() && v >= 0.0),
            "overall.{key} = {}",
            o[key]
        );
    }
    for key in ["best", "mean", "no_motion"] {
        assert!(
            o["vertex_error"][key].as_f64().is_some(),
            "vertex_error.{key}"
        );
    }
    for key in ["velocity", "acceleration"] {
        assert!(
            o["smoothness"][key].as_f64().is_some() && o["gt_smoothness"][key].as_f64().is_some(),
            "smoothness.{key}"
        );
    }
    for key in ["recognition_accuracy", "gt_recognition_accuracy"] {
        assert!(o[key].as_f64().unwrap() <= 1.0);
    }
    // Real animal motion barely distorts the surface: its ARAP against frame 0 is small.
    assert!(
        o["gt_arap"].as_f64().unwrap() < 0.05,
        "real ARAP {}",
        o["gt_arap"]
    );
    // One window per (identity, action) × 2 samples.
    let pairs = j["per_action"].as_object().unwrap().len() as u64;
    assert_eq!(o["samples"].as_u64(), Some(2 * pairs));
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(
        md.contains("## Per action") && md.contains("Fig. 8"),
        "{md}"
    );
    for png in [
        "recognition.png",
        "training-denoiser.png",
        "training-recognizer.png",
        "fig8-before-alignment.png",
        "fig8-after-alignment.png",
    ] {
        let bytes = std::fs::read(report.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let r = dec.read_info().unwrap_or_else(|e| panic!("{png}: {e}"));
        assert!(r.info().width >= 400 && r.info().height >= 300, "{png}");
        assert!(md.contains(png), "report.md links {png}");
    }
    // Clear errors, before any sampling: an unknown Fig. 8 action, a missing data set.
    let fail = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args(args)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = fail(&[
        "eval",
        "--dataset",
        ds.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--pca-action",
        "moonwalk",
    ]);
    assert!(e.contains("moonwalk") && e.contains("walk"), "{e}");
    let e = fail(&["eval", "--dataset", "/nonexistent/ds.safetensors"]);
    assert!(e.contains("/nonexistent/ds.safetensors"), "{e}");
    // A data set aligned otherwise than the model's data is refused, naming both recipes.
    let other = d.join("fmap.safetensors");
    run_cli(&[
        "dataset",
        "build",
        "--source",
        q.join("Wolf.glb").to_str().unwrap(),
        "--basis-transform",
        "fmap",
        "--out",
        other.to_str().unwrap(),
        "--json",
    ]);
    let e = fail(&[
        "eval",
        "--dataset",
        other.to_str().unwrap(),
        "--split",
        "train",
        "--no-meshes",
    ]);
    assert!(
        e.contains("fmap.safetensors") && e.contains("fmap T") && e.contains("orthogonal T"),
        "{e}"
    );
}

/// `eval-mesh` on the demo template (its stored alignment: no network needed): the contract's
/// keys, counts that add up, and a clear error for an unknown action.
#[test]
fn eval_mesh_cli_on_the_template() {
    let j = run_cli(&[
        "eval-mesh",
        "assets/template-quadruped.obj",
        "--action",
        "walk",
        "--samples",
        "3",
        "--steps",
        "5",
        "--cpu",
        "--json",
    ]);
    let walk = &j["per_action"]["walk"];
    assert_eq!(walk["samples"].as_u64(), Some(3));
    let predicted: u64 = walk["predicted"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(predicted, 3);
    let acc = j["recognition_accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&acc) && (acc * 3.0 - (acc * 3.0).round()).abs() < 1e-9);
    assert_eq!(
        walk["predicted"]["walk"].as_u64().unwrap_or(0) as f64,
        acc * 3.0
    );
    for key in ["arap", "rmse"] {
        assert!(
            j[key].as_f64().is_some_and(|v| v.is_finite() && v > 0.0),
            "{key} = {}",
            j[key]
        );
    }
    assert!(j["correspondence"]["condition_number"]
        .as_f64()
        .is_some_and(|c| c >= 1.0));
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "eval-mesh",
            "assets/template-quadruped.obj",
            "--action",
            "moonwalk",
            "--json",
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("moonwalk") && e.contains("all"),
        "{e}"
    );
}

/// The `delta` tensor of a `sample` output: its shape and values.
fn read_delta(p: &std::path::Path) -> (Vec<usize>, Vec<f32>) {
    let bytes = std::fs::read(p).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor("delta").unwrap();
    (
        t.shape().to_vec(),
        t.data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect(),
    )
}

/// `sample` re-references its motion to the given shape by default: the same seed with
/// `--no-anchor` gives the network's own first frame, and the default output is exactly that
/// motion minus its first frame.
#[test]
fn sampled_motion_starts_from_the_given_shape() {
    let d = common::temp_dir("anchor");
    let read = |p: &std::path::Path| read_delta(p).1;
    let (a, b) = (d.join("anchored.safetensors"), d.join("raw.safetensors"));
    // Without the edge-length restoration (on by default), which is not linear in the offsets.
    let base = [
        "sample",
        "--mesh",
        "assets/template-quadruped.obj",
        "--action",
        "walk",
        "--frames",
        "25",
        "--samples",
        "2",
        "--steps",
        "5",
        "--cpu",
        "--isometry",
        "0",
        "--json",
        "--out",
    ];
    let mut args: Vec<&str> = base.to_vec();
    args.push(a.to_str().unwrap());
    run_cli(&args);
    let mut args: Vec<&str> = base.to_vec();
    args.extend([b.to_str().unwrap(), "--no-anchor"]);
    run_cli(&args);
    let (anchored, raw) = (read(&a), read(&b));
    let (m, per) = (96, 25 * 96);
    let mut first_raw = 0.0f32;
    for s in 0..2 {
        for f in 0..25 {
            for j in 0..m {
                let i = s * per + f * m + j;
                let want = raw[i] - raw[s * per + j];
                assert!(
                    (anchored[i] - want).abs() <= 1e-6 * (1.0 + want.abs()),
                    "sample {s} frame {f} entry {j}: {} vs {want}",
                    anchored[i]
                );
                if f == 0 {
                    assert_eq!(anchored[i], 0.0);
                    first_raw = first_raw.max(raw[i].abs());
                }
            }
        }
    }
    assert!(
        first_raw > 0.0,
        "the network's own first frame is not exactly zero"
    );
}

/// Past the model's window `sample` chains windows: with the shipped model, a 49-frame motion
/// begins with exactly the 25-frame draw of the same seed; where the second window joins the
/// first its first step carries on the step before it (the seam eased in, `ease_seam`), and over
/// the eased frames the motion steps no further from one frame to the next than it does elsewhere
/// (no jump at the seam; the restoration off, so frames are the network's).
#[test]
fn a_rollout_continues_the_one_window_draw_without_a_jump() {
    let d = common::temp_dir("rollout");
    let read = |p: &std::path::Path| {
        let (shape, delta) = read_delta(p);
        assert_eq!(shape[0], 2);
        delta
    };
    let (one, long) = (d.join("one.safetensors"), d.join("long.safetensors"));
    for (frames, out) in [("25", &one), ("49", &long)] {
        let j = run_cli(&[
            "sample",
            "--mesh",
            "assets/template-quadruped.obj",
            "--action",
            "walk",
            "--frames",
            frames,
            "--samples",
            "2",
            "--steps",
            "10",
            "--seed",
            "4",
            "--cpu",
            "--isometry",
            "0",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(j["frames"].as_u64(), Some(frames.parse().unwrap()));
        assert_eq!(
            j["seam_ease"].as_u64(),
            Some(spectralflow::denoiser::diffusion::DEFAULT_SEAM_EASE as u64)
        );
    }
    let ease = spectralflow::denoiser::diffusion::DEFAULT_SEAM_EASE;
    let (a, b) = (read(&one), read(&long));
    let m = 96;
    assert_eq!(b.len(), 2 * 49 * m);
    for s in 0..2 {
        assert_eq!(
            &a[s * 25 * m..(s + 1) * 25 * m],
            &b[s * 49 * m..s * 49 * m + 25 * m],
            "sample {s}: the first window is the one-window draw"
        );
        let frame = |f: usize| &b[(s * 49 + f) * m..(s * 49 + f + 1) * m];
        let step = |f: usize| {
            frame(f + 1)
                .iter()
                .zip(frame(f))
                .map(|(x, y)| (x - y).powi(2))
                .sum::<f32>()
                .sqrt()
        };
        let carried = frame(25)
            .iter()
            .zip(frame(24))
            .zip(frame(23))
            .map(|((a, b), c)| ((a - b) - (b - c)).abs())
            .fold(0.0f32, f32::max);
        assert!(
            carried <= 1e-5 * (1.0 + step(23)),
            "sample {s}: the second window's first step is the step before it (off by {carried})"
        );
        let eased = (24..24 + ease).map(step).fold(0.0f32, f32::max);
        let elsewhere = (0..48)
            .filter(|f| !(24..24 + ease).contains(f))
            .map(step)
            .fold(0.0f32, f32::max);
        eprintln!(
            "sample {s}: largest step over the eased seam {eased:.5}, elsewhere {elsewhere:.5}"
        );
        assert!(
            elsewhere > 0.0 && eased <= 1.5 * elsewhere,
            "sample {s}: a jump where the windows join ({eased} against {elsewhere})"
        );
        // The second window moves on: its frames are not a copy of the first window's end.
        assert!(
            (25..49)
                .map(|f| frame(f)
                    .iter()
                    .zip(frame(24))
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0f32, f32::max))
                .fold(0.0f32, f32::max)
                > 1e-3
        );
    }
    // By default two windows of a looping action, one of a one-shot one.
    for (action, frames) in [("walk", 49), ("jump", 25)] {
        let j = run_cli(&[
            "sample",
            "--mesh",
            "assets/template-quadruped.obj",
            "--action",
            action,
            "--steps",
            "2",
            "--cpu",
            "--isometry",
            "0",
            "--json",
            "--out",
            d.join("default.safetensors").to_str().unwrap(),
        ]);
        assert_eq!(j["frames"].as_u64(), Some(frames), "{action}");
    }
    // Past the bound: a clear error, no file.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "sample",
            "--mesh",
            "assets/template-quadruped.obj",
            "--action",
            "walk",
            "--frames",
            "1001",
            "--out",
        ])
        .arg(d.join("x.safetensors"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("--frames 1001") && e.contains("1 to 1000"),
        "{e}"
    );
    assert!(!d.join("x.safetensors").exists());
}

/// `pipeline::Chain::Restored` (the library's API, as `sample --chain restored`): each window is
/// restored as it is drawn, so the first 25 frames of a 49-frame rollout are the restored
/// one-window draw of the same seed (with `Chain::Raw` the whole motion is restored at once,
/// one weight over 49 frames), and the second window starts from that restored frame without
/// a jump.
#[test]
fn a_restored_chain_restores_each_window_as_drawn() {
    use spectralflow::pipeline::{self, Animator, Chain, MeshInput, MotionRequest, Quiet};
    let animator = Animator::load(pipeline::DEFAULT_MODEL.as_ref())
        .unwrap()
        .with_alignments(pipeline::load_alignments(pipeline::DEFAULT_ALIGNMENT.as_ref()).unwrap());
    let input = MeshInput::load(pipeline::DEFAULT_MESH.as_ref()).unwrap();
    let prep = animator.prepare(&input.mesh, &input.path, &Quiet).unwrap();
    let request = |frames: usize| MotionRequest {
        frames: Some(frames),
        samples: 2,
        sampler: spectralflow::denoiser::Sampler::Ddim {
            steps: 10,
            eta: 1.0,
        },
        seed: 4,
        chain: Chain::Restored,
        ..MotionRequest::new("walk")
    };
    let one = animator
        .sample(&prep, &input.mesh, &request(25), None, &Quiet)
        .unwrap();
    let long = animator
        .sample(&prep, &input.mesh, &request(49), None, &Quiet)
        .unwrap();
    assert!(one.isometry.is_some_and(|r| r.mu.is_some()) && long.isometry.is_some());
    let m = 96;
    for s in 0..2 {
        let a = &one.delta[s * 25 * m..(s + 1) * 25 * m];
        let b = &long.delta[s * 49 * m..s * 49 * m + 25 * m];
        let d = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(
            d < 1e-9,
            "sample {s}: the first window differs from the restored one-window draw by {d}"
        );
        let frame = |f: usize| &long.delta[(s * 49 + f) * m..(s * 49 + f + 1) * m];
        let step = |f: usize| {
            frame(f + 1)
                .iter()
                .zip(frame(f))
                .map(|(x, y)| (x - y).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let inside = (0..48).filter(|&f| f != 24).map(step).fold(0.0, f64::max);
        assert!(
            inside > 0.0 && step(24) <= 1.5 * inside,
            "sample {s}: a jump where the windows join ({} against {inside})",
            step(24)
        );
    }
    // The raw chain restores the 49 frames as one motion: its first window is not the
    // one-window draw's (the band limit spans 49 frames).
    let raw = animator
        .sample(
            &prep,
            &input.mesh,
            &MotionRequest {
                chain: Chain::Raw,
                ..request(49)
            },
            None,
            &Quiet,
        )
        .unwrap();
    let d = raw.delta[..25 * m]
        .iter()
        .zip(&one.delta[..25 * m])
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(
        d > 1e-6,
        "the raw chain's first window equals the per-window restoration ({d})"
    );
}

/// `MotionRequest::rest_guidance` (`--rest-guidance`) guides the window drawn from the rest pose
/// and only it: a one-window draw with it equals one drawn at that `guidance`, and in a two-window
/// rollout the first window is that draw while the second differs from a rollout guided
/// throughout (it is drawn at `guidance`); `rollout_guidance` guides the second window: with
/// both set to a scale the rollout is the one guided throughout at it.
#[test]
fn rest_guidance_guides_the_window_from_the_rest_pose_only() {
    use spectralflow::pipeline::{self, Animator, Chain, MeshInput, MotionRequest, Quiet};
    let animator = Animator::load(pipeline::DEFAULT_MODEL.as_ref())
        .unwrap()
        .with_alignments(pipeline::load_alignments(pipeline::DEFAULT_ALIGNMENT.as_ref()).unwrap());
    let input = MeshInput::load(pipeline::DEFAULT_MESH.as_ref()).unwrap();
    let prep = animator.prepare(&input.mesh, &input.path, &Quiet).unwrap();
    let request = |frames: usize, guidance: f64, rest: Option<f64>| MotionRequest {
        frames: Some(frames),
        samples: 2,
        sampler: spectralflow::denoiser::Sampler::Ddim {
            steps: 10,
            eta: 1.0,
        },
        seed: 7,
        guidance,
        rest_guidance: rest,
        rollout_guidance: None,
        isometry: None,
        chain: Chain::Raw,
        pace: None,
        ..MotionRequest::new("walk")
    };
    assert_eq!(
        (
            MotionRequest::new("walk").rest_guidance(),
            MotionRequest::new("walk").rollout_guidance()
        ),
        (
            pipeline::DEFAULT_REST_GUIDANCE,
            pipeline::DEFAULT_ROLLOUT_GUIDANCE
        )
    );
    let draw = |r: MotionRequest| {
        animator
            .sample(&prep, &input.mesh, &r, None, &Quiet)
            .unwrap()
            .delta
    };
    let max_diff = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    let guided = draw(request(25, 2.0, None));
    assert_eq!(draw(request(25, 1.0, Some(2.0))), guided);
    assert!(
        max_diff(&draw(request(25, 1.0, None)), &guided) > 1e-4,
        "guidance 2 draws what guidance 1 does"
    );
    let m = 96;
    let (mixed, all) = (
        draw(request(49, 1.0, Some(2.0))),
        draw(request(49, 2.0, None)),
    );
    for s in 0..2 {
        assert!(
            max_diff(
                &mixed[s * 49 * m..s * 49 * m + 25 * m],
                &guided[s * 25 * m..(s + 1) * 25 * m]
            ) < 1e-12,
            "sample {s}: the first window is the guided one-window draw"
        );
        assert!(
            max_diff(
                &mixed[(s * 49 + 25) * m..(s + 1) * 49 * m],
                &all[(s * 49 + 25) * m..(s + 1) * 49 * m]
            ) > 1e-4,
            "sample {s}: the second window was guided too"
        );
    }
    assert_eq!(
        draw(MotionRequest {
            rollout_guidance: Some(2.0),
            ..request(49, 1.0, Some(2.0))
        }),
        all,
        "rest and rollout guidance 2 guide every window at 2"
    );
    let bad = MotionRequest {
        rollout_guidance: Some(-1.0),
        ..request(49, 1.0, None)
    };
    let e = animator
        .sample(&prep, &input.mesh, &bad, None, &Quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("rollout-guidance"), "{e}");
    let bad = MotionRequest {
        rest_guidance: Some(f64::NAN),
        ..request(25, 1.0, None)
    };
    let e = animator
        .sample(&prep, &input.mesh, &bad, None, &Quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("rest-guidance"), "{e}");
}

/// `MotionRequest::pace`: a walk's second window is the one a rollout drawn at the scale it
/// chose would give (sample by sample), the first window stays at the rest guidance, the
/// choice is reported per window, and an idle (looping, but no gait) is drawn as without it.
#[test]
fn a_rollout_keeps_a_gaits_pace_by_the_scale_of_each_later_window() {
    use spectralflow::denoiser::diffusion::Pace;
    use spectralflow::pipeline::{self, Animator, Chain, MeshInput, MotionRequest, Quiet};
    let animator = Animator::load(pipeline::DEFAULT_MODEL.as_ref())
        .unwrap()
        .with_alignments(pipeline::load_alignments(pipeline::DEFAULT_ALIGNMENT.as_ref()).unwrap());
    let input = MeshInput::load(pipeline::DEFAULT_MESH.as_ref()).unwrap();
    let prep = animator.prepare(&input.mesh, &input.path, &Quiet).unwrap();
    let scales = vec![1.0, 1.5, 2.0, 2.5, 3.0];
    let request = |action: &str, pace: Option<Pace>, rollout: f64| MotionRequest {
        frames: Some(49),
        samples: 3,
        sampler: spectralflow::denoiser::Sampler::Ddim {
            steps: 10,
            eta: 1.0,
        },
        seed: 11,
        rollout_guidance: Some(rollout),
        isometry: None,
        chain: Chain::Raw,
        pace,
        ..MotionRequest::new(action)
    };
    let paced = animator
        .sample(
            &prep,
            &input.mesh,
            &request(
                "walk",
                Some(Pace {
                    scales: scales.clone(),
                    tolerance: 1.05,
                }),
                1.5,
            ),
            None,
            &Quiet,
        )
        .unwrap();
    let m = 96;
    assert_eq!(paced.window_guidance.len(), 3);
    let mut moved = false;
    for (s, g) in paced.window_guidance.iter().enumerate() {
        assert_eq!(g.len(), 2, "sample {s}: two windows");
        assert_eq!(
            g[0],
            pipeline::DEFAULT_REST_GUIDANCE,
            "sample {s}: the first window at the rest guidance"
        );
        assert!(
            scales.contains(&g[1]),
            "sample {s}: {} is no scale of the set",
            g[1]
        );
        moved |= g[1] != 1.5;
        let fixed = animator
            .sample(
                &prep,
                &input.mesh,
                &request("walk", None, g[1]),
                None,
                &Quiet,
            )
            .unwrap();
        assert_eq!(fixed.window_guidance[s], g.clone());
        assert_eq!(
            &paced.delta[s * 49 * m..(s + 1) * 49 * m],
            &fixed.delta[s * 49 * m..(s + 1) * 49 * m],
            "sample {s}: the rollout at the chosen scale {}",
            g[1]
        );
    }
    assert!(
        moved,
        "within ×1.05 some sample should need another scale than 1.5: {:?}",
        paced.window_guidance
    );
    let idle = animator
        .sample(
            &prep,
            &input.mesh,
            &request(
                "idle",
                Some(Pace {
                    scales,
                    tolerance: 1.05,
                }),
                1.5,
            ),
            None,
            &Quiet,
        )
        .unwrap();
    let plain = animator
        .sample(
            &prep,
            &input.mesh,
            &request("idle", None, 1.5),
            None,
            &Quiet,
        )
        .unwrap();
    assert_eq!(idle.delta, plain.delta);
    assert!(idle
        .window_guidance
        .iter()
        .all(|g| g == &[pipeline::DEFAULT_REST_GUIDANCE, 1.5]));
    let bad = MotionRequest {
        pace: Some(Pace {
            scales: vec![1.0],
            tolerance: 0.5,
        }),
        ..request("walk", None, 1.5)
    };
    let e = animator
        .sample(&prep, &input.mesh, &bad, None, &Quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("pace-tolerance"), "{e}");
}

/// `clamp_condition` holds each entry within the bound and counts what it moved (a hand-made
/// case); in the pipeline a body inside the training range is drawn exactly as without it,
/// while a body far out of it is held (entries counted) and drawn from the held condition. (P4's
/// farm Sheep lay up to 18 standard deviations out and its draws crumpled less when held: mean
/// ARAP energy 0.64 → 0.38 on the one-file protocol. With O1's alignment the Sheep lies nearly in
/// range, 4 entries held; the static spot cow, 12 held, is the body far out here, and its held
/// walk is not drawn less crumpled — 0.085 against 0.054 — while on the farm files the clamp
/// still pays: docs/method.md "The shipped model".)
#[test]
fn a_condition_far_outside_the_training_range_is_held_within_it() {
    use spectralflow::denoiser::diffusion::clamp_condition;
    use spectralflow::pipeline::{self, Animator, MeshInput, MotionRequest, Quiet};
    let mut c = vec![-4.0, -3.0, 0.5, 2.9, 3.5, 18.0];
    assert_eq!(clamp_condition(&mut c, 3.0), 3);
    assert_eq!(c, vec![-3.0, -3.0, 0.5, 2.9, 3.0, 3.0]);
    let animator = Animator::load(pipeline::DEFAULT_MODEL.as_ref())
        .unwrap()
        .with_alignments(pipeline::load_alignments(pipeline::DEFAULT_ALIGNMENT.as_ref()).unwrap());
    let request = |action: &str, clamp: Option<f64>| MotionRequest {
        frames: Some(25),
        samples: 4,
        sampler: spectralflow::denoiser::Sampler::Ddim {
            steps: 10,
            eta: 1.0,
        },
        seed: 5,
        condition_clamp: clamp,
        ..MotionRequest::new(action)
    };
    let demo = MeshInput::load(pipeline::DEFAULT_MESH.as_ref()).unwrap();
    let prep = animator.prepare(&demo.mesh, &demo.path, &Quiet).unwrap();
    let held = animator
        .sample(&prep, &demo.mesh, &request("walk", Some(3.0)), None, &Quiet)
        .unwrap();
    assert_eq!(held.condition_clamped, 0, "the demo lies within ±3");
    assert_eq!(
        held.delta,
        animator
            .sample(&prep, &demo.mesh, &request("walk", None), None, &Quiet)
            .unwrap()
            .delta
    );
    let bad = request("walk", Some(0.0));
    assert!(animator
        .sample(&prep, &demo.mesh, &bad, None, &Quiet)
        .unwrap_err()
        .to_string()
        .contains("condition-clamp"));
    let (Some(data), Some(models)) = (common::shared_data(), common::shared_models()) else {
        return;
    };
    let animator = animator.with_descriptor(
        pipeline::descriptor(Some(models.join("ulrssm/smal.pth").to_str().unwrap())).unwrap(),
    );
    let spot = MeshInput::load(&data.join("static/spot/spot_triangulated.obj")).unwrap();
    let prep = animator.prepare(&spot.mesh, &spot.path, &Quiet).unwrap();
    for action in ["walk", "idle"] {
        let held = animator
            .sample(&prep, &spot.mesh, &request(action, Some(3.0)), None, &Quiet)
            .unwrap();
        let free = animator
            .sample(&prep, &spot.mesh, &request(action, None), None, &Quiet)
            .unwrap();
        assert!(
            held.condition_clamped >= 10,
            "{action}: {} entries held",
            held.condition_clamped
        );
        assert_eq!(free.condition_clamped, 0);
        let d = held
            .delta
            .iter()
            .zip(&free.delta)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let size = free.delta.iter().map(|x| x.abs()).fold(0.0, f64::max);
        assert!(
            d > 1e-3 * size,
            "{action}: the held condition did not reach the model ({d} of {size})"
        );
    }
}

/// A motion whose condition was held in range is restored with the held onset
/// (`IsometryOptions::held`), any other with the usual one: on the demo, whose rest pose lies in
/// range, the held onset changes nothing; with every entry held (a clamp of 0.01) it alone
/// decides — the usual onset no longer matters — and an onset of almost 0 holds every motion to
/// the strict bound.
#[test]
fn a_motion_whose_condition_was_held_is_restored_with_the_held_onset() {
    use spectralflow::pipeline::{self, Animator, MeshInput, MotionRequest, Quiet};
    use spectralflow::reconstruct::isometry::IsometryOptions;
    let animator = Animator::load(pipeline::DEFAULT_MODEL.as_ref())
        .unwrap()
        .with_alignments(pipeline::load_alignments(pipeline::DEFAULT_ALIGNMENT.as_ref()).unwrap());
    let demo = MeshInput::load(pipeline::DEFAULT_MESH.as_ref()).unwrap();
    let prep = animator.prepare(&demo.mesh, &demo.path, &Quiet).unwrap();
    let run = |clamp: Option<f64>, onset: f64, held_onset: f64| {
        let iso = IsometryOptions {
            onset,
            held_onset,
            ..Default::default()
        };
        let r = MotionRequest {
            frames: Some(25),
            samples: 3,
            sampler: spectralflow::denoiser::Sampler::Ddim {
                steps: 10,
                eta: 1.0,
            },
            seed: 9,
            condition_clamp: clamp,
            isometry: Some(iso),
            ..MotionRequest::new("jump")
        };
        animator
            .sample(&prep, &demo.mesh, &r, None, &Quiet)
            .unwrap()
    };
    let free = run(None, 0.1, 1e-6);
    assert_eq!(free.condition_clamped, 0);
    assert_eq!(
        free.delta,
        run(None, 0.1, 0.1).delta,
        "nothing held: the held onset is not used"
    );
    let tight = run(Some(0.01), 0.1, 1e-6);
    assert!(tight.condition_clamped > 0);
    assert_eq!(
        tight.delta,
        run(Some(0.01), 0.5, 1e-6).delta,
        "held: the usual onset is not used"
    );
    let loose = run(Some(0.01), 0.1, 0.1);
    let (t, l) = (tight.isometry.unwrap(), loose.isometry.unwrap());
    assert!(
        t.before > 0.02,
        "drawn energy {}: the bound would not bind",
        t.before
    );
    assert!(
        t.after <= 0.02 * 1.05 && t.after < l.after,
        "held to the strict bound 0.02: {} (at onset 0.1: {})",
        t.after,
        l.after
    );
}

/// On the spot cow the first shipped model diverged when conditioned on spot's own shape
/// feature (RMSE twice the shape's size; the mean feature gave motion an order of magnitude
/// smaller). The current model, trained with the mean feature for 30% of its samples, does not:
/// with its own feature spot moves, at most 4× as much as with the mean and far below the shape's
/// size (ΔĈ RMS under 0.1; the first model's was about 1). D1 (d = 4) stayed under 2×; the shipped
/// F1 (d = 8) 2.1× at 0.013. The JSON says which feature was used.
#[test]
fn the_shape_feature_policy_is_reported_and_spot_does_not_diverge() {
    let (Some(data), Some(_)) = (common::shared_data(), common::shared_models()) else {
        return;
    };
    let d = common::temp_dir("mean-feature");
    let spot = data.join("static/spot/spot_triangulated.obj");
    let run = |policy: &str| {
        let out = d.join(format!("{policy}.safetensors"));
        run_cli(&[
            "sample",
            "--mesh",
            spot.to_str().unwrap(),
            "--action",
            "walk",
            "--frames",
            "25",
            "--samples",
            "2",
            "--steps",
            "10",
            "--cpu",
            "--shape-feature",
            policy,
            "--out",
            out.to_str().unwrap(),
            "--json",
        ])
    };
    let (mean, own) = (run("mean"), run("own"));
    assert_eq!(
        (
            mean["shape_feature"]["used"].as_str(),
            own["shape_feature"]["used"].as_str()
        ),
        (Some("mean"), Some("own"))
    );
    assert_eq!(
        mean["shape_feature"]["z_rms"],
        own["shape_feature"]["z_rms"]
    );
    let (a, o) = (
        mean["delta_rms"].as_f64().unwrap(),
        own["delta_rms"].as_f64().unwrap(),
    );
    assert!(
        a > 1e-4 && o > 1e-4,
        "spot does not move: {o} (own) / {a} (mean)"
    );
    assert!(
        o < 4.0 * a && o < 0.1,
        "motion size with the own feature {o} vs the mean {a}: diverging"
    );
}

/// The nearest-real-clip check on a hand-made case: two clips of one action oscillate entry 0
/// (in different phases), a clip of another action drifts entry 1.
#[test]
fn nearest_clip_labels_by_what_moves_and_how_much() {
    use spectralflow::eval::nearest_clip::{descriptor, NearestClip};
    // One entry, frames 0, 1, 0, −1: mean 0, RMS about it √½.
    let d = descriptor(&[0.0, 1.0, 0.0, -1.0], 4, 1);
    assert!(
        d[0].abs() < 1e-15 && (d[1] - 0.5f64.sqrt()).abs() < 1e-15,
        "{d:?}"
    );
    let osc = |phase: f64| -> Vec<f64> {
        (0..8)
            .flat_map(|f| [(f as f64 * 0.8 + phase).sin(), 0.0])
            .collect()
    };
    let drift: Vec<f64> = (0..8).flat_map(|f| [0.0, 0.2 * f as f64]).collect();
    let real = vec![
        (0, 0, (0, 0), descriptor(&osc(0.0), 8, 2)),
        (0, 0, (1, 0), descriptor(&osc(1.3), 8, 2)),
        (0, 1, (2, 0), descriptor(&drift, 8, 2)),
    ];
    let nc = NearestClip::new(real.clone());
    // A real window is labelled leaving itself out.
    assert_eq!(nc.label(0, &real[0].3, Some((0, 0))), Some(0));
    assert_eq!(
        nc.label(0, &real[2].3, Some((2, 0))),
        Some(0),
        "the only drift window left out: nearest is an oscillation"
    );
    // Not leaving it out, it is its own nearest.
    assert_eq!(nc.label(0, &real[2].3, None), Some(1));
    // Generated motions: a weaker oscillation of entry 0 is action 0, a drift of entry 1 action 1.
    let weak: Vec<f64> = osc(0.4).iter().map(|v| 0.7 * v).collect();
    assert_eq!(nc.label(0, &descriptor(&weak, 8, 2), None), Some(0));
    let slow: Vec<f64> = drift.iter().map(|v| 0.8 * v).collect();
    assert_eq!(nc.label(0, &descriptor(&slow, 8, 2), None), Some(1));
    // An identity with no windows, or only the excluded clip, has no label.
    assert_eq!(nc.label(5, &real[0].3, None), None);
    let single = NearestClip::new(vec![(3, 0, (7, 4), real[0].3.clone())]);
    assert_eq!(single.label(3, &real[0].3, Some((7, 4))), None);
    // The transfer ceiling: other bodies' windows of an action judged by identity 0's. Of the
    // two action-0 windows the oscillation is labelled 0 and the drift 1: one half.
    let (wd, sd, dd) = (
        descriptor(&weak, 8, 2),
        descriptor(&slow, 8, 2),
        descriptor(&drift, 8, 2),
    );
    let others = [(0, &wd[..]), (1, &sd[..]), (0, &dd[..])];
    assert_eq!(nc.transfer(0, 0, others), Some(0.5));
    assert_eq!(nc.transfer(0, 1, others), Some(1.0));
    assert_eq!(
        nc.transfer(0, 2, others),
        None,
        "no other window of the action"
    );
    assert_eq!(
        nc.transfer(5, 0, others),
        None,
        "an identity with no windows"
    );
}
