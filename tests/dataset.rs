//! The spectral dataset builder on the shared Quaternius Fox (skinned glTF, 12 clips) and the
//! Sumner horse gallop (OBJ sequence): windows, ΔC, normalization, split, policies, the file.

mod common;

use std::process::Command;

use spectralflow::align::{AlignOptions, Descriptor, Template};
use spectralflow::data::actions::Vocabulary;
use spectralflow::data::dataset::{build, BuildOptions, Dataset};
use spectralflow::mesh::{template, Mesh, WeldOptions};

use common::shared_data;

fn build_shared(frames: usize) -> Option<Dataset> {
    let data = shared_data()?;
    let (v, f) = template::quadruped(0.04);
    let opts = BuildOptions {
        frames,
        holdout: vec!["fox".into()],
        ..Default::default()
    };
    let tpl = Template::build(
        Mesh::from_triangles(v, f, &WeldOptions::default())
            .unwrap()
            .1,
        &Descriptor::Wks,
        &AlignOptions::default(),
    )
    .unwrap();
    let sources = [
        data.join("quaternius-animals/Fox.glb"),
        data.join("sumner-horse-gallop"),
    ];
    Some(
        build(
            &sources,
            &tpl,
            &Descriptor::Wks,
            &Vocabulary::default(),
            &opts,
            &mut |_, _| {},
        )
        .unwrap(),
    )
}

#[test]
fn windows_offsets_normalization_and_split() {
    let Some(ds) = build_shared(25) else { return };
    let (k, t) = (ds.k, ds.frames);
    assert_eq!(ds.identities.len(), 2);
    let horse = ds
        .identities
        .iter()
        .position(|i| i.name == "sumner-horse")
        .expect("identity of the OBJ sequence");
    let fox = ds.identities.iter().position(|i| i.name == "Fox").unwrap();
    assert!(ds.identities[fox].validation && !ds.identities[horse].validation);
    // Every identity carries its edge rows (E × k) for the edge-length loss, with real lengths.
    for id in &ds.identities {
        assert_eq!(
            (id.edges.nrows(), id.edges.ncols()),
            (spectralflow::data::dataset::EDGE_SAMPLES, k),
            "{}",
            id.name
        );
        let e = &id.edges * &id.c_star;
        let mean_len = (0..e.nrows())
            .map(|r| (0..3).map(|c| e[(r, c)] * e[(r, c)]).sum::<f64>().sqrt())
            .sum::<f64>()
            / e.nrows() as f64;
        assert!(
            mean_len > 1e-3 && mean_len < 0.2,
            "{}: mean rest edge length {mean_len} (template units)",
            id.name
        );
    }
    // Every clip labelled; every clip makes at least one window.
    assert_eq!(ds.clips.len(), 13);
    assert!(
        ds.clips
            .iter()
            .all(|c| c.action.is_some() && c.windows >= 1),
        "{:?}",
        ds.clips
    );
    // The gallop (48 frames, T = 25, stride 13): starts 0, 13 and 23.
    let gallop: Vec<&_> = ds.windows.iter().filter(|w| w.identity == horse).collect();
    assert_eq!(
        gallop.iter().map(|w| w.start).collect::<Vec<_>>(),
        vec![0, 13, 23]
    );
    assert!(gallop
        .iter()
        .all(|w| ds.labels[w.action] == "run" && w.delta.len() == t * k * 3));
    // The OBJ sequence's rest is its first frame, so ΔC of frame 0 is zero.
    let d0 = &gallop[0].delta[..k * 3];
    assert!(d0.iter().all(|x| x.abs() < 1e-5), "ΔC_0 = {:?}", &d0[..6]);
    // ... and windows overlap consistently: frame 13 of window 0 is frame 0 of window 1.
    for j in 0..k * 3 {
        assert_eq!(gallop[0].delta[13 * k * 3 + j], gallop[1].delta[j]);
    }
    // Reconstruction error of k = 32 in the aligned basis (template units).
    // Measured 0.030–0.042 (template units).
    assert!(
        ds.clips
            .iter()
            .all(|c| c.rms_error > 0.0 && c.rms_error < 0.06),
        "{:?}",
        ds.clips.iter().map(|c| c.rms_error).collect::<Vec<_>>()
    );
    // Normalization over the training windows only (the horse's), recomputed here.
    let mut mean = vec![0.0f64; k * 3];
    let mut n = 0.0;
    for w in &gallop {
        for fr in w.delta.chunks(k * 3) {
            for j in 0..k * 3 {
                mean[j] += fr[j] as f64;
            }
            n += 1.0;
        }
    }
    for j in 0..k * 3 {
        assert!(
            (mean[j] / n - ds.mean[j] as f64).abs() < 1e-5 * (1.0 + ds.mean[j].abs() as f64),
            "mean[{j}]"
        );
    }
    assert!(ds.std.iter().all(|s| *s > 0.0 && s.is_finite()));
}

