//! Shift-invert block Lanczos with full reorthogonalization and thick restart.
//!
//! The operator is `A = K⁻¹M` with `K = L + σM`; it is self-adjoint in the M inner product and
//! its largest eigenvalues `μ = 1/(λ + σ)` belong to the smallest `λ` of the pencil `(L, M)`.
//! The basis `V` (n × m, `VᵀMV = I`) grows by blocks `V_{j+1} R_{j+1} = A V_j − V C_j`; the
//! projection coefficients `C_j = Vᵀ M A V_j` are the columns of `T = Vᵀ M A V`, so the
//! Rayleigh–Ritz matrix costs nothing extra. Reorthogonalization: first against the last two
//! blocks (the three-term recurrence), then one classical Gram–Schmidt pass against the whole
//! basis, and a second pass only where a column lost more than half its norm (DGKS).
//!
//! Convergence is estimated from the Arnoldi relation `A V = V T + V_{next} R E_lastᵀ`: for a
//! Ritz pair `(μ, x = V y)` the pencil residual is `L x − λ M x = −K f / μ` with
//! `f = V_{next} R (E_lastᵀ y)`, which needs only `K V_{next}` (one sparse product per block).
//! Pairs that pass the estimate are then checked with their true residuals.

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use super::gram::RowBlock;
use super::shift_invert::ShiftInvert;
use super::{dense_eigen, random_block, scale_rows, svqb, SolveStats, SpectrumError};
use crate::util::Csr;

/// A column-major n × m basis that grows by whole blocks without copying. Columns are padded
/// to a multiple of 8 rows (64 bytes): with an odd column stride faer repacks the whole basis
/// in every product (measured: 4× slower Ritz vectors at 556k vertices).
struct Basis {
    n: usize,
    /// Column stride.
    ld: usize,
    /// Columns reserved at creation.
    capacity_cols: usize,
    data: Vec<f64>,
}

