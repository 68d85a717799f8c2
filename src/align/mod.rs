//! Alignment of a shape's eigenbasis to a reference template (paper §3.1): correspondences
//! from descriptors, the functional map `T`, the sign correction `S` of Eq. (1), the aligned
//! basis `φ̃ = φ T S`, the shape feature `f` (Eq. 8–9), and the rigid orientation of the shape
//! relative to the template.
//!
//! **Stages.**
//! 1. Descriptors on both shapes ([`features`]): the pretrained ULRSSM network
//!    ([`Descriptor::Network`], `smal.pth` for animals), or the axiomatic WKS
//!    ([`Descriptor::Wks`]).
//! 2. An initial point map input → template: nearest neighbours in L2-normalized feature space
//!    (network), or the least-squares functional map of WKS descriptors with Laplacian
//!    commutativity (fallback).
//! 3. The left/right **symmetry flip**: the map and its composition with the template's mirror
//!    map are both fitted by a proper similarity transform; the one that fits worse is the
//!    mirrored solution (an orientation-reversing map cannot be fitted by a rotation). Intrinsic
//!    descriptors cannot tell the two apart; the extrinsic geometry can.
//! 4. **ZoomOut** on the feature operators' eigenbases (30 → 100 by 5), the refined point map.
//! 5. **Orientation**: the mass-weighted similarity (rotation, scale, translation) from the
//!    input's normalized frame to the template's, fitted on the refined map robustly
//!    ([`orient::fit_similarity_robust`]: trimmed, scale from the inliers' radii).
//! 6. **`T`** on the pipeline's k-dimensional bases ([`crate::spectrum`]). We read the paper's
//!    functional map as the one that carries template functions to the input,
//!    `T = φ⁺ Π φ_ref` (k × k, `φ⁺ = φᵀM`), with `Π` (n × n_ref) row-stochastic: each input
//!    vertex's distribution over template vertices. Then `φ̃ = φ T` is exactly the template's
//!    basis pulled back to the input and projected on its span, as Fig. 3 shows. (The paper
//!    writes `T ≈ φ_ref⁺ Π φ` with `Π` n_ref × n; that matrix is the adjoint of ours, and
//!    `φ T` with it would mix the indices.) `Π` is either the soft map
//!    `softmax_rows(cos-sim / τ)`, τ = 0.07, streamed in row blocks under a memory budget
//!    ([`Transfer::Soft`]), or the refined point map as a one-hot `Π` ([`Transfer::PointMap`],
//!    the default: it measured better, docs/method.md "Basis alignment").
//!    With [`BasisTransform::Orthogonal`], `T` is replaced by its nearest orthogonal matrix
//!    (the polar factor), so that `φ̃` stays M-orthonormal where the map is poor.
//! 7. **`S`** (Eq. 1): `s_i = sign Σ_p m_p φ̃_i(p) φ_ref,i(q_p)` over the matched pairs `(p, q_p)`
//!    of the refined map, mass-weighted so the score does not depend on the resolution.
//! 8. **`f`** (Eq. 8–9): `f = φ̃ᵀ M F = Sᵀ Tᵀ (φᵀ M F)` (k × D). Eq. 8 must be read with the
//!    *unaligned* φ for Eq. 9 to hold; both then give the projection of the features on the
//!    aligned basis.

pub mod cache;
pub mod checkpoint;
pub mod features;
pub mod fmap;
pub mod geodesic;
pub mod orient;
pub mod proxy;
pub mod stored_side;

use std::time::Instant;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};

use crate::laplacian::{LaplacianOptions, Operators};
use crate::mesh::Mesh;
use crate::spectrum::{eigenbasis, EigenOptions, Eigenbasis, SpectrumError};
use features::ulrssm::UlrssmNet;
use features::wks::wks;
use features::{FeatureError, FeatureGeometry};
use orient::{fit_similarity_robust, mirror_symmetry, resolve_mirror, Mirror, Similarity};

