//! The float types the CPU layers run in ([`Real`]: `f64` for references, `f32` for the fast
//! paths), shared by the denoiser's layers and the ULRSSM feature network, with an `exp` and
//! `tanh` that vectorize (no libm call).

/// The float types the layers run in: `f64` (the reference) and `f32` (the fast path).
pub trait Real:
    faer::traits::RealField
    + Copy
    + Default
    + Send
    + Sync
    + std::iter::Sum
    + std::ops::Neg<Output = Self>
    + std::fmt::Debug
    + 'static
{
    const NEG_INFINITY: Self;
    fn of(x: f64) -> Self;
    fn to_f64(self) -> f64;
    fn sqrt(self) -> Self;
    fn max(self, o: Self) -> Self;
    /// `eˣ` to about 1 ulp, vectorizable (no libm call).
    fn exp(self) -> Self;
}

impl Real for f64 {
    const NEG_INFINITY: Self = f64::NEG_INFINITY;
    #[inline(always)]
    fn of(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn exp(self) -> Self {
        exp(self)
    }
}

impl Real for f32 {
    const NEG_INFINITY: Self = f32::NEG_INFINITY;
    #[inline(always)]
    fn of(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f32::max(self, o)
    }
    #[inline(always)]
    fn exp(self) -> Self {
        exp_f32(self)
    }
}

/// `eˣ` to about 1 ulp without a libm call, so that loops over it vectorize (libm's `exp` and
/// `tanh` were half of a training step): `x = n ln2 + r`, |r| ≤ ln2/2, Taylor to r¹³
/// (truncation < 1e-17 relative), times 2ⁿ through the exponent bits. Clamped to
/// [−708, 709] (no subnormals, no overflow).
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    const SHIFT: f64 = 6_755_399_441_055_744.0; // 1.5 · 2⁵²: adding it rounds to an integer
    let x = x.clamp(-708.0, 709.0);
    let n = (x * std::f64::consts::LOG2_E + SHIFT) - SHIFT;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.0 / 6_227_020_800.0; // 1/13!
    for c in [
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    p * f64::from_bits(((n as i64 + 1023) as u64) << 52)
}

/// [`exp`] in `f32`: the same reduction, Taylor to r⁸ (truncation < 3e-10 relative, below
/// f32's 6e-8 rounding), clamped to [−87, 88].
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const SHIFT: f32 = 12_582_912.0; // 1.5 · 2²³
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E + SHIFT) - SHIFT;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.0 / 40_320.0f32; // 1/8!
    for c in [
        1.0 / 5_040.0f32,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// `tanh u = 1 − 2/(e^{2u} + 1)` on [`exp`].
#[inline(always)]
pub fn tanh<T: Real>(u: T) -> T {
    T::of(1.0) - T::of(2.0) / ((T::of(2.0) * u).exp() + T::of(1.0))
}