impl Basis {
    fn new(n: usize, capacity_cols: usize) -> Basis {
        let ld = n.div_ceil(8) * 8;
        Basis {
            n,
            ld,
            capacity_cols,
            data: Vec::with_capacity(ld * capacity_cols),
        }
    }
    fn cols(&self) -> usize {
        self.data.len() / self.ld.max(1)
    }
    fn all(&self) -> MatRef<'_, f64> {
        self.range(0, self.cols())
    }
    fn range(&self, start: usize, count: usize) -> MatRef<'_, f64> {
        if count == 0 {
            return MatRef::from_column_major_slice(&[], self.n, 0);
        }
        let slice = &self.data[start * self.ld..(start + count - 1) * self.ld + self.n];
        MatRef::from_column_major_slice_with_stride(slice, self.n, count, self.ld)
    }
    fn push(&mut self, w: MatRef<'_, f64>) {
        for c in 0..w.ncols() {
            match w.col(c).try_as_col_major() {
                Some(col) => self.data.extend_from_slice(col.as_slice()),
                None => self.data.extend((0..self.n).map(|i| w[(i, c)])),
            }
            self.data.extend(std::iter::repeat_n(0.0, self.ld - self.n));
        }
    }
    /// The Ritz vectors `X = V Y` (n × k, k ≤ m), formed in place over the first k columns
    /// row panel by row panel (each panel of V is read whole before its rows are overwritten,
    /// on two threads), then moved out into memory the rest of the basis frees; the basis is
    /// empty after.
    fn take_ritz_vectors(&mut self, y: MatRef<'_, f64>) -> Mat<f64> {
        let (n, ld, m, k) = (self.n, self.ld, y.nrows(), y.ncols());
        assert!(k <= m && m <= self.cols());
        const PANEL: usize = 512;
        let ptr = ColsPtr(self.data.as_mut_ptr());
        let panels = n.div_ceil(PANEL);
        // Threads where the products use them (`par_for`'s threshold).
        let halves = if matches!(super::par_for(n), Par::Seq) {
            1
        } else {
            2
        };
        std::thread::scope(|s| {
            for h in 0..halves {
                let (p0, p1) = (h * panels / halves, (h + 1) * panels / halves);
                s.spawn(move || {
                    let ptr = ptr;
                    let mut tmp = Mat::<f64>::zeros(PANEL, k);
                    for p in p0..p1 {
                        let (r0, rows) = (p * PANEL, PANEL.min(n - p * PANEL));
                        // SAFETY: rows r0 .. r0 + rows of every column are this thread's alone,
                        // and the views stay inside the basis's m columns of stride ld.
                        let vp = unsafe {
                            MatRef::from_raw_parts(
                                ptr.0.add(r0) as *const f64,
                                rows,
                                m,
                                1,
                                ld as isize,
                            )
                        };
                        matmul(
                            tmp.as_mut().subrows_mut(0, rows),
                            Accum::Replace,
                            vp,
                            y,
                            1.0,
                            Par::Seq,
                        );
                        // SAFETY: as for `vp` above: these rows are this thread's alone, inside the columns.
                        let mut xp = unsafe {
                            MatMut::from_raw_parts_mut(ptr.0.add(r0), rows, k, 1, ld as isize)
                        };
                        xp.copy_from(tmp.as_ref().subrows(0, rows));
                    }
                });
            }
        });
        // Keep the first k columns, give the rest back to the allocator (in place), and copy
        // them out into the memory just given back.
        self.data.truncate(k * ld);
        self.data.shrink_to_fit();
        let x = Mat::from_fn(n, k, |i, j| self.data[j * ld + i]);
        self.data = Vec::new();
        x
    }
    /// Appends `Q = W T` (W's columns combined by the b × c matrix T), writing each element
    /// once, and returns `M Q` by rows — the next block's right-hand sides — from the same pass.
    fn push_product(&mut self, w: &RowBlock, t: MatRef<'_, f64>, mass: &[f64]) -> RowBlock {
        let (start, c, ld, n) = (self.cols(), t.ncols(), self.ld, self.n);
        let len = (start + c) * ld;
        self.data.reserve(c * ld);
        let spare = &mut self.data.spare_capacity_mut()[..c * ld];
        for j in 0..c {
            for x in &mut spare[j * ld + n..(j + 1) * ld] {
                x.write(0.0);
            }
        }
        // SAFETY: MaybeUninit<f64> has f64's layout; the view covers rows 0..n of the c new
        // columns (stride ld), which `times_into` writes in full before anything reads them.
        let view = unsafe {
            MatMut::from_raw_parts_mut(spare.as_mut_ptr() as *mut f64, n, c, 1, ld as isize)
        };
        let scaled = w.times_into(t, view, mass);
        // SAFETY: every element of the c new columns is written: padding above, rows by
        // times_into.
        unsafe { self.data.set_len(len) };
        scaled
    }

    /// Appends the M-orthonormal columns `q` and returns `M q` by rows.
    fn push_start(&mut self, q: Mat<f64>, mass: &[f64]) -> RowBlock {
        self.push(q.as_ref());
        let mut rows = RowBlock::from_cols(q.as_ref());
        rows.scale_rows(mass);
        rows
    }
    fn truncate(&mut self, cols: usize) {
        self.data.truncate(cols * self.ld);
    }
}

pub(super) struct LanczosParams<'a> {
    pub start: Option<&'a Mat<f64>>,
    /// When the problem is a row permutation of the caller's: the caller's row of each row
    /// (`rows[i]`). Random start vectors are drawn by the caller's row, so the iteration starts
    /// from the same vectors whatever the order.
    pub rows: Option<&'a [usize]>,
    pub k: usize,
    pub block: usize,
    pub max_basis: usize,
    pub tol: f64,
    pub max_restarts: usize,
    pub seed: u64,
}