/// Where the correspondences come from.
#[derive(Clone, Debug)]
pub enum Descriptor {
    /// The pretrained ULRSSM feature network.
    Network(Box<UlrssmNet>),
    /// Wave Kernel Signatures with a least-squares functional map (no checkpoint).
    Wks,
}

impl Descriptor {
    pub fn name(&self) -> String {
        match self {
            Descriptor::Network(n) => format!("ulrssm:{}", n.source),
            Descriptor::Wks => "wks".into(),
        }
    }
}

/// What `T` the aligned basis `φ̃ = φ T S` uses ([`DEFAULT_BASIS_TRANSFORM`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BasisTransform {
    /// The estimated functional map itself (paper §3.1). Where the map is poor it is
    /// ill-conditioned (condition number in the thousands for some bodies): `φ̃` then barely
    /// spans some directions, and motion along them is free of the mesh's own geometry.
    FunctionalMap,
    /// Its nearest orthogonal matrix ([`fmap::nearest_orthogonal`]): `φ̃` is M-orthonormal,
    /// spans the input's k lowest eigenfunctions equally, and is the nearest such basis to the
    /// pulled-back template basis.
    Orthogonal,
}

impl BasisTransform {
    /// The name in data-set metadata and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            BasisTransform::FunctionalMap => "fmap",
            BasisTransform::Orthogonal => "orthogonal",
        }
    }

    /// The transform a name stands for (`None`: not a known name).
    pub fn parse(name: &str) -> Option<BasisTransform> {
        match name {
            "fmap" => Some(BasisTransform::FunctionalMap),
            "orthogonal" => Some(BasisTransform::Orthogonal),
            _ => None,
        }
    }
}

/// How `Π` for `T` is made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transfer {
    /// The refined point map (one-hot rows).
    PointMap,
    /// The soft correspondence of the network's features (softmax of cosine similarity / τ).
    Soft,
}

/// Alignment settings.
#[derive(Clone, Debug)]
pub struct AlignOptions {
    /// Basis size of the pipeline (the paper's k = 32).
    pub k: usize,
    /// Softmax temperature of the soft correspondence.
    pub tau: f64,
    /// ZoomOut schedule `(start, end, step)`; `None` keeps the initial map.
    pub zoomout: Option<(usize, usize, usize)>,
    pub transfer: Transfer,
    /// Resolve the left/right mirror ambiguity from the extrinsic geometry.
    pub resolve_symmetry: bool,
    /// Largest block of a dense n × n_ref matrix held at once (bytes).
    pub memory_budget: usize,
    /// Above this many vertices the descriptors, the initial map and ZoomOut run on a
    /// clustered proxy of about this size ([`proxy`]).
    pub descriptor_vertices: usize,
    /// WKS fallback: energies, every `wks_stride`-th kept, spectral size of its functional map,
    /// and the weight of Laplacian commutativity.
    pub wks_energies: usize,
    pub wks_stride: usize,
    pub wks_k: usize,
    pub wks_laplacian_weight: f64,
    /// WKS fallback: weight of orientation preservation (0: off).
    pub wks_orientation_weight: f64,
    /// WKS fallback: weight of commutativity with the descriptors' multiplication operators.
    pub wks_commutativity_weight: f64,
    /// ZoomOut's extrinsic term ([`fmap::zoomout_extrinsic`]): the weight of the vertex
    /// positions, carried into the template's frame by a similarity fitted on the initial map,
    /// beside the spectral embedding in its nearest-neighbour searches (0: intrinsic only).
    pub zoomout_extrinsic: f64,
    /// The functional map itself or its nearest orthogonal matrix as `T`
    /// ([`DEFAULT_BASIS_TRANSFORM`]).
    pub basis_transform: BasisTransform,
    /// ZoomOut's steps from [`zoomout_exact_below`](Self::zoomout_exact_below) on, but the last,
    /// on a farthest-point sample of this many input vertices ([`fmap::zoomout_sampled`],
    /// [`DEFAULT_ZOOMOUT_SAMPLES`]; `None`, or a mesh no larger: every step on every vertex).
    pub zoomout_samples: Option<usize>,
    /// With [`zoomout_samples`](Self::zoomout_samples): the steps at `k` below this run on every
    /// vertex ([`DEFAULT_ZOOMOUT_EXACT_BELOW`]).
    pub zoomout_exact_below: usize,
}

