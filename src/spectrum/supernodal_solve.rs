//! Forward and back substitution with faer's supernodal Cholesky factor, for blocks of
//! right-hand sides, written for the shift-invert solves of the eigensolver.
//!
//! faer's own solve keeps the right-hand sides column-major and goes through its generic
//! triangular-solve and matmul for every supernode; on a mesh Laplacian most supernodes are a
//! few columns wide, and per supernode the dispatch and the column-strided gather/scatter cost
//! more than the arithmetic (at 556k vertices, 40 ms per right-hand side in a block of 8).
//! Here the right-hand sides are interleaved — row `i` holds the `B` values `x[i, 0..B]`
//! side by side, one cache line for `B = 8` — so each factor entry costs one broadcast and one
//! `B`-wide fused multiply-add, and each supernode works in one contiguous buffer:
//!
//! * **forward** (`L y = b`): copy the supernode's diagonal rows into `work[0..w]`, zero
//!   `work[w..w+r]` (its `r` off-diagonal rows), eliminate column by column —
//!   `work[j] /= L_jj; work[i] -= L_ij · work[j]` for `i > j`, one contiguous column of `L` at
//!   a time — then write the diagonal rows back and add `work[w..]` into the off-diagonal rows;
//! * **back** (`Lᵀ x = y`): gather the off-diagonal rows into `work[w..]`, then for `j` from
//!   the last column down `work[j] = (work[j] − Σ_{i>j} L_ij · work[i]) / L_jj`.
//!
//! The factor's layout is faer's (`SymbolicSupernodalCholesky`): supernode `s` covers the
//! columns `begin[s]..end[s]` of the permuted matrix, its values are a column-major
//! `(w + r) × w` block (the lower triangle of the diagonal block on top, then the rows of its
//! pattern, ascending). Two variants of the kernels are compiled, one for AVX2 + FMA picked at
//! run time where the CPU has them; they apply the same updates in the same order and differ
//! only by the rounding of the fused multiply-adds (tested: ≤ 1e-12 relative).
//!
//! **Two threads.** [`Split`] cuts the elimination tree into two groups of whole subtrees of
//! about equal work and the supernodes above them; the groups are substituted on two threads
//! (their updates of the rows above summed in a fixed order afterwards), the rest on one. At
//! 556k vertices the critical path is 0.55 of the work and a block of 8 right-hand sides takes
//! 100 – 120 ms (faer's solve: 165 ms as two halves of 4 on two threads).

use faer::sparse::linalg::cholesky::supernodal::SymbolicSupernodalCholesky;
use faer::{MatMut, MatRef};

/// Width of the interleaved right-hand-side blocks.
pub const B: usize = 8;
type Row = [f64; B];

/// One supernode: columns `start..start + width`, off-diagonal rows
/// `pattern[pattern_start..pattern_start + pattern_len]`, values at `values[value_start..]`.
#[derive(Clone, Copy, Debug)]
struct Supernode {
    start: usize,
    width: usize,
    pattern_start: usize,
    pattern_len: usize,
    value_start: usize,
}

/// The supernodal structure of a factor, read once from faer's symbolic factorization, the
/// fill-reducing permutation, and a split of the elimination tree for two threads.
pub struct SupernodalSolver {
    supernodes: Vec<Supernode>,
    pattern: Vec<u32>,
    /// `perm_fwd[i]`: the original row that is row `i` of the permuted system; `perm_inv` the
    /// inverse.
    perm_fwd: Vec<u32>,
    perm_inv: Vec<u32>,
    /// The right-hand sides arrive already in the factor's order (see
    /// [`Self::take_permuted_inputs`]): no permutation passes.
    prepermuted: bool,
    /// Largest `width + pattern_len`: the length of the work buffer.
    max_rows: usize,
    n: usize,
    split: Split,
    /// Whether the AVX2 + FMA kernels run (detected at construction).
    fast: bool,
    /// Interleaved n-row buffers for [`Self::solve_in_place`], one pair per concurrent call.
    scratch: std::sync::Mutex<Vec<(Vec<Row>, Vec<Row>)>>,
}

