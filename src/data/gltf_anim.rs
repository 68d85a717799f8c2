//! Animated glTF / GLB: skinned (linear blend skinning) and morph-target clips, evaluated at
//! any time and sampled at a frame rate, on the file's own vertex order (the same order as the
//! static reader, [`crate::mesh::load_raw`]: triangle primitives concatenated in scene order).
//!
//! - **Channels**: translation, rotation (normalized-quaternion slerp), scale, morph weights;
//!   `LINEAR`, `STEP` and `CUBICSPLINE` interpolation; times outside a channel's range hold its
//!   end values; nodes without a channel keep their own transform.
//! - **Skinned primitives**: `v = Σ_i w_i (World(joint_i) · IBM_i) p` (glTF's rule: the skinned
//!   node's own transform is ignored), joints and weights from sets 0 and 1, weights
//!   renormalized to sum 1.
//! - **Unskinned primitives** follow their node's world transform, so a prop or an eye parented
//!   to a joint moves rigidly with that joint.
//! - **Morph targets**: `p = base + Σ_m w_m Δ_m` before skinning; weights from the node's
//!   `weights` channel, else the node's or mesh's default weights.

use std::path::{Path, PathBuf};

use glam::{DMat4, DQuat, DVec3};
use gltf::animation::util::ReadOutputs;
use gltf::animation::{Interpolation, Property};
use gltf::mesh::Mode;

use crate::mesh::io::gltf::{local_matrix, open_document};
use crate::mesh::MeshError;

/// One animation clip of the file.
#[derive(Clone, Debug)]
pub struct ClipInfo {
    pub index: usize,
    pub name: String,
    /// First and last key time over all its channels (seconds).
    pub start: f64,
    pub end: f64,
    pub channels: usize,
}

#[derive(Clone, Debug)]
struct Prim {
    node: usize,
    /// Mesh-space positions.
    base: Vec<DVec3>,
    /// Morph target position deltas.
    targets: Vec<Vec<DVec3>>,
    /// Up to 8 (joint slot, weight) influences per vertex.
    influences: Vec<Vec<(u16, f64)>>,
    skin: Option<usize>,
}

#[derive(Clone, Debug)]
struct Skin {
    joints: Vec<usize>,
    ibm: Vec<DMat4>,
}

#[derive(Clone, Debug)]
enum Values {
    Vec3(Vec<DVec3>),
    Quat(Vec<DQuat>),
    Weights(Vec<f64>, usize),
}

#[derive(Clone, Debug)]
struct Channel {
    node: usize,
    property: Property,
    interpolation: Interpolation,
    times: Vec<f64>,
    values: Values,
}

#[derive(Clone, Debug)]
struct Clip {
    name: String,
    channels: Vec<Channel>,
}

/// An animated glTF file, ready to be posed at any time of any clip.
#[derive(Clone, Debug)]
pub struct AnimatedGltf {
    pub path: PathBuf,
    /// Node rest transforms as (translation, rotation, scale), node parents, scene roots.
    rest: Vec<(DVec3, DQuat, DVec3)>,
    /// The same as matrices (as the static reader builds them), for nodes no channel moves.
    rest_matrix: Vec<DMat4>,
    parent: Vec<Option<usize>>,
    names: Vec<String>,
    /// Factor on each node's translation (bone length from its parent), 1 unless augmented.
    bone_scale: Vec<f64>,
    /// Augmented skeletons only: a weighted joint that hangs outside the deforming hierarchy (an
    /// IK-driven foot) follows a joint of it rigidly: `World(j) = World(target) · offset`.
    attach: Vec<Option<(usize, DMat4)>>,
    default_weights: Vec<Vec<f64>>,
    prims: Vec<Prim>,
    skins: Vec<Skin>,
    clips: Vec<Clip>,
    vertex_count: usize,
}

/// What [`AnimatedGltf::with_clips_of`] carried from one rig's file to another body.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ClipTransfer {
    /// The file the clips came from.
    pub donor: PathBuf,
    pub clips: usize,
    /// Channels whose node the body has (by name), and channels dropped.
    pub channels_matched: usize,
    pub channels_dropped: usize,
    /// Nodes the donor animates that the body lacks.
    pub missing_in_body: Vec<String>,
    /// Joints of the body's skins no donor channel moves: they keep their rest transform and
    /// follow their parent.
    pub unanimated_joints: Vec<String>,
    /// The body's skeleton size over the donor's (sum of joint offsets over shared joints): the
    /// factor on the donor's translation offsets.
    pub scale: f64,
}

/// [`AnimatedGltf::front_limb_clearance`] above which the data set builder reports a body as
/// a biped.
pub const BIPED_CLEARANCE: f64 = 0.15;

/// Evaluated node transforms at one time.
struct Pose {
    world: Vec<DMat4>,
    weights: Vec<Vec<f64>>,
}

