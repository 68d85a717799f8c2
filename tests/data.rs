//! Sequence readers against independent evidence: a hand-built skinned glTF against
//! hand-computed linear blend skinning, the shared skinned animals' bind poses against their
//! static meshes, the three.js morph Horse against its own targets, `.anime` round trips, OBJ
//! sequences, the action vocabulary, and the bad inputs.

mod common;

use serde_json::json;
use spectralflow::data::actions::Vocabulary;
use spectralflow::data::gltf_anim::AnimatedGltf;
use spectralflow::data::{anime, natural_cmp, read_gltf_clips, read_obj_sequence};
use spectralflow::mesh::load_raw;

use common::shared_data;

/// Packs a glTF JSON document and its binary buffer into a GLB file.
fn glb(mut doc: serde_json::Value, bin: &[u8]) -> Vec<u8> {
    doc["buffers"] = json!([{"byteLength": bin.len()}]);
    let mut j = serde_json::to_vec(&doc).unwrap();
    while j.len() % 4 != 0 {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while b.len() % 4 != 0 {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + 8 + b.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b);
    out
}

/// Appends bytes as a buffer view + accessor; returns the accessor index.
struct Builder {
    bin: Vec<u8>,
    views: Vec<serde_json::Value>,
    accessors: Vec<serde_json::Value>,
}

impl Builder {
    fn add(
        &mut self,
        bytes: &[u8],
        component: u32,
        count: usize,
        ty: &str,
        minmax: Option<(Vec<f32>, Vec<f32>)>,
    ) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        self.views
            .push(json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()}));
        self.bin.extend_from_slice(bytes);
        let mut a = json!({"bufferView": self.views.len() - 1, "componentType": component, "count": count, "type": ty});
        if let Some((lo, hi)) = minmax {
            a["min"] = json!(lo);
            a["max"] = json!(hi);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }
}

fn f32s(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A two-joint skinned strip: joint 0 at the origin, joint 1 at (1,0,0) turning about Z from 0°
/// to 90° over one second (`interp`), four vertices with hand-set weights.
fn skinned_strip(interp: &str, with_weights: bool) -> Vec<u8> {
    let mut b = Builder {
        bin: Vec::new(),
        views: Vec::new(),
        accessors: Vec::new(),
    };
    let pos = [
        0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 2.0, 1.0, 0.0,
    ];
    let p = b.add(
        &f32s(&pos),
        5126,
        4,
        "VEC3",
        Some((vec![0.0, 0.0, 0.0], vec![2.0, 1.0, 0.0])),
    );
    let idx: Vec<u8> = [0u16, 1, 3, 1, 2, 3]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let i = b.add(&idx, 5123, 6, "SCALAR", None);
    let joints: Vec<u8> = [0u16, 1, 0, 0]
        .repeat(4)
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let jn = b.add(&joints, 5123, 4, "VEC4", None);
    let w = [
        1.0f32, 0.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.25, 0.75, 0.0, 0.0,
    ];
    let wt = b.add(&f32s(&w), 5126, 4, "VEC4", None);
    let mut ibm = Vec::new();
    ibm.extend_from_slice(&[
        1.0f32, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.,
    ]);
    ibm.extend_from_slice(&[
        1.0f32, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., -1., 0., 0., 1.,
    ]);
    let ib = b.add(&f32s(&ibm), 5126, 2, "MAT4", None);
    let t = b.add(
        &f32s(&[0.0, 1.0]),
        5126,
        2,
        "SCALAR",
        Some((vec![0.0], vec![1.0])),
    );
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let r = b.add(
        &f32s(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, h, h]),
        5126,
        2,
        "VEC4",
        None,
    );
    let mut attrs = json!({"POSITION": p});
    if with_weights {
        attrs["JOINTS_0"] = json!(jn);
        attrs["WEIGHTS_0"] = json!(wt);
    }
    let doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 2]}],
        "nodes": [
            {"name": "root", "children": [1]},
            {"name": "tip", "translation": [1.0, 0.0, 0.0]},
            {"name": "strip", "mesh": 0, "skin": 0}
        ],
        "meshes": [{"primitives": [{"attributes": attrs, "indices": i}]}],
        "skins": [{"joints": [0, 1], "inverseBindMatrices": ib}],
        "animations": [{"name": "Bend_Walk", "samplers": [{"input": t, "output": r, "interpolation": interp}], "channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}]}],
        "accessors": b.accessors,
        "bufferViews": b.views,
    });
    glb(doc, &b.bin)
}

fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
    (0..3).all(|d| (a[d] - b[d]).abs() <= tol)
}

