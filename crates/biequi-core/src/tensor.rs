//! Dense float32 kernels in one place: matrix products (faer), norms, activations, fast sin/cos.
//!
//! Layout conventions: a scalar feature set is row-major `(N, C)`. A vector feature set is stored
//! **component-major per point**, `(N, 3, C)` row-major (row `3n + k` holds component k of all C
//! channels of point n), so a VN-linear map `V ↦ W·V` is one GEMM `(3N, C_in) · Wᵀ`. MODEL.md and the
//! golden files use `(N, C, 3)`; [`vectors_to_nc3`] converts.
//!
//! Determinism: products are split into fixed row chunks of [`ROW_CHUNK`] rows, each computed
//! sequentially by faer; chunks run in parallel. The split never depends on the thread count, so results
//! are bitwise identical for any number of threads.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Rows per independently computed GEMM chunk.
pub const ROW_CHUNK: usize = 128;

/// Every row of the row-major `(N, dim)` set `f` scaled to unit length (a zero row stays zero).
pub fn unit_rows(f: &[f32], dim: usize) -> Vec<f32> {
    f.chunks_exact(dim.max(1))
        .flat_map(|row| {
            let n = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
            row.iter().map(move |v| v / n)
        })
        .collect()
}

/// `dst (m×n) = a (m×k) · b` for `b` any faer view of shape (k×n), sequential.
pub fn gemm_seq(dst: &mut [f32], a: &[f32], m: usize, k: usize, b: MatRef<'_, f32>, accumulate: bool) {
    let n = b.ncols();
    debug_assert_eq!(dst.len(), m * n);
    debug_assert_eq!(a.len(), m * k);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst.fill(0.0);
        }
        return;
    }
    let lhs = MatRef::from_row_major_slice(a, m, k);
    let out = MatMut::from_row_major_slice_mut(dst, m, n);
    let acc = if accumulate { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(out, acc, lhs, b, 1.0f32, Par::Seq);
}

fn gemm_par(a: &[f32], m: usize, k: usize, b: MatRef<'_, f32>) -> Vec<f32> {
    let n = b.ncols();
    let mut out = vec![0.0f32; m * n];
    if m * n == 0 {
        return out;
    }
    if m <= ROW_CHUNK {
        gemm_seq(&mut out, a, m, k, b, false);
    } else {
        out.par_chunks_mut(ROW_CHUNK * n).enumerate().for_each(|(ci, o)| {
            let r0 = ci * ROW_CHUNK;
            let rows = o.len() / n;
            gemm_seq(o, &a[r0 * k..(r0 + rows) * k], rows, k, b, false);
        });
    }
    out
}

/// `x (m×k) · wᵀ` with `w` row-major `(n×k)` (the PyTorch `Linear` convention). Returns `(m×n)`.
pub fn matmul_nt(x: &[f32], m: usize, k: usize, w: &[f32], n: usize) -> Vec<f32> {
    debug_assert_eq!(w.len(), n * k);
    gemm_par(x, m, k, MatRef::from_row_major_slice(w, n, k).transpose())
}

/// `a (m×k) · b (k×n)`, both row-major. Returns `(m×n)`.
pub fn matmul_nn(a: &[f32], m: usize, k: usize, b: &[f32], n: usize) -> Vec<f32> {
    debug_assert_eq!(b.len(), k * n);
    gemm_par(a, m, k, MatRef::from_row_major_slice(b, k, n))
}

/// Naive triple loop `a (m×k) · b (k×n)` in f64 accumulation: the test oracle.
pub fn matmul_naive(a: &[f32], m: usize, k: usize, b: &[f32], n: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; m * n];
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0f64;
            for l in 0..k {
                s += a[i * k + l] as f64 * b[l * n + j] as f64;
            }
            out[i * n + j] = s as f32;
        }
    }
    out
}

/// Whether the AVX2 + FMA builds of hot kernels may run (runtime detection; the build targets baseline
/// x86-64). Kernels are written once as an `#[inline(always)]` body with a baseline and an
/// `#[target_feature(enable = "avx2,fma")]` entry point. Results are bitwise those of the baseline path:
/// the same operations in the same order (Rust never contracts `a * b + c` into an FMA, and LLVM does
/// not reorder float reductions), only wider vectors. [`set_scalar_only`] forces the baseline path (the
/// reference the tests compare against).
#[inline]
pub fn use_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !SCALAR_ONLY.load(std::sync::atomic::Ordering::Relaxed)
            && std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