impl AnimatedGltf {
    /// Reads the scene, skins, morph targets and animations of a `.glb` / `.gltf` file.
    pub fn open(path: &Path) -> Result<AnimatedGltf, MeshError> {
        let bytes = std::fs::read(path).map_err(|source| MeshError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        match std::panic::catch_unwind(|| Self::parse(path, &bytes)) {
            Ok(r) => r,
            Err(_) => Err(MeshError::format(
                path,
                "accessors",
                "accessor and buffer-view byte ranges inside their buffers",
            )),
        }
    }

    fn parse(path: &Path, bytes: &[u8]) -> Result<AnimatedGltf, MeshError> {
        let (g, buffers) = open_document(path, bytes)?;
        let doc = &g.document;
        let get = |b: gltf::Buffer| buffers.get(b.index()).map(|v| v.as_slice());
        let nn = doc.nodes().count();
        let mut rest = Vec::with_capacity(nn);
        let mut rest_matrix = Vec::with_capacity(nn);
        let mut parent = vec![None; nn];
        let names: Vec<String> = doc
            .nodes()
            .map(|n| n.name().unwrap_or("").to_string())
            .collect();
        let mut default_weights = vec![Vec::new(); nn];
        for n in doc.nodes() {
            let (t, r, s) = n.transform().decomposed();
            rest.push((
                DVec3::from(t.map(|x| x as f64)),
                DQuat::from_array(r.map(|x| x as f64)).normalize(),
                DVec3::from(s.map(|x| x as f64)),
            ));
            rest_matrix.push(local_matrix(&n));
            for c in n.children() {
                parent[c.index()] = Some(n.index());
            }
            let w = n
                .weights()
                .or_else(|| n.mesh().and_then(|m| m.weights()))
                .map(|w| w.iter().map(|&x| x as f64).collect())
                .unwrap_or_default();
            default_weights[n.index()] = w;
        }
        let mut skins = Vec::new();
        for s in doc.skins() {
            let joints: Vec<usize> = s.joints().map(|j| j.index()).collect();
            let ibm: Vec<DMat4> = match s.reader(get).read_inverse_bind_matrices() {
                Some(m) => m
                    .map(|c| DMat4::from_cols_array_2d(&c.map(|r| r.map(|x| x as f64))))
                    .collect(),
                None => vec![DMat4::IDENTITY; joints.len()],
            };
            if ibm.len() != joints.len() {
                return Err(MeshError::format(
                    path,
                    format!("skin {}", s.index()),
                    format!(
                        "{} inverse bind matrices, one per joint, found {}",
                        joints.len(),
                        ibm.len()
                    ),
                ));
            }
            skins.push(Skin { joints, ibm });
        }
        // Primitives in the static reader's order: depth-first over the scene, triangles only.
        let scene = doc.default_scene().or_else(|| doc.scenes().next());
        let mut stack: Vec<gltf::Node> = scene.map(|s| s.nodes().collect()).unwrap_or_default();
        stack.reverse();
        let mut prims = Vec::new();
        let mut vertex_count = 0;
        while let Some(node) = stack.pop() {
            if let Some(mesh) = node.mesh() {
                for (pi, prim) in mesh.primitives().enumerate() {
                    if !matches!(
                        prim.mode(),
                        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
                    ) {
                        continue;
                    }
                    let place = format!(
                        "mesh {} ('{}') primitive {pi}",
                        mesh.index(),
                        mesh.name().unwrap_or("")
                    );
                    let r = prim.reader(get);
                    let base: Vec<DVec3> = r
                        .read_positions()
                        .ok_or_else(|| MeshError::format(path, &place, "a POSITION attribute"))?
                        .map(|p| DVec3::from(p.map(|x| x as f64)))
                        .collect();
                    let nv = base.len();
                    let mut targets = Vec::new();
                    for (ti, (pos, _, _)) in r.read_morph_targets().enumerate() {
                        let d: Vec<DVec3> = match pos {
                            Some(p) => p.map(|p| DVec3::from(p.map(|x| x as f64))).collect(),
                            None => vec![DVec3::ZERO; nv],
                        };
                        if d.len() != nv {
                            return Err(MeshError::format(
                                path,
                                format!("{place} morph target {ti}"),
                                format!("{nv} position deltas, found {}", d.len()),
                            ));
                        }
                        targets.push(d);
                    }
                    let mut influences = vec![Vec::new(); nv];
                    let skin = node.skin().map(|s| s.index());
                    if let Some(si) = skin {
                        let nj = skins[si].joints.len();
                        let mut any = false;
                        for set in 0..2 {
                            let (Some(j), Some(w)) = (r.read_joints(set), r.read_weights(set))
                            else {
                                continue;
                            };
                            any = true;
                            let j: Vec<[u16; 4]> = j.into_u16().collect();
                            let w: Vec<[f32; 4]> = w.into_f32().collect();
                            if j.len() != nv || w.len() != nv {
                                return Err(MeshError::format(
                                    path,
                                    format!("{place} JOINTS_{set}/WEIGHTS_{set}"),
                                    format!("{nv} entries each, found {} and {}", j.len(), w.len()),
                                ));
                            }
                            for v in 0..nv {
                                for c in 0..4 {
                                    if w[v][c] > 0.0 {
                                        if j[v][c] as usize >= nj {
                                            return Err(MeshError::format(path, format!("{place} vertex {v} JOINTS_{set}"), format!("joint slots below the skin's {nj} joints, found {}", j[v][c])));
                                        }
                                        influences[v].push((j[v][c], w[v][c] as f64));
                                    }
                                }
                            }
                        }
                        if !any {
                            return Err(MeshError::format(
                                path,
                                &place,
                                format!("JOINTS_0 and WEIGHTS_0 (its node uses skin {si})"),
                            ));
                        }
                        for (v, inf) in influences.iter_mut().enumerate() {
                            let s: f64 = inf.iter().map(|x| x.1).sum();
                            if !(s > 0.0) {
                                return Err(MeshError::format(
                                    path,
                                    format!("{place} vertex {v}"),
                                    "skin weights with a positive sum",
                                ));
                            }
                            for x in inf.iter_mut() {
                                x.1 /= s;
                            }
                        }
                    }
                    vertex_count += nv;
                    prims.push(Prim {
                        node: node.index(),
                        base,
                        targets,
                        influences,
                        skin,
                    });
                }
            }
            for c in node.children().collect::<Vec<_>>().into_iter().rev() {
                stack.push(c);
            }
        }
        if prims.is_empty() {
            return Err(MeshError::format(
                path,
                "scene",
                "at least one mesh with triangles",
            ));
        }
        let mut clips = Vec::new();
        for a in doc.animations() {
            let mut channels = Vec::new();
            for (ci, ch) in a.channels().enumerate() {
                let place = format!(
                    "animation {} ('{}') channel {ci}",
                    a.index(),
                    a.name().unwrap_or("")
                );
                let r = ch.reader(get);
                let times: Vec<f64> = r
                    .read_inputs()
                    .ok_or_else(|| MeshError::format(path, &place, "sampler input times"))?
                    .map(|t| t as f64)
                    .collect();
                if times.is_empty()
                    || times.windows(2).any(|w| !(w[1] >= w[0]))
                    || times.iter().any(|t| !t.is_finite())
                {
                    return Err(MeshError::format(
                        path,
                        &place,
                        "a non-empty, non-decreasing list of finite key times",
                    ));
                }
                let interpolation = ch.sampler().interpolation();
                let per_key = if interpolation == Interpolation::CubicSpline {
                    3
                } else {
                    1
                };
                let values = match r
                    .read_outputs()
                    .ok_or_else(|| MeshError::format(path, &place, "sampler output values"))?
                {
                    ReadOutputs::Translations(t) => {
                        Values::Vec3(t.map(|v| DVec3::from(v.map(|x| x as f64))).collect())
                    }
                    ReadOutputs::Scales(t) => {
                        Values::Vec3(t.map(|v| DVec3::from(v.map(|x| x as f64))).collect())
                    }
                    ReadOutputs::Rotations(q) => Values::Quat(
                        q.into_f32()
                            .map(|v| DQuat::from_array(v.map(|x| x as f64)))
                            .collect(),
                    ),
                    ReadOutputs::MorphTargetWeights(w) => {
                        let w: Vec<f64> = w.into_f32().map(|x| x as f64).collect();
                        let per = w.len() / (times.len() * per_key).max(1);
                        Values::Weights(w, per)
                    }
                };
                let count = match &values {
                    Values::Vec3(v) => v.len(),
                    Values::Quat(v) => v.len(),
                    Values::Weights(w, per) => w.len() / (*per).max(1),
                };
                if count != times.len() * per_key {
                    return Err(MeshError::format(
                        path,
                        &place,
                        format!(
                            "{} output values for {} key times ({interpolation:?})",
                            times.len() * per_key,
                            times.len()
                        ),
                    ));
                }
                channels.push(Channel {
                    node: ch.target().node().index(),
                    property: ch.target().property(),
                    interpolation,
                    times,
                    values,
                });
            }
            if channels.is_empty() {
                return Err(MeshError::format(
                    path,
                    format!("animation {} ('{}')", a.index(), a.name().unwrap_or("")),
                    "at least one channel",
                ));
            }
            clips.push(Clip {
                name: a
                    .name()
                    .map(str::to_string)
                    .unwrap_or_else(|| format!("animation{}", a.index())),
                channels,
            });
        }
        Ok(AnimatedGltf {
            path: path.to_path_buf(),
            rest,
            rest_matrix,
            parent,
            names,
            bone_scale: vec![1.0; nn],
            attach: vec![None; nn],
            default_weights,
            prims,
            skins,
            clips,
            vertex_count,
        })
    }

    /// The names of the joints of the file's skins, in skin order, without repeats.
    pub fn joint_names(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for sk in &self.skins {
            for &j in &sk.joints {
                if !out.contains(&self.names[j]) {
                    out.push(self.names[j].clone());
                }
            }
        }
        out
    }

    /// The share of this file's skin joints that `donor` has a node of the same name for and
    /// animates (0 when either has no skin or the donor no clips).
    pub fn rig_match(&self, donor: &AnimatedGltf) -> f64 {
        let joints = self.joint_names();
        if joints.is_empty() || donor.clips.is_empty() {
            return 0.0;
        }
        let animated: std::collections::HashSet<&str> = donor
            .clips
            .iter()
            .flat_map(|c| c.channels.iter().map(|ch| donor.names[ch.node].as_str()))
            .collect();
        joints
            .iter()
            .filter(|j| animated.contains(j.as_str()))
            .count() as f64
            / joints.len() as f64
    }

    /// This body with `donor`'s clips (replacing its own), matched by node name — a rig's
    /// clips on another body skinned to the same joints (Mesh2Motion's fox rig on five bodies).
    /// Each body fits the rig to its own shape, so a key is applied as the donor's change from
    /// its own bind pose onto the body's bind pose (a joint's local bind transform, from the
    /// inverse bind matrices): rotation `q_b = q_b,bind · q_d,bind⁻¹ · q_d` (the
    /// change in the joint's own frame), translation `t_b = t_b,bind + s (t_d − t_d,bind)` with
    /// `s` the skeletons' size ratio, scale `s_b = s_b,bind ⊙ s_d / s_d,bind`. At the donor's
    /// bind pose the body is at its bind pose, and it keeps its own bone lengths. A channel
    /// whose node the body lacks is dropped; a body joint no channel moves keeps its rest
    /// transform and follows its parent. Both are reported.
    pub fn with_clips_of(&self, donor: &AnimatedGltf) -> (AnimatedGltf, ClipTransfer) {
        let body_node = |name: &str| self.names.iter().position(|n| n == name);
        let (body_bind, donor_bind) = (self.bind_local(), donor.bind_local());
        // Size ratio over the joints both skeletons have.
        let (mut sb, mut sd) = (0.0, 0.0);
        for j in self.joint_names() {
            if let (Some(b), Some(d)) = (body_node(&j), donor.names.iter().position(|n| *n == j)) {
                sb += body_bind[b].0.length();
                sd += donor_bind[d].0.length();
            }
        }
        let scale = if sd > 1e-12 && sb > 1e-12 {
            sb / sd
        } else {
            1.0
        };
        let mut out = self.clone();
        out.clips.clear();
        let (mut matched, mut dropped) = (0, 0);
        let mut missing: Vec<String> = Vec::new();
        let mut moved = vec![false; self.names.len()];
        for c in &donor.clips {
            let mut channels = Vec::new();
            for ch in &c.channels {
                let name = &donor.names[ch.node];
                let Some(b) = body_node(name) else {
                    dropped += 1;
                    if !missing.contains(name) {
                        missing.push(name.clone());
                    }
                    continue;
                };
                let (tb, rb, sbr) = body_bind[b];
                let (td, rd, sdr) = donor_bind[ch.node];
                // Cubic-spline keys are (in-tangent, value, out-tangent): tangents are changes.
                let cubic = ch.interpolation == Interpolation::CubicSpline;
                let is_value = |i: usize| !cubic || i % 3 == 1;
                let values = match (&ch.values, ch.property) {
                    (Values::Vec3(v), Property::Translation) => Values::Vec3(
                        v.iter()
                            .enumerate()
                            .map(|(i, &x)| {
                                if is_value(i) {
                                    tb + scale * (x - td)
                                } else {
                                    scale * x
                                }
                            })
                            .collect(),
                    ),
                    (Values::Vec3(v), Property::Scale) => {
                        let ratio = sbr / sdr.max(DVec3::splat(1e-12));
                        Values::Vec3(v.iter().map(|&x| x * ratio).collect())
                    }
                    (Values::Quat(q), Property::Rotation) => {
                        let pre = rb * rd.inverse();
                        Values::Quat(
                            q.iter()
                                .enumerate()
                                .map(|(i, &x)| {
                                    if is_value(i) {
                                        (pre * x).normalize()
                                    } else {
                                        pre * x
                                    }
                                })
                                .collect(),
                        )
                    }
                    // Morph weights belong to the donor's meshes.
                    _ => {
                        dropped += 1;
                        continue;
                    }
                };
                matched += 1;
                moved[b] = true;
                channels.push(Channel {
                    node: b,
                    property: ch.property,
                    interpolation: ch.interpolation,
                    times: ch.times.clone(),
                    values,
                });
            }
            if !channels.is_empty() {
                out.clips.push(Clip {
                    name: c.name.clone(),
                    channels,
                });
            }
        }
        let unanimated = self
            .joint_names()
            .into_iter()
            .filter(|j| body_node(j).is_some_and(|b| !moved[b]))
            .collect();
        let report = ClipTransfer {
            donor: donor.path.clone(),
            clips: out.clips.len(),
            channels_matched: matched,
            channels_dropped: dropped,
            missing_in_body: missing,
            unanimated_joints: unanimated,
            scale,
        };
        (out, report)
    }

    /// Each node's local transform (translation, rotation, scale) in the bind pose: a skin
    /// joint's from the inverse bind matrices (`World_bind(j) = World(mesh node) · IBM_j⁻¹`,
    /// relative to its parent's bind world, or rest world when the parent is no joint), any
    /// other node's rest. (A file's node rest pose need not be its bind pose: two of the five
    /// Mesh2Motion fox-rig bodies differ by 23–32% of their size.)
    fn bind_local(&self) -> Vec<(DVec3, DQuat, DVec3)> {
        let pose = self.pose(None, 0.0);
        let n = self.rest.len();
        let mut world_bind: Vec<Option<DMat4>> = vec![None; n];
        for (si, sk) in self.skins.iter().enumerate() {
            let Some(prim) = self.prims.iter().find(|p| p.skin == Some(si)) else {
                continue;
            };
            let mw = pose.world[prim.node];
            for (j, &node) in sk.joints.iter().enumerate() {
                if world_bind[node].is_none() {
                    world_bind[node] = Some(mw * sk.ibm[j].inverse());
                }
            }
        }
        let mut out = self.rest.clone();
        for i in 0..n {
            if let Some(w) = world_bind[i] {
                let pw = match self.parent[i] {
                    Some(p) => world_bind[p].unwrap_or(pose.world[p]),
                    None => DMat4::IDENTITY,
                };
                let (sc, r, t) = (pw.inverse() * w).to_scale_rotation_translation();
                out[i] = (t, r.normalize(), sc);
            }
        }
        out
    }

    /// How high the front limbs end above the ground in the bind pose, as a share of the body's
    /// height (+Y up, as glTF): the lowest vertex whose dominant joint is named as a front limb
    /// (`front`, `arm`, `hand`), over the lowest vertex overall. `None` without a skin or
    /// without such joints. A quadruped stands on its front feet (≈ 0); a biped's arms end well
    /// above the ground (the Quaternius T. rex, Velociraptor and Parasaurolophus: see
    /// [`BIPED_CLEARANCE`]).
    pub fn front_limb_clearance(&self) -> Option<f64> {
        let pos = self.bind_positions();
        let (lo, hi) = pos
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                (l.min(p[1]), h.max(p[1]))
            });
        let front = |name: &str| {
            let n = name.to_lowercase();
            n.contains("front") || n.contains("arm") || n.contains("hand")
        };
        let mut front_lo = f64::INFINITY;
        let mut at = 0;
        for prim in &self.prims {
            let Some(si) = prim.skin else {
                at += prim.base.len();
                continue;
            };
            for (v, inf) in prim.influences.iter().enumerate() {
                if let Some(&(slot, _)) = inf.iter().max_by(|a, b| a.1.total_cmp(&b.1)) {
                    if front(&self.names[self.skins[si].joints[slot as usize]]) {
                        front_lo = front_lo.min(pos[at + v][1]);
                    }
                }
            }
            at += prim.base.len();
        }
        (front_lo.is_finite() && hi > lo).then(|| (front_lo - lo) / (hi - lo))
    }

    /// Whether the file has clips of its own.
    pub fn has_clips(&self) -> bool {
        !self.clips.is_empty()
    }

    /// The file's clips.
    pub fn clips(&self) -> Vec<ClipInfo> {
        self.clips
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let start = c
                    .channels
                    .iter()
                    .map(|ch| ch.times[0])
                    .fold(f64::INFINITY, f64::min);
                let end = c
                    .channels
                    .iter()
                    .map(|ch| *ch.times.last().unwrap())
                    .fold(f64::NEG_INFINITY, f64::max);
                ClipInfo {
                    index: i,
                    name: c.name.clone(),
                    start,
                    end,
                    channels: c.channels.len(),
                }
            })
            .collect()
    }

    /// Whether any primitive is skinned.
    pub fn is_skinned(&self) -> bool {
        self.prims.iter().any(|p| p.skin.is_some())
    }

    /// Vertices in file order (the static reader's count).
    pub fn vertex_count(&self) -> usize {
        self.vertex_count
    }

    fn pose(&self, clip: Option<usize>, t: f64) -> Pose {
        let mut trs = self.rest.clone();
        let mut weights = self.default_weights.clone();
        let mut moved = vec![false; trs.len()];
        if let Some(c) = clip {
            for ch in &self.clips[c].channels {
                moved[ch.node] = true;
                match (&ch.values, ch.property) {
                    (Values::Vec3(v), Property::Translation) => {
                        trs[ch.node].0 = sample_vec3(ch, v, t)
                    }
                    (Values::Vec3(v), Property::Scale) => trs[ch.node].2 = sample_vec3(ch, v, t),
                    (Values::Quat(q), Property::Rotation) => trs[ch.node].1 = sample_quat(ch, q, t),
                    (Values::Weights(w, per), Property::MorphTargetWeights) => {
                        weights[ch.node] = sample_weights(ch, w, *per, t)
                    }
                    _ => {}
                }
            }
        }
        let n = trs.len();
        let mut world: Vec<Option<DMat4>> = vec![None; n];
        let local: Vec<DMat4> = (0..n)
            .map(|i| {
                let (t, r, s) = trs[i];
                if moved[i] || self.bone_scale[i] != 1.0 {
                    DMat4::from_scale_rotation_translation(s, r, t * self.bone_scale[i])
                } else {
                    self.rest_matrix[i]
                }
            })
            .collect();
        fn resolve(
            i: usize,
            local: &[DMat4],
            parent: &[Option<usize>],
            attach: &[Option<(usize, DMat4)>],
            world: &mut [Option<DMat4>],
        ) -> DMat4 {
            if let Some(m) = world[i] {
                return m;
            }
            let mut m = match parent[i] {
                Some(p) => resolve(p, local, parent, attach, world) * local[i],
                None => local[i],
            };
            // An attached joint keeps its own animated orientation and takes its position from
            // the joint it is attached to.
            if let Some((t, off)) = attach[i] {
                m.w_axis = (resolve(t, local, parent, attach, world) * off).w_axis;
            }
            world[i] = Some(m);
            m
        }
        let world = (0..n)
            .map(|i| resolve(i, &local, &self.parent, &self.attach, &mut world))
            .collect();
        Pose { world, weights }
    }

    /// File-order vertex positions at time `t` of clip `clip` (`None`: the rest transforms).
    pub fn positions_at(&self, clip: Option<usize>, t: f64) -> Vec<[f64; 3]> {
        let pose = self.pose(clip, t);
        self.skin_pose(&pose, |_, skin, j| {
            pose.world[self.skins[skin].joints[j]] * self.skins[skin].ibm[j]
        })
    }

    /// File-order positions with every joint at its bind transform (`World(joint) = World(mesh
    /// node) · IBM⁻¹`): the mesh as stored, under its node's world transform.
    pub fn bind_positions(&self) -> Vec<[f64; 3]> {
        let pose = self.pose(None, 0.0);
        if self.bone_scale.iter().all(|&b| b == 1.0) {
            // Through the skinning path: every joint matrix World(joint) · IBM is World(mesh node).
            return self.skin_pose(&pose, |node, _, _| pose.world[node]);
        }
        // A scaled skeleton: the bind skeleton World_bind(j) = World(mesh node) · IBM_j⁻¹ with
        // each bone's translation (relative to its parent joint) scaled, composed top-down;
        // attached joints follow their target.
        self.skin_pose(&pose, |node, skin, j| {
            let sk = &self.skins[skin];
            let bind = |jj: usize| pose.world[node] * sk.ibm[jj].inverse();
            fn scaled(
                a: &AnimatedGltf,
                sk: &Skin,
                bind: &dyn Fn(usize) -> DMat4,
                j: usize,
                depth: usize,
            ) -> DMat4 {
                let nj = sk.joints[j];
                let slot = |n: usize| sk.joints.iter().position(|&x| x == n);
                if depth > sk.joints.len() {
                    return bind(j);
                }
                if let Some((t, off)) = a.attach[nj] {
                    if let Some(ts) = slot(t) {
                        let mut m = bind(j);
                        m.w_axis = (scaled(a, sk, bind, ts, depth + 1) * off).w_axis;
                        return m;
                    }
                }
                match a.parent[nj].and_then(slot) {
                    Some(p) => {
                        let mut local = bind(p).inverse() * bind(j);
                        local.w_axis = (local.w_axis.truncate() * a.bone_scale[nj]).extend(1.0);
                        scaled(a, sk, bind, p, depth + 1) * local
                    }
                    None => bind(j),
                }
            }
            scaled(self, sk, &bind, j, 0) * sk.ibm[j]
        })
    }

    /// A new identity: this skeleton with its segments scaled (bone lengths of legs, neck,
    /// spine, tail and head by their factors; joints classified by name, see [`Segment`]) and
    /// the skinned geometry's girth scaled about each vertex's dominant bone.
    /// Identity factors return the skeleton unchanged. Otherwise, weighted joints outside the
    /// deforming hierarchy (IK-driven feet) keep their own animated orientation but take their
    /// position from the nearest joint of the hierarchy, so longer legs carry them.
    pub fn augmented(&self, s: &SkeletonScale) -> AnimatedGltf {
        let mut a = self.clone();
        if *s == SkeletonScale::default() {
            return a;
        }
        for (i, p) in self.parent.iter().enumerate() {
            if let Some(p) = p {
                let is_joint = self
                    .skins
                    .iter()
                    .any(|sk| sk.joints.contains(p) && sk.joints.contains(&i));
                if is_joint {
                    a.bone_scale[i] = s.factor(Segment::of(&self.names[*p]));
                }
            }
        }
        // Weighted joints outside the deforming hierarchy (Quaternius feet hang on IK controls
        // under the armature root) follow the nearest joint of the main tree rigidly, their
        // offset scaled like that joint's segment, so longer legs carry the hooves down.
        let mut weighted = vec![false; self.parent.len()];
        for p in &self.prims {
            if let Some(si) = p.skin {
                for inf in &p.influences {
                    for &(j, _) in inf {
                        weighted[self.skins[si].joints[j as usize]] = true;
                    }
                }
            }
        }
        for sk in &self.skins {
            let in_skin = |n: usize| sk.joints.contains(&n);
            let has_weighted_ancestor = |mut n: usize| {
                while let Some(p) = self.parent[n].filter(|&p| in_skin(p)) {
                    if weighted[p] {
                        return true;
                    }
                    n = p;
                }
                false
            };
            let roots: Vec<usize> = sk
                .joints
                .iter()
                .copied()
                .filter(|&n| weighted[n] && !has_weighted_ancestor(n))
                .collect();
            if roots.len() < 2 {
                continue;
            }
            let descendants = |r: usize| {
                sk.joints
                    .iter()
                    .filter(|&&n| {
                        weighted[n] && {
                            let mut m = n;
                            let mut hit = m == r;
                            while let Some(p) = self.parent[m] {
                                if p == r {
                                    hit = true;
                                }
                                m = p;
                            }
                            hit
                        }
                    })
                    .count()
            };
            let main = *roots.iter().max_by_key(|&&r| descendants(r)).unwrap();
            let slot = |n: usize| sk.joints.iter().position(|&x| x == n).unwrap();
            let bind_pos = |n: usize| sk.ibm[slot(n)].inverse().transform_point3(DVec3::ZERO);
            let main_tree: Vec<usize> = sk
                .joints
                .iter()
                .copied()
                .filter(|&n| {
                    weighted[n] && {
                        let mut m = n;
                        let mut hit = m == main;
                        while let Some(p) = self.parent[m] {
                            if p == main {
                                hit = true;
                            }
                            m = p;
                        }
                        hit
                    }
                })
                .collect();
            for &d in roots.iter().filter(|&&r| r != main) {
                let target = *main_tree
                    .iter()
                    .min_by(|&&x, &&y| {
                        (bind_pos(x) - bind_pos(d))
                            .length()
                            .total_cmp(&(bind_pos(y) - bind_pos(d)).length())
                    })
                    .unwrap();
                let mut off = sk.ibm[slot(target)] * sk.ibm[slot(d)].inverse();
                off.w_axis = (off.w_axis.truncate() * s.factor(Segment::of(&self.names[target])))
                    .extend(1.0);
                a.attach[d] = Some((target, off));
            }
        }
        // In bind (mesh) space, before skinning, so every frame agrees: girth about each
        // vertex's dominant bone, and the length of terminal bones (a lower leg, a tail tip:
        // no child joint whose translation could carry it) along their parent → joint axis.
        for prim in &mut a.prims {
            let Some(si) = prim.skin else { continue };
            let sk = &self.skins[si];
            let pos: Vec<DVec3> = sk
                .ibm
                .iter()
                .map(|m| m.inverse().transform_point3(DVec3::ZERO))
                .collect();
            let child: Vec<Option<usize>> = (0..sk.joints.len())
                .map(|j| {
                    (0..sk.joints.len()).find(|&c| self.parent[sk.joints[c]] == Some(sk.joints[j]))
                })
                .collect();
            let parent: Vec<Option<usize>> = (0..sk.joints.len())
                .map(|j| {
                    self.parent[sk.joints[j]].and_then(|p| sk.joints.iter().position(|&x| x == p))
                })
                .collect();
            for (v, inf) in prim.base.iter_mut().zip(&prim.influences) {
                let Some(&(j, _)) = inf.iter().max_by(|a, b| a.1.total_cmp(&b.1)) else {
                    continue;
                };
                let j = j as usize;
                let seg = Segment::of(&self.names[sk.joints[j]]);
                let a0 = pos[j];
                if child[j].is_none() && s.factor(seg) != 1.0 {
                    if let Some(p) = parent[j] {
                        let u = (a0 - pos[p]).normalize_or_zero();
                        *v += u * ((*v - a0).dot(u) * (s.factor(seg) - 1.0));
                    }
                }
                if s.girth != 1.0 && seg != Segment::Head {
                    let c = match child[j] {
                        Some(cj) => {
                            let d = pos[cj] - a0;
                            let t = if d.length_squared() > 0.0 {
                                ((*v - a0).dot(d) / d.length_squared()).clamp(0.0, 1.0)
                            } else {
                                0.0
                            };
                            a0 + d * t
                        }
                        None => a0,
                    };
                    // Radial part only: keep the component along the bone.
                    let axis = match child[j] {
                        Some(cj) => (pos[cj] - a0).normalize_or_zero(),
                        None => parent[j]
                            .map(|p| (a0 - pos[p]).normalize_or_zero())
                            .unwrap_or(DVec3::ZERO),
                    };
                    let r = *v - c;
                    let radial = r - axis * r.dot(axis);
                    *v += radial * (s.girth - 1.0);
                }
            }
        }
        a
    }

    fn morphed(&self, p: &Prim, pose: &Pose) -> Vec<DVec3> {
        let w = &pose.weights[p.node];
        let mut v = p.base.clone();
        for (m, d) in p.targets.iter().enumerate() {
            let wm = w.get(m).copied().unwrap_or(0.0);
            if wm != 0.0 {
                for (x, dx) in v.iter_mut().zip(d) {
                    *x += wm * *dx;
                }
            }
        }
        v
    }

    fn skin_pose(
        &self,
        pose: &Pose,
        joint_matrix: impl Fn(usize, usize, usize) -> DMat4,
    ) -> Vec<[f64; 3]> {
        let mut out = Vec::with_capacity(self.vertex_count);
        for p in &self.prims {
            let v = self.morphed(p, pose);
            match p.skin {
                None => {
                    let m = pose.world[p.node];
                    out.extend(v.iter().map(|&x| m.transform_point3(x).to_array()));
                }
                Some(s) => {
                    let mats: Vec<DMat4> = (0..self.skins[s].joints.len())
                        .map(|j| joint_matrix(p.node, s, j))
                        .collect();
                    for (x, inf) in v.iter().zip(&p.influences) {
                        let mut y = DVec3::ZERO;
                        for &(j, w) in inf {
                            y += w * mats[j as usize].transform_point3(*x);
                        }
                        out.push(y.to_array());
                    }
                }
            }
        }
        out
    }

    /// Frames of clip `clip` at `fps` frames per second, from its first to its last key
    /// (`⌊duration · fps⌋ + 1` frames), each in file vertex order.
    pub fn sample(&self, clip: usize, fps: f64) -> Result<Vec<Vec<[f64; 3]>>, MeshError> {
        let info = self.clips().into_iter().nth(clip).ok_or_else(|| {
            MeshError::format(
                &self.path,
                "animations",
                format!("a clip number below {}, found {clip}", self.clips.len()),
            )
        })?;
        if !(fps > 0.0 && fps.is_finite()) {
            return Err(MeshError::format(
                &self.path,
                "frame rate",
                format!("a positive frame rate, found {fps}"),
            ));
        }
        let frames = ((info.end - info.start) * fps + 1e-9).floor() as usize + 1;
        Ok((0..frames)
            .map(|i| self.positions_at(Some(clip), info.start + i as f64 / fps))
            .collect())
    }
}