#[test]
fn skinned_frame_equals_hand_computed_blend_skinning() {
    let d = common::temp_dir("data-lbs");
    let path = d.join("strip.glb");
    std::fs::write(&path, skinned_strip("LINEAR", true)).unwrap();
    let a = AnimatedGltf::open(&path).unwrap();
    let clips = a.clips();
    assert_eq!(
        (clips.len(), clips[0].name.as_str(), clips[0].end),
        (1, "Bend_Walk", 1.0)
    );
    // t = 0.5: joint 1 turned 45° about Z (slerp halfway), J1 = T(1,0,0) R45 T(−1,0,0), J0 = I.
    let (c, s) = (
        std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    );
    let v = a.positions_at(Some(0), 0.5);
    let want = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0 + c, s, 0.0],
        [0.25 * 2.0 + 0.75 * 1.0, 0.25 + 0.75 * (s + c), 0.0],
    ];
    for i in 0..4 {
        assert!(
            close(v[i], want[i], 1e-6),
            "vertex {i}: {:?} vs {:?}",
            v[i],
            want[i]
        );
    }
    // Past the last key the end pose holds: 90°, the tip vertex at (1, 1, 0).
    let v = a.positions_at(Some(0), 3.0);
    assert!(close(v[2], [1.0, 1.0, 0.0], 1e-6), "{:?}", v[2]);
    // STEP holds the first key until t = 1.
    std::fs::write(&path, skinned_strip("STEP", true)).unwrap();
    let v = AnimatedGltf::open(&path)
        .unwrap()
        .positions_at(Some(0), 0.9);
    assert!(close(v[2], [2.0, 0.0, 0.0], 1e-9), "{:?}", v[2]);
    // Sampling: 1 s at 10 fps is 11 frames in the static reader's vertex order.
    std::fs::write(&path, skinned_strip("LINEAR", true)).unwrap();
    let seqs = read_gltf_clips(&path, 10.0).unwrap();
    assert_eq!(
        (seqs.len(), seqs[0].frames.len(), seqs[0].identity.as_str()),
        (1, 11, "strip")
    );
    assert!(close(seqs[0].frames[5][2], [1.0 + c, s, 0.0], 1e-6));
    assert_eq!(Vocabulary::default().label(&seqs[0].clip), Some("walk"));
}

#[test]
fn skinned_mesh_without_joint_weights_is_a_clear_error() {
    let d = common::temp_dir("data-noweights");
    let path = d.join("noweights.glb");
    std::fs::write(&path, skinned_strip("LINEAR", false)).unwrap();
    let e = AnimatedGltf::open(&path).unwrap_err().to_string();
    assert!(e.contains("noweights.glb") && e.contains("JOINTS_0"), "{e}");
}

#[test]
fn clips_with_no_channels_or_missing_joints_are_clear_errors() {
    let d = common::temp_dir("data-badclips");
    // No channels: rewrite the animation of the strip.
    let good = skinned_strip("LINEAR", true);
    let jlen = u32::from_le_bytes(good[12..16].try_into().unwrap()) as usize;
    let mut doc: serde_json::Value = serde_json::from_slice(&good[20..20 + jlen]).unwrap();
    let bin_start = 20 + jlen + 8;
    let bin = good[bin_start..].to_vec();
    let mut no_channels = doc.clone();
    no_channels["animations"][0]["channels"] = json!([]);
    let p = d.join("nochannels.glb");
    std::fs::write(&p, glb(no_channels, &bin)).unwrap();
    let e = AnimatedGltf::open(&p).unwrap_err().to_string();
    assert!(
        e.contains("nochannels.glb") && (e.contains("channel") || e.contains("glTF")),
        "{e}"
    );
    // A skin whose joint list names a node that does not exist.
    doc["skins"][0]["joints"] = json!([0, 7]);
    let p = d.join("missingjoint.glb");
    std::fs::write(&p, glb(doc, &bin)).unwrap();
    let e = AnimatedGltf::open(&p).unwrap_err().to_string();
    assert!(e.contains("missingjoint.glb"), "{e}");
}