impl Default for AlignOptions {
    fn default() -> Self {
        Self {
            k: 32,
            tau: 0.07,
            zoomout: Some((30, 100, 5)),
            transfer: Transfer::PointMap,
            resolve_symmetry: true,
            memory_budget: 256 << 20,
            descriptor_vertices: 10_000,
            wks_energies: 100,
            wks_stride: 5,
            wks_k: 30,
            wks_laplacian_weight: 1e-2,
            wks_orientation_weight: 0.1,
            wks_commutativity_weight: 0.01,
            zoomout_extrinsic: DEFAULT_ZOOMOUT_EXTRINSIC,
            basis_transform: DEFAULT_BASIS_TRANSFORM,
            zoomout_samples: Some(DEFAULT_ZOOMOUT_SAMPLES),
            zoomout_exact_below: DEFAULT_ZOOMOUT_EXACT_BELOW,
        }
    }
}

/// Errors of the alignment.
#[derive(Debug, thiserror::Error)]
pub enum AlignError {
    #[error("{which}: {source}")]
    Features {
        which: &'static str,
        source: FeatureError,
    },
    #[error("{which}: {source}")]
    Spectrum {
        which: &'static str,
        source: SpectrumError,
    },
    #[error("{which}: the basis has {have} functions, k = {k} were asked for")]
    BasisSize {
        which: &'static str,
        have: usize,
        k: usize,
    },
    #[error("the functional map's SVD failed or it holds a non-finite value: no orthogonal T")]
    Transform,
    #[error("stored alignment: {0}")]
    Cached(String),
}

/// One shape's descriptor side: the network's operators and its per-vertex descriptors.
#[derive(Clone, Debug)]
pub struct DescriptorSide {
    pub geometry: FeatureGeometry,
    /// Raw descriptors (n × D): network features or WKS.
    pub features: Mat<f64>,
    pub seconds: f64,
}

impl DescriptorSide {
    /// Operators and descriptors of a welded, normalized mesh.
    pub fn new(
        mesh: &Mesh,
        descriptor: &Descriptor,
        opts: &AlignOptions,
        which: &'static str,
    ) -> Result<DescriptorSide, AlignError> {
        let t = Instant::now();
        let geometry = FeatureGeometry::new(&mesh.vertices, &mesh.faces)
            .map_err(|source| AlignError::Features { which, source })?;
        let features = match descriptor {
            Descriptor::Network(net) => net.forward(&geometry),
            Descriptor::Wks => {
                let all = wks(
                    &geometry.evals,
                    geometry.evecs.as_ref(),
                    &geometry.mass,
                    opts.wks_energies,
                );
                let keep: Vec<usize> = (0..opts.wks_energies)
                    .step_by(opts.wks_stride.max(1))
                    .collect();
                Mat::from_fn(all.nrows(), keep.len(), |i, j| all[(i, keep[j])])
            }
        };
        Ok(DescriptorSide {
            geometry,
            features,
            seconds: t.elapsed().as_secs_f64(),
        })
    }
}

/// The reference template, prepared once for many alignments.
#[derive(Clone, Debug)]
pub struct Template {
    pub mesh: Mesh,
    pub ops: Operators,
    pub basis: Eigenbasis,
    pub side: DescriptorSide,
    pub mirror: Mirror,
}

impl Template {
    /// Prepares a template from its welded mesh, its pipeline operators and k-basis (built the
    /// same way as the inputs' are): its descriptors and its mirror symmetry.
    pub fn new(
        mesh: Mesh,
        ops: Operators,
        basis: Eigenbasis,
        descriptor: &Descriptor,
        opts: &AlignOptions,
    ) -> Result<Template, AlignError> {
        let side = DescriptorSide::new(&mesh, descriptor, opts, "template")?;
        Ok(Self::with_side(mesh, ops, basis, side))
    }