/// The key interval of `t` and the fraction within it.
fn locate(times: &[f64], t: f64) -> (usize, usize, f64, f64) {
    let last = times.len() - 1;
    if t <= times[0] {
        return (0, 0, 0.0, 0.0);
    }
    if t >= times[last] {
        return (last, last, 0.0, 0.0);
    }
    let i = times.partition_point(|&x| x <= t) - 1;
    let dt = times[i + 1] - times[i];
    let u = if dt > 0.0 { (t - times[i]) / dt } else { 0.0 };
    (i, i + 1, u, dt)
}

fn hermite<T>(p0: T, m0: T, p1: T, m1: T, u: f64, dt: f64) -> T
where
    T: std::ops::Mul<f64, Output = T> + std::ops::Add<Output = T>,
{
    let (u2, u3) = (u * u, u * u * u);
    p0 * (2.0 * u3 - 3.0 * u2 + 1.0)
        + m0 * ((u3 - 2.0 * u2 + u) * dt)
        + p1 * (-2.0 * u3 + 3.0 * u2)
        + m1 * ((u3 - u2) * dt)
}

fn sample_vec3(ch: &Channel, v: &[DVec3], t: f64) -> DVec3 {
    let (i, j, u, dt) = locate(&ch.times, t);
    match ch.interpolation {
        Interpolation::Step => v[i],
        Interpolation::Linear => v[i].lerp(v[j], u),
        // Keys are (in-tangent, value, out-tangent).
        Interpolation::CubicSpline => {
            if i == j {
                v[3 * i + 1]
            } else {
                hermite(v[3 * i + 1], v[3 * i + 2], v[3 * j + 1], v[3 * j], u, dt)
            }
        }
    }
}