/// Returns the k polished Ritz pairs (see [`Polished`]).
pub(super) fn run(
    laplacian: &Csr,
    mass: &[f64],
    si: &ShiftInvert,
    p: &LanczosParams<'_>,
    stats: &mut SolveStats,
    progress: &mut dyn FnMut(f64),
) -> Result<Polished, SpectrumError> {
    let n = mass.len();
    let k = p.k;
    let b = p.block.min(n).max(1);
    let maxm = p.max_basis.min(n).max(k);
    let sigma = si.sigma;
    let debug = std::env::var_os("SPECTRALFLOW_DEBUG_EIGEN").is_some();
    // ‖M x‖₂ for an M-unit x is about this (exact for uniform masses); only the estimate uses it.
    let mx_scale = (mass.iter().map(|m| m * m).sum::<f64>() / mass.iter().sum::<f64>()).sqrt();

    let mut v = Basis::new(n, maxm + b);
    let mut t = Mat::<f64>::zeros(maxm + b, maxm + b);
    // The start block, M-orthonormal.
    let mut start = random_block(n, b, p.seed, p.rows);
    if let Some(s) = p.start {
        // Smooth start functions first, leaving at least one random column.
        for j in 0..s.ncols().min(b.saturating_sub(1)) {
            start.as_mut().col_mut(j).copy_from(s.col(j));
        }
    }
    // The last block's first column and width in the basis, and `M V_last` by rows (the next
    // solve's right-hand sides, made by the same pass that wrote V_last).
    let mut pending = start_block(&mut v, start, mass);
    let mut fresh = 1u64;
    let mut last_start = 0usize;
    let mut last_cols = pending.ncols();
    let mut tol_scale = 1.0;
    let first_rr = (5 * k / 2).min(maxm.saturating_sub(b));
    // On small meshes the m × m eigendecomposition costs as much as a block: do it every
    // other block there at most.
    let rr_every = if n < 50_000 { 2 } else { 1 };
    // Blocks to expand before the next Rayleigh–Ritz step, and the worst estimate of the last
    // one (block count, value).
    let mut rr_wait = 0usize;
    let mut last_worst: Option<(usize, f64)> = None;
    let mut best = f64::INFINITY;
    let mut stall = 0;
    let mut tm_solve = 0.0;
    let mut tm_proj = 0.0;
    let mut tm_rr = 0.0;
    let mut tm_polish = 0.0;
    // Whether the next block may skip the whole-basis pass (see below).
    let mut skip_whole = false;
    loop {
        let m = v.cols();
        let clock = std::time::Instant::now();
        // W = A · V_last
        let mut w = std::mem::replace(&mut pending, RowBlock::zeros(0, 0));
        si.solve_rows(&mut w);
        stats.solves += w.ncols();
        stats.blocks += 1;
        tm_solve += clock.elapsed().as_secs_f64();
        let clock = std::time::Instant::now();
        // C = Vᵀ M W (local block first, then the whole basis), W ← W − V C; a second pass
        // only where a column lost more than half its norm (DGKS). A single pass over the
        // whole basis without the local one first lets orthogonality decay once Ritz pairs
        // converge (tried: the bunny stalls at 17 of 32 eigenpairs).
        //
        // Partial reorthogonalization: the whole pass's coefficients on the older columns are
        // the loss of orthogonality one block brings, relative to the block's final norm
        // (3e-12 – 4e-11, measured on the bunny and at 556k: the solve's rounding, amplified
        // by the local pass's cancellation). Where the last whole pass found it below 1e-10,
        // the next block skips the whole pass — its local blocks get their second pass
        // instead — so the basis stays orthogonal to about that level (semi-orthogonality, all
        // Lanczos needs, is 1e-8). The block after a skipped one does the whole pass, which
        // finds and removes the skipped block's components amplified by A along converged
        // directions (up to 8e-7 of its norm, measured); that measurement is over the limit,
        // so the block after does the whole pass too: one block in three skips (8 of 26 at
        // 556k). Skipping every other block (ignoring the amplified measurement) was tried:
        // the basis grew to 218 vectors instead of 183 — slower.
        let mut c = Mat::<f64>::zeros(m, w.ncols());
        let lo = last_start.saturating_sub(b);
        let (_, norms) = project(
            v.range(lo, m - lo),
            &mut w,
            mass,
            c.as_mut().subrows_mut(lo, m - lo),
        );
        let skip = skip_whole && lo > 0;
        let after = if skip {
            skip_whole = false;
            stats.skipped_passes += 1;
            project(
                v.range(lo, m - lo),
                &mut w,
                mass,
                c.as_mut().subrows_mut(lo, m - lo),
            )
            .1
        } else {
            let c_local = c.clone();
            let (_, after) = project(v.all(), &mut w, mass, c.as_mut());
            let mut omega = 0.0f64;
            for q in 0..w.ncols() {
                for i in 0..m {
                    omega = omega.max((c[(i, q)] - c_local[(i, q)]).abs() / after[q].max(1e-300));
                }
            }
            skip_whole = omega < 1e-10;
            if debug {
                eprintln!("lanczos: block {} basis {m}: whole-pass coefficients up to {omega:.1e} of the norm", stats.blocks);
            }
            after
        };
        let lost = after.iter().zip(&norms).any(|(a, n)| *a < 0.5 * n);
        if lost {
            project(v.all(), &mut w, mass, c.as_mut());
        }
        for j in 0..w.ncols() {
            for i in 0..m {
                t[(i, last_start + j)] = c[(i, j)];
            }
        }
        // V_next R = W (SVQB, dropping directions the basis already spans): V_next = W T goes
        // into the basis at columns m.., and M V_next comes back by rows for the next solve.
        let floor: Vec<f64> = norms.iter().map(|&x| 1e-10 * x).collect();
        let (tq, r) = normalize_block(&w, mass, &floor);
        let nb = tq.ncols();
        let next_pending = v.push_product(&w, tq.as_ref(), mass);
        drop(w);
        tm_proj += clock.elapsed().as_secs_f64();
        let full = m + nb > maxm;
        // Nothing converges to full accuracy before the basis holds a few times k vectors:
        // keep expanding without the Rayleigh–Ritz step until then.
        if nb > 0 && !full && (m < first_rr || rr_wait > 0) {
            rr_wait = rr_wait.saturating_sub(1);
            pending = next_pending;
            (last_start, last_cols) = (m, nb);
            continue;
        }
        let clock = std::time::Instant::now();
        // Rayleigh–Ritz on T and the residual estimates.
        let tm = Mat::<f64>::from_fn(m, m, |i, j| if i <= j { t[(i, j)] } else { t[(j, i)] });
        let (mu_asc, y_asc) = dense_eigen(tm.as_ref())?;
        // Largest μ first.
        let mu: Vec<f64> = mu_asc.iter().rev().cloned().collect();
        let y = Mat::<f64>::from_fn(m, m, |i, j| y_asc[(i, m - 1 - j)]);
        let kk = k.min(m);
        let lambda: Vec<f64> = mu[..kk].iter().map(|&x| 1.0 / x - sigma).collect();
        let lim = p.tol * lambda[kk - 1].abs().max(1.0);
        let mut est = vec![0.0; kk];
        if nb > 0 {
            // K V_next, then ‖K V_next R y_last‖ / μ.
            let next = v.range(m, nb);
            let mut kv = super::tall_zeros(n, nb);
            laplacian.mul_dense(next, kv.as_mut());
            kv += &next_pending.to_mat() * faer::Scale(sigma);
            let ylast = y.as_ref().submatrix(last_start, 0, last_cols, kk);
            let mut ry = Mat::<f64>::zeros(nb, kk);
            matmul(
                ry.as_mut(),
                Accum::Replace,
                r.as_ref(),
                ylast,
                1.0,
                Par::Seq,
            );
            // ‖K V_next r‖² = rᵀ (KV)ᵀ(KV) r: a b × b Gram matrix instead of n × k vectors
            // (an estimate needs no more than a digit or two).
            let mut g = Mat::<f64>::zeros(kv.ncols(), kv.ncols());
            matmul(
                g.as_mut(),
                Accum::Replace,
                kv.as_ref().transpose(),
                kv.as_ref(),
                1.0,
                Par::Seq,
            );
            for (i, e) in est.iter_mut().enumerate() {
                let r = ry.col(i);
                let mut q = 0.0;
                for a in 0..g.nrows() {
                    for c in 0..g.ncols() {
                        q += r[a] * g[(a, c)] * r[c];
                    }
                }
                *e = q.max(0.0).sqrt() / mu[i] / mx_scale;
            }
        }
        let nest = est.iter().take_while(|&&e| e <= lim * tol_scale).count();
        // The estimates fall about geometrically with the blocks: skip the Rayleigh–Ritz steps
        // that cannot reach the limit yet — half of the blocks that the rate observed since the
        // last step (8× a block before there is one) predicts.
        let worst = est.iter().cloned().fold(0.0, f64::max);
        let rate = match last_worst {
            Some((b0, w0)) if stats.blocks > b0 && w0 > worst * 1.5 => {
                (w0 / worst).ln() / (stats.blocks - b0) as f64
            }
            Some(_) => 2f64.ln(),
            None => 8f64.ln(),
        };
        let predicted = if worst > lim * tol_scale {
            (worst / (lim * tol_scale)).ln() / rate
        } else {
            0.0
        };
        rr_wait = ((0.5 * predicted).floor() as usize).max(rr_every - 1);
        last_worst = Some((stats.blocks, worst));
        if debug {
            eprintln!("lanczos: basis {m} (+{nb}) estimated converged {nest}/{k}, worst estimate {:.2e}, limit {lim:.2e}", est.iter().cloned().fold(0.0, f64::max));
        }
        progress(nest as f64 / k as f64 * 0.99);
        tm_rr += clock.elapsed().as_secs_f64();
        if debug {
            eprintln!("lanczos: seconds so far: solve {tm_solve:.3} project {tm_proj:.3} rayleigh-ritz {tm_rr:.3} polish {tm_polish:.3} (minor faults {:?})", crate::util::alloc::minor_faults());
        }
        if (nest == kk && kk == k) || nb == 0 && m == n {
            // Polish and verify with true residuals: one inverse-iteration step damps the
            // high-frequency rounding that T's Ritz vectors carry (L amplifies it), then
            // Rayleigh–Ritz on the pencil (L, M) in that subspace.
            let clock = std::time::Instant::now();
            // The polish needs only the Ritz vectors: they are formed in the basis's own memory
            // and the rest of the basis is freed, so that they and the polish's temporaries
            // (five n × k blocks) reuse memory already touched instead of fresh pages. (On the
            // build VM a fresh page cost 5–20 µs to fault in and zero: the polish at 556k
            // vertices took 3.5–7.4 s with the basis kept, for 190k faults; 0.9 s without.)
            let basis_cols = v.capacity_cols;
            let mut out = Polished {
                x: v.take_ritz_vectors(y.as_ref().subcols(0, kk)),
                values: Vec::new(),
                residuals: Vec::new(),
            };
            if debug {
                eprintln!("lanczos: ritz vectors {:.3}", clock.elapsed().as_secs_f64());
            }
            let mut worst = f64::INFINITY;
            for _ in 0..3 {
                out = polish(laplacian, mass, si, out.x)?;
                stats.solves += kk;
                let w = out.residuals.iter().cloned().fold(0.0, f64::max);
                if debug {
                    eprintln!("lanczos: polished, true residual: worst {w:.2e}, limit {lim:.2e}");
                }
                let improved = w < 0.5 * worst;
                worst = w;
                if worst <= lim || !improved {
                    break;
                }
            }
            tm_polish += clock.elapsed().as_secs_f64();
            if debug {
                eprintln!("lanczos: seconds: solve {tm_solve:.3} project {tm_proj:.3} rayleigh-ritz {tm_rr:.3} polish {tm_polish:.3}");
            }
            if worst <= lim || m == n {
                stats.converged = worst <= lim;
                return Ok(out);
            }
            if worst < 0.5 * best {
                best = worst;
                stall = 0;
            } else {
                stall += 1;
                if stall >= 3 {
                    return Ok(out); // at the floor of f64 arithmetic for this operator
                }
            }
            tol_scale *= 0.1; // the estimate was optimistic: ask more of it
                              // Go on from the polished vectors: a new block Lanczos run whose first block is
                              // them (every entry of T computed anew), the basis allocated again.
            stats.restarts += 1;
            v = Basis::new(n, basis_cols);
            t.fill(0.0);
            pending = v.push_start(svqb(out.x, mass, 1e-14), mass);
            (last_start, last_cols) = (0, pending.ncols());
            last_worst = None;
            rr_wait = 0;
            skip_whole = false;
            continue;
        }
        if full || nb == 0 {
            if stats.restarts >= p.max_restarts {
                stats.solves += kk;
                return polish(
                    laplacian,
                    mass,
                    si,
                    ritz_vectors(&v, y.as_ref().subcols(0, kk)),
                );
            }
            // Thick restart: keep the k + b/2 best Ritz vectors; T becomes diag(μ).
            stats.restarts += 1;
            let keep = (k + (b / 2).max(1)).min(m);
            let x = ritz_vectors(&v, y.as_ref().subcols(0, keep));
            let next = v.range(m, nb).to_owned();
            v.truncate(0);
            v.push(x.as_ref());
            t.fill(0.0);
            for i in 0..keep {
                t[(i, i)] = mu[i];
            }
            if nb == 0 {
                fresh += 1;
                pending = start_block(
                    &mut v,
                    random_block(n, b, p.seed.wrapping_add(fresh), p.rows),
                    mass,
                );
            } else {
                // `next` is M-orthogonal to the old basis, hence to the kept Ritz vectors.
                v.push(next.as_ref());
                pending = next_pending;
            }
            (last_start, last_cols) = (keep, pending.ncols());
            skip_whole = false;
            continue;
        }
        if nb == 0 {
            fresh += 1;
            pending = start_block(
                &mut v,
                random_block(n, b, p.seed.wrapping_add(fresh), p.rows),
                mass,
            );
        } else {
            pending = next_pending;
        }
        (last_start, last_cols) = (m, pending.ncols());
    }
}

