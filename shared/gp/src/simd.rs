//! The hot inner loops, compiled twice: once for the baseline x86-64 target and once
//! with AVX2 + FMA, chosen at run time. Each loop body is written once, generic over
//! how a multiply-add is done ([`Fused`] on FMA hardware, [`Separate`] elsewhere), and
//! inlined into both versions, so the compiler vectorises it for the wider registers.
//! On this machine the AVX2 versions are what makes an update at m = 200 fit its
//! budget; results differ from the baseline only in rounding.
//!
//! Also here: `exp` for non-positive arguments in plain arithmetic (Cody–Waite range
//! reduction and a degree-13 Taylor polynomial, ≤ 2 ulp), because libm's `exp` is a
//! call per element and blocks vectorising the kernel-vector loop.

/// How a loop body computes a·b + c.
pub(crate) trait MulAdd {
    fn mul_add(a: f64, b: f64, c: f64) -> f64;
}

/// One rounding, one instruction (requires the `fma` target feature to be fast).
pub(crate) struct Fused;
/// Two roundings; what the baseline target can do.
pub(crate) struct Separate;

impl MulAdd for Fused {
    #[inline(always)]
    fn mul_add(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }
}

impl MulAdd for Separate {
    #[inline(always)]
    fn mul_add(a: f64, b: f64, c: f64) -> f64 {
        a * b + c
    }
}

/// Four f64 lanes, for the loops whose shape the auto-vectoriser gets wrong (it packs
/// the blocked kernels of `sym.rs` across columns instead of rows, with shuffles).
/// [`Separate`] is plain arrays; [`Fused`] is one AVX2 register.
pub(crate) trait Lanes: MulAdd {
    type V: Copy;
    fn load(s: &[f64; 4]) -> Self::V;
    fn store(v: Self::V, s: &mut [f64; 4]);
    fn splat(x: f64) -> Self::V;
    /// a·b + c lane by lane.
    fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    fn mul(a: Self::V, b: Self::V) -> Self::V;
    /// (v₀ + v₂) + (v₁ + v₃).
    fn sum(v: Self::V) -> f64;
}

/// [`Lanes`] as a plain 4-array, multiply-adds as `$t` does them.
macro_rules! array_lanes {
    ($t:ty) => {
        impl Lanes for $t {
            type V = [f64; 4];
            #[inline(always)]
            fn load(s: &[f64; 4]) -> [f64; 4] {
                *s
            }
            #[inline(always)]
            fn store(v: [f64; 4], s: &mut [f64; 4]) {
                *s = v;
            }
            #[inline(always)]
            fn splat(x: f64) -> [f64; 4] {
                [x; 4]
            }
            #[inline(always)]
            fn fma(a: [f64; 4], b: [f64; 4], c: [f64; 4]) -> [f64; 4] {
                std::array::from_fn(|t| <$t as MulAdd>::mul_add(a[t], b[t], c[t]))
            }
            #[inline(always)]
            fn mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
                std::array::from_fn(|t| a[t] * b[t])
            }
            #[inline(always)]
            fn sum(v: [f64; 4]) -> f64 {
                (v[0] + v[2]) + (v[1] + v[3])
            }
        }
    };
}

array_lanes!(Separate);
#[cfg(not(target_arch = "x86_64"))]
array_lanes!(Fused);

// `Fused` is used as a type argument only by the `wide` functions that `dispatch!`
// defines, which run only after `has_avx2_fma()` said yes: that is what makes the
// intrinsics below sound to call.
#[cfg(target_arch = "x86_64")]
impl Lanes for Fused {
    type V = std::arch::x86_64::__m256d;
    #[inline(always)]
    fn load(s: &[f64; 4]) -> Self::V {
        // SAFETY: AVX is available (see above); `s` holds 4 readable f64 (unaligned load).
        unsafe { std::arch::x86_64::_mm256_loadu_pd(s.as_ptr()) }
    }
    #[inline(always)]
    fn store(v: Self::V, s: &mut [f64; 4]) {
        // SAFETY: as in `load`, with 4 writable f64.
        unsafe { std::arch::x86_64::_mm256_storeu_pd(s.as_mut_ptr(), v) }
    }
    #[inline(always)]
    fn splat(x: f64) -> Self::V {
        // SAFETY: AVX is available (see above).
        unsafe { std::arch::x86_64::_mm256_set1_pd(x) }
    }
    #[inline(always)]
    fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        // SAFETY: FMA is available (see above).
        unsafe { std::arch::x86_64::_mm256_fmadd_pd(a, b, c) }
    }
    #[inline(always)]
    fn mul(a: Self::V, b: Self::V) -> Self::V {
        // SAFETY: AVX is available (see above).
        unsafe { std::arch::x86_64::_mm256_mul_pd(a, b) }
    }
    #[inline(always)]
    fn sum(v: Self::V) -> f64 {
        let mut lanes = [0.0; 4];
        Self::store(v, &mut lanes);
        (lanes[0] + lanes[2]) + (lanes[1] + lanes[3])
    }
}

/// Whether the AVX2 + FMA versions can run (the check is cached by std).
#[inline]
pub(crate) fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Define `$name(args) -> ret` that runs `$body::<Fused>` compiled with AVX2 + FMA when
/// the CPU has them and `$body::<Separate>` otherwise.
macro_rules! dispatch {
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),*) -> $ret:ty = $body:ident) => {
        $(#[$doc])*
        #[inline]
        $vis fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn wide($($arg: $ty),*) -> $ret {
                    $body::<$crate::simd::Fused>($($arg),*)
                }
                if $crate::simd::has_avx2_fma() {
                    // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                    return unsafe { wide($($arg),*) };
                }
            }
            $body::<$crate::simd::Separate>($($arg),*)
        }
    };
}
pub(crate) use dispatch;

