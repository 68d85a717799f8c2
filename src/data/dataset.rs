//! The spectral dataset builder (paper §3.2, A.7): action-labelled sequences turned into aligned
//! spectral offsets `ΔC_t = C_t − C*`, cut into windows of T frames.
//!
//! **Per identity** (a glTF file, an OBJ-sequence folder, an `.anime` file): the rest mesh (the
//! glTF bind pose; the first frame otherwise) is welded and normalized, its k-basis computed and
//! aligned to the template ([`crate::align`]); every frame is welded with the same map, moved
//! into the template's frame by the alignment's similarity (so all species share one frame and
//! scale), and reconstructed in the aligned basis by Eq. (3) ([`Reconstructor`]). `C*` is the
//! rest mesh's coefficients, `f` the alignment's shape feature.
//!
//! **Windows** of `T` frames (default 25): a clip of `F ≥ T` frames gives windows starting every
//! `stride` frames (default ⌈T/2⌉) plus one ending at its last frame; a shorter clip is looped
//! when its action is cyclic (idle, walk, run, swim, fly, eat; a last frame equal to the first
//! is dropped first), else resampled to `T` frames by linear interpolation in time.
//!
//! **Normalization** (A.7): the per-entry mean and standard deviation of `ΔC` over all training
//! windows, stored with the data (the windows themselves are stored raw).
//!
//! **Split**: whole species are held out for validation (`holdout`), never random windows of an
//! animal that is also in training.

use std::path::{Path, PathBuf};
use std::time::Instant;

use faer::Mat;

use super::actions::Vocabulary;
use super::gltf_anim::{AnimatedGltf, SkeletonScale};
use super::{anime, gltf_sequences, identity_of, read_obj_sequence, Sequence};
use crate::align::{align, AlignError, AlignOptions, Alignment, Descriptor, Template};
use crate::laplacian::{LaplacianOptions, Operators};
use crate::mesh::load_raw;
use crate::mesh::{Mesh, MeshError, WeldOptions};
use crate::reconstruct::{ReconstructError, Reconstructor, SmoothnessTerm};
use crate::spectrum::{eigenbasis, EigenOptions, Eigenbasis, SpectrumError};
use crate::util::tensors::{TensorError, TensorWriter};

/// Errors of the builder; each names its source.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("{path}: {source}")]
    Spectrum {
        path: PathBuf,
        source: SpectrumError,
    },
    #[error("{path}: {source}")]
    Align { path: PathBuf, source: AlignError },
    #[error("{path}: {source}")]
    Reconstruct {
        path: PathBuf,
        source: ReconstructError,
    },
    #[error("{path}: {what}")]
    Source { path: PathBuf, what: String },
}

/// Builder settings.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    pub k: usize,
    /// Window length T.
    pub frames: usize,
    /// Window stride (0: ⌈T/2⌉).
    pub stride: usize,
    /// Sampling rate of glTF clips; the rate recorded for the others.
    pub fps: f64,
    pub lambda_lap: f64,
    pub lambda_l2: f64,
    /// Eq. (3)'s smoothness term. The paper's `‖L φ̃ C‖²` by default: with λ = 1e-3 it keeps
    /// the reconstruction near the projection (on the Fox and the Sumner horse, 0.014–0.019 rms
    /// against 0.033–0.052 with the mass-normalized term, which low-passes much harder).
    pub smoothness: SmoothnessTerm,
    /// Identities (file stems, case-insensitive; a prefix matches) kept for validation; their
    /// augmented identities too.
    pub holdout: Vec<String>,
    /// Identities (file stems, case-insensitive; a prefix matches) left out of the data set
    /// entirely, with their augmented identities (the bipeds, say).
    pub exclude: Vec<String>,
    /// Augmented identities per skinned glTF source ([`SkeletonScale::random`]), and their seed.
    pub augment: usize,
    pub seed: u64,
    /// `(body, rig)` file stems (case-insensitive): the body takes the rig's clips by joint name
    /// ([`AnimatedGltf::with_clips_of`]) instead of the automatic pairing or its own clips. Both
    /// files must be in one source folder.
    pub rigs: Vec<(String, String)>,
    pub align: AlignOptions,
    /// Accept a mesh's eigenbasis that did not converge (`spectrum::EigenOptions::best_effort`).
    pub best_effort: bool,
}

impl Default for BuildOptions {
    fn default() -> Self {
        Self {
            k: 32,
            frames: 25,
            stride: 0,
            fps: 30.0,
            lambda_lap: 1e-3,
            lambda_l2: 1e-3,
            smoothness: SmoothnessTerm::Paper,
            holdout: Vec::new(),
            exclude: Vec::new(),
            augment: 0,
            seed: 0x5eed,
            rigs: Vec::new(),
            align: AlignOptions::default(),
            best_effort: false,
        }
    }
}

