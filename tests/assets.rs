//! The files in `assets/` are exactly what the project's own generator makes, and the template
//! is a mesh the pipeline can stand on: closed, manifold, genus 0, one component, outward
//! oriented, +Y up and facing +Z like the data. The binary's built-in copies are these files,
//! and an installed binary runs its defaults from a directory without them.

use std::collections::HashMap;
use std::path::Path;

#[test]
fn template_is_reproducible_from_its_generator() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/template-quadruped.obj");
    let committed = std::fs::read_to_string(&path)
        .expect("assets/template-quadruped.obj (run `cargo run --release --bin make-assets`)");
    assert!(
        committed == spectralflow::mesh::template::quadruped_obj(),
        "assets/template-quadruped.obj differs from tools/make_assets.rs output"
    );
    let (_, m) = spectralflow::Mesh::load(&path, &Default::default()).unwrap();
    assert_eq!(m.vertex_count(), 4700);
    assert_eq!(
        (
            m.report.merged,
            m.report.degenerate_faces,
            m.report.duplicate_faces
        ),
        (0, 0, 0)
    );
}

#[test]
fn template_is_a_closed_oriented_genus_zero_quadruped_facing_plus_z() {
    let (v, f) = spectralflow::mesh::template::quadruped(0.04);
    // Every directed edge appears once and its reverse once: closed, manifold, consistently
    // oriented.
    let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &f {
        for r in 0..3 {
            *directed.entry((t[r], t[(r + 1) % 3])).or_default() += 1;
        }
    }
    for (&(a, b), &c) in &directed {
        assert_eq!(c, 1, "edge {a}-{b} used {c} times in one direction");
        assert_eq!(directed.get(&(b, a)), Some(&1), "edge {a}-{b} has no twin");
    }
    let edges = directed.len() / 2;
    assert_eq!(
        v.len() as i64 - edges as i64 + f.len() as i64,
        2,
        "Euler characteristic (genus 0)"
    );
    let (_, components) = spectralflow::laplacian::components::components(v.len(), &f);
    assert_eq!(components, 1);
    // Outward: positive enclosed volume.
    let vol: f64 = f
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| glam::DVec3::from(v[i as usize]));
            a.dot(b.cross(c)) / 6.0
        })
        .sum();
    assert!(vol > 0.3, "enclosed volume {vol}");
    // Orientation: feet on y = 0, the head (highest point) at +Z, symmetric in X.
    let ymin = v.iter().map(|p| p[1]).fold(f64::MAX, f64::min);
    assert!(ymin.abs() < 0.05, "lowest point y = {ymin}");
    let top = v
        .iter()
        .cloned()
        .fold([0.0, f64::MIN, 0.0], |a, p| if p[1] > a[1] { p } else { a });
    assert!(
        top[2] > 0.7,
        "highest point {top:?} is not at the front (+Z)"
    );
    let (xmin, xmax) = v.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
        (lo.min(p[0]), hi.max(p[0]))
    });
    assert!(
        (xmin + xmax).abs() < 1e-9,
        "not symmetric in x: {xmin} {xmax}"
    );
    // Exactly mirror-symmetric: the grid is symmetric about x = 0.
    let ids: Vec<u32> = (0..v.len() as u32).collect();
    let tree = spectralflow::util::KdTree::new(&v, &ids);
    for p in &v {
        let (_, d2) = tree.nearest([-p[0], p[1], p[2]]).unwrap();
        assert!(
            d2 < 1e-18,
            "the mirror image of {p:?} is not a vertex ({d2})"
        );
    }
    // The alignment's mirror detection finds the x = 0 plane.
    let ops = spectralflow::laplacian::Operators::from_parts(&v, &f, &Default::default());
    let m = spectralflow::align::orient::mirror_symmetry(&v, &ops.mass);
    assert!(
        m.normal[0].abs() > 0.99999 && m.asymmetry < 1e-3,
        "mirror plane {:?}, asymmetry {}",
        m.normal,
        m.asymmetry
    );
    let (zmin, zmax) = v.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
        (lo.min(p[2]), hi.max(p[2]))
    });
    assert!(zmax - zmin > 2.0 * (xmax - xmin), "the long axis is Z");
}

/// `spectralflow::assets` compiles in exactly the files of `assets/` under their default paths.
#[test]
fn built_in_assets_are_the_files() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (path, bytes) in spectralflow::assets::BUILT_IN {
        let file = std::fs::read(root.join(path)).unwrap();
        assert!(
            file == bytes,
            "{path}: the built-in copy differs from the file (rebuild)"
        );
    }
    // A default path that is present is read as a file; an absent one that is not a default is an error.
    assert!(spectralflow::assets::read(std::path::Path::new("no/such/model.safetensors")).is_err());
}

