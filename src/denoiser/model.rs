//! The transformer denoiser `ε_θ([ΔC̃_t, Ĉ_0], t, a, f)` (paper §3.3) — its configuration, its
//! parameters (one flat buffer carved into named tensors) and its forward and backward passes on
//! the CPU, in `f64`. This is the reference every other implementation is tested against.
//!
//! ```text
//! x_t [B,T,k,3], Ĉ_0 [B,k,3] ──concat──▶ [B·T·k, 6] ──input (6→d)──▶ [B·T, k·d = D]
//!   + pos[T, D] + (time MLP(sinusoid(t)) + action[a]) per sample            = h
//!   (first_frame_condition: x_t alone ──input (3→d)──▶, and Ĉ_0 ──first_frame (3k→D)──▶
//!    added to the per-sample condition)
//! shape feature f [B,k,C] ──feature (C→D)──▶ + feature_pos[k, D]            = F
//! L × { h += SelfAttn(LN(h));  h += CrossAttn(LN(h), F);  h += MLP(LN(h)) }   (pre-LN, GELU)
//! LN(h) ──output (D→3k)──▶ ε̂ [B,T,k,3]   (or x̂₀ with frame 0 pinned to 0: Prediction::X0)
//!   (x0_skip: x̂₀ = √ᾱ_t x_t + √(1−ᾱ_t)·output; band_limit: x̂₀ projected onto the lowest
//!    temporal frequencies, frame 0 zero)
//! ```

use super::layers::*;

/// Architecture of the denoiser. Stored with the weights (safetensors metadata).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Config {
    /// Spectral coefficients per frame (the basis size k).
    pub k: usize,
    /// Frames per sample (T).
    pub frames: usize,
    /// Channels per coefficient after the input projection (d); the token width is `k·d`.
    pub coef_dim: usize,
    /// Transformer blocks.
    pub layers: usize,
    /// Attention heads (must divide `k·d`).
    pub heads: usize,
    /// MLP hidden width as a multiple of the token width.
    pub mlp_ratio: usize,
    /// Channels of the shape feature `f` (k tokens of this width).
    pub feature_dim: usize,
    /// Action labels; the embedding table has one more row, the "no action" entry for guidance.
    pub actions: usize,
    /// Cross-attention to the shape feature (false: the ablation without `f`).
    pub shape_feature: bool,
    /// `ε̂ = √(1−ᾱ_t) x_t + network(…)`: a fixed skip from the noisy input to the output, so the
    /// network learns the residual from the optimal predictor for unit-variance data
    /// (`E[ε | x_t] = √(1−ᾱ_t) x_t`). The objective is still Eq. 7 on ε̂. Off in the shipped
    /// model: on the shared data it learned slower (held-out loss 0.27 against 0.17 after 1,250
    /// steps), and the failure it was meant to fix — deterministic DDIM leaving the data — is
    /// the sampler's, cured by η = 1 (docs/method.md "Architecture").
    #[serde(default)]
    pub eps_skip: bool,
    /// What the network's output is: the noise ε (the paper, Eq. 7) or the clean offsets x₀
    /// (MDM's choice). Models written before this field predict ε.
    #[serde(default)]
    pub prediction: Prediction,
    /// The first-frame coefficients `Ĉ_0` enter as one per-sample condition (a linear map
    /// `3k → k·d` added with the timestep and action embeddings) instead of three of the six
    /// numbers of every coefficient's input projection. With `coef_dim` < 6 the shared `6 → d`
    /// projection cannot pass both the noisy offsets and `Ĉ_0` through (d = 4 in the first
    /// shipped model); this way the projection is `3 → d`.
    #[serde(default)]
    pub first_frame_condition: bool,
    /// An x₀ model's output is `x̂₀ = √ᾱ_t x_t + √(1−ᾱ_t) · network(…)` (frame 0 then pinned):
    /// the best linear predictor of unit-variance data plus a learned residual of unit scale
    /// (the x₀ that v-prediction implies; EDM's `c_skip`, `c_out`). Without it the network
    /// must learn to copy `x_t` through every block at low noise, and the models trained so
    /// did not: at t = 5 their x̂₀ error was 100× the copy's and their prediction did not move
    /// with the noise, so every sample came out near the conditional mean (docs/evaluation.md, "The
    /// motion diagnosis"). Models written before this field have none.
    #[serde(default)]
    pub x0_skip: bool,
    /// x₀ models: `x̂₀` is projected onto the offsets of the `band_limit` lowest temporal
    /// frequencies (DCT-II over the window) with frame 0 zero ([`band_projection`]); 0: off.
    /// The data's windows hold 99.9% of their energy in the 10 lowest of 25 (measured on the
    /// shared training set); white noise spreads evenly over all 25, so the projection removes
    /// most of what a sampler's last steps leave and the network learns only the band.
    #[serde(default)]
    pub band_limit: usize,
    /// Motion history in the condition: for each lag `L` (frames, ascending), the offset
    /// `Ĉ_{−L} − Ĉ_0` of the frame `L` frames before the window's first one joins `Ĉ_0` in the
    /// first-frame condition (needs [`Config::first_frame_condition`]; each lag below
    /// [`Config::frames`], so that a rollout's previous window holds it). A still start (a rest
    /// pose) has zero history. Without it a model started from a mid-stride frame cannot tell
    /// which way the stride goes, and its regression averages both ways into a small motion
    /// (the second window's fade on unseen bodies). Measured (run H1, docs/evaluation.md "Motion history in
    /// the condition"): given the real history the first window fits the data better, but from
    /// a rollout's own history the next window shrinks further; the shipped model has none.
    /// Empty in models written before this field.
    #[serde(default)]
    pub history: Vec<usize>,
}

