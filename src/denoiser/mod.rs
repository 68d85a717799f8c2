//! The spectral diffusion model (paper §3.3): a conditional DDPM over per-frame offsets of the
//! aligned spectral coefficients, `ΔĈ_t = Ĉ_t − Ĉ_0` (T frames × k × xyz), conditioned on the
//! action, the clean first-frame coefficients `Ĉ_0`, the timestep and the shape feature `f`.
//!
//! | file | what |
//! |---|---|
//! | [`layers`] | each layer's forward and backward as plain functions (llm.c style), generic over `f32`/`f64` |
//! | [`model`] | the configuration, the flat parameter buffer and its named tensors, the whole forward/backward |
//! | [`diffusion`] | noise schedule, the loss of Eq. 10–11 and its gradient, DDPM / DDIM sampling with guidance |
//! | [`weights`] | the model file (safetensors: tensors, config, normalization, vocabulary, template) |
//! | [`fast`] | the fast CPU path: f32, batch shards in parallel, buffers kept across steps |
//! | [`train`] | the training set read from a data set file, AdamW, EMA, checkpoints, the loop |
//!
//! The `f64` path ([`Layout::forward`], [`Layout::backward`]) is the reference: the WGSL
//! denoiser and the `f32` fast path are tested against it.

pub mod diffusion;
pub mod eval;
pub mod fast;
pub mod layers;
pub mod model;
pub mod rng;
pub mod train;
pub mod weights;

pub use diffusion::{Conditions, LossWeights, Sampler, Schedule};
pub use model::{Config, Inputs, Layout};
pub use weights::{Model, Normalization, WeightsError};
