//! GLB (binary glTF 2.0) output of an animation, two ways:
//!
//! - [`write_morph`]: the rest mesh plus one **morph target per frame** (position and normal
//!   offsets) and a clip that steps the one-hot target weights through the frames with linear
//!   interpolation, so playback between frames blends neighbouring frames exactly as the
//!   positions would. Plays in every glTF viewer; large (two vec3 per vertex per frame).
//! - [`write_skinned`]: the deformation graph as a **skeleton** — one joint per node at `g_j`,
//!   inverse bind matrices `T(−g_j)`, skin weights `w_ij` (4 per vertex, `JOINTS_0`/`WEIGHTS_0`)
//!   and per frame the joint's translation `g_j + t_j` and rotation `R_j`, so that the joint
//!   matrix `T(g_j + t_j) R_j T(−g_j)` applied with the weights is Eq. 12. Small, retargetable
//!   and editable in Blender.
//!
//! Both carry the input's topology ([`ExportTopology`]): its vertices, triangles per group (one
//! material each, named after the group), texture coordinates and vertex colours. Files are
//! written atomically.

use std::io::Write;
use std::path::Path;

use serde_json::{json, Value};

use super::topology::ExportTopology;
use crate::util::write::write_atomic;

/// What both exports share: the topology, the rest positions (per export vertex, the input's
/// frame) and the clip's name and frame rate.
pub struct Scene<'a> {
    pub topology: &'a ExportTopology,
    pub rest: &'a [[f32; 3]],
    pub name: &'a str,
    pub fps: f64,
    /// Free-form text for `asset.extras` (how it was made).
    pub extras: Value,
}

/// The skeleton of [`write_skinned`]: joints at rest, 4 influences per export vertex and
/// per-frame joint transforms, all in the input's frame.
pub struct Skeleton<'a> {
    pub joints: &'a [[f32; 3]],
    /// Export-vertex × 4 joint indices and weights (weights sum to one).
    pub influences: &'a [[u32; 4]],
    pub weights: &'a [[f32; 4]],
    /// Frames × joints: translation `g_j + t_j` and unit quaternion `(x, y, z, w)` of `R_j`.
    pub translations: &'a [[f32; 3]],
    pub rotations: &'a [[f32; 4]],
    pub frames: usize,
}

/// The binary chunk and its buffer views / accessors, built together.
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;