/// The denoiser's output parameterization.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Prediction {
    /// The noise ε (Ho et al.; the paper's Eq. 7).
    #[default]
    Eps,
    /// The clean offsets x₀, with frame 0 pinned to zero (an offset from the first frame is
    /// zero there by definition, and the offsets of x₀ models are scaled about zero so that it
    /// stays zero when normalized). The samplers take `ε̂ = (x_t − √ᾱ x̂₀)/√(1−ᾱ)`.
    X0,
}

impl Config {
    /// Token width `D = k·d`.
    pub fn width(&self) -> usize {
        self.k * self.coef_dim
    }
    /// Index of the "no action" embedding.
    pub fn null_action(&self) -> usize {
        self.actions
    }
    /// Numbers per coefficient entering the input projection: `[x_t | Ĉ_0]` (6), or `x_t`
    /// alone (3) with [`Config::first_frame_condition`].
    pub fn input_width(&self) -> usize {
        if self.first_frame_condition {
            3
        } else {
            6
        }
    }
    /// Numbers of the per-sample condition vector `Inputs::c0`: `Ĉ_0` (`3k`), then one `3k`
    /// offset per [`Config::history`] lag.
    pub fn condition_width(&self) -> usize {
        3 * self.k * (1 + self.history.len())
    }
    pub fn validate(&self) -> Result<(), String> {
        let d = self.width();
        if !self.history.is_empty() {
            if !self.first_frame_condition {
                return Err(
                    "motion history needs the first frame as a condition (first_frame_condition)"
                        .into(),
                );
            }
            if self.history.windows(2).any(|w| w[0] >= w[1])
                || self.history[0] == 0
                || *self.history.last().unwrap() >= self.frames.max(1)
                || self.history.len() > 8
            {
                return Err(format!("history lags {:?} must be ascending, positive, below the window's {} frames, at most 8 of them", self.history, self.frames));
            }
        }
        if self.k == 0
            || self.frames == 0
            || self.coef_dim == 0
            || self.layers == 0
            || self.heads == 0
            || self.mlp_ratio == 0
        {
            return Err(format!("every size must be positive: {self:?}"));
        }
        if d % self.heads != 0 {
            return Err(format!(
                "heads = {} does not divide the token width k·d = {d}",
                self.heads
            ));
        }
        if d % 2 != 0 {
            return Err(format!(
                "token width k·d = {d} must be even (sinusoidal timestep embedding)"
            ));
        }
        if self.prediction == Prediction::X0 && self.eps_skip {
            return Err("the ε-skip is for ε-prediction; an x₀ model has none".into());
        }
        if self.prediction == Prediction::Eps && self.x0_skip {
            return Err("the x₀ skip is for x₀-prediction; an ε model has none".into());
        }
        if self.band_limit > 0
            && (self.prediction != Prediction::X0 || self.band_limit > self.frames)
        {
            return Err(format!(
                "band_limit {} needs x₀-prediction and at most {} (the frames)",
                self.band_limit, self.frames
            ));
        }
        if self.shape_feature && self.feature_dim == 0 {
            return Err("feature_dim must be positive with the shape feature on".into());
        }
        Ok(())
    }
}

/// A linear layer's place in the flat buffer: weight `[i, o]` row-major at `off`, then the bias `[o]`.
#[derive(Clone, Copy, Debug)]
pub struct Lin {
    pub off: usize,
    pub i: usize,
    pub o: usize,
}
impl Lin {
    fn w<'a, T>(&self, p: &'a [T]) -> &'a [T] {
        &p[self.off..self.off + self.i * self.o]
    }
    fn b<'a, T>(&self, p: &'a [T]) -> &'a [T] {
        &p[self.off + self.i * self.o..self.off + self.i * self.o + self.o]
    }
    fn grads<'a, T>(&self, g: &'a mut [T]) -> (&'a mut [T], &'a mut [T]) {
        g[self.off..self.off + self.i * self.o + self.o].split_at_mut(self.i * self.o)
    }
    fn forward<T: Real>(&self, p: &[T], y: &mut [T], x: &[T], n: usize, ex: Exec) {
        linear_forward_par(
            y,
            x,
            self.w(p),
            Some(self.b(p)),
            n,
            self.i,
            self.o,
            ex.par().unwrap_or(par(n, self.i, self.o)),
        );
    }
    fn backward<T: Real>(
        &self,
        p: &[T],
        g: &mut [T],
        dx: Option<&mut [T]>,
        dy: &[T],
        x: &[T],
        n: usize,
        ex: Exec,
    ) {
        let (dw, db) = self.grads(g);
        linear_backward_par(
            dx,
            dw,
            Some(db),
            dy,
            x,
            self.w(p),
            n,
            self.i,
            self.o,
            ex.par(),
        );
    }
}

