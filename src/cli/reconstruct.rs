//! `spectralflow reconstruct MESH [--target POSE_MESH] [--k 32] [--lambda-lap 1e-3]
//! [--lambda-l2 1e-3] [--out FILE.obj] [--json]`

use std::path::PathBuf;
use std::time::Instant;

use clap::ValueEnum;
use serde_json::json;

use super::progress::Progress;
use super::spectrum::analyze;
use super::{CliError, GeometryArgs};

use crate::mesh::io::write_obj;
use crate::mesh::load_raw;
use crate::reconstruct::{
    mat_to_positions, positions_to_mat, vertex_errors, Reconstructor, SmoothnessTerm,
};

#[derive(clap::Args, Debug)]
pub struct ReconstructArgs {
    /// Mesh whose basis is used.
    pub mesh: PathBuf,
    /// A pose with the same topology (vertex order) as MESH; default MESH itself.
    #[arg(long)]
    pub target: Option<PathBuf>,
    #[command(flatten)]
    pub geometry: GeometryArgs,
    /// Weight of the Laplacian smoothness term.
    #[arg(long, default_value_t = 1e-3)]
    pub lambda_lap: f64,
    /// Weight of the ℓ2 term on the coefficients.
    #[arg(long, default_value_t = 1e-3)]
    pub lambda_l2: f64,
    /// The smoothness term: mass-normalized ‖M^-1/2 L Φ C‖² or the paper's ‖L Φ C‖².
    #[arg(long, value_enum, default_value_t = SmoothnessArg::MassNormalized)]
    pub smoothness: SmoothnessArg,
    /// Write the reconstruction (on the file's topology, in its frame) to this OBJ.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Decode on the CPU reference (f64) even when a GPU adapter exists.
    #[arg(long, conflicts_with = "gpu")]
    pub cpu: bool,
    /// Decode on the GPU (f32 WGSL kernel); an error when no adapter exists.
    #[arg(long)]
    pub gpu: bool,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum SmoothnessArg {
    MassNormalized,
    Paper,
}

pub fn run(a: &ReconstructArgs) -> Result<(), CliError> {
    let total = Instant::now();
    for (name, v) in [("--lambda-lap", a.lambda_lap), ("--lambda-l2", a.lambda_l2)] {
        if !(v >= 0.0 && v.is_finite()) {
            return Err(CliError::Usage(format!(
                "{name} must be a finite number ≥ 0, found {v}"
            )));
        }
    }
    let progress = Progress::new(a.geometry.json);
    let an = analyze(&a.mesh, &a.geometry, &progress)?;
    let t = Instant::now();
    let target_raw = match &a.target {
        Some(p) => load_raw(p)?,
        None => an.raw.clone(),
    };
    let target = an.mesh.weld_like(&target_raw)?;
    progress.stage("reconstruction");
    let term = match a.smoothness {
        SmoothnessArg::MassNormalized => SmoothnessTerm::MassNormalized,
        SmoothnessArg::Paper => SmoothnessTerm::Paper,
    };
    let rec = Reconstructor::new(
        an.basis.vectors.as_ref(),
        &an.ops.mass,
        &an.ops.laplacian,
        a.lambda_lap,
        a.lambda_l2,
        term,
    )?;
    let c = rec.coefficients(positions_to_mat(&target).as_ref())?;
    // Eq. (5) on the chosen backend: the WGSL decode kernel when an adapter exists.
    let backend = super::sample::backend(a.cpu, a.gpu, a.geometry.json)?;
    let v = mat_to_positions(
        backend
            .decode(an.basis.vectors.as_ref(), c.as_ref())?
            .as_ref(),
    );
    let (rms, max) = vertex_errors(&v, &target);
    let seconds_reconstruct = t.elapsed().as_secs_f64();
    if let Some(out) = &a.out {
        progress.stage(&format!("writing {}", out.display()));
        write_obj(out, &target_raw, &an.mesh.to_file_positions(&v))?;
    }
    progress.finish();
    let report = json!({
        "mesh": a.mesh.display().to_string(),
        "target": a.target.as_ref().unwrap_or(&a.mesh).display().to_string(),
        "vertices": an.mesh.vertex_count(),
        "k": an.basis.values.len(),
        "lambda_lap": a.lambda_lap,
        "lambda_l2": a.lambda_l2,
        "smoothness": term.name(),
        "backend": backend.name(),
        "rms_error": rms,
        "max_error": max,
        "max_residual": an.basis.max_residual,
        "seconds": {
            "load": an.seconds_load, "laplacian": an.seconds_laplacian, "eigensolve": an.seconds_eigensolve,
            "reconstruct": seconds_reconstruct, "total": total.elapsed().as_secs_f64(),
        },
        "out": a.out.as_ref().map(|p| p.display().to_string()),
    });
    if a.geometry.json {
        println!("{}", report);
    } else {
        println!(
            "{} in the k = {} basis of {}: rms error {:.6}, max error {:.6} (unit-sphere units)",
            a.target.as_ref().unwrap_or(&a.mesh).display(),
            an.basis.values.len(),
            a.mesh.display(),
            rms,
            max
        );
        if let Some(o) = &a.out {
            println!("wrote {}", o.display());
        }
    }
    Ok(())
}
