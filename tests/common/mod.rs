//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

use faer::Mat;

/// `../shared/data` (or `$SPECTRALFLOW_DATA`). `None` — with a message — when absent, except in
/// CI (`CI=true`), where its absence fails the test: CI always has it.
pub fn shared_data() -> Option<PathBuf> {
    let p = std::env::var("SPECTRALFLOW_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    if p.join("SOURCES.md").exists() {
        return Some(p);
    }
    if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
        panic!("CI=true but the shared data set is missing at {} (set SPECTRALFLOW_DATA)", p.display());
    }
    eprintln!("skipping: shared data not found at {} (set SPECTRALFLOW_DATA to run this test)", p.display());
    None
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
pub fn principal_cosines(a: faer::MatRef<'_, f64>, b: faer::MatRef<'_, f64>, mass: &[f64]) -> Vec<f64> {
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