#[test]
fn skinned_animals_bind_poses_equal_their_static_meshes() {
    let Some(data) = shared_data() else { return };
    for f in [
        "quaternius-animals/Fox.glb",
        "quaternius-animals/Deer.glb",
        "gltf-fox/Fox.glb",
    ] {
        let path = data.join(f);
        let a = AnimatedGltf::open(&path).unwrap();
        let raw = load_raw(&path).unwrap();
        let bind = a.bind_positions();
        assert_eq!(bind.len(), raw.positions.len(), "{f}");
        let worst = bind
            .iter()
            .zip(&raw.positions)
            .map(|(p, q)| (0..3).map(|d| (p[d] - q[d]).abs()).fold(0.0, f64::max))
            .fold(0.0, f64::max);
        let size = raw
            .positions
            .iter()
            .flatten()
            .map(|x| x.abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-12 * size,
            "{f}: bind pose differs from the static mesh by {worst} (size {size})"
        );
        // Every clip samples to frames of the same vertex count, finite, and moving.
        let seqs = read_gltf_clips(&path, 30.0).unwrap();
        assert!(!seqs.is_empty());
        for s in &seqs {
            assert!(
                s.frames.iter().all(|fr| fr.len() == raw.positions.len()
                    && fr.iter().all(|p| p.iter().all(|x| x.is_finite()))),
                "{f} {}",
                s.clip
            );
        }
        let moved = seqs.iter().any(|s| {
            s.frames.iter().any(|fr| {
                fr.iter()
                    .zip(&s.frames[0])
                    .any(|(p, q)| (0..3).any(|d| (p[d] - q[d]).abs() > 1e-3))
            })
        });
        assert!(moved, "{f}: no clip moves any vertex");
        // Every Quaternius / Khronos clip name has a label.
        let v = Vocabulary::default();
        for s in &seqs {
            assert!(
                v.label(&s.clip).is_some(),
                "{f}: clip {} has no label",
                s.clip
            );
        }
    }
}

#[test]
fn morph_horse_at_a_one_hot_key_equals_that_target() {
    let Some(data) = shared_data() else { return };
    let path = data.join("threejs-morph/Horse.glb");
    let a = AnimatedGltf::open(&path).unwrap();
    // Independent read of the targets and the weight keys through the gltf crate.
    let g = gltf::Gltf::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let blob = g.blob.clone().expect("a GLB with a binary chunk");
    let doc = &g.document;
    let mesh = doc.meshes().next().unwrap();
    let prim = mesh.primitives().next().unwrap();
    let r = prim.reader(|_| Some(&blob[..]));
    let base: Vec<[f32; 3]> = r.read_positions().unwrap().collect();
    let targets: Vec<Vec<[f32; 3]>> = r
        .read_morph_targets()
        .map(|(p, _, _)| p.unwrap().collect())
        .collect();
    let anim = doc.animations().next().unwrap();
    let ch = anim.channels().next().unwrap();
    let cr = ch.reader(|_| Some(&blob[..]));
    let times: Vec<f32> = cr.read_inputs().unwrap().collect();
    let weights: Vec<f32> = match cr.read_outputs().unwrap() {
        gltf::animation::util::ReadOutputs::MorphTargetWeights(w) => w.into_f32().collect(),
        _ => panic!("not a weights channel"),
    };
    let m = targets.len();
    let mut checked = 0;
    for (k, &t) in times.iter().enumerate() {
        let w = &weights[k * m..(k + 1) * m];
        let Some(hot) = (0..m).find(|&j| (w[j] - 1.0).abs() < 1e-6) else {
            continue;
        };
        if w.iter()
            .enumerate()
            .any(|(j, &x)| j != hot && x.abs() > 1e-6)
        {
            continue;
        }
        let v = a.positions_at(Some(0), t as f64);
        for (i, p) in v.iter().enumerate() {
            let want: [f64; 3] =
                std::array::from_fn(|d| base[i][d] as f64 + targets[hot][i][d] as f64);
            assert!(
                close(*p, want, 1e-5),
                "key {k} (target {hot}) vertex {i}: {p:?} vs {want:?}"
            );
        }
        checked += 1;
    }
    assert!(checked >= 3, "only {checked} one-hot keys");
}

#[test]
fn anime_files_round_trip_and_bad_ones_are_refused() {
    let d = common::temp_dir("data-anime");
    let tris = vec![[0u32, 1, 2], [0, 2, 3]];
    let frames: Vec<Vec<[f64; 3]>> = (0..5)
        .map(|k| {
            (0..4)
                .map(|i| {
                    [
                        i as f64 * 0.5,
                        (k as f64 * 0.1).sin(),
                        0.25 * (i * k) as f64,
                    ]
                })
                .collect()
        })
        .collect();
    let p = d.join("bear3EP_Agression.anime");
    anime::write(&p, &tris, &frames).unwrap();
    let s = anime::read(&p, 30.0).unwrap();
    assert_eq!(
        (s.identity.as_str(), s.clip.as_str()),
        ("bear3EP", "Agression")
    );
    assert_eq!(s.topology.triangles, tris);
    assert_eq!(s.frames.len(), 5);
    for (a, b) in s.frames.iter().flatten().zip(frames.iter().flatten()) {
        assert!(close(*a, *b, 1e-6), "{a:?} vs {b:?}");
    }
    assert_eq!(Vocabulary::default().label(&s.clip), Some("attack"));
    // Truncated.
    let bytes = std::fs::read(&p).unwrap();
    let t = d.join("cut_Walk.anime");
    std::fs::write(&t, &bytes[..bytes.len() - 7]).unwrap();
    let e = anime::read(&t, 30.0).unwrap_err().to_string();
    assert!(e.contains("cut_Walk.anime") && e.contains("bytes"), "{e}");
    // Out-of-range triangle index.
    let mut bad = bytes.clone();
    let at = 12 + 12 * 4;
    bad[at..at + 4].copy_from_slice(&9i32.to_le_bytes());
    let t = d.join("bad_Walk.anime");
    std::fs::write(&t, &bad).unwrap();
    let e = anime::read(&t, 30.0).unwrap_err().to_string();
    assert!(e.contains("triangle 0"), "{e}");
}

