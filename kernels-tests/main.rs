//! Every WGSL kernel in `shaders/` against its CPU reference, on whatever adapter is present
//! (Mesa lavapipe in CI). Without an adapter the GPU tests skip with a message — except under
//! `CI=true`, where they fail. Shader validation with naga needs no device and always runs.
//!
//! Tolerances: f32 on the GPU against the f64 CPU reference, `|gpu − ref| ≤ atol + rtol·|ref|`
//! with the bounds stated per test (f32 rounding of a sum of a few dozen terms).

use std::sync::OnceLock;

use spectralflow::gpu::{spmm, Gpu};
use spectralflow::util::rng::SplitMix64;
use spectralflow::util::Csr;

fn gpu() -> Option<&'static Gpu> {
    static GPU: OnceLock<Option<Gpu>> = OnceLock::new();
    GPU.get_or_init(|| match Gpu::new() {
        Ok(g) => {
            eprintln!("kernels-tests: running on adapter {}", g.adapter);
            Some(g)
        }
        Err(e) => {
            if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
                panic!("CI=true and no GPU adapter: {e} (lavapipe: apt-get install mesa-vulkan-drivers libvulkan1)");
            }
            eprintln!("skipping GPU kernel tests: {e}");
            None
        }
    })
    .as_ref()
}

/// Compares and names the first mismatches.
fn assert_close(name: &str, got: &[f32], want: &[f64], atol: f64, rtol: f64) {
    assert_eq!(got.len(), want.len(), "{name}: length");
    let bad: Vec<String> = got
        .iter()
        .zip(want)
        .enumerate()
        .filter(|(_, (g, w))| !((**g as f64 - **w).abs() <= atol + rtol * w.abs()))
        .take(5)
        .map(|(i, (g, w))| format!("[{i}] gpu {g} ref {w}"))
        .collect();
    assert!(bad.is_empty(), "{name}: first mismatches: {}", bad.join(", "));
}

#[test]
fn every_shader_validates_with_naga() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "wgsl") {
            let src = std::fs::read_to_string(&path).unwrap();
            let module = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&src)));
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty())
                .validate(&module)
                .unwrap_or_else(|e| panic!("{}: {e:?}", path.display()));
            let header: String = src.lines().take_while(|l| l.starts_with("//")).collect();
            assert!(header.contains("Bindings") && header.contains("Dispatch"), "{}: the header must state bindings and dispatch", path.display());
            count += 1;
        }
    }
    assert!(count >= 1);
}

fn random_csr(rows: usize, cols: usize, per_row: usize, seed: u64) -> Csr {
    let r = SplitMix64::new(seed);
    let mut t = Vec::new();
    for i in 0..rows {
        let k = (r.at(i as u64) % (per_row as u64 + 1)) as usize; // 0..=per_row, empty rows too
        for q in 0..k {
            let s = (i * 31 + q) as u64;
            t.push((i as u32, (r.at(s + 7_000_000) % cols as u64) as u32, r.uniform_pm1(s + 9_000_000)));
        }
    }
    Csr::from_triplets(rows, cols, &t)
}

fn check_spmm(gpu: &Gpu, a: &Csr, c: usize, seed: u64) {
    let r = SplitMix64::new(seed);
    let x: Vec<f32> = (0..a.ncols * c).map(|i| r.uniform_pm1(i as u64) as f32).collect();
    let ga = spmm::GpuCsr::upload(gpu, a);
    let got = spmm::run(gpu, &ga, &x, c).unwrap();
    // CPU reference in f64 on the same (f32-rounded) inputs, column-major.
    let a64 = Csr { values: a.values.iter().map(|&v| v as f32 as f64).collect(), ..a.clone() };
    let xm = faer::Mat::<f64>::from_fn(a.ncols, c, |i, j| x[i * c + j] as f64);
    let mut ym = faer::Mat::<f64>::zeros(a.nrows, c);
    a64.mul_dense(xm.as_ref(), ym.as_mut());
    let want: Vec<f64> = (0..a.nrows).flat_map(|i| (0..c).map(move |j| (i, j))).map(|(i, j)| ym[(i, j)]).collect();
    assert_close(&format!("csr_spmm {}×{} nnz {} C {c}", a.nrows, a.ncols, a.nnz()), &got, &want, 1e-5, 1e-5);
}