/// e^x for x ≤ 0 (arguments below −708 give e^−708 ≈ 3e−308 instead of a subnormal).
#[inline(always)]
pub(crate) fn exp_nonpositive<F: MulAdd>(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // ln 2 split so that k·LN2_HI is exact for |k| < 2¹¹ (the fdlibm constants).
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // 1.5·2⁵², added to round to the nearest integer in the low mantissa bits.
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    let x = x.clamp(-708.0, 0.0);
    let t = F::mul_add(x, LOG2E, SHIFTER);
    let k = t - SHIFTER;
    let r = F::mul_add(-k, LN2_LO, F::mul_add(-k, LN2_HI, x));
    // e^r on |r| ≤ ln2/2 by Taylor's series to degree 13 (truncation < 4e−18).
    let mut p = 1.0 / 6_227_020_800.0;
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
        p = F::mul_add(p, r, c);
    }
    // 2^k: k sits in the low bits of t; add the exponent bias and shift into place.
    let two_k = f64::from_bits(t.to_bits().wrapping_add(1023) << 52);
    p * two_k
}

/// Sum of two 4-lane accumulators, lane-wise first (keeps them one vector register each).
#[inline(always)]
fn reduce(lo: [f64; 4], hi: [f64; 4]) -> f64 {
    let v: [f64; 4] = std::array::from_fn(|t| lo[t] + hi[t]);
    (v[0] + v[2]) + (v[1] + v[3])
}

#[inline(always)]
fn dot_body<F: MulAdd>(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let split = n - n % 8;
    let (mut lo, mut hi) = ([0.0; 4], [0.0; 4]);
    for (ca, cb) in a[..split].chunks_exact(8).zip(b[..split].chunks_exact(8)) {
        for t in 0..4 {
            lo[t] = F::mul_add(ca[t], cb[t], lo[t]);
            hi[t] = F::mul_add(ca[t + 4], cb[t + 4], hi[t]);
        }
    }
    // The remainder goes to separate accumulators too: no dependency chain.
    let mut rest = [0.0; 8];
    for ((x, y), r) in a[split..].iter().zip(&b[split..]).zip(rest.iter_mut()) {
        *r = x * y;
    }
    reduce(lo, hi)
        + reduce(
            [rest[0], rest[1], rest[2], rest[3]],
            [rest[4], rest[5], rest[6], rest[7]],
        )
}

dispatch! {
    /// a·b with eight independent accumulators.
    pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 = dot_body
}

/// y ← y + s·a, returning a·x, in one pass.
#[inline(always)]
pub(crate) fn axpy_dot<F: MulAdd>(a: &[f64], s: f64, y: &mut [f64], x: &[f64]) -> f64 {
    let n = a.len();
    let (y, x) = (&mut y[..n], &x[..n]);
    let split = n - n % 8;
    let (mut lo, mut hi) = ([0.0; 4], [0.0; 4]);
    for ((ca, cy), cx) in a[..split]
        .chunks_exact(8)
        .zip(y[..split].chunks_exact_mut(8))
        .zip(x[..split].chunks_exact(8))
    {
        for t in 0..4 {
            cy[t] = F::mul_add(s, ca[t], cy[t]);
            cy[t + 4] = F::mul_add(s, ca[t + 4], cy[t + 4]);
            lo[t] = F::mul_add(ca[t], cx[t], lo[t]);
            hi[t] = F::mul_add(ca[t + 4], cx[t + 4], hi[t]);
        }
    }
    let mut rest = [0.0; 8];
    for (i, r) in (split..n).zip(rest.iter_mut()) {
        y[i] = F::mul_add(s, a[i], y[i]);
        *r = a[i] * x[i];
    }
    reduce(lo, hi)
        + reduce(
            [rest[0], rest[1], rest[2], rest[3]],
            [rest[4], rest[5], rest[6], rest[7]],
        )
}

/// Body of [`dot`] for use inside other dispatched loops.
#[inline(always)]
pub(crate) fn dot_inline<F: MulAdd>(a: &[f64], b: &[f64]) -> f64 {
    dot_body::<F>(a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_accurate_to_two_ulp_on_both_paths() {
        let mut worst: f64 = 0.0;
        for i in 0..200_000 {
            let x = -(i as f64) * 3.5e-3 - 1e-9 * (i % 7) as f64;
            let want = x.exp();
            for got in [exp_nonpositive::<Separate>(x), exp_nonpositive::<Fused>(x)] {
                worst = worst.max(((got - want) / want).abs());
            }
        }
        assert!(worst < 4.5e-16, "worst relative error {worst:e}");
        assert_eq!(exp_nonpositive::<Separate>(0.0), 1.0);
        assert!(exp_nonpositive::<Separate>(-1e6) < 1e-300);
    }

    #[test]
    fn dot_matches_a_plain_sum() {
        let a: Vec<f64> = (0..37).map(|i| (i as f64 * 0.3).sin()).collect();
        let b: Vec<f64> = (0..37).map(|i| (i as f64 * 0.7).cos()).collect();
        let want: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - want).abs() < 1e-13);
    }
}