/// One identity (shape) of the data set.
#[derive(Clone, Debug)]
pub struct Identity {
    pub name: String,
    pub source: PathBuf,
    pub vertices: usize,
    /// Rest coefficients in the aligned basis (k × 3).
    pub c_star: Mat<f64>,
    /// The shape feature (k × D).
    pub shape_feature: Mat<f64>,
    /// `φ̃ᵀ M φ̃ / Σ M` of the rest mesh: with it, `√(tr(Eᵀ G E))` is the area-weighted RMS
    /// vertex distance of a coefficient difference `E` — vertex errors without the mesh.
    pub gram: Mat<f64>,
    /// Rows `φ̃_i − φ̃_j` of [`EDGE_SAMPLES`] edges `(i, j)` of the rest mesh (evenly spaced in
    /// the sorted edge list; E × k): `edges · C` are those edges' vectors for coefficients `C`,
    /// so a loss on edge lengths (isometry) needs no mesh.
    pub edges: Mat<f64>,
    pub condition_number: f64,
    pub symmetry_flip: bool,
    pub validation: bool,
}

/// Edges per identity in a data set's `edge_basis`.
pub const EDGE_SAMPLES: usize = 768;

/// The edge rows of [`Identity::edges`] for `mesh` in the aligned basis `phi` (n × k):
/// [`EDGE_SAMPLES`] of the unique edges (all of them, repeated cyclically, when there are fewer),
/// sorted by vertex pair and taken at even strides.
pub fn edge_rows(faces: &[[u32; 3]], phi: faer::MatRef<'_, f64>) -> Mat<f64> {
    let mut edges: Vec<(u32, u32)> = faces
        .iter()
        .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
        .map(|(a, b)| (a.min(b), a.max(b)))
        .collect();
    edges.sort_unstable();
    edges.dedup();
    let k = phi.ncols();
    if edges.is_empty() {
        return Mat::zeros(0, k);
    }
    let picked: Vec<(u32, u32)> = (0..EDGE_SAMPLES)
        .map(|i| edges[(i * edges.len() / EDGE_SAMPLES.max(1)) % edges.len()])
        .collect();
    Mat::from_fn(picked.len(), k, |r, c| {
        phi[(picked[r].0 as usize, c)] - phi[(picked[r].1 as usize, c)]
    })
}

/// One built clip.
#[derive(Clone, Debug)]
pub struct ClipReport {
    pub identity: String,
    pub clip: String,
    /// Canonical action, `None` when the vocabulary has no rule for the clip.
    pub action: Option<String>,
    pub frames: usize,
    pub windows: usize,
    /// RMS over frames and vertices of `|φ̃ Ĉ_t − V_t|` (template-frame units: the template
    /// normalized to the unit sphere).
    pub rms_error: f64,
    /// How short clips were completed: `windows`, `looped`, `resampled`.
    pub policy: &'static str,
}

/// A window of T frames.
#[derive(Clone, Debug)]
pub struct Window {
    pub identity: usize,
    pub action: usize,
    pub clip: usize,
    pub start: usize,
    /// ΔC, T × k × 3 row-major.
    pub delta: Vec<f32>,
}

/// The built data set.
#[derive(Clone, Debug)]
pub struct Dataset {
    pub k: usize,
    pub frames: usize,
    pub fps: f64,
    pub labels: Vec<String>,
    pub identities: Vec<Identity>,
    pub clips: Vec<ClipReport>,
    pub windows: Vec<Window>,
    /// Per (k, xyz) entry over the training windows (k × 3 row-major).
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    pub template_fingerprint: String,
    pub features: String,
    /// How its identities were aligned (`alignment` metadata): what a model trained on it
    /// records and `eval` re-aligns them with.
    pub alignment: crate::align::AlignRecipe,
    pub seconds: f64,
    /// What the builder noticed and did on its own: clips borrowed from a rig by joint name,
    /// clip-less bodies left out, bodies that look like bipeds.
    pub notes: Vec<String>,
}

/// Actions whose clips loop: short clips of these are looped to a window (the builder), and
/// their clips may wrap around in training augmentation (`denoiser::train`).
pub const CYCLIC: [&str; 6] = ["idle", "walk", "run", "swim", "fly", "eat"];

/// FNV-1a 64 of a mesh's welded positions and faces: which template a data set belongs to.
pub fn fingerprint(mesh: &Mesh) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    for v in &mesh.vertices {
        for x in v {
            eat(&x.to_le_bytes());
        }
    }
    for f in &mesh.faces {
        for x in f {
            eat(&x.to_le_bytes());
        }
    }
    format!("{h:016x}")
}

