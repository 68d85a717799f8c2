//! An independent action check that needs no trained network: a generated motion is labelled
//! with the action of the real clip of the same identity whose windows move the same
//! coefficients — the same body parts — by the same amounts.
//!
//! The descriptor of a window `ΔĈ_t` (`T × k × 3`, offsets from its first frame) is, per
//! coefficient entry, the mean over frames (where the body goes: a head lowered to eat, a body
//! fallen in death) and the RMS about that mean (how much it oscillates: legs in a walk), `2·k·3`
//! numbers, compared by Euclidean distance. A real window is labelled by its nearest among the
//! identity's other windows (itself left out; overlapping windows of its own clip count, as a
//! generated motion may match its own clip), which is the ceiling; a generated one by its
//! nearest among all the identity's real windows.
//!
//! The *transfer ceiling* ([`NearestClip::transfer`]) asks what the check gives motion that is
//! right but not this body's own: other source meshes' real windows of the action, judged by
//! this identity's windows. A model that generalizes across species can reach it; to score
//! above it, its motion must match this body's own clips better than the other species' real
//! motion does — the aligned basis, not the denoiser, sets how near the two lie.

use std::collections::BTreeMap;

/// The `[mean | RMS about the mean]` per entry over frames of `delta` (`[T · m]`).
pub fn descriptor(delta: &[f64], frames: usize, m: usize) -> Vec<f64> {
    let t = frames.max(1) as f64;
    let mut out = vec![0.0; 2 * m];
    for f in delta.chunks_exact(m).take(frames) {
        for (o, v) in out[..m].iter_mut().zip(f) {
            *o += v / t;
        }
    }
    for f in delta.chunks_exact(m).take(frames) {
        for j in 0..m {
            let d = f[j] - out[j];
            out[m + j] += d * d / t;
        }
    }
    for v in &mut out[m..] {
        *v = v.sqrt();
    }
    out
}

/// One real window: its descriptor, action and `(clip, start frame)`.
type RealWindow = (Vec<f64>, usize, (usize, usize));

/// The real windows of each identity with their descriptors, actions and clips.
pub struct NearestClip {
    by_identity: BTreeMap<usize, Vec<RealWindow>>,
}

fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

impl NearestClip {
    /// From real windows given as `(identity, action, (clip, start), descriptor)`.
    pub fn new(real: impl IntoIterator<Item = (usize, usize, (usize, usize), Vec<f64>)>) -> Self {
        let mut by_identity = BTreeMap::<usize, Vec<(Vec<f64>, usize, (usize, usize))>>::new();
        for (id, action, window, d) in real {
            by_identity.entry(id).or_default().push((d, action, window));
        }
        Self { by_identity }
    }

    /// The action of the nearest real window of `identity` to `desc`, leaving out the window
    /// `exclude` (`(clip, start)`: a real window itself). `None` when there is no other window.
    pub fn label(
        &self,
        identity: usize,
        desc: &[f64],
        exclude: Option<(usize, usize)>,
    ) -> Option<usize> {
        let ws = self.by_identity.get(&identity)?;
        ws.iter()
            .filter(|w| Some(w.2) != exclude)
            .min_by(|a, b| dist2(&a.0, desc).total_cmp(&dist2(&b.0, desc)))
            .map(|w| w.1)
    }

    /// The share of `others` (real windows of other bodies, each `(action, descriptor)`) of
    /// `action` that `identity`'s nearest window labels `action`. `None` when `identity` has no
    /// windows or `others` none of `action`.
    pub fn transfer<'a>(
        &self,
        identity: usize,
        action: usize,
        others: impl IntoIterator<Item = (usize, &'a [f64])>,
    ) -> Option<f64> {
        let (mut hit, mut n) = (0usize, 0usize);
        for (a, d) in others {
            if a == action {
                n += 1;
                hit += (self.label(identity, d, None)? == action) as usize;
            }
        }
        (n > 0).then(|| hit as f64 / n as f64)
    }
}