/// Disjoint subtrees of the supernodal elimination tree in two groups of about equal work, and
/// the rest (`top`: the supernodes above them, up to the roots). A subtree's supernodes are a
/// contiguous range (faer numbers them in postorder), and every row its columns update lies in
/// the subtree itself or in `top`; so the groups' forward eliminations are independent but for
/// their updates of `top` rows, which each group adds into a private buffer, summed in group
/// order afterwards (the result does not depend on timing).
#[derive(Debug, Default)]
struct Split {
    /// Per group, ranges of supernodes (whole subtrees), ascending.
    groups: [Vec<std::ops::Range<usize>>; 2],
    /// Supernodes outside every group, ascending.
    top: Vec<usize>,
    /// The rows of the `top` supernodes, ascending, and the inverse map (row → index, or
    /// `u32::MAX` for a row inside a group).
    top_rows: Vec<u32>,
    top_index: Vec<u32>,
}

impl SupernodalSolver {
    /// Reads the structure; `perm_fwd` is faer's forward permutation (None: identity).
    pub fn new(symbolic: &SymbolicSupernodalCholesky<usize>, perm_fwd: Option<&[usize]>) -> Self {
        let n = symbolic.nrows();
        let begin = symbolic.supernode_begin();
        let end = symbolic.supernode_end();
        let row_ptr = symbolic.col_ptr_for_row_idx();
        let val_ptr = symbolic.col_ptr_for_val();
        let nnz = symbolic.nnz_per_super();
        let mut supernodes = Vec::with_capacity(symbolic.n_supernodes());
        let mut max_rows = 0;
        for s in 0..symbolic.n_supernodes() {
            let sn = Supernode {
                start: begin[s],
                width: end[s] - begin[s],
                pattern_start: row_ptr[s],
                pattern_len: nnz[s],
                value_start: val_ptr[s],
            };
            max_rows = max_rows.max(sn.width + sn.pattern_len);
            supernodes.push(sn);
        }
        let pattern: Vec<u32> = symbolic.row_idx().iter().map(|&i| i as u32).collect();
        let perm_fwd: Vec<u32> = match perm_fwd {
            Some(p) => p.iter().map(|&i| i as u32).collect(),
            None => (0..n as u32).collect(),
        };
        let split = Split::new(&supernodes, &pattern, n);
        let mut perm_inv = vec![0u32; n];
        for (i, &p) in perm_fwd.iter().enumerate() {
            perm_inv[p as usize] = i as u32;
        }
        Self {
            supernodes,
            pattern,
            perm_fwd,
            perm_inv,
            prepermuted: false,
            max_rows,
            n,
            split,
            fast: super::avx2_fma(),
            scratch: Default::default(),
        }
    }

    /// `X ← (L Lᵀ)⁻¹ X` in the original ordering, for any number of columns (in chunks of
    /// [`B`], the last one padded with zeros).
    pub fn solve_in_place(&self, values: &[f64], mut x: MatMut<'_, f64>) {
        assert_eq!(
            x.nrows(),
            self.n,
            "right-hand side has the wrong number of rows"
        );
        let (mut rows, mut staged) = self.take_scratch();
        let mut c0 = 0;
        while c0 < x.ncols() {
            let cols = (x.ncols() - c0).min(B);
            let mut chunk = x.as_mut().subcols_mut(c0, cols);
            // Into interleaved rows, then into the factor's order; out the same way back. Both
            // are memory-bound and split between two threads.
            if self.prepermuted {
                halves(&mut rows, |off, part| interleave(chunk.as_ref(), off, part));
                self.substitute(values, &mut rows);
                deinterleave(&rows, chunk.as_mut());
            } else {
                halves(&mut staged, |off, part| {
                    interleave(chunk.as_ref(), off, part)
                });
                halves(&mut rows, |off, part| {
                    for (r, &src) in part.iter_mut().zip(&self.perm_fwd[off..]) {
                        *r = staged[src as usize];
                    }
                });
                self.substitute(values, &mut rows);
                halves(&mut staged, |off, part| {
                    for (r, &src) in part.iter_mut().zip(&self.perm_inv[off..]) {
                        *r = rows[src as usize];
                    }
                });
                deinterleave(&staged, chunk.as_mut());
            }
            c0 += cols;
        }
        self.scratch
            .lock()
            .expect("scratch pool")
            .push((rows, staged));
    }

