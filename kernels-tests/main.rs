//! Every WGSL kernel in `shaders/` against its CPU reference, on whatever adapter is present
//! (Mesa lavapipe in CI). Without an adapter the GPU tests skip with a message — except under
//! `CI=true`, where they fail. Shader validation with naga needs no device and always runs.
//!
//! Tolerances: f32 on the GPU against the f64 CPU reference, `|gpu − ref| ≤ atol + rtol·|ref|`
//! with the bounds stated per test (f32 rounding of a sum of a few dozen terms).

mod denoiser;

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

/// The adapter, where it has subgroup operations (the subgroup variants' tests); a message
/// and `None` otherwise.
fn subgroup_gpu() -> Option<&'static Gpu> {
    let g = gpu()?;
    if !g.subgroups {
        eprintln!("skipping: {} has no subgroup operations", g.adapter);
        return None;
    }
    Some(g)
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
    assert!(
        bad.is_empty(),
        "{name}: first mismatches: {}",
        bad.join(", ")
    );
}

#[test]
fn every_shader_validates_with_naga() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "wgsl") {
            let src = std::fs::read_to_string(&path).unwrap();
            let module = naga::front::wgsl::parse_str(&src)
                .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&src)));
            // Subgroup variants need the subgroup capability; every other kernel needs none.
            let caps = if path
                .file_stem()
                .is_some_and(|s| s.to_string_lossy().ends_with("_subgroup"))
            {
                naga::valid::Capabilities::SUBGROUP
            } else {
                naga::valid::Capabilities::empty()
            };
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps)
                .validate(&module)
                .unwrap_or_else(|e| panic!("{}: {e:?}", path.display()));
            let header: String = src.lines().take_while(|l| l.starts_with("//")).collect();
            assert!(
                header.contains("Bindings") && header.contains("Dispatch"),
                "{}: the header must state bindings and dispatch",
                path.display()
            );
            count += 1;
        }
    }
    assert!(count >= 1);
}

/// The basis kernels' generated f16-storage variants validate too, and read Φ as halves.
#[test]
fn generated_basis_variants_validate_with_naga() {
    let (decode, project) = basis::f16_sources();
    for (name, src) in [("basis_decode f16", decode), ("basis_project f16", project)] {
        let module = naga::front::wgsl::parse_str(src)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::SHADER_FLOAT16_IN_FLOAT32,
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name}: {e:?}"));
        assert!(
            src.contains("var<storage, read> phi: array<u32>;")
                && !src.contains("var<storage, read> phi: array<f32>;"),
            "{name}: Φ binding"
        );
    }
}

fn random_csr(rows: usize, cols: usize, per_row: usize, seed: u64) -> Csr {
    let r = SplitMix64::new(seed);
    let mut t = Vec::new();
    for i in 0..rows {
        let k = (r.at(i as u64) % (per_row as u64 + 1)) as usize; // 0..=per_row, empty rows too
        for q in 0..k {
            let s = (i * 31 + q) as u64;
            t.push((
                i as u32,
                (r.at(s + 7_000_000) % cols as u64) as u32,
                r.uniform_pm1(s + 9_000_000),
            ));
        }
    }
    Csr::from_triplets(rows, cols, &t)
}

fn check_spmm(gpu: &Gpu, a: &Csr, c: usize, seed: u64) {
    check_spmm_with(gpu, a, c, seed, spmm::SpmmKernel::default_for(gpu, c));
}

fn check_spmm_with(gpu: &Gpu, a: &Csr, c: usize, seed: u64, kernel: spmm::SpmmKernel) {
    let r = SplitMix64::new(seed);
    let x: Vec<f32> = (0..a.ncols * c)
        .map(|i| r.uniform_pm1(i as u64) as f32)
        .collect();
    let ga = spmm::GpuCsr::upload(gpu, a);
    let got = spmm::run_with(gpu, &ga, &x, c, kernel).unwrap();
    // CPU reference in f64 on the same (f32-rounded) inputs, column-major.
    let a64 = Csr {
        values: a.values.iter().map(|&v| v as f32 as f64).collect(),
        ..a.clone()
    };
    let xm = faer::Mat::<f64>::from_fn(a.ncols, c, |i, j| x[i * c + j] as f64);
    let mut ym = faer::Mat::<f64>::zeros(a.nrows, c);
    a64.mul_dense(xm.as_ref(), ym.as_mut());
    let want: Vec<f64> = (0..a.nrows)
        .flat_map(|i| (0..c).map(move |j| (i, j)))
        .map(|(i, j)| ym[(i, j)])
        .collect();
    assert_close(
        &format!(
            "csr_spmm ({kernel:?}) {}×{} nnz {} C {c}",
            a.nrows,
            a.ncols,
            a.nnz()
        ),
        &got,
        &want,
        1e-5,
        1e-5,
    );
}