/// A pointer into the basis, handed to scoped threads that write disjoint row ranges.
#[derive(Clone, Copy)]
struct ColsPtr(*mut f64);
// SAFETY: used only to hand disjoint row ranges of the basis to scoped threads.
unsafe impl Send for ColsPtr {}

fn ritz_vectors(v: &Basis, y: MatRef<'_, f64>) -> Mat<f64> {
    let mut x = super::tall_zeros(v.n, y.ncols());
    // Sequential on purpose: faer's threaded product of this shape (n × m times m × k) ran 5×
    // slower than the sequential one on the build machine (1.36 s vs 0.24 s at 556k × 208 × 32).
    matmul(
        x.as_mut(),
        Accum::Replace,
        v.all().subcols(0, y.nrows()),
        y,
        1.0,
        Par::Seq,
    );
    x
}

/// `C += Vᵀ M W; W ← W − V (Vᵀ M W)`; returns the M-norms of W's columns before and after.
fn project(
    v: MatRef<'_, f64>,
    w: &mut RowBlock,
    mass: &[f64],
    c: MatMut<'_, f64>,
) -> (Vec<f64>, Vec<f64>) {
    let (before, after) = w.project(v, mass, c);
    (
        before.into_iter().map(f64::sqrt).collect(),
        after.into_iter().map(f64::sqrt).collect(),
    )
}