    /// The factor's forward permutation (`perm[i]`: the original row that is row `i` of the
    /// factor), after which [`Self::solve_in_place`] takes and returns right-hand sides in the
    /// factor's order: a caller that works in that order saves two random-access passes per
    /// solve.
    pub fn take_permuted_inputs(&mut self) -> Vec<usize> {
        self.prepermuted = true;
        // Buffers from earlier solves hold a caller-order copy no longer needed.
        self.scratch.get_mut().expect("scratch pool").clear();
        self.perm_fwd.iter().map(|&i| i as usize).collect()
    }

    /// `X ← (L Lᵀ)⁻¹ X` for interleaved rows already in the factor's order (after
    /// [`Self::take_permuted_inputs`]): the substitution alone, no copies.
    pub fn solve_rows(&self, values: &[f64], rows: &mut [Row]) {
        assert!(
            self.prepermuted,
            "interleaved rows are taken in the factor's order only"
        );
        assert_eq!(
            rows.len(),
            self.n,
            "right-hand side has the wrong number of rows"
        );
        self.substitute(values, rows);
    }

    pub fn is_prepermuted(&self) -> bool {
        self.prepermuted
    }

    /// The n-row interleaved buffers, reused between calls (a fresh 36 MB buffer at 556k rows
    /// costs thousands of page faults): the rows in the factor's order, and the rows in the
    /// caller's order (empty when the inputs come permuted already).
    fn take_scratch(&self) -> (Vec<Row>, Vec<Row>) {
        let staged = if self.prepermuted { 0 } else { self.n };
        self.scratch
            .lock()
            .expect("scratch pool")
            .pop()
            .unwrap_or_else(|| (vec![[0.0; B]; self.n], vec![[0.0; B]; staged]))
    }

    /// Forward then back substitution on interleaved rows in the permuted ordering: the two
    /// groups of [`Split`] on two threads, then `top`; back substitution the other way round.
    fn substitute(&self, values: &[f64], rows: &mut [Row]) {
        let sp = &self.split;
        let parallel = !sp.groups[1].is_empty()
            && std::thread::available_parallelism().map_or(1, |t| t.get()) >= 2;
        let mut private = [
            vec![[0.0; B]; sp.top_rows.len()],
            vec![[0.0; B]; sp.top_rows.len()],
        ];
        {
            let shared = SharedRows(rows.as_mut_ptr(), rows.len());
            let [p0, p1] = &mut private;
            let run = |g: usize, private: &mut [Row]| {
                let mut work = vec![[0.0; B]; self.max_rows];
                for range in &sp.groups[g] {
                    let last = self.supernodes[range.end - 1];
                    let own_end = last.start + last.width;
                    // SAFETY: a group touches its own subtrees' rows, and `top` rows only
                    // through `private`.
                    unsafe {
                        self.forward(
                            values,
                            shared,
                            range.clone(),
                            &mut work,
                            Target::Split {
                                own_end,
                                top_index: &sp.top_index,
                                private,
                            },
                        )
                    };
                }
            };
            if parallel {
                std::thread::scope(|s| {
                    s.spawn(|| run(1, p1));
                    run(0, p0);
                });
            } else {
                run(0, p0);
                run(1, p1);
            }
        }
        for (t, &row) in sp.top_rows.iter().enumerate() {
            let r = &mut rows[row as usize];
            for c in 0..B {
                r[c] += private[0][t][c] + private[1][t][c];
            }
        }
        let shared = SharedRows(rows.as_mut_ptr(), rows.len());
        let mut work = vec![[0.0; B]; self.max_rows];
        // SAFETY: one thread for now.
        unsafe {
            self.forward(
                values,
                shared,
                sp.top.iter().copied(),
                &mut work,
                Target::All,
            );
            self.back(values, shared, sp.top.iter().rev().copied(), &mut work);
        }
        let run = |g: usize| {
            let mut work = vec![[0.0; B]; self.max_rows];
            for range in sp.groups[g].iter().rev() {
                // SAFETY: a group writes only its own subtrees' rows; `top` rows are only read
                // now.
                unsafe { self.back(values, shared, range.clone().rev(), &mut work) };
            }
        };
        if parallel {
            std::thread::scope(|s| {
                s.spawn(|| run(1));
                run(0);
            });
        } else {
            run(0);
            run(1);
        }
    }

