//! glTF 2.0 (`.gltf` with its buffers, or binary `.glb`): every triangle primitive of every
//! mesh in the default scene (or the first scene), with node transforms applied; a skinned
//! mesh in its bind pose: its stored vertices under its node's world transform. (A renderer
//! ignores a skinned node's own transform and poses the mesh by its joints; exporters such as
//! Blender's write the inverse bind matrices relative to the mesh node, so at bind time that is
//! where the mesh appears — the Quaternius animals are +Y up only this way. The ULRSSM golden
//! fox is built the same way.) Triangle strips and fans are converted; points and lines are skipped.
//! File vertex order: the primitives' vertices concatenated in scene traversal order.

use std::path::Path;

use base64::Engine;
use gltf::mesh::Mode;

use super::MeshError;
use crate::mesh::RawMesh;

pub(super) fn read(path: &Path, bytes: &[u8]) -> Result<RawMesh, MeshError> {
    // The gltf crate validates the document but not every accessor's byte range against its
    // buffer; a malformed file must give an error, never a panic.
    match std::panic::catch_unwind(|| read_checked(path, bytes)) {
        Ok(r) => r,
        Err(_) => Err(MeshError::format(
            path,
            "accessors",
            "accessor and buffer-view byte ranges inside their buffers",
        )),
    }
}

/// Parses a glTF document, loads its buffers and checks it ([`super::gltf_check`]) before any
/// of it is read: what every glTF reader here opens a file with.
pub(crate) fn open_document(
    path: &Path,
    bytes: &[u8],
) -> Result<(gltf::Gltf, Vec<Vec<u8>>), MeshError> {
    super::gltf_check::check(path, &super::gltf_check::json_of(path, bytes)?)?;
    let gltf = gltf::Gltf::from_slice(bytes).map_err(|e| {
        MeshError::format(
            path,
            "glTF document",
            format!("a valid glTF 2.0 / GLB file ({e})"),
        )
    })?;
    // Each buffer holds at least its declared byteLength (checked here), which the views were
    // checked against.
    let buffers = load_buffers(path, &gltf)?;
    Ok((gltf, buffers))
}

