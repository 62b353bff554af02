//! The ARD-RBF kernel, its hyperparameters and the vectorised loops that evaluate it.
//!
//! $$k(z, z') = \sigma_f^2 \exp\bigl(-\tfrac12 (z - z')^\top L (z - z')\bigr),\qquad
//!   L = \operatorname{diag}(1/\ell_1^2, \dots, 1/\ell_d^2)$$
//!
//! (the paper's eq. 4, with the diagonal `L` written through length scales $\ell_d$), plus
//! Gaussian observation noise $\sigma_n^2$ on the diagonal of the Gram matrix. Inputs are
//! divided by the length scales once ($\tilde x = x / \ell$), so one kernel value is
//! $\sigma_f^2 \exp(-\tfrac12 |\tilde x - \tilde x'|^2)$.
//!
//! Why hand-written loops: every stage (Gram matrix, matrix-free CG products, prediction) is
//! dominated by `exp`, and `f64::exp` is a libm call that LLVM cannot vectorise. [`exp_neg`]
//! is a branch-free exp (Cody–Waite range reduction by ln 2, degree-12 Taylor polynomial on
//! $|r| \le \ln 2 / 2$, exponent set by bit manipulation), within 2 ulp of `f64::exp` on
//! $[-708, 0]$ (tested below). The loops that use it are compiled three times (AVX-512,
//! AVX2+FMA, baseline x86-64) and the widest the CPU supports is picked at run time; on this
//! machine's AVX-512 that is about 6x faster per kernel value than a loop over `f64::exp`.

use serde::{Deserialize, Serialize};

/// Largest number of features a model may have (stack buffers in the hot loops).
pub const MAX_DIM: usize = 32;

/// Columns processed per inner chunk; the chunk's kernel values live in a stack buffer.
pub(crate) const TILE: usize = 256;

/// Hyperparameters of one output's kernel.
///
/// Inside a [`super::GpModel`] they are in standardised units (features and output z-scored
/// on the training set); [`Hyperparameters::to_original_units`] converts them for reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hyperparameters {
    /// Length scale per feature, $\ell_d$ (units of the feature).
    pub length_scales: Vec<f64>,
    /// Signal standard deviation $\sigma_f$ (units of the output).
    pub signal_std: f64,
    /// Observation-noise standard deviation $\sigma_n$ (units of the output).
    pub noise_std: f64,
}

impl Hyperparameters {
    /// Signal variance $\sigma_f^2$.
    pub fn signal_var(&self) -> f64 {
        self.signal_std * self.signal_std
    }

    /// Noise variance $\sigma_n^2$.
    pub fn noise_var(&self) -> f64 {
        self.noise_std * self.noise_std
    }

    /// The same kernel expressed for unstandardised data: length scales times the feature
    /// standard deviations, signal and noise times the output standard deviation.
    pub fn to_original_units(&self, feature_std: &[f64], output_std: f64) -> Self {
        assert_eq!(feature_std.len(), self.length_scales.len());
        Self {
            length_scales: self
                .length_scales
                .iter()
                .zip(feature_std)
                .map(|(l, s)| l * s)
                .collect(),
            signal_std: self.signal_std * output_std,
            noise_std: self.noise_std * output_std,
        }
    }

    /// Inverse of [`Hyperparameters::to_original_units`].
    pub fn from_original_units(&self, feature_std: &[f64], output_std: f64) -> Self {
        assert_eq!(feature_std.len(), self.length_scales.len());
        Self {
            length_scales: self
                .length_scales
                .iter()
                .zip(feature_std)
                .map(|(l, s)| l / s)
                .collect(),
            signal_std: self.signal_std / output_std,
            noise_std: self.noise_std / output_std,
        }
    }

    /// Optimisation coordinates: $\theta = (\ln \ell_1..\ln \ell_d, \ln \sigma_f,
    /// \tfrac12 \ln(\sigma_n^2 - \sigma_{n,\min}^2))$. The last one keeps the noise variance
    /// above the floor `noise_var_min` without bounds in the optimiser.
    pub(crate) fn to_theta(&self, noise_var_min: f64) -> Vec<f64> {
        let mut t: Vec<f64> = self.length_scales.iter().map(|l| l.ln()).collect();
        t.push(self.signal_std.ln());
        t.push(0.5 * (self.noise_var() - noise_var_min).max(1e-300).ln());
        t
    }

    /// Inverse of [`Hyperparameters::to_theta`].
    pub(crate) fn from_theta(theta: &[f64], noise_var_min: f64) -> Self {
        let d = theta.len() - 2;
        Self {
            length_scales: theta[..d].iter().map(|t| t.exp()).collect(),
            signal_std: theta[d].exp(),
            noise_std: (noise_var_min + (2.0 * theta[d + 1]).exp()).sqrt(),
        }
    }
}

/// Points stored by column (one `Vec` per feature), the layout the vectorised loops want.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Points {
    /// `cols[d][i]`: feature `d` of point `i`.
    pub cols: Vec<Vec<f64>>,
}

impl Points {
    pub fn new(cols: Vec<Vec<f64>>) -> Self {
        assert!(
            !cols.is_empty() && cols.len() <= MAX_DIM,
            "1..={MAX_DIM} features"
        );
        let n = cols[0].len();
        assert!(
            cols.iter().all(|c| c.len() == n),
            "feature columns differ in length"
        );
        Self { cols }
    }