static SCALAR_ONLY: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Force (or stop forcing) the baseline code paths of [`use_avx2`] kernels, process-wide. For tests and benchmarks.
pub fn set_scalar_only(on: bool) {
    SCALAR_ONLY.store(on, std::sync::atomic::Ordering::Relaxed);
}

/// Add a bias row to every row.
pub fn add_bias(x: &mut [f32], b: &[f32]) {
    for row in x.chunks_exact_mut(b.len()) {
        for (v, bb) in row.iter_mut().zip(b) {
            *v += *bb;
        }
    }
}

/// `leaky(x) = max(x, 0.1·x)`.
#[inline]
pub fn leaky(x: f32) -> f32 {
    x.max(0.1 * x)
}

/// Logistic sigmoid.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp_f32(-x))
}

/// `eˣ` in float32 without a libm call: branch-free range reduction `x = n·ln2 + r` and a degree-7
/// polynomial, so loops over slices vectorise. Relative error < 2e-7 (≈ 2 ulp) on [−87, 88]; inputs
/// are clamped to that range (so −∞ gives ~1.6e-38, not 0; NaN gives a finite value: the network never
/// produces NaN from finite weights and inputs, which the loaders and `Registrar` check).
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5·2^23: adding it rounds to an integer held in the low bits
    #[allow(clippy::manual_clamp)] // not `clamp`: that keeps NaN, this maps it to −87 (see above)
    let xc = x.max(-87.0).min(88.0);
    let t = xc * std::f32::consts::LOG2_E + MAGIC;
    let n = t - MAGIC;
    // n as an integer straight from the bit pattern (no float→int conversion, so the loop vectorises)
    let ni = t.to_bits().wrapping_sub(MAGIC.to_bits());
    #[allow(clippy::excessive_precision)] // 0.693359375 = 355/512 exactly, so n·C1 is exact
    let r = (xc - n * 0.693_359_375) + n * 2.121_944_4e-4; // Cephes split of ln 2
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    let scale = f32::from_bits(ni.wrapping_add(127) << 23);
    p * scale
}

/// `eˣ` in float64 for `x ≤ 0` without a libm call, branch-free like [`exp_f32`] so loops vectorise:
/// `x = k·ln2 + r`, `|r| ≤ ln2/2`, Taylor series to degree 13 (truncation < 5e-18). Relative error
/// ≤ 2 ulp; 0 below −708, where eˣ is subnormal (< 3.4e-308); NaN stays NaN.
#[inline(always)]
pub fn exp_nonpositive_f64(x: f64) -> f64 {
    let t = x * std::f64::consts::LOG2_E + ROUND_MAGIC_F64;
    let k = t - ROUND_MAGIC_F64;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = INV_FACTORIALS[13];
    for c in INV_FACTORIALS[..13].iter().rev() {
        p = p * r + c;
    }
    let ki = t.to_bits().wrapping_sub(ROUND_MAGIC_F64.to_bits());
    let scale = f64::from_bits(ki.wrapping_add(1023) << 52);
    if x < -708.0 {
        0.0
    } else {
        p * scale
    }
}

/// `ln s` in float64 for positive normal `s` without a libm call, branch-free so loops vectorise:
/// `s = m·2ᵉ` with `m ∈ [√½, √2)`, `ln m = 2·atanh((m−1)/(m+1))` by its odd series to degree 21
/// (truncation < 1e-18). Relative error ≤ 2 ulp. Zero, negative, subnormal and non-finite inputs give
/// meaningless finite values: callers select those out.
#[inline(always)]
pub fn ln_positive_f64(s: f64) -> f64 {
    let bits = s.to_bits();
    // e = ⌊log₂(s/√½)⌋ from the bit pattern; m = s·2⁻ᵉ
    let e = (bits.wrapping_sub(std::f64::consts::FRAC_1_SQRT_2.to_bits()) as i64) >> 52;
    let m = f64::from_bits(bits.wrapping_sub((e as u64) << 52));
    let ef = f64::from_bits(ROUND_MAGIC_F64.to_bits().wrapping_add(e as u64)) - ROUND_MAGIC_F64; // e as f64, vectorisable
    let f = (m - 1.0) / (m + 1.0);
    let f2 = f * f;
    let mut p = INV_ODD[10];
    for c in INV_ODD[..10].iter().rev() {
        p = p * f2 + c;
    }
    let ln_m = 2.0 * f * p;
    ef * LN2_HI + (ef * LN2_LO + ln_m)
}