#[test]
fn obj_sequences_read_in_natural_order_and_topology_changes_are_refused() {
    let d = common::temp_dir("data-objseq");
    let seq = d.join("blob-wave");
    std::fs::create_dir_all(&seq).unwrap();
    let (v, f) = spectralflow::mesh::shapes::icosphere(1);
    for k in [1, 2, 10] {
        let vk: Vec<[f64; 3]> = v
            .iter()
            .map(|p| [p[0] * (1.0 + 0.01 * k as f64), p[1], p[2]])
            .collect();
        std::fs::write(seq.join(format!("frame{k}.obj")), common::obj_text(&vk, &f)).unwrap();
    }
    let s = read_obj_sequence(&seq, 24.0).unwrap();
    assert_eq!(
        (s.identity.as_str(), s.clip.as_str(), s.frames.len()),
        ("blob", "wave", 3)
    );
    // frame10 comes last: its x scale is 1.10.
    let i = (0..v.len()).find(|&i| v[i][0].abs() > 0.5).unwrap();
    assert!((s.frames[2][i][0] / v[i][0] - 1.10).abs() < 1e-9);
    assert_eq!(natural_cmp("a2", "a10"), std::cmp::Ordering::Less);
    // A frame with another vertex count.
    let (v2, f2) = spectralflow::mesh::shapes::icosphere(2);
    std::fs::write(seq.join("frame11.obj"), common::obj_text(&v2, &f2)).unwrap();
    let e = read_obj_sequence(&seq, 24.0).unwrap_err().to_string();
    assert!(e.contains("frame11.obj") && e.contains("topology"), "{e}");
}

#[test]
fn shared_obj_sequence_reads() {
    let Some(data) = shared_data() else { return };
    let s = read_obj_sequence(&data.join("sumner-horse-gallop"), 30.0).unwrap();
    assert_eq!((s.frames.len(), s.topology.positions.len()), (48, 8431));
    assert_eq!(Vocabulary::default().label(&s.clip), Some("run"));
}

#[test]
fn vocabulary_maps_known_names_and_a_mapping_file_overrides() {
    let v = Vocabulary::default();
    for (clip, label) in [
        ("AnimalArmature|Gallop_Jump", "jump"),
        ("AnimalArmature|Jump_ToIdle", "jump"),
        ("AnimalArmature|Gallop", "run"),
        ("AnimalArmature|Idle_2_HeadLow", "idle"),
        ("AnimalArmature|Idle_HitReact_Left", "hit"),
        ("AnimalArmature|Eating", "eat"),
        ("AnimalArmature|Attack", "attack"),
        ("AnimalArmature|Death", "death"),
        ("Survey", "look"),
        ("Run", "run"),
        ("Walk", "walk"),
        ("Kick", "attack"),
        ("Head_But", "attack"),
        ("Sneak", "walk"),
        ("Sleep", "lie"),
        ("lay_to_idle", "lie"),
        ("Fall", "death"),
        ("WalkSlow", "walk"),
        ("Idle Alert", "idle"),
    ] {
        assert_eq!(v.label(clip), Some(label), "{clip}");
    }
    assert_eq!(v.label("Dance"), None);
    for unlabelled in ["Bark", "Howl", "Fetch", "Rear", "Turn_Left"] {
        assert_eq!(v.label(unlabelled), None, "{unlabelled}");
    }
    let d = common::temp_dir("data-vocab");
    let p = d.join("map.txt");
    std::fs::write(&p, "# mine\ndance = jump\nIdle = look\n").unwrap();
    let v = Vocabulary::with_file(&p).unwrap();
    assert_eq!(
        (v.label("Dance"), v.label("Idle_2")),
        (Some("jump"), Some("look"))
    );
    std::fs::write(&p, "dance = boogie\n").unwrap();
    let e = Vocabulary::with_file(&p).unwrap_err().to_string();
    assert!(e.contains("map.txt:1") && e.contains("boogie"), "{e}");
}