/// The rest pose of an identity's sequences.
enum Rest {
    /// The first frame of the first sequence.
    FirstFrame,
    /// File-order positions (a glTF bind pose, possibly of an augmented skeleton).
    Positions(Vec<[f64; 3]>),
}

/// The identities of one source path: each its sequences and rest pose. A skinned glTF gives
/// `augment` more identities, `<stem>~aug<i>`, with randomly scaled skeletons. In a folder, a
/// skinned file with no clips of its own takes the clips of the folder's file whose rig matches
/// its joints best by name (at least [`RIG_MATCH`] of them; [`AnimatedGltf::with_clips_of`]);
/// each such pairing, and each clip-less file left out, is added to `notes`.
fn read_source(
    path: &Path,
    fps: f64,
    augment: usize,
    seed: u64,
    rigs: &[(String, String)],
    notes: &mut Vec<String>,
) -> Result<Vec<(Vec<Sequence>, Rest)>, DatasetError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    let is_gltf = |p: &Path| {
        let n = p
            .file_name()
            .map(|n| n.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        n.ends_with(".glb") || n.ends_with(".gltf")
    };
    if path.is_dir() {
        // A folder of frames is one OBJ sequence; a folder of animation files is expanded.
        let entries: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(|e| DatasetError::Source {
                path: path.to_path_buf(),
                what: e.to_string(),
            })?
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .collect();
        let is_anim = |p: &PathBuf| {
            is_gltf(p)
                || p.file_name()
                    .map(|n| n.to_string_lossy().to_lowercase())
                    .unwrap_or_default()
                    .ends_with(".anime")
        };
        let mut anims: Vec<PathBuf> = entries.iter().filter(|p| is_anim(p)).cloned().collect();
        if !anims.is_empty() {
            anims.sort();
            // The folder's glTF files, opened once: clip donors for the clip-less bodies.
            let mut opened: Vec<(PathBuf, AnimatedGltf)> = Vec::new();
            for a in anims.iter().filter(|a| is_gltf(a)) {
                opened.push((a.clone(), AnimatedGltf::open(a)?));
            }
            let mut out = Vec::new();
            for a in anims {
                let Some(i) = opened.iter().position(|(p, _)| *p == a) else {
                    out.extend(read_source(&a, fps, augment, seed, rigs, notes)?);
                    continue;
                };
                let anim = &opened[i].1;
                let stem = identity_of(&a).to_lowercase();
                let forced = rigs
                    .iter()
                    .find(|(b, _)| b.to_lowercase() == stem)
                    .map(|(_, r)| r.to_lowercase());
                if forced.is_none() && (anim.has_clips() || !anim.is_skinned()) {
                    out.extend(read_gltf(&a, anim.clone(), fps, augment, seed, notes)?);
                    continue;
                }
                let best = match &forced {
                    Some(r) => {
                        let Some((dp, d)) = opened
                            .iter()
                            .find(|(p, _)| identity_of(p).to_lowercase() == *r)
                        else {
                            return Err(DatasetError::Source {
                                path: a.clone(),
                                what: format!(
                                    "--rig {}={r}: no file with the stem `{r}` in {}",
                                    identity_of(&a),
                                    path.display()
                                ),
                            });
                        };
                        if !d.has_clips() {
                            return Err(DatasetError::Source {
                                path: dp.clone(),
                                what: format!(
                                    "--rig {}={r}: the rig file has no clips",
                                    identity_of(&a)
                                ),
                            });
                        }
                        Some((dp, d, 1.0))
                    }
                    None => opened
                        .iter()
                        .filter(|(p, d)| *p != a && d.has_clips())
                        .map(|(p, d)| (p, d, anim.rig_match(d)))
                        .max_by(|x, y| x.2.total_cmp(&y.2)),
                };
                match best {
                    Some((dp, donor, m)) if m >= RIG_MATCH => {
                        let m = anim.rig_match(donor);
                        let (body, t) = anim.with_clips_of(donor);
                        notes.push(format!(
                            "{}: {}; {} clips of {} by joint name ({:.0}% of its joints animated, size ×{:.2}{}{})",
                            a.display(),
                            if forced.is_some() { "--rig" } else { "no clips of its own" },
                            t.clips,
                            dp.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
                            100.0 * m,
                            t.scale,
                            if t.missing_in_body.is_empty() { String::new() } else { format!("; the body lacks {}", t.missing_in_body.join(", ")) },
                            if t.unanimated_joints.is_empty() { String::new() } else { format!("; not animated: {}", t.unanimated_joints.join(", ")) },
                        ));
                        out.extend(read_gltf(&a, body, fps, augment, seed, notes)?);
                    }
                    _ => notes.push(format!(
                        "{}: no clips of its own and no file in its folder with its rig; left out",
                        a.display()
                    )),
                }
            }
            return Ok(out);
        }
        return Ok(vec![(
            vec![read_obj_sequence(path, fps)?],
            Rest::FirstFrame,
        )]);
    }
    if is_gltf(path) {
        return read_gltf(path, AnimatedGltf::open(path)?, fps, augment, seed, notes);
    }
    if name.ends_with(".anime") {
        return Ok(vec![(vec![anime::read(path, fps)?], Rest::FirstFrame)]);
    }
    Err(DatasetError::Source { path: path.to_path_buf(), what: "expected an animated .glb/.gltf, an .anime file, or a folder of OBJ frames or of such files".into() })
}

