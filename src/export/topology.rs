//! The vertex set an export writes: the input file's own vertices, split only where glTF
//! needs one attribute set per vertex (an OBJ corner whose `vt` differs from the other corners
//! of the same `v`). Every export vertex remembers its file vertex, so per-file-vertex
//! positions (what the pipeline produces) map onto it.

use crate::mesh::RawMesh;

/// Export vertices and the triangles of each input group (material).
#[derive(Clone, Debug)]
pub struct ExportTopology {
    /// For each export vertex, its file vertex.
    pub file_vertex: Vec<u32>,
    /// Texture coordinates per export vertex (empty when the input had none).
    pub texcoords: Vec<[f32; 2]>,
    /// Vertex colours per export vertex (`None` also when the file's colours only repeated
    /// its materials' base colours, which the materials now carry).
    pub colors: Option<Vec<[f32; 3]>>,
    /// `(group name, triangles over export vertices)`, groups without triangles left out.
    pub primitives: Vec<(String, Vec<[u32; 3]>)>,
    /// The file's material of each primitive, where it had one.
    pub materials: Vec<Option<crate::mesh::Material>>,
}

impl ExportTopology {
    pub fn new(raw: &RawMesh) -> ExportTopology {
        let ngroups = raw.groups.len().max(1);
        let mut prims: Vec<Vec<[u32; 3]>> = vec![Vec::new(); ngroups];
        let group_of =
            |f: usize| (raw.triangle_groups.get(f).copied().unwrap_or(0) as usize).min(ngroups - 1);
        let (file_vertex, texcoords, colors) = match &raw.triangle_texcoords {
            None => {
                for (f, t) in raw.triangles.iter().enumerate() {
                    prims[group_of(f)].push(*t);
                }
                let uv = if raw.texcoords.len() == raw.positions.len() {
                    raw.texcoords.clone()
                } else {
                    Vec::new()
                };
                (
                    (0..raw.positions.len() as u32).collect(),
                    uv,
                    raw.colors.clone(),
                )
            }
            Some(tt) => {
                // Unique (position, texcoord) corners, in order of first use; file vertices no
                // triangle uses are kept (with texcoord 0 of their own) so the file's vertex set
                // survives whole.
                let mut map = std::collections::HashMap::<(u32, u32), u32>::new();
                let mut fv = Vec::new();
                let mut uvs = Vec::new();
                let mut used = vec![false; raw.positions.len()];
                for (f, (t, u)) in raw.triangles.iter().zip(tt).enumerate() {
                    let mut tri = [0u32; 3];
                    for c in 0..3 {
                        let key = (t[c], u[c]);
                        tri[c] = *map.entry(key).or_insert_with(|| {
                            fv.push(t[c]);
                            uvs.push(
                                raw.texcoords
                                    .get(u[c] as usize)
                                    .copied()
                                    .unwrap_or([0.0; 2]),
                            );
                            (fv.len() - 1) as u32
                        });
                        used[t[c] as usize] = true;
                    }
                    prims[group_of(f)].push(tri);
                }
                for (v, u) in used.iter().enumerate() {
                    if !u {
                        fv.push(v as u32);
                        uvs.push([0.0; 2]);
                    }
                }
                let colors = raw
                    .colors
                    .as_ref()
                    .map(|c| fv.iter().map(|&v| c[v as usize]).collect());
                (fv, uvs, colors)
            }
        };
        let names = if raw.groups.is_empty() {
            vec![String::new()]
        } else {
            raw.groups.clone()
        };
        let mut primitives = Vec::new();
        let mut materials = Vec::new();
        for (g, (name, tris)) in names.into_iter().zip(prims).enumerate() {
            if !tris.is_empty() {
                primitives.push((name, tris));
                materials.push(raw.material(g).cloned());
            }
        }
        // glTF's texture origin is the top-left corner.
        let texcoords = if raw.texcoords_top_left {
            texcoords
        } else {
            texcoords.into_iter().map(|[u, v]| [u, 1.0 - v]).collect()
        };
        let colors = if raw.colors_from_materials && materials.iter().any(|m| m.is_some()) {
            None
        } else {
            colors
        };
        ExportTopology {
            file_vertex,
            texcoords,
            colors,
            primitives,
            materials,
        }
    }

    pub fn vertex_count(&self) -> usize {
        self.file_vertex.len()
    }

    /// Per-export-vertex values from per-file-vertex ones.
    pub fn gather<T: Copy>(&self, per_file: &[T]) -> Vec<T> {
        self.file_vertex
            .iter()
            .map(|&v| per_file[v as usize])
            .collect()
    }

    /// Unit vertex normals of the export triangles for `positions` (per export vertex); a
    /// vertex on no triangle or with a zero normal gets +Y.
    pub fn normals(&self, positions: &[[f32; 3]]) -> Vec<[f32; 3]> {
        // Accumulate on file vertices so corners split for texcoords stay smooth.
        let nf = self
            .file_vertex
            .iter()
            .map(|&v| v as usize + 1)
            .max()
            .unwrap_or(0);
        let mut by_file = vec![[0.0f64; 3]; nf];
        for (_, tris) in &self.primitives {
            for t in tris {
                let [a, b, c] = t.map(|i| positions[i as usize].map(|x| x as f64));
                let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                let x = [
                    u[1] * w[2] - u[2] * w[1],
                    u[2] * w[0] - u[0] * w[2],
                    u[0] * w[1] - u[1] * w[0],
                ];
                for &i in t {
                    let f = self.file_vertex[i as usize] as usize;
                    for k in 0..3 {
                        by_file[f][k] += x[k];
                    }
                }
            }
        }
        self.file_vertex
            .iter()
            .map(|&f| {
                let v = by_file[f as usize];
                let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                if l > 1e-30 {
                    [(v[0] / l) as f32, (v[1] / l) as f32, (v[2] / l) as f32]
                } else {
                    [0.0, 1.0, 0.0]
                }
            })
            .collect()
    }
}