/// 1.5·2^52: adding it to an f64 of magnitude < 2^51 rounds it to an integer held in the low mantissa bits.
const ROUND_MAGIC_F64: f64 = 6_755_399_441_055_744.0;
/// fdlibm's split of ln 2: `k·LN2_HI` is exact for |k| < 2^11.
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// `1/n!` for `n ≤ 13`: the Taylor coefficients of [`exp_nonpositive_f64`].
const INV_FACTORIALS: [f64; 14] = {
    let (mut c, mut fact, mut n) = ([1.0f64; 14], 1.0f64, 1);
    while n < 14 {
        fact *= n as f64;
        c[n] = 1.0 / fact;
        n += 1;
    }
    c
};

/// `1/(2k+1)` for `k ≤ 10`: the atanh series coefficients of [`ln_positive_f64`].
const INV_ODD: [f64; 11] = {
    let (mut c, mut k) = ([1.0f64; 11], 0);
    while k < 11 {
        c[k] = 1.0 / (2 * k + 1) as f64;
        k += 1;
    }
    c
};

/// `x ← σ(x + b)` over rows of width `b.len()`.
#[inline]
pub fn sigmoid_bias_rows(x: &mut [f32], b: &[f32]) {
    for row in x.chunks_exact_mut(b.len()) {
        for (v, &bb) in row.iter_mut().zip(b) {
            *v = 1.0 / (1.0 + exp_f32(-(*v + bb)));
        }
    }
}

/// LayerNorm of one row in place (ε = 1e-5, biased variance), statistics accumulated in f64.
pub fn layer_norm_row(x: &mut [f32], w: &[f32], b: &[f32]) {
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let inv = 1.0 / (var + 1e-5).sqrt();
    for ((v, &ww), &bb) in x.iter_mut().zip(w).zip(b) {
        *v = ((*v as f64 - mean) * inv) as f32 * ww + bb;
    }
}

/// LayerNorm over the last axis of a `(N, C)` matrix.
pub fn layer_norm(x: &mut [f32], c: usize, w: &[f32], b: &[f32]) {
    x.par_chunks_mut(c).for_each(|row| layer_norm_row(row, w, b));
}

/// VNRMS of one point's vectors `(3, C)` in place: `γ_c V_c / sqrt(mean_c ‖V_c‖² + 1e-6)`.
pub fn vn_rms_point(v: &mut [f32], c: usize, gamma: &[f32]) {
    let mut ss = 0.0f64;
    for &x in v.iter() {
        ss += (x as f64) * (x as f64);
    }
    let inv = (1.0 / (ss / c as f64 + 1e-6).sqrt()) as f32;
    for k in 0..3 {
        for (x, &g) in v[k * c..(k + 1) * c].iter_mut().zip(gamma) {
            *x = g * (*x * inv);
        }
    }
}

/// VNRMS over all points of a `(N, 3, C)` set.
pub fn vn_rms(v: &mut [f32], c: usize, gamma: &[f32]) {
    v.par_chunks_mut(3 * c).for_each(|p| vn_rms_point(p, c, gamma));
}

/// Per-channel `‖v‖ₑ = sqrt(Σ v² + 1e-8)` of one point's `(3, C)` vectors into `out (C)`.
#[inline]
pub fn vn_norms_point(v: &[f32], c: usize, out: &mut [f32]) {
    let (x, rest) = v[..3 * c].split_at(c);
    let (y, z) = rest.split_at(c);
    for (((o, &a), &b), &d) in out[..c].iter_mut().zip(x).zip(y).zip(z) {
        *o = (a * a + b * b + d * d + 1e-8).sqrt();
    }
}