/// What [`list_source`] returns: `(identities, notes)`, each identity as `(name, clip names)`.
pub type SourceListing = (Vec<(String, Vec<String>)>, Vec<String>);

/// What [`build`] would read from one source, without the spectral work: per identity its
/// name and clip names, and the builder's notes (clip transfers, files left out).
/// `rigs` as [`BuildOptions::rigs`].
pub fn list_source(
    path: &Path,
    fps: f64,
    rigs: &[(String, String)],
) -> Result<SourceListing, DatasetError> {
    let mut notes = Vec::new();
    let groups = read_source(path, fps, 0, 0, rigs, &mut notes)?;
    Ok((
        groups
            .iter()
            .filter_map(|(seqs, _)| {
                seqs.first().map(|f| {
                    (
                        f.identity.clone(),
                        seqs.iter().map(|s| s.clip.clone()).collect(),
                    )
                })
            })
            .collect(),
        notes,
    ))
}

/// The share of a clip-less body's joints another file must animate (by name) to lend it its
/// clips in [`read_source`].
pub const RIG_MATCH: f64 = 0.9;

/// The identities of one animated glTF (its own or transferred clips), with `augment`
/// skeleton-scaled copies when skinned. A body whose front limbs end above the ground
/// ([`crate::data::gltf_anim::BIPED_CLEARANCE`]) is noted as a biped.
fn read_gltf(
    path: &Path,
    anim: AnimatedGltf,
    fps: f64,
    augment: usize,
    seed: u64,
    notes: &mut Vec<String>,
) -> Result<Vec<(Vec<Sequence>, Rest)>, DatasetError> {
    if let Some(c) = anim
        .front_limb_clearance()
        .filter(|&c| c > crate::data::gltf_anim::BIPED_CLEARANCE)
    {
        notes.push(format!("{}: a biped (its front limbs end {:.0}% of its height above the ground in the bind pose); included — `--exclude {}` leaves it out", path.display(), 100.0 * c, identity_of(path)));
    }
    let topology = load_raw(path)?;
    let stem = identity_of(path);
    let mut out = vec![(
        gltf_sequences(&anim, &topology, &stem, fps)?,
        Rest::Positions(anim.bind_positions()),
    )];
    if anim.is_skinned() {
        for i in 1..=augment {
            let a = anim.augmented(&SkeletonScale::random(seed, i as u64));
            out.push((
                gltf_sequences(&a, &topology, &format!("{stem}~aug{i}"), fps)?,
                Rest::Positions(a.bind_positions()),
            ));
        }
    }
    Ok(out)
}

/// One rest mesh made ready for the spectral domain: operators, its basis aligned to the
/// template, the reconstructor in that basis, its coefficients `C*` in the template's frame and
/// the Gram `φ̃ᵀMφ̃ / Σ M`.
pub struct Prepared {
    pub ops: Operators,
    /// The mesh's own (unaligned) basis.
    pub basis: Eigenbasis,
    pub alignment: crate::align::Alignment,
    pub reconstructor: Reconstructor,
    pub c_star: Mat<f64>,
    pub gram: Mat<f64>,
    /// Wall time of L, M and the eigenbasis, and of the alignment.
    pub seconds_basis: f64,
    pub seconds_align: f64,
}

impl Prepared {
    /// `C*` flattened row-major (`[k·3]`): the rest coefficients `Ĉ_0` the sampler conditions on.
    pub fn rest_coefficients(&self) -> Vec<f64> {
        (0..self.c_star.nrows())
            .flat_map(|r| (0..3).map(move |c| (r, c)))
            .map(|(r, c)| self.c_star[(r, c)])
            .collect()
    }
}