/// A LayerNorm's gain `[c]` at `off`, then its bias `[c]`.
#[derive(Clone, Copy, Debug)]
pub struct Norm {
    pub off: usize,
    pub c: usize,
}
impl Norm {
    fn forward<T: Real>(&self, p: &[T], a: &mut NormActs<T>, x: &[T]) {
        let (g, b) = p[self.off..self.off + 2 * self.c].split_at(self.c);
        let rows = x.len() / self.c;
        sized(&mut a.y, rows * self.c);
        sized(&mut a.mean, rows);
        sized(&mut a.rstd, rows);
        layernorm_forward(&mut a.y, &mut a.mean, &mut a.rstd, x, g, b, self.c);
    }
    fn backward<T: Real>(
        &self,
        p: &[T],
        gr: &mut [T],
        dx: &mut [T],
        dy: &[T],
        x: &[T],
        a: &NormActs<T>,
    ) {
        let g = &p[self.off..self.off + self.c];
        let (dg, db) = gr[self.off..self.off + 2 * self.c].split_at_mut(self.c);
        layernorm_backward(dx, dg, db, dy, x, &a.mean, &a.rstd, g, self.c);
    }
}

/// One block's tensors.
#[derive(Clone, Debug)]
pub struct BlockSlots {
    pub ln1: Norm,
    pub q: Lin,
    pub k: Lin,
    pub v: Lin,
    pub o: Lin,
    pub cross: Option<CrossSlots>,
    pub ln3: Norm,
    pub fc: Lin,
    pub proj: Lin,
}

/// A block's cross-attention to the shape tokens.
#[derive(Clone, Debug)]
pub struct CrossSlots {
    pub ln: Norm,
    pub q: Lin,
    pub k: Lin,
    pub v: Lin,
    pub o: Lin,
}

/// Every named tensor of the model: its name, shape and offset in the flat buffer.
#[derive(Clone, Debug)]
pub struct Layout {
    pub config: Config,
    pub tensors: Vec<(String, Vec<usize>, usize)>,
    pub len: usize,
    pub input: Lin,
    pub pos: usize,
    pub time1: Lin,
    pub time2: Lin,
    pub action: usize,
    pub feature: Option<(Lin, usize)>,
    /// `Ĉ_0` (`3k`) → the per-sample condition (`D`), with [`Config::first_frame_condition`].
    pub first_frame: Option<Lin>,
    pub blocks: Vec<BlockSlots>,
    pub lnf: Norm,
    pub output: Lin,
}

struct Builder {
    tensors: Vec<(String, Vec<usize>, usize)>,
    len: usize,
}
impl Builder {
    fn raw(&mut self, name: String, shape: Vec<usize>) -> usize {
        let off = self.len;
        self.len += shape.iter().product::<usize>();
        self.tensors.push((name, shape, off));
        off
    }
    fn lin(&mut self, name: &str, i: usize, o: usize) -> Lin {
        let off = self.raw(format!("{name}.weight"), vec![i, o]);
        self.raw(format!("{name}.bias"), vec![o]);
        Lin { off, i, o }
    }
    fn norm(&mut self, name: &str, c: usize) -> Norm {
        let off = self.raw(format!("{name}.weight"), vec![c]);
        self.raw(format!("{name}.bias"), vec![c]);
        Norm { off, c }
    }
}

impl Layout {
    pub fn new(config: &Config) -> Self {
        let c = config;
        let d = c.width();
        let mut b = Builder {
            tensors: Vec::new(),
            len: 0,
        };
        let input = b.lin("input", c.input_width(), c.coef_dim);
        let pos = b.raw("pos_embedding".into(), vec![c.frames, d]);
        let time1 = b.lin("time.fc1", d, d);
        let time2 = b.lin("time.fc2", d, d);
        let action = b.raw("action_embedding".into(), vec![c.actions + 1, d]);
        let feature = c.shape_feature.then(|| {
            (
                b.lin("feature", c.feature_dim, d),
                b.raw("feature_pos".into(), vec![c.k, d]),
            )
        });
        let first_frame = c
            .first_frame_condition
            .then(|| b.lin("first_frame", c.condition_width(), d));
        let blocks = (0..c.layers)
            .map(|l| {
                let n = |s: &str| format!("blocks.{l}.{s}");
                BlockSlots {
                    ln1: b.norm(&n("ln1"), d),
                    q: b.lin(&n("attn.q"), d, d),
                    k: b.lin(&n("attn.k"), d, d),
                    v: b.lin(&n("attn.v"), d, d),
                    o: b.lin(&n("attn.out"), d, d),
                    cross: c.shape_feature.then(|| CrossSlots {
                        ln: b.norm(&n("ln2"), d),
                        q: b.lin(&n("cross.q"), d, d),
                        k: b.lin(&n("cross.k"), d, d),
                        v: b.lin(&n("cross.v"), d, d),
                        o: b.lin(&n("cross.out"), d, d),
                    }),
                    ln3: b.norm(&n("ln3"), d),
                    fc: b.lin(&n("mlp.fc"), d, c.mlp_ratio * d),
                    proj: b.lin(&n("mlp.proj"), c.mlp_ratio * d, d),
                }
            })
            .collect();
        let lnf = b.norm("ln_final", d);
        let output = b.lin("output", d, 3 * c.k);
        Self {
            config: c.clone(),
            tensors: b.tensors,
            len: b.len,
            input,
            pos,
            time1,
            time2,
            action,
            feature,
            first_frame,
            blocks,
            lnf,
            output,
        }
    }