fn read_checked(path: &Path, bytes: &[u8]) -> Result<RawMesh, MeshError> {
    let (gltf, buffers) = open_document(path, bytes)?;
    let doc = &gltf.document;
    let scene = doc.default_scene().or_else(|| doc.scenes().next());
    let mut raw = RawMesh::default();
    let mut any_color = false;
    let mut colors: Vec<[f32; 3]> = Vec::new();
    let mut uvs: Vec<[f32; 2]> = Vec::new();
    let mut any_uv = false;
    let mut stack: Vec<(gltf::Node, glam::DMat4)> = match &scene {
        Some(s) => s.nodes().map(|n| (n, glam::DMat4::IDENTITY)).collect(),
        None => Vec::new(),
    };
    stack.reverse();
    while let Some((node, parent)) = stack.pop() {
        let local = local_matrix(&node);
        let world = parent * local;
        if let Some(mesh) = node.mesh() {
            let xf = world;
            for (pi, prim) in mesh.primitives().enumerate() {
                let place = format!(
                    "mesh {} ('{}') primitive {pi}",
                    mesh.index(),
                    mesh.name().unwrap_or("")
                );
                if !matches!(
                    prim.mode(),
                    Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
                ) {
                    continue;
                }
                let reader = prim.reader(|b| buffers.get(b.index()).map(|v| v.as_slice()));
                let Some(pos) = reader.read_positions() else {
                    return Err(MeshError::format(path, place, "a POSITION attribute"));
                };
                let base = raw.positions.len() as u32;
                let pos: Vec<[f32; 3]> = pos.collect();
                for (vi, p) in pos.iter().enumerate() {
                    let q = xf.transform_point3(glam::DVec3::new(
                        p[0] as f64,
                        p[1] as f64,
                        p[2] as f64,
                    ));
                    if !q.is_finite() {
                        return Err(MeshError::format(
                            path,
                            format!("{place} vertex {vi}"),
                            format!("finite coordinates, found {p:?}"),
                        ));
                    }
                    raw.positions.push(q.to_array());
                }
                let nv = pos.len() as u32;
                let idx: Vec<u32> = match reader.read_indices() {
                    Some(i) => i.into_u32().collect(),
                    None => (0..nv).collect(),
                };
                if let Some(&bad) = idx.iter().find(|&&i| i >= nv) {
                    return Err(MeshError::format(
                        path,
                        place,
                        format!("indices below the primitive's {nv} vertices, found {bad}"),
                    ));
                }
                let tris = triangles(prim.mode(), &idx);
                // A mirroring transform flips winding; keep faces outward.
                let flip = xf.determinant() < 0.0;
                let group = group_id(
                    &mut raw,
                    &format!(
                        "material {}",
                        prim.material()
                            .index()
                            .map(|i| i.to_string())
                            .unwrap_or("default".into())
                    ),
                );
                if raw.materials.len() <= group as usize {
                    raw.materials.resize(group as usize + 1, None);
                    raw.materials[group as usize] =
                        Some(material(path, &prim.material(), &buffers));
                }
                for t in tris {
                    let t = if flip { [t[0], t[2], t[1]] } else { t };
                    raw.triangles.push([base + t[0], base + t[1], base + t[2]]);
                    raw.triangle_groups.push(group);
                }
                colors.resize(base as usize, [1.0; 3]);
                match reader.read_colors(0) {
                    Some(c) => {
                        any_color = true;
                        colors.extend(c.into_rgb_f32());
                    }
                    None => {
                        let f = prim.material().pbr_metallic_roughness().base_color_factor();
                        colors.extend(std::iter::repeat_n([f[0], f[1], f[2]], nv as usize));
                    }
                }
                colors.resize((base + nv) as usize, [1.0; 3]);
                uvs.resize(base as usize, [0.0; 2]);
                if let Some(t) = reader.read_tex_coords(0) {
                    any_uv = true;
                    uvs.extend(t.into_f32());
                }
                uvs.resize((base + nv) as usize, [0.0; 2]);
            }
        }
        for c in node.children().collect::<Vec<_>>().into_iter().rev() {
            stack.push((c, world));
        }
    }
    if raw.positions.is_empty() {
        return Err(MeshError::format(
            path,
            "scene",
            format!("at least one mesh with triangles; the file has {} meshes, none with triangles in its scene", doc.meshes().count()),
        ));
    }
    if any_color || doc.materials().count() > 1 {
        raw.colors = Some(colors);
        raw.colors_from_materials = !any_color;
    }
    if any_uv {
        raw.texcoords = uvs;
        raw.texcoords_top_left = true;
    }
    Ok(raw)
}

/// What an export carries of a glTF material: factors and the images of its maps bound to
/// `TEXCOORD_0` (their bytes as stored: a buffer view, a data URI or a file beside the
/// document). An image that cannot be read, or that is neither PNG nor JPEG, is left out (the
/// factors stay).
fn material(path: &Path, m: &gltf::Material, buffers: &[Vec<u8>]) -> crate::mesh::Material {
    let image = |tex: gltf::Texture, set: u32| -> Option<crate::mesh::Image> {
        if set != 0 {
            return None;
        }
        let bytes = match tex.source().source() {
            gltf::image::Source::View { view, .. } => {
                let b = buffers.get(view.buffer().index())?;
                b.get(view.offset()..view.offset() + view.length())?
                    .to_vec()
            }
            gltf::image::Source::Uri { uri, .. } => match uri.strip_prefix("data:") {
                Some(rest) => base64::engine::general_purpose::STANDARD
                    .decode(rest.split_once(";base64,")?.1)
                    .ok()?,
                None => super::gltf_check::read_external(path, "image", uri, None).ok()?,
            },
        };
        let mime = crate::mesh::Image::sniff(&bytes)?.to_string();
        Some(crate::mesh::Image { bytes, mime })
    };
    let pbr = m.pbr_metallic_roughness();
    let name = m.name().map(str::to_string).unwrap_or_else(|| {
        format!(
            "material {}",
            m.index().map(|i| i.to_string()).unwrap_or("default".into())
        )
    });
    let mut out = crate::mesh::Material::flat(&name, pbr.base_color_factor());
    out.metallic = pbr.metallic_factor();
    out.roughness = pbr.roughness_factor();
    out.double_sided = m.double_sided();
    out.alpha_mode = match m.alpha_mode() {
        gltf::material::AlphaMode::Opaque => "OPAQUE",
        gltf::material::AlphaMode::Mask => "MASK",
        gltf::material::AlphaMode::Blend => "BLEND",
    }
    .into();
    out.alpha_cutoff = m.alpha_cutoff().unwrap_or(0.5);
    out.emissive = m.emissive_factor();
    out.base_color_texture = pbr
        .base_color_texture()
        .and_then(|i| image(i.texture(), i.tex_coord()));
    out.metallic_roughness_texture = pbr
        .metallic_roughness_texture()
        .and_then(|i| image(i.texture(), i.tex_coord()));
    out.normal_texture = m
        .normal_texture()
        .and_then(|i| Some((image(i.texture(), i.tex_coord())?, i.scale())));
    out.occlusion_texture = m
        .occlusion_texture()
        .and_then(|i| Some((image(i.texture(), i.tex_coord())?, i.strength())));
    out.emissive_texture = m
        .emissive_texture()
        .and_then(|i| image(i.texture(), i.tex_coord()));
    out
}