    pub fn n(&self) -> usize {
        self.cols[0].len()
    }

    pub fn dim(&self) -> usize {
        self.cols.len()
    }

    /// Each feature divided by its length scale.
    pub fn scaled(&self, length_scales: &[f64]) -> Self {
        assert_eq!(length_scales.len(), self.dim());
        Self {
            cols: self
                .cols
                .iter()
                .zip(length_scales)
                .map(|(c, l)| c.iter().map(|v| v / l).collect())
                .collect(),
        }
    }

    /// The points at `idx`, in that order.
    pub fn subset(&self, idx: &[usize]) -> Self {
        Self {
            cols: self
                .cols
                .iter()
                .map(|c| idx.iter().map(|&i| c[i]).collect())
                .collect(),
        }
    }

    /// Point `i` into the first `dim()` entries of `out`.
    #[inline]
    pub fn point(&self, i: usize, out: &mut [f64; MAX_DIM]) {
        for (o, c) in out.iter_mut().zip(&self.cols) {
            *o = c[i];
        }
    }
}

const LOG2E: f64 = std::f64::consts::LOG2_E;
// ln 2 split so that k * LN2_HI is exact for |k| < 2^11 (fdlibm's constants).
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
// 1.5 * 2^52: adding it rounds to an integer and leaves that integer in the low mantissa bits.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;
/// Below this argument [`exp_neg`] returns 0 (true value < 3.3e-308).
pub const EXP_MIN_ARG: f64 = -708.0;
/// `1/i!` for `i = 0..=12`: the Taylor coefficients of the vectorised `exp`s.
const INV_FACT: [f64; 13] = [
    1.0,
    1.0,
    0.5,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5_040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
];

#[inline(always)]
fn ma<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    // Without the FMA instruction `mul_add` is a slow libm call, so the baseline build
    // rounds twice instead.
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// Vectorisable `exp(x)` for `x <= 0`: within 2 ulp of `f64::exp` on `[-708, 0]`, exactly
/// 0 below. Not for positive arguments above ~709 (the exponent bits would wrap) or NaN.
#[inline(always)]
pub(crate) fn exp_neg_impl<const FMA: bool>(x: f64) -> f64 {
    let xc = x.max(EXP_MIN_ARG);
    let t = ma::<FMA>(xc, LOG2E, ROUND_MAGIC);
    let k = t - ROUND_MAGIC;
    let r = ma::<FMA>(k, -LN2_HI, xc);
    let r = ma::<FMA>(k, -LN2_LO, r);
    // Taylor series to degree 12: the truncation error |r|^13/13! < 1.7e-16 for |r| <= ln2/2.
    let mut p = 1.0 / 479_001_600.0;
    p = ma::<FMA>(p, r, 1.0 / 39_916_800.0);
    p = ma::<FMA>(p, r, 1.0 / 3_628_800.0);
    p = ma::<FMA>(p, r, 1.0 / 362_880.0);
    p = ma::<FMA>(p, r, 1.0 / 40_320.0);
    p = ma::<FMA>(p, r, 1.0 / 5_040.0);
    p = ma::<FMA>(p, r, 1.0 / 720.0);
    p = ma::<FMA>(p, r, 1.0 / 120.0);
    p = ma::<FMA>(p, r, 1.0 / 24.0);
    p = ma::<FMA>(p, r, 1.0 / 6.0);
    p = ma::<FMA>(p, r, 0.5);
    p = ma::<FMA>(p, r, 1.0);
    p = ma::<FMA>(p, r, 1.0);
    // The low mantissa bits of t hold k; shifting them into the exponent field gives 2^k.
    let scale = f64::from_bits(t.to_bits().wrapping_add(1023) << 52);
    let v = p * scale;
    if x < EXP_MIN_ARG { 0.0 } else { v }
}

/// `-0.5 * |a - x_j|^2` for `j = start .. start + out.len()`.
#[inline(always)]
fn neg_half_sqdist<const FMA: bool>(
    a: &[f64; MAX_DIM],
    pts: &Points,
    start: usize,
    out: &mut [f64],
) {
    let len = out.len();
    out.fill(0.0);
    for (col, &ad) in pts.cols.iter().zip(a.iter()) {
        let c = &col[start..start + len];
        for (o, &cj) in out.iter_mut().zip(c) {
            let t = cj - ad;
            *o = ma::<FMA>(t, t, *o);
        }
    }
    for o in out.iter_mut() {
        *o *= -0.5;
    }
}

/// `out[j] = sf2 * exp(-0.5 |a - x_{start+j}|^2)`, in chunks that stay in L1.
#[inline(always)]
fn kernel_row_impl<const FMA: bool>(
    a: &[f64; MAX_DIM],
    pts: &Points,
    start: usize,
    sf2: f64,
    out: &mut [f64],
) {
    for (c, chunk) in out.chunks_mut(TILE).enumerate() {
        neg_half_sqdist::<FMA>(a, pts, start + c * TILE, chunk);
        for v in chunk.iter_mut() {
            *v = sf2 * exp_neg_impl::<FMA>(*v);
        }
    }
}