    /// GPT-2's initialization: weights N(0, 0.02²), the residual projections N(0, (0.02/√(2L))²),
    /// biases 0, LayerNorm gains 1; embeddings N(0, 0.02²). Deterministic for a seed.
    pub fn init(&self, seed: u64) -> Vec<f64> {
        let mut p = vec![0.0; self.len];
        let mut rng = super::rng::Rng::new(seed);
        let resid = 0.02 / (2.0 * self.config.layers as f64).sqrt();
        for (name, shape, off) in &self.tensors {
            let n: usize = shape.iter().product();
            let dst = &mut p[*off..off + n];
            if name.ends_with(".bias") {
                continue;
            }
            if name.starts_with("ln") || name.contains(".ln") {
                dst.fill(1.0);
                continue;
            }
            let std = if name.ends_with("attn.out.weight")
                || name.ends_with("cross.out.weight")
                || name.ends_with("mlp.proj.weight")
            {
                resid
            } else {
                0.02
            };
            for v in dst.iter_mut() {
                *v = std * rng.gaussian();
            }
        }
        p
    }
}

/// One forward's inputs for a batch of `B` samples (all normalized as the model was trained).
#[derive(Clone, Debug)]
pub struct Inputs<'a> {
    /// Noisy offsets `[B, T, k, 3]`.
    pub x: &'a [f64],
    /// First-frame coefficients `[B, k, 3]`, each followed by its motion history
    /// (`[B, 1 + H, k, 3]` with the [`Config::history`] lags: [`Config::condition_width`] per sample).
    pub c0: &'a [f64],
    /// Diffusion timestep per sample (0-based, as a real number).
    pub t: &'a [f64],
    /// Action index per sample; `config.actions` is "no action".
    pub action: &'a [usize],
    /// Shape features `[B, k, C]` (ignored without cross-attention).
    pub feature: &'a [f64],
    /// Per sample, the coefficient of the skip `x_t → ε̂` (`√(1−ᾱ_t)` with `eps_skip`) or
    /// `x_t → x̂₀` (`√ᾱ_t` with `x0_skip`); empty: none.
    pub skip: &'a [f64],
    /// Per sample, the scale of the network's output (`√(1−ᾱ_t)` with `x0_skip`); empty: 1.
    pub out_scale: &'a [f64],
}

/// How a forward or backward runs. Both compute the same function.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exec {
    /// The reference: each matmul on both cores when large, attention as per-token loops.
    Reference,
    /// One shard of [`super::fast`]: everything on the calling thread.
    Shard,
}
impl Exec {
    fn par(self) -> Option<faer::Par> {
        match self {
            Exec::Reference => None,
            Exec::Shard => Some(faer::Par::Seq),
        }
    }
}

/// `v` resized to `n` zeros, keeping its allocation.
fn zeroed<T: Real>(v: &mut Vec<T>, n: usize) {
    v.clear();
    v.resize(n, T::of(0.0));
}

/// `v` resized to `n` without clearing when it already has that length: for outputs that are
/// overwritten whole (a matmul's `Replace`, an elementwise map).
fn sized<T: Real>(v: &mut Vec<T>, n: usize) {
    if v.len() != n {
        zeroed(v, n);
    }
}

#[derive(Clone, Debug, Default)]
struct NormActs<T> {
    y: Vec<T>,
    mean: Vec<T>,
    rstd: Vec<T>,
}

#[derive(Clone, Debug, Default)]
struct AttnActs<T> {
    q: Vec<T>,
    k: Vec<T>,
    v: Vec<T>,
    att: Vec<T>,
    out: Vec<T>,
}

#[derive(Clone, Debug, Default)]
struct BlockActs<T> {
    /// Residual stream entering the block, after self-attention, after cross-attention.
    h0: Vec<T>,
    h1: Vec<T>,
    h2: Vec<T>,
    ln1: NormActs<T>,
    sa: AttnActs<T>,
    ln2: NormActs<T>,
    ca: AttnActs<T>,
    ln3: NormActs<T>,
    fc: Vec<T>,
    gelu: Vec<T>,
}

/// Everything the backward needs from one forward. Reused across calls of
/// [`Layout::forward_into`], it keeps its allocations.
#[derive(Clone, Debug, Default)]
pub struct Activations<T = f64> {
    batch: usize,
    xin: Vec<T>,
    tsin: Vec<T>,
    t1: Vec<T>,
    t1s: Vec<T>,
    cond: Vec<T>,
    action: Vec<usize>,
    c0_in: Vec<T>,
    feature_in: Vec<T>,
    feature: Vec<T>,
    blocks: Vec<BlockActs<T>>,
    h: Vec<T>,
    tmp: Vec<T>,
    h_last: Vec<T>,
    lnf: NormActs<T>,
    /// The prediction ε̂ (or x̂₀) `[B, T, k, 3]`.
    pub out: Vec<T>,
    /// The output scale per sample the forward applied (empty: 1).
    out_scale: Vec<f64>,
}

/// The backward's buffers, reusable across calls of [`Layout::backward_with`].
#[derive(Clone, Debug, Default)]
pub struct Scratch<T = f64> {
    dout: Vec<T>,
    dh: Vec<T>,
    dy: Vec<T>,
    dg: Vec<T>,
    dfc: Vec<T>,
    dattn: Vec<T>,
    dq_in: Vec<T>,
    dkv_in: Vec<T>,
    dq: Vec<T>,
    dk: Vec<T>,
    dv: Vec<T>,
    dfeat: Vec<T>,
    dcond: Vec<T>,
    dt1s: Vec<T>,
    dt1: Vec<T>,
    block: Vec<T>,
}

