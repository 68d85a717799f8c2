//! # spectralflow
//!
//! Action-conditioned animation of static meshes in the Laplacian spectral domain, after
//! *SpectralFlow* (`../shared/paper/SpectralFlow.txt`). Each pipeline stage lives in a folder of
//! its own name:
//!
//! | stage | module |
//! |---|---|
//! | mesh input, welding, normalization, the procedural template, OBJ output | [`mesh`] |
//! | cotangent Laplacian `L` and lumped mass `M` | [`laplacian`] |
//! | the k lowest eigenpairs of `L φ = λ M φ` | [`spectrum`] |
//! | regularized spectral reconstruction (paper Eq. 3–5) | [`reconstruct`] |
//! | basis alignment to the template: ULRSSM features, functional maps, T, S, f (§3.1) | [`align`] |
//! | 4D data: animated glTF, OBJ sequences, `.anime`, actions, the dataset builder | [`data`] |
//! | GPU engine: context, kernels (`shaders/`) | [`gpu`] |
//! | evaluation: action recognizer, FID, diversity, ARAP, RMSE, plots, reports | [`eval`] |
//! | denoiser: transformer DDPM, training, sampling, rollouts (§3.3) | [`denoiser`] |
//! | decode, deformation graph, skinning, preview, loops (§3.3, A.1) | [`animate`] |
//! | GLB (morph, skinned) and OBJ export | [`export`] |
//! | **the product API**: `Animator` — mesh + action → `Animation` | [`pipeline`] |
//! | the command-line tool (argument parsing and printing around [`pipeline`]) | [`cli`] |
//!
//! Shared helpers (CSR matrices, a k-d tree, atomic file writes) are in [`util`]; what the
//! project ships in `assets/`, compiled in, in [`assets`].

pub mod align;
pub mod animate;
pub mod assets;
pub mod cli;
pub mod data;
pub mod denoiser;
pub mod eval;
pub mod export;
pub mod gpu;
pub mod laplacian;
pub mod mesh;
pub mod pipeline;
pub mod reconstruct;
pub mod spectrum;
pub mod util;

pub use laplacian::{LaplacianKind, LaplacianOptions, Operators};
pub use mesh::{Mesh, RawMesh};
pub use reconstruct::{Reconstructor, SmoothnessTerm};
pub use spectrum::{EigenOptions, Eigenbasis};
