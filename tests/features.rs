//! The ULRSSM feature network and its operators against the golden outputs of the authors'
//! original implementation (`../shared/models/ulrssm/golden/`), with `SPEC.md` §7's tolerances.

mod common;

use std::path::Path;

use faer::Mat;
use spectralflow::align::checkpoint::{Checkpoint, CheckpointError};
use spectralflow::align::features::ulrssm::{NetInput, UlrssmNet};
use spectralflow::align::features::wks::wks;
use spectralflow::align::features::FeatureGeometry;
use spectralflow::mesh::{Mesh, WeldOptions};

use common::{read_golden, shared_data, shared_models, stored_zip, GoldenTensor};

fn max_abs_diff(a: &[f64], b: &[f64]) -> (f64, usize) {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .enumerate()
        .map(|(i, (x, y))| ((x - y).abs(), i))
        .fold((0.0, 0), |m, v| if v.0 > m.0 { v } else { m })
}

fn mat_rows(m: &Mat<f64>) -> Vec<f64> {
    let mut v = Vec::with_capacity(m.nrows() * m.ncols());
    for i in 0..m.nrows() {
        for j in 0..m.ncols() {
            v.push(m[(i, j)]);
        }
    }
    v
}

fn golden_mat(t: &GoldenTensor) -> Mat<f64> {
    let (r, c) = (t.shape[0], t.shape[1]);
    Mat::from_fn(r, c, |i, j| t.data[i * c + j])
}

/// Per-row cosine similarity, the minimum over rows.
fn min_row_cosine(a: &[f64], b: &[f64], width: usize) -> f64 {
    a.chunks(width)
        .zip(b.chunks(width))
        .map(|(x, y)| {
            let d: f64 = x.iter().zip(y).map(|(p, q)| p * q).sum();
            let nx: f64 = x.iter().map(|p| p * p).sum::<f64>().sqrt();
            let ny: f64 = y.iter().map(|p| p * p).sum::<f64>().sqrt();
            d / (nx * ny).max(1e-30)
        })
        .fold(1.0, f64::min)
}

fn assert_close(name: &str, ours: &[f64], gold: &[f64], atol: f64) {
    let (d, i) = max_abs_diff(ours, gold);
    assert!(
        d <= atol,
        "{name}: max |Δ| = {d:.3e} at flat index {i} (ours {}, golden {}), tolerance {atol:.1e}",
        ours[i],
        gold[i]
    );
    eprintln!("{name}: max |Δ| = {d:.2e} (tolerance {atol:.0e})");
}

/// The golden mesh, loaded with our own readers and welding from the shared data set.
fn our_mesh(data: &Path, mesh: &str) -> Mesh {
    let path = match mesh {
        "cat-00" => data.join("pyfm-cat-lion/cat-00.off"),
        "lion-00" => data.join("pyfm-cat-lion/lion-00.off"),
        "fox" => data.join("quaternius-animals/Fox.glb"),
        _ => unreachable!(),
    };
    Mesh::load(&path, &WeldOptions::default()).unwrap().1
}

#[test]
fn checkpoints_load_with_the_documented_layout() {
    let Some(models) = shared_models() else {
        return;
    };
    for (file, input, params) in [
        ("smal.pth", NetInput::Xyz, 494_336),
        ("tosca.pth", NetInput::Xyz, 494_336),
        ("dt4d.pth", NetInput::Wks, 510_336),
        ("faust_scape.pth", NetInput::Wks, 510_336),
    ] {
        let ck = Checkpoint::open(&models.join("ulrssm").join(file)).unwrap();
        assert_eq!(ck.tensors.len(), 40, "{file}: tensor count");
        let net = UlrssmNet::from_checkpoint(&ck).unwrap();
        assert_eq!(net.input, input, "{file}");
        assert_eq!((net.width, net.out_width), (128, 256), "{file}");
        assert_eq!(
            net.parameters(),
            params,
            "{file}: parameter count (SPEC.md §4.1)"
        );
    }
}