/// Adds `v[b]` (`[B, D]`) to every token of sample b in `h` (`[B·T, D]`).
fn add_per_sample<T: Real>(h: &mut [T], v: &[T], t: usize, d: usize) {
    for (r, row) in h.chunks_exact_mut(d).enumerate() {
        let b = r / t;
        for (x, &y) in row.iter_mut().zip(&v[b * d..(b + 1) * d]) {
            *x += y;
        }
    }
}

impl Layout {
    /// The forward pass (the reference, in `f64`); returns every activation (ε̂ in `out`).
    pub fn forward(&self, p: &[f64], inp: &Inputs) -> Activations {
        let mut a = Activations::default();
        self.forward_into(p, inp, &mut a, Exec::Reference);
        a
    }

    /// The forward pass in any [`Real`], into reusable activations.
    pub fn forward_into<T: Real>(&self, p: &[T], inp: &Inputs, a: &mut Activations<T>, ex: Exec) {
        let c = &self.config;
        let (k, t, d, hd) = (c.k, c.frames, c.width(), c.width() / c.heads);
        let b = inp.t.len();
        let n = b * t;
        assert_eq!(inp.x.len(), n * k * 3, "x must be [B, T, k, 3]");
        assert_eq!(
            inp.c0.len(),
            b * c.condition_width(),
            "c0 must be [B, 1 + H, k, 3]"
        );
        assert_eq!(inp.action.len(), b);
        assert_eq!(p.len(), self.len, "parameters must match the layout");
        a.batch = b;
        a.action.clear();
        a.action.extend_from_slice(inp.action);
        // [B·T·k, 6] = [x_t | Ĉ_0] per coefficient, or [B·T·k, 3] = x_t with Ĉ_0 a condition.
        let iw = c.input_width();
        if c.first_frame_condition {
            convert_from_f64(&mut a.xin, inp.x);
        } else {
            zeroed(&mut a.xin, n * k * 6);
            for r in 0..n {
                let s = r / t;
                for j in 0..k {
                    let dst = &mut a.xin[(r * k + j) * 6..(r * k + j + 1) * 6];
                    for i in 0..3 {
                        dst[i] = T::of(inp.x[(r * k + j) * 3 + i]);
                        dst[3 + i] = T::of(inp.c0[(s * k + j) * 3 + i]);
                    }
                }
            }
        }
        debug_assert_eq!(a.xin.len(), n * k * iw);
        let mut h = std::mem::take(&mut a.h);
        sized(&mut h, n * d);
        self.input.forward(p, &mut h, &a.xin, n * k, ex);
        // + positional embedding per frame.
        let pos = &p[self.pos..self.pos + t * d];
        for (r, row) in h.chunks_exact_mut(d).enumerate() {
            for (x, &y) in row.iter_mut().zip(&pos[(r % t) * d..(r % t + 1) * d]) {
                *x += y;
            }
        }
        // Timestep MLP and action embedding, one vector per sample.
        convert_from_f64(&mut a.tsin, &timestep_embedding(inp.t, d));
        sized(&mut a.t1, b * d);
        self.time1.forward(p, &mut a.t1, &a.tsin, b, ex);
        sized(&mut a.t1s, b * d);
        silu_forward(&mut a.t1s, &a.t1);
        sized(&mut a.cond, b * d);
        self.time2.forward(p, &mut a.cond, &a.t1s, b, ex);
        for (s, &ac) in inp.action.iter().enumerate() {
            assert!(ac <= c.actions, "action index {ac} out of range");
            let e = &p[self.action + ac * d..self.action + (ac + 1) * d];
            add_assign(&mut a.cond[s * d..(s + 1) * d], e);
        }
        if let Some(ff) = &self.first_frame {
            convert_from_f64(&mut a.c0_in, inp.c0);
            sized(&mut a.tmp, b * d);
            ff.forward(p, &mut a.tmp, &a.c0_in, b, ex);
            add_assign(&mut a.cond, &a.tmp);
        }
        add_per_sample(&mut h, &a.cond, t, d);
        // Shape tokens.
        if let Some((lin, fpos)) = &self.feature {
            assert_eq!(
                inp.feature.len(),
                b * k * c.feature_dim,
                "feature must be [B, k, C]"
            );
            convert_from_f64(&mut a.feature_in, inp.feature);
            sized(&mut a.feature, b * k * d);
            lin.forward(p, &mut a.feature, &a.feature_in, b * k, ex);
            let fp = &p[*fpos..fpos + k * d];
            for (r, row) in a.feature.chunks_exact_mut(d).enumerate() {
                add_assign(row, &fp[(r % k) * d..(r % k + 1) * d]);
            }
        }
        a.blocks.resize_with(self.blocks.len(), Default::default);
        let m = c.mlp_ratio * d;
        sized(&mut a.tmp, n * d);
        for (blk, ba) in self.blocks.iter().zip(a.blocks.iter_mut()) {
            let o = &mut a.tmp;
            ba.h0.clone_from(&h);
            blk.ln1.forward(p, &mut ba.ln1, &h);
            attn_forward(
                p,
                (&blk.q, &blk.k, &blk.v),
                &mut ba.sa,
                &ba.ln1.y,
                &ba.ln1.y,
                AttnShape {
                    batch: b,
                    tq: t,
                    tk: t,
                    heads: c.heads,
                    hd,
                },
                ex,
            );
            blk.o.forward(p, o, &ba.sa.out, n, ex);
            add_assign(&mut h, o);
            ba.h1.clone_from(&h);
            if let Some(cr) = &blk.cross {
                cr.ln.forward(p, &mut ba.ln2, &h);
                attn_forward(
                    p,
                    (&cr.q, &cr.k, &cr.v),
                    &mut ba.ca,
                    &ba.ln2.y,
                    &a.feature,
                    AttnShape {
                        batch: b,
                        tq: t,
                        tk: k,
                        heads: c.heads,
                        hd,
                    },
                    ex,
                );
                cr.o.forward(p, o, &ba.ca.out, n, ex);
                add_assign(&mut h, o);
            }
            ba.h2.clone_from(&h);
            blk.ln3.forward(p, &mut ba.ln3, &h);
            sized(&mut ba.fc, n * m);
            blk.fc.forward(p, &mut ba.fc, &ba.ln3.y, n, ex);
            sized(&mut ba.gelu, n * m);
            gelu_forward(&mut ba.gelu, &ba.fc);
            blk.proj.forward(p, o, &ba.gelu, n, ex);
            add_assign(&mut h, o);
        }
        self.lnf.forward(p, &mut a.lnf, &h);
        a.h_last.clone_from(&h);
        a.h = h;
        sized(&mut a.out, n * 3 * k);
        self.output.forward(p, &mut a.out, &a.lnf.y, n, ex);
        let per = t * k * 3;
        a.out_scale.clear();
        if !inp.out_scale.is_empty() {
            assert_eq!(inp.out_scale.len(), b, "out_scale must be [B]");
            a.out_scale.extend_from_slice(inp.out_scale);
            for (i, o) in a.out.iter_mut().enumerate() {
                *o *= T::of(inp.out_scale[i / per]);
            }
        }
        if !inp.skip.is_empty() {
            assert_eq!(inp.skip.len(), b, "skip must be [B]");
            for (i, (o, &x)) in a.out.iter_mut().zip(inp.x).enumerate() {
                *o += T::of(inp.skip[i / per] * x);
            }
        }
        if c.band_limit > 0 {
            band_limit(&mut a.out, &band_projection(t, c.band_limit), t, k * 3);
        }
        if c.prediction == Prediction::X0 {
            // Frame 0 of x̂₀ is the known zero offset.
            zero_first_frames(&mut a.out, t, k * 3);
        }
    }

