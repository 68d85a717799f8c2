//! `spectralflow align MESH --template TEMPLATE [--features PATH.pth | --features wks] [--k 32]
//! [--up y] [--map-out FILE] [--out FILE.safetensors] [--json]`

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::util::tensors::TensorWriter;
use clap::ValueEnum;
use serde_json::json;

use super::progress::Progress;
use super::spectrum::{analyze, Analyzed};
use super::{CliError, GeometryArgs};
use crate::align::{align, AlignOptions, Alignment, Descriptor, Template, Transfer};
use crate::util::write::write_atomic;

#[derive(clap::Args, Debug)]
pub struct AlignArgs {
    /// The mesh to align.
    pub mesh: PathBuf,
    /// The reference template mesh.
    #[arg(long)]
    pub template: PathBuf,
    /// Descriptors: a ULRSSM checkpoint (.pth), or `wks` for the axiomatic fallback. Default:
    /// `smal.pth` (for animals) in `$SPECTRALFLOW_MODELS/ulrssm` (default `../shared/models`).
    #[arg(long)]
    pub features: Option<String>,
    /// Which axis of MESH points up (the xyz network expects +Y up, like glTF).
    #[arg(long, value_enum, default_value_t = UpAxis::Y)]
    pub up: UpAxis,
    /// How Π for T is made: the refined point map, or the network's soft correspondence.
    #[arg(long, value_enum, default_value_t = TransferArg::PointMap)]
    pub transfer: TransferArg,
    /// Skip the ZoomOut refinement of the point map.
    #[arg(long)]
    pub no_zoomout: bool,
    /// ZoomOut's extrinsic term: the weight of the vertex positions (carried into the template's
    /// frame by a similarity fitted on the initial map) beside the spectral embedding in its
    /// nearest-neighbour searches (0: intrinsic only; 0.5 puts 99% of the Wolf's vertices on the
    /// right front/back half of the template against 70%: docs/method.md "Basis alignment").
    #[arg(long, default_value_t = crate::align::DEFAULT_ZOOMOUT_EXTRINSIC, value_parser = nonnegative_weight)]
    pub zoomout_extrinsic: f64,
    /// ZoomOut's steps from k = 70 on, but the last, on a farthest-point sample of this many input vertices (0: every step on every vertex, the
    /// exact ZoomOut; a mesh with no more vertices gets it anyway; docs/method.md "ZoomOut on a
    /// sample").
    #[arg(long, default_value_t = crate::align::DEFAULT_ZOOMOUT_SAMPLES)]
    pub zoomout_samples: usize,
    /// `T` of the aligned basis `φ̃ = φ T S`: the functional map itself (`fmap`, the paper's) or
    /// its nearest orthogonal matrix (`orthogonal`: `φ̃` stays M-orthonormal where the map is
    /// poor; docs/method.md "Basis alignment").
    #[arg(long, default_value = crate::align::DEFAULT_BASIS_TRANSFORM.name(), value_parser = basis_transform)]
    pub basis_transform: crate::align::BasisTransform,
    /// Write, for each vertex of MESH in its file order, the 0-based TEMPLATE vertex (file order).
    #[arg(long)]
    pub map_out: Option<PathBuf>,
    /// Write the aligned basis, T, S, the shape feature and the map to this .safetensors file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub geometry: GeometryArgs,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpAxis {
    X,
    Y,
    Z,
    #[value(name = "-x")]
    NegX,
    #[value(name = "-y")]
    NegY,
    #[value(name = "-z")]
    NegZ,
}