/// A stage of [`prepare`] that failed (the caller names the file).
#[derive(Debug)]
pub enum PrepareError {
    Spectrum(SpectrumError),
    Align(AlignError),
    Reconstruct(ReconstructError),
}

impl PrepareError {
    pub fn at(self, path: &Path) -> DatasetError {
        let path = path.to_path_buf();
        match self {
            PrepareError::Spectrum(source) => DatasetError::Spectrum { path, source },
            PrepareError::Align(source) => DatasetError::Align { path, source },
            PrepareError::Reconstruct(source) => DatasetError::Reconstruct { path, source },
        }
    }
}

/// L and M → the k-basis → aligned to the template → the reconstructor (Eq. 3 with the
/// builder's λs) → `C*` of the mesh moved into the template's frame. The same steps the builder
/// takes for every identity, so a new mesh at inference lands in the training data's space.
pub fn prepare(
    mesh: &Mesh,
    template: &Template,
    descriptor: &Descriptor,
    opts: &BuildOptions,
) -> Result<Prepared, PrepareError> {
    prepare_with(mesh, opts, |ops, basis| {
        align(mesh, ops, basis, template, descriptor, &opts.align)
    })
}

/// As [`prepare`] with the alignment step given by the caller (a cached alignment, for one).
pub fn prepare_with(
    mesh: &Mesh,
    opts: &BuildOptions,
    align_step: impl FnOnce(&Operators, &Eigenbasis) -> Result<Alignment, AlignError>,
) -> Result<Prepared, PrepareError> {
    let k = opts.k;
    let t0 = Instant::now();
    let ops = Operators::build(mesh, &LaplacianOptions::default());
    let eo = EigenOptions {
        best_effort: opts.best_effort,
        ..EigenOptions::smooth(k, &mesh.vertices)
    };
    let basis = eigenbasis(&ops.laplacian, &ops.mass, &eo).map_err(PrepareError::Spectrum)?;
    let seconds_basis = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let al = align_step(&ops, &basis).map_err(PrepareError::Align)?;
    let seconds_align = t1.elapsed().as_secs_f64();
    let rec = Reconstructor::new(
        al.aligned.as_ref(),
        &ops.mass,
        &ops.laplacian,
        opts.lambda_lap,
        opts.lambda_l2,
        opts.smoothness,
    )
    .map_err(PrepareError::Reconstruct)?;
    let moved: Vec<[f64; 3]> = mesh
        .vertices
        .iter()
        .map(|&x| al.orientation.apply(x))
        .collect();
    let c_star = rec
        .coefficients(Mat::from_fn(moved.len(), 3, |i, j| moved[i][j]).as_ref())
        .map_err(PrepareError::Reconstruct)?;
    let area: f64 = ops.mass.iter().sum();
    let phi = &al.aligned;
    let gram = Mat::from_fn(k, k, |a, b| {
        (0..phi.nrows())
            .map(|i| phi[(i, a)] * ops.mass[i] * phi[(i, b)])
            .sum::<f64>()
            / area
    });
    Ok(Prepared {
        ops,
        basis,
        alignment: al,
        reconstructor: rec,
        c_star,
        gram,
        seconds_basis,
        seconds_align,
    })
}