    /// The backward pass (the reference, in `f64`): given `∂L/∂ε̂` (`[B, T, k, 3]`),
    /// accumulates `∂L/∂θ` into `grad` (the flat layout). Inputs are data, not differentiated.
    pub fn backward(&self, p: &[f64], a: &Activations, dout: &[f64], grad: &mut [f64]) {
        self.backward_with(p, a, dout, grad, &mut Scratch::default(), Exec::Reference);
    }

    /// The backward pass in any [`Real`], with reusable buffers.
    pub fn backward_with<T: Real>(
        &self,
        p: &[T],
        a: &Activations<T>,
        dout: &[T],
        grad: &mut [T],
        s: &mut Scratch<T>,
        ex: Exec,
    ) {
        let c = &self.config;
        let (k, t, d, hd) = (c.k, c.frames, c.width(), c.width() / c.heads);
        let b = a.batch;
        let n = b * t;
        let m = c.mlp_ratio * d;
        assert_eq!(grad.len(), self.len);
        zeroed(&mut s.dh, n * d);
        zeroed(&mut s.dy, n * d);
        s.dout.clear();
        s.dout.extend_from_slice(dout);
        if c.prediction == Prediction::X0 {
            zero_first_frames(&mut s.dout, t, k * 3);
        }
        if c.band_limit > 0 {
            // The projection is symmetric: its transpose is itself.
            band_limit(&mut s.dout, &band_projection(t, c.band_limit), t, k * 3);
        }
        if !a.out_scale.is_empty() {
            let per = t * k * 3;
            for (i, g) in s.dout.iter_mut().enumerate() {
                *g *= T::of(a.out_scale[i / per]);
            }
        }
        self.output
            .backward(p, grad, Some(&mut s.dy), &s.dout, &a.lnf.y, n, ex);
        self.lnf
            .backward(p, grad, &mut s.dh, &s.dy, &a.h_last, &a.lnf);
        zeroed(
            &mut s.dfeat,
            if self.feature.is_some() { b * k * d } else { 0 },
        );
        for (blk, ba) in self.blocks.iter().zip(&a.blocks).rev() {
            // MLP branch: h3 = h2 + proj(gelu(fc(ln3(h2)))).
            zeroed(&mut s.dg, n * m);
            blk.proj
                .backward(p, grad, Some(&mut s.dg), &s.dh, &ba.gelu, n, ex);
            zeroed(&mut s.dfc, n * m);
            gelu_backward(&mut s.dfc, &ba.fc, &s.dg);
            zeroed(&mut s.dy, n * d);
            blk.fc
                .backward(p, grad, Some(&mut s.dy), &s.dfc, &ba.ln3.y, n, ex);
            blk.ln3.backward(p, grad, &mut s.dh, &s.dy, &ba.h2, &ba.ln3);
            // Cross-attention branch: h2 = h1 + out(attn(q(ln2(h1)), k(F), v(F))).
            if let Some(cr) = &blk.cross {
                zeroed(&mut s.dattn, n * d);
                cr.o.backward(p, grad, Some(&mut s.dattn), &s.dh, &ba.ca.out, n, ex);
                zeroed(&mut s.dy, n * d);
                attn_backward(
                    p,
                    grad,
                    (&cr.q, &cr.k, &cr.v),
                    &ba.ca,
                    &ba.ln2.y,
                    &a.feature,
                    Dx {
                        q: &mut s.dy,
                        kv: &mut s.dfeat,
                    },
                    AttnScratch {
                        dout: &s.dattn,
                        dq: &mut s.dq,
                        dk: &mut s.dk,
                        dv: &mut s.dv,
                        block: &mut s.block,
                    },
                    AttnShape {
                        batch: b,
                        tq: t,
                        tk: k,
                        heads: c.heads,
                        hd,
                    },
                    ex,
                );
                cr.ln.backward(p, grad, &mut s.dh, &s.dy, &ba.h1, &ba.ln2);
            }
            // Self-attention branch: h1 = h0 + out(attn(q, k, v of ln1(h0))).
            zeroed(&mut s.dattn, n * d);
            blk.o
                .backward(p, grad, Some(&mut s.dattn), &s.dh, &ba.sa.out, n, ex);
            zeroed(&mut s.dq_in, n * d);
            zeroed(&mut s.dkv_in, n * d);
            attn_backward(
                p,
                grad,
                (&blk.q, &blk.k, &blk.v),
                &ba.sa,
                &ba.ln1.y,
                &ba.ln1.y,
                Dx {
                    q: &mut s.dq_in,
                    kv: &mut s.dkv_in,
                },
                AttnScratch {
                    dout: &s.dattn,
                    dq: &mut s.dq,
                    dk: &mut s.dk,
                    dv: &mut s.dv,
                    block: &mut s.block,
                },
                AttnShape {
                    batch: b,
                    tq: t,
                    tk: t,
                    heads: c.heads,
                    hd,
                },
                ex,
            );
            add_assign(&mut s.dq_in, &s.dkv_in);
            blk.ln1
                .backward(p, grad, &mut s.dh, &s.dq_in, &ba.h0, &ba.ln1);
        }
        // Shape tokens: F = feature(f) + feature_pos.
        if let Some((lin, fpos)) = &self.feature {
            for (r, row) in s.dfeat.chunks_exact(d).enumerate() {
                add_assign(&mut grad[fpos + (r % k) * d..fpos + (r % k + 1) * d], row);
            }
            lin.backward(p, grad, None, &s.dfeat, &a.feature_in, b * k, ex);
        }
        // h = input(xin) + pos + cond[b].
        zeroed(&mut s.dcond, b * d);
        for (r, row) in s.dh.chunks_exact(d).enumerate() {
            let smp = r / t;
            add_assign(&mut s.dcond[smp * d..(smp + 1) * d], row);
            add_assign(
                &mut grad[self.pos + (r % t) * d..self.pos + (r % t + 1) * d],
                row,
            );
        }
        for (smp, &ac) in a.action.iter().enumerate() {
            add_assign(
                &mut grad[self.action + ac * d..self.action + (ac + 1) * d],
                &s.dcond[smp * d..(smp + 1) * d],
            );
        }
        if let Some(ff) = &self.first_frame {
            ff.backward(p, grad, None, &s.dcond, &a.c0_in, b, ex);
        }
        zeroed(&mut s.dt1s, b * d);
        self.time2
            .backward(p, grad, Some(&mut s.dt1s), &s.dcond, &a.t1s, b, ex);
        zeroed(&mut s.dt1, b * d);
        silu_backward(&mut s.dt1, &a.t1, &s.dt1s);
        self.time1.backward(p, grad, None, &s.dt1, &a.tsin, b, ex);
        self.input.backward(p, grad, None, &s.dh, &a.xin, n * k, ex);
    }
}