    /// Supernode `s`, its column-major `(w + r) × w` values and its `r` off-diagonal rows.
    fn supernode<'a>(&'a self, values: &'a [f64], s: usize) -> (Supernode, &'a [f64], &'a [u32]) {
        let sn = self.supernodes[s];
        let ld = sn.width + sn.pattern_len;
        (
            sn,
            &values[sn.value_start..sn.value_start + ld * sn.width],
            &self.pattern[sn.pattern_start..sn.pattern_start + sn.pattern_len],
        )
    }

    /// `L y = b` for the supernodes `order` (ascending), each eliminated by the AVX2 + FMA
    /// kernel where the CPU has them.
    ///
    /// # Safety
    /// `rows` must be valid, and no other thread may touch the rows these supernodes read or
    /// write (their own rows, and the scatter targets `target` lets through).
    unsafe fn forward(
        &self,
        values: &[f64],
        rows: SharedRows,
        order: impl Iterator<Item = usize>,
        work: &mut [Row],
        mut target: Target<'_>,
    ) {
        // SAFETY: the caller upholds this function's contract (valid rows, no other thread on
        // the rows these supernodes touch); the kernels' bounds are asserted inside them.
        unsafe {
            let fast = self.fast;
            for s in order {
                let (sn, l, pattern) = self.supernode(values, s);
                let (w, ld) = (sn.width, sn.width + sn.pattern_len);
                let work = &mut work[..ld];
                let own = rows.slice(sn.start, w);
                work[..w].copy_from_slice(own);
                work[w..].fill([0.0; B]);
                run_kernel(Kernel::Eliminate, fast, l, ld, w, work);
                own.copy_from_slice(&work[..w]);
                for (&i, add) in pattern.iter().zip(&work[w..]) {
                    let row = match &mut target {
                        Target::Split {
                            own_end,
                            top_index,
                            private,
                        } if i as usize >= *own_end => &mut private[top_index[i as usize] as usize],
                        _ => &mut rows.slice(i as usize, 1)[0],
                    };
                    for c in 0..B {
                        row[c] += add[c];
                    }
                }
            }
        }
    }

    /// `Lᵀ x = y` for the supernodes `order` (descending).
    ///
    /// # Safety
    /// As [`Self::forward`]: the rows of these supernodes are written, their pattern rows read.
    unsafe fn back(
        &self,
        values: &[f64],
        rows: SharedRows,
        order: impl Iterator<Item = usize>,
        work: &mut [Row],
    ) {
        // SAFETY: as in `forward`: this function's contract is the caller's.
        unsafe {
            let fast = self.fast;
            for s in order {
                let (sn, l, pattern) = self.supernode(values, s);
                let (w, ld) = (sn.width, sn.width + sn.pattern_len);
                let work = &mut work[..ld];
                let own = rows.slice(sn.start, w);
                work[..w].copy_from_slice(own);
                for (&i, dst) in pattern.iter().zip(&mut work[w..]) {
                    *dst = rows.slice(i as usize, 1)[0];
                }
                run_kernel(Kernel::BackSubstitute, fast, l, ld, w, work);
                own.copy_from_slice(&work[..w]);
            }
        }
    }
}

impl SupernodalSolver {
    /// Tests: whether the tree is split between two threads, and a switch to the plain kernels.
    #[cfg(test)]
    pub(crate) fn is_split(&self) -> bool {
        !self.split.groups[1].is_empty()
    }

    #[cfg(test)]
    pub(crate) fn use_plain_kernels(&mut self) {
        self.fast = false;
    }
}

/// One supernode's kernel: forward elimination or back substitution, AVX2 + FMA where `fast`.
#[derive(Clone, Copy)]
enum Kernel {
    Eliminate,
    BackSubstitute,
}

fn run_kernel(kernel: Kernel, fast: bool, l: &[f64], ld: usize, w: usize, work: &mut [Row]) {
    #[cfg(target_arch = "x86_64")]
    if fast {
        // SAFETY: `fast` is true only where `avx2_fma()` is: the CPU has AVX2 and FMA.
        unsafe {
            match kernel {
                Kernel::Eliminate => avx2::eliminate(l, ld, w, work),
                Kernel::BackSubstitute => avx2::back_substitute(l, ld, w, work),
            }
        }
        return;
    }
    let _ = fast;
    match kernel {
        Kernel::Eliminate => generic::eliminate(l, ld, w, work),
        Kernel::BackSubstitute => generic::back_substitute(l, ld, w, work),
    }
}