#[test]
fn corrupt_or_foreign_checkpoints_are_refused_clearly() {
    let Some(models) = shared_models() else {
        return;
    };
    let good = std::fs::read(models.join("ulrssm/smal.pth")).unwrap();
    let p = Path::new("broken.pth");
    // Not a ZIP at all.
    let e = Checkpoint::from_bytes(p, b"hello, not a checkpoint").unwrap_err();
    assert!(matches!(e, CheckpointError::NotCheckpoint { .. }), "{e}");
    assert!(e.to_string().contains("broken.pth"), "{e}");
    // Truncated: the central directory is gone.
    let e = Checkpoint::from_bytes(p, &good[..good.len() / 2]).unwrap_err();
    assert!(matches!(e, CheckpointError::Corrupt { .. }), "{e}");
    // A tensor storage cut short: flip the central directory's size of one member.
    let mut bad = good.clone();
    let pos = (0..bad.len() - 60)
        .find(|&i| &bad[i..i + 4] == b"PK\x01\x02" && bad[i + 46..].starts_with(b"archive/data/0"))
        .expect("central directory entry of archive/data/0");
    bad[pos + 20..pos + 24].copy_from_slice(&u32::MAX.to_le_bytes());
    let e = Checkpoint::from_bytes(p, &bad).unwrap_err();
    assert!(e.to_string().contains("data/0"), "{e}");
    // A valid checkpoint whose tensor has the wrong shape for the network.
    let mut ck = Checkpoint::from_bytes(p, &good).unwrap();
    let key = ck
        .tensors
        .keys()
        .find(|k| k.ends_with("blocks.2.mlp.miniMLP_linear_001.weight"))
        .unwrap()
        .clone();
    ck.tensors.get_mut(&key).unwrap().shape = vec![64, 256];
    let e = UlrssmNet::from_checkpoint(&ck).unwrap_err();
    assert!(
        e.to_string()
            .contains("blocks.2.mlp.miniMLP_linear_001.weight")
            && e.to_string().contains("[64, 256]"),
        "{e}"
    );
    // A missing key.
    let mut ck = Checkpoint::from_bytes(p, &good).unwrap();
    ck.tensors
        .retain(|k, _| !k.ends_with("blocks.1.gradient_features.A_im.weight"));
    let e = UlrssmNet::from_checkpoint(&ck).unwrap_err();
    assert!(
        e.to_string().contains("A_im.weight") && e.to_string().contains("missing"),
        "{e}"
    );
}