#[test]
fn csr_spmm_matches_the_cpu_reference() {
    let Some(gpu) = gpu() else { return };
    // The plain kernel (every device's path) on sizes off every tile multiple, tiny to medium,
    // rectangular, empty rows.
    use spmm::SpmmKernel::Plain;
    for (rows, cols, per, c) in [
        (1, 1, 1, 1),
        (5, 3, 2, 3),
        (63, 70, 5, 1),
        (65, 64, 7, 3),
        (1000, 999, 9, 7),
        (4097, 4000, 12, 32),
    ] {
        check_spmm_with(gpu, &random_csr(rows, cols, per, rows as u64), c, 5, Plain);
    }
    // A real Laplacian, 3 and 75 (= 3 · 25 frames) columns.
    let (v, f) = spectralflow::mesh::shapes::icosphere(4);
    let ops = spectralflow::laplacian::Operators::from_parts(&v, &f, &Default::default());
    for c in [3, 75] {
        check_spmm_with(gpu, &ops.laplacian, c, 11, Plain);
    }
}

/// The subgroup variant (one subgroup per row, the row's non-zeros shuffled to the lanes)
/// against the CPU, where the device has subgroups: the plain test's sizes, rows longer than a
/// subgroup (up to 40 non-zeros: several chunks), column counts off the subgroup size (1, 7,
/// 33, 75), a real Laplacian, and a grid past 65,535 workgroups (530,000 rows: 66,250 groups of
/// 8 rows).
#[test]
fn csr_spmm_subgroup_variant_matches_the_cpu_reference() {
    let Some(gpu) = subgroup_gpu() else { return };
    use spmm::SpmmKernel::Subgroup;
    for (rows, cols, per, c) in [
        (1, 1, 1, 1),
        (5, 3, 2, 3),
        (63, 70, 5, 1),
        (65, 64, 7, 3),
        (1000, 999, 9, 7),
        (4097, 4000, 12, 32),
        (777, 500, 40, 33),
        (300, 300, 40, 75),
    ] {
        check_spmm_with(
            gpu,
            &random_csr(rows, cols, per, rows as u64),
            c,
            5,
            Subgroup,
        );
    }
    let (v, f) = spectralflow::mesh::shapes::icosphere(4);
    let ops = spectralflow::laplacian::Operators::from_parts(&v, &f, &Default::default());
    for c in [3, 75] {
        check_spmm_with(gpu, &ops.laplacian, c, 11, Subgroup);
    }
    assert!(530_000usize.div_ceil(8) > 65_535);
    check_spmm_with(gpu, &random_csr(530_000, 530_000, 3, 8), 1, 14, Subgroup);
}

#[test]
fn csr_spmm_beyond_65535_workgroups() {
    let Some(gpu) = gpu() else { return };
    // 70,000 rows × 64 columns = 4.48M outputs = 70,000 workgroups of 64: a 2-D grid.
    let a = random_csr(70_000, 70_000, 4, 3);
    // The premise: more workgroups than one dimension of this device's grid holds.
    let per_dim = gpu.device.limits().max_compute_workgroups_per_dimension;
    assert!(
        70_000 * 64 / 64 > per_dim as usize,
        "{per_dim} workgroups per dimension"
    );
    check_spmm_with(gpu, &a, 64, 13, spmm::SpmmKernel::Plain);
}

#[test]
fn shape_mismatch_is_an_error_naming_the_op() {
    let Some(gpu) = gpu() else { return };
    let a = spmm::GpuCsr::upload(gpu, &random_csr(10, 10, 3, 1));
    let e = spmm::run(gpu, &a, &[0.0; 7], 3).unwrap_err().to_string();
    assert!(
        e.contains("csr_spmm") && e.contains("X has 7 values"),
        "{e}"
    );
}

