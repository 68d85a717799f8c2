//! A coarse stand-in for a large mesh, on which the correspondence network runs.
//!
//! The ULRSSM descriptors need their own operators and a 128-function eigenbasis of the mesh
//! they run on; on 500k vertices that alone takes minutes and gigabytes, for descriptors that
//! vary slowly over the surface anyway. Above [`AlignOptions::descriptor_vertices`]
//! (10,000 by default, above every training mesh — the largest has 8,431 vertices — so the
//! training data is unaffected) the
//! alignment computes descriptors, the initial map, the mirror test and ZoomOut on a proxy made
//! by **vertex clustering** (a uniform grid whose cell is sized from the surface area for about
//! that many vertices; each cluster at the mean of its vertices, faces kept where their corners
//! fall into three different clusters), then carries the map to every full-resolution vertex
//! through its cluster. The functional map `T`, the signs, the orientation and the shape
//! feature are computed on the full mesh as before.
//!
//! [`AlignOptions::descriptor_vertices`]: super::AlignOptions::descriptor_vertices

use std::collections::HashMap;

use crate::mesh::{Mesh, Normalization, WeldReport};
use crate::util::kdtree::KdTree;

/// The proxy mesh, each full vertex's proxy vertex, and each proxy vertex's lumped mass (the
/// sum of its members').
pub struct Proxy {
    pub mesh: Mesh,
    pub of_vertex: Vec<u32>,
    pub mass: Vec<f64>,
}

/// Clusters `mesh` to about `target` vertices (`mass`: the full mesh's lumped mass).
pub fn cluster(mesh: &Mesh, mass: &[f64], target: usize) -> Proxy {
    let area: f64 = mass.iter().sum();
    // A surface of area A cut by cells of side h meets about A / h² of them (more where it
    // folds): start there and widen the cells until the count is within 1.5 × target.
    let mut h = (area / target as f64).sqrt();
    let (mut proxy, mut of_vertex);
    loop {
        (proxy, of_vertex) = cluster_with(mesh, h);
        if proxy.len() <= target * 3 / 2 || h > 1.0 {
            break;
        }
        h *= 1.25;
    }
    // Faces between three different clusters.
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for f in &mesh.faces {
        let t = f.map(|v| of_vertex[v as usize]);
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            continue;
        }
        let mut key = t;
        key.sort_unstable();
        if seen.insert(key) {
            faces.push(t);
        }
    }
    // Clusters on no face: their members move to the nearest cluster that is on one.
    let mut used = vec![false; proxy.len()];
    for t in &faces {
        for &v in t {
            used[v as usize] = true;
        }
    }
    let mut renum = vec![u32::MAX; proxy.len()];
    let mut verts = Vec::new();
    for (i, &u) in used.iter().enumerate() {
        if u {
            renum[i] = verts.len() as u32;
            verts.push(proxy[i]);
        }
    }
    let ids: Vec<u32> = (0..verts.len() as u32).collect();
    let tree = KdTree::new(&verts, &ids);
    for (v, p) in of_vertex.iter_mut().enumerate() {
        *p = if renum[*p as usize] != u32::MAX {
            renum[*p as usize]
        } else {
            tree.nearest(mesh.vertices[v]).map(|(j, _)| j).unwrap_or(0)
        };
    }
    for t in &mut faces {
        *t = t.map(|v| renum[v as usize]);
    }
    let mut pmass = vec![0.0; verts.len()];
    for (v, &p) in of_vertex.iter().enumerate() {
        pmass[p as usize] += mass[v];
    }
    let n = verts.len();
    let report = WeldReport {
        file_vertices: n,
        file_faces: faces.len(),
        referenced: vec![true; n],
        ..Default::default()
    };
    let proxy_mesh = Mesh {
        vertices: verts,
        faces,
        weld_map: (0..n as u32).collect(),
        normalization: Normalization::identity(),
        report,
        source: mesh.source.clone(),
    };
    Proxy {
        mesh: proxy_mesh,
        of_vertex,
        mass: pmass,
    }
}

/// Grid clustering at cell size `h`: cluster centroids and each vertex's cluster.
fn cluster_with(mesh: &Mesh, h: f64) -> (Vec<[f64; 3]>, Vec<u32>) {
    let mut index: HashMap<[i64; 3], u32> = HashMap::new();
    let mut sum: Vec<[f64; 4]> = Vec::new();
    let mut of_vertex = Vec::with_capacity(mesh.vertices.len());
    for p in &mesh.vertices {
        let key = p.map(|c| (c / h).floor() as i64);
        let id = *index.entry(key).or_insert_with(|| {
            sum.push([0.0; 4]);
            (sum.len() - 1) as u32
        });
        let s = &mut sum[id as usize];
        for a in 0..3 {
            s[a] += p[a];
        }
        s[3] += 1.0;
        of_vertex.push(id);
    }
    (
        sum.iter()
            .map(|s| [s[0] / s[3], s[1] / s[3], s[2] / s[3]])
            .collect(),
        of_vertex,
    )
}