impl Builder {
    fn new() -> Self {
        Builder {
            bin: Vec::new(),
            views: Vec::new(),
            accessors: Vec::new(),
        }
    }

    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let mut v = json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    /// A float accessor of `comps` components (1..4) per element; `bounds` adds min/max.
    fn floats(&mut self, data: &[f32], comps: usize, target: Option<u32>, bounds: bool) -> usize {
        let view = self.view(bytemuck::cast_slice(data), target);
        let kind = ["SCALAR", "VEC2", "VEC3", "VEC4"][comps - 1];
        let mut a = json!({"bufferView": view, "componentType": 5126, "count": data.len() / comps, "type": kind});
        if bounds {
            let mut lo = vec![f32::INFINITY; comps];
            let mut hi = vec![f32::NEG_INFINITY; comps];
            for e in data.chunks_exact(comps) {
                for c in 0..comps {
                    lo[c] = lo[c].min(e[c]);
                    hi[c] = hi[c].max(e[c]);
                }
            }
            a["min"] = json!(lo);
            a["max"] = json!(hi);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn indices(&mut self, tris: &[[u32; 3]]) -> usize {
        let flat: Vec<u32> = tris.iter().flatten().copied().collect();
        let view = self.view(bytemuck::cast_slice(&flat), Some(ELEMENT_ARRAY_BUFFER));
        self.accessors.push(json!({"bufferView": view, "componentType": 5125, "count": flat.len(), "type": "SCALAR"}));
        self.accessors.len() - 1
    }

    fn joints(&mut self, j: &[[u32; 4]], wide: bool) -> usize {
        let (bytes, ct): (Vec<u8>, u32) = if wide {
            (
                j.iter()
                    .flatten()
                    .flat_map(|&x| (x as u16).to_le_bytes())
                    .collect(),
                5123,
            )
        } else {
            (j.iter().flatten().map(|&x| x as u8).collect(), 5121)
        };
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        self.accessors.push(
            json!({"bufferView": view, "componentType": ct, "count": j.len(), "type": "VEC4"}),
        );
        self.accessors.len() - 1
    }
}

fn flat3(v: &[[f32; 3]]) -> Vec<f32> {
    v.iter().flatten().copied().collect()
}

/// The attributes every primitive shares, the materials and the primitives.
fn mesh_parts<'a>(
    b: &mut Builder,
    scene: &Scene<'a>,
    normals: &[[f32; 3]],
) -> (Value, Vec<Value>, Vec<Value>) {
    let top = scene.topology;
    let mut attrs = json!({
        "POSITION": b.floats(&flat3(scene.rest), 3, Some(ARRAY_BUFFER), true),
        "NORMAL": b.floats(&flat3(normals), 3, Some(ARRAY_BUFFER), false),
    });
    if !top.texcoords.is_empty() {
        let uv: Vec<f32> = top.texcoords.iter().flatten().copied().collect();
        attrs["TEXCOORD_0"] = json!(b.floats(&uv, 2, Some(ARRAY_BUFFER), false));
    }
    if let Some(c) = &top.colors {
        attrs["COLOR_0"] = json!(b.floats(&flat3(c), 3, Some(ARRAY_BUFFER), false));
    }
    let mut materials = Vec::new();
    let mut prims = Vec::new();
    let mut images: Vec<Value> = Vec::new();
    let mut textures: Vec<Value> = Vec::new();
    let mut stored: Vec<&[u8]> = Vec::new();
    for (i, (name, tris)) in top.primitives.iter().enumerate() {
        let idx = b.indices(tris);
        let label = if name.is_empty() {
            format!("material {i}")
        } else {
            name.clone()
        };
        let mat = match top.materials.get(i).and_then(|m| m.as_ref()) {
            None => {
                json!({"name": label, "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.8, 0.8, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.8}, "doubleSided": true})
            }
            Some(m) => {
                let mut pbr = json!({"baseColorFactor": m.base_color, "metallicFactor": m.metallic, "roughnessFactor": m.roughness});
                let mut mj = json!({"name": m.name, "doubleSided": m.double_sided});
                if !top.texcoords.is_empty() {
                    // One image and texture per distinct file image.
                    let mut tex = |img: &'a crate::mesh::Image| -> usize {
                        match stored.iter().position(|s| *s == img.bytes.as_slice()) {
                            Some(t) => t,
                            None => {
                                let view = b.view(&img.bytes, None);
                                images.push(json!({"bufferView": view, "mimeType": img.mime}));
                                textures.push(json!({"source": images.len() - 1, "sampler": 0}));
                                stored.push(&img.bytes);
                                textures.len() - 1
                            }
                        }
                    };
                    if let Some(img) = &m.base_color_texture {
                        pbr["baseColorTexture"] = json!({"index": tex(img), "texCoord": 0});
                    }
                    if let Some(img) = &m.metallic_roughness_texture {
                        pbr["metallicRoughnessTexture"] = json!({"index": tex(img), "texCoord": 0});
                    }
                    if let Some((img, scale)) = &m.normal_texture {
                        mj["normalTexture"] =
                            json!({"index": tex(img), "texCoord": 0, "scale": scale});
                    }
                    if let Some((img, strength)) = &m.occlusion_texture {
                        mj["occlusionTexture"] =
                            json!({"index": tex(img), "texCoord": 0, "strength": strength});
                    }
                    if let Some(img) = &m.emissive_texture {
                        mj["emissiveTexture"] = json!({"index": tex(img), "texCoord": 0});
                    }
                }
                mj["pbrMetallicRoughness"] = pbr;
                if m.emissive != [0.0; 3] {
                    mj["emissiveFactor"] = json!(m.emissive);
                }
                if m.alpha_mode != "OPAQUE" {
                    mj["alphaMode"] = json!(m.alpha_mode);
                }
                if m.alpha_mode == "MASK" {
                    mj["alphaCutoff"] = json!(m.alpha_cutoff);
                }
                mj
            }
        };
        materials.push(mat);
        prims.push(json!({"attributes": attrs.clone(), "indices": idx, "material": i, "mode": 4}));
    }
    let textured = json!({"images": images, "textures": textures, "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}]});
    (textured, materials, prims)
}

/// Adds the images, textures and sampler of `textured` to a document that uses any.
fn add_textures(gltf: &mut Value, textured: Value) {
    if textured["images"].as_array().is_some_and(|a| !a.is_empty()) {
        for key in ["images", "textures", "samplers"] {
            gltf[key] = textured[key].clone();
        }
    }
}

fn times(b: &mut Builder, frames: usize, fps: f64) -> usize {
    let t: Vec<f32> = (0..frames).map(|f| (f as f64 / fps) as f32).collect();
    b.floats(&t, 1, None, true)
}

fn write_glb(path: &Path, gltf: &Value, bin: &[u8]) -> std::io::Result<()> {
    let mut js = serde_json::to_vec(gltf).expect("json");
    while js.len() % 4 != 0 {
        js.push(b' ');
    }
    let mut bin = bin.to_vec();
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let total = 12 + 8 + js.len() + 8 + bin.len();
    if total > u32::MAX as usize {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{total} bytes: a GLB holds at most 4 GiB (fewer frames, or the skinned GLB, which stores no per-frame vertices)"),
        ));
    }
    write_atomic(path, |w: &mut dyn Write| {
        w.write_all(b"glTF")?;
        w.write_all(&2u32.to_le_bytes())?;
        w.write_all(&(total as u32).to_le_bytes())?;
        w.write_all(&(js.len() as u32).to_le_bytes())?;
        w.write_all(b"JSON")?;
        w.write_all(&js)?;
        w.write_all(&(bin.len() as u32).to_le_bytes())?;
        w.write_all(b"BIN\0")?;
        w.write_all(&bin)
    })
}

fn asset(scene: &Scene<'_>) -> Value {
    json!({"version": "2.0", "generator": format!("spectralflow {}", env!("CARGO_PKG_VERSION")), "extras": scene.extras})
}

/// Writes the morph-target GLB: `frames` holds per-export-vertex positions of every frame
/// (`frames × n`, the input's frame).
pub fn write_morph(path: &Path, scene: &Scene<'_>, frames: &[[f32; 3]]) -> std::io::Result<()> {
    let n = scene.rest.len();
    let nf = frames.len() / n.max(1);
    let mut b = Builder::new();
    let rest_normals = scene.topology.normals(scene.rest);
    let (textured, materials, mut prims) = mesh_parts(&mut b, scene, &rest_normals);
    let mut targets = Vec::with_capacity(nf);
    for f in 0..nf {
        let p = &frames[f * n..(f + 1) * n];
        let dp: Vec<f32> = p
            .iter()
            .zip(scene.rest)
            .flat_map(|(a, r)| [a[0] - r[0], a[1] - r[1], a[2] - r[2]])
            .collect();
        let nrm = scene.topology.normals(p);
        let dn: Vec<f32> = nrm
            .iter()
            .zip(&rest_normals)
            .flat_map(|(a, r)| [a[0] - r[0], a[1] - r[1], a[2] - r[2]])
            .collect();
        targets.push(json!({"POSITION": b.floats(&dp, 3, Some(ARRAY_BUFFER), true), "NORMAL": b.floats(&dn, 3, Some(ARRAY_BUFFER), false)}));
    }
    for p in &mut prims {
        p["targets"] = json!(targets);
    }
    let input = times(&mut b, nf, scene.fps);
    let weights: Vec<f32> = (0..nf)
        .flat_map(|f| (0..nf).map(move |t| if t == f { 1.0 } else { 0.0 }))
        .collect();
    let output = b.floats(&weights, 1, None, false);
    let names: Vec<String> = (0..nf).map(|f| format!("frame {f}")).collect();
    let mut gltf = json!({
        "asset": asset(scene),
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": scene.name, "mesh": 0}],
        "meshes": [{"name": scene.name, "primitives": prims, "weights": vec![0.0; nf], "extras": {"targetNames": names}}],
        "materials": materials,
        "animations": [{"name": scene.name, "samplers": [{"input": input, "output": output, "interpolation": "LINEAR"}], "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": b.bin.len().next_multiple_of(4)}],
    });
    add_textures(&mut gltf, textured);
    write_glb(path, &gltf, &b.bin)
}

/// Writes the skinned GLB.
pub fn write_skinned(path: &Path, scene: &Scene<'_>, skel: &Skeleton<'_>) -> std::io::Result<()> {
    let m = skel.joints.len();
    let mut b = Builder::new();
    let rest_normals = scene.topology.normals(scene.rest);
    let (textured, materials, mut prims) = mesh_parts(&mut b, scene, &rest_normals);
    let joints = b.joints(skel.influences, m > 256);
    let wflat: Vec<f32> = skel.weights.iter().flatten().copied().collect();
    let weights = b.floats(&wflat, 4, Some(ARRAY_BUFFER), false);
    for p in &mut prims {
        p["attributes"]["JOINTS_0"] = json!(joints);
        p["attributes"]["WEIGHTS_0"] = json!(weights);
    }
    // Inverse bind matrices T(−g_j), column-major.
    let ibm: Vec<f32> = skel
        .joints
        .iter()
        .flat_map(|g| {
            [
                1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -g[0], -g[1], -g[2],
                1.0,
            ]
        })
        .collect();
    let ibm = {
        let view = b.view(bytemuck::cast_slice(&ibm), None);
        b.accessors
            .push(json!({"bufferView": view, "componentType": 5126, "count": m, "type": "MAT4"}));
        b.accessors.len() - 1
    };
    let input = times(&mut b, skel.frames, scene.fps);
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    for j in 0..m {
        let tr: Vec<f32> = (0..skel.frames)
            .flat_map(|f| skel.translations[f * m + j])
            .collect();
        let rot: Vec<f32> = (0..skel.frames)
            .flat_map(|f| skel.rotations[f * m + j])
            .collect();
        let (ta, ra) = (
            b.floats(&tr, 3, None, false),
            b.floats(&rot, 4, None, false),
        );
        for (acc, path) in [(ta, "translation"), (ra, "rotation")] {
            samplers.push(json!({"input": input, "output": acc, "interpolation": "LINEAR"}));
            channels.push(
                json!({"sampler": samplers.len() - 1, "target": {"node": 2 + j, "path": path}}),
            );
        }
    }
    let mut nodes = vec![
        json!({"name": scene.name, "mesh": 0, "skin": 0}),
        json!({"name": "deformation graph", "children": (2..2 + m).collect::<Vec<_>>()}),
    ];
    for (j, g) in skel.joints.iter().enumerate() {
        nodes.push(json!({"name": format!("node {j}"), "translation": g}));
    }
    let mut gltf = json!({
        "asset": asset(scene),
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": nodes,
        "meshes": [{"name": scene.name, "primitives": prims}],
        "skins": [{"name": "deformation graph", "joints": (2..2 + m).collect::<Vec<_>>(), "inverseBindMatrices": ibm, "skeleton": 1}],
        "materials": materials,
        "animations": [{"name": scene.name, "samplers": samplers, "channels": channels}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": b.bin.len().next_multiple_of(4)}],
    });
    add_textures(&mut gltf, textured);
    write_glb(path, &gltf, &b.bin)
}

/// The unit quaternion `(x, y, z, w)` of a proper rotation (row-major), Shepperd's method.
pub fn quaternion(r: &[f64; 9]) -> [f64; 4] {
    let (m00, m01, m02, m10, m11, m12, m20, m21, m22) =
        (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8]);
    let tr = m00 + m11 + m22;
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    };
    let l = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    q.map(|x| x / l)
}