fn sample_quat(ch: &Channel, q: &[DQuat], t: f64) -> DQuat {
    let (i, j, u, dt) = locate(&ch.times, t);
    match ch.interpolation {
        Interpolation::Step => q[i].normalize(),
        Interpolation::Linear => q[i].normalize().slerp(q[j].normalize(), u),
        Interpolation::CubicSpline => {
            if i == j {
                q[3 * i + 1].normalize()
            } else {
                let h = hermite(
                    DQuatV(q[3 * i + 1]),
                    DQuatV(q[3 * i + 2]),
                    DQuatV(q[3 * j + 1]),
                    DQuatV(q[3 * j]),
                    u,
                    dt,
                );
                h.0.normalize()
            }
        }
    }
}

fn sample_weights(ch: &Channel, w: &[f64], per: usize, t: f64) -> Vec<f64> {
    let (i, j, u, dt) = locate(&ch.times, t);
    let key = |k: usize, part: usize, stride: usize| -> &[f64] {
        &w[(stride * k + part) * per..(stride * k + part + 1) * per]
    };
    match ch.interpolation {
        Interpolation::Step => key(i, 0, 1).to_vec(),
        Interpolation::Linear => key(i, 0, 1)
            .iter()
            .zip(key(j, 0, 1))
            .map(|(a, b)| a + (b - a) * u)
            .collect(),
        Interpolation::CubicSpline => {
            if i == j {
                key(i, 1, 3).to_vec()
            } else {
                (0..per)
                    .map(|m| {
                        hermite(
                            key(i, 1, 3)[m],
                            key(i, 2, 3)[m],
                            key(j, 1, 3)[m],
                            key(j, 0, 3)[m],
                            u,
                            dt,
                        )
                    })
                    .collect()
            }
        }
    }
}

