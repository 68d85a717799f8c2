//! The shared building blocks against brute force: the k-d tree and the CSR matrix.

use spectralflow::util::rng::SplitMix64;
use spectralflow::util::{Csr, KdTree};

fn points(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let r = SplitMix64::new(seed);
    (0..n)
        .map(|i| {
            [
                r.uniform_pm1(3 * i as u64),
                r.uniform_pm1(3 * i as u64 + 1),
                0.3 * r.uniform_pm1(3 * i as u64 + 2),
            ]
        })
        .collect()
}

fn d2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

#[test]
fn kdtree_nearest_and_k_nearest_match_brute_force() {
    let pts = points(2000, 1);
    // A subset, as the component bridging uses it.
    let ids: Vec<u32> = (0..2000u32).filter(|i| i % 3 != 0).collect();
    let tree = KdTree::new(&pts, &ids);
    for q in points(200, 2) {
        let mut brute: Vec<(u32, f64)> = ids.iter().map(|&i| (i, d2(q, pts[i as usize]))).collect();
        brute.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (i, dist) = tree.nearest(q).unwrap();
        assert_eq!(dist, brute[0].1);
        assert_eq!(d2(q, pts[i as usize]), brute[0].1);
        let kn = tree.k_nearest(q, 7);
        assert_eq!(kn.len(), 7);
        for (a, b) in kn.iter().zip(&brute) {
            assert_eq!(a.1, b.1);
        }
        // Bounded search: nothing closer than the bound means None.
        assert!(tree.nearest_within(q, brute[0].1).is_none());
    }
}

#[test]
fn csr_from_triplets_sums_duplicates_and_multiplies_like_the_dense_matrix() {
    let r = SplitMix64::new(9);
    let (n, m) = (9001, 23); // more rows than one 4096-row task
    let t: Vec<(u32, u32, f64)> = (0..40_000)
        .map(|i| {
            (
                (r.at(3 * i) % n) as u32,
                (r.at(3 * i + 1) % m) as u32,
                r.uniform_pm1(3 * i + 2),
            )
        })
        .collect();
    let a = Csr::from_triplets(n as usize, m as usize, &t);
    let mut dense = vec![vec![0.0; m as usize]; n as usize];
    for &(i, j, v) in &t {
        dense[i as usize][j as usize] += v;
    }
    for i in 0..n as usize {
        assert!(
            a.col_idx[a.row_ptr[i]..a.row_ptr[i + 1]]
                .windows(2)
                .all(|w| w[0] < w[1]),
            "sorted, unique columns"
        );
        for j in 0..m as usize {
            assert!((a.get(i, j) - dense[i][j]).abs() < 1e-15);
        }
    }
    // Multi-column products: 1, 4, 5 and 11 columns (the 8-column grouping and its remainder).
    for c in [1usize, 4, 5, 11] {
        let x = faer::Mat::<f64>::from_fn(m as usize, c, |i, j| {
            r.uniform_pm1((1000 + i * 17 + j) as u64)
        });
        let mut y = faer::Mat::<f64>::zeros(n as usize, c);
        a.mul_dense(x.as_ref(), y.as_mut());
        for i in 0..n as usize {
            for j in 0..c {
                let want: f64 = (0..m as usize).map(|k| dense[i][k] * x[(k, j)]).sum();
                assert!((y[(i, j)] - want).abs() < 1e-12, "Y[{i},{j}]");
            }
        }
    }
}