/// `W = Q R` with `Q = W T` M-orthonormal (SVQB on the Gram matrix `G = WᵀMW`), dropping
/// columns whose norm is below `floor`: returns T (b × c) and R (c × b). `R = QᵀMW =
/// Tᵀ G[keep, ·]` comes from `G` itself, which the last projection summed on its way.
fn normalize_block(w: &RowBlock, mass: &[f64], floor: &[f64]) -> (Mat<f64>, Mat<f64>) {
    let b = w.ncols();
    let g = w.gram_matrix(mass);
    let keep: Vec<usize> = (0..b)
        .filter(|&j| g[(j, j)].max(0.0).sqrt() > floor[j])
        .collect();
    if keep.is_empty() {
        return (Mat::zeros(b, 0), Mat::zeros(0, b));
    }
    let kk = keep.len();
    // SVQB: D G_kk D = U Θ Uᵀ, T = D U Θ^{-1/2} over the eigenvalues above 1e-14 θ_max.
    let d: Vec<f64> = keep
        .iter()
        .map(|&j| 1.0 / g[(j, j)].max(1e-300).sqrt())
        .collect();
    let gs = Mat::<f64>::from_fn(kk, kk, |i, j| {
        0.5 * (g[(keep[i], keep[j])] + g[(keep[j], keep[i])]) * d[i] * d[j]
    });
    let Ok((theta, u)) = dense_eigen(gs.as_ref()) else {
        return (Mat::zeros(b, 0), Mat::zeros(0, b));
    };
    let tmax = theta.iter().cloned().fold(0.0, f64::max);
    let cols: Vec<usize> = (0..kk)
        .rev()
        .filter(|&j| theta[j] > 1e-14 * tmax && theta[j] > 0.0)
        .collect();
    let t = Mat::<f64>::from_fn(kk, cols.len(), |i, j| {
        d[i] * u[(i, cols[j])] / theta[cols[j]].sqrt()
    });
    // Q = W T_full, T_full being T with zero rows for the dropped columns.
    let mut t_full = Mat::<f64>::zeros(b, cols.len());
    for (i, &src) in keep.iter().enumerate() {
        for c in 0..cols.len() {
            t_full[(src, c)] = t[(i, c)];
        }
    }
    let mut r = Mat::<f64>::zeros(cols.len(), b);
    for c in 0..cols.len() {
        for j in 0..b {
            r[(c, j)] = (0..kk).map(|i| t[(i, c)] * g[(keep[i], j)]).sum();
        }
    }
    (t_full, r)
}