/// A quaternion as a 4-vector for the Hermite spline.
#[derive(Clone, Copy)]
struct DQuatV(DQuat);

impl std::ops::Mul<f64> for DQuatV {
    type Output = DQuatV;
    fn mul(self, s: f64) -> DQuatV {
        DQuatV(DQuat::from_vec4(glam::DVec4::from(self.0) * s))
    }
}

impl std::ops::Add for DQuatV {
    type Output = DQuatV;
    fn add(self, o: DQuatV) -> DQuatV {
        DQuatV(DQuat::from_vec4(
            glam::DVec4::from(self.0) + glam::DVec4::from(o.0),
        ))
    }
}

/// Body segments of a skeleton, from joint names (case-insensitive, first match): `leg`,
/// `foot`, `arm`, `hand`, `hoof`, `paw` → legs; `tail`; `neck`; `head`, `ear`, `jaw`; `spine`,
/// `torso`, `back`, `hip`, `chest`, `pelvis`, `body` → spine; anything else (shoulders, IK and
/// pole targets, roots) keeps its bones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Segment {
    Leg,
    Tail,
    Neck,
    Head,
    Spine,
    Other,
}

impl Segment {
    pub fn of(name: &str) -> Segment {
        let n = name.to_lowercase();
        let has = |w: &[&str]| w.iter().any(|x| n.contains(x));
        if has(&["pole", "ik", "target"]) {
            Segment::Other
        } else if has(&["leg", "foot", "arm", "hand", "hoof", "paw"]) {
            Segment::Leg
        } else if has(&["tail"]) {
            Segment::Tail
        } else if has(&["neck"]) {
            Segment::Neck
        } else if has(&["head", "ear", "jaw"]) {
            Segment::Head
        } else if has(&["spine", "torso", "back", "hip", "chest", "pelvis", "body"]) {
            Segment::Spine
        } else {
            Segment::Other
        }
    }
}