/// Where the forward elimination adds a supernode's updates: anywhere (one thread), or, inside
/// a group, into its own rows (below `own_end`) and the private buffer of `top` rows.
enum Target<'a> {
    All,
    Split {
        own_end: usize,
        top_index: &'a [u32],
        private: &'a mut [Row],
    },
}

/// The interleaved rows, shared by the threads of [`SupernodalSolver::substitute`], which
/// touch disjoint parts of them.
#[derive(Clone, Copy)]
struct SharedRows(*mut Row, usize);
// SAFETY: the threads that share it touch disjoint rows (see `Split`).
unsafe impl Send for SharedRows {}
// SAFETY: as for `Send`: the threads touch disjoint rows.
unsafe impl Sync for SharedRows {}

impl SharedRows {
    /// # Safety
    /// No other thread may access these rows while the slice lives.
    #[allow(clippy::mut_from_ref)]
    unsafe fn slice(&self, start: usize, len: usize) -> &mut [Row] {
        // SAFETY: in bounds (asserted); exclusive access is the caller's contract.
        unsafe {
            assert!(start + len <= self.1, "row out of range");
            std::slice::from_raw_parts_mut(self.0.add(start), len)
        }
    }
}

impl Split {
    /// Expands the tree from its roots, always at the heaviest subtree of the frontier, and
    /// keeps the frontier whose two-way partition (largest subtree first into the lighter
    /// group) has the shortest critical path `max(group) + top`. No split (everything in `top`)
    /// when the structure is not in postorder or the tree is too small to gain.
    fn new(sn: &[Supernode], pattern: &[u32], n: usize) -> Split {
        let ns = sn.len();
        let all = || Split {
            top: (0..ns).collect(),
            ..Default::default()
        };
        if ns < 64 {
            return all();
        }
        let mut col_super = vec![0u32; n];
        for (s, x) in sn.iter().enumerate() {
            col_super[x.start..x.start + x.width].fill(s as u32);
        }
        let parent: Vec<Option<usize>> = sn
            .iter()
            .map(|x| {
                pattern[x.pattern_start..x.pattern_start + x.pattern_len]
                    .first()
                    .map(|&r| col_super[r as usize] as usize)
            })
            .collect();
        let mut work: Vec<f64> = sn
            .iter()
            .map(|x| (x.width * (x.width + x.pattern_len) + x.pattern_len) as f64)
            .collect();
        let mut first: Vec<usize> = (0..ns).collect();
        let mut count = vec![1usize; ns];
        let mut children = vec![Vec::new(); ns];
        for s in 0..ns {
            if let Some(p) = parent[s] {
                if p <= s {
                    return all();
                }
                work[p] += work[s];
                first[p] = first[p].min(first[s]);
                count[p] += count[s];
                children[p].push(s);
            }
        }
        if (0..ns).any(|s| s + 1 - first[s] != count[s]) {
            return all(); // not in postorder
        }
        let total: f64 = (0..ns)
            .filter(|&s| parent[s].is_none())
            .map(|s| work[s])
            .sum();
        let own = |s: usize| work[s] - children[s].iter().map(|&c| work[c]).sum::<f64>();
        let mut frontier: Vec<usize> = (0..ns).filter(|&s| parent[s].is_none()).collect();
        let mut top_work = 0.0;
        let mut best: Option<(f64, [Vec<usize>; 2])> = None;
        for _ in 0..256 {
            let mut order = frontier.clone();
            order.sort_by(|&a, &b| work[b].total_cmp(&work[a]).then(a.cmp(&b)));
            let mut groups: [Vec<usize>; 2] = Default::default();
            let mut load = [0.0f64; 2];
            for s in order {
                let g = if load[0] <= load[1] { 0 } else { 1 };
                load[g] += work[s];
                groups[g].push(s);
            }
            let path = load[0].max(load[1]) + top_work;
            if best.as_ref().is_none_or(|(p, _)| path < *p) {
                best = Some((path, groups));
            }
            // Expand the heaviest frontier subtree that has children.
            let Some(pos) = (0..frontier.len())
                .filter(|&i| !children[frontier[i]].is_empty())
                .max_by(|&a, &b| work[frontier[a]].total_cmp(&work[frontier[b]]))
            else {
                break;
            };
            let s = frontier.swap_remove(pos);
            top_work += own(s);
            frontier.extend(children[s].iter().copied());
            if top_work > 0.25 * total {
                break;
            }
        }
        let Some((path, groups)) = best else {
            return all();
        };
        if path > 0.8 * total || groups[1].is_empty() {
            return all();
        }
        let mut in_group = vec![false; ns];
        let groups = groups.map(|roots| {
            let mut ranges: Vec<std::ops::Range<usize>> =
                roots.iter().map(|&r| first[r]..r + 1).collect();
            ranges.sort_by_key(|r| r.start);
            for r in &ranges {
                in_group[r.clone()].fill(true);
            }
            ranges
        });
        let top: Vec<usize> = (0..ns).filter(|&s| !in_group[s]).collect();
        let mut top_index = vec![u32::MAX; n];
        let mut top_rows = Vec::new();
        for &s in &top {
            for r in sn[s].start..sn[s].start + sn[s].width {
                top_index[r] = top_rows.len() as u32;
                top_rows.push(r as u32);
            }
        }
        Split {
            groups,
            top,
            top_rows,
            top_index,
        }
    }
}

