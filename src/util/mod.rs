//! Small shared building blocks: the CSR sparse matrix, a static k-d tree, atomic file output,
//! tensor files (safetensors, [`tensors`]),
//! deterministic pseudo-random numbers.

pub mod alloc;
pub mod csr;
pub mod kdtree;
pub mod limits;
pub mod real;
pub mod rng;
pub mod tensors;
pub mod write;

pub use csr::Csr;
pub use kdtree::KdTree;
