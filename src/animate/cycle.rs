//! Seamless loops cut from a rollout (`animate --loop`): a walk or a gallop that a game engine
//! plays on repeat.
//!
//! A looping action's rollout (`denoiser::diffusion::rollout`) moves into its cycle in the first
//! window and carries it on after; [`find_loop`] looks past that first window for the start `i`
//! and period `p` where the motion comes back to itself — pose and velocity, `C_{i+p} ≈ C_i` and
//! `C_{i+p+1} − C_{i+p} ≈ C_{i+1} − C_i` — and [`cut_loop`] keeps frames `i..i+p`, spreading the
//! small residual `r = C_{i+p} − C_i` linearly over them (frame `j` less `j/p · r`) so the clip's
//! last frame leads into its first as frame `i+p−1` led into frame `i+p`.

/// Where a loop is cut from a motion and how well it closes before the residual is spread.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Loop {
    /// First frame of the loop in the motion.
    pub start: usize,
    /// Frames in the loop: the clip plays frames `start..start + period`, then wraps.
    pub period: usize,
    /// `|C_{start+period} − C_start|` relative to the motion's RMS spread about its mean pose
    /// (0: the pose comes back exactly; what [`cut_loop`] spreads over the loop).
    pub closure: f64,
    /// The same for the velocity across the wrap against the velocity at `start`, relative to
    /// the motion's RMS velocity.
    pub velocity_closure: f64,
}

/// The search's bounds.
#[derive(Clone, Copy, Debug)]
pub struct LoopOptions {
    /// Frames before the earliest start (the rollout's first window, which moves into the
    /// action from the rest pose).
    pub skip: usize,
    /// Shortest and longest loop, in frames.
    pub min_period: usize,
    pub max_period: usize,
    /// Weight of the velocity mismatch against the pose mismatch (both relative).
    pub velocity_weight: f64,
}

/// The loop with the smallest relative pose-plus-velocity mismatch per unit of motion it
/// carries (the mismatch over the loop's own spread about its mean pose, both relative to the
/// whole motion's) among starts `≥ skip` and periods in `min_period..=max_period` that fit in
/// `frames` frames of `delta` (`[frames, m]`, each frame's coefficients relative to one rest
/// pose); `None` when no period fits or the motion does not move.
pub fn find_loop(delta: &[f64], frames: usize, m: usize, opts: &LoopOptions) -> Option<Loop> {
    assert_eq!(delta.len(), frames * m, "find_loop: delta is [frames, m]");
    let frame = |f: usize| &delta[f * m..(f + 1) * m];
    let dist2 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
    let vel = |f: usize| -> Vec<f64> {
        frame(f + 1)
            .iter()
            .zip(frame(f))
            .map(|(a, b)| a - b)
            .collect()
    };
    // Scales over the frames the search may use.
    let used = opts.skip.min(frames)..frames;
    if used.len() < 3 {
        return None;
    }
    let mean: Vec<f64> = (0..m)
        .map(|j| used.clone().map(|f| frame(f)[j]).sum::<f64>() / used.len() as f64)
        .collect();
    let spread2 = used.clone().map(|f| dist2(frame(f), &mean)).sum::<f64>() / used.len() as f64;
    let speed2 = (used.start..frames - 1)
        .map(|f| dist2(frame(f + 1), frame(f)))
        .sum::<f64>()
        / (frames - 1 - used.start) as f64;
    if !(spread2 > 0.0 && speed2 > 0.0) {
        return None;
    }
    let mut best: Option<(f64, Loop)> = None;
    for p in opts.min_period.max(2)..=opts.max_period {
        // Frames i, i+1, i+p and i+p+1 must exist.
        for i in opts.skip..frames.saturating_sub(p + 1) {
            let pose = dist2(frame(i + p), frame(i)) / spread2;
            let v = dist2(&vel(i + p), &vel(i)) / speed2;
            // Per unit of the motion the loop carries: a short stretch where little happens
            // closes well and loops nothing.
            let lm: Vec<f64> = (0..m)
                .map(|j| (i..i + p).map(|f| frame(f)[j]).sum::<f64>() / p as f64)
                .collect();
            let carried =
                (i..i + p).map(|f| dist2(frame(f), &lm)).sum::<f64>() / p as f64 / spread2;
            if carried <= 0.0 {
                continue;
            }
            let cost = (pose + opts.velocity_weight * v) / carried;
            if best.as_ref().is_none_or(|(c, _)| cost < *c) {
                best = Some((
                    cost,
                    Loop {
                        start: i,
                        period: p,
                        closure: pose.sqrt(),
                        velocity_closure: v.sqrt(),
                    },
                ));
            }
        }
    }
    best.map(|(_, l)| l)
}

/// The loop's frames (`[period, m]`, relative to the same rest pose as `delta`), the residual
/// `C_{start+period} − C_start` spread so that frame `period` of the continued clip would be
/// frame 0 again.
pub fn cut_loop(delta: &[f64], m: usize, lp: &Loop) -> Vec<f64> {
    let (i, p) = (lp.start, lp.period);
    assert!(
        delta.len() >= (i + p + 1) * m,
        "cut_loop: the loop's frames lie in delta"
    );
    let r: Vec<f64> = (0..m)
        .map(|j| delta[(i + p) * m + j] - delta[i * m + j])
        .collect();
    (0..p)
        .flat_map(|f| (0..m).map(move |j| (f, j)))
        .map(|(f, j)| delta[(i + f) * m + j] - f as f64 / p as f64 * r[j])
        .collect()
}