/// Eight-lane dot product (a plain `sum` of products is not vectorised without reassociation).
#[inline(always)]
fn dot_impl<const FMA: bool>(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let mut acc = [0.0f64; 8];
    let full = n / 8 * 8;
    for (ca, cb) in a[..full].chunks_exact(8).zip(b[..full].chunks_exact(8)) {
        for l in 0..8 {
            acc[l] = ma::<FMA>(ca[l], cb[l], acc[l]);
        }
    }
    let mut s = 0.0;
    for j in full..n {
        s = ma::<FMA>(a[j], b[j], s);
    }
    s + ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// `sum_j c[j] v[j]`, and `y[j] += vi c[j]`: one pass over a stored Gram column serves both
/// triangles of a symmetric product. Eight lanes, like [`dot_impl`].
#[inline(always)]
fn dot_axpy_impl<const FMA: bool>(c: &[f64], v: &[f64], vi: f64, y: &mut [f64]) -> f64 {
    let n = c.len();
    assert!(v.len() == n && y.len() == n);
    let mut acc = [0.0f64; 8];
    let full = n / 8 * 8;
    for ((cc, vc), yc) in c[..full]
        .chunks_exact(8)
        .zip(v[..full].chunks_exact(8))
        .zip(y[..full].chunks_exact_mut(8))
    {
        for l in 0..8 {
            acc[l] = ma::<FMA>(cc[l], vc[l], acc[l]);
            yc[l] = ma::<FMA>(vi, cc[l], yc[l]);
        }
    }
    let mut s = 0.0;
    for j in full..n {
        s = ma::<FMA>(c[j], v[j], s);
        y[j] = ma::<FMA>(vi, c[j], y[j]);
    }
    s + ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// `sum_j k(a, x_{start+j}) v[j]`.
#[inline(always)]
fn kernel_dot_impl<const FMA: bool>(
    a: &[f64; MAX_DIM],
    pts: &Points,
    start: usize,
    sf2: f64,
    v: &[f64],
) -> f64 {
    let mut buf = [0.0f64; TILE];
    let mut s = 0.0;
    for (c, vc) in v.chunks(TILE).enumerate() {
        let b = &mut buf[..vc.len()];
        kernel_row_impl::<FMA>(a, pts, start + c * TILE, sf2, b);
        s += dot_impl::<FMA>(b, vc);
    }
    s
}

/// Both halves of a symmetric product: returns `sum_j k_j v[j]` and adds `vi * k_j` to
/// `y[j]`, with `k_j = k(a, x_{start+j})`.
#[inline(always)]
fn kernel_dot_axpy_impl<const FMA: bool>(
    a: &[f64; MAX_DIM],
    pts: &Points,
    start: usize,
    sf2: f64,
    v: &[f64],
    vi: f64,
    y: &mut [f64],
) -> f64 {
    assert_eq!(v.len(), y.len());
    let mut buf = [0.0f64; TILE];
    let mut s = 0.0;
    for (c, (vc, yc)) in v.chunks(TILE).zip(y.chunks_mut(TILE)).enumerate() {
        let b = &mut buf[..vc.len()];
        kernel_row_impl::<FMA>(a, pts, start + c * TILE, sf2, b);
        s += dot_impl::<FMA>(b, vc);
        for (yj, &kj) in yc.iter_mut().zip(b.iter()) {
            *yj = ma::<FMA>(vi, kj, *yj);
        }
    }
    s
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum SimdLevel {
    Avx512,
    Avx2,
    Base,
}

pub(crate) fn simd_level() -> SimdLevel {
    static LEVEL: std::sync::OnceLock<SimdLevel> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return SimdLevel::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return SimdLevel::Avx2;
            }
        }
        SimdLevel::Base
    })
}

/// Name of the instruction set the kernel loops run with (for benchmark reports).
pub fn simd_name() -> &'static str {
    match simd_level() {
        SimdLevel::Avx512 => "avx512",
        SimdLevel::Avx2 => "avx2+fma",
        SimdLevel::Base => "x86-64 baseline",
    }
}

/// Defines `$name` that calls `$imp::<FMA>` compiled for the widest available instruction set.
macro_rules! multiversion {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? = $imp:ident) => {
        $(#[$meta])*
        #[inline]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512dq,avx2,fma")]
                fn wide($($arg: $ty),*) $(-> $ret)? {
                    $imp::<true>($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn narrow($($arg: $ty),*) $(-> $ret)? {
                    $imp::<true>($($arg),*)
                }
                use $crate::gp::kernel::SimdLevel;
                match $crate::gp::kernel::simd_level() {
                    // SAFETY: `simd_level` checked at run time that the CPU has these features.
                    SimdLevel::Avx512 => return unsafe { wide($($arg),*) },
                    // SAFETY: as above.
                    SimdLevel::Avx2 => return unsafe { narrow($($arg),*) },
                    SimdLevel::Base => {}
                }
            }
            $imp::<false>($($arg),*)
        }
    };
}

#[inline(always)]
fn exp_slice_impl<const FMA: bool>(buf: &mut [f64]) {
    for v in buf.iter_mut() {
        *v = exp_neg_impl::<FMA>(*v);
    }
}