/// Augmentation: identity factors change nothing; longer legs make a taller animal; more girth
/// a wider one; a longer tail a longer one; draws are deterministic.
#[test]
fn skeleton_augmentation_scales_segments_and_girth() {
    use spectralflow::data::gltf_anim::{Segment, SkeletonScale};
    let Some(data) = shared_data() else { return };
    let a = AnimatedGltf::open(&data.join("quaternius-animals/Fox.glb")).unwrap();
    let extent = |p: &[[f64; 3]], d: usize| {
        let (lo, hi) = p.iter().fold((f64::MAX, f64::MIN), |(lo, hi), v| {
            (lo.min(v[d]), hi.max(v[d]))
        });
        hi - lo
    };
    let same = a.augmented(&SkeletonScale::default());
    assert!(
        same.bind_positions() == a.bind_positions(),
        "identity factors changed the bind pose"
    );
    assert!(
        same.positions_at(Some(3), 0.4) == a.positions_at(Some(3), 0.4),
        "identity factors changed a frame"
    );
    // Factors barely off 1 give a nearly identical animal (continuity), also through the
    // attached IK feet.
    let near = a.augmented(&SkeletonScale {
        leg: 1.0 + 1e-9,
        ..Default::default()
    });
    let d = near
        .positions_at(Some(3), 0.4)
        .iter()
        .zip(a.positions_at(Some(3), 0.4))
        .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    let db = near
        .bind_positions()
        .iter()
        .zip(a.bind_positions())
        .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    eprintln!("legs ×(1 + 1e-9): bind pose moves {db:.2e}, frame moves {d:.2e}");
    assert!(db < 1e-6, "bind pose moved {db}");
    // In frames, an IK-driven foot now sits at its leg chain's end, which the rig's baked
    // chain reaches only approximately: measured 0.075 on this 2.7-unit-tall fox.
    assert!(d < 0.1, "a frame moved {d}");
    let base = a.bind_positions();
    // Legs on the Horse, whose legs are about half its height.
    let horse = AnimatedGltf::open(&data.join("quaternius-animals/Horse.glb")).unwrap();
    let hb = horse.bind_positions();
    let legs = horse
        .augmented(&SkeletonScale {
            leg: 1.3,
            ..Default::default()
        })
        .bind_positions();
    let (h0, h1) = (extent(&hb, 1), extent(&legs, 1));
    assert!(h1 > 1.1 * h0, "height {h0} → {h1} with legs ×1.3");
    assert!(
        (extent(&legs, 0) / extent(&hb, 0) - 1.0).abs() < 0.1,
        "width changed with the legs"
    );
    let wide = a
        .augmented(&SkeletonScale {
            girth: 1.25,
            ..Default::default()
        })
        .bind_positions();
    // The width spans the stance of the legs, not only girth: +9% measured for girth ×1.25.
    assert!(
        extent(&wide, 0) > 1.05 * extent(&base, 0),
        "width {} → {}",
        extent(&base, 0),
        extent(&wide, 0)
    );
    let tail = a
        .augmented(&SkeletonScale {
            tail: 1.5,
            ..Default::default()
        })
        .bind_positions();
    assert!(
        extent(&tail, 2) > 1.05 * extent(&base, 2),
        "length {} → {}",
        extent(&base, 2),
        extent(&tail, 2)
    );
    // Animated frames of an augmented skeleton stay finite and keep the topology.
    let aug = a.augmented(&SkeletonScale::random(7, 1));
    let f = aug.positions_at(Some(0), 0.5);
    assert!(f.len() == base.len() && f.iter().flatten().all(|x| x.is_finite()));
    assert_eq!(SkeletonScale::random(7, 1), SkeletonScale::random(7, 1));
    assert_ne!(SkeletonScale::random(7, 1), SkeletonScale::random(7, 2));
    assert_eq!(Segment::of("FrontUpperLeg.L"), Segment::Leg);
    assert_eq!(Segment::of("BackLeg.R"), Segment::Leg);
    assert_eq!(Segment::of("Tail3"), Segment::Tail);
    assert_eq!(Segment::of("IKBackLeg.L"), Segment::Other);
    assert_eq!(Segment::of("Torso2"), Segment::Spine);
}

