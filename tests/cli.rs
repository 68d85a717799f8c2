//! The `spectralflow` command line: its JSON contract, its files and its errors.

mod common;

use std::path::Path;
use std::process::Command;

use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::{shapes, Mesh, WeldOptions};
use spectralflow::spectrum::{eigenbasis, EigenOptions};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_spectralflow"))
}

fn run_json(args: &[&str]) -> serde_json::Value {
    let out = bin().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "spectralflow {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    // Exactly one JSON object and nothing else on stdout.
    assert_eq!(
        text.trim().lines().count(),
        1,
        "stdout must hold one line of JSON: {text}"
    );
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}

fn write_sphere(dir: &Path, name: &str, squash: f64) -> std::path::PathBuf {
    let (mut v, f) = shapes::icosphere(3);
    for p in v.iter_mut() {
        p[2] *= squash;
        p[0] = 2.0 * p[0] + 5.0; // off-centre, not unit size: the CLI normalizes
    }
    let p = dir.join(name);
    std::fs::write(&p, common::obj_text(&v, &f)).unwrap();
    p
}

#[test]
fn spectrum_json_contract_matches_the_library() {
    let d = common::temp_dir("cli-spectrum");
    let mesh = write_sphere(&d, "ellipsoid.obj", 0.7);
    let j = run_json(&["spectrum", mesh.to_str().unwrap(), "--k", "12", "--json"]);
    for key in [
        "vertices",
        "faces",
        "components",
        "k",
        "eigenvalues",
        "max_residual",
        "orthonormality_error",
        "seconds",
    ] {
        assert!(j.get(key).is_some(), "missing key {key}: {j}");
    }
    for key in ["load", "laplacian", "eigensolve", "total"] {
        assert!(
            j["seconds"][key].as_f64().is_some(),
            "missing seconds.{key}"
        );
    }
    assert_eq!(j["vertices"], 642);
    assert_eq!(j["faces"], 1280);
    assert_eq!(j["components"], 1);
    assert_eq!(j["k"], 12);
    assert!(j["max_residual"].as_f64().unwrap() <= 1e-8);
    assert!(j["orthonormality_error"].as_f64().unwrap() <= 1e-10);
    // The same numbers as the library on the same file.
    let (_, m) = Mesh::load(&mesh, &WeldOptions::default()).unwrap();
    let ops = Operators::build(&m, &LaplacianOptions::default());
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k: 12,
            ..Default::default()
        },
    )
    .unwrap();
    let ev: Vec<f64> = j["eigenvalues"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for (a, b) in ev.iter().zip(&b.values) {
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0));
    }
}