multiversion! {
    /// `exp` of every entry, vectorised (entries must be `<= 0`; within 2 ulp of `f64::exp`
    /// on `[-708, 0]`, 0 below).
    pub fn exp_neg_in_place(buf: &mut [f64]) = exp_slice_impl
}
multiversion! {
    /// `out[j] = sf2 exp(-|a - x_{start+j}|^2 / 2)` for `j < out.len()`.
    pub(crate) fn kernel_row(a: &[f64; MAX_DIM], pts: &Points, start: usize, sf2: f64, out: &mut [f64]) = kernel_row_impl
}
multiversion! {
    /// `sum_j k(a, x_{start+j}) v[j]` for `j < v.len()`.
    fn kernel_dot_auto(a: &[f64; MAX_DIM], pts: &Points, start: usize, sf2: f64, v: &[f64]) -> f64 = kernel_dot_impl
}
multiversion! {
    /// `sum_j k_j v[j]`, and `y[j] += vi k_j`, with `k_j = k(a, x_{start+j})`.
    fn kernel_dot_axpy_auto(
        a: &[f64; MAX_DIM],
        pts: &Points,
        start: usize,
        sf2: f64,
        v: &[f64],
        vi: f64,
        y: &mut [f64],
    ) -> f64 = kernel_dot_axpy_impl
}
multiversion! {
    /// Dot product.
    pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 = dot_impl
}
multiversion! {
    /// `sum_j c[j] v[j]`, and `y[j] += vi c[j]` (see [`dot_axpy_impl`]).
    pub(crate) fn dot_axpy(c: &[f64], v: &[f64], vi: f64, y: &mut [f64]) -> f64 = dot_axpy_impl
}

/// Error-free sum: `a + b = s + e` exactly (Knuth's TwoSum).
#[inline(always)]
pub(crate) fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let z = s - a;
    (s, (a - (s - z)) + (b - z))
}

/// `sum_j k(a, x_{start+j}) v[j]` with compensated summation: Dot2 of Ogita, Rump and Oishi
/// (error-free products by FMA, sums by TwoSum, eight lanes), as accurate as a sum in twice
/// the working precision rounded once. For the true residual of CG, where plain sums of
/// 100 000 terms left a rounding floor above the tolerance (see [`super::cg`]).
#[inline(always)]
fn kernel_dot_comp_impl<const FMA: bool>(
    a: &[f64; MAX_DIM],
    pts: &Points,
    start: usize,
    sf2: f64,
    v: &[f64],
) -> f64 {
    let mut buf = [0.0f64; TILE];
    let (mut s, mut c) = ([0.0f64; 8], [0.0f64; 8]);
    for (t, vc) in v.chunks(TILE).enumerate() {
        let b = &mut buf[..vc.len()];
        kernel_row_impl::<FMA>(a, pts, start + t * TILE, sf2, b);
        for (kb, vb) in b.chunks(8).zip(vc.chunks(8)) {
            for l in 0..kb.len() {
                let p = kb[l] * vb[l];
                // Exact with a fused multiply-add (a libm call without the instruction).
                let pe = kb[l].mul_add(vb[l], -p);
                let (t, se) = two_sum(s[l], p);
                s[l] = t;
                c[l] += pe + se;
            }
        }
    }
    let (mut total, mut err) = (0.0, 0.0);
    for l in 0..8 {
        let (t, e) = two_sum(total, s[l]);
        total = t;
        err += e + c[l];
    }
    total + err
}
multiversion! {
    /// `sum_j k(a, x_{start+j}) v[j]` for `j < v.len()`, compensated (see
    /// [`kernel_dot_comp_impl`]).
    pub(crate) fn kernel_dot_comp(a: &[f64; MAX_DIM], pts: &Points, start: usize, sf2: f64, v: &[f64]) -> f64 = kernel_dot_comp_impl
}

/// `sum_j k(a, x_{start+j}) v[j]` for `j < v.len()`.
pub(crate) fn kernel_dot(
    a: &[f64; MAX_DIM],
    pts: &Points,
    start: usize,
    sf2: f64,
    v: &[f64],
) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if let Some(s) = avx512::kernel_dot(a, pts, start, sf2, v, None) {
        return s;
    }
    #[cfg(target_arch = "x86_64")]
    if let Some(s) = avx2::kernel_dot(a, pts, start, sf2, v, None) {
        return s;
    }
    kernel_dot_auto(a, pts, start, sf2, v)
}

/// `sum_j k_j v[j]`, and `y[j] += vi k_j`, with `k_j = k(a, x_{start+j})`.
pub(crate) fn kernel_dot_axpy(
    a: &[f64; MAX_DIM],
    pts: &Points,
    start: usize,
    sf2: f64,
    v: &[f64],
    vi: f64,
    y: &mut [f64],
) -> f64 {
    assert_eq!(v.len(), y.len());
    #[cfg(target_arch = "x86_64")]
    if let Some(s) = avx512::kernel_dot(a, pts, start, sf2, v, Some((vi, &mut *y))) {
        return s;
    }
    #[cfg(target_arch = "x86_64")]
    if let Some(s) = avx2::kernel_dot(a, pts, start, sf2, v, Some((vi, &mut *y))) {
        return s;
    }
    kernel_dot_axpy_auto(a, pts, start, sf2, v, vi, y)
}