/// Convert `(N, 3, C)` to the MODEL.md layout `(N, C, 3)`.
pub fn vectors_to_nc3(v: &[f32], c: usize) -> Vec<f32> {
    let n = if c == 0 { 0 } else { v.len() / (3 * c) };
    let mut out = vec![0.0f32; v.len()];
    for p in 0..n {
        for k in 0..3 {
            for ch in 0..c {
                out[p * 3 * c + ch * 3 + k] = v[p * 3 * c + k * c + ch];
            }
        }
    }
    out
}

/// Convert `(N, C, 3)` to the internal layout `(N, 3, C)`.
pub fn vectors_from_nc3(v: &[f32], c: usize) -> Vec<f32> {
    let n = if c == 0 { 0 } else { v.len() / (3 * c) };
    let mut out = vec![0.0f32; v.len()];
    for p in 0..n {
        for k in 0..3 {
            for ch in 0..c {
                out[p * 3 * c + k * c + ch] = v[p * 3 * c + ch * 3 + k];
            }
        }
    }
    out
}

/// Softmax of one row in place (max-subtracted, sum in f32 sequentially).
pub fn softmax_row(x: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if use_avx2() {
        // SAFETY: the CPU supports AVX2 and FMA (`use_avx2` checked it at runtime).
        return unsafe { softmax_row_avx2(x) };
    }
    softmax_row_body(x)
}

/// [`softmax_row`] with 8-wide exponentials; bitwise the baseline (no FMA contraction, same order).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn softmax_row_avx2(x: &mut [f32]) {
    softmax_row_body(x)
}

#[inline(always)]
fn softmax_row_body(x: &mut [f32]) {
    let m = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for v in x.iter_mut() {
        *v = exp_f32(*v - m);
    }
    let s: f32 = x.iter().sum();
    let inv = 1.0 / s;
    for v in x.iter_mut() {
        *v *= inv;
    }
}