/// Builds the data set of `sources` against `template` with `descriptor`.
pub fn build(
    sources: &[PathBuf],
    template: &Template,
    descriptor: &Descriptor,
    vocabulary: &Vocabulary,
    opts: &BuildOptions,
    progress: &mut dyn FnMut(&str, f64),
) -> Result<Dataset, DatasetError> {
    let t0 = Instant::now();
    let (k, tt) = (opts.k, opts.frames.max(2));
    let stride = if opts.stride > 0 {
        opts.stride
    } else {
        tt.div_ceil(2)
    };
    let mut groups = Vec::new();
    let mut notes = Vec::new();
    for s in sources {
        groups.extend(read_source(
            s,
            opts.fps,
            opts.augment,
            opts.seed,
            &opts.rigs,
            &mut notes,
        )?);
    }
    // `exclude`: whole identities (with their augmented copies) left out by file-stem prefix.
    let excluded = |stem: &str| {
        let s = stem.to_lowercase();
        opts.exclude
            .iter()
            .any(|e| s.starts_with(&e.to_lowercase()))
    };
    let before = groups.len();
    groups.retain(|(seqs, _)| seqs.first().is_none_or(|f| !excluded(&f.identity)));
    if groups.len() < before {
        notes.push(format!(
            "--exclude {}: {} identities left out",
            opts.exclude.join(","),
            before - groups.len()
        ));
    }
    for n in &notes {
        progress(n, 0.0);
    }
    let mut identities = Vec::new();
    let mut clips = Vec::new();
    let mut windows = Vec::new();
    let ngroups = groups.len();
    for (gi, (seqs, rest)) in groups.into_iter().enumerate() {
        let first = &seqs[0];
        progress(
            &format!("{} ({} clips)", first.identity, seqs.len()),
            gi as f64 / ngroups as f64,
        );
        let src = first.source.clone();
        // Rest mesh: the file's static mesh (glTF bind pose) or the first frame.
        let rest_raw = match rest {
            Rest::FirstFrame => first.frame_mesh(0),
            Rest::Positions(p) => {
                let mut m = first.topology.clone();
                m.positions = p;
                m
            }
        };
        let mesh = Mesh::from_raw(&rest_raw, &WeldOptions::default())?;
        let Prepared {
            alignment: al,
            reconstructor: rec,
            c_star,
            gram,
            ..
        } = prepare(&mesh, template, descriptor, opts).map_err(|e| e.at(&src))?;
        let to_template = |p: &[[f64; 3]]| -> Mat<f64> {
            let moved: Vec<[f64; 3]> = p.iter().map(|&x| al.orientation.apply(x)).collect();
            Mat::from_fn(moved.len(), 3, |i, j| moved[i][j])
        };
        // Identities are unique: a repeated file stem (two `Fox.glb` in different folders) is
        // qualified by its folder.
        let mut name = first.identity.clone();
        if identities.iter().any(|i: &Identity| i.name == name) {
            let parent = src
                .parent()
                .and_then(|p| p.file_name())
                .map(|p| p.to_string_lossy().into_owned())
                .unwrap_or_default();
            name = format!("{parent}/{name}");
        }
        let lname = name.to_lowercase();
        let stem = first.identity.to_lowercase();
        let validation = opts
            .holdout
            .iter()
            .any(|h| lname.starts_with(&h.to_lowercase()) || stem.starts_with(&h.to_lowercase()));
        let id = identities.len();
        let edges = edge_rows(&mesh.faces, al.aligned.as_ref());
        identities.push(Identity {
            name: name.clone(),
            source: src.clone(),
            vertices: mesh.vertex_count(),
            c_star: c_star.clone(),
            shape_feature: al.shape_feature.clone(),
            gram,
            edges,
            condition_number: al.condition_number,
            symmetry_flip: al.symmetry_flip,
            validation,
        });
        for seq in &seqs {
            let label = vocabulary.label(&seq.clip).map(str::to_string);
            let nf = seq.frames.len();
            // All frames at once: n × 3F, then k × 3F coefficients.
            let mut v = Mat::<f64>::zeros(mesh.vertex_count(), 3 * nf);
            for f in 0..nf {
                let welded = mesh.weld_positions(&seq.source, &seq.frames[f])?;
                let m = to_template(&welded);
                for i in 0..m.nrows() {
                    for d in 0..3 {
                        v[(i, 3 * f + d)] = m[(i, d)];
                    }
                }
            }
            let c = rec
                .coefficients(v.as_ref())
                .map_err(|source| DatasetError::Reconstruct {
                    path: src.clone(),
                    source,
                })?;
            let back = rec.decode(c.as_ref());
            let mut e2 = 0.0;
            for f in 0..nf {
                for i in 0..v.nrows() {
                    e2 += (0..3)
                        .map(|d| (back[(i, 3 * f + d)] - v[(i, 3 * f + d)]).powi(2))
                        .sum::<f64>();
                }
            }
            let rms_error = (e2 / (nf * v.nrows()) as f64).sqrt();
            // ΔC per frame (k × 3 each).
            let delta_frame = |f: usize| -> Vec<f64> {
                (0..k)
                    .flat_map(|r| (0..3).map(move |d| (r, d)))
                    .map(|(r, d)| c[(r, 3 * f + d)] - c_star[(r, d)])
                    .collect()
            };
            let mut frames: Vec<Vec<f64>> = (0..nf).map(delta_frame).collect();
            let cyclic = label.as_deref().is_some_and(|l| CYCLIC.contains(&l));
            let mut policy = "windows";
            let ci = clips.len();
            let mut nwin = 0;
            if let Some(action) = label.as_deref().and_then(|l| vocabulary.index(l)) {
                let mut push = |start: usize, fr: &[Vec<f64>]| {
                    windows.push(Window {
                        identity: id,
                        action,
                        clip: ci,
                        start,
                        delta: fr.iter().flatten().map(|&x| x as f32).collect(),
                    });
                    nwin += 1;
                };
                if nf >= tt {
                    let mut starts: Vec<usize> = (0..=nf - tt).step_by(stride).collect();
                    if *starts.last().unwrap() != nf - tt {
                        starts.push(nf - tt);
                    }
                    for s in starts {
                        push(s, &frames[s..s + tt]);
                    }
                } else if cyclic {
                    policy = "looped";
                    let same = |a: &[f64], b: &[f64]| {
                        a.iter()
                            .zip(b)
                            .all(|(x, y)| (x - y).abs() <= 1e-9 * (1.0 + x.abs()))
                    };
                    if frames.len() > 2 && same(&frames[0], &frames[frames.len() - 1]) {
                        frames.pop();
                    }
                    let looped: Vec<Vec<f64>> =
                        (0..tt).map(|i| frames[i % frames.len()].clone()).collect();
                    push(0, &looped);
                } else {
                    policy = "resampled";
                    let res: Vec<Vec<f64>> = (0..tt)
                        .map(|i| {
                            let x = i as f64 * (nf - 1) as f64 / (tt - 1) as f64;
                            let (a, u) = (x.floor() as usize, x - x.floor());
                            let b = (a + 1).min(nf - 1);
                            frames[a]
                                .iter()
                                .zip(&frames[b])
                                .map(|(p, q)| p + u * (q - p))
                                .collect()
                        })
                        .collect();
                    push(0, &res);
                }
            }
            clips.push(ClipReport {
                identity: name.clone(),
                clip: seq.clip.clone(),
                action: label,
                frames: nf,
                windows: nwin,
                rms_error,
                policy,
            });
        }
    }
    progress("normalization", 1.0);
    // Mean and std over training windows, per (k, xyz).
    let kk = k * 3;
    let train: Vec<&Window> = windows
        .iter()
        .filter(|w| !identities[w.identity].validation)
        .collect();
    let (mut sum, mut sq) = (vec![0.0f64; kk], vec![0.0f64; kk]);
    let mut count = 0usize;
    for w in &train {
        for f in w.delta.chunks(kk) {
            for j in 0..kk {
                sum[j] += f[j] as f64;
                sq[j] += (f[j] as f64).powi(2);
            }
            count += 1;
        }
    }
    let n = count.max(1) as f64;
    let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
    let std: Vec<f32> = sq
        .iter()
        .zip(&sum)
        .map(|(q, s)| ((q / n - (s / n).powi(2)).max(0.0).sqrt().max(1e-8)) as f32)
        .collect();
    Ok(Dataset {
        k,
        frames: tt,
        fps: opts.fps,
        labels: vocabulary.labels.clone(),
        identities,
        clips,
        windows,
        mean,
        std,
        template_fingerprint: fingerprint(&template.mesh),
        features: descriptor.name(),
        alignment: crate::align::AlignRecipe::of(&opts.align),
        seconds: t0.elapsed().as_secs_f64(),
        notes,
    })
}