/// A skinned triangle on a rig of named joints (`(name, parent, translation, rotation)`), each
/// vertex fully or half-and-half on the joints given, with the inverse bind matrices of the
/// rest pose, and the clip `channels` (`(joint, "rotation"|"translation", times, values)`).
#[allow(clippy::type_complexity)]
fn rig_file(
    joints: &[(&str, Option<usize>, [f32; 3], [f32; 4])],
    verts: &[([f32; 3], [u16; 2], [f32; 2])],
    channels: &[(usize, &str, Vec<f32>, Vec<f32>)],
) -> Vec<u8> {
    use glam::{Mat4, Quat, Vec3};
    let mut b = Builder {
        bin: Vec::new(),
        views: Vec::new(),
        accessors: Vec::new(),
    };
    let pos: Vec<f32> = verts.iter().flat_map(|v| v.0).collect();
    let lo: Vec<f32> = (0..3)
        .map(|d| verts.iter().map(|v| v.0[d]).fold(f32::INFINITY, f32::min))
        .collect();
    let hi: Vec<f32> = (0..3)
        .map(|d| {
            verts
                .iter()
                .map(|v| v.0[d])
                .fold(f32::NEG_INFINITY, f32::max)
        })
        .collect();
    let p = b.add(&f32s(&pos), 5126, verts.len(), "VEC3", Some((lo, hi)));
    let idx: Vec<u8> = (0..verts.len() as u16)
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let i = b.add(&idx, 5123, verts.len(), "SCALAR", None);
    let jn: Vec<u8> = verts
        .iter()
        .flat_map(|v| [v.1[0], v.1[1], 0, 0])
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let jn = b.add(&jn, 5123, verts.len(), "VEC4", None);
    let wt: Vec<f32> = verts
        .iter()
        .flat_map(|v| [v.2[0], v.2[1], 0.0, 0.0])
        .collect();
    let wt = b.add(&f32s(&wt), 5126, verts.len(), "VEC4", None);
    // World rest transforms, then their inverses.
    let mut world: Vec<Mat4> = Vec::new();
    for (_, parent, t, r) in joints {
        let local = Mat4::from_rotation_translation(Quat::from_array(*r), Vec3::from(*t));
        world.push(parent.map_or(local, |q| world[q] * local));
    }
    let ibm: Vec<f32> = world
        .iter()
        .flat_map(|m| m.inverse().to_cols_array())
        .collect();
    let ib = b.add(&f32s(&ibm), 5126, joints.len(), "MAT4", None);
    let mut nodes: Vec<serde_json::Value> = joints
        .iter()
        .map(|(n, _, t, r)| json!({"name": n, "translation": t, "rotation": r}))
        .collect();
    for (j, (_, parent, _, _)) in joints.iter().enumerate() {
        if let Some(q) = parent {
            let c = nodes[*q].get("children").cloned().unwrap_or(json!([]));
            let mut c = c.as_array().unwrap().clone();
            c.push(json!(j));
            nodes[*q]["children"] = json!(c);
        }
    }
    nodes.push(json!({"name": "mesh", "mesh": 0, "skin": 0}));
    let (mut samplers, mut chans) = (Vec::new(), Vec::new());
    for (j, path, times, values) in channels {
        let t = b.add(
            &f32s(times),
            5126,
            times.len(),
            "SCALAR",
            Some((vec![times[0]], vec![*times.last().unwrap()])),
        );
        let ty = if *path == "rotation" { "VEC4" } else { "VEC3" };
        let o = b.add(&f32s(values), 5126, times.len(), ty, None);
        samplers.push(json!({"input": t, "output": o, "interpolation": "LINEAR"}));
        chans.push(json!({"sampler": samplers.len() - 1, "target": {"node": j, "path": path}}));
    }
    let mut doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, joints.len()]}],
        "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": p, "JOINTS_0": jn, "WEIGHTS_0": wt}, "indices": i}]}],
        "skins": [{"joints": (0..joints.len()).collect::<Vec<_>>(), "inverseBindMatrices": ib}],
        "accessors": b.accessors,
        "bufferViews": b.views,
    });
    if !chans.is_empty() {
        doc["animations"] = json!([{"name": "Walk", "samplers": samplers, "channels": chans}]);
    }
    glb(doc, &b.bin)
}