/// Dot product with 8 independent accumulators (vectorisable, fixed order).
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let n8 = a.len() / 8 * 8;
    for (ca, cb) in a[..n8].chunks_exact(8).zip(b[..n8].chunks_exact(8)) {
        for l in 0..8 {
            acc[l] += ca[l] * cb[l];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for i in n8..a.len() {
        s += a[i] * b[i];
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::SplitMix64;

    fn rand_vec(n: usize, seed: u64) -> Vec<f32> {
        let mut r = SplitMix64::new(seed);
        (0..n).map(|_| r.uniform() as f32 * 2.0 - 1.0).collect()
    }

    /// Worst absolute difference, printed on failure.
    pub fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let (mut worst, mut at) = (0.0f32, 0);
        for i in 0..a.len() {
            let d = (a[i] - b[i]).abs();
            if d > worst || d.is_nan() {
                worst = d;
                at = i;
            }
        }
        assert!(
            worst <= tol,
            "{what}: worst |diff| {worst} at {at}: {} vs {}",
            a[at],
            b[at]
        );
    }

    #[test]
    fn gemm_matches_naive_and_is_chunk_exact() {
        for &(m, k, n) in &[(1, 1, 1), (7, 5, 3), (300, 33, 17), (513, 64, 130)] {
            let a = rand_vec(m * k, 1);
            let b = rand_vec(k * n, 2);
            let fast = matmul_nn(&a, m, k, &b, n);
            assert_close(&fast, &matmul_naive(&a, m, k, &b, n), 1e-4, "matmul_nn");
            // transposed variant
            let mut bt = vec![0.0; k * n];
            for i in 0..k {
                for j in 0..n {
                    bt[j * k + i] = b[i * n + j];
                }
            }
            assert_close(&matmul_nt(&a, m, k, &bt, n), &fast, 1e-5, "matmul_nt");
            // thread count independence: bitwise equal on a 1-thread pool
            let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
            let one = pool.install(|| matmul_nn(&a, m, k, &b, n));
            assert_eq!(one, fast);
        }
    }

    #[test]
    fn exp_is_accurate() {
        let mut worst = 0.0f64;
        for i in 0..400_000 {
            let x = -87.0 + i as f32 * (175.0 / 400_000.0);
            let e = (x as f64).exp();
            worst = worst.max(((exp_f32(x) as f64) - e).abs() / e);
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        let v: Vec<f32> = (0..1 << 20).map(|i| (i % 2000) as f32 * 0.01 - 10.0).collect();
        let t = std::time::Instant::now();
        let mut o = v.clone();
        for x in o.iter_mut() {
            *x = exp_f32(*x);
        }
        let s = o[12345];
        eprintln!(
            "exp_f32: {:.2} ns/value ({s})",
            t.elapsed().as_nanos() as f64 / v.len() as f64
        );
        assert!(exp_f32(f32::NEG_INFINITY) >= 0.0 && exp_f32(f32::INFINITY).is_finite());
        assert!((sigmoid(0.0) - 0.5).abs() < 1e-7 && sigmoid(-200.0) >= 0.0 && sigmoid(200.0) <= 1.0);
    }

    /// The float64 exp and ln agree with libm to a few ulp over their whole domain, edges included.
    #[test]
    fn exp_and_ln_f64_are_accurate() {
        let mut r = SplitMix64::new(5);
        let (mut worst_exp, mut worst_ln) = (0.0f64, 0.0f64);
        for i in 0..400_000 {
            let x = if i % 2 == 0 {
                -708.0 * r.uniform()
            } else {
                -2.0 * r.uniform()
            };
            let e = x.exp();
            worst_exp = worst_exp.max((exp_nonpositive_f64(x) - e).abs() / e);
            // s spans every binade from 1e-300 to 1e300, and the neighbourhood of 1
            let s = if i % 2 == 0 {
                10f64.powf(600.0 * r.uniform() - 300.0)
            } else {
                0.5 + r.uniform()
            };
            let l = s.ln();
            worst_ln = worst_ln.max((ln_positive_f64(s) - l).abs() / l.abs().max(f64::MIN_POSITIVE));
        }
        assert!(worst_exp < 5e-16, "exp: worst relative error {worst_exp:e}");
        assert!(worst_ln < 5e-16, "ln: worst relative error {worst_ln:e}");
        assert_eq!(exp_nonpositive_f64(0.0), 1.0);
        assert_eq!(exp_nonpositive_f64(f64::NEG_INFINITY), 0.0);
        assert!(exp_nonpositive_f64(f64::NAN).is_nan());
        assert_eq!(ln_positive_f64(1.0), 0.0);
        for s in [
            f64::MIN_POSITIVE,
            f64::MAX,
            std::f64::consts::SQRT_2,
            std::f64::consts::FRAC_1_SQRT_2,
        ] {
            assert!(
                (ln_positive_f64(s) - s.ln()).abs() <= 4.0 * f64::EPSILON * s.ln().abs(),
                "ln {s}"
            );
        }
    }

    #[test]
    fn softmax_row_dispatch_is_bitwise_the_baseline() {
        for (len, seed) in [(1, 1), (7, 2), (170, 3), (1343, 4)] {
            let row: Vec<f32> = rand_vec(len, seed).iter().map(|v| 30.0 * v).collect();
            let (mut a, mut b) = (row.clone(), row);
            softmax_row(&mut a);
            softmax_row_body(&mut b);
            assert_eq!(
                a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn layout_roundtrip_and_norms() {
        let v = rand_vec(5 * 3 * 4, 3);
        assert_eq!(vectors_from_nc3(&vectors_to_nc3(&v, 4), 4), v);
        let mut g = v.clone();
        vn_rms(&mut g, 4, &[1.0; 4]);
        for p in g.chunks(12) {
            let ms: f32 = p.iter().map(|x| x * x).sum::<f32>() / 4.0;
            assert!((ms - 1.0).abs() < 1e-4);
        }
        let mut row = vec![1.0, 2.0, 3.0, 4.0];
        layer_norm_row(&mut row, &[1.0; 4], &[0.0; 4]);
        assert!(row.iter().sum::<f32>().abs() < 1e-5);
        let mut s = vec![1.0, 2.0, 3.0];
        softmax_row(&mut s);
        assert!((s.iter().sum::<f32>() - 1.0).abs() < 1e-6 && s[2] > s[1]);
    }
}