/// Calls `$dot::<D>` (an intrinsics kernel sum of [`avx512`] or [`avx2`]) with the feature
/// columns as `[&[f64]; D]` for `D = pts.dim() <= 8`; `None` for more features. Expands to an
/// `unsafe` call: the caller checks the CPU features first.
#[cfg(target_arch = "x86_64")]
macro_rules! by_dim {
    ($dot:ident, $a:expr, $pts:expr, $start:expr, $sf2:expr, $v:expr, $axpy:expr) => {
        $crate::gp::kernel::by_dim!(@ $dot, $a, $pts, $start, $sf2, $v, $axpy; 1 2 3 4 5 6 7 8)
    };
    (@ $dot:ident, $a:expr, $pts:expr, $start:expr, $sf2:expr, $v:expr, $axpy:expr; $($d:literal)*) => {{
        let n = $v.len();
        let col = |d: usize| &$pts.cols[d][$start..$start + n];
        match $pts.dim() {
            $($d => Some(unsafe { $dot::<$d>($a, std::array::from_fn(col), $sf2, $v, $axpy) }),)*
            _ => None,
        }
    }};
}
#[cfg(target_arch = "x86_64")]
use by_dim;

/// The kernel-weighted sums with AVX-512 intrinsics, for up to 8 features (the GP's usual 3).
///
/// Why by hand: in the auto-vectorised loops above, the kernel values pass through a stack
/// buffer, and LLVM vectorises the reduction that follows only two lanes wide (it keeps the
/// pairing of the eight scalar accumulators); the loop tails run scalar `exp`. Here eight
/// kernel values are computed in one register from the feature columns and folded into the
/// accumulator at once, with masked loads for the tail. The `exp` is that of
/// [`exp_neg_impl`] with FMA; `sf2` multiplies the sum once instead of every term, so the
/// result differs from the generic loops' by round-off only.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use core::arch::x86_64::*;

    use super::{EXP_MIN_ARG, INV_FACT, LN2_HI, LN2_LO, LOG2E, MAX_DIM, Points, ROUND_MAGIC};

    /// `exp(x)` lane-wise for `x <= 0`, the operations of [`super::exp_neg_impl`] (FMA).
    #[inline]
    #[target_feature(enable = "avx512f,avx512dq,fma")]
    fn exp_neg(x: __m512d) -> __m512d {
        let set = _mm512_set1_pd;
        let xc = _mm512_max_pd(x, set(EXP_MIN_ARG));
        let t = _mm512_fmadd_pd(xc, set(LOG2E), set(ROUND_MAGIC));
        let k = _mm512_sub_pd(t, set(ROUND_MAGIC));
        // fma(k, -c, x) of the scalar code is fnmadd(k, c, x) = x - k c, one rounding.
        let r = _mm512_fnmadd_pd(k, set(LN2_HI), xc);
        let r = _mm512_fnmadd_pd(k, set(LN2_LO), r);
        // Horner from the highest coefficient down.
        let mut p = set(INV_FACT[12]);
        for &c in INV_FACT[..12].iter().rev() {
            p = _mm512_fmadd_pd(p, r, set(c));
        }
        let bits = _mm512_slli_epi64::<52>(_mm512_add_epi64(
            _mm512_castpd_si512(t),
            _mm512_set1_epi64(1023),
        ));
        let v = _mm512_mul_pd(p, _mm512_castsi512_pd(bits));
        let under = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(x, set(EXP_MIN_ARG));
        _mm512_mask_blend_pd(under, v, _mm512_setzero_pd())
    }

    /// `sum_j k_j v[j]` (and `y[j] += vi k_j`) over `j < v.len()`, for `D` features.
    #[inline]
    #[target_feature(enable = "avx512f,avx512dq,fma")]
    fn dot_d<const D: usize>(
        a: &[f64; MAX_DIM],
        cols: [&[f64]; D],
        sf2: f64,
        v: &[f64],
        mut axpy: Option<(f64, &mut [f64])>,
    ) -> f64 {
        let n = v.len();
        assert!(cols.iter().all(|c| c.len() == n));
        if let Some((_, y)) = &axpy {
            assert_eq!(y.len(), n);
        }
        let av: [__m512d; D] = std::array::from_fn(|d| _mm512_set1_pd(a[d]));
        let half = _mm512_set1_pd(-0.5);
        // exp(-r^2/2) of the eight points j.. under `mask` (masked-off lanes read nothing).
        let block = |j: usize, mask: __mmask8| -> __m512d {
            let mut r2 = _mm512_setzero_pd();
            for d in 0..D {
                // SAFETY: lanes masked to j + l < n = cols[d].len().
                let c = unsafe { _mm512_maskz_loadu_pd(mask, cols[d].as_ptr().add(j)) };
                let t = _mm512_sub_pd(c, av[d]);
                r2 = _mm512_fmadd_pd(t, t, r2);
            }
            exp_neg(_mm512_mul_pd(r2, half))
        };
        // sf2 is applied once to the sum (and to vi), not per kernel value.
        let vi_sf2 = axpy.as_ref().map(|(vi, _)| _mm512_set1_pd(vi * sf2));
        let mut step = |j: usize, mask: __mmask8, acc: &mut __m512d| {
            let e = block(j, mask);
            // SAFETY: as above, v.len() = n. Masked-off lanes of vv are 0 and e is finite
            // there, so they add 0.
            let vv = unsafe { _mm512_maskz_loadu_pd(mask, v.as_ptr().add(j)) };
            *acc = _mm512_fmadd_pd(e, vv, *acc);
            if let (Some((_, y)), Some(w)) = (axpy.as_mut(), vi_sf2) {
                // SAFETY: y.len() = n (asserted), lanes masked to j + l < n.
                unsafe {
                    let p = y.as_mut_ptr().add(j);
                    let yv = _mm512_maskz_loadu_pd(mask, p);
                    _mm512_mask_storeu_pd(p, mask, _mm512_fmadd_pd(w, e, yv));
                }
            }
        };
        // Two blocks per iteration with their own accumulators: two independent `exp`
        // chains in flight.
        let (mut acc0, mut acc1) = (_mm512_setzero_pd(), _mm512_setzero_pd());
        let mut j = 0;
        while j + 16 <= n {
            step(j, 0xff, &mut acc0);
            step(j + 8, 0xff, &mut acc1);
            j += 16;
        }
        while j < n {
            let mask: __mmask8 = if n - j >= 8 {
                0xff
            } else {
                (1u8 << (n - j)) - 1
            };
            step(j, mask, &mut acc0);
            j += 8;
        }
        sf2 * _mm512_reduce_add_pd(_mm512_add_pd(acc0, acc1))
    }

    /// The sum for `pts.dim() <= 8` on a CPU with AVX-512F/DQ and FMA; `None` otherwise (the
    /// caller then uses the generic loops).
    pub(super) fn kernel_dot(
        a: &[f64; MAX_DIM],
        pts: &Points,
        start: usize,
        sf2: f64,
        v: &[f64],
        axpy: Option<(f64, &mut [f64])>,
    ) -> Option<f64> {
        if super::simd_level() != super::SimdLevel::Avx512 {
            return None;
        }
        // SAFETY: `simd_level` checked at run time that the CPU has these features.
        super::by_dim!(dot_d, a, pts, start, sf2, v, axpy)
    }
}