/// The orthogonal projection (`T × T`, row-major, symmetric) onto the sequences of the `kb`
/// lowest DCT-II frequencies over `T` frames whose frame 0 is zero: `P = B (I − u uᵀ/|u|²) Bᵀ`
/// with `B` the orthonormal DCT columns `0 … kb−1` and `u = B[0, :]ᵀ` (the constraint row).
pub fn band_projection(t: usize, kb: usize) -> Vec<f64> {
    let kb = kb.min(t);
    // B, t × kb, row-major, and u = B[0, :].
    let b: Vec<f64> = (0..t)
        .flat_map(|n| {
            (0..kb).map(move |j| {
                let s = if j == 0 {
                    (1.0 / t as f64).sqrt()
                } else {
                    (2.0 / t as f64).sqrt()
                };
                s * (std::f64::consts::PI / t as f64 * (n as f64 + 0.5) * j as f64).cos()
            })
        })
        .collect();
    let row = |n: usize| &b[n * kb..(n + 1) * kb];
    let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(a, c)| a * c).sum::<f64>();
    let uu = dot(row(0), row(0));
    let mut p = vec![0.0; t * t];
    for a in 0..t {
        for c in 0..t {
            // Σ_ij B[a,i] (δ_ij − u_i u_j/|u|²) B[c,j]
            p[a * t + c] = dot(row(a), row(c)) - dot(row(a), row(0)) * dot(row(c), row(0)) / uu;
        }
    }
    p
}