impl UpAxis {
    /// The rotation taking this axis to +Y (row-major), a quarter or half turn.
    pub fn to_y_up(self) -> [[f64; 3]; 3] {
        match self {
            UpAxis::Y => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            UpAxis::NegY => [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            // +Z up (Blender): (x, y, z) → (x, z, −y)
            UpAxis::Z => [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]],
            UpAxis::NegZ => [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
            // +X up: (x, y, z) → (−y, x, z)
            UpAxis::X => [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            UpAxis::NegX => [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
        }
    }
}

#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum TransferArg {
    PointMap,
    Soft,
}

/// `$SPECTRALFLOW_MODELS` or `../shared/models`.
pub fn models_dir() -> PathBuf {
    crate::pipeline::models_dir()
}

/// The descriptor a `--features` value names ([`crate::pipeline::descriptor`]).
pub fn descriptor_from_arg(features: Option<&str>) -> Result<Descriptor, CliError> {
    Ok(crate::pipeline::descriptor(features)?)
}

/// `--basis-transform`: `fmap` or `orthogonal` (clap value parser).
pub fn basis_transform(s: &str) -> Result<crate::align::BasisTransform, String> {
    crate::align::BasisTransform::parse(s).ok_or_else(|| format!("`{s}`: expected `fmap` (the functional map) or `orthogonal` (its nearest orthogonal matrix)"))
}

/// A finite weight ≥ 0 (clap value parser).
pub fn nonnegative_weight(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(w) if w.is_finite() && w >= 0.0 => Ok(w),
        _ => Err(format!("`{s}`: expected a finite weight ≥ 0")),
    }
}

pub fn run(a: &AlignArgs) -> Result<(), CliError> {
    let total = Instant::now();
    let progress = Progress::new(a.geometry.json);
    let descriptor = descriptor_from_arg(a.features.as_deref())?;
    let opts = AlignOptions {
        k: a.geometry.k,
        transfer: match a.transfer {
            TransferArg::PointMap => Transfer::PointMap,
            TransferArg::Soft => Transfer::Soft,
        },
        zoomout: if a.no_zoomout {
            None
        } else {
            AlignOptions::default().zoomout
        },
        zoomout_extrinsic: a.zoomout_extrinsic,
        basis_transform: a.basis_transform,
        zoomout_samples: (a.zoomout_samples > 0).then_some(a.zoomout_samples),
        ..Default::default()
    };
    let mut input = analyze(&a.mesh, &a.geometry, &progress)?;
    let up = a.up.to_y_up();
    if a.up != UpAxis::Y {
        for v in &mut input.mesh.vertices {
            *v = std::array::from_fn(|i| up[i][0] * v[0] + up[i][1] * v[1] + up[i][2] * v[2]);
        }
    }
    let tpl = analyze(&a.template, &a.geometry, &progress)?;
    progress.stage(&format!(
        "template descriptors ({})",
        if matches!(descriptor, Descriptor::Wks) {
            "WKS"
        } else {
            "ULRSSM network"
        }
    ));
    let template_referenced = tpl.mesh.report.referenced.clone();
    let template_weld_map = tpl.mesh.weld_map.clone();
    let template =
        Template::new(tpl.mesh, tpl.ops, tpl.basis, &descriptor, &opts).map_err(|source| {
            CliError::Align {
                path: a.template.clone(),
                source,
            }
        })?;
    progress.stage("descriptors, point map, functional map");
    let al = align(
        &input.mesh,
        &input.ops,
        &input.basis,
        &template,
        &descriptor,
        &opts,
    )
    .map_err(|source| CliError::Align {
        path: a.mesh.clone(),
        source,
    })?;
    // The orientation from the file's own (normalized) frame: the up-axis turn, then the fit.
    let r = al.orientation.rotation;
    let rotation: [[f64; 3]; 3] =
        std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|m| r[i][m] * up[m][j]).sum()));

    // The template's file vertex of each welded template vertex: its first referenced occurrence.
    // (Every welded vertex has a referenced file vertex; the fallback is only defensive.)
    let mut first = vec![u32::MAX; template.mesh.vertices.len()];
    for (fv, &w) in template_weld_map.iter().enumerate() {
        if template_referenced[fv] && first[w as usize] == u32::MAX {
            first[w as usize] = fv as u32;
        }
    }
    for (fv, &w) in template_weld_map.iter().enumerate() {
        if first[w as usize] == u32::MAX {
            first[w as usize] = fv as u32;
        }
    }
    if let Some(path) = &a.map_out {
        progress.stage(&format!("writing {}", path.display()));
        let mut text = String::with_capacity(input.mesh.weld_map.len() * 6);
        for &w in &input.mesh.weld_map {
            text.push_str(&first[al.p2p[w as usize] as usize].to_string());
            text.push('\n');
        }
        write_atomic(path, |w| w.write_all(text.as_bytes())).map_err(|e| CliError::Write {
            path: path.clone(),
            source: e,
        })?;
    }
    if let Some(path) = &a.out {
        progress.stage(&format!("writing {}", path.display()));
        write_alignment(path, &input, &al, &descriptor)?;
    }
    progress.finish();
    let seconds_total = total.elapsed().as_secs_f64();
    let report = json!({
        "mesh": a.mesh.display().to_string(),
        "template": a.template.display().to_string(),
        "features": descriptor.name(),
        "vertices": input.mesh.vertex_count(),
        "template_vertices": template.mesh.vertex_count(),
        "k": opts.k,
        "condition_number": al.condition_number,
        "sign_flips": al.sign_flips(),
        "signs": al.signs,
        "symmetry_flip": al.symmetry_flip,
        "rotation": rotation,
        "scale": al.orientation.scale,
        "translation": al.orientation.translation,
        "orientation_rms": al.orientation.rms,
        "up": format!("{:?}", a.up).to_lowercase().replace("neg", "-"),
        "transfer": match opts.transfer { Transfer::PointMap => "point-map", Transfer::Soft => "soft" },
        "soft_max_probability": al.soft_max_probability,
        "descriptor_similarity": al.descriptor_similarity,
        "seconds": {
            "features": al.seconds_features,
            "fmap": al.seconds_fmap,
            "basis": input.seconds_eigensolve + input.seconds_laplacian,
            "total": seconds_total,
        },
        "map_out": a.map_out.as_ref().map(|p| p.display().to_string()),
        "out": a.out.as_ref().map(|p| p.display().to_string()),
    });
    if a.geometry.json {
        println!("{report}");
    } else {
        println!(
            "{} → {} ({}), k = {}",
            a.mesh.display(),
            a.template.display(),
            descriptor.name(),
            opts.k
        );
        println!(
            "functional map T: condition number {:.3}; sign flips {} of {}; symmetry flip: {}",
            al.condition_number,
            al.sign_flips(),
            opts.k,
            al.symmetry_flip
        );
        println!(
            "orientation (normalized frames): scale {:.4}, rotation {:.4?}, rms {:.4}",
            al.orientation.scale, rotation, al.orientation.rms
        );
        println!(
            "seconds: features {:.2}, fmap {:.2}, total {:.2}",
            al.seconds_features, al.seconds_fmap, seconds_total
        );
        for p in a.map_out.iter().chain(a.out.iter()) {
            println!("wrote {}", p.display());
        }
        if al.condition_number > crate::pipeline::HIGH_CONDITION {
            eprintln!("warning: T is nearly singular (condition number {:.1}); the regularized reconstruction (Eq. 3) is needed on this shape", al.condition_number);
        }
    }
    Ok(())
}