/// The same sums with AVX2 and FMA, four lanes, for CPUs without AVX-512 (the AMD EPYC
/// machines here). Why by hand: as for [`avx512`]; on such a CPU the auto-vectorised loops
/// took 5.5 ns per kernel value of a posterior mean at n = 10 700, this 4.6 ns (one core).
/// Tails use masked loads and stores. (The `exp` mirrors [`avx512`]'s at another width.)
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use core::arch::x86_64::*;

    use super::{EXP_MIN_ARG, INV_FACT, LN2_HI, LN2_LO, LOG2E, MAX_DIM, Points, ROUND_MAGIC};

    /// `exp(x)` lane-wise for `x <= 0`: the range reduction of [`super::exp_neg_impl`], its
    /// polynomial evaluated in another order (results differ by round-off).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn exp_neg(x: __m256d) -> __m256d {
        let set = _mm256_set1_pd;
        let xc = _mm256_max_pd(x, set(EXP_MIN_ARG));
        let t = _mm256_fmadd_pd(xc, set(LOG2E), set(ROUND_MAGIC));
        let k = _mm256_sub_pd(t, set(ROUND_MAGIC));
        let r = _mm256_fnmadd_pd(k, set(LN2_HI), xc);
        let r = _mm256_fnmadd_pd(k, set(LN2_LO), r);
        // The same degree-12 Taylor polynomial by Estrin's scheme instead of Horner's: 4
        // dependent multiply-adds instead of 12 (4.9 ns per kernel value with Horner).
        let c = |i: usize| set(INV_FACT[i]);
        let r2 = _mm256_mul_pd(r, r);
        let q = |i: usize| _mm256_fmadd_pd(c(i + 1), r, c(i));
        let (q0, q1, q2, q3, q4, q5) = (q(0), q(2), q(4), q(6), q(8), q(10));
        let r4 = _mm256_mul_pd(r2, r2);
        let s0 = _mm256_fmadd_pd(q1, r2, q0);
        let s1 = _mm256_fmadd_pd(q3, r2, q2);
        let s2 = _mm256_fmadd_pd(q5, r2, q4);
        let r8 = _mm256_mul_pd(r4, r4);
        let u0 = _mm256_fmadd_pd(s1, r4, s0);
        let u1 = _mm256_fmadd_pd(c(12), r4, s2);
        let p = _mm256_fmadd_pd(u1, r8, u0);
        let bits = _mm256_slli_epi64::<52>(_mm256_add_epi64(
            _mm256_castpd_si256(t),
            _mm256_set1_epi64x(1023),
        ));
        let v = _mm256_mul_pd(p, _mm256_castsi256_pd(bits));
        let under = _mm256_cmp_pd::<_CMP_LT_OQ>(x, set(EXP_MIN_ARG));
        _mm256_blendv_pd(v, _mm256_setzero_pd(), under)
    }

    /// Lane mask of the first `m` (<= 4) lanes, for `maskload`/`maskstore`.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn first_lanes(m: usize) -> __m256i {
        let l = |i: usize| if i < m { -1i64 } else { 0 };
        _mm256_setr_epi64x(l(0), l(1), l(2), l(3))
    }

    /// `sum_j k_j v[j]` (and `y[j] += vi k_j`) over `j < v.len()`, for `D` features.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn dot_d<const D: usize>(
        a: &[f64; MAX_DIM],
        cols: [&[f64]; D],
        sf2: f64,
        v: &[f64],
        mut axpy: Option<(f64, &mut [f64])>,
    ) -> f64 {
        let n = v.len();
        assert!(cols.iter().all(|c| c.len() == n));
        if let Some((_, y)) = &axpy {
            assert_eq!(y.len(), n);
        }
        let av: [__m256d; D] = std::array::from_fn(|d| _mm256_set1_pd(a[d]));
        let half = _mm256_set1_pd(-0.5);
        let all = first_lanes(4);
        let block = |j: usize, mask: __m256i| -> __m256d {
            let mut r2 = _mm256_setzero_pd();
            for d in 0..D {
                // SAFETY: lanes masked to j + l < n = cols[d].len().
                let c = unsafe { _mm256_maskload_pd(cols[d].as_ptr().add(j), mask) };
                let t = _mm256_sub_pd(c, av[d]);
                r2 = _mm256_fmadd_pd(t, t, r2);
            }
            exp_neg(_mm256_mul_pd(r2, half))
        };
        let vi_sf2 = axpy.as_ref().map(|(vi, _)| _mm256_set1_pd(vi * sf2));
        let mut step = |j: usize, mask: __m256i, acc: &mut __m256d| {
            let e = block(j, mask);
            // SAFETY: as above; masked-off lanes of vv are 0 and e is finite there.
            let vv = unsafe { _mm256_maskload_pd(v.as_ptr().add(j), mask) };
            *acc = _mm256_fmadd_pd(e, vv, *acc);
            if let (Some((_, y)), Some(w)) = (axpy.as_mut(), vi_sf2) {
                // SAFETY: y.len() = n (asserted), lanes masked to j + l < n.
                unsafe {
                    let p = y.as_mut_ptr().add(j);
                    let yv = _mm256_maskload_pd(p, mask);
                    _mm256_maskstore_pd(p, mask, _mm256_fmadd_pd(w, e, yv));
                }
            }
        };
        // Two blocks per iteration: two independent `exp` chains in flight.
        let (mut acc0, mut acc1) = (_mm256_setzero_pd(), _mm256_setzero_pd());
        let mut j = 0;
        while j + 8 <= n {
            step(j, all, &mut acc0);
            step(j + 4, all, &mut acc1);
            j += 8;
        }
        while j < n {
            step(j, first_lanes(n - j), &mut acc0);
            j += 4;
        }
        let acc = _mm256_add_pd(acc0, acc1);
        let lo = _mm256_castpd256_pd128(acc);
        let hi = _mm256_extractf128_pd::<1>(acc);
        let s2 = _mm_add_pd(lo, hi);
        sf2 * _mm_cvtsd_f64(_mm_add_sd(s2, _mm_unpackhi_pd(s2, s2)))
    }

    /// The sum for `pts.dim() <= 8` on a CPU with AVX2 and FMA but without AVX-512 (that
    /// one takes [`super::avx512`]); `None` otherwise.
    pub(super) fn kernel_dot(
        a: &[f64; MAX_DIM],
        pts: &Points,
        start: usize,
        sf2: f64,
        v: &[f64],
        axpy: Option<(f64, &mut [f64])>,
    ) -> Option<f64> {
        if super::simd_level() != super::SimdLevel::Avx2 {
            return None;
        }
        // SAFETY: `simd_level` checked at run time that the CPU has these features.
        super::by_dim!(dot_d, a, pts, start, sf2, v, axpy)
    }
}

