//! A stored alignment: what [`align`](super::align) found for one mesh (the functional map `T`,
//! the signs `S`, the shape feature `f`, the orientation), keyed by the mesh's fingerprint, so
//! the same mesh can be animated again without the correspondence network. The project ships
//! one for its own procedural template (`assets/template-alignment.safetensors`, made by
//! `make-assets` with the ULRSSM network): that is how the README's main command runs on a
//! fresh clone that has no network weights. The aligned basis is rebuilt as `φ T S` from the
//! mesh's own basis, which is deterministic for a given mesh.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use faer::Mat;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use super::orient::Similarity;
use super::{AlignRecipe, Alignment};
use crate::denoiser::weights::decode;
use crate::spectrum::Eigenbasis;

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

/// A cache file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {what}")]
pub struct CacheError {
    pub path: PathBuf,
    pub what: String,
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

    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let k = self.t.nrows();
        let c = self.shape_feature.ncols();
        let row_major = |m: &Mat<f64>| -> Vec<u8> {
            (0..m.nrows())
                .flat_map(|i| (0..m.ncols()).map(move |j| (i, j)))
                .flat_map(|(i, j)| m[(i, j)].to_le_bytes())
                .collect()
        };
        let (tb, fb) = (row_major(&self.t), row_major(&self.shape_feature));
        let sb: Vec<u8> = self.signs.iter().flat_map(|x| x.to_le_bytes()).collect();
        let o = &self.orientation;
        let ob: Vec<u8> = o
            .rotation
            .iter()
            .flatten()
            .chain([o.scale].iter())
            .chain(o.translation.iter())
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let tensors = vec![
            ("t", TensorView::new(Dtype::F64, vec![k, k], &tb).unwrap()),
            ("signs", TensorView::new(Dtype::F64, vec![k], &sb).unwrap()),
            (
                "shape_feature",
                TensorView::new(Dtype::F64, vec![k, c], &fb).unwrap(),
            ),
            (
                "orientation",
                TensorView::new(Dtype::F64, vec![13], &ob).unwrap(),
            ),
        ];
        let meta: HashMap<String, String> = [
            ("format", "spectralflow-alignment-1".to_string()),
            ("fingerprint", self.fingerprint.clone()),
            ("descriptor", self.descriptor.clone()),
            ("condition_number", self.condition_number.to_string()),
            ("symmetry_flip", self.symmetry_flip.to_string()),
            (
                "descriptor_similarity",
                self.descriptor_similarity
                    .map(|x| x.to_string())
                    .unwrap_or_default(),
            ),
            ("alignment", self.recipe.to_json()),
        ]
        .into_iter()
        .map(|(a, b)| (a.to_string(), b))
        .collect();
        let bytes =
            safetensors::tensor::serialize(tensors, Some(meta)).map_err(std::io::Error::other)?;
        crate::util::write::write_atomic(path, |w| w.write_all(&bytes))
    }

    pub fn load(path: &Path) -> Result<CachedAlignment, CacheError> {
        let bytes = std::fs::read(path).map_err(|e| CacheError {
            path: path.to_path_buf(),
            what: e.to_string(),
        })?;
        Self::from_bytes(&bytes, path)
    }

    /// As [`CachedAlignment::load`], from bytes in memory (`path` names them in errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<CachedAlignment, CacheError> {
        let err = |what: String| CacheError {
            path: path.to_path_buf(),
            what,
        };
        let (_, meta) = SafeTensors::read_metadata(bytes)
            .map_err(|e| err(format!("not a safetensors file ({e})")))?;
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| err(format!("not a safetensors file ({e})")))?;
        let md = meta.metadata().clone().unwrap_or_default();
        if md.get("format").map(String::as_str) != Some("spectralflow-alignment-1") {
            return Err(err(
                "metadata `format` must be `spectralflow-alignment-1`".into()
            ));
        }
        let get = |name: &str, rank: usize| -> Result<(Vec<usize>, Vec<f64>), CacheError> {
            let t = st
                .tensor(name)
                .map_err(|_| err(format!("tensor `{name}` is missing")))?;
            let v = decode(&t).ok_or_else(|| {
                err(format!(
                    "tensor `{name}`: dtype {:?}, expected a float",
                    t.dtype()
                ))
            })?;
            if t.shape().len() != rank || v.iter().any(|x| !x.is_finite()) {
                return Err(err(format!(
                    "tensor `{name}`: shape {:?}, expected rank {rank} and finite values",
                    t.shape()
                )));
            }
            Ok((t.shape().to_vec(), v))
        };
        let (ts, tv) = get("t", 2)?;
        let (ss, sv) = get("signs", 1)?;
        let (fs, fv) = get("shape_feature", 2)?;
        let (os, ov) = get("orientation", 1)?;
        let k = ts[0];
        if ts[1] != k || ss[0] != k || fs[0] != k || os[0] != 13 {
            return Err(err(format!("shapes t {ts:?}, signs {ss:?}, shape_feature {fs:?}, orientation {os:?}: expected [k, k], [k], [k, C], [13]")));
        }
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