/// The fox with the golden operators fed in: every intermediate of both networks.
#[test]
fn fox_forward_with_golden_operators_matches_every_intermediate() {
    let Some(models) = shared_models() else {
        return;
    };
    let (g, _) = read_golden(&models.join("ulrssm/golden/fox.safetensors"));
    let verts = g["verts"]
        .data
        .chunks(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect::<Vec<_>>();
    let faces = g["faces"]
        .data
        .chunks(3)
        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
        .collect::<Vec<_>>();
    let mut geo = FeatureGeometry::new(&verts, &faces).unwrap();
    let n = verts.len();
    geo.mass = g["mass"].data.clone();
    geo.evals = g["evals"].data.clone();
    geo.evecs = golden_mat(&g["evecs"]);
    let coo = |p: &str| {
        let t: Vec<(u32, u32, f64)> = (0..g[&format!("{p}_rows")].data.len())
            .map(|i| {
                (
                    g[&format!("{p}_rows")].data[i] as u32,
                    g[&format!("{p}_cols")].data[i] as u32,
                    g[&format!("{p}_vals")].data[i],
                )
            })
            .collect();
        spectralflow::util::Csr::from_triplets(n, n, &t)
    };
    geo.grad_x = coo("gradX");
    geo.grad_y = coo("gradY");
    for (model, file) in [("dt4d", "dt4d.pth"), ("smal", "smal.pth")] {
        let net = UlrssmNet::open(&models.join("ulrssm").join(file)).unwrap();
        let x = match net.input {
            NetInput::Wks => golden_mat(&g["wks"]),
            NetInput::Xyz => Mat::from_fn(n, 3, |i, j| verts[i][j]),
        };
        // The product's f32 pass and the f64 reference, each against the original's.
        let f32_out = golden_forward::<f32>(&net, &geo, x.as_ref(), &g, model);
        let f64_out = golden_forward::<f64>(&net, &geo, x.as_ref(), &g, model);
        let (d, _) = max_abs_diff(&f32_out, &f64_out);
        eprintln!("fox feat_{model}: f32 vs f64 max |Δ| = {d:.2e}");
    }
}

/// The forward pass in `T` with every intermediate compared to the golden file's; its output.
fn golden_forward<T: spectralflow::util::real::Real>(
    net: &UlrssmNet,
    geo: &spectralflow::align::features::FeatureGeometry,
    x: faer::MatRef<'_, f64>,
    g: &std::collections::BTreeMap<String, GoldenTensor>,
    model: &str,
) -> Vec<f64> {
    let prec = std::any::type_name::<T>();
    let mut checked = 0;
    let out = net.forward_traced::<T>(geo, x, &mut |name, t| {
        if let Some(gt) = g.get(&format!("{model}.{name}")) {
            let t = Mat::from_fn(t.nrows(), t.ncols(), |i, j| t[(i, j)].to_f64());
            assert_close(
                &format!("fox {model}.{name} ({prec})"),
                &mat_rows(&t),
                &gt.data,
                1e-3,
            );
            checked += 1;
        }
    });
    assert!(
        checked >= 5,
        "{model}: only {checked} intermediates compared"
    );
    let gold = &g[&format!("feat_{model}")].data;
    let ours = mat_rows(&out);
    assert_close(
        &format!("fox feat_{model} (golden operators, {prec})"),
        &ours,
        gold,
        1e-3,
    );
    let cos = min_row_cosine(&ours, gold, 256);
    assert!(
        cos >= 0.99999,
        "fox feat_{model} ({prec}): min per-vertex cosine {cos}"
    );
    ours
}

/// Our own preprocessing, operators and features from the raw meshes, for every golden mesh.
#[test]
fn own_operators_and_features_match_golden_for_every_mesh() {
    let (Some(models), Some(data)) = (shared_models(), shared_data()) else {
        return;
    };
    let dt4d = UlrssmNet::open(&models.join("ulrssm/dt4d.pth")).unwrap();
    let smal = UlrssmNet::open(&models.join("ulrssm/smal.pth")).unwrap();
    for mesh in ["fox", "lion-00", "cat-00"] {
        let (g, _) = read_golden(&models.join(format!("ulrssm/golden/{mesh}.safetensors")));
        let m = our_mesh(&data, mesh);
        let n = g["verts"].shape[0];
        assert_eq!(m.vertices.len(), n, "{mesh}: welded vertex count");
        let gf: Vec<u32> = g["faces"].data.iter().map(|&x| x as u32).collect();
        assert_eq!(
            m.faces.iter().flatten().copied().collect::<Vec<_>>(),
            gf,
            "{mesh}: faces"
        );
        let geo = FeatureGeometry::new(&m.vertices, &m.faces).unwrap();
        // Positions, mass, Laplacian.
        let v: Vec<f64> = geo.verts.iter().flat_map(|p| p.map(|x| x as f64)).collect();
        assert_close(&format!("{mesh} verts"), &v, &g["verts"].data, 1e-6);
        let mmax = g["mass"].data.iter().cloned().fold(0.0, f64::max);
        assert_close(
            &format!("{mesh} mass"),
            &geo.mass,
            &g["mass"].data,
            1e-5 * mmax,
        );
        let lv: Vec<f64> = (0..g["L_vals"].data.len())
            .map(|i| {
                geo.laplacian
                    .get(g["L_rows"].data[i] as usize, g["L_cols"].data[i] as usize)
            })
            .collect();
        assert_eq!(geo.laplacian.nnz(), lv.len(), "{mesh}: Laplacian pattern");
        let lmax = g["L_vals"].data.iter().map(|x| x.abs()).fold(0.0, f64::max);
        assert_close(&format!("{mesh} L"), &lv, &g["L_vals"].data, 1e-5 * lmax);
        // Eigenvalues (k ≥ 1 relative, λ₀ absolute).
        let ge = &g["evals"].data;
        assert!(
            (geo.evals[0] - ge[0]).abs() <= 1e-6,
            "{mesh}: λ₀ {} vs {}",
            geo.evals[0],
            ge[0]
        );
        let rel = (1..128)
            .map(|k| (geo.evals[k] - ge[k]).abs() / ge[k])
            .fold(0.0, f64::max);
        assert!(
            rel <= 1e-5,
            "{mesh}: eigenvalues differ by {rel:.2e} relative"
        );
        // Eigenvectors up to sign: every well-separated one.
        let ph = golden_mat(&g["evecs"]);
        for k in 1..127 {
            let gap = ((ge[k] - ge[k - 1]) / ge[k]).min((ge[k + 1] - ge[k]) / ge[k]);
            if gap > 1e-3 {
                let d: f64 = (0..n)
                    .map(|i| geo.evecs[(i, k)] * geo.mass[i] * ph[(i, k)])
                    .sum();
                assert!(
                    d.abs() >= 1_f64 - 1e-4,
                    "{mesh}: |<φ_{k}, φ_{k}^gold>_M| = {}",
                    d.abs()
                );
            }
        }
        // Frames: skip vertices within 1e-4 of the 0.9 switch.
        let gfr = &g["frames"].data;
        let mut worst = 0.0f64;
        for i in 0..n {
            if (geo.normals[i][0].abs() as f64 - 0.9).abs() < 1e-4 {
                continue;
            }
            for r in 0..3 {
                for c in 0..3 {
                    worst = worst.max((geo.frames[i][r][c] as f64 - gfr[i * 9 + r * 3 + c]).abs());
                }
            }
        }
        assert!(worst <= 1e-5, "{mesh}: frames differ by {worst:.2e}");
        // Gradient operators (same COO pattern).
        for (op, ours) in [("gradX", &geo.grad_x), ("gradY", &geo.grad_y)] {
            let rows = &g[&format!("{op}_rows")].data;
            assert_eq!(ours.nnz(), rows.len(), "{mesh}: {op} pattern");
            let vals: Vec<f64> = (0..rows.len())
                .map(|i| ours.get(rows[i] as usize, g[&format!("{op}_cols")].data[i] as usize))
                .collect();
            let gmax = g[&format!("{op}_vals")]
                .data
                .iter()
                .map(|x| x.abs())
                .fold(0.0, f64::max);
            assert_close(
                &format!("{mesh} {op}"),
                &vals,
                &g[&format!("{op}_vals")].data,
                1e-4 * gmax,
            );
        }
        // WKS.
        let w = wks(&geo.evals, geo.evecs.as_ref(), &geo.mass, 128);
        assert_close(&format!("{mesh} wks"), &mat_rows(&w), &g["wks"].data, 1e-5);
        // Features of both networks from our own operators.
        for (name, net) in [("dt4d", &dt4d), ("smal", &smal)] {
            let f = mat_rows(&net.forward(&geo));
            let gold = &g[&format!("feat_{name}")].data;
            assert_close(
                &format!("{mesh} feat_{name} (own operators)"),
                &f,
                gold,
                2e-3,
            );
            let cos = min_row_cosine(&f, gold, 256);
            assert!(
                cos >= 0.9999,
                "{mesh} feat_{name}: min per-vertex cosine {cos}"
            );
        }
    }
}

/// Pickles built to exhaust the reader are refused quickly with the file named: one whose memo
/// fetches double a tuple forty times (2⁴⁰ values from 300 bytes), one nesting 100,000 lists
/// (once a stack overflow), and a tensor claiming 2³⁰ × 2³⁰ elements of a 4-element storage
/// (once an abort on the allocation). The same reader still loads a tiny well-formed state
/// dict from the same builder.
#[test]
fn pickles_that_inflate_nest_or_overclaim_are_refused() {
    let p = Path::new("crafted.pth");
    let load = |pkl: &[u8], storage: &[u8]| {
        Checkpoint::from_bytes(
            p,
            &stored_zip(&[("archive/data.pkl", pkl), ("archive/data/0", storage)]),
        )
    };
    let tensor_dict = common::tensor_pickle;
    let four: Vec<u8> = [1.0f32, 2.0, 3.0, 4.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let ok = load(&tensor_dict(&[2, 2], &[2, 1]), &four).unwrap();
    assert_eq!(ok.tensors["w"].data, vec![1.0, 2.0, 3.0, 4.0]);
    let t = std::time::Instant::now();
    let mut doubling = vec![0x80, 2, b']', b'q', 0];
    for _ in 0..40 {
        doubling.extend([b'h', 0, b'h', 0, 0x86, b'q', 0]);
    }
    doubling.push(b'.');
    let e = load(&doubling, &four).unwrap_err().to_string();
    assert!(e.contains("crafted.pth") && e.contains("more than"), "{e}");
    let mut deep = vec![0x80, 2];
    deep.extend(std::iter::repeat_n(b']', 100_000));
    deep.extend(std::iter::repeat_n(b'a', 99_999));
    deep.push(b'.');
    let e = load(&deep, &four).unwrap_err().to_string();
    assert!(
        e.contains("crafted.pth") && e.contains("deeper than"),
        "{e}"
    );
    let e = load(&tensor_dict(&[1 << 30, 1 << 30], &[1 << 30, 1]), &four)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("crafted.pth") && e.contains("more elements than its storage"),
        "{e}"
    );
    assert!(t.elapsed().as_secs_f64() < 10.0, "{:?}", t.elapsed());
}