    /// A template from its parts, its descriptor side given: the mirror symmetry found.
    fn with_side(mesh: Mesh, ops: Operators, basis: Eigenbasis, side: DescriptorSide) -> Template {
        let mirror = mirror_symmetry(&mesh.vertices, &ops.mass);
        Template {
            mesh,
            ops,
            basis,
            side,
            mirror,
        }
    }

    /// As [`new`](Self::new), building the operators and basis with the default settings.
    pub fn build(
        mesh: Mesh,
        descriptor: &Descriptor,
        opts: &AlignOptions,
    ) -> Result<Template, AlignError> {
        let (ops, basis) = Self::operators(&mesh, opts)?;
        Self::new(mesh, ops, basis, descriptor, opts)
    }

    /// As [`build`](Self::build), with its descriptor side given instead of computed: a stored
    /// one ([`stored_side`]), made from this mesh under the descriptor it will be used with.
    pub fn build_with_side(
        mesh: Mesh,
        side: DescriptorSide,
        opts: &AlignOptions,
    ) -> Result<Template, AlignError> {
        let (ops, basis) = Self::operators(&mesh, opts)?;
        Ok(Self::with_side(mesh, ops, basis, side))
    }

    /// The pipeline's operators and k-basis of a template, with the default settings.
    fn operators(mesh: &Mesh, opts: &AlignOptions) -> Result<(Operators, Eigenbasis), AlignError> {
        let ops = Operators::build(mesh, &LaplacianOptions::default());
        let eo = EigenOptions::smooth(opts.k, &mesh.vertices);
        let basis =
            eigenbasis(&ops.laplacian, &ops.mass, &eo).map_err(|source| AlignError::Spectrum {
                which: "template",
                source,
            })?;
        Ok((ops, basis))
    }
}

/// The default [`AlignOptions::zoomout_samples`]: 2,000 input vertices, for the ZoomOut steps
/// at `k ≥` [`DEFAULT_ZOOMOUT_EXACT_BELOW`] but the last (docs/method.md "ZoomOut on a sample").
/// Smaller meshes (the Quaternius animals, about 1,000 vertices each) get the exact ZoomOut; a
/// larger training mesh of the shipped model (the 8,431-vertex Sumner horse) now aligns within
/// `T` 0.019 of how its training data was aligned.
pub const DEFAULT_ZOOMOUT_SAMPLES: usize = 2_000;

/// The default [`AlignOptions::zoomout_exact_below`]: the steps at `k` = 30 … 65 run on every
/// vertex, 70 … 95 on the sample, 100 on every vertex again. Sampling from the first step was
/// as accurate on the benchmarks with a ground truth, but against the crude procedural template,
/// where many maps fit about as well, it settled on another: for the Sumner horse 44% of the map
/// and `T` by up to 0.93 changed, and the shipped model's walk drawn from it needed the
/// restoration's strong setting (isometry before it 1.22 against 0.043). With the first eight
/// steps exact, `T` moves by 0.019 and the walk measures as the exact one's (0.045 and 0.0135
/// against 0.044 and 0.0138) — at about half of ZoomOut's cost (the sampled steps are the
/// costly ones: a search costs ∝ k).
pub const DEFAULT_ZOOMOUT_EXACT_BELOW: usize = 70;

/// ZoomOut's default extrinsic weight ([`AlignOptions::zoomout_extrinsic`]): 0.5, the alignment
/// of the shipped model's data (a model records its recipe, [`AlignRecipe`], and meshes are
/// aligned for it with that, whatever the default). 0.5 puts 94–100% of every Quaternius
/// animal's vertices away from its middle on the right front/back half of the template
/// (intrinsic: 70% for the Wolf, 74% the Fox, 84% the Bull) and brings the dog-like animals'
/// rest coefficients 4–7× closer together (docs/method.md "Basis alignment", "ZoomOut with an extrinsic
/// term").
pub const DEFAULT_ZOOMOUT_EXTRINSIC: f64 = 0.5;