/// From a directory with no `assets/` the main command runs on the built-in model, template and
/// alignment, and writes the same files as from the checkout.
#[test]
fn the_main_command_runs_from_an_empty_directory() {
    let dir = std::env::temp_dir().join(format!("sf-empty-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let run = |cwd: &std::path::Path, out: &std::path::Path| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
            .current_dir(cwd)
            .args([
                "animate", "--action", "walk", "--frames", "4", "--steps", "3", "--cpu", "--json",
                "--out",
            ])
            .arg(out)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "from {}: {}",
            cwd.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(
            (j["frames"].as_u64(), j["alignment"].as_str()),
            (Some(4), Some("stored"))
        );
    };
    run(&dir, &dir.join("walk.glb"));
    run(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")),
        &dir.join("checkout.glb"),
    );
    for (a, b) in [
        ("walk.glb", "checkout.glb"),
        ("walk-skinned.glb", "checkout-skinned.glb"),
    ] {
        assert!(
            std::fs::read(dir.join(a)).unwrap() == std::fs::read(dir.join(b)).unwrap(),
            "{a} differs from {b}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `spectralflow actions` lists the shipped model's vocabulary in order, which labels loop, and
/// which the training data had clips of (the recognizer's record): walk loops and was trained,
/// jump is one-shot, no shared source has a `swim` clip.
#[test]
fn actions_lists_the_models_vocabulary() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
        .current_dir(root)
        .args(["actions", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let model =
        spectralflow::denoiser::Model::load(&root.join("assets/denoiser.safetensors")).unwrap();
    let rows = j["actions"].as_array().unwrap();
    let labels: Vec<&str> = rows.iter().map(|r| r["action"].as_str().unwrap()).collect();
    assert_eq!(
        labels,
        model.labels.iter().map(String::as_str).collect::<Vec<_>>()
    );
    let row = |l: &str| rows.iter().find(|r| r["action"] == l).unwrap();
    assert_eq!(
        (
            row("walk")["looping"].as_bool(),
            row("walk")["has_training_clips"].as_bool()
        ),
        (Some(true), Some(true))
    );
    assert_eq!(row("jump")["looping"].as_bool(), Some(false));
    assert_eq!(row("swim")["has_training_clips"].as_bool(), Some(false));
    assert_eq!(j["window"].as_u64(), Some(model.config().frames as u64));
}

/// The shipped model with one entry of its metadata replaced (`config` or `schedule`, a JSON
/// object whose `key` becomes `value`), as another file.
fn model_with(
    dir: &std::path::Path,
    name: &str,
    entry: &str,
    key: &str,
    value: serde_json::Value,
) -> std::path::PathBuf {
    let b =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/denoiser.safetensors"))
            .unwrap();
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let mut h: serde_json::Value = serde_json::from_slice(&b[8..8 + n]).unwrap();
    let mut inner: serde_json::Value =
        serde_json::from_str(h["__metadata__"][entry].as_str().unwrap()).unwrap();
    inner[key] = value;
    h["__metadata__"][entry] = serde_json::Value::String(inner.to_string());
    let mut hj = h.to_string().into_bytes();
    while hj.len() % 8 != 0 {
        hj.push(b' ');
    }
    let mut out = (hj.len() as u64).to_le_bytes().to_vec();
    out.extend(hj);
    out.extend(&b[8 + n..]);
    let p = dir.join(name);
    std::fs::write(&p, out).unwrap();
    p
}

/// A model file whose config claims sizes its tensors cannot have (10⁹ layers, a width of 10⁸,
/// an MLP ratio of 10⁶) or a schedule of 10¹² steps is refused before anything is allocated
/// from those numbers — the file named, exit code 1, no output — instead of aborting on the
/// allocation.
#[test]
fn model_configs_claiming_huge_sizes_are_refused_before_allocating() {
    let d = std::env::temp_dir().join(format!(
        "spectralflow-test-huge-config-{}",
        std::process::id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    for (name, entry, key, value, want) in [
        (
            "layers.safetensors",
            "config",
            "layers",
            serde_json::json!(1_000_000_000u64),
            "layers",
        ),
        (
            "width.safetensors",
            "config",
            "coef_dim",
            serde_json::json!(100_000_000u64),
            "coef_dim",
        ),
        (
            "mlp.safetensors",
            "config",
            "mlp_ratio",
            serde_json::json!(1_000_000u64),
            "MLP ratio",
        ),
        (
            "schedule.safetensors",
            "schedule",
            "steps",
            serde_json::json!(1_000_000_000_000u64),
            "schedule",
        ),
    ] {
        let p = model_with(&d, name, entry, key, value);
        let e = spectralflow::denoiser::Model::load(&p)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains(name) && e.contains(want), "{name}: {e}");
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
            .current_dir(&d)
            .args(["animate", "--action", "walk", "--out", "x.glb", "--model"])
            .arg(&p)
            .output()
            .unwrap();
        assert_eq!(
            o.status.code(),
            Some(1),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(!d.join("x.glb").exists());
    }
    // The unmodified metadata still loads (the rewriting itself is faithful).
    let p = model_with(
        &d,
        "same.safetensors",
        "config",
        "layers",
        serde_json::json!(
            spectralflow::pipeline::load_model(Path::new("assets/denoiser.safetensors"))
                .unwrap()
                .config()
                .layers
        ),
    );
    assert!(spectralflow::denoiser::Model::load(&p).is_ok());
    let _ = std::fs::remove_dir_all(&d);
}