/// Segment length factors and girth for [`AnimatedGltf::augmented`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkeletonScale {
    pub leg: f64,
    pub neck: f64,
    pub spine: f64,
    pub tail: f64,
    pub head: f64,
    pub girth: f64,
}

impl Default for SkeletonScale {
    fn default() -> Self {
        Self {
            leg: 1.0,
            neck: 1.0,
            spine: 1.0,
            tail: 1.0,
            head: 1.0,
            girth: 1.0,
        }
    }
}

impl SkeletonScale {
    fn factor(&self, s: Segment) -> f64 {
        match s {
            Segment::Leg => self.leg,
            Segment::Neck => self.neck,
            Segment::Spine => self.spine,
            Segment::Tail => self.tail,
            Segment::Head => self.head,
            Segment::Other => 1.0,
        }
    }

    /// A seeded random draw: legs 0.8–1.25, neck 0.8–1.3, spine 0.85–1.2, tail 0.6–1.5, head
    /// 0.85–1.2, girth 0.85–1.2 (uniform), the `index`-th draw of `seed`.
    pub fn random(seed: u64, index: u64) -> SkeletonScale {
        let g = crate::util::rng::SplitMix64::new(seed ^ 0xa076_1d64_78bd_642f);
        let u =
            |k: u64, lo: f64, hi: f64| lo + (hi - lo) * 0.5 * (g.uniform_pm1(index * 8 + k) + 1.0);
        SkeletonScale {
            leg: u(0, 0.8, 1.25),
            neck: u(1, 0.8, 1.3),
            spine: u(2, 0.85, 1.2),
            tail: u(3, 0.6, 1.5),
            head: u(4, 0.85, 1.2),
            girth: u(5, 0.85, 1.2),
        }
    }
}