/// A rig's clip on another body by joint name, against hand-computed skinning: the donor's
/// `tip` turns 0° → 90° about Z and its `root` rises by 1 over a second; the body's `tip` bone
/// is twice as long and rests turned by 30°, and it has no `nose`. At t = 0.5 the body's tip
/// joint has turned 45° from its own rest (not to the donor's 45°), about its own joint at
/// (2, 0, 0), and the root has risen 2 × 0.5 (the skeletons' size ratio is 2); the `nose`
/// channel is dropped and reported. The builder pairs a clip-less body with its folder's rig.
#[test]
fn clips_transfer_to_another_body_by_joint_name() {
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let (s15, c15) = (15f32.to_radians().sin(), 15f32.to_radians().cos());
    let donor = rig_file(
        &[
            ("root", None, [0.0; 3], [0.0, 0.0, 0.0, 1.0]),
            ("tip", Some(0), [1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
            ("nose", Some(1), [0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
        ],
        &[
            ([0.0, 0.0, 0.0], [0, 0], [1.0, 0.0]),
            ([1.5, 0.0, 0.0], [1, 0], [1.0, 0.0]),
            ([1.2, 0.3, 0.0], [1, 2], [0.5, 0.5]),
        ],
        &[
            (
                1,
                "rotation",
                vec![0.0, 1.0],
                vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, h, h],
            ),
            (
                0,
                "translation",
                vec![0.0, 1.0],
                vec![0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            ),
            (
                2,
                "rotation",
                vec![0.0, 1.0],
                vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, h, h],
            ),
        ],
    );
    let body = rig_file(
        &[
            ("root", None, [0.0; 3], [0.0, 0.0, 0.0, 1.0]),
            ("tip", Some(0), [2.0, 0.0, 0.0], [0.0, 0.0, s15, c15]),
        ],
        &[
            ([0.0, 0.0, 0.0], [0, 0], [1.0, 0.0]),
            ([3.0, 0.0, 0.0], [1, 0], [1.0, 0.0]),
            ([2.5, 0.5, 0.0], [0, 1], [0.5, 0.5]),
        ],
        &[],
    );
    let dir = common::temp_dir("data-transfer");
    std::fs::write(dir.join("rig-animations.glb"), &donor).unwrap();
    std::fs::write(dir.join("rig-body.glb"), &body).unwrap();
    let d = AnimatedGltf::open(&dir.join("rig-animations.glb")).unwrap();
    let b = AnimatedGltf::open(&dir.join("rig-body.glb")).unwrap();
    assert!(!b.has_clips() && d.has_clips());
    assert_eq!(b.rig_match(&d), 1.0);
    let (moved, report) = b.with_clips_of(&d);
    assert_eq!(
        (
            report.clips,
            report.channels_matched,
            report.channels_dropped
        ),
        (1, 2, 1)
    );
    assert_eq!(report.missing_in_body, vec!["nose".to_string()]);
    assert!((report.scale - 2.0).abs() < 1e-6, "{}", report.scale);
    // Hand skinning at t = 0.5: root vertices rise by 1; tip vertices turn 45° about (2, 0, 0).
    let rise = [0.0, 1.0, 0.0];
    let turn = |p: [f64; 3]| {
        let (c, s) = (
            std::f64::consts::FRAC_1_SQRT_2,
            std::f64::consts::FRAC_1_SQRT_2,
        );
        let (x, y) = (p[0] - 2.0, p[1]);
        [2.0 + c * x - s * y + rise[0], s * x + c * y + rise[1], p[2]]
    };
    let v = moved.positions_at(Some(0), 0.5);
    let want = [[0.0, 1.0, 0.0], turn([3.0, 0.0, 0.0]), {
        let (a, t) = ([2.5, 1.5, 0.0], turn([2.5, 0.5, 0.0]));
        [0.5 * a[0] + 0.5 * t[0], 0.5 * a[1] + 0.5 * t[1], 0.0]
    }];
    for i in 0..3 {
        assert!(
            close(v[i], want[i], 1e-5),
            "vertex {i}: {:?} vs {:?}",
            v[i],
            want[i]
        );
    }
    // At the donor's rest (t = 0) the body is at its own bind pose.
    let (v0, bind) = (moved.positions_at(Some(0), 0.0), moved.bind_positions());
    for i in 0..3 {
        assert!(
            close(v0[i], bind[i], 1e-5),
            "vertex {i} at t = 0: {:?} vs bind {:?}",
            v0[i],
            bind[i]
        );
    }
    // The builder pairs the body with its folder's rig and reports it.
    let (ids, notes) = spectralflow::data::dataset::list_source(&dir, 10.0, &[]).unwrap();
    assert_eq!(
        ids,
        vec![
            ("rig-animations".to_string(), vec!["Walk".to_string()]),
            ("rig-body".to_string(), vec!["Walk".to_string()])
        ]
    );
    assert!(
        notes.len() == 1
            && notes[0].contains("1 clips of rig-animations.glb")
            && notes[0].contains("the body lacks nose"),
        "{notes:?}"
    );
    // `--rig BODY=RIG` forces a pairing (here the same one), and a rig that is not there is an
    // error naming it.
    let forced = [("rig-body".to_string(), "rig-animations".to_string())];
    let (_, notes) = spectralflow::data::dataset::list_source(&dir, 10.0, &forced).unwrap();
    assert!(
        notes
            .iter()
            .any(|n| n.contains("--rig; 1 clips of rig-animations.glb")),
        "{notes:?}"
    );
    let e = spectralflow::data::dataset::list_source(
        &dir,
        10.0,
        &[("rig-body".into(), "nothing".into())],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("rig-body.glb") && e.contains("nothing"), "{e}");
}

/// The shared Mesh2Motion folder: the five bodies skinned to the fox rig, with no clips of their
/// own, each get the fox's 13 motion clips (its `Rest Pose` is not a motion); the fox body on
/// the fox rig moves exactly as the fox file's own clips move it; every body at the rig's rest
/// pose is at its own bind pose.
#[test]
fn shared_fox_rig_bodies_get_the_fox_clips() {
    let Some(data) = shared_data() else { return };
    let dir = data.join("mesh2motion");
    let (ids, notes) = spectralflow::data::dataset::list_source(&dir, 30.0, &[]).unwrap();
    let fox = AnimatedGltf::open(&dir.join("fox-animations.glb")).unwrap();
    let own: Vec<String> = fox
        .clips()
        .into_iter()
        .map(|c| c.name)
        .filter(|n| !spectralflow::data::is_rest_pose_clip(n))
        .collect();
    assert_eq!(own.len(), 13);
    for body in ["fox-cat", "fox-dog", "fox-fox", "fox-horse", "fox-panda"] {
        let (_, clips) = ids
            .iter()
            .find(|(n, _)| n == body)
            .unwrap_or_else(|| panic!("{body} missing: {ids:?}"));
        assert_eq!(clips, &own, "{body}");
        assert!(
            notes
                .iter()
                .any(|n| n.contains(&format!("{body}.glb")) && n.contains("fox-animations.glb")),
            "{notes:?}"
        );
    }
    let walk = fox.clips().iter().position(|c| c.name == "Walk").unwrap();
    let rest = fox
        .clips()
        .iter()
        .position(|c| c.name == "Rest Pose")
        .unwrap();
    let ff = AnimatedGltf::open(&dir.join("fox-fox.glb"))
        .unwrap()
        .with_clips_of(&fox)
        .0;
    if ff.vertex_count() == fox.vertex_count() {
        let (a, b) = (
            ff.positions_at(Some(walk), 0.4),
            fox.positions_at(Some(walk), 0.4),
        );
        let worst = a
            .iter()
            .zip(&b)
            .map(|(p, q)| (0..3).map(|d| (p[d] - q[d]).abs()).fold(0.0, f64::max))
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-5,
            "fox body on the fox rig differs from the fox file by {worst}"
        );
    }
    // The rig's `Rest Pose` clip is itself a little off the fox file's node rest: measure that
    // on the fox, and hold every body to the same relative deviation (3× slack).
    let rel_dev = |p: &[[f64; 3]], bind: &[[f64; 3]]| {
        let size = bind
            .iter()
            .map(|q| (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt())
            .fold(0.0, f64::max);
        p.iter()
            .zip(bind)
            .map(|(p, q)| (0..3).map(|d| (p[d] - q[d]).abs()).fold(0.0, f64::max))
            .fold(0.0, f64::max)
            / size
    };
    let fox_dev = rel_dev(&fox.positions_at(Some(rest), 0.0), &fox.bind_positions());
    eprintln!("fox: its Rest Pose clip vs its bind pose: {fox_dev:.2e} of its size");
    for body in ["fox-cat", "fox-dog", "fox-horse", "fox-panda"] {
        let b = AnimatedGltf::open(&dir.join(format!("{body}.glb"))).unwrap();
        let (m, _) = b.with_clips_of(&fox);
        let dev = rel_dev(&m.positions_at(Some(rest), 0.0), &b.bind_positions());
        eprintln!("{body}: the rig's Rest Pose vs its own bind pose: {dev:.2e} of its size");
        assert!(
            dev < 3.0 * fox_dev + 1e-4,
            "{body}: the rig's rest pose moves the body by {dev} of its size (the fox: {fox_dev})"
        );
    }
}

/// The builder notes the dinosaurs that stand on two legs (their arms end a quarter or more of
/// their height above the ground), and none of the four-legged ones.
#[test]
fn shared_bipeds_are_reported() {
    let Some(data) = shared_data() else { return };
    let (ids, notes) =
        spectralflow::data::dataset::list_source(&data.join("quaternius-dinosaurs"), 30.0, &[])
            .unwrap();
    assert_eq!(ids.len(), 7);
    let bipeds: Vec<&str> = [
        "Apatosaurus",
        "Parasaurolophus",
        "Rat",
        "Stegosaurus",
        "Trex",
        "Triceratops",
        "Velociraptor",
    ]
    .into_iter()
    .filter(|n| {
        notes
            .iter()
            .any(|t| t.contains(&format!("{n}.glb")) && t.contains("a biped"))
    })
    .collect();
    assert_eq!(
        bipeds,
        ["Parasaurolophus", "Trex", "Velociraptor"],
        "{notes:?}"
    );
    for q in ["Horse.glb", "Fox.glb", "Deer.glb"] {
        let a = AnimatedGltf::open(&data.join("quaternius-animals").join(q)).unwrap();
        assert!(a.front_limb_clearance().unwrap() < 0.05, "{q}");
    }
}