// ---------------------------------------------------------------------------------------------
// File format

impl Dataset {
    /// Writes the data set as safetensors (atomically):
    /// `delta` F32 [W, T, k, 3]; `window_identity`, `window_action`, `window_clip`,
    /// `window_start`, `window_split` (0 train, 1 validation) I64 [W]; `c_star` F32 [I, k, 3];
    /// `shape_feature` F32 [I, k, D]; `basis_gram` F32 [I, k, k]; `edge_basis` F32 [I, E, k]
    /// ([`Identity::edges`]); `mean`, `std` F32 [k, 3]. Metadata: `format`
    /// (`spectralflow-dataset-1`), `k`, `frames`, `fps`, `vocabulary`, `identities`, `clips`
    /// (JSON), `template_fingerprint`, `features`, `alignment` ([`crate::align::AlignRecipe`]),
    /// `normalization`.
    pub fn save(&self, path: &Path) -> Result<(), TensorError> {
        let (w, k, t) = (self.windows.len(), self.k, self.frames);
        let d = self
            .identities
            .first()
            .map_or(0, |i| i.shape_feature.ncols());
        let ni = self.identities.len();
        let ne = self
            .identities
            .iter()
            .map(|i| i.edges.nrows())
            .min()
            .unwrap_or(0);
        // Per identity, the first `rows` rows of one of its matrices, row-major.
        let stacked = |rows: usize, cols: usize, m: &dyn Fn(&Identity) -> &Mat<f64>| -> Vec<f64> {
            (self.identities.iter())
                .flat_map(|i| (0..rows).flat_map(move |r| (0..cols).map(move |c| m(i)[(r, c)])))
                .collect()
        };
        let per_window = |f: &dyn Fn(&Window) -> usize| -> Vec<i64> {
            self.windows.iter().map(|x| f(x) as i64).collect()
        };
        let delta: Vec<f64> = (self.windows.iter())
            .flat_map(|x| x.delta.iter().map(|&v| v as f64))
            .collect();
        let split = per_window(&|x| self.identities[x.identity].validation as usize);
        let mut file = TensorWriter::new();
        file.f32("delta", &[w, t, k, 3], &delta)
            .i64("window_identity", &[w], &per_window(&|x| x.identity))
            .i64("window_action", &[w], &per_window(&|x| x.action))
            .i64("window_clip", &[w], &per_window(&|x| x.clip))
            .i64("window_start", &[w], &per_window(&|x| x.start))
            .i64("window_split", &[w], &split)
            .f32("c_star", &[ni, k, 3], &stacked(k, 3, &|i| &i.c_star))
            .f32(
                "shape_feature",
                &[ni, k, d],
                &stacked(k, d, &|i| &i.shape_feature),
            )
            .f32("basis_gram", &[ni, k, k], &stacked(k, k, &|i| &i.gram))
            .f32("edge_basis", &[ni, ne, k], &stacked(ne, k, &|i| &i.edges))
            .f32(
                "mean",
                &[k, 3],
                &self.mean.iter().map(|&v| v as f64).collect::<Vec<_>>(),
            )
            .f32(
                "std",
                &[k, 3],
                &self.std.iter().map(|&v| v as f64).collect::<Vec<_>>(),
            );
        let identities: Vec<serde_json::Value> = self
            .identities
            .iter()
            .map(|i| serde_json::json!({"name": i.name, "source": i.source.display().to_string(), "vertices": i.vertices, "condition_number": i.condition_number, "symmetry_flip": i.symmetry_flip, "split": if i.validation { "validation" } else { "train" }}))
            .collect();
        let clips: Vec<serde_json::Value> = self.clips.iter().map(|c| serde_json::json!({"identity": c.identity, "clip": c.clip, "action": c.action, "frames": c.frames, "windows": c.windows, "rms_error": c.rms_error, "policy": c.policy})).collect();
        file.meta("format", "spectralflow-dataset-1")
            .meta("k", k.to_string())
            .meta("frames", t.to_string())
            .meta("fps", self.fps.to_string())
            .meta("vocabulary", serde_json::to_string(&self.labels).unwrap())
            .meta("identities", serde_json::to_string(&identities).unwrap())
            .meta("clips", serde_json::to_string(&clips).unwrap())
            .meta("template_fingerprint", self.template_fingerprint.clone())
            .meta("features", self.features.clone())
            .meta("alignment", self.alignment.to_json())
            .meta(
                "normalization",
                "delta_normalized = (delta - mean) / std, per (k, xyz), over the training windows",
            );
        file.write(path)
    }
}

