//! The paper's normalization: "all meshes were normalized to fit inside a unit sphere centered
//! at the origin". We centre the bounding box at the origin and scale so that the farthest
//! vertex lies at distance exactly 1; the transform is kept so that outputs return to the
//! input's frame.

/// `normalized = (p − center) · scale`; `p = normalized / scale + center`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalization {
    pub center: [f64; 3],
    pub scale: f64,
}

impl Normalization {
    pub fn identity() -> Self {
        Self {
            center: [0.0; 3],
            scale: 1.0,
        }
    }

    /// Bounding-box centre, farthest vertex at distance 1.
    pub fn unit_sphere(points: &[[f64; 3]]) -> Self {
        if points.is_empty() {
            return Self::identity();
        }
        let (lo, hi) = super::weld::bounds(points.iter().copied());
        let center = [
            (lo[0] + hi[0]) / 2.0,
            (lo[1] + hi[1]) / 2.0,
            (lo[2] + hi[2]) / 2.0,
        ];
        let r = points
            .iter()
            .map(|p| {
                ((p[0] - center[0]).powi(2)
                    + (p[1] - center[1]).powi(2)
                    + (p[2] - center[2]).powi(2))
                .sqrt()
            })
            .fold(0.0f64, f64::max);
        let scale = if r > 0.0 && r.is_finite() {
            1.0 / r
        } else {
            1.0
        };
        Self { center, scale }
    }

    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        [
            (p[0] - self.center[0]) * self.scale,
            (p[1] - self.center[1]) * self.scale,
            (p[2] - self.center[2]) * self.scale,
        ]
    }

    pub fn invert(&self, q: [f64; 3]) -> [f64; 3] {
        [
            q[0] / self.scale + self.center[0],
            q[1] / self.scale + self.center[1],
            q[2] / self.scale + self.center[2],
        ]
    }
}