/// The alignment choices that change a mesh's aligned coefficients: what a data set is built
/// with, hence what a model trained on it expects of every mesh it animates, and what a stored
/// alignment was made with. Data sets, models and stored alignments carry it in their metadata
/// (`alignment`), so each mesh is aligned as its model's training data was.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlignRecipe {
    /// [`AlignOptions::zoomout_extrinsic`].
    pub zoomout_extrinsic: f64,
    /// [`AlignOptions::basis_transform`].
    pub basis_transform: BasisTransform,
}

impl AlignRecipe {
    /// What files without a recipe were made with (before 2026-12-22): intrinsic ZoomOut, the
    /// functional map itself.
    pub const LEGACY: AlignRecipe = AlignRecipe {
        zoomout_extrinsic: 0.0,
        basis_transform: BasisTransform::FunctionalMap,
    };

    /// The recipe `opts` align with.
    pub fn of(opts: &AlignOptions) -> AlignRecipe {
        AlignRecipe {
            zoomout_extrinsic: opts.zoomout_extrinsic,
            basis_transform: opts.basis_transform,
        }
    }

    /// `opts` with this recipe.
    pub fn apply(self, opts: &mut AlignOptions) {
        opts.zoomout_extrinsic = self.zoomout_extrinsic;
        opts.basis_transform = self.basis_transform;
    }

    /// The metadata form: `{"basis_transform":"orthogonal","zoomout_extrinsic":0.5}`.
    pub fn to_json(self) -> String {
        serde_json::json!({ "zoomout_extrinsic": self.zoomout_extrinsic, "basis_transform": self.basis_transform.name() }).to_string()
    }

    /// Reads [`AlignRecipe::to_json`]'s form; the error says what is wrong.
    pub fn from_json(s: &str) -> Result<AlignRecipe, String> {
        let v: serde_json::Value =
            serde_json::from_str(s).map_err(|e| format!("bad `alignment` {s:?}: {e}"))?;
        let zoomout_extrinsic = v["zoomout_extrinsic"]
            .as_f64()
            .filter(|w| w.is_finite() && *w >= 0.0)
            .ok_or_else(|| {
                format!("bad `alignment` {s:?}: `zoomout_extrinsic` must be a weight ≥ 0")
            })?;
        let basis_transform = v["basis_transform"]
            .as_str()
            .and_then(BasisTransform::parse)
            .ok_or_else(|| {
                format!("bad `alignment` {s:?}: `basis_transform` must be `fmap` or `orthogonal`")
            })?;
        Ok(AlignRecipe {
            zoomout_extrinsic,
            basis_transform,
        })
    }

    /// For messages: `ZoomOut extrinsic weight 0.5, orthogonal T`.
    pub fn describe(self) -> String {
        format!(
            "ZoomOut extrinsic weight {}, {} T",
            self.zoomout_extrinsic,
            self.basis_transform.name()
        )
    }
}

/// The default [`AlignOptions::basis_transform`]: the orthogonal one, the alignment of the
/// shipped model's data. With the extrinsic map the functional map of some bodies is
/// ill-conditioned (the Khronos Fox 1,030, the Donkey 1,935, the morph Parrot 1.4e6), and a
/// model trained on it drew motions that the restoration then bent along the directions such a
/// basis barely spans (docs/method.md "The orthogonal basis transform").
pub const DEFAULT_BASIS_TRANSFORM: BasisTransform = BasisTransform::Orthogonal;

/// The result of aligning one shape to the template.
#[derive(Clone, Debug)]
pub struct Alignment {
    /// For every welded input vertex, its matched welded template vertex.
    pub p2p: Vec<u32>,
    /// The `T` (k × k) of `φ̃ = φ T S`: the functional map carrying template functions to the
    /// input, or its nearest orthogonal matrix ([`AlignOptions::basis_transform`]).
    pub t: Mat<f64>,
    /// `σ_max / σ_min` of the estimated functional map (before any orthogonalization).
    pub condition_number: f64,
    /// The diagonal of `S` (±1).
    pub signs: Vec<f64>,
    /// The aligned basis `φ̃ = φ T S` (n × k).
    pub aligned: Mat<f64>,
    /// The shape feature `f = φ̃ᵀ M F` (k × D).
    pub shape_feature: Mat<f64>,
    /// Whether the initial map was the mirrored solution and was flipped.
    pub symmetry_flip: bool,
    /// Input (normalized frame) → template (normalized frame).
    pub orientation: Similarity,
    /// Mean row maximum of the soft correspondence (network path; a check on τ).
    pub soft_max_probability: Option<f64>,
    /// Network path: the mean cosine similarity between each input vertex's descriptor and its
    /// nearest template descriptor — how much the input looks like the template to the network
    /// (the `animate` confidence; measured values in docs/cli.md "Correspondence confidence").
    pub descriptor_similarity: Option<f64>,
    pub seconds_features: f64,
    pub seconds_fmap: f64,
}