#[test]
fn a_host_device_can_be_borrowed() {
    if gpu().is_none() {
        return;
    }
    // The embedding path of examples/embed_host_device.rs: the host creates the device.
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter =
        pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
            .unwrap();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_features: Gpu::required_features(),
        required_limits: Gpu::required_limits(),
        ..Default::default()
    }))
    .unwrap();
    let host = Gpu::from_device(device, queue);
    assert!(
        !host.subgroups,
        "a device made with the required features only has no subgroups"
    );
    assert!(
        host.adapter.contains(&adapter.get_info().name),
        "{}",
        host.adapter
    );
    check_spmm(&host, &random_csr(300, 300, 6, 2), 3, 4);
    // With the optional features the adapter has, the host's device gets the subgroup variants.
    let optional = adapter.features() & Gpu::optional_features();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_features: Gpu::required_features() | optional,
        required_limits: Gpu::required_limits(),
        ..Default::default()
    }))
    .unwrap();
    let host = Gpu::from_device(device, queue);
    assert_eq!(host.subgroups, optional.contains(wgpu::Features::SUBGROUP));
    if host.subgroups {
        check_spmm_with(
            &host,
            &random_csr(300, 300, 6, 2),
            16,
            4,
            spmm::SpmmKernel::Subgroup,
        );
    }
}

use spectralflow::gpu::basis::{self, BasisStorage};

fn seeded(len: usize, seed: u64) -> Vec<f32> {
    let r = SplitMix64::new(seed);
    (0..len).map(|i| r.uniform_pm1(i as u64) as f32).collect()
}

/// Decode and projection with Φ stored as `storage`, against the CPU reference on Φ as the
/// device holds it (f16: rounded to halves; the arithmetic is f32 either way).
fn check_basis(gpu: &Gpu, n: usize, k: usize, d: usize, storage: BasisStorage) {
    let phi = seeded(n * k, 1 + n as u64);
    let coeffs = seeded(k * d, 2);
    let mass: Vec<f32> = seeded(n, 3).iter().map(|m| 0.5 + 0.5 * m.abs()).collect();
    let v = seeded(n * d, 4);
    let held = match storage {
        BasisStorage::F32 => phi.clone(),
        BasisStorage::F16 => basis::round_f16(&phi),
    };
    // Decode: each output is a K-term dot product.
    let got = basis::decode(gpu, &phi, &coeffs, n, k, d, storage).unwrap();
    let want = basis::decode_cpu(&held, &coeffs, n, k, d);
    assert_close(
        &format!("basis_decode {storage:?} N {n} K {k} D {d}"),
        &got,
        &want,
        1e-5 * k as f64,
        1e-5,
    );
    // Projection: an N-term reduction; f32 summation error is bounded relative to Σ|terms|.
    let got = basis::project(gpu, &phi, &mass, &v, n, k, d, storage).unwrap();
    let want = basis::project_cpu(&held, &mass, &v, n, k, d);
    let abs: Vec<f64> = {
        let pa: Vec<f32> = held.iter().map(|x| x.abs()).collect();
        let va: Vec<f32> = v.iter().map(|x| x.abs()).collect();
        basis::project_cpu(&pa, &mass, &va, n, k, d)
    };
    for (i, ((g, w), s)) in got.iter().zip(&want).zip(&abs).enumerate() {
        assert!(
            (*g as f64 - w).abs() <= 1e-5 * s + 1e-6,
            "basis_project {storage:?} N {n} K {k} D {d}: [{i}] gpu {g} ref {w} (Σ|terms| {s})"
        );
    }
}

#[test]
fn basis_decode_and_projection_match_the_cpu_reference() {
    let Some(gpu) = gpu() else { return };
    // Sizes off the tiles; odd K (the f16 rows padded to even width) and K = 1.
    for (n, k, d) in [
        (1, 1, 1),
        (3, 2, 3),
        (65, 32, 3),
        (1000, 32, 75),
        (2562, 16, 7),
        (5003, 33, 12),
    ] {
        for storage in [BasisStorage::F32, BasisStorage::F16] {
            check_basis(gpu, n, k, d, storage);
        }
    }
}

#[test]
fn basis_kernels_beyond_the_128_mib_binding_limit() {
    let Some(gpu) = gpu() else { return };
    // 460,000 vertices × 25 frames × 3 = 138 MB of positions, over lavapipe's 128 MiB
    // storage-binding limit: the wrappers split it into row ranges.
    // K = 5: the f16 rows are padded to 6 halves, and every range starts 256-byte aligned.
    let (n, k, d) = (460_000, 5, 75);
    assert!((n * d * 4) as u64 > 128 << 20);
    check_basis(gpu, n, k, d, BasisStorage::F32);
    check_basis(gpu, n, k, d, BasisStorage::F16);
}