#[test]
fn csr_spmm_matches_the_cpu_reference() {
    let Some(gpu) = gpu() else { return };
    // Sizes off every tile multiple, tiny to medium, rectangular, empty rows.
    for (rows, cols, per, c) in [(1, 1, 1, 1), (5, 3, 2, 3), (63, 70, 5, 1), (65, 64, 7, 3), (1000, 999, 9, 7), (4097, 4000, 12, 32)] {
        check_spmm(gpu, &random_csr(rows, cols, per, rows as u64), c, 5);
    }
    // A real Laplacian, 3 and 75 (= 3 · 25 frames) columns.
    let (v, f) = spectralflow::mesh::shapes::icosphere(4);
    let ops = spectralflow::laplacian::Operators::from_parts(&v, &f, &Default::default());
    for c in [3, 75] {
        check_spmm(gpu, &ops.laplacian, c, 11);
    }
}

#[test]
fn csr_spmm_beyond_65535_workgroups() {
    let Some(gpu) = gpu() else { return };
    // 70,000 rows × 64 columns = 4.48M outputs = 70,000 workgroups of 64: a 2-D grid.
    let a = random_csr(70_000, 70_000, 4, 3);
    assert!(70_000 * 64 / 64 > 65_535);
    check_spmm(gpu, &a, 64, 13);
}

#[test]
fn shape_mismatch_is_an_error_naming_the_op() {
    let Some(gpu) = gpu() else { return };
    let a = spmm::GpuCsr::upload(gpu, &random_csr(10, 10, 3, 1));
    let e = spmm::run(gpu, &a, &[0.0; 7], 3).unwrap_err().to_string();
    assert!(e.contains("csr_spmm") && e.contains("X has 7 values"), "{e}");
}

#[test]
fn a_host_device_can_be_borrowed() {
    if gpu().is_none() {
        return;
    }
    // The embedding path of examples/embed_host_device.rs: the host creates the device.
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default())).unwrap();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_features: Gpu::required_features(),
        required_limits: Gpu::required_limits(),
        ..Default::default()
    }))
    .unwrap();
    let host = Gpu::from_device(device, queue);
    check_spmm(&host, &random_csr(300, 300, 6, 2), 3, 4);
}

use spectralflow::gpu::basis;

fn seeded(len: usize, seed: u64) -> Vec<f32> {
    let r = SplitMix64::new(seed);
    (0..len).map(|i| r.uniform_pm1(i as u64) as f32).collect()
}

fn check_basis(gpu: &Gpu, n: usize, k: usize, d: usize) {
    let phi = seeded(n * k, 1 + n as u64);
    let coeffs = seeded(k * d, 2);
    let mass: Vec<f32> = seeded(n, 3).iter().map(|m| 0.5 + 0.5 * m.abs()).collect();
    let v = seeded(n * d, 4);
    // Decode: each output is a K-term dot product.
    let got = basis::decode(gpu, &phi, &coeffs, n, k, d).unwrap();
    let want = basis::decode_cpu(&phi, &coeffs, n, k, d);
    assert_close(&format!("basis_decode N {n} K {k} D {d}"), &got, &want, 1e-5 * k as f64, 1e-5);
    // Projection: an N-term reduction; f32 summation error is bounded relative to Σ|terms|.
    let got = basis::project(gpu, &phi, &mass, &v, n, k, d).unwrap();
    let want = basis::project_cpu(&phi, &mass, &v, n, k, d);
    let abs: Vec<f64> = {
        let pa: Vec<f32> = phi.iter().map(|x| x.abs()).collect();
        let va: Vec<f32> = v.iter().map(|x| x.abs()).collect();
        basis::project_cpu(&pa, &mass, &va, n, k, d)
    };
    for (i, ((g, w), s)) in got.iter().zip(&want).zip(&abs).enumerate() {
        assert!((*g as f64 - w).abs() <= 1e-5 * s + 1e-6, "basis_project N {n} K {k} D {d}: [{i}] gpu {g} ref {w} (Σ|terms| {s})");
    }
}

#[test]
fn basis_decode_and_projection_match_the_cpu_reference() {
    let Some(gpu) = gpu() else { return };
    for (n, k, d) in [(1, 1, 1), (3, 2, 3), (65, 32, 3), (1000, 32, 75), (2562, 16, 7), (5003, 33, 12)] {
        check_basis(gpu, n, k, d);
    }
}

#[test]
fn basis_kernels_beyond_the_128_mib_binding_limit() {
    let Some(gpu) = gpu() else { return };
    // 460,000 vertices × 25 frames × 3 = 138 MB of positions, over lavapipe's 128 MiB
    // storage-binding limit: the wrappers split it into row ranges.
    let (n, k, d) = (460_000, 4, 75);
    assert!((n * d * 4) as u64 > 128 << 20);
    check_basis(gpu, n, k, d);
}
