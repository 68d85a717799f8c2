//! The ULRSSM feature network (Cao, Roetzer & Bernard 2023): a 4-block DiffusionNet variant
//! with spectral diffusion, read from the authors' `.pth` checkpoints and run on the CPU with
//! faer, layer by layer as `SPEC.md` §4 describes: in f32, as the authors' PyTorch model runs
//! ([`UlrssmNet::forward`]), or in f64 ([`UlrssmNet::forward_in`]), the reference; both match the
//! golden outputs to the same few 1e-5 (`tests/features.rs`), and the f32 pass takes 0.30 s
//! against 0.76 s for the 8,431-vertex horse on the 2-core build VM (`bench-align`).
//!
//! ```text
//! x  [V, IN]      xyz (smal, tosca) or WKS (dt4d, faust_scape)
//! h  = x·W_firstᵀ + b_first                         [V, C]
//! for each block:                                    (C = 128)
//!   hd = Φ · (exp(−λ t) ⊙ Φᵀ (m ⊙ h))               spectral diffusion, t per channel
//!   X, Y = gradX·hd, gradY·hd                        tangent gradients
//!   g  = tanh(X ⊙ (P X − Q Y) + Y ⊙ (P X + Q Y))     P = A_re, Q = A_im  (ULRSSM's formula)
//!   h  = h + MLP([h | hd | g])                       384 → 128 → 128 → 128, ReLU between
//! out = h·W_lastᵀ + b_last                           [V, D]  (D = 256, raw)
//! ```

use std::path::Path;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};

use super::wks::wks;
use super::FeatureGeometry;
use crate::align::checkpoint::{Checkpoint, CheckpointError, Tensor};
use crate::util::real::{tanh, Real};

/// What the first layer reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NetInput {
    /// Unit-area xyz positions (`smal.pth`, `tosca.pth`; +Y up).
    Xyz,
    /// 128 WKS descriptors (`dt4d.pth`, `faust_scape.pth`).
    Wks,
}

/// A linear layer `y = x·Wᵀ + b`, `W` stored `[out, in]` as in PyTorch, in the float type of
/// the forward pass (the checkpoint's f32, or those values widened to f64).
#[derive(Clone, Debug)]
struct Linear<T> {
    w: Mat<T>,
    b: Option<Vec<T>>,
}

impl<T: Real> Linear<T> {
    /// `y = x Wᵀ + b` for `x` [V, in].
    fn apply(&self, x: MatRef<'_, T>) -> Mat<T> {
        let mut y = Mat::<T>::zeros(x.nrows(), self.w.nrows());
        self.apply_into(x, &mut y, Accum::Replace);
        if let Some(b) = &self.b {
            for j in 0..y.ncols() {
                for i in 0..y.nrows() {
                    y[(i, j)] += b[j];
                }
            }
        }
        y
    }

    /// `y (+)= x Wᵀ` (no bias).
    fn apply_into(&self, x: MatRef<'_, T>, y: &mut Mat<T>, accum: Accum) {
        matmul(
            y.as_mut(),
            accum,
            x,
            self.w.transpose(),
            T::of(1.0),
            Par::rayon(0),
        );
    }
}

impl Linear<f32> {
    fn cast<T: Real>(&self) -> Linear<T> {
        Linear {
            w: Mat::from_fn(self.w.nrows(), self.w.ncols(), |i, j| {
                T::of(self.w[(i, j)] as f64)
            }),
            b: self
                .b
                .as_ref()
                .map(|b| b.iter().map(|&v| T::of(v as f64)).collect()),
        }
    }
}

/// One DiffusionNet block (`SPEC.md` §4.2).
#[derive(Clone, Debug)]
struct Block<T> {
    /// Learned diffusion time per channel, clamped to ≥ 1e-8.
    time: Vec<T>,
    a_re: Linear<T>,
    a_im: Linear<T>,
    /// First MLP layer split by input: columns of h, hd and g.
    mlp0: [Linear<T>; 3],
    b0: Vec<T>,
    mlp1: Linear<T>,
    mlp2: Linear<T>,
}