use spectralflow::gpu::skin::{self, SkinInput};

/// A deformation graph on an icosphere: every `every`-th vertex a node, K nearest nodes per
/// vertex with Gaussian weights; `frames` of random node rotations and translations.
struct Graph {
    rest: Vec<[f32; 3]>,
    faces: Vec<[u32; 3]>,
    nbr: Vec<u32>,
    w: Vec<f32>,
    nodes: Vec<[f32; 3]>,
    rot: Vec<[f32; 9]>,
    trans: Vec<[f32; 3]>,
    frames: usize,
}

fn rotation(axis: [f64; 3], angle: f64) -> [f32; 9] {
    let q = glam::DQuat::from_axis_angle(glam::DVec3::from(axis).normalize(), angle);
    let m = glam::DMat3::from_quat(q);
    // Row-major.
    let r = m.transpose().to_cols_array();
    r.map(|x| x as f32)
}

fn graph(level: u32, every: usize, k: usize, frames: usize, seed: u64) -> Graph {
    let (v, f) = spectralflow::mesh::shapes::icosphere(level);
    let node_ids: Vec<u32> = (0..v.len() as u32).step_by(every).collect();
    let tree = spectralflow::util::KdTree::new(&v, &node_ids);
    let index_of: std::collections::HashMap<u32, u32> = node_ids
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, i as u32))
        .collect();
    let mut nbr = Vec::new();
    let mut w = Vec::new();
    for p in &v {
        let near = tree.k_nearest(*p, k);
        let sigma2 = near.last().map(|e| e.1).unwrap_or(1.0).max(1e-12);
        let raw: Vec<f64> = near.iter().map(|e| (-e.1 / sigma2).exp()).collect();
        let sum: f64 = raw.iter().sum();
        for (e, r) in near.iter().zip(&raw) {
            nbr.push(index_of[&e.0]);
            w.push((r / sum) as f32);
        }
    }
    let r = SplitMix64::new(seed);
    let g = node_ids.len();
    let mut rot = Vec::new();
    let mut trans = Vec::new();
    for fr in 0..frames {
        for j in 0..g {
            let s = ((fr * g + j) * 8) as u64;
            rot.push(rotation(
                [
                    r.uniform_pm1(s),
                    r.uniform_pm1(s + 1),
                    r.uniform_pm1(s + 2) + 2.0,
                ],
                0.5 * r.uniform_pm1(s + 3),
            ));
            trans.push([
                0.1 * r.uniform_pm1(s + 4) as f32,
                0.1 * r.uniform_pm1(s + 5) as f32,
                0.1 * r.uniform_pm1(s + 6) as f32,
            ]);
        }
    }
    Graph {
        rest: v.iter().map(|p| p.map(|c| c as f32)).collect(),
        faces: f,
        nbr,
        w,
        nodes: node_ids
            .iter()
            .map(|&i| v[i as usize].map(|c| c as f32))
            .collect(),
        rot,
        trans,
        frames,
    }
}

impl Graph {
    fn input(&self, k: usize) -> SkinInput<'_> {
        SkinInput {
            rest: &self.rest,
            neighbours: &self.nbr,
            weights: &self.w,
            k,
            nodes: &self.nodes,
            rotations: &self.rot,
            translations: &self.trans,
            frames: self.frames,
            faces: &self.faces,
        }
    }
}

fn check_skin(gpu: &Gpu, g: &Graph, k: usize) {
    let inp = g.input(k);
    let got = skin::skin(gpu, &inp).unwrap();
    let want = skin::skin_cpu(&inp);
    let flat_got: Vec<f32> = got.positions.iter().flatten().copied().collect();
    let flat_want: Vec<f64> = want.iter().flatten().copied().collect();
    assert_close(
        &format!("skin N {} K {k} F {}", g.rest.len(), g.frames),
        &flat_got,
        &flat_want,
        1e-5,
        1e-5,
    );
    let n = g.rest.len();
    // The normals' reference is computed from the GPU's own (f32) positions, so that it tests
    // the normal kernel and not the f32 rounding of tiny edge vectors on fine meshes.
    let gpu_pos: Vec<[f64; 3]> = got.positions.iter().map(|p| p.map(|c| c as f64)).collect();
    let wn = skin::normals_cpu(&gpu_pos, n, &g.faces);
    let flat_got: Vec<f32> = got.normals.iter().flatten().copied().collect();
    let flat_want: Vec<f64> = wn.iter().flatten().copied().collect();
    assert_close(
        &format!("vertex_normals N {n} F {}", g.frames),
        &flat_got,
        &flat_want,
        2e-5,
        0.0,
    );
}