/// `x ← P x` along the frames of every sample and entry (`x` `[B, T, m]`, `p` `T × T`).
pub(crate) fn band_limit<T: Real>(x: &mut [T], p: &[f64], t: usize, m: usize) {
    let pt: Vec<T> = p.iter().map(|&v| T::of(v)).collect();
    let mut col = vec![T::of(0.0); t];
    for s in x.chunks_exact_mut(t * m) {
        for j in 0..m {
            for (f, c) in col.iter_mut().enumerate() {
                *c = s[f * m + j];
            }
            for f in 0..t {
                let row = &pt[f * t..(f + 1) * t];
                s[f * m + j] = row.iter().zip(&col).map(|(&a, &b)| a * b).sum();
            }
        }
    }
}

/// Zeroes frame 0 of every sample of `x` (`[B, T, m]`): an x₀ model's pinned first frame.
fn zero_first_frames<T: Real>(x: &mut [T], t: usize, m: usize) {
    for s in x.chunks_exact_mut(t * m) {
        s[..m].fill(T::of(0.0));
    }
}

/// Projects queries from `xq` (`[B·tq, D]`) and keys/values from `xkv` (`[B·tk, D_kv]`), then attends.
fn attn_forward<T: Real>(
    p: &[T],
    (lq, lk, lv): (&Lin, &Lin, &Lin),
    a: &mut AttnActs<T>,
    xq: &[T],
    xkv: &[T],
    shape: AttnShape,
    ex: Exec,
) {
    let AttnShape {
        batch: b,
        tq,
        tk,
        heads,
        hd,
    } = shape;
    let d = heads * hd;
    sized(&mut a.q, b * tq * d);
    sized(&mut a.k, b * tk * d);
    sized(&mut a.v, b * tk * d);
    sized(&mut a.att, b * heads * tq * tk);
    sized(&mut a.out, b * tq * d);
    lq.forward(p, &mut a.q, xq, b * tq, ex);
    lk.forward(p, &mut a.k, xkv, b * tk, ex);
    lv.forward(p, &mut a.v, xkv, b * tk, ex);
    match ex {
        Exec::Reference => attention_forward(&mut a.out, &mut a.att, &a.q, &a.k, &a.v, shape),
        Exec::Shard => attention_forward_fast(&mut a.out, &mut a.att, &a.q, &a.k, &a.v, shape),
    }
}

/// Where [`attn_backward`] accumulates the gradients of its query and key/value inputs.
struct Dx<'a, T> {
    q: &'a mut Vec<T>,
    kv: &'a mut Vec<T>,
}

/// The attention backward's own buffers, out of the [`Scratch`].
struct AttnScratch<'a, T> {
    dout: &'a [T],
    dq: &'a mut Vec<T>,
    dk: &'a mut Vec<T>,
    dv: &'a mut Vec<T>,
    block: &'a mut Vec<T>,
}

/// Backward of [`attn_forward`]: accumulates `∂/∂xq` into `dx.q` and `∂/∂xkv` into `dx.kv`.
fn attn_backward<T: Real>(
    p: &[T],
    g: &mut [T],
    (lq, lk, lv): (&Lin, &Lin, &Lin),
    a: &AttnActs<T>,
    xq: &[T],
    xkv: &[T],
    dx: Dx<'_, T>,
    s: AttnScratch<'_, T>,
    shape: AttnShape,
    ex: Exec,
) {
    let AttnShape {
        batch: b,
        tq,
        tk,
        heads,
        hd,
    } = shape;
    let d = heads * hd;
    zeroed(s.dq, b * tq * d);
    zeroed(s.dk, b * tk * d);
    zeroed(s.dv, b * tk * d);
    match ex {
        Exec::Reference => {
            attention_backward(s.dq, s.dk, s.dv, s.dout, &a.att, &a.q, &a.k, &a.v, shape)
        }
        Exec::Shard => {
            zeroed(s.block, tq * tk);
            attention_backward_fast(
                s.dq, s.dk, s.dv, s.block, s.dout, &a.att, &a.q, &a.k, &a.v, shape,
            )
        }
    }
    lq.backward(p, g, Some(dx.q), s.dq, xq, b * tq, ex);
    lk.backward(p, g, Some(&mut *dx.kv), s.dk, xkv, b * tk, ex);
    lv.backward(p, g, Some(dx.kv), s.dv, xkv, b * tk, ex);
}

impl Layout {
    /// Multiply-adds ×2 of one forward at batch `b` (linears and attention products; the
    /// elementwise work is left out).
    pub fn forward_flops(&self, b: usize) -> f64 {
        let c = &self.config;
        let (k, t, d) = (c.k, c.frames, c.width());
        let n = (b * t) as f64;
        let lin = |rows: f64, l: &Lin| 2.0 * rows * (l.i * l.o) as f64;
        let mut f = lin(n * k as f64, &self.input)
            + lin(b as f64, &self.time1)
            + lin(b as f64, &self.time2)
            + lin(n, &self.output);
        if let Some((l, _)) = &self.feature {
            f += lin((b * k) as f64, l);
        }
        if let Some(l) = &self.first_frame {
            f += lin(b as f64, l);
        }
        for blk in &self.blocks {
            f += lin(n, &blk.q)
                + lin(n, &blk.k)
                + lin(n, &blk.v)
                + lin(n, &blk.o)
                + lin(n, &blk.fc)
                + lin(n, &blk.proj);
            f += 4.0 * n * (t * d) as f64;
            if let Some(cr) = &blk.cross {
                f += lin(n, &cr.q)
                    + lin((b * k) as f64, &cr.k)
                    + lin((b * k) as f64, &cr.v)
                    + lin(n, &cr.o);
                f += 4.0 * n * (k * d) as f64;
            }
        }
        f
    }
}