/// `aligned_basis` (n × k), `t` (k × k), `signs` (k), `shape_feature` (k × D), `p2p` (n, welded
/// template vertex per welded input vertex), `mass` (n), `weld_map`; all f64 / i64, row-major.
pub fn write_alignment(
    path: &Path,
    input: &Analyzed,
    al: &Alignment,
    descriptor: &Descriptor,
) -> Result<(), CliError> {
    let index = |v: &[u32]| -> Vec<i64> { v.iter().map(|&x| x as i64).collect() };
    let (n, k) = (al.aligned.nrows(), al.aligned.ncols());
    TensorWriter::new()
        .mat("aligned_basis", al.aligned.as_ref())
        .mat("t", al.t.as_ref())
        .f64("signs", &[k], &al.signs)
        .mat("shape_feature", al.shape_feature.as_ref())
        .f64("mass", &[n], &input.ops.mass)
        .i64("p2p", &[n], &index(&al.p2p))
        .i64(
            "weld_map",
            &[input.mesh.weld_map.len()],
            &index(&input.mesh.weld_map),
        )
        .meta("format", "spectralflow-alignment-1")
        .meta("k", k.to_string())
        .meta("features", descriptor.name())
        .meta("condition_number", al.condition_number.to_string())
        .meta("symmetry_flip", al.symmetry_flip.to_string())
        .meta("source", input.mesh.source.display().to_string())
        .write(path)?;
    Ok(())
}