#[test]
fn short_clips_are_looped_when_cyclic_and_resampled_otherwise() {
    let Some(ds) = build_shared(90) else { return };
    let k3 = ds.k * 3;
    let mut seen = (false, false);
    for (ci, c) in ds.clips.iter().enumerate() {
        let w: Vec<&_> = ds.windows.iter().filter(|w| w.clip == ci).collect();
        if c.frames >= 90 {
            continue;
        }
        assert_eq!(w.len(), 1, "{}", c.clip);
        let cyclic = ["idle", "walk", "run", "eat"].contains(&c.action.as_deref().unwrap());
        assert_eq!(
            c.policy,
            if cyclic { "looped" } else { "resampled" },
            "{}",
            c.clip
        );
        let fr = |i: usize| &w[0].delta[i * k3..(i + 1) * k3];
        if cyclic {
            // Frame j repeats every period p ≤ F frames.
            let p = (1..=c.frames).find(|&p| fr(p) == fr(0)).expect("a period");
            assert!(
                p == c.frames || p == c.frames - 1,
                "{}: period {p} of {} frames",
                c.clip,
                c.frames
            );
            seen.0 = true;
        } else {
            seen.1 = true;
        }
    }
    assert!(seen.0 && seen.1, "both policies exercised");
}

#[test]
fn cli_build_and_stats_agree() {
    let Some(data) = shared_data() else { return };
    let d = common::temp_dir("dataset-cli");
    let out = d.join("ds.safetensors");
    let bin = env!("CARGO_BIN_EXE_spectralflow");
    let o = Command::new(bin)
        .args([
            "dataset",
            "build",
            "--source",
            data.join("sumner-horse-gallop").to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--features",
            "wks",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let b: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (b["identities"].as_u64(), b["windows"].as_u64()),
        (Some(1), Some(3))
    );
    // `--exclude` leaves an identity out before any spectral work, and says so.
    let o2 = Command::new(bin)
        .args([
            "dataset",
            "build",
            "--source",
            data.join("sumner-horse-gallop").to_str().unwrap(),
            data.join("gltf-fox").to_str().unwrap(),
            "--exclude",
            "fox",
            "--out",
            d.join("ex.safetensors").to_str().unwrap(),
            "--features",
            "wks",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        o2.status.success(),
        "{}",
        String::from_utf8_lossy(&o2.stderr)
    );
    let b2: serde_json::Value = serde_json::from_slice(&o2.stdout).unwrap();
    assert_eq!(b2["identities"].as_u64(), Some(1));
    assert!(
        b2["notes"].as_array().unwrap().iter().any(|n| n
            .as_str()
            .unwrap()
            .contains("--exclude fox: 1 identities left out")),
        "{b2}"
    );
    let o = Command::new(bin)
        .args(["dataset", "stats", out.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["windows"], 3);
    assert_eq!(s["windows_per_action"]["run"], 3);
    // The sequence's folder is its source: all 3 windows, and its one clip's error.
    assert_eq!(s["windows_per_source"]["sumner-horse-gallop"], 3);
    assert_eq!(
        s["rms_error_per_source"]["sumner-horse-gallop"],
        s["rms_error"]["median"]
    );
    assert_eq!(s["k"], "32");
    // The tensors have the documented shapes.
    let bytes = std::fs::read(&out).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("delta").unwrap().shape(), &[3, 25, 32, 3]);
    assert_eq!(st.tensor("shape_feature").unwrap().shape(), &[1, 32, 20]);
    // Bad inputs: a missing source, and stats of a file that is not a data set.
    let o = Command::new(bin)
        .args([
            "dataset",
            "build",
            "--source",
            d.join("nope.glb").to_str().unwrap(),
            "--out",
            d.join("x.safetensors").to_str().unwrap(),
            "--features",
            "wks",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("nope.glb"));
    assert!(!d.join("x.safetensors").exists(), "no output on failure");
    // A window naming identity -1: refused by `stats` and by the trainer's reader, by name.
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let at = 8
        + n
        + header["window_identity"]["data_offsets"][0]
            .as_u64()
            .unwrap() as usize;
    let mut neg = bytes.clone();
    neg[at..at + 8].copy_from_slice(&(-1i64).to_le_bytes());
    std::fs::write(d.join("neg.safetensors"), &neg).unwrap();
    let o = Command::new(bin)
        .args([
            "dataset",
            "stats",
            d.join("neg.safetensors").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && e.contains("neg.safetensors")
            && e.contains("window_identity")
            && e.contains("-1"),
        "{e}"
    );
    let e = spectralflow::denoiser::train::TrainingSet::open(&d.join("neg.safetensors"))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("neg.safetensors") && e.contains("window_identity"),
        "{e}"
    );
    std::fs::write(d.join("junk.safetensors"), b"junk").unwrap();
    let o = Command::new(bin)
        .args([
            "dataset",
            "stats",
            d.join("junk.safetensors").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("junk.safetensors"));
}

#[test]
fn augmented_identities_follow_their_species_split() {
    let Some(data) = shared_data() else { return };
    let (v, f) = template::quadruped(0.04);
    let tpl = Template::build(
        Mesh::from_triangles(v, f, &WeldOptions::default())
            .unwrap()
            .1,
        &Descriptor::Wks,
        &AlignOptions::default(),
    )
    .unwrap();
    let opts = BuildOptions {
        augment: 2,
        holdout: vec!["fox".into()],
        ..Default::default()
    };
    let ds = build(
        &[
            data.join("quaternius-animals/Fox.glb"),
            data.join("sumner-horse-gallop"),
        ],
        &tpl,
        &Descriptor::Wks,
        &Vocabulary::default(),
        &opts,
        &mut |_, _| {},
    )
    .unwrap();
    let names: Vec<&str> = ds.identities.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(
        names,
        vec!["Fox", "Fox~aug1", "Fox~aug2", "sumner-horse"],
        "the OBJ sequence is not skinned: no augmentation"
    );
    assert!(ds.identities[..3].iter().all(|i| i.validation) && !ds.identities[3].validation);
    // The augmented foxes are other shapes: their rest coefficients differ.
    let d = (&ds.identities[0].c_star - &ds.identities[1].c_star).norm_max();
    assert!(d > 1e-3, "augmented C* equals the original's ({d})");
    let worst = ds
        .clips
        .iter()
        .map(|c| (c.rms_error, c.identity.as_str(), c.clip.as_str()))
        .fold((0.0, "", ""), |m, x| if x.0 > m.0 { x } else { m });
    // Measured 0.090 at worst (an augmented fox; the whole augmented shared set reaches 0.28).
    assert!(worst.0 < 0.12, "worst reconstruction {worst:?}");
}

/// `train` → checkpoint → `train --resume` → `sample` through the command line, on a data set
/// of the Sumner gallop (WKS features, one identity, three windows).
#[test]
fn cli_train_resume_and_sample() {
    let Some(data) = shared_data() else { return };
    let d = common::temp_dir("train-cli");
    let bin = env!("CARGO_BIN_EXE_spectralflow");
    let ds = d.join("ds.safetensors");
    let run = |args: &[&str]| {
        let o = Command::new(bin).args(args).output().unwrap();
        assert!(
            o.status.success(),
            "spectralflow {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&o.stdout)
            .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stdout)))
    };
    run(&[
        "dataset",
        "build",
        "--source",
        data.join("sumner-horse-gallop").to_str().unwrap(),
        "--out",
        ds.to_str().unwrap(),
        "--features",
        "wks",
        "--json",
    ]);
    let model = d.join("m.safetensors");
    let arch = [
        "--coef-dim",
        "2",
        "--layers",
        "1",
        "--heads",
        "2",
        "--mlp-ratio",
        "1",
        "--batch",
        "4",
        "--eval-every",
        "10",
        "--checkpoint-every",
        "10",
        "--json",
    ];
    let mut args = vec![
        "train",
        "--dataset",
        ds.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
        "--steps",
        "20",
    ];
    args.extend(arch);
    let j = run(&args);
    assert_eq!(j["steps_this_run"], 20);
    let ckpt = d.join("m.ckpt.safetensors");
    let log = d.join("m.csv");
    assert!(ckpt.exists() && log.exists());
    let m20 = spectralflow::denoiser::Model::load(&model).unwrap();
    assert_eq!(
        (
            m20.config().coef_dim,
            m20.config().layers,
            m20.config().k,
            m20.config().feature_dim
        ),
        (2, 1, 32, 20)
    );
    // Resume to 30 steps: the log keeps its rows and goes on (steps 10, 20, 30; no held-out cells).
    let mut args = vec![
        "train",
        "--dataset",
        ds.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
        "--steps",
        "30",
        "--resume",
        ckpt.to_str().unwrap(),
    ];
    args.extend(arch);
    let j = run(&args);
    assert_eq!(j["steps_this_run"], 10);
    let text = std::fs::read_to_string(&log).unwrap();
    let steps: Vec<&str> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(steps, vec!["10", "20", "30"]);
    assert!(
        text.lines().nth(1).unwrap().contains(",,,"),
        "no held-out windows → empty cells: {text}"
    );
    // Sample two motions of 20 frames for the gallop's first frame.
    let mesh = data.join("sumner-horse-gallop/horse-gallop-0001.obj.gz");
    let out = d.join("motion.safetensors");
    let j = run(&[
        "sample",
        "--model",
        model.to_str().unwrap(),
        "--mesh",
        mesh.to_str().unwrap(),
        "--action",
        "run",
        "--frames",
        "20",
        "--steps",
        "5",
        "--samples",
        "2",
        "--features",
        "wks",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(
        (j["samples"].as_u64(), j["frames"].as_u64()),
        (Some(2), Some(20))
    );
    let bytes = std::fs::read(&out).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let f32s = |n: &str| -> Vec<f32> {
        st.tensor(n)
            .unwrap()
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect()
    };
    assert_eq!(st.tensor("delta").unwrap().shape(), &[2, 20, 32, 3]);
    let (delta, coef, c0) = (f32s("delta"), f32s("coefficients"), f32s("c0"));
    for (i, (dv, cv)) in delta.iter().zip(&coef).enumerate() {
        assert!(
            (cv - (dv + c0[i % 96])).abs() <= 1e-6 * (1.0 + cv.abs()),
            "Ĉ_t = Ĉ_0 + ΔĈ_t at {i}"
        );
    }
    // The two samples differ (different noise), and Ĉ_0 is the data set's C* of the same mesh.
    assert!(delta[..20 * 96]
        .iter()
        .zip(&delta[20 * 96..])
        .any(|(a, b)| a != b));
    let dbytes = std::fs::read(&ds).unwrap();
    let dst = safetensors::SafeTensors::deserialize(&dbytes).unwrap();
    let cstar: Vec<f32> = dst
        .tensor("c_star")
        .unwrap()
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let worst = c0
        .iter()
        .zip(&cstar)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "c0 differs from the data set's C* by {worst}");
    // Clear errors: an unknown action lists the vocabulary; no frames; a missing data set.
    let o = Command::new(bin)
        .args([
            "sample",
            "--model",
            model.to_str().unwrap(),
            "--mesh",
            mesh.to_str().unwrap(),
            "--action",
            "moonwalk",
            "--features",
            "wks",
            "--out",
            d.join("x.safetensors").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("moonwalk") && e.contains("walk, "),
        "{e}"
    );
    let o = Command::new(bin)
        .args([
            "sample",
            "--model",
            model.to_str().unwrap(),
            "--mesh",
            mesh.to_str().unwrap(),
            "--action",
            "run",
            "--frames",
            "0",
            "--features",
            "wks",
            "--out",
            d.join("x.safetensors").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        !o.status.success()
            && String::from_utf8_lossy(&o.stderr).contains("--frames 0: expected 1 to")
    );
    assert!(!d.join("x.safetensors").exists());
    let o = Command::new(bin)
        .args([
            "train",
            "--dataset",
            d.join("nope.safetensors").to_str().unwrap(),
            "--out",
            d.join("y.safetensors").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("nope.safetensors"));
}
