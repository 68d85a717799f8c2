//! A stored alignment: what [`align`](super::align) found for one mesh (the functional map `T`,
//! the signs `S`, the shape feature `f`, the orientation), keyed by the mesh's fingerprint, so
//! the same mesh can be animated again without the correspondence network. The project ships
//! one for its own procedural template (`assets/template-alignment.safetensors`, made by
//! `make-assets` with the ULRSSM network): that is how the README's main command runs on a
//! fresh clone that has no network weights. The aligned basis is rebuilt as `φ T S` from the
//! mesh's own basis, which is deterministic for a given mesh.

use std::path::{Path, PathBuf};

use faer::Mat;

use super::orient::Similarity;
use super::{AlignRecipe, Alignment};
use crate::spectrum::Eigenbasis;
use crate::util::tensors::{Dtype, TensorError, TensorFile, TensorWriter};

/// The stored parts of an [`Alignment`].
#[derive(Clone, Debug)]
pub struct CachedAlignment {
    /// Fingerprint of the welded, normalized mesh it belongs to.
    pub fingerprint: String,
    /// What made the descriptors (`ulrssm:smal.pth`, `wks`).
    pub descriptor: String,
    pub t: Mat<f64>,
    pub signs: Vec<f64>,
    pub shape_feature: Mat<f64>,
    pub orientation: Similarity,
    pub condition_number: f64,
    pub symmetry_flip: bool,
    pub descriptor_similarity: Option<f64>,
    /// The alignment recipe it was made with (`alignment` metadata; [`AlignRecipe::LEGACY`]
    /// when absent): a model uses it only for its own recipe.
    pub recipe: AlignRecipe,
}

/// The format tag in the metadata.
const FORMAT: &str = "spectralflow-alignment-1";

/// A cache file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {what}")]
pub struct CacheError {
    pub path: PathBuf,
    pub what: String,
}

impl From<TensorError> for CacheError {
    fn from(e: TensorError) -> Self {
        CacheError {
            path: e.path().to_path_buf(),
            what: e.what(),
        }
    }
}

impl CachedAlignment {
    pub fn of(
        al: &Alignment,
        fingerprint: &str,
        descriptor: &str,
        recipe: AlignRecipe,
    ) -> CachedAlignment {
        CachedAlignment {
            fingerprint: fingerprint.into(),
            descriptor: descriptor.into(),
            t: al.t.clone(),
            signs: al.signs.clone(),
            shape_feature: al.shape_feature.clone(),
            orientation: al.orientation,
            condition_number: al.condition_number,
            symmetry_flip: al.symmetry_flip,
            descriptor_similarity: al.descriptor_similarity,
            recipe,
        }
    }

    /// The alignment of a mesh whose own basis is `basis` (the mesh this cache was made for).
    pub fn alignment(&self, basis: &Eigenbasis) -> Result<Alignment, String> {
        let k = self.t.nrows();
        if basis.vectors.ncols() < k {
            return Err(format!(
                "the cached alignment has k = {k}, the basis only {} vectors",
                basis.vectors.ncols()
            ));
        }
        let phi = basis.vectors.subcols(0, k);
        let mut aligned = phi * &self.t;
        for (i, &s) in self.signs.iter().enumerate() {
            if s < 0.0 {
                for p in 0..aligned.nrows() {
                    aligned[(p, i)] = -aligned[(p, i)];
                }
            }
        }
        Ok(Alignment {
            p2p: (0..phi.nrows() as u32).collect(),
            t: self.t.clone(),
            condition_number: self.condition_number,
            signs: self.signs.clone(),
            aligned,
            shape_feature: self.shape_feature.clone(),
            symmetry_flip: self.symmetry_flip,
            orientation: self.orientation,
            soft_max_probability: None,
            descriptor_similarity: self.descriptor_similarity,
            seconds_features: 0.0,
            seconds_fmap: 0.0,
        })
    }

    pub fn save(&self, path: &Path) -> Result<(), TensorError> {
        let k = self.t.nrows();
        let o = &self.orientation;
        let orientation: Vec<f64> = (o.rotation.iter().flatten())
            .chain([o.scale].iter())
            .chain(o.translation.iter())
            .copied()
            .collect();
        let similarity = (self.descriptor_similarity)
            .map(|x| x.to_string())
            .unwrap_or_default();
        TensorWriter::new()
            .mat("t", self.t.as_ref())
            .f64("signs", &[k], &self.signs)
            .mat("shape_feature", self.shape_feature.as_ref())
            .f64("orientation", &[13], &orientation)
            .meta("format", FORMAT)
            .meta("fingerprint", self.fingerprint.clone())
            .meta("descriptor", self.descriptor.clone())
            .meta("condition_number", self.condition_number.to_string())
            .meta("symmetry_flip", self.symmetry_flip.to_string())
            .meta("descriptor_similarity", similarity)
            .meta("alignment", self.recipe.to_json())
            .write(path)
    }

    pub fn load(path: &Path) -> Result<CachedAlignment, CacheError> {
        Self::from_file(&TensorFile::open(path)?)
    }

    /// As [`CachedAlignment::load`], from bytes in memory (`path` names them in errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<CachedAlignment, CacheError> {
        Self::from_file(&TensorFile::from_bytes(path, bytes)?)
    }

    fn from_file(file: &TensorFile) -> Result<CachedAlignment, CacheError> {
        let err = |what: String| CacheError::from(file.error(what));
        file.check_format(FORMAT)?;
        let get = |name: &str, rank: usize| -> Result<(Vec<usize>, Vec<f64>), CacheError> {
            let t = file.tensor_of_rank(name, rank, &[Dtype::F64, Dtype::F32], "")?;
            Ok((t.shape, t.data))
        };
        let (ts, tv) = get("t", 2)?;
        let (ss, sv) = get("signs", 1)?;
        let (fs, fv) = get("shape_feature", 2)?;
        let (os, ov) = get("orientation", 1)?;
        let k = ts[0];
        if ts[1] != k || ss[0] != k || fs[0] != k || os[0] != 13 {
            return Err(err(format!("shapes t {ts:?}, signs {ss:?}, shape_feature {fs:?}, orientation {os:?}: expected [k, k], [k], [k, C], [13]")));
        }
        let md = file.metadata();
        let recipe = match md.get("alignment") {
            None => AlignRecipe::LEGACY,
            Some(s) => AlignRecipe::from_json(s).map_err(err)?,
        };
        let orientation = Similarity {
            rotation: [
                [ov[0], ov[1], ov[2]],
                [ov[3], ov[4], ov[5]],
                [ov[6], ov[7], ov[8]],
            ],
            scale: ov[9],
            translation: [ov[10], ov[11], ov[12]],
            rms: 0.0,
        };
        Ok(CachedAlignment {
            fingerprint: md.get("fingerprint").cloned().unwrap_or_default(),
            descriptor: md.get("descriptor").cloned().unwrap_or_default(),
            t: Mat::from_fn(k, k, |i, j| tv[i * k + j]),
            signs: sv,
            shape_feature: Mat::from_fn(k, fs[1], |i, j| fv[i * fs[1] + j]),
            orientation,
            condition_number: md
                .get("condition_number")
                .and_then(|s| s.parse().ok())
                .unwrap_or(f64::NAN),
            symmetry_flip: md
                .get("symmetry_flip")
                .map(|s| s == "true")
                .unwrap_or(false),
            descriptor_similarity: md.get("descriptor_similarity").and_then(|s| s.parse().ok()),
            recipe,
        })
    }
}