/// The rest mesh (file order, the builder's [`Rest`]) of identity `name` of a data set built
/// from `source` with augmentation seed `seed`: the same positions the builder welded and
/// aligned. `name` may carry the builder's folder qualification (`folder/stem`) and an
/// augmentation suffix (`stem~aug3`).
pub fn rest_mesh(
    source: &Path,
    name: &str,
    seed: u64,
) -> Result<crate::mesh::RawMesh, DatasetError> {
    let bare = name.rsplit('/').next().unwrap_or(name);
    let augment = bare
        .split_once("~aug")
        .and_then(|(_, i)| i.parse::<usize>().ok())
        .unwrap_or(0);
    let lower = source.to_string_lossy().to_lowercase();
    if source.is_file()
        && (lower.ends_with(".glb") || lower.ends_with(".gltf"))
        && identity_of(source) == bare.split("~aug").next().unwrap_or(bare)
    {
        // A glTF's rest is its bind pose: no clips needed (a body that borrowed its rig's clips
        // has none of its own).
        let anim = AnimatedGltf::open(source)?;
        let anim = if augment > 0 {
            anim.augmented(&SkeletonScale::random(seed, augment as u64))
        } else {
            anim
        };
        let mut m = load_raw(source)?;
        m.positions = anim.bind_positions();
        return Ok(m);
    }
    for (seqs, rest) in read_source(source, 30.0, augment, seed, &[], &mut Vec::new())? {
        let Some(first) = seqs.first() else { continue };
        if first.identity != bare {
            continue;
        }
        return Ok(match rest {
            Rest::FirstFrame => first.frame_mesh(0),
            Rest::Positions(p) => {
                let mut m = first.topology.clone();
                m.positions = p;
                m
            }
        });
    }
    Err(DatasetError::Source {
        path: source.to_path_buf(),
        what: format!("no identity `{bare}` in this source"),
    })
}