/// `exp(x)` for one `x <= 0` with the same arithmetic as the vectorised loops.
pub fn exp_neg(x: f64) -> f64 {
    exp_neg_impl::<false>(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compensated_kernel_sum_is_exact_where_the_plain_one_cancels() {
        // Every point at the query: all kernel values are exactly sf2 = 1, so the sum is
        // that of v, whose exact value is the number of ones (1000). The +-1e16 pairs
        // swallow the ones in plain f64 sums (ulp(1e16) = 2).
        let n = 3000;
        let pts = Points::new(vec![vec![0.25; n], vec![-1.0; n]]);
        let mut a = [0.0; MAX_DIM];
        a[0] = 0.25;
        a[1] = -1.0;
        let v: Vec<f64> = (0..n)
            .map(|j| match j % 3 {
                0 => 1e16,
                1 => -1e16,
                _ => 1.0,
            })
            .collect();
        assert_eq!(kernel_dot_comp(&a, &pts, 0, 1.0, &v), 1000.0);
        let plain = kernel_dot(&a, &pts, 0, 1.0, &v);
        assert!(
            (plain - 1000.0).abs() > 1.0,
            "the plain sum cancels: {plain}"
        );
        // From an offset and over a ragged length (tiles and lanes not aligned).
        // Ones at j = 5, 8, ..., 2003.
        assert_eq!(kernel_dot_comp(&a, &pts, 5, 1.0, &v[5..2004]), 667.0);
    }

    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    #[test]
    fn exp_matches_std_within_two_ulp() {
        // 2 ulp: Taylor truncation < 0.8 ulp plus rounding of ~13 operations; the FMA build
        // rounds once per step, the baseline twice, both stay within 2 on this grid.
        let mut worst = [0u64; 2];
        let mut dispatched = vec![];
        let mut xs = vec![];
        let mut x = EXP_MIN_ARG;
        while x <= 0.0 {
            xs.push(x);
            x += 0.000_713_1;
        }
        xs.extend([
            0.0,
            -0.0,
            -1e-300,
            -1e-17,
            -0.5 * std::f64::consts::LN_2,
            EXP_MIN_ARG,
        ]);
        for &x in &xs {
            let e = x.exp();
            worst[0] = worst[0].max(ulps(exp_neg_impl::<false>(x), e));
            worst[1] = worst[1].max(ulps(exp_neg_impl::<true>(x), e));
            dispatched.push(x);
        }
        exp_neg_in_place(&mut dispatched);
        let worst_dispatched = xs
            .iter()
            .zip(&dispatched)
            .map(|(x, d)| ulps(*d, x.exp()))
            .max()
            .unwrap();
        assert!(
            worst[0] <= 2 && worst[1] <= 2 && worst_dispatched <= 2,
            "{worst:?} {worst_dispatched}"
        );
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(-800.0), 0.0);
        assert_eq!(exp_neg(f64::NEG_INFINITY), 0.0);
    }

    fn sample_points(n: usize, d: usize, seed: u64) -> Points {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        Points::new(
            (0..d)
                .map(|_| (0..n).map(|_| rng.random_range(-2.0..2.0)).collect())
                .collect(),
        )
    }

    #[test]
    fn kernel_loops_match_direct_formula() {
        let pts = sample_points(700, 3, 1);
        let sf2 = 1.7;
        let mut a = [0.0; MAX_DIM];
        pts.point(5, &mut a);
        let direct: Vec<f64> = (0..pts.n())
            .map(|j| {
                let r2: f64 = (0..3).map(|d| (pts.cols[d][j] - a[d]).powi(2)).sum();
                sf2 * (-0.5 * r2).exp()
            })
            .collect();
        let start = 3;
        let mut row = vec![0.0; pts.n() - start];
        kernel_row(&a, &pts, start, sf2, &mut row);
        for (j, (r, d)) in row.iter().zip(&direct[start..]).enumerate() {
            // exp's 2 ulp, plus the rounding of x = -r^2/2 (a few ulp of |x|), which exp
            // turns into a relative error of |x| times that.
            let x: f64 = -0.5
                * (0..3)
                    .map(|k| (pts.cols[k][start + j] - a[k]).powi(2))
                    .sum::<f64>();
            assert!(
                (r - d).abs() <= (2.0 + 4.0 * x.abs()) * f64::EPSILON * d.abs(),
                "{r} vs {d}"
            );
        }
        let v: Vec<f64> = (0..pts.n() - start)
            .map(|j| (j as f64 * 0.37).sin())
            .collect();
        let want: f64 = direct[start..].iter().zip(&v).map(|(k, v)| k * v).sum();
        let got = kernel_dot(&a, &pts, start, sf2, &v);
        // Sum of 697 terms of size <= 1.7: 1e-12 absolute is ~1000 ulp of the sum's scale.
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        let mut y = vec![1.0; v.len()];
        let got2 = kernel_dot_axpy(&a, &pts, start, sf2, &v, 2.0, &mut y);
        assert_eq!(got, got2);
        for (yj, k) in y.iter().zip(&direct[start..]) {
            assert!((yj - (1.0 + 2.0 * k)).abs() < 1e-14);
        }
        // The generic loops (CPUs without AVX2, more than 8 features) agree with the
        // dispatched ones (AVX-512 or AVX2) to round-off, on lengths that exercise every
        // tail of both.
        for len in [1, 3, 4, 5, 7, 8, 9, 15, 16, 17, 300] {
            let (vs, ys) = (&v[..len], &mut vec![1.0; len]);
            let fast = kernel_dot(&a, &pts, start, sf2, vs);
            let auto = kernel_dot_auto(&a, &pts, start, sf2, vs);
            assert!((fast - auto).abs() < 1e-13, "len {len}: {fast} vs {auto}");
            let fast2 = kernel_dot_axpy(&a, &pts, start, sf2, vs, 0.5, ys);
            let mut y_auto = vec![1.0; len];
            kernel_dot_axpy_auto(&a, &pts, start, sf2, vs, 0.5, &mut y_auto);
            assert_eq!(fast, fast2);
            for (p, q) in ys.iter().zip(&y_auto) {
                assert!((p - q).abs() < 1e-15, "len {len}: {p} vs {q}");
            }
        }
        let b: Vec<f64> = (0..37).map(|i| i as f64).collect();
        assert_eq!(dot(&b, &b), (0..37).map(|i| (i * i) as f64).sum::<f64>());
    }

    #[test]
    fn hyperparameter_coordinates_round_trip() {
        let h = Hyperparameters {
            length_scales: vec![0.5, 2.0],
            signal_std: 1.3,
            noise_std: 0.1,
        };
        let t = h.to_theta(1e-6);
        let back = Hyperparameters::from_theta(&t, 1e-6);
        for (a, b) in h.length_scales.iter().zip(&back.length_scales) {
            assert!((a - b).abs() < 1e-14);
        }
        assert!((back.signal_std - 1.3).abs() < 1e-14 && (back.noise_std - 0.1).abs() < 1e-14);
        let o = h.to_original_units(&[2.0, 3.0], 4.0);
        assert_eq!(o.length_scales, vec![1.0, 6.0]);
        assert_eq!(o.from_original_units(&[2.0, 3.0], 4.0), h);
    }
}