/// A node's local transform in f64: its matrix as given, or its translation · rotation · scale
/// composed in f64 (the animated reader composes the same way, so both agree to rounding).
pub(crate) fn local_matrix(node: &gltf::Node) -> glam::DMat4 {
    match node.transform() {
        gltf::scene::Transform::Matrix { matrix } => {
            glam::DMat4::from_cols_array_2d(&matrix.map(|c| c.map(|x| x as f64)))
        }
        gltf::scene::Transform::Decomposed {
            translation: t,
            rotation: r,
            scale: sc,
        } => glam::DMat4::from_scale_rotation_translation(
            glam::DVec3::from(sc.map(|x| x as f64)),
            glam::DQuat::from_array(r.map(|x| x as f64)).normalize(),
            glam::DVec3::from(t.map(|x| x as f64)),
        ),
    }
}

fn group_id(raw: &mut RawMesh, name: &str) -> u32 {
    match raw.groups.iter().position(|g| g == name) {
        Some(i) => i as u32,
        None => {
            raw.groups.push(name.to_string());
            (raw.groups.len() - 1) as u32
        }
    }
}

fn triangles(mode: Mode, idx: &[u32]) -> Vec<[u32; 3]> {
    match mode {
        Mode::Triangles => idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        Mode::TriangleStrip => (0..idx.len().saturating_sub(2))
            .map(|i| {
                if i % 2 == 0 {
                    [idx[i], idx[i + 1], idx[i + 2]]
                } else {
                    [idx[i + 1], idx[i], idx[i + 2]]
                }
            })
            .collect(),
        Mode::TriangleFan => (1..idx.len().saturating_sub(1))
            .map(|i| [idx[0], idx[i], idx[i + 1]])
            .collect(),
        _ => Vec::new(),
    }
}

pub(crate) fn load_buffers(path: &Path, gltf: &gltf::Gltf) -> Result<Vec<Vec<u8>>, MeshError> {
    let mut out = Vec::new();
    for b in gltf.document.buffers() {
        let place = format!("buffer {}", b.index());
        let data = match b.source() {
            gltf::buffer::Source::Bin => gltf
                .blob
                .clone()
                .ok_or_else(|| MeshError::format(path, &place, "the GLB binary chunk"))?,
            gltf::buffer::Source::Uri(uri) => {
                if let Some(rest) = uri.strip_prefix("data:") {
                    let payload = rest
                        .split_once(";base64,")
                        .map(|x| x.1)
                        .ok_or_else(|| MeshError::format(path, &place, "a base64 data URI"))?;
                    base64::engine::general_purpose::STANDARD
                        .decode(payload)
                        .map_err(|e| {
                            MeshError::format(path, &place, format!("valid base64 ({e})"))
                        })?
                } else {
                    super::gltf_check::read_external(path, &place, uri, Some(b.length() as u64))?
                }
            }
        };
        if data.len() < b.length() {
            return Err(MeshError::format(
                path,
                &place,
                format!("{} bytes, found {} (truncated)", b.length(), data.len()),
            ));
        }
        out.push(data);
    }
    Ok(out)
}
