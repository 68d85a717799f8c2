//! Mesh input and output: the file's own topology ([`RawMesh`]), the welded, cleaned and
//! normalized surface the operators are built on ([`Mesh`]), and the maps between them.
//!
//! - [`io`]: readers for OBJ, OFF, PLY (ASCII, binary little/big endian), glTF/GLB and their
//!   gzip-compressed variants; OBJ output.
//! - [`weld`]: merging of vertices duplicated per face or per material.
//! - [`normalize`]: the unit-sphere normalization of the paper.

pub mod io;
pub mod normalize;
pub mod shapes;
pub mod template;
pub mod weld;

use std::path::{Path, PathBuf};

pub use io::{load_raw, MeshError};
pub use normalize::Normalization;
pub use weld::{WeldOptions, WeldReport};

/// A mesh exactly as its file gives it: vertices in the file's own order, triangles (polygons
/// fan-triangulated) indexing them, and whatever per-vertex attributes the file carried, so that
/// every output can be written back on the original topology.
#[derive(Clone, Debug, Default)]
pub struct RawMesh {
    /// Where it came from (for error messages and outputs).
    pub source: PathBuf,
    /// Vertex positions in file order, in the file's units and frame.
    pub positions: Vec<[f64; 3]>,
    /// Triangles indexing `positions`.
    pub triangles: Vec<[u32; 3]>,
    /// Texture coordinates: per vertex when `triangle_texcoords` is `None` (PLY, glTF), else a
    /// separate table indexed per corner (OBJ's `vt`).
    pub texcoords: Vec<[f32; 2]>,
    pub triangle_texcoords: Option<Vec<[u32; 3]>>,
    /// The texture coordinates have their origin at the image's top-left corner (glTF's
    /// convention); otherwise bottom-left (OBJ's and PLY's). Each writer converts.
    pub texcoords_top_left: bool,
    /// Per-vertex colours (RGB in [0, 1]) when the file has them.
    pub colors: Option<Vec<[f32; 3]>>,
    /// Group (OBJ material, glTF primitive/material) of each triangle, indexing `groups`.
    pub triangle_groups: Vec<u32>,
    pub groups: Vec<String>,
    /// The material of each group where the file described one (glTF materials; OBJ `mtllib`
    /// entries), indexed like `groups` (shorter or `None`: unknown).
    pub materials: Vec<Option<Material>>,
    /// `colors` were made from the materials' base colours (a glTF file with several flat
    /// materials and no `COLOR_0`), not read from the file's vertices.
    pub colors_from_materials: bool,
}

/// What an export needs of a file's material: PBR factors and the base-colour texture.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub name: String,
    /// Linear RGBA.
    pub base_color: [f32; 4],
    pub metallic: f32,
    pub roughness: f32,
    pub double_sided: bool,
    /// `OPAQUE`, `MASK` or `BLEND` (glTF's `alphaMode`).
    pub alpha_mode: String,
    pub alpha_cutoff: f32,
    /// Linear RGB.
    pub emissive: [f32; 3],
    pub base_color_texture: Option<Image>,
    /// The other maps glTF defines (read from glTF inputs that bind them to `TEXCOORD_0`):
    /// `metallicRoughnessTexture`, `normalTexture` (with its scale), `occlusionTexture` (with
    /// its strength) and `emissiveTexture`.
    pub metallic_roughness_texture: Option<Image>,
    pub normal_texture: Option<(Image, f32)>,
    pub occlusion_texture: Option<(Image, f32)>,
    pub emissive_texture: Option<Image>,
}

impl Material {
    /// A plain material: base colour only.
    pub fn flat(name: &str, base_color: [f32; 4]) -> Material {
        Material {
            name: name.into(),
            base_color,
            metallic: 0.0,
            roughness: 0.8,
            double_sided: true,
            alpha_mode: "OPAQUE".into(),
            alpha_cutoff: 0.5,
            emissive: [0.0; 3],
            base_color_texture: None,
            metallic_roughness_texture: None,
            normal_texture: None,
            occlusion_texture: None,
            emissive_texture: None,
        }
    }
}

/// An encoded image as the file held it (PNG or JPEG bytes).
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub bytes: Vec<u8>,
    /// `image/png` or `image/jpeg`.
    pub mime: String,
}

impl Image {
    /// The MIME type of PNG or JPEG bytes (by their signature), `None` for anything else.
    pub fn sniff(bytes: &[u8]) -> Option<&'static str> {
        if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
            Some("image/png")
        } else if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
            Some("image/jpeg")
        } else {
            None
        }
    }
}

impl RawMesh {
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// The material of group `g`, if the file described it.
    pub fn material(&self, g: usize) -> Option<&Material> {
        self.materials.get(g).and_then(|m| m.as_ref())
    }
}