/// Runs `f(offset, part)` on the two halves of `data`, on two threads when the data is large
/// and the machine has them.
fn halves<T: Send>(data: &mut [T], f: impl Fn(usize, &mut [T]) + Sync) {
    let two =
        data.len() >= 20_000 && std::thread::available_parallelism().map_or(1, |t| t.get()) >= 2;
    if !two {
        f(0, data);
        return;
    }
    let mid = data.len() / 2;
    let (a, b) = data.split_at_mut(mid);
    std::thread::scope(|s| {
        s.spawn(|| f(mid, b));
        f(0, a);
    });
}

/// Rows `offset..offset + rows.len()` of the column-major n × c (c ≤ B) `x` into interleaved
/// rows, the missing columns zero; in row blocks so that both sides stay in cache.
fn interleave(x: MatRef<'_, f64>, offset: usize, rows: &mut [Row]) {
    const BLOCK: usize = 1024;
    let cols: Vec<&[f64]> = (0..x.ncols())
        .map(|c| {
            &x.col(c)
                .try_as_col_major()
                .expect("contiguous column")
                .as_slice()[offset..]
        })
        .collect();
    for (b, chunk) in rows.chunks_mut(BLOCK).enumerate() {
        let base = b * BLOCK;
        for r in chunk.iter_mut() {
            *r = [0.0; B];
        }
        for (c, col) in cols.iter().enumerate() {
            for (r, &v) in chunk.iter_mut().zip(&col[base..]) {
                r[c] = v;
            }
        }
    }
}

/// Interleaved rows back into the columns of `x`, the two halves of the rows on two threads.
fn deinterleave(rows: &[Row], mut x: MatMut<'_, f64>) {
    let n = x.nrows();
    let mid = if n >= 20_000 && std::thread::available_parallelism().map_or(1, |t| t.get()) >= 2 {
        n / 2
    } else {
        n
    };
    let mut low = Vec::new();
    let mut high = Vec::new();
    for c in 0..x.ncols() {
        // SAFETY: each column is a distinct, contiguous n-element slice of `x`.
        let col = unsafe { std::slice::from_raw_parts_mut(x.as_mut().col_mut(c).as_ptr_mut(), n) };
        let (a, b) = col.split_at_mut(mid);
        low.push(a);
        high.push(b);
    }
    let write = |cols: Vec<&mut [f64]>, rows: &[Row]| {
        for (c, col) in cols.into_iter().enumerate() {
            for (v, r) in col.iter_mut().zip(rows) {
                *v = r[c];
            }
        }
    };
    if mid == n {
        write(low, rows);
        return;
    }
    std::thread::scope(|s| {
        s.spawn(|| write(high, &rows[mid..]));
        write(low, &rows[..mid]);
    });
}

/// The per-supernode kernels in plain Rust, for any CPU. `l` is the supernode's column-major
/// `ld × w` block, `work` its `ld` rows (diagonal rows first).
mod generic {
    use super::{Row, B};

