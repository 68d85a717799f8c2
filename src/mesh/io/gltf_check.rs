//! What a glTF document must satisfy before the `gltf` crate reads it: every index inside the
//! array it names, every accessor inside its buffer view and every view inside its buffer,
//! each attribute of the component type and element type the specification allows, a node
//! hierarchy that is a forest (one parent per node, no cycles), and external files beside the
//! document. The crate validates its JSON schema but not all of these; some it would panic on,
//! a node cycle would make any traversal loop forever, an accessor past its buffer reads the
//! wrong bytes. Checked on the raw JSON, so an error names the exact place.

use std::io::Read;
use std::path::{Component, Path, PathBuf};

use serde_json::Value;

use super::MeshError;

pub use crate::util::limits::{
    MAX_GLTF_EXTERNAL_BYTES as MAX_EXTERNAL_BYTES,
    MAX_GLTF_VIEWLESS_ELEMENTS as MAX_VIEWLESS_ELEMENTS,
};

/// The JSON document of a `.gltf` file or of a GLB's JSON chunk.
pub(crate) fn json_of(path: &Path, bytes: &[u8]) -> Result<Value, MeshError> {
    let text: &[u8] = if bytes.starts_with(b"glTF") {
        if bytes.len() < 20 {
            return Err(MeshError::format(
                path,
                "glTF document",
                "a valid glTF 2.0 / GLB file (a 12-byte header and a JSON chunk)",
            ));
        }
        let len = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes")) as usize;
        bytes.get(20..20usize.saturating_add(len)).ok_or_else(|| {
            MeshError::format(
                path,
                "GLB JSON chunk",
                format!("{len} bytes, found {}", bytes.len() - 20),
            )
        })?
    } else {
        bytes
    };
    serde_json::from_slice(text)
        .map_err(|e| MeshError::format(path, "glTF document", format!("valid JSON ({e})")))
}

/// Resolves an external URI of the document at `path` to a regular file beside it (no
/// absolute path, no scheme, no `..`, not through a link out of the folder) and reads its first
/// `need` bytes (the whole file when `need` is `None`), refusing anything past
/// [`MAX_EXTERNAL_BYTES`].
pub(crate) fn read_external(
    path: &Path,
    place: &str,
    uri: &str,
    need: Option<u64>,
) -> Result<Vec<u8>, MeshError> {
    let bad = |what: String| MeshError::format(path, place, what);
    let decoded = percent_decode(uri);
    let rel = Path::new(&decoded);
    if decoded.contains(':')
        || rel.is_absolute()
        || rel
            .components()
            .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
    {
        return Err(bad(format!(
            "a relative URI to a file beside the document, found `{uri}`"
        )));
    }
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let file: PathBuf = dir.join(rel);
    let (cdir, cfile) = (dir.canonicalize(), file.canonicalize());
    let meta =
        std::fs::metadata(&file).map_err(|e| bad(format!("the file {} ({e})", file.display())))?;
    match (cdir, cfile) {
        (Ok(d), Ok(f)) if f.starts_with(&d) && meta.is_file() => {}
        _ => {
            return Err(bad(format!(
                "a regular file inside {}, found {}",
                dir.display(),
                file.display()
            )))
        }
    }
    let want = need.unwrap_or(meta.len());
    if want > MAX_EXTERNAL_BYTES {
        return Err(bad(format!(
            "at most {MAX_EXTERNAL_BYTES} bytes (MAX_EXTERNAL_BYTES), found {want} in {}",
            file.display()
        )));
    }
    if meta.len() < want {
        return Err(bad(format!(
            "{want} bytes in {}, found {} (truncated)",
            file.display(),
            meta.len()
        )));
    }
    let mut out = Vec::with_capacity(want as usize);
    std::fs::File::open(&file)
        .and_then(|f| f.take(want).read_to_end(&mut out))
        .map_err(|e| bad(format!("the file {} ({e})", file.display())))?;
    Ok(out)
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() {
            if let (Some(h), Some(l)) = (
                (b[i + 1] as char).to_digit(16),
                (b[i + 2] as char).to_digit(16),
            ) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

fn arr<'a>(v: &'a Value, key: &str) -> &'a [Value] {
    v.get(key)
        .and_then(Value::as_array)
        .map(Vec::as_slice)
        .unwrap_or(&[])
}