#[test]
fn skinning_and_normals_match_the_cpu_reference() {
    let Some(gpu) = gpu() else { return };
    check_skin(gpu, &graph(1, 3, 1, 1, 1), 1); // 42 vertices, one node each
    check_skin(gpu, &graph(3, 7, 4, 5, 2), 4); // 642 vertices, 92 nodes, 5 frames
    check_skin(gpu, &graph(4, 11, 8, 3, 3), 8); // 2,562 vertices, K = 8
}

#[test]
fn a_rigid_motion_of_every_node_moves_the_mesh_rigidly() {
    let Some(gpu) = gpu() else { return };
    // R_j = R, t_j = R g_j − g_j + τ for every node: Eq. (12) gives y = R x + τ exactly.
    let mut g = graph(3, 5, 4, 2, 4);
    let rs = [
        rotation([0.3, -1.0, 0.2], 0.7),
        rotation([1.0, 0.0, 0.0], -1.2),
    ];
    let taus = [[0.5f32, -0.25, 1.0], [-1.0, 0.0, 0.3]];
    let gcount = g.nodes.len();
    for f in 0..2 {
        for j in 0..gcount {
            let (r, gj) = (rs[f], g.nodes[j]);
            let rg = [
                r[0] * gj[0] + r[1] * gj[1] + r[2] * gj[2],
                r[3] * gj[0] + r[4] * gj[1] + r[5] * gj[2],
                r[6] * gj[0] + r[7] * gj[1] + r[8] * gj[2],
            ];
            g.rot[f * gcount + j] = r;
            g.trans[f * gcount + j] = [
                rg[0] - gj[0] + taus[f][0],
                rg[1] - gj[1] + taus[f][1],
                rg[2] - gj[2] + taus[f][2],
            ];
        }
    }
    let out = skin::skin(gpu, &g.input(4)).unwrap();
    let n = g.rest.len();
    for f in 0..2 {
        let r = rs[f];
        for (v, x) in g.rest.iter().enumerate() {
            let want = [
                r[0] * x[0] + r[1] * x[1] + r[2] * x[2] + taus[f][0],
                r[3] * x[0] + r[4] * x[1] + r[5] * x[2] + taus[f][1],
                r[6] * x[0] + r[7] * x[1] + r[8] * x[2] + taus[f][2],
            ];
            let y = out.positions[f * n + v];
            for a in 0..3 {
                assert!(
                    (y[a] - want[a]).abs() < 2e-5,
                    "frame {f} vertex {v}: {y:?} vs {want:?}"
                );
            }
        }
    }
}

#[test]
fn skinning_beyond_the_128_mib_binding_limit() {
    let Some(gpu) = gpu() else { return };
    // 163,842 vertices × 70 frames × 3 floats = 138 MB of output: split into frame ranges.
    let g = graph(7, 400, 4, 70, 5);
    assert!((g.rest.len() * 3 * 4 * g.frames) as u64 > 128 << 20);
    check_skin(gpu, &g, 4);
}

#[test]
fn skinning_shape_errors_name_the_op() {
    let Some(gpu) = gpu() else { return };
    let g = graph(1, 3, 2, 1, 1);
    let mut inp = g.input(2);
    inp.frames = 2; // rotations hold only one frame
    let e = skin::skin(gpu, &inp).unwrap_err().to_string();
    assert!(e.contains("skin") && e.contains("F = 2"), "{e}");
}

#[test]
fn csr_spmm_beyond_the_128_mib_binding_limit() {
    let Some(gpu) = gpu() else { return };
    // 600,000 rows × 60 columns = 144 MB of X: `run` splits the columns into groups.
    let a = random_csr(600_000, 600_000, 3, 8);
    assert!((600_000 * 60 * 4) as u64 > 128 << 20);
    check_spmm(gpu, &a, 60, 21);
}

