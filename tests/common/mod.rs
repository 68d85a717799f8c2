//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

use faer::Mat;

/// A shared folder from `$var` (default `../shared/<default>` beside the checkout), if it holds
/// `marker`. `None` — with a message — when absent, except in CI (`CI=true`), where its absence
/// fails the test: CI always has it.
fn shared_folder(var: &str, default: &str, marker: &str) -> Option<PathBuf> {
    let p = std::env::var(var).map(PathBuf::from).unwrap_or_else(|_| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../shared")
            .join(default)
    });
    if p.join(marker).exists() {
        return Some(p);
    }
    if in_ci() {
        panic!(
            "CI=true but {} is missing (set {var})",
            p.join(marker).display()
        );
    }
    eprintln!(
        "skipping: {} not found (set {var} to run this test)",
        p.join(marker).display()
    );
    None
}

/// CPU seconds this thread has run (user and system; `CLOCK_THREAD_CPUTIME_ID`; on other
/// platforms the process's wall clock since first asked).
pub fn thread_cpu_seconds() -> f64 {
    #[cfg(unix)]
    {
        let mut t = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `t` is a valid out-pointer for the duration of the call.
        if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) } == 0 {
            return t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9;
        }
    }
    static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    START
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_secs_f64()
}

/// Whether this is CI (`CI=true`), where nothing a test needs may be missing.
pub fn in_ci() -> bool {
    std::env::var("CI").map(|v| v == "true").unwrap_or(false)
}

/// A wgpu device, with the same rule: `None` (with a message) without an adapter, a failure
/// under `CI=true` (lavapipe is installed there).
pub fn gpu() -> Option<spectralflow::gpu::Gpu> {
    match spectralflow::gpu::Gpu::new() {
        Ok(g) => Some(g),
        Err(e) if in_ci() => panic!("CI=true and no GPU adapter: {e}"),
        Err(e) => {
            eprintln!("skipping: no GPU adapter ({e})");
            None
        }
    }
}

/// `../shared/data` (or `$SPECTRALFLOW_DATA`), with the skip / CI rule of [`shared_folder`].
pub fn shared_data() -> Option<PathBuf> {
    shared_folder("SPECTRALFLOW_DATA", "data", "SOURCES.md")
}

/// `../shared/models` (or `$SPECTRALFLOW_MODELS`), likewise.
pub fn shared_models() -> Option<PathBuf> {
    shared_folder("SPECTRALFLOW_MODELS", "models", "ulrssm/SPEC.md")
}

/// A fresh temporary directory for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("spectralflow-test-{}-{}", name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Dense generalized eigenpairs of (L, diag(M)) by the symmetric reduction
/// `M^{-1/2} L M^{-1/2} = U Λ Uᵀ`, `Φ = M^{-1/2} U` — the independent reference.
pub fn dense_generalized(l: &spectralflow::util::Csr, mass: &[f64]) -> (Vec<f64>, Mat<f64>) {
    let n = mass.len();
    let d = l.to_dense();
    let s: Vec<f64> = mass.iter().map(|m| 1.0 / m.sqrt()).collect();
    let a = Mat::<f64>::from_fn(n, n, |i, j| 0.5 * (d[(i, j)] + d[(j, i)]) * s[i] * s[j]);
    let e = a.self_adjoint_eigen(faer::Side::Lower).unwrap();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&x, &y| e.S()[x].total_cmp(&e.S()[y]));
    let vals = order.iter().map(|&i| e.S()[i]).collect();
    let phi = Mat::<f64>::from_fn(n, n, |i, j| e.U()[(i, order[j])] * s[i]);
    (vals, phi)
}

/// Cosines of the principal angles between span(A) and span(B) in the M inner product (both
/// M-orthonormal n × k): the singular values of AᵀMB.
pub fn principal_cosines(
    a: faer::MatRef<'_, f64>,
    b: faer::MatRef<'_, f64>,
    mass: &[f64],
) -> Vec<f64> {
    let mut mb = b.to_owned();
    for c in 0..mb.ncols() {
        for i in 0..mb.nrows() {
            mb[(i, c)] *= mass[i];
        }
    }
    let g = a.transpose() * mb.as_ref();
    let svd = g.svd().unwrap();
    (0..g.nrows().min(g.ncols())).map(|i| svd.S()[i]).collect()
}

/// Writes a triangle mesh as OBJ text.
pub fn obj_text(v: &[[f64; 3]], f: &[[u32; 3]]) -> String {
    let mut s = String::new();
    for p in v {
        s.push_str(&format!("v {} {} {}\n", p[0], p[1], p[2]));
    }
    for t in f {
        s.push_str(&format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1));
    }
    s
}