/// The surface the pipeline works on: vertices welded by position, unreferenced vertices and
/// degenerate or duplicate faces dropped, coordinates normalized to the unit sphere
/// (bounding-box centre at the origin, farthest vertex at distance 1).
#[derive(Clone, Debug)]
pub struct Mesh {
    /// Normalized positions of the welded vertices (order: first occurrence in the file).
    pub vertices: Vec<[f64; 3]>,
    /// Triangles over `vertices`, each with positive area, no two with the same vertex set.
    pub faces: Vec<[u32; 3]>,
    /// For every vertex of the file (in file order), its welded vertex. An unreferenced file
    /// vertex is mapped to the nearest welded vertex, so it follows the motion.
    pub weld_map: Vec<u32>,
    /// `normalized = (file − center) · scale`.
    pub normalization: Normalization,
    /// What the cleaning did.
    pub report: WeldReport,
    pub source: PathBuf,
}

impl Mesh {
    /// Reads, welds and normalizes a mesh file.
    pub fn load(path: &Path, opts: &WeldOptions) -> Result<(RawMesh, Mesh), MeshError> {
        let raw = load_raw(path)?;
        let mesh = Mesh::from_raw(&raw, opts)?;
        Ok((raw, mesh))
    }

    /// As [`Mesh::load`], from the file's bytes in memory ([`io::parse_raw`]).
    pub fn from_bytes(
        path: &Path,
        bytes: Vec<u8>,
        opts: &WeldOptions,
    ) -> Result<(RawMesh, Mesh), MeshError> {
        let raw = io::parse_raw(path, bytes)?;
        let mesh = Mesh::from_raw(&raw, opts)?;
        Ok((raw, mesh))
    }

    /// Welds, cleans and normalizes a [`RawMesh`].
    pub fn from_raw(raw: &RawMesh, opts: &WeldOptions) -> Result<Mesh, MeshError> {
        let welded = weld::weld(raw, opts)?;
        let normalization = Normalization::unit_sphere(&welded.vertices);
        let vertices = welded
            .vertices
            .iter()
            .map(|&p| normalization.apply(p))
            .collect();
        Ok(Mesh {
            vertices,
            faces: welded.faces,
            weld_map: welded.weld_map,
            normalization,
            report: welded.report,
            source: raw.source.clone(),
        })
    }

    pub fn vertex_count(&self) -> usize {
        self.vertices.len()
    }

    /// Positions of the file's vertices (file order, file frame) for per-welded-vertex
    /// normalized positions `welded` — the way every output goes back to the input.
    pub fn to_file_positions(&self, welded: &[[f64; 3]]) -> Vec<[f64; 3]> {
        self.weld_map
            .iter()
            .map(|&w| self.normalization.invert(welded[w as usize]))
            .collect()
    }

    /// Welded, normalized positions of a mesh with the same file topology as this one (a pose
    /// of the same character), through this mesh's weld map and normalization.
    pub fn weld_like(&self, other: &RawMesh) -> Result<Vec<[f64; 3]>, MeshError> {
        self.weld_positions(&other.source, &other.positions)
    }

    /// As [`weld_like`](Self::weld_like) for bare file-order positions (`source` names them in
    /// errors): no topology is copied.
    pub fn weld_positions(
        &self,
        source: &Path,
        positions: &[[f64; 3]],
    ) -> Result<Vec<[f64; 3]>, MeshError> {
        if positions.len() != self.weld_map.len() {
            return Err(MeshError::format(
                source,
                "vertex count",
                format!(
                    "{} vertices, as many as {} (a target must share the mesh's topology), found {}",
                    self.weld_map.len(),
                    self.source.display(),
                    positions.len()
                ),
            ));
        }
        let mut sum = vec![[0.0f64; 3]; self.vertices.len()];
        let mut count = vec![0u32; self.vertices.len()];
        // Only referenced file vertices define a welded vertex's position; the nearest-vertex
        // fallback of unreferenced ones must not pull it.
        for (f, &w) in self.weld_map.iter().enumerate() {
            if self.report.referenced[f] {
                let p = self.normalization.apply(positions[f]);
                for a in 0..3 {
                    sum[w as usize][a] += p[a];
                }
                count[w as usize] += 1;
            }
        }
        Ok(sum
            .iter()
            .zip(&count)
            .map(|(s, &c)| {
                let c = c.max(1) as f64;
                [s[0] / c, s[1] / c, s[2] / c]
            })
            .collect())
    }
}

impl Mesh {
    /// A mesh made in memory (procedural shapes, tests): welded as a file would be.
    pub fn from_triangles(
        vertices: Vec<[f64; 3]>,
        faces: Vec<[u32; 3]>,
        opts: &WeldOptions,
    ) -> Result<(RawMesh, Mesh), MeshError> {
        let raw = RawMesh {
            source: PathBuf::from("<memory>"),
            triangle_groups: vec![0; faces.len()],
            groups: vec![String::new()],
            positions: vertices,
            triangles: faces,
            ..Default::default()
        };
        let mesh = Mesh::from_raw(&raw, opts)?;
        Ok((raw, mesh))
    }
}