impl Block<f32> {
    fn cast<T: Real>(&self) -> Block<T> {
        let v = |x: &[f32]| x.iter().map(|&v| T::of(v as f64)).collect();
        Block {
            time: v(&self.time),
            a_re: self.a_re.cast(),
            a_im: self.a_im.cast(),
            mlp0: std::array::from_fn(|i| self.mlp0[i].cast()),
            b0: v(&self.b0),
            mlp1: self.mlp1.cast(),
            mlp2: self.mlp2.cast(),
        }
    }
}

/// The pretrained feature extractor.
#[derive(Clone, Debug)]
pub struct UlrssmNet {
    pub input: NetInput,
    /// Input width (3 or 128), hidden width C, output width D.
    pub in_width: usize,
    pub width: usize,
    pub out_width: usize,
    /// The checkpoint's f32 weights.
    first: Linear<f32>,
    blocks: Vec<Block<f32>>,
    last: Linear<f32>,
    /// Where it was read from.
    pub source: String,
    /// FNV-1a 64 of its tensors (names, shapes, values in name order): which weights made a
    /// stored template side ([`crate::align::stored_side`]).
    pub fingerprint: String,
}

fn unexpected(path: &Path, what: String) -> CheckpointError {
    CheckpointError::Unexpected {
        path: path.to_path_buf(),
        what,
    }
}

impl UlrssmNet {
    /// Reads a ULRSSM checkpoint (`smal.pth`, `dt4d.pth`, ...).
    pub fn open(path: &Path) -> Result<UlrssmNet, CheckpointError> {
        Self::from_checkpoint(&Checkpoint::open(path)?)
    }

