//! `spectralflow spectrum MESH [--k 32] [--out FILE.safetensors] [--json]`

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::util::tensors::TensorWriter;
use serde_json::json;

use super::progress::Progress;
use super::{CliError, GeometryArgs};
use crate::laplacian::Operators;
use crate::mesh::{Mesh, RawMesh};
use crate::spectrum::{eigenbasis_with_progress, EigenOptions, Eigenbasis};

#[derive(clap::Args, Debug)]
pub struct SpectrumArgs {
    /// Mesh file (.obj, .off, .ply, .glb, .gltf; text formats also .gz).
    pub mesh: PathBuf,
    #[command(flatten)]
    pub geometry: GeometryArgs,
    /// Write basis, eigenvalues, mass and weld map to this .safetensors file.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// A mesh with its operators and eigenbasis, and the time each took.
pub struct Analyzed {
    pub raw: RawMesh,
    pub mesh: Mesh,
    pub ops: Operators,
    pub basis: Eigenbasis,
    pub seconds_load: f64,
    pub seconds_laplacian: f64,
    pub seconds_eigensolve: f64,
}

/// Load → weld → normalize → L, M → eigenbasis, with progress.
pub fn analyze(path: &Path, g: &GeometryArgs, progress: &Progress) -> Result<Analyzed, CliError> {
    progress.stage(&format!("loading {}", path.display()));
    let t = Instant::now();
    let (raw, mesh) = Mesh::load(path, &g.weld_options()?)?;
    let seconds_load = t.elapsed().as_secs_f64();
    progress.stage("cotangent Laplacian and mass");
    let t = Instant::now();
    let ops = Operators::build(&mesh, &g.laplacian_options());
    let seconds_laplacian = t.elapsed().as_secs_f64();
    progress.stage(&format!("{} lowest eigenpairs", g.k));
    let t = Instant::now();
    let opts = EigenOptions {
        best_effort: g.best_effort,
        ..EigenOptions::smooth(g.k, &mesh.vertices)
    };
    let basis = eigenbasis_with_progress(&ops.laplacian, &ops.mass, &opts, &mut |f| progress.fraction(f)).map_err(|e| match e {
        crate::spectrum::SpectrumError::TooManyEigenpairs { k, n } => CliError::Usage(format!(
            "{}: k = {k} eigenpairs were asked for, but the mesh has only {n} vertices after welding: choose --k {n} or less",
            path.display()
        )),
        other => other.into(),
    })?;
    let seconds_eigensolve = t.elapsed().as_secs_f64();
    Ok(Analyzed {
        raw,
        mesh,
        ops,
        basis,
        seconds_load,
        seconds_laplacian,
        seconds_eigensolve,
    })
}

pub fn run(a: &SpectrumArgs) -> Result<(), CliError> {
    let total = Instant::now();
    let progress = Progress::new(a.geometry.json);
    let an = analyze(&a.mesh, &a.geometry, &progress)?;
    if let Some(out) = &a.out {
        progress.stage(&format!("writing {}", out.display()));
        write_basis(out, &an)?;
    }
    progress.finish();
    let b = &an.basis;
    let r = &an.mesh.report;
    // (Only with --best-effort: otherwise a basis that did not converge is an error.)
    let warnings: Vec<String> = if b.stats.converged {
        Vec::new()
    } else {
        vec![format!("the eigensolver stopped before every residual met its tolerance (max residual {:.1e}; --best-effort)", b.max_residual)]
    };
    let report = json!({
        "mesh": a.mesh.display().to_string(),
        "vertices": an.mesh.vertex_count(),
        "faces": an.mesh.faces.len(),
        "components": an.ops.components,
        "k": b.values.len(),
        "eigenvalues": b.values,
        "max_residual": b.max_residual,
        "orthonormality_error": b.orthonormality_error,
        "laplacian": an.ops.kind.name(),
        "file_vertices": r.file_vertices,
        "file_faces": r.file_faces,
        "merged_vertices": r.merged,
        "unreferenced_vertices": r.unreferenced,
        "degenerate_faces": r.degenerate_faces,
        "duplicate_faces": r.duplicate_faces,
        "bridges": an.ops.bridges,
        "delaunay_flips": an.ops.flips,
        "normalization": {"center": an.mesh.normalization.center, "scale": an.mesh.normalization.scale},
        "solver": {
            "block": b.stats.block, "max_basis": b.stats.basis, "blocks": b.stats.blocks, "solves": b.stats.solves,
            "restarts": b.stats.restarts, "converged": b.stats.converged, "shift": b.stats.sigma,
            "factor_nnz": b.stats.factor_nnz, "seconds_factor": b.stats.seconds_factor,
        },
        "seconds": {
            "load": an.seconds_load, "laplacian": an.seconds_laplacian,
            "eigensolve": an.seconds_eigensolve, "total": total.elapsed().as_secs_f64(),
        },
        "out": a.out.as_ref().map(|p| p.display().to_string()),
        "warnings": warnings,
    });
    if a.geometry.json {
        println!("{}", report);
    } else {
        println!(
            "{}: {} vertices ({} in the file), {} faces, {} component(s), {} bridge edge(s)",
            a.mesh.display(),
            an.mesh.vertex_count(),
            r.file_vertices,
            an.mesh.faces.len(),
            an.ops.components,
            an.ops.bridges
        );
        println!("k = {}: eigenvalues {:.6?}", b.values.len(), b.values);
        println!(
            "max residual {:.2e}, orthonormality error {:.2e}",
            b.max_residual, b.orthonormality_error
        );
        println!(
            "seconds: load {:.3}, laplacian {:.3}, eigensolve {:.3}, total {:.3}",
            an.seconds_load,
            an.seconds_laplacian,
            an.seconds_eigensolve,
            total.elapsed().as_secs_f64()
        );
        for w in &warnings {
            eprintln!("warning: {w}");
        }
    }
    Ok(())
}

/// `basis` (n × k, f64, row-major), `eigenvalues` (k), `mass` (n), `weld_map` (file vertices,
/// i64: the welded vertex of each file vertex); metadata: k, laplacian, normalization, source.
pub fn write_basis(path: &Path, an: &Analyzed) -> Result<(), CliError> {
    let (n, k) = (an.basis.vectors.nrows(), an.basis.vectors.ncols());
    let weld_map: Vec<i64> = an.mesh.weld_map.iter().map(|&v| v as i64).collect();
    let nz = an.mesh.normalization;
    TensorWriter::new()
        .mat("basis", an.basis.vectors.as_ref())
        .f64("eigenvalues", &[k], &an.basis.values)
        .f64("mass", &[n], &an.ops.mass)
        .i64("weld_map", &[weld_map.len()], &weld_map)
        .meta("format", "spectralflow-basis-1")
        .meta("k", k.to_string())
        .meta("laplacian", an.ops.kind.name())
        .meta("mass", "lumped-barycentric")
        .meta("center", format!("{:?}", nz.center))
        .meta("scale", nz.scale.to_string())
        .meta("source", an.mesh.source.display().to_string())
        .write(path)?;
    Ok(())
}