    /// Forward elimination of the supernode's `w` columns: `work[j] /= L_jj`, then
    /// `work[i] -= L_ij work[j]` for `i > j`.
    pub(super) fn eliminate(l: &[f64], ld: usize, w: usize, work: &mut [Row]) {
        for j in 0..w {
            let col = &l[j * ld..(j + 1) * ld];
            let (head, tail) = work.split_at_mut(j + 1);
            let inv = 1.0 / col[j];
            for v in head[j].iter_mut() {
                *v *= inv;
            }
            let xj = head[j];
            for (row, &a) in tail.iter_mut().zip(&col[j + 1..]) {
                for c in 0..B {
                    row[c] -= a * xj[c];
                }
            }
        }
    }

    /// Back substitution of the supernode's columns, last first:
    /// `work[j] = (work[j] − Σ_{i>j} L_ij work[i]) / L_jj`.
    pub(super) fn back_substitute(l: &[f64], ld: usize, w: usize, work: &mut [Row]) {
        for j in (0..w).rev() {
            let col = &l[j * ld..(j + 1) * ld];
            let (head, tail) = work.split_at_mut(j + 1);
            let mut acc = [0.0; B];
            for (row, &a) in tail.iter().zip(&col[j + 1..]) {
                for c in 0..B {
                    acc[c] += a * row[c];
                }
            }
            let inv = 1.0 / col[j];
            for c in 0..B {
                head[j][c] = (head[j][c] - acc[c]) * inv;
            }
        }
    }
}

