//! A data set's identities rebuilt for evaluation (`spectralflow eval`): each identity's rest
//! mesh re-read from its source and prepared as the builder did (checked against the stored
//! rest coefficients), its decoder for ARAP and RMSE, and the windows and trajectories of the
//! report's Fig. 8 analogue.

use std::collections::BTreeMap;
use std::path::PathBuf;

use faer::Mat;

use super::MeshDecoder;
use crate::align::{Descriptor, Template};
use crate::data::dataset::{prepare, rest_mesh, BuildOptions, Prepared};
use crate::denoiser::train::{TrainingSet, WindowRef};
use crate::mesh::{Mesh, WeldOptions};
use crate::pipeline::{build_options, build_template, PipelineError};

/// The template and descriptors the data set was built with.
pub fn template_and_descriptor(
    features: Option<&str>,
    k: usize,
) -> Result<(Template, Descriptor, BuildOptions), PipelineError> {
    let descriptor = crate::pipeline::descriptor(features)?;
    let opts = build_options(k);
    let template = build_template(crate::mesh::template::quadruped_mesh(), &descriptor, &opts)?;
    Ok((template, descriptor, opts))
}

/// Rebuilds identity `id`'s rest mesh from its source and prepares it as the builder did;
/// refuses when its rest coefficients differ from the stored ones (another builder version,
/// other sources or seed).
pub fn reprepare(
    set: &TrainingSet,
    id: usize,
    template: &Template,
    descriptor: &Descriptor,
    opts: &BuildOptions,
    seed: u64,
) -> Result<(Mesh, Prepared), String> {
    let source = PathBuf::from(&set.sources[id]);
    if set.sources[id].is_empty() || !source.exists() {
        return Err(format!("its source `{}` is not there", source.display()));
    }
    let raw = rest_mesh(&source, &set.identities[id], seed).map_err(|e| e.to_string())?;
    let mesh = Mesh::from_raw(&raw, &WeldOptions::default()).map_err(|e| e.to_string())?;
    // Aligned as the data set was (its ZoomOut extrinsic weight, its `T`).
    let mut opts = opts.clone();
    set.alignment.apply(&mut opts.align);
    let prep =
        prepare(&mesh, template, descriptor, &opts).map_err(|e| e.at(&source).to_string())?;
    let stored = &set.c_star[id];
    let diff: f64 = prep
        .rest_coefficients()
        .iter()
        .zip(stored)
        .map(|(a, b)| (a - b).powi(2))
        .sum();
    let norm: f64 = stored.iter().map(|b| b * b).sum();
    let rel = (diff / norm.max(1e-300)).sqrt();
    if rel > 1e-3 {
        return Err(format!("re-prepared rest coefficients differ from the data set's by {rel:.2e} (built with other sources, options or --augment-seed?)"));
    }
    Ok((mesh, prep))
}

/// The identity's decoder, and the projection of template-frame vertices onto its own
/// (unaligned) basis `φᵀ M V`.
pub struct Prepped {
    pub decoder: MeshDecoder,
    pub raw_basis: Mat<f64>,
    pub mass: Vec<f64>,
}

pub fn prepped(mesh: &Mesh, prep: Prepared) -> Prepped {
    Prepped {
        decoder: MeshDecoder {
            faces: mesh.faces.clone(),
            basis: prep.alignment.aligned.clone(),
        },
        raw_basis: prep.basis.vectors.clone(),
        mass: prep.ops.mass.clone(),
    }
}

/// A window's trajectory per frame, `ΔC_t` flattened: aligned (as stored) and in the
/// identity's own eigenbasis (`φᵀ M φ̃ Ĉ_t − φᵀ M φ̃ Ĉ_0`).
pub fn trajectories(
    set: &TrainingSet,
    w: &WindowRef,
    p: &Prepped,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let k = set.k;
    let delta = set.window(w);
    let c0 = set.first_frame(w);
    let aligned: Vec<Vec<f64>> = delta.chunks(k * 3).map(<[f64]>::to_vec).collect();
    let frames = p.decoder.decode(&c0, &delta);
    let project = |v: &[[f64; 3]]| -> Vec<f64> {
        (0..k)
            .flat_map(|a| (0..3).map(move |c| (a, c)))
            .map(|(a, c)| {
                v.iter()
                    .enumerate()
                    .map(|(i, x)| p.raw_basis[(i, a)] * p.mass[i] * x[c])
                    .sum::<f64>()
            })
            .collect()
    };
    let raw: Vec<Vec<f64>> = frames.iter().map(|f| project(f)).collect();
    let raw = raw
        .iter()
        .map(|r| r.iter().zip(&raw[0]).map(|(a, b)| a - b).collect())
        .collect();
    (aligned, raw)
}

/// Fig. 8's windows: per action, the first window of each base (non-augmented) identity that
/// has one.
pub fn fig8_windows(set: &TrainingSet) -> BTreeMap<usize, Vec<(usize, WindowRef)>> {
    let base = |id: usize| !set.identities[id].contains("~aug");
    let mut out = BTreeMap::<usize, BTreeMap<usize, WindowRef>>::new();
    for w in set.train.iter().chain(&set.heldout) {
        let c = &set.clips[w.clip];
        if base(c.identity) {
            out.entry(c.action)
                .or_default()
                .entry(c.identity)
                .or_insert(*w);
        }
    }
    out.into_iter()
        .map(|(a, m)| (a, m.into_iter().collect()))
        .collect()
}