/// M-orthonormalizes `w` against the basis (twice) and within itself, appends it to the basis
/// and returns `M w` by rows: a start block.
fn start_block(v: &mut Basis, w: Mat<f64>, mass: &[f64]) -> RowBlock {
    let mut w = RowBlock::from_cols(w.as_ref());
    let mut c = Mat::<f64>::zeros(v.cols(), w.ncols());
    for _ in 0..2 {
        project(v.all(), &mut w, mass, c.as_mut());
    }
    let floor = vec![0.0; w.ncols()];
    let (t, _) = normalize_block(&w, mass, &floor);
    v.push_product(&w, t.as_ref(), mass)
}

/// Ritz vectors after [`polish`]: M-orthonormal, Rayleigh–Ritz-rotated on the pencil, with
/// their Rayleigh quotients and true residuals.
pub(super) struct Polished {
    pub x: Mat<f64>,
    pub values: Vec<f64>,
    pub residuals: Vec<f64>,
}

/// One inverse-iteration step `Z = K⁻¹ M X`, M-orthonormalization, and Rayleigh–Ritz on the
/// pencil `(L, M)` in `span(Z)`: returns the rotated vectors, their Rayleigh quotients and
/// their true residuals.
fn polish(
    laplacian: &Csr,
    mass: &[f64],
    si: &ShiftInvert,
    x: Mat<f64>,
) -> Result<Polished, SpectrumError> {
    let n = x.nrows();
    let k = x.ncols();
    let dbg = std::env::var_os("SPECTRALFLOW_DEBUG_EIGEN").is_some();
    let t0 = std::time::Instant::now();
    let mut z = x;
    scale_rows(z.as_mut(), mass);
    si.solve_in_place(z.as_mut());
    let t_solve = t0.elapsed().as_secs_f64();
    let z = svqb(z, mass, 1e-14);
    let t_orth = t0.elapsed().as_secs_f64();
    let mut lz = super::tall_zeros(n, z.ncols());
    laplacian.mul_dense(z.as_ref(), lz.as_mut());
    let mut h = Mat::<f64>::zeros(z.ncols(), z.ncols());
    matmul(
        h.as_mut(),
        Accum::Replace,
        z.as_ref().transpose(),
        lz.as_ref(),
        1.0,
        super::par_for(n),
    );
    let hs = Mat::<f64>::from_fn(h.nrows(), h.ncols(), |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
    let (lam, y) = dense_eigen(hs.as_ref())?;
    let kk = k.min(z.ncols());
    let mut out = super::tall_zeros(n, kk);
    matmul(
        out.as_mut(),
        Accum::Replace,
        z.as_ref(),
        y.as_ref().subcols(0, kk),
        1.0,
        super::par_for(n),
    );
    let t_rr = t0.elapsed().as_secs_f64();
    let values = lam[..kk].to_vec();
    // L·out = (L·Z)·Y: a small dense product instead of a second sparse one.
    let mut lout = super::tall_zeros(n, kk);
    matmul(
        lout.as_mut(),
        Accum::Replace,
        lz.as_ref(),
        y.as_ref().subcols(0, kk),
        1.0,
        Par::Seq,
    );
    let residuals = super::residuals_from(lout.as_ref(), mass, out.as_ref(), &values);
    if dbg {
        eprintln!("polish: solve {t_solve:.3} orth {:.3} rr {:.3} residuals {:.3} (minor faults so far {:?})", t_orth - t_solve, t_rr - t_orth, t0.elapsed().as_secs_f64() - t_rr, crate::util::alloc::minor_faults());
    }
    Ok(Polished {
        x: out,
        values,
        residuals,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The in-place Ritz vectors equal faer's product `V Y` (one thread below 20,000 rows,
    /// two above; row counts off the panel and the 8-row column padding), and free the basis.
    #[test]
    fn ritz_vectors_in_place_equal_the_product() {
        for (n, m, k) in [(7usize, 5usize, 3usize), (1_001, 24, 8), (20_483, 40, 32)] {
            let rng = crate::util::rng::SplitMix64::new(n as u64);
            let cols = Mat::<f64>::from_fn(n, m, |i, j| rng.uniform_pm1((j * n + i) as u64));
            let y =
                Mat::<f64>::from_fn(m, k, |i, j| rng.uniform_pm1((1 << 40) + (j * m + i) as u64));
            let mut v = Basis::new(n, m);
            v.push(cols.as_ref());
            let want = ritz_vectors(&v, y.as_ref());
            let got = v.take_ritz_vectors(y.as_ref());
            assert_eq!((got.nrows(), got.ncols()), (n, k));
            for j in 0..k {
                for i in 0..n {
                    assert!(
                        (got[(i, j)] - want[(i, j)]).abs() <= 1e-13 * m as f64,
                        "n {n}: X[{i},{j}] = {} want {}",
                        got[(i, j)],
                        want[(i, j)]
                    );
                }
            }
            assert_eq!(v.cols(), 0, "the basis is empty after");
        }
    }
}