#[test]
fn spectrum_out_writes_a_readable_safetensors_file() {
    let d = common::temp_dir("cli-out");
    let mesh = write_sphere(&d, "s.obj", 1.0);
    let out = d.join("basis.safetensors");
    run_json(&[
        "spectrum",
        mesh.to_str().unwrap(),
        "--k",
        "8",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let bytes = std::fs::read(&out).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let basis = st.tensor("basis").unwrap();
    assert_eq!(basis.shape(), &[642, 8]);
    assert_eq!(basis.dtype(), safetensors::Dtype::F64);
    assert_eq!(st.tensor("eigenvalues").unwrap().shape(), &[8]);
    assert_eq!(st.tensor("mass").unwrap().shape(), &[642]);
    let wm = st.tensor("weld_map").unwrap();
    assert_eq!(wm.shape(), &[642]);
    assert_eq!(wm.dtype(), safetensors::Dtype::I64);
    // Row-major n × k: φ is M-orthonormal.
    let phi: Vec<f64> = basis
        .data()
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let mass: Vec<f64> = st
        .tensor("mass")
        .unwrap()
        .data()
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    for a in 0..8 {
        for b in 0..8 {
            let g: f64 = (0..642)
                .map(|i| phi[i * 8 + a] * mass[i] * phi[i * 8 + b])
                .sum();
            assert!((g - if a == b { 1.0 } else { 0.0 }).abs() < 1e-10);
        }
    }
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(meta["k"], "8");
    assert_eq!(meta["laplacian"], "intrinsic-delaunay");
}

#[test]
fn reconstruct_of_a_pose_writes_the_file_topology() {
    let d = common::temp_dir("cli-recon");
    let rest = write_sphere(&d, "rest.obj", 1.0);
    let pose = write_sphere(&d, "pose.obj", 0.6);
    let out = d.join("recon.obj");
    let j = run_json(&[
        "reconstruct",
        rest.to_str().unwrap(),
        "--target",
        pose.to_str().unwrap(),
        "--k",
        "32",
        "--lambda-lap",
        "0",
        "--lambda-l2",
        "0",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let (rms, max) = (
        j["rms_error"].as_f64().unwrap(),
        j["max_error"].as_f64().unwrap(),
    );
    assert!(rms > 0.0 && rms <= max, "rms {rms} max {max}");
    // A squashed ellipsoid is smooth: 32 modes project it to about 1% of the radius.
    assert!(max < 0.02, "max error {max}");
    // The default regularization (λ_Lap = λ_ℓ2 = 1e-3, mass-normalized) damps the upper modes:
    // the reconstruction is smoother, hence farther from the target.
    let reg = run_json(&[
        "reconstruct",
        rest.to_str().unwrap(),
        "--target",
        pose.to_str().unwrap(),
        "--k",
        "32",
        "--json",
    ]);
    assert!(reg["rms_error"].as_f64().unwrap() > rms);
    assert_eq!(reg["lambda_lap"], 1e-3);
    assert_eq!(reg["smoothness"], "mass-normalized");
    for key in ["load", "laplacian", "eigensolve", "total"] {
        assert!(j["seconds"][key].as_f64().is_some());
    }
    // The written mesh has the file's vertex order and frame: its distance to the target,
    // in the target's units, is the reported error times the normalization scale.
    let a = spectralflow::mesh::load_raw(&out).unwrap();
    let b = spectralflow::mesh::load_raw(&pose).unwrap();
    assert_eq!(a.positions.len(), b.positions.len());
    assert_eq!(a.triangles, b.triangles);
    let (_, m) = Mesh::load(&rest, &WeldOptions::default()).unwrap();
    let worst = a
        .positions
        .iter()
        .zip(&b.positions)
        .map(|(p, q)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        })
        .fold(0.0f64, f64::max);
    assert!(
        (worst * m.normalization.scale - max).abs() < 1e-6 * max.max(1e-9),
        "file error {worst} vs reported {max}"
    );
}

#[test]
fn errors_are_clear_and_leave_no_half_written_output() {
    let d = common::temp_dir("cli-errors");
    // Missing file.
    let out = bin()
        .args([
            "spectrum",
            d.join("missing.obj").to_str().unwrap(),
            "--json",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("missing.obj"), "{err}");
    assert!(out.stdout.is_empty());
    // k larger than the vertex count, with --out pointing at an existing file: the file stays.
    let tri = d.join("tri.obj");
    std::fs::write(&tri, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let keep = d.join("keep.safetensors");
    std::fs::write(&keep, b"previous").unwrap();
    let out = bin()
        .args([
            "spectrum",
            tri.to_str().unwrap(),
            "--k",
            "32",
            "--out",
            keep.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("tri.obj") && err.contains("--k 3"), "{err}");
    assert_eq!(std::fs::read(&keep).unwrap(), b"previous");
    // A target with another topology.
    let sphere = write_sphere(&d, "s.obj", 1.0);
    let out = bin()
        .args([
            "reconstruct",
            sphere.to_str().unwrap(),
            "--target",
            tri.to_str().unwrap(),
            "--k",
            "4",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("tri.obj") && err.contains("expected 642 vertices") && err.contains("found 3"),
        "{err}"
    );
    // Output into a directory that does not exist: an error, nothing written.
    let bad = d.join("no/such/dir/out.obj");
    let out = bin()
        .args([
            "reconstruct",
            sphere.to_str().unwrap(),
            "--k",
            "4",
            "--out",
            bad.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("out.obj"));
    assert!(!bad.exists());
    // Negative regularization.
    let out = bin()
        .args(["reconstruct", sphere.to_str().unwrap(), "--lambda-lap=-1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--lambda-lap"));
}

#[test]
fn shared_horse_gallop_pose_reconstruction() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let rest = data.join("sumner-horse-gallop/horse-gallop-0001.obj.gz");
    let pose = data.join("sumner-horse-gallop/horse-gallop-0024.obj.gz");
    let s = run_json(&["spectrum", rest.to_str().unwrap(), "--json"]);
    assert_eq!(s["vertices"], 8431);
    assert_eq!(s["k"], 32);
    assert!(
        s["max_residual"].as_f64().unwrap() <= 1e-8,
        "{}",
        s["max_residual"]
    );
    assert!(s["orthonormality_error"].as_f64().unwrap() <= 1e-10);
    let rms = |extra: &[&str]| {
        let mut a = vec![
            "reconstruct",
            rest.to_str().unwrap(),
            "--target",
            pose.to_str().unwrap(),
            "--json",
        ];
        a.extend_from_slice(extra);
        run_json(&a)["rms_error"].as_f64().unwrap()
    };
    let (e32, e64) = (
        rms(&["--lambda-lap", "0", "--lambda-l2", "0"]),
        rms(&["--k", "64", "--lambda-lap", "0", "--lambda-l2", "0"]),
    );
    assert!(
        e64 < e32,
        "k = 64 ({e64}) must reconstruct better than k = 32 ({e32})"
    );
    assert!(e32 < 0.05, "k = 32 rms error {e32} (unit-sphere units)");
    // The paper's smoothness term at this resolution barely regularizes; the mass-normalized
    // default does (docs/method.md "Regularized spectral reconstruction": it low-passes modes with λ above about 1/√λ_Lap).
    let (paper, normed) = (rms(&["--smoothness", "paper"]), rms(&[]));
    assert!(
        (paper - e32).abs() < 0.1 * e32,
        "paper form {paper} vs projection {e32}"
    );
    assert!(normed > paper, "mass-normalized {normed} vs paper {paper}");
}

#[test]
fn reconstruct_decodes_on_gpu_or_cpu_with_the_same_result() {
    let d = common::temp_dir("cli-backend");
    let rest = write_sphere(&d, "rest.obj", 1.0);
    let cpu = run_json(&[
        "reconstruct",
        rest.to_str().unwrap(),
        "--k",
        "16",
        "--cpu",
        "--json",
    ]);
    assert_eq!(cpu["backend"], "cpu");
    let out = bin()
        .args([
            "reconstruct",
            rest.to_str().unwrap(),
            "--k",
            "16",
            "--gpu",
            "--json",
        ])
        .output()
        .unwrap();
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            std::env::var("CI").map(|v| v != "true").unwrap_or(true),
            "CI=true but --gpu failed: {err}"
        );
        eprintln!("skipping the GPU half: {err}");
        return;
    }
    let gpu: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(gpu["backend"].as_str().unwrap().starts_with("gpu"));
    // The f32 kernel against the f64 reference: errors agree to f32 rounding.
    for key in ["rms_error", "max_error"] {
        let (a, b) = (cpu[key].as_f64().unwrap(), gpu[key].as_f64().unwrap());
        assert!((a - b).abs() < 1e-5, "{key}: cpu {a} gpu {b}");
    }
}

/// The adapter choice of `Gpu::new`: `WGPU_ADAPTER_NAME` naming no adapter is a clear error
/// that lists the adapters present; naming the one a plain run picked picks it again.
#[test]
fn wgpu_adapter_name_picks_the_adapter_or_lists_those_present() {
    let d = common::temp_dir("cli-adapter");
    let rest = write_sphere(&d, "rest.obj", 1.0);
    let args = [
        "reconstruct",
        rest.to_str().unwrap(),
        "--k",
        "8",
        "--gpu",
        "--json",
    ];
    let out = bin()
        .args(args)
        .env("WGPU_ADAPTER_NAME", "no-such-adapter-7f3a")
        .output()
        .unwrap();
    assert!(
        !out.status.success() && out.stdout.is_empty(),
        "a missing adapter must fail with nothing on stdout"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("WGPU_ADAPTER_NAME")
            && err.contains("no-such-adapter-7f3a")
            && err.contains("matches none of the adapters present"),
        "{err}"
    );
    let plain = bin().args(args).output().unwrap();
    if !plain.status.success() {
        assert!(
            std::env::var("CI").map(|v| v != "true").unwrap_or(true),
            "CI=true but --gpu failed: {}",
            String::from_utf8_lossy(&plain.stderr)
        );
        eprintln!("skipping the positive half: no adapter here");
        return;
    }
    let backend = serde_json::from_slice::<serde_json::Value>(&plain.stdout).unwrap()["backend"]
        .as_str()
        .unwrap()
        .to_string();
    // "gpu (NAME (Backend, Type))": the adapter's first word, in another case.
    let name = backend
        .trim_start_matches("gpu")
        .trim_start_matches([' ', '(', ':'])
        .split_whitespace()
        .next()
        .unwrap()
        .to_uppercase();
    let chosen = bin()
        .args(args)
        .env("WGPU_ADAPTER_NAME", &name)
        .output()
        .unwrap();
    assert!(
        chosen.status.success(),
        "WGPU_ADAPTER_NAME={name}: {}",
        String::from_utf8_lossy(&chosen.stderr)
    );
    let got = serde_json::from_slice::<serde_json::Value>(&chosen.stdout).unwrap()["backend"]
        .as_str()
        .unwrap()
        .to_string();
    assert_eq!(got, backend, "the named adapter is the one picked");
}

/// Out-of-range options are usage errors (exit code 2, the option and its value named, nothing
/// written), failures exit 1, and a target of another topology names both vertex counts the
/// right way round (issue [robust]'s validation gaps).
#[test]
fn usage_errors_exit_2_and_name_the_option() {
    let d = common::temp_dir("usage");
    let sphere = write_sphere(&d, "s.obj", 1.0);
    let root = env!("CARGO_MANIFEST_DIR");
    let cases: [(&[&str], &str); 10] = [
        (&["spectrum", "--weld-tol", "nan"], "--weld-tol NaN"),
        (&["spectrum", "--weld-tol=-1"], "--weld-tol -1"),
        (
            &[
                "animate",
                "--action",
                "walk",
                "--guidance",
                "1e30",
                "--out",
                "x.glb",
            ],
            "--guidance",
        ),
        (
            &["animate", "--action", "moonwalk", "--out", "x.glb"],
            "unknown action `moonwalk`",
        ),
        (
            &[
                "animate",
                "--action",
                "walk",
                "--out",
                "x.glb",
                "--preview",
                "x.mp4",
            ],
            "--preview",
        ),
        (
            &[
                "sample",
                "--mesh",
                "assets/template-quadruped.obj",
                "--action",
                "walk",
                "--samples",
                "0",
                "--out",
                "x.safetensors",
            ],
            "--samples 0",
        ),
        (
            &[
                "animate",
                "--action",
                "walk",
                "--pace-tolerance",
                "0.5",
                "--out",
                "x.glb",
            ],
            "--pace-tolerance 0.5",
        ),
        (
            &[
                "animate",
                "--action",
                "walk",
                "--pace-scales",
                "1,-2",
                "--out",
                "x.glb",
            ],
            "--pace-scales -2",
        ),
        (
            &[
                "animate",
                "--action",
                "walk",
                "--pace-scales",
                "1,2",
                "--no-pace",
                "--out",
                "x.glb",
            ],
            "--no-pace",
        ),
        (
            &[
                "animate",
                "--action",
                "walk",
                "--condition-clamp=-1",
                "--out",
                "x.glb",
            ],
            "--condition-clamp -1",
        ),
    ];
    for (args, want) in cases {
        let mut c = bin();
        c.current_dir(root).args(args);
        if args[0] == "spectrum" {
            c.arg(&sphere);
        }
        let o = c.output().unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(want), "{args:?}: {e}");
    }
    assert!(
        !Path::new(root).join("x.glb").exists() && !Path::new(root).join("x.safetensors").exists()
    );
    // A failure, not a usage error: a missing mesh file.
    let o = bin()
        .args(["spectrum"])
        .arg(d.join("none.obj"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    // Another topology: expected the mesh's count, found the target's.
    let other = d.join("other.obj");
    let (v, f) = shapes::icosphere(2);
    std::fs::write(&other, common::obj_text(&v, &f)).unwrap();
    let o = bin()
        .args(["reconstruct"])
        .arg(&sphere)
        .arg("--target")
        .arg(&other)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("expected 642 vertices") && e.contains("found 162"),
        "{e}"
    );
}

/// `sample` reports the scale each window was drawn at: a gait's later window at one of
/// `--pace-scales` by default, every window at `--guidance` when it is given alone (the pace
/// then off), and at the rollout guidance with `--no-pace`.
#[test]
fn sample_reports_the_guidance_of_each_window() {
    let d = common::temp_dir("sample-pace");
    let out = d.join("m.safetensors");
    let out = out.to_str().unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let run = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "sample",
            "--mesh",
            "assets/template-quadruped.obj",
            "--action",
            "walk",
            "--frames",
            "49",
            "--samples",
            "2",
            "--steps",
            "5",
            "--cpu",
            "--out",
            out,
            "--json",
        ];
        args.extend_from_slice(extra);
        let o = bin().current_dir(root).args(&args).output().unwrap();
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let scales = |j: &serde_json::Value| -> Vec<Vec<f64>> {
        serde_json::from_value(j["window_guidance"].clone()).unwrap()
    };
    let paced = run(&[]);
    assert_eq!(
        paced["pace"]["scales"],
        serde_json::json!([1.0, 1.5, 2.0, 2.5])
    );
    for g in scales(&paced) {
        assert_eq!(g.len(), 2);
        assert_eq!(g[0], 1.5);
        assert!([1.0, 1.5, 2.0, 2.5].contains(&g[1]), "{g:?}");
    }
    let fixed = run(&["--guidance", "2"]);
    assert!(fixed["pace"].is_null());
    assert_eq!(scales(&fixed), vec![vec![2.0, 2.0]; 2]);
    let off = run(&["--no-pace"]);
    assert!(off["pace"].is_null());
    assert_eq!(scales(&off), vec![vec![1.5, 1.5]; 2]);
    // The motion file's metadata says the same.
    let bytes = std::fs::read(out).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().as_ref().unwrap();
    assert_eq!(meta["window_guidance"], "[[1.5,1.5],[1.5,1.5]]");
    assert_eq!(meta["pace"], "null");
}