/// The buffer pool: a repeated call of one size creates no buffer, a buffer that held larger
/// data serves a smaller call with exact results (no stale entries leak into them), scratch
/// recorded twice into one encoder is reused in order, and the idle limit frees what it must.
/// Its own device, so the counters see only this test.
#[test]
fn pooled_buffers_are_reused_and_results_stay_exact() {
    if gpu().is_none() {
        return;
    }
    let g = Gpu::new().unwrap();
    let a = random_csr(3000, 3000, 7, 21);
    check_spmm(&g, &a, 8, 1);
    let first = g.pool.stats();
    assert!(first.created >= 3 && first.idle_bytes > 0, "{first:?}");
    check_spmm(&g, &a, 8, 2);
    let second = g.pool.stats();
    assert_eq!(
        second.created, first.created,
        "a second call of one size creates nothing: {second:?}"
    );
    assert!(second.reused >= first.reused + 3, "{first:?} → {second:?}");
    // Larger, then smaller inputs in the same size classes: exact each time.
    check_spmm(&g, &a, 10, 3);
    check_spmm(&g, &a, 9, 4);
    let small = random_csr(700, 700, 5, 22);
    check_spmm(&g, &small, 8, 5);
    // Two projections recorded into one encoder share one scratch buffer of partials (returned
    // once recorded): each must still see only its own.
    let (n, k, d) = (4000, 8, 6);
    let phi = seeded(n * k, 31);
    let mass: Vec<f32> = seeded(n, 32).iter().map(|m| 0.5 + 0.5 * m.abs()).collect();
    let (v1, v2) = (seeded(n * d, 33), seeded(n * d, 34));
    let (pb, mb) = (g.upload("Φ", &phi), g.upload("M", &mass));
    let (vb1, vb2) = (g.upload("V1", &v1), g.upload("V2", &v2));
    let (cb1, cb2) = (g.zeros_f32("C1", k * d), g.zeros_f32("C2", k * d));
    let before = g.pool.stats();
    let mut enc = g.device.create_command_encoder(&Default::default());
    let phi_ref = basis::Phi {
        buffer: &pb,
        storage: BasisStorage::F32,
    };
    basis::record_project(&g, &mut enc, phi_ref, &mb, &vb1, &cb1, n, k, d).unwrap();
    basis::record_project(&g, &mut enc, phi_ref, &mb, &vb2, &cb2, n, k, d).unwrap();
    assert!(
        g.pool.stats().reused > before.reused,
        "the second projection reuses the first's partials"
    );
    g.queue.submit([enc.finish()]);
    for (v, cb) in [(&v1, &cb1), (&v2, &cb2)] {
        let got = g.read_f32("C", cb, k * d).unwrap();
        let want = basis::project_cpu(&phi, &mass, v, n, k, d);
        assert_close("project in one encoder", &got, &want, 1e-4, 1e-4);
    }
    // The idle limit: 0 frees everything, and the next call creates its buffers again.
    g.pool.set_idle_limit(0);
    assert_eq!(g.pool.stats().idle_bytes, 0);
    let created = g.pool.stats().created;
    check_spmm(&g, &a, 8, 6);
    assert!(g.pool.stats().created > created && g.pool.stats().idle_bytes == 0);
}

/// The pipeline cache is keyed by the WGSL source as well as the kernel's name: a second
/// source under one name runs its own code, not the first one's cached pipeline.
#[test]
fn the_pipeline_cache_tells_sources_apart_under_one_name() {
    let Some(g) = gpu() else { return };
    let source = |value: f32| {
        format!("@group(0) @binding(0) var<storage, read_write> out: array<f32>;\n@compute @workgroup_size(1) fn main() {{ out[0] = {value:.1}; }}\n")
    };
    let run = |value: f32| -> f32 {
        let pipeline = g.pipeline("cache-probe", &source(value)).unwrap();
        let out = g.zeros_f32("out", 1);
        let bind = g.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipeline.get_bind_group_layout(0),
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: out.as_entire_binding(),
            }],
        });
        let mut enc = g.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(1, 1, 1);
        }
        g.queue.submit([enc.finish()]);
        g.read_f32("out", &out, 1).unwrap()[0]
    };
    assert_eq!(run(1.0), 1.0);
    assert_eq!(run(2.0), 2.0, "the second source's own pipeline");
    assert_eq!(run(1.0), 1.0, "the first source's pipeline, cached");
}