    /// Builds the network from a parsed checkpoint, checking every key and shape. The state
    /// dict may sit at the top level or under `networks.feature_extractor` (as the authors save it).
    pub fn from_checkpoint(ck: &Checkpoint) -> Result<UlrssmNet, CheckpointError> {
        let path = ck.path.as_path();
        let prefix = ck
            .tensors
            .keys()
            .find_map(|k| k.strip_suffix("first_linear.weight"))
            .ok_or_else(|| unexpected(path, format!("no `first_linear.weight` among its {} tensors: this is not a ULRSSM / DiffusionNet feature extractor", ck.tensors.len())))?
            .trim_end_matches('.')
            .to_string();
        let t = ck.sub(&prefix);
        let get = |name: &str, shape: &[usize]| -> Result<&Tensor, CheckpointError> {
            let x = t
                .get(name)
                .ok_or_else(|| unexpected(path, format!("tensor `{name}` is missing")))?;
            if x.shape != shape {
                return Err(unexpected(
                    path,
                    format!(
                        "tensor `{name}` has shape {:?}, expected {:?}",
                        x.shape, shape
                    ),
                ));
            }
            Ok(x)
        };
        let first_w = t.get("first_linear.weight").unwrap();
        if first_w.shape.len() != 2 {
            return Err(unexpected(
                path,
                format!(
                    "`first_linear.weight` has shape {:?}, expected [C, IN]",
                    first_w.shape
                ),
            ));
        }
        let (width, in_width) = (first_w.shape[0], first_w.shape[1]);
        let input = match in_width {
            3 => NetInput::Xyz,
            128 => NetInput::Wks,
            other => {
                return Err(unexpected(
                    path,
                    format!(
                        "`first_linear.weight` reads {other} inputs; expected 3 (xyz) or 128 (WKS)"
                    ),
                ))
            }
        };
        let out_width = t.get("last_linear.weight").map(|x| x.shape[0]).unwrap_or(0);
        let linear = |name: &str,
                      out: usize,
                      inp: usize,
                      bias: bool|
         -> Result<Linear<f32>, CheckpointError> {
            let w = get(&format!("{name}.weight"), &[out, inp])?;
            let w = Mat::from_fn(out, inp, |i, j| w.data[i * inp + j]);
            let b = if bias {
                Some(get(&format!("{name}.bias"), &[out])?.data.clone())
            } else {
                None
            };
            Ok(Linear { w, b })
        };
        let first = linear("first_linear", width, in_width, true)?;
        let last = linear("last_linear", out_width.max(1), width, true)?;
        let nblocks = (0..)
            .take_while(|b| t.contains_key(&format!("blocks.{b}.diffusion.diffusion_time")))
            .count();
        if nblocks == 0 {
            return Err(unexpected(
                path,
                "no `blocks.0.diffusion.diffusion_time`: no DiffusionNet blocks".into(),
            ));
        }
        let mut blocks = Vec::with_capacity(nblocks);
        for b in 0..nblocks {
            let p = format!("blocks.{b}");
            let time = get(&format!("{p}.diffusion.diffusion_time"), &[width])?
                .data
                .iter()
                .map(|&v| v.max(1e-8))
                .collect();
            let m0 = linear(
                &format!("{p}.mlp.miniMLP_linear_000"),
                width,
                3 * width,
                true,
            )?;
            let part = |c: usize| Linear {
                w: m0.w.subcols(c * width, width).to_owned(),
                b: None,
            };
            blocks.push(Block {
                time,
                a_re: linear(&format!("{p}.gradient_features.A_re"), width, width, false)?,
                a_im: linear(&format!("{p}.gradient_features.A_im"), width, width, false)?,
                mlp0: [part(0), part(1), part(2)],
                b0: m0.b.clone().unwrap(),
                mlp1: linear(&format!("{p}.mlp.miniMLP_linear_001"), width, width, true)?,
                mlp2: linear(&format!("{p}.mlp.miniMLP_linear_002"), width, width, true)?,
            });
        }
        let expected = 4 + nblocks * 9;
        if t.len() != expected {
            let known = |k: &str| {
                k.starts_with("first_linear.")
                    || k.starts_with("last_linear.")
                    || (0..nblocks).any(|b| k.starts_with(&format!("blocks.{b}.")))
            };
            let extra: Vec<&String> = t.keys().filter(|k| !known(k)).collect();
            return Err(unexpected(
                path,
                format!(
                    "{} tensors under `{prefix}`, expected {expected}; unexpected keys: {extra:?}",
                    t.len()
                ),
            ));
        }
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for &b in bytes {
                h ^= b as u64;
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        for (name, x) in &t {
            eat(name.as_bytes());
            x.shape.iter().for_each(|d| eat(&(*d as u64).to_le_bytes()));
            x.data.iter().for_each(|v| eat(&v.to_le_bytes()));
        }
        Ok(UlrssmNet {
            input,
            in_width,
            width,
            out_width,
            first,
            blocks,
            last,
            source: path.display().to_string(),
            fingerprint: format!("{h:016x}"),
        })
    }

    /// Parameter count.
    pub fn parameters(&self) -> usize {
        let lin = |l: &Linear<f32>| l.w.nrows() * l.w.ncols() + l.b.as_ref().map_or(0, |b| b.len());
        lin(&self.first)
            + lin(&self.last)
            + self
                .blocks
                .iter()
                .map(|b| {
                    b.time.len()
                        + lin(&b.a_re)
                        + lin(&b.a_im)
                        + b.mlp0.iter().map(lin).sum::<usize>()
                        + b.b0.len()
                        + lin(&b.mlp1)
                        + lin(&b.mlp2)
                })
                .sum::<usize>()
    }

    /// The network input for `geo`: its f32 xyz or its 128 WKS descriptors.
    pub fn input_for(&self, geo: &FeatureGeometry) -> Mat<f64> {
        match self.input {
            NetInput::Xyz => Mat::from_fn(geo.n(), 3, |i, j| geo.verts[i][j] as f64),
            NetInput::Wks => {
                let k = geo.evals.len().min(128);
                wks(&geo.evals[..k], geo.evecs.subcols(0, k), &geo.mass, 128)
            }
        }
    }

    /// Per-vertex features [V, D] of `geo` (raw: not normalized), computed in f32.
    pub fn forward(&self, geo: &FeatureGeometry) -> Mat<f64> {
        self.forward_in::<f32>(geo)
    }

    /// [`forward`](Self::forward) in the float type `T` (f64: the reference).
    pub fn forward_in<T: Real>(&self, geo: &FeatureGeometry) -> Mat<f64> {
        let x = self.input_for(geo);
        self.forward_traced::<T>(geo, x.as_ref(), &mut |_, _| {})
    }

    /// The forward pass in `T` from a given input [V, IN], reporting each intermediate as
    /// `trace(name, tensor)`: `first_linear`, `block{b}.diffused`, `block{b}.grad_x`,
    /// `block{b}.grad_y`, `block{b}.grad_features`, `block{b}.out` (the golden file's names).
    pub fn forward_traced<T: Real>(
        &self,
        geo: &FeatureGeometry,
        x: MatRef<'_, f64>,
        trace: &mut dyn FnMut(&str, MatRef<'_, T>),
    ) -> Mat<f64> {
        assert_eq!(
            x.ncols(),
            self.in_width,
            "UlrssmNet::forward: input has {} columns, the network reads {}",
            x.ncols(),
            self.in_width
        );
        assert_eq!(x.nrows(), geo.n());
        let n = geo.n();
        let kk = geo.evals.len().min(128).min(geo.evecs.ncols());
        let phi = Mat::<T>::from_fn(n, kk, |i, j| T::of(geo.evecs[(i, j)]));
        let mass: Vec<T> = geo.mass.iter().map(|&m| T::of(m)).collect();
        let c = self.width;
        let zero = T::of(0.0);
        let x = Mat::<T>::from_fn(x.nrows(), x.ncols(), |i, j| T::of(x[(i, j)]));
        let mut h = self.first.cast::<T>().apply(x.as_ref());
        trace("first_linear", h.as_ref());
        let mut spec = Mat::<T>::zeros(kk, c);
        let mut hd = Mat::<T>::zeros(n, c);
        let mut gx = Mat::<T>::zeros(n, c);
        let mut gy = Mat::<T>::zeros(n, c);
        let mut z = Mat::<T>::zeros(n, c);
        for (bi, blk) in self.blocks.iter().enumerate() {
            let blk = blk.cast::<T>();
            // 1. spectral diffusion
            let mh = Mat::from_fn(n, c, |i, j| mass[i] * h[(i, j)]);
            matmul(
                spec.as_mut(),
                Accum::Replace,
                phi.transpose(),
                mh.as_ref(),
                T::of(1.0),
                Par::rayon(0),
            );
            for j in 0..c {
                for k in 0..kk {
                    let decay = T::of((-geo.evals[k] * blk.time[j].to_f64()).exp());
                    spec[(k, j)] *= decay;
                }
            }
            matmul(
                hd.as_mut(),
                Accum::Replace,
                phi.as_ref(),
                spec.as_ref(),
                T::of(1.0),
                Par::rayon(0),
            );
            trace(&format!("block{bi}.diffused"), hd.as_ref());
            // 2. gradients
            geo.grad_x.mul_dense(hd.as_ref(), gx.as_mut());
            geo.grad_y.mul_dense(hd.as_ref(), gy.as_mut());
            trace(&format!("block{bi}.grad_x"), gx.as_ref());
            trace(&format!("block{bi}.grad_y"), gy.as_ref());
            // 3. gradient features, ULRSSM's combination
            let px = blk.a_re.apply(gx.as_ref());
            let qy = blk.a_im.apply(gy.as_ref());
            let g = Mat::from_fn(n, c, |i, j| {
                let (x, y) = (gx[(i, j)], gy[(i, j)]);
                let (bre, bim) = (px[(i, j)] - qy[(i, j)], px[(i, j)] + qy[(i, j)]);
                tanh(x * bre + y * bim)
            });
            trace(&format!("block{bi}.grad_features"), g.as_ref());
            // 4. MLP on [h | hd | g]
            blk.mlp0[0].apply_into(h.as_ref(), &mut z, Accum::Replace);
            blk.mlp0[1].apply_into(hd.as_ref(), &mut z, Accum::Add);
            blk.mlp0[2].apply_into(g.as_ref(), &mut z, Accum::Add);
            for j in 0..c {
                for i in 0..n {
                    z[(i, j)] = (z[(i, j)] + blk.b0[j]).max(zero);
                }
            }
            let mut z1 = blk.mlp1.apply(z.as_ref());
            for v in z1.col_iter_mut() {
                for x in v.iter_mut() {
                    *x = x.max(zero);
                }
            }
            let z2 = blk.mlp2.apply(z1.as_ref());
            // 5. residual
            for j in 0..c {
                for i in 0..n {
                    h[(i, j)] += z2[(i, j)];
                }
            }
            trace(&format!("block{bi}.out"), h.as_ref());
        }
        let out = self.last.cast::<T>().apply(h.as_ref());
        Mat::from_fn(out.nrows(), out.ncols(), |i, j| out[(i, j)].to_f64())
    }
}