impl Alignment {
    pub fn sign_flips(&self) -> usize {
        self.signs.iter().filter(|&&s| s < 0.0).count()
    }
}

/// Aligns `mesh` (with its pipeline operators and k-basis) to `template`.
pub fn align(
    mesh: &Mesh,
    ops: &Operators,
    basis: &Eigenbasis,
    template: &Template,
    descriptor: &Descriptor,
    opts: &AlignOptions,
) -> Result<Alignment, AlignError> {
    let k = opts.k;
    for (which, b) in [("input", basis), ("template", &template.basis)] {
        if b.vectors.ncols() < k {
            return Err(AlignError::BasisSize {
                which,
                have: b.vectors.ncols(),
                k,
            });
        }
    }
    // Large meshes: descriptors and the map on a clustered proxy, carried back per cluster.
    let proxy = (mesh.vertex_count() > opts.descriptor_vertices)
        .then(|| proxy::cluster(mesh, &ops.mass, opts.descriptor_vertices));
    let (side_mesh, side_mass) = match &proxy {
        Some(p) => (&p.mesh, &p.mass),
        None => (mesh, &ops.mass),
    };
    let side = DescriptorSide::new(side_mesh, descriptor, opts, "input")?;
    let seconds_features = side.seconds + template.side.seconds;
    let t0 = Instant::now();
    let budget = opts.memory_budget;
    let (gy, gx) = (&side.geometry, &template.side.geometry);
    let kmax = gy.evecs.ncols().min(gx.evecs.ncols());

    // 2. Initial map.
    let (fy, fx) = (
        fmap::normalize_rows(side.features.as_ref()),
        fmap::normalize_rows(template.side.features.as_ref()),
    );
    let mut soft = None;
    let mut descriptor_similarity = None;
    let init: Vec<u32> = match descriptor {
        Descriptor::Network(_) => {
            let nn = fmap::nearest_rows(fy.as_ref(), fx.as_ref(), budget);
            let cos: f64 = nn
                .iter()
                .enumerate()
                .map(|(i, &j)| {
                    (0..fy.ncols())
                        .map(|c| fy[(i, c)] * fx[(j as usize, c)])
                        .sum::<f64>()
                })
                .sum();
            descriptor_similarity = Some(cos / nn.len().max(1) as f64);
            nn
        }
        Descriptor::Wks => {
            let kw = opts.wks_k.min(kmax);
            let proj = |g: &FeatureGeometry, d: MatRef<'_, f64>| {
                let md = Mat::from_fn(d.nrows(), d.ncols(), |i, j| g.mass[i] * d[(i, j)]);
                g.evecs.subcols(0, kw).transpose() * md.as_ref()
            };
            let a = proj(gx, template.side.features.as_ref());
            let b = proj(gy, side.features.as_ref());
            let column = |d: &Mat<f64>, j: usize| d.col(j).iter().cloned().collect::<Vec<f64>>();
            let mut commuting = Vec::new();
            let (dx, dy) = (&template.side.features, &side.features);
            let (px, py) = (gx.positions(), gy.positions());
            for j in 0..dx.ncols() {
                let (fx, fy) = (column(dx, j), column(dy, j));
                if opts.wks_orientation_weight > 0.0 {
                    let ox =
                        fmap::orientation_operator(&px, &gx.faces, &fx, gx.evecs.subcols(0, kw));
                    let oy =
                        fmap::orientation_operator(&py, &gy.faces, &fy, gy.evecs.subcols(0, kw));
                    commuting.push((ox, oy, opts.wks_orientation_weight));
                }
                if opts.wks_commutativity_weight > 0.0 {
                    let ox = fmap::multiplication_operator(&fx, &gx.mass, gx.evecs.subcols(0, kw));
                    let oy = fmap::multiplication_operator(&fy, &gy.mass, gy.evecs.subcols(0, kw));
                    commuting.push((ox, oy, opts.wks_commutativity_weight));
                }
            }
            let c = fmap::lsq_fmap_commuting(
                a.as_ref(),
                b.as_ref(),
                &gx.evals[..kw],
                &gy.evals[..kw],
                opts.wks_laplacian_weight,
                &commuting,
            );
            fmap::fmap_to_p2p(
                c.as_ref(),
                gy.evecs.subcols(0, kw),
                gx.evecs.subcols(0, kw),
                budget,
            )
        }
    };

    // 3. Mirror ambiguity, decided on the initial map.
    let (mut map, symmetry_flip) = if opts.resolve_symmetry {
        resolve_mirror(
            &side_mesh.vertices,
            side_mass,
            init,
            &template.mesh.vertices,
            &template.mirror,
        )
    } else {
        (init, false)
    };

    // 4. ZoomOut: exact, or (a large input) its later steps on a sample.
    if let Some((k0, k1, step)) = opts.zoomout {
        let (k0, k1) = (k0.min(kmax), k1.min(kmax));
        // The input carried into the template's frame by the initial map's similarity.
        let pos_y: Vec<[f64; 3]> = if opts.zoomout_extrinsic > 0.0 {
            let dst: Vec<[f64; 3]> = map
                .iter()
                .map(|&j| template.mesh.vertices[j as usize])
                .collect();
            let sim = fit_similarity_robust(&side_mesh.vertices, &dst, side_mass);
            side_mesh.vertices.iter().map(|&p| sim.apply(p)).collect()
        } else {
            Vec::new()
        };
        let ext = (opts.zoomout_extrinsic > 0.0).then(|| fmap::Extrinsic {
            pos_y: &pos_y,
            pos_x: &template.mesh.vertices,
            weight: opts.zoomout_extrinsic,
        });
        let sample = (opts.zoomout_samples)
            .filter(|&m| m < side_mesh.vertex_count())
            .map(|m| fmap::farthest_point_sample(&side_mesh.vertices, m));
        let (phi_y, phi_x) = (gy.evecs.as_ref(), gx.evecs.as_ref());
        let schedule = fmap::Schedule {
            k_start: k0,
            k_end: k1,
            step,
        };
        map = match &sample {
            Some(s) => fmap::zoomout_sampled(
                &map,
                s,
                opts.zoomout_exact_below,
                phi_y,
                &gy.mass,
                phi_x,
                schedule,
                budget,
                ext,
            ),
            None => fmap::zoomout_with(&map, phi_y, &gy.mass, phi_x, schedule, budget, ext),
        };
    }

    // The map of every full-resolution vertex.
    if let Some(p) = &proxy {
        map = p.of_vertex.iter().map(|&c| map[c as usize]).collect();
    }

    // 5. Orientation, robust to the map's wrong part.
    let orientation = {
        let dst: Vec<[f64; 3]> = map
            .iter()
            .map(|&j| template.mesh.vertices[j as usize])
            .collect();
        fit_similarity_robust(&mesh.vertices, &dst, &ops.mass)
    };

    // 6. T on the pipeline's k-bases.
    let (phi, phi_ref) = (
        basis.vectors.subcols(0, k),
        template.basis.vectors.subcols(0, k),
    );
    // (The soft transfer needs per-vertex descriptors: with a proxy it falls back to the map.)
    let use_soft = opts.transfer == Transfer::Soft
        && matches!(descriptor, Descriptor::Network(_))
        && !symmetry_flip
        && proxy.is_none();
    let t = if use_soft {
        let (c, maxprob, _) = fmap::soft_fmap(
            fy.as_ref(),
            fx.as_ref(),
            opts.tau,
            phi,
            &ops.mass,
            phi_ref,
            budget,
        );
        soft = Some(maxprob.iter().sum::<f64>() / maxprob.len() as f64);
        c
    } else {
        fmap::p2p_to_fmap(&map, phi, &ops.mass, phi_ref)
    };
    let sv = t
        .as_ref()
        .singular_values()
        .map(|s| s.to_vec())
        .unwrap_or_default();
    let condition_number = match (
        sv.iter().cloned().fold(0.0, f64::max),
        sv.iter().cloned().fold(f64::INFINITY, f64::min),
    ) {
        (hi, lo) if lo > 0.0 => hi / lo,
        _ => f64::INFINITY,
    };
    let t = match opts.basis_transform {
        BasisTransform::FunctionalMap => t,
        BasisTransform::Orthogonal => {
            fmap::nearest_orthogonal(t.as_ref()).ok_or(AlignError::Transform)?
        }
    };
    let mut aligned = Mat::<f64>::zeros(phi.nrows(), k);
    matmul(
        aligned.as_mut(),
        Accum::Replace,
        phi,
        t.as_ref(),
        1.0,
        Par::rayon(0),
    );

    // 7. Sign correction, Eq. (1).
    let signs: Vec<f64> = (0..k)
        .map(|i| {
            let s: f64 = (0..phi.nrows())
                .map(|p| ops.mass[p] * aligned[(p, i)] * phi_ref[(map[p] as usize, i)])
                .sum();
            if s < 0.0 {
                -1.0
            } else {
                1.0
            }
        })
        .collect();
    for (i, &s) in signs.iter().enumerate() {
        if s < 0.0 {
            for p in 0..aligned.nrows() {
                aligned[(p, i)] = -aligned[(p, i)];
            }
        }
    }

    // 8. Shape feature f = φ̃ᵀ M F.
    // With a proxy, F is constant per cluster: f = (Σ_{i∈c} m_i φ̃_i)ᵀ F_c, never n × D.
    let mut shape_feature = Mat::<f64>::zeros(k, side.features.ncols());
    match &proxy {
        None => {
            let mf = Mat::from_fn(side.features.nrows(), side.features.ncols(), |i, j| {
                ops.mass[i] * side.features[(i, j)]
            });
            matmul(
                shape_feature.as_mut(),
                Accum::Replace,
                aligned.transpose(),
                mf.as_ref(),
                1.0,
                Par::rayon(0),
            );
        }
        Some(p) => {
            let mut acc = Mat::<f64>::zeros(side.features.nrows(), k);
            for (i, &c) in p.of_vertex.iter().enumerate() {
                for a in 0..k {
                    acc[(c as usize, a)] += ops.mass[i] * aligned[(i, a)];
                }
            }
            matmul(
                shape_feature.as_mut(),
                Accum::Replace,
                acc.transpose(),
                side.features.as_ref(),
                1.0,
                Par::rayon(0),
            );
        }
    }

    Ok(Alignment {
        p2p: map,
        t,
        condition_number,
        signs,
        aligned,
        shape_feature,
        symmetry_flip,
        orientation,
        soft_max_probability: soft,
        descriptor_similarity,
        seconds_features,
        seconds_fmap: t0.elapsed().as_secs_f64(),
    })
}

/// Weighted Pearson correlation of two functions on the same vertices.
pub fn correlation(a: &[f64], b: &[f64], w: &[f64]) -> f64 {
    let ws: f64 = w.iter().sum::<f64>().max(1e-300);
    let ma = a.iter().zip(w).map(|(x, m)| x * m).sum::<f64>() / ws;
    let mb = b.iter().zip(w).map(|(x, m)| x * m).sum::<f64>() / ws;
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for i in 0..a.len() {
        let (x, y) = (a[i] - ma, b[i] - mb);
        ab += w[i] * x * y;
        aa += w[i] * x * x;
        bb += w[i] * y * y;
    }
    ab / (aa * bb).sqrt().max(1e-300)
}
