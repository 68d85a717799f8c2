//! The discrete Laplace–Beltrami operator of a [`Mesh`](crate::Mesh): the cotangent stiffness
//! matrix `L` and the lumped mass matrix `M` of linear finite elements.
//!
//! **Conventions.**
//! - `L` is **positive semi-definite**: `L_ij = −½ (cot α_ij + cot β_ij)` for an edge `ij`
//!   (angles opposite the edge), `L_ii = −Σ_j L_ij`. This is the opposite sign of libigl's
//!   `cotmatrix` (negative semi-definite) and the same as pyFM, potpourri3d and
//!   robust-laplacian. `xᵀ L x = ½ Σ_edges w_ij (x_i − x_j)²` is the Dirichlet energy.
//! - `M` is the **lumped barycentric mass**: `M_ii` = one third of the areas of the triangles
//!   incident to `i` (pyFM, potpourri3d and the correspondence network of
//!   `../shared/models/ulrssm` use the same), computed on the input triangulation with mollified
//!   lengths. `Σ M_ii` is the surface area.
//!
//! **Robustness** ([`LaplacianKind::IntrinsicDelaunay`], the default): cotangents are taken on
//! the intrinsic Delaunay triangulation of the mollified metric ([`intrinsic`]); weights are
//! non-negative on every manifold edge, no value is ever NaN or infinite, and near-degenerate
//! triangles do not blow up the condition number. [`LaplacianKind::Cotan`] is the plain
//! cotangent Laplacian of the input triangulation (still mollified) for comparison.
//!
//! **Several components** are joined by weak bridge edges ([`components`]) so that the
//! low-frequency basis is that of one connected shape.

pub mod components;
pub mod intrinsic;

use crate::mesh::Mesh;
use crate::util::Csr;

/// Which triangulation the cotangent weights come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LaplacianKind {
    /// Intrinsic Delaunay triangulation of the mollified input (default).
    IntrinsicDelaunay,
    /// The input triangulation itself (mollified only).
    Cotan,
}

impl LaplacianKind {
    pub fn name(self) -> &'static str {
        match self {
            LaplacianKind::IntrinsicDelaunay => "intrinsic-delaunay",
            LaplacianKind::Cotan => "cotan",
        }
    }
}

/// How to build the operators.
#[derive(Clone, Copy, Debug)]
pub struct LaplacianOptions {
    pub kind: LaplacianKind,
    /// Mollification margin relative to the mean edge length.
    pub mollify_factor: f64,
    /// Join connected components with bridge edges.
    pub bridge_components: bool,
    /// Vertices of the smaller component bridged per component link.
    pub bridge_vertices: usize,
    /// Weight of one bridge edge. Cotangent weights are dimensionless; 1 is the weight of an
    /// edge whose two opposite angles are 45° (a regular grid's axis edge).
    pub bridge_weight: f64,
}

impl Default for LaplacianOptions {
    fn default() -> Self {
        Self {
            kind: LaplacianKind::IntrinsicDelaunay,
            mollify_factor: 1e-5,
            bridge_components: true,
            bridge_vertices: 8,
            bridge_weight: 1.0,
        }
    }
}

/// `L` (sparse, symmetric PSD) and the diagonal of `M`, with what it took to build them.
#[derive(Clone, Debug)]
pub struct Operators {
    pub laplacian: Csr,
    pub mass: Vec<f64>,
    /// Connected components of the input (before bridging).
    pub components: usize,
    pub bridges: usize,
    pub flips: usize,
    pub mollify_eps: f64,
    pub kind: LaplacianKind,
}

impl Operators {
    /// Builds `L` and `M` for `mesh`.
    pub fn build(mesh: &Mesh, opts: &LaplacianOptions) -> Operators {
        Self::from_parts(&mesh.vertices, &mesh.faces, opts)
    }

    /// Builds `L` and `M` for triangles `faces` over `vertices` (every vertex referenced).
    pub fn from_parts(
        vertices: &[[f64; 3]],
        faces: &[[u32; 3]],
        opts: &LaplacianOptions,
    ) -> Operators {
        let n = vertices.len();
        let mut tri = intrinsic::IntrinsicTriangulation::new(vertices, faces, opts.mollify_factor);
        // Mass on the input triangulation (mollified lengths), before any flip.
        let mut mass = vec![0.0f64; n];
        for (f, t) in faces.iter().enumerate() {
            let a = tri.face_area(f) / 3.0;
            for &v in t {
                mass[v as usize] += a;
            }
        }
        if opts.kind == LaplacianKind::IntrinsicDelaunay {
            tri.make_delaunay();
        }
        // One weighted edge per half-edge (an interior edge's two halves add up to its
        // cotangent weight ½(cot α + cot β)).
        let mut edges: Vec<(u32, u32, f64)> = Vec::with_capacity(tri.tail.len());
        for h in 0..tri.tail.len() {
            let i = tri.tail[h];
            let j = tri.tail[if h % 3 == 2 { h - 2 } else { h + 1 }];
            edges.push((i, j, 0.5 * tri.cot_opposite(h)));
        }
        let (comp, ncomp) = components::components(n, faces);
        let mut nbridges = 0;
        if opts.bridge_components && ncomp > 1 {
            let b = components::bridges(
                vertices,
                &comp,
                ncomp,
                opts.bridge_vertices,
                opts.bridge_weight,
            );
            nbridges = b.len();
            edges.extend(b);
        }
        let laplacian = Csr::laplacian_from_edges(n, &edges);
        Operators {
            laplacian,
            mass,
            components: ncomp,
            bridges: nbridges,
            flips: tri.flips,
            mollify_eps: tri.mollify_eps,
            kind: opts.kind,
        }
    }

    pub fn n(&self) -> usize {
        self.mass.len()
    }

    /// Surface area `Σ M_ii`.
    pub fn area(&self) -> f64 {
        self.mass.iter().sum()
    }
}