fn components(ty: &str) -> Option<u64> {
    Some(match ty {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" | "MAT2" => 4,
        "MAT3" => 9,
        "MAT4" => 16,
        _ => return None,
    })
}

fn component_bytes(ct: u64) -> Option<u64> {
    Some(match ct {
        5120 | 5121 => 1,
        5122 | 5123 => 2,
        5125 | 5126 => 4,
        _ => return None,
    })
}

/// Checks the document `json` (before the `gltf` crate parses it): views against their buffers'
/// declared `byteLength` (the loader then refuses a buffer shorter than declared).
pub(crate) fn check(path: &Path, json: &Value) -> Result<(), MeshError> {
    let fail = |place: String, what: String| MeshError::format(path, place, what);
    // An optional index field of `v` inside an array of `len` elements.
    let index =
        |v: &Value, key: &str, len: usize, place: &str| -> Result<Option<usize>, MeshError> {
            match v.get(key) {
                None => Ok(None),
                Some(x) => x
                    .as_u64()
                    .filter(|&i| (i as usize) < len)
                    .map(|i| Some(i as usize))
                    .ok_or_else(|| {
                        fail(
                            place.to_string(),
                            format!("`{key}` an index below {len}, found {x}"),
                        )
                    }),
            }
        };
    let u =
        |v: &Value, key: &str, default: u64| v.get(key).and_then(Value::as_u64).unwrap_or(default);
    let (buffers, views, accessors, nodes, meshes) = (
        arr(json, "buffers"),
        arr(json, "bufferViews"),
        arr(json, "accessors"),
        arr(json, "nodes"),
        arr(json, "meshes"),
    );

    // Buffer views inside their buffers.
    for (i, v) in views.iter().enumerate() {
        let place = format!("bufferViews[{i}]");
        let b = index(v, "buffer", buffers.len(), &place)?
            .ok_or_else(|| fail(place.clone(), "a `buffer`".into()))?;
        let have = u(&buffers[b], "byteLength", 0);
        let end = u(v, "byteOffset", 0).checked_add(u(v, "byteLength", 0));
        if end.is_none_or(|e| e > have) {
            return Err(fail(
                place,
                format!(
                    "byteOffset + byteLength within buffer {b}'s {have} bytes, found {} + {}",
                    u(v, "byteOffset", 0),
                    u(v, "byteLength", 0)
                ),
            ));
        }
        if let Some(s) = v.get("byteStride").and_then(Value::as_u64) {
            if !(4..=252).contains(&s) || s % 4 != 0 {
                return Err(fail(
                    place,
                    format!("byteStride a multiple of 4 in 4..252, found {s}"),
                ));
            }
        }
    }
    // Accessors inside their views.
    let mut kinds = Vec::with_capacity(accessors.len());
    for (i, a) in accessors.iter().enumerate() {
        let place = format!("accessors[{i}]");
        let ct = u(a, "componentType", 0);
        let ty = a.get("type").and_then(Value::as_str).unwrap_or("");
        let (Some(cb), Some(nc)) = (component_bytes(ct), components(ty)) else {
            return Err(fail(
                place,
                format!("a known componentType and type, found {ct} and `{ty}`"),
            ));
        };
        let count = u(a, "count", 0);
        let elem = cb * nc;
        match index(a, "bufferView", views.len(), &place)? {
            Some(vi) => {
                let view = &views[vi];
                let stride = view
                    .get("byteStride")
                    .and_then(Value::as_u64)
                    .unwrap_or(elem);
                let need = if count > 0 {
                    {
                        (count as u128 - 1) * stride as u128
                            + elem as u128
                            + u(a, "byteOffset", 0) as u128
                    }
                } else {
                    0
                };
                if need > u(view, "byteLength", 0) as u128 {
                    return Err(fail(place, format!("{count} elements of {elem} bytes (stride {stride}) inside bufferViews[{vi}]'s {} bytes", u(view, "byteLength", 0))));
                }
            }
            None if count > MAX_VIEWLESS_ELEMENTS => {
                return Err(fail(
                    place,
                    format!(
                    "at most {MAX_VIEWLESS_ELEMENTS} elements without a buffer view, found {count}"
                ),
                ))
            }
            None => {}
        }
        if let Some(sp) = a.get("sparse") {
            let n = u(sp, "count", 0);
            for (part, bytes) in [
                (
                    "indices",
                    sp.get("indices")
                        .map(|x| component_bytes(u(x, "componentType", 0)).unwrap_or(0))
                        .unwrap_or(0),
                ),
                ("values", elem),
            ] {
                let p = sp.get(part).cloned().unwrap_or(Value::Null);
                let ppl = format!("{place}.sparse.{part}");
                let vi = index(&p, "bufferView", views.len(), &ppl)?
                    .ok_or_else(|| fail(ppl.clone(), "a `bufferView`".into()))?;
                if bytes == 0
                    || n as u128 * bytes as u128 + u(&p, "byteOffset", 0) as u128
                        > u(&views[vi], "byteLength", 0) as u128
                {
                    return Err(fail(
                        ppl,
                        format!("{n} entries of a known type inside bufferViews[{vi}]"),
                    ));
                }
            }
        }
        kinds.push((
            ct,
            ty.to_string(),
            a.get("normalized")
                .and_then(Value::as_bool)
                .unwrap_or(false),
            count,
        ));
    }
    // Attributes of the types the specification allows.
    let float_or_norm = |ct: u64, norm: bool| ct == 5126 || (norm && matches!(ct, 5121 | 5123));
    let attribute_ok =
        |name: &str, (ct, ty, norm, _): &(u64, String, bool, u64)| -> Option<&'static str> {
            let (ok, want) = match name {
                "POSITION" | "NORMAL" => (*ct == 5126 && ty == "VEC3", "FLOAT VEC3"),
                "TANGENT" => (*ct == 5126 && ty == "VEC4", "FLOAT VEC4"),
                n if n.starts_with("TEXCOORD_") => (
                    ty == "VEC2" && float_or_norm(*ct, *norm),
                    "VEC2 of FLOAT or normalized UNSIGNED_BYTE / UNSIGNED_SHORT",
                ),
                n if n.starts_with("COLOR_") => (
                    (ty == "VEC3" || ty == "VEC4") && float_or_norm(*ct, *norm),
                    "VEC3 / VEC4 of FLOAT or normalized UNSIGNED_BYTE / UNSIGNED_SHORT",
                ),
                n if n.starts_with("JOINTS_") => (
                    ty == "VEC4" && matches!(ct, 5121 | 5123),
                    "VEC4 of UNSIGNED_BYTE / UNSIGNED_SHORT",
                ),
                n if n.starts_with("WEIGHTS_") => (
                    ty == "VEC4" && float_or_norm(*ct, *norm),
                    "VEC4 of FLOAT or normalized UNSIGNED_BYTE / UNSIGNED_SHORT",
                ),
                _ => (true, ""),
            };
            (!ok).then_some(want)
        };
    let materials = arr(json, "materials").len();
    for (mi, m) in meshes.iter().enumerate() {
        for (pi, p) in arr(m, "primitives").iter().enumerate() {
            let place = format!("meshes[{mi}].primitives[{pi}]");
            let attrs = p
                .get("attributes")
                .and_then(Value::as_object)
                .ok_or_else(|| fail(place.clone(), "an `attributes` object".into()))?;
            let mut count = None;
            for (name, v) in attrs {
                let ap = format!("{place}.attributes.{name}");
                let ai = v
                    .as_u64()
                    .filter(|&i| (i as usize) < accessors.len())
                    .ok_or_else(|| {
                        fail(
                            ap.clone(),
                            format!("an accessor index below {}, found {v}", accessors.len()),
                        )
                    })? as usize;
                if let Some(want) = attribute_ok(name, &kinds[ai]) {
                    return Err(fail(
                        ap,
                        format!(
                            "accessor {ai} of {want}, found componentType {} type {}",
                            kinds[ai].0, kinds[ai].1
                        ),
                    ));
                }
                match count {
                    None => count = Some(kinds[ai].3),
                    Some(c) if c != kinds[ai].3 => {
                        return Err(fail(
                            ap,
                            format!(
                                "{c} elements like the primitive's other attributes, found {}",
                                kinds[ai].3
                            ),
                        ))
                    }
                    _ => {}
                }
            }
            if let Some(ii) = index(p, "indices", accessors.len(), &place)? {
                if kinds[ii].1 != "SCALAR" || !matches!(kinds[ii].0, 5121 | 5123 | 5125) {
                    return Err(fail(format!("{place}.indices"), format!("accessor {ii} of SCALAR UNSIGNED_BYTE / SHORT / INT, found componentType {} type {}", kinds[ii].0, kinds[ii].1)));
                }
            }
            index(p, "material", materials, &place)?;
            if u(p, "mode", 4) > 6 {
                return Err(fail(
                    place,
                    format!("a mode 0..6, found {}", u(p, "mode", 4)),
                ));
            }
            for (ti, t) in arr(p, "targets").iter().enumerate() {
                for (name, v) in t.as_object().into_iter().flatten() {
                    let ap = format!("{place}.targets[{ti}].{name}");
                    let ai = v
                        .as_u64()
                        .filter(|&i| (i as usize) < accessors.len())
                        .ok_or_else(|| {
                            fail(
                                ap.clone(),
                                format!("an accessor index below {}, found {v}", accessors.len()),
                            )
                        })? as usize;
                    if matches!(name.as_str(), "POSITION" | "NORMAL")
                        && attribute_ok(name, &kinds[ai]).is_some()
                    {
                        return Err(fail(
                            ap,
                            format!(
                                "accessor {ai} of FLOAT VEC3, found componentType {} type {}",
                                kinds[ai].0, kinds[ai].1
                            ),
                        ));
                    }
                }
            }
        }
    }
    // The node hierarchy: a forest.
    let skins = arr(json, "skins");
    let mut parent: Vec<Option<usize>> = vec![None; nodes.len()];
    for (ni, n) in nodes.iter().enumerate() {
        let place = format!("nodes[{ni}]");
        index(n, "mesh", meshes.len(), &place)?;
        index(n, "skin", skins.len(), &place)?;
        index(n, "camera", arr(json, "cameras").len(), &place)?;
        for c in arr(n, "children") {
            let ci = c
                .as_u64()
                .filter(|&i| (i as usize) < nodes.len())
                .ok_or_else(|| {
                    fail(
                        place.clone(),
                        format!("children indices below {}, found {c}", nodes.len()),
                    )
                })? as usize;
            if ci == ni {
                return Err(fail(
                    place,
                    "no node among its own children (a cycle)".into(),
                ));
            }
            if let Some(p) = parent[ci] {
                return Err(fail(place, format!("each node the child of one node at most: node {ci} is also a child of node {p}")));
            }
            parent[ci] = Some(ni);
        }
    }
    for start in 0..nodes.len() {
        let (mut at, mut steps) = (start, 0);
        while let Some(p) = parent[at] {
            steps += 1;
            if steps > nodes.len() {
                return Err(fail(
                    format!("nodes[{start}]"),
                    "a hierarchy without cycles (the node is its own ancestor)".into(),
                ));
            }
            at = p;
        }
    }
    let scenes = arr(json, "scenes");
    index(json, "scene", scenes.len(), "scene")?;
    for (si, s) in scenes.iter().enumerate() {
        for n in arr(s, "nodes") {
            n.as_u64()
                .filter(|&i| (i as usize) < nodes.len())
                .ok_or_else(|| {
                    fail(
                        format!("scenes[{si}]"),
                        format!("node indices below {}, found {n}", nodes.len()),
                    )
                })?;
        }
    }
    // Skins and animations.
    for (si, s) in skins.iter().enumerate() {
        let place = format!("skins[{si}]");
        let joints = arr(s, "joints");
        for j in joints {
            j.as_u64()
                .filter(|&i| (i as usize) < nodes.len())
                .ok_or_else(|| {
                    fail(
                        place.clone(),
                        format!("joint node indices below {}, found {j}", nodes.len()),
                    )
                })?;
        }
        index(s, "skeleton", nodes.len(), &place)?;
        if let Some(ai) = index(s, "inverseBindMatrices", accessors.len(), &place)? {
            let (ct, ty, _, count) = &kinds[ai];
            if *ct != 5126 || ty != "MAT4" || (*count as usize) < joints.len() {
                return Err(fail(format!("{place}.inverseBindMatrices"), format!("accessor {ai} of {} FLOAT MAT4, found {count} of componentType {ct} type {ty}", joints.len())));
            }
        }
    }
    for (ai, a) in arr(json, "animations").iter().enumerate() {
        let samplers = arr(a, "samplers");
        for (si, s) in samplers.iter().enumerate() {
            let place = format!("animations[{ai}].samplers[{si}]");
            let input = index(s, "input", accessors.len(), &place)?
                .ok_or_else(|| fail(place.clone(), "an `input` accessor".into()))?;
            let output = index(s, "output", accessors.len(), &place)?
                .ok_or_else(|| fail(place.clone(), "an `output` accessor".into()))?;
            if kinds[input].0 != 5126 || kinds[input].1 != "SCALAR" {
                return Err(fail(place, format!("input accessor {input} of FLOAT SCALAR times, found componentType {} type {}", kinds[input].0, kinds[input].1)));
            }
            if kinds[output].3 < kinds[input].3 {
                return Err(fail(
                    place,
                    format!(
                        "output accessor {output} with at least the {} keys of its input, found {}",
                        kinds[input].3, kinds[output].3
                    ),
                ));
            }
        }
        for (ci, c) in arr(a, "channels").iter().enumerate() {
            let place = format!("animations[{ai}].channels[{ci}]");
            index(c, "sampler", samplers.len(), &place)?
                .ok_or_else(|| fail(place.clone(), "a `sampler`".into()))?;
            let target = c.get("target").cloned().unwrap_or(Value::Null);
            index(&target, "node", nodes.len(), &format!("{place}.target"))?;
        }
    }
    // Textures and images.
    let (textures, images) = (arr(json, "textures"), arr(json, "images"));
    for (ti, t) in textures.iter().enumerate() {
        index(t, "source", images.len(), &format!("textures[{ti}]"))?;
        index(
            t,
            "sampler",
            arr(json, "samplers").len(),
            &format!("textures[{ti}]"),
        )?;
    }
    for (ii, im) in images.iter().enumerate() {
        index(im, "bufferView", views.len(), &format!("images[{ii}]"))?;
    }
    for (mi, m) in arr(json, "materials").iter().enumerate() {
        let pbr = m
            .get("pbrMetallicRoughness")
            .cloned()
            .unwrap_or(Value::Null);
        for (key, holder) in [
            ("baseColorTexture", &pbr),
            ("metallicRoughnessTexture", &pbr),
            ("normalTexture", m),
            ("occlusionTexture", m),
            ("emissiveTexture", m),
        ] {
            if let Some(t) = holder.get(key) {
                index(
                    t,
                    "index",
                    textures.len(),
                    &format!("materials[{mi}].{key}"),
                )?;
            }
        }
    }
    Ok(())
}
