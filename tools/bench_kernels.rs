//! Kernel benchmark: every WGSL kernel against its CPU reference at realistic sizes
//! (n ≈ 36k and ≈ 560k vertices, T = 25 frames, k = 32 basis functions, K = 8 graph
//! neighbours), printing time, the bytes each moves per second and the ratio to the CPU.
//!
//! Times are end to end through the convenience wrappers (upload, dispatch, readback), median
//! of 3 (Φ in f32 and in f16 storage for the basis kernels; the CSR product's plain and, where
//! the adapter has subgroups, subgroup kernel). On Mesa lavapipe (a CPU rasterizer) they are correctness figures only; run it where a
//! real GPU exists for GPU figures.
//!
//! `cargo run --release --bin bench-kernels [-- --max-vertices 700000]`

use std::time::Instant;

use spectralflow::gpu::basis::BasisStorage;
use spectralflow::gpu::skin::SkinInput;
use spectralflow::gpu::spmm::SpmmKernel;
use spectralflow::gpu::{basis, skin, spmm, Gpu};
use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::shapes;

fn median(mut f: impl FnMut() -> f64) -> f64 {
    let mut t: Vec<f64> = (0..3).map(|_| f()).collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[1]
}

fn time<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let r = f();
    (r, t.elapsed().as_secs_f64())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let max_v: usize = args
        .iter()
        .position(|a| a == "--max-vertices")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(700_000);
    let gpu = match Gpu::new() {
        Ok(g) => g,
        Err(e) => {
            eprintln!("no GPU adapter: {e}");
            std::process::exit(1);
        }
    };
    println!("adapter: {}", gpu.adapter);
    println!(
        "{:<18} {:>9} {:>6} {:>10} {:>9} {:>10} {:>8}",
        "kernel", "vertices", "cols", "gpu s", "GB/s", "cpu s", "cpu/gpu"
    );
    let (t, k, kk) = (25usize, 32usize, 8usize);
    for level in [6u32, 8] {
        let (v, f) = shapes::icosphere(level);
        let n = v.len();
        if n > max_v {
            continue;
        }
        let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
        let rng = spectralflow::util::rng::SplitMix64::new(1);
        let row = |name: &str, cols: usize, gpu_s: f64, bytes: f64, cpu_s: f64| {
            println!(
                "{:<18} {:>9} {:>6} {:>10.4} {:>9.2} {:>10.4} {:>8.2}",
                name,
                n,
                cols,
                gpu_s,
                bytes / gpu_s / 1e9,
                cpu_s,
                cpu_s / gpu_s
            );
        };
        // CSR mat-vec, 3 and 3T columns.
        let a = spmm::GpuCsr::upload(&gpu, &ops.laplacian);
        for c in [3usize, 3 * t] {
            let x: Vec<f32> = (0..n * c)
                .map(|i| rng.uniform_pm1(i as u64) as f32)
                .collect();
            let xm = faer::Mat::<f64>::from_fn(n, c, |i, j| x[i * c + j] as f64);
            let mut ym = faer::Mat::<f64>::zeros(n, c);
            let cpu = median(|| time(|| ops.laplacian.mul_dense(xm.as_ref(), ym.as_mut())).1);
            let bytes = (ops.laplacian.nnz() * 8 + 2 * n * c * 4) as f64;
            let kernels: &[(&str, SpmmKernel)] = if gpu.subgroups {
                &[
                    ("csr_spmm", SpmmKernel::Plain),
                    ("csr_spmm subgroup", SpmmKernel::Subgroup),
                ]
            } else {
                &[("csr_spmm", SpmmKernel::Plain)]
            };
            for &(name, kernel) in kernels {
                let g = median(|| time(|| spmm::run_with(&gpu, &a, &x, c, kernel).unwrap()).1);
                row(name, c, g, bytes, cpu);
            }
        }
        // Basis decode / projection, K = 32, D = 3T.
        let d = 3 * t;
        let phi: Vec<f32> = (0..n * k)
            .map(|i| rng.uniform_pm1(i as u64 + 7) as f32)
            .collect();
        let coeffs: Vec<f32> = (0..k * d)
            .map(|i| rng.uniform_pm1(i as u64 + 9) as f32)
            .collect();
        let mass: Vec<f32> = ops.mass.iter().map(|&m| m as f32).collect();
        let vv: Vec<f32> = (0..n * d)
            .map(|i| rng.uniform_pm1(i as u64 + 11) as f32)
            .collect();
        let cpu = median(|| time(|| basis::decode_cpu(&phi, &coeffs, n, k, d)).1);
        for (name, storage, phi_bytes) in [
            ("basis_decode", BasisStorage::F32, 4),
            ("basis_decode f16", BasisStorage::F16, 2),
        ] {
            let g =
                median(|| time(|| basis::decode(&gpu, &phi, &coeffs, n, k, d, storage).unwrap()).1);
            row(name, d, g, (n * k * phi_bytes + n * d * 4) as f64, cpu);
        }
        let cpu = median(|| time(|| basis::project_cpu(&phi, &mass, &vv, n, k, d)).1);
        for (name, storage, phi_bytes) in [
            ("basis_project", BasisStorage::F32, 4),
            ("basis_project f16", BasisStorage::F16, 2),
        ] {
            let g = median(|| {
                time(|| basis::project(&gpu, &phi, &mass, &vv, n, k, d, storage).unwrap()).1
            });
            row(
                name,
                d,
                g,
                (n * k * phi_bytes + (n * d + n) * 4) as f64,
                cpu,
            );
        }
        // Skinning + normals: K = 8 neighbours, n/100 nodes, T frames.
        let node_ids: Vec<u32> = (0..n as u32).step_by(100).collect();
        let tree = spectralflow::util::KdTree::new(&v, &node_ids);
        let index_of: std::collections::HashMap<u32, u32> = node_ids
            .iter()
            .enumerate()
            .map(|(i, &id)| (id, i as u32))
            .collect();
        let mut nbr = Vec::with_capacity(n * kk);
        let mut w = Vec::with_capacity(n * kk);
        for p in &v {
            for e in tree.k_nearest(*p, kk) {
                nbr.push(index_of[&e.0]);
                w.push(1.0 / kk as f32);
            }
        }
        let gcount = node_ids.len();
        let rest: Vec<[f32; 3]> = v.iter().map(|p| p.map(|c| c as f32)).collect();
        let nodes: Vec<[f32; 3]> = node_ids.iter().map(|&i| rest[i as usize]).collect();
        let rot = vec![[1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; t * gcount];
        let trans: Vec<[f32; 3]> = (0..t * gcount)
            .map(|i| [0.01 * (i % 7) as f32, 0.0, 0.0])
            .collect();
        let inp = SkinInput {
            rest: &rest,
            neighbours: &nbr,
            weights: &w,
            k: kk,
            nodes: &nodes,
            rotations: &rot,
            translations: &trans,
            frames: t,
            faces: &f,
        };
        let g = median(|| time(|| skin::skin(&gpu, &inp).unwrap()).1);
        let cpu = median(|| {
            time(|| {
                let p = skin::skin_cpu(&inp);
                skin::normals_cpu(&p, n, &f)
            })
            .1
        });
        row(
            "skin+normals",
            3 * t,
            g,
            ((n * kk * 8) + 2 * t * n * 12) as f64,
            cpu,
        );
    }
    // Every wrapper call takes its buffers from the pool: after each size's first call, none
    // are created.
    let st = gpu.pool.stats();
    println!(
        "buffer pool: {} buffers created, {} requests served by reuse, {:.1} MB idle",
        st.created,
        st.reused,
        st.idle_bytes as f64 / 1e6
    );
}