/// One tensor of a golden safetensors file, as f64 (F32 and I32 only).
pub struct GoldenTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

/// All tensors of a safetensors file by name, plus its metadata.
pub fn read_golden(
    path: &std::path::Path,
) -> (
    std::collections::BTreeMap<String, GoldenTensor>,
    std::collections::HashMap<String, String>,
) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out = std::collections::BTreeMap::new();
    for (name, view) in st.tensors() {
        let raw = view.data();
        let data: Vec<f64> = match view.dtype() {
            safetensors::Dtype::F32 => raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            safetensors::Dtype::I32 => raw
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            d => panic!("{}: tensor {name} has dtype {d:?}", path.display()),
        };
        out.insert(
            name,
            GoldenTensor {
                shape: view.shape().to_vec(),
                data,
            },
        );
    }
    (out, meta.metadata().clone().unwrap_or_default())
}

/// A GLB container from a JSON document and a binary chunk.
pub fn glb(json: &str, bin: &[u8]) -> Vec<u8> {
    let mut j = json.as_bytes().to_vec();
    while j.len() % 4 != 0 {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while b.len() % 4 != 0 {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + if b.is_empty() { 0 } else { 8 + b.len() };
    let mut out = Vec::new();
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((j.len() as u32).to_le_bytes());
    out.extend(0x4E4F534Au32.to_le_bytes());
    out.extend(j);
    if !b.is_empty() {
        out.extend((b.len() as u32).to_le_bytes());
        out.extend(0x004E4942u32.to_le_bytes());
        out.extend(b);
    }
    out
}

/// A stored (uncompressed) ZIP archive of `members`, as `torch.save` lays one out.
pub fn stored_zip(members: &[(&str, &[u8])]) -> Vec<u8> {
    let (mut out, mut central) = (Vec::new(), Vec::new());
    for (name, data) in members {
        let offset = out.len() as u32;
        let n = data.len() as u32;
        out.extend(0x0403_4b50u32.to_le_bytes());
        out.extend([20u16, 0, 0, 0, 0].iter().flat_map(|v| v.to_le_bytes()));
        out.extend([0u32, n, n].iter().flat_map(|v| v.to_le_bytes()));
        out.extend([name.len() as u16, 0].iter().flat_map(|v| v.to_le_bytes()));
        out.extend(name.as_bytes());
        out.extend(*data);
        central.extend(0x0201_4b50u32.to_le_bytes());
        central.extend([20u16, 20, 0, 0, 0, 0].iter().flat_map(|v| v.to_le_bytes()));
        central.extend([0u32, n, n].iter().flat_map(|v| v.to_le_bytes()));
        central.extend(
            [name.len() as u16, 0, 0, 0, 0]
                .iter()
                .flat_map(|v| v.to_le_bytes()),
        );
        central.extend([0u32, offset].iter().flat_map(|v| v.to_le_bytes()));
        central.extend(name.as_bytes());
    }
    let cd_offset = out.len() as u32;
    let count = members.len() as u16;
    out.extend(&central);
    out.extend(0x0605_4b50u32.to_le_bytes());
    out.extend([0u16, 0, count, count].iter().flat_map(|v| v.to_le_bytes()));
    out.extend(
        [central.len() as u32, cd_offset]
            .iter()
            .flat_map(|v| v.to_le_bytes()),
    );
    out.extend(0u16.to_le_bytes());
    out
}

/// The pickle of `{'w': _rebuild_tensor_v2(storage(float, '0', 4 elements), 0, shape, stride)}`
/// (a `torch.save` state dict of one tensor, stored as `archive/data.pkl` beside `archive/data/0`).
pub fn tensor_pickle(shape: &[u32], stride: &[u32]) -> Vec<u8> {
    let mut b = vec![0x80, 2, b'}', b'X'];
    b.extend(1u32.to_le_bytes());
    b.push(b'w');
    b.extend(b"ctorch._utils\n_rebuild_tensor_v2\n(");
    // persistent id ('storage', torch.FloatStorage, '0', 'cpu', 4)
    b.extend(b"(X");
    b.extend(7u32.to_le_bytes());
    b.extend(b"storagectorch\nFloatStorage\nX");
    b.extend(1u32.to_le_bytes());
    b.extend(b"0X");
    b.extend(3u32.to_le_bytes());
    b.extend(b"cpuK\x04tQK\x00(");
    for &d in shape {
        b.push(b'J');
        b.extend(d.to_le_bytes());
    }
    b.extend(b"t(");
    for &s in stride {
        b.push(b'J');
        b.extend(s.to_le_bytes());
    }
    b.extend(b"ttRs.");
    b
}
