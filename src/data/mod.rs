//! 4D training data: mesh sequences of one fixed topology, read from animated glTF (skinned and
//! morph-target clips, [`gltf_anim`]), OBJ sequences (a folder of frames) and DeformingThings4D
//! `.anime` files ([`anime`]), with the action vocabulary that labels them ([`actions`]).
//!
//! Every reader gives a [`Sequence`]: the frames' positions in the file's own vertex order
//! (the order of [`crate::mesh::load_raw`] on the same file), so one welding map
//! ([`crate::Mesh::weld_like`]) serves the whole clip.

pub mod actions;
pub mod anime;
pub mod dataset;
pub mod gltf_anim;

use std::path::{Path, PathBuf};

use crate::mesh::{load_raw, MeshError, RawMesh};

/// One animated clip: frames of one topology.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Where it came from (file, or folder for an OBJ sequence).
    pub source: PathBuf,
    /// The animal / character (from the file name).
    pub identity: String,
    /// The clip's own name (glTF animation name, `.anime` action, folder name).
    pub clip: String,
    /// Frames per second (the sampling rate for glTF; as given for the others).
    pub fps: f64,
    /// Topology, attributes and the first frame's positions, in file order.
    pub topology: RawMesh,
    /// Per frame, file-order positions.
    pub frames: Vec<Vec<[f64; 3]>>,
}

impl Sequence {
    /// The topology with frame `i`'s positions (for welding with [`crate::Mesh::weld_like`]).
    pub fn frame_mesh(&self, i: usize) -> RawMesh {
        let mut m = self.topology.clone();
        m.positions = self.frames[i].clone();
        m
    }
}

/// The identity of a file: its stem, without `.gz` and extension.
pub fn identity_of(path: &Path) -> String {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = name.strip_suffix(".gz").unwrap_or(&name).to_string();
    match name.rfind('.') {
        Some(i) if i > 0 => name[..i].to_string(),
        _ => name,
    }
}

/// Every clip of an animated glTF / GLB file sampled at `fps`, one [`Sequence`] per clip.
pub fn read_gltf_clips(path: &Path, fps: f64) -> Result<Vec<Sequence>, MeshError> {
    let anim = gltf_anim::AnimatedGltf::open(path)?;
    let topology = load_raw(path)?;
    gltf_sequences(&anim, &topology, &identity_of(path), fps)
}

/// The clips of an (possibly augmented) animated glTF as sequences on `topology` (the file's
/// static mesh: same vertex order).
pub fn gltf_sequences(
    anim: &gltf_anim::AnimatedGltf,
    topology: &RawMesh,
    identity: &str,
    fps: f64,
) -> Result<Vec<Sequence>, MeshError> {
    let path = &anim.path;
    if topology.positions.len() != anim.vertex_count() {
        return Err(MeshError::format(
            path,
            "primitives",
            format!(
                "the animated reader and the static reader to agree on the vertex count ({} vs {})",
                anim.vertex_count(),
                topology.positions.len()
            ),
        ));
    }
    let clips: Vec<_> = anim
        .clips()
        .into_iter()
        .filter(|c| !is_rest_pose_clip(&c.name))
        .collect();
    if clips.is_empty() {
        return Err(MeshError::format(
            path,
            "animations",
            "at least one animation clip that is not a rest pose",
        ));
    }
    let mut out = Vec::with_capacity(clips.len());
    for c in &clips {
        let frames = anim.sample(c.index, fps)?;
        let mut topo = topology.clone();
        topo.positions = frames[0].clone();
        out.push(Sequence {
            source: path.to_path_buf(),
            identity: identity.to_string(),
            clip: c.name.clone(),
            fps,
            topology: topo,
            frames,
        });
    }
    Ok(out)
}

/// A clip that holds a rig's rest or bind pose (`Rest Pose`, `Rest_Pose`, `T-Pose`,
/// `BindPose`): not a motion, left out of the data.
pub fn is_rest_pose_clip(name: &str) -> bool {
    let s: String = name
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric())
        .collect();
    ["restpose", "tpose", "bindpose"]
        .iter()
        .any(|p| s.contains(p))
}

/// An OBJ sequence: every `.obj` / `.obj.gz` (or `.off`, `.ply`) file of a folder, in natural
/// name order (`frame2` before `frame10`), all with the first frame's vertex and face count.
pub fn read_obj_sequence(dir: &Path, fps: f64) -> Result<Sequence, MeshError> {
    let rd = std::fs::read_dir(dir).map_err(|source| MeshError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            let n = p
                .file_name()
                .map(|n| n.to_string_lossy().to_lowercase())
                .unwrap_or_default();
            [".obj", ".obj.gz", ".off", ".off.gz", ".ply", ".ply.gz"]
                .iter()
                .any(|s| n.ends_with(s))
        })
        .collect();
    if files.is_empty() {
        return Err(MeshError::format(
            dir,
            "folder",
            "mesh frames (.obj, .obj.gz, .off, .ply)",
        ));
    }
    files.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    let first = load_raw(&files[0])?;
    let mut frames = vec![first.positions.clone()];
    for f in &files[1..] {
        let m = load_raw(f)?;
        if m.positions.len() != first.positions.len() || m.triangles != first.triangles {
            return Err(MeshError::format(
                f,
                "topology",
                format!(
                    "the same topology as the sequence's first frame {} ({} vertices, {} triangles), found {} vertices, {} triangles{}",
                    files[0].display(),
                    first.positions.len(),
                    first.triangles.len(),
                    m.positions.len(),
                    m.triangles.len(),
                    if m.positions.len() == first.positions.len() { " with different faces" } else { "" }
                ),
            ));
        }
        frames.push(m.positions);
    }
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // "sumner-horse-gallop" → identity "sumner-horse", clip "gallop" (split at the last '-' or '_'); a name without one is both.
    let (identity, clip) = match name.rsplit_once(['-', '_']) {
        Some((a, b)) => (a.to_string(), b.to_string()),
        None => (name.clone(), name.clone()),
    };
    Ok(Sequence {
        source: dir.to_path_buf(),
        identity,
        clip,
        fps,
        topology: first,
        frames,
    })
}

/// Compares strings with digit runs as numbers (`a2` < `a10`).
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    let (mut x, mut y) = (a.chars().peekable(), b.chars().peekable());
    loop {
        match (x.peek().copied(), y.peek().copied()) {
            (None, None) => return std::cmp::Ordering::Equal,
            (None, _) => return std::cmp::Ordering::Less,
            (_, None) => return std::cmp::Ordering::Greater,
            (Some(c), Some(d)) if c.is_ascii_digit() && d.is_ascii_digit() => {
                let mut na = String::new();
                while let Some(&c) = x.peek().filter(|c| c.is_ascii_digit()) {
                    na.push(c);
                    x.next();
                }
                let mut nb = String::new();
                while let Some(&d) = y.peek().filter(|c| c.is_ascii_digit()) {
                    nb.push(d);
                    y.next();
                }
                let (ta, tb) = (na.trim_start_matches('0'), nb.trim_start_matches('0'));
                let o = ta
                    .len()
                    .cmp(&tb.len())
                    .then_with(|| ta.cmp(tb))
                    .then_with(|| na.len().cmp(&nb.len()));
                if o != std::cmp::Ordering::Equal {
                    return o;
                }
            }
            (Some(c), Some(d)) => {
                if c != d {
                    return c.cmp(&d);
                }
                x.next();
                y.next();
            }
        }
    }
}