/// The same kernels with AVX2 + FMA intrinsics: a row is two 4-wide registers, and four
/// columns of `L` are applied per pass over the rows below them.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Row;
    use std::arch::x86_64::*;

    /// # Safety
    /// Only from this module's AVX2 + FMA kernels (a `Row` is 8 f64s, read and written whole).
    #[inline(always)]
    unsafe fn load(r: &Row) -> (__m256d, __m256d) {
        // SAFETY: a `Row` is 8 f64s, so the unaligned 4-wide accesses at 0 and 4 stay inside it; the only
        // callers are this module's `#[target_feature(enable = "avx2,fma")]` kernels.
        unsafe {
            (
                _mm256_loadu_pd(r.as_ptr()),
                _mm256_loadu_pd(r.as_ptr().add(4)),
            )
        }
    }

    /// # Safety
    /// Only from this module's AVX2 + FMA kernels (a `Row` is 8 f64s, read and written whole).
    #[inline(always)]
    unsafe fn store(r: &mut Row, v: (__m256d, __m256d)) {
        // SAFETY: a `Row` is 8 f64s, so the unaligned 4-wide accesses at 0 and 4 stay inside it; the only
        // callers are this module's `#[target_feature(enable = "avx2,fma")]` kernels.
        unsafe {
            _mm256_storeu_pd(r.as_mut_ptr(), v.0);
            _mm256_storeu_pd(r.as_mut_ptr().add(4), v.1);
        }
    }

    /// As [`super::generic::eliminate`].
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA (`crate::spectrum::avx2_fma()` tells).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn eliminate(l: &[f64], ld: usize, w: usize, work: &mut [Row]) {
        // SAFETY: the caller checked AVX2 + FMA; every pointer offset stays below `ld * w` in `l`
        // and below `ld` rows in `work` (asserted on entry).
        unsafe {
            assert!(l.len() >= ld * w && work.len() >= ld);
            let lp = l.as_ptr();
            let wp = work.as_mut_ptr();
            let mut j = 0;
            while j + 4 <= w {
                // The 4 × 4 triangle of columns j..j+4, then all rows below it in one pass.
                let mut x = [(_mm256_setzero_pd(), _mm256_setzero_pd()); 4];
                for u in 0..4 {
                    let col = lp.add((j + u) * ld);
                    let mut v = load(&*wp.add(j + u));
                    for (t, xt) in x.iter().enumerate().take(u) {
                        let a = _mm256_set1_pd(*lp.add((j + t) * ld + j + u));
                        v = (
                            _mm256_fnmadd_pd(a, xt.0, v.0),
                            _mm256_fnmadd_pd(a, xt.1, v.1),
                        );
                    }
                    let inv = _mm256_set1_pd(1.0 / *col.add(j + u));
                    v = (_mm256_mul_pd(v.0, inv), _mm256_mul_pd(v.1, inv));
                    store(&mut *wp.add(j + u), v);
                    x[u] = v;
                }
                let c = [
                    lp.add(j * ld),
                    lp.add((j + 1) * ld),
                    lp.add((j + 2) * ld),
                    lp.add((j + 3) * ld),
                ];
                for i in j + 4..ld {
                    let mut v = load(&*wp.add(i));
                    for u in 0..4 {
                        let a = _mm256_set1_pd(*c[u].add(i));
                        v = (
                            _mm256_fnmadd_pd(a, x[u].0, v.0),
                            _mm256_fnmadd_pd(a, x[u].1, v.1),
                        );
                    }
                    store(&mut *wp.add(i), v);
                }
                j += 4;
            }
            while j < w {
                let col = lp.add(j * ld);
                let inv = _mm256_set1_pd(1.0 / *col.add(j));
                let mut x = load(&*wp.add(j));
                x = (_mm256_mul_pd(x.0, inv), _mm256_mul_pd(x.1, inv));
                store(&mut *wp.add(j), x);
                for i in j + 1..ld {
                    let a = _mm256_set1_pd(*col.add(i));
                    let v = load(&*wp.add(i));
                    store(
                        &mut *wp.add(i),
                        (_mm256_fnmadd_pd(a, x.0, v.0), _mm256_fnmadd_pd(a, x.1, v.1)),
                    );
                }
                j += 1;
            }
        }
    }

    /// As [`super::generic::back_substitute`].
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA (`crate::spectrum::avx2_fma()` tells).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn back_substitute(l: &[f64], ld: usize, w: usize, work: &mut [Row]) {
        // SAFETY: as in `eliminate`: features checked by the caller, offsets bounded by the
        // asserted lengths.
        unsafe {
            assert!(l.len() >= ld * w && work.len() >= ld);
            let lp = l.as_ptr();
            let wp = work.as_mut_ptr();
            let mut end = w; // columns end.. are solved
            while end >= 4 {
                let j = end - 4;
                // Rows below the 4 × 4 triangle: four dot products in one pass.
                let c = [
                    lp.add(j * ld),
                    lp.add((j + 1) * ld),
                    lp.add((j + 2) * ld),
                    lp.add((j + 3) * ld),
                ];
                let mut acc = [(_mm256_setzero_pd(), _mm256_setzero_pd()); 4];
                for i in end..ld {
                    let v = load(&*wp.add(i));
                    for u in 0..4 {
                        let a = _mm256_set1_pd(*c[u].add(i));
                        acc[u] = (
                            _mm256_fmadd_pd(a, v.0, acc[u].0),
                            _mm256_fmadd_pd(a, v.1, acc[u].1),
                        );
                    }
                }
                // The triangle, last column first.
                for u in (0..4).rev() {
                    let mut v = load(&*wp.add(j + u));
                    v = (_mm256_sub_pd(v.0, acc[u].0), _mm256_sub_pd(v.1, acc[u].1));
                    for t in u + 1..4 {
                        let a = _mm256_set1_pd(*c[u].add(j + t));
                        let xt = load(&*wp.add(j + t));
                        v = (
                            _mm256_fnmadd_pd(a, xt.0, v.0),
                            _mm256_fnmadd_pd(a, xt.1, v.1),
                        );
                    }
                    let inv = _mm256_set1_pd(1.0 / *c[u].add(j + u));
                    store(
                        &mut *wp.add(j + u),
                        (_mm256_mul_pd(v.0, inv), _mm256_mul_pd(v.1, inv)),
                    );
                }
                end = j;
            }
            while end > 0 {
                let j = end - 1;
                let col = lp.add(j * ld);
                let mut acc = (_mm256_setzero_pd(), _mm256_setzero_pd());
                for i in end..ld {
                    let a = _mm256_set1_pd(*col.add(i));
                    let v = load(&*wp.add(i));
                    acc = (
                        _mm256_fmadd_pd(a, v.0, acc.0),
                        _mm256_fmadd_pd(a, v.1, acc.1),
                    );
                }
                let inv = _mm256_set1_pd(1.0 / *col.add(j));
                let v = load(&*wp.add(j));
                store(
                    &mut *wp.add(j),
                    (
                        _mm256_mul_pd(_mm256_sub_pd(v.0, acc.0), inv),
                        _mm256_mul_pd(_mm256_sub_pd(v.1, acc.1), inv),
                    ),
                );
                end = j;
            }
        }
    }
}
