//! Coarse matching (§6), fine features and log-domain Sinkhorn with dustbin, mutual top-k (§8).

use rayon::prelude::*;

use crate::config::ModelConfig;
use crate::error::WeightsError;
use crate::layers::{Feats, Linear};
use crate::tensor::{dot, exp_nonpositive_f64, ln_positive_f64, matmul_nt, use_avx2};
use crate::weights::{Init, Vb};

/// A superpoint pair from coarse matching.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoarseMatch {
    /// Position within the reference superpoints (level L−1).
    pub ref_idx: usize,
    /// Position within the source superpoints.
    pub src_idx: usize,
    /// Dual-normalised score.
    pub score: f32,
}

/// §6: the `k` best pairs of the dual-normalised similarity, by score descending, ties by flat index.
pub fn coarse_matching(fx: &[f32], fy: &[f32], nx: usize, ny: usize, d: usize, k: usize) -> Vec<CoarseMatch> {
    let mut s = matmul_nt(fx, nx, d, fy, ny); // (nx, ny) dot products
    for v in s.iter_mut() {
        *v = (2.0 * *v - 2.0).exp();
    }
    let row: Vec<f32> = s
        .par_chunks(ny)
        .map(|r| r.iter().map(|&v| v as f64).sum::<f64>() as f32)
        .collect();
    let mut col = vec![0.0f64; ny];
    for r in s.chunks_exact(ny) {
        for (c, v) in col.iter_mut().zip(r) {
            *c += *v as f64;
        }
    }
    let col: Vec<f32> = col.into_iter().map(|v| v as f32).collect();
    for (i, r) in s.chunks_exact_mut(ny).enumerate() {
        for (j, v) in r.iter_mut().enumerate() {
            *v = (*v / row[i]) * (*v / col[j]);
        }
    }
    let k = k.min(nx * ny);
    let mut order: Vec<u32> = (0..(nx * ny) as u32).collect();
    let cmp = |a: &u32, b: &u32| s[*b as usize].total_cmp(&s[*a as usize]).then(a.cmp(b));
    if k > 0 && k < order.len() {
        order.select_nth_unstable_by(k - 1, cmp);
        order.truncate(k);
    }
    order.sort_by(cmp);
    order.truncate(k);
    order
        .into_iter()
        .map(|f| CoarseMatch {
            ref_idx: f as usize / ny,
            src_idx: f as usize % ny,
            score: s[f as usize],
        })
        .collect()
}

/// Fine head: `fine.gram` and `fine.dustbin`.
#[derive(Debug, Clone)]
pub struct FineHead {
    /// `fine.gram`: Linear (C_v^dense)² → gram_dim.
    pub gram: Linear,
    /// `fine.dustbin` α.
    pub dustbin: f32,
}

impl FineHead {
    /// Weights under `fine`.
    pub fn new(vb: Vb<'_>, cfg: &ModelConfig) -> Result<Self, WeightsError> {
        let cv = cfg.vector_dims[cfg.dense_level];
        Ok(Self {
            gram: Linear::new(vb.pp("gram"), cv * cv, cfg.gram_dim, true)?,
            dustbin: vb.get(&[1], "dustbin", Init::Around(1.0, 0.0))?[0],
        })
    }

    /// Dense invariant features `f_p = [U_p, S'_p]` → `(N, d_f)`.
    pub fn features(&self, dense: &Feats) -> Vec<f32> {
        let (n, cv, cs) = (dense.n, dense.cv, dense.cs);
        let mut g = vec![0.0f32; n * cv * cv];
        for p in 0..n {
            let v = &dense.v[p * 3 * cv..(p + 1) * 3 * cv];
            let gp = &mut g[p * cv * cv..(p + 1) * cv * cv];
            for a in 0..cv {
                for b in 0..cv {
                    gp[a * cv + b] = v[a] * v[b] + v[cv + a] * v[cv + b] + v[2 * cv + a] * v[2 * cv + b];
                }
            }
        }
        let u = self.gram.forward(&g, n);
        let du = self.gram.d_out;
        let df = du + cs;
        let mut f = vec![0.0f32; n * df];
        for p in 0..n {
            f[p * df..p * df + du].copy_from_slice(&u[p * du..(p + 1) * du]);
            f[p * df + du..(p + 1) * df].copy_from_slice(&dense.s[p * cs..(p + 1) * cs]);
        }
        f
    }
}

fn lse(vals: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = vals.clone().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + vals.map(|v| (v - m).exp()).sum::<f64>().ln()
}

/// The padded problem of §8 shared by [`sinkhorn`] and its oracle: scores with the dustbin row and
/// column (float64, `(m+1) × (n+1)`), the log marginals and `norm = −ln(m+n)`.
struct Transport {
    zz: Vec<f64>,
    log_mu: Vec<f64>,
    log_nu: Vec<f64>,
    norm: f64,
}

impl Transport {
    fn new(z: &[f32], m: usize, n: usize, alpha: f32) -> Self {
        let nc = n + 1;
        let mut zz = vec![alpha as f64; (m + 1) * nc];
        for a in 0..m {
            for b in 0..n {
                zz[a * nc + b] = z[a * n + b] as f64;
            }
        }
        let norm = -((m + n) as f64).ln();
        let mut log_mu = vec![norm; m + 1];
        log_mu[m] = (n as f64).ln() + norm;
        let mut log_nu = vec![norm; nc];
        log_nu[n] = (m as f64).ln() + norm;
        Transport {
            zz,
            log_mu,
            log_nu,
            norm,
        }
    }
}

/// `log P = Z + u + v − norm`, as float32.
fn log_assignment(zz: &[f64], u: &[f64], v: &[f64], norm: f64) -> Vec<f32> {
    let nc = v.len();
    (0..zz.len())
        .map(|i| (zz[i] + u[i / nc] + v[i % nc] - norm) as f32)
        .collect()
}

/// Log-domain Sinkhorn with a dustbin (§8) on scores `z (m, n)`; returns `log P ((m+1), (n+1))`.
///
/// Evaluated in float64. Each log-sum-exp `LSE_j(Z_ij + v_j)` is computed as
/// `zmax_i + vmax + ln Σ_j exp(Z_ij − zmax_i)·exp(v_j − vmax)` — the same quantity, with the
/// exponentials of Z computed once instead of every iteration. A row whose sum could underflow
/// (< 1e-200) is recomputed with the plain log-sum-exp, so the result never loses a dominant term.
/// exp and ln are the branch-free [`exp_nonpositive_f64`] / [`ln_positive_f64`], so the loops vectorise;
/// an AVX2 build runs where the CPU has it, bitwise equal to the baseline one.
pub fn sinkhorn(z: &[f32], m: usize, n: usize, alpha: f32, iters: usize) -> Vec<f32> {
    #[cfg(target_arch = "x86_64")]
    if use_avx2() {
        // SAFETY: the CPU supports AVX2 and FMA (`use_avx2` checked it at runtime).
        return unsafe { sinkhorn_avx2(z, m, n, alpha, iters) };
    }
    sinkhorn_body(z, m, n, alpha, iters)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn sinkhorn_avx2(z: &[f32], m: usize, n: usize, alpha: f32, iters: usize) -> Vec<f32> {
    sinkhorn_body(z, m, n, alpha, iters)
}

#[inline(always)]
fn sinkhorn_body(z: &[f32], m: usize, n: usize, alpha: f32, iters: usize) -> Vec<f32> {
    let (mr, nc) = (m + 1, n + 1);
    let Transport {
        zz,
        log_mu,
        log_nu,
        norm,
    } = Transport::new(z, m, n, alpha);
    let mut rmax = vec![f64::NEG_INFINITY; mr];
    let mut cmax = vec![f64::NEG_INFINITY; nc];
    for (row, rm) in zz.chunks_exact(nc).zip(rmax.iter_mut()) {
        for (&x, cm) in row.iter().zip(cmax.iter_mut()) {
            *rm = rm.max(x);
            *cm = cm.max(x);
        }
    }
    // Both kernels are stored with the *other* index major, so each half-step is a sequence of axpys
    // (`sums += k_row · w_b`), vectorised across the rows being updated and summed in index order.
    // kr_t[b][a] = exp(Z_ab − rmax_a) updates u; kc_t[a][b] = exp(Z_ab − cmax_b) updates v.
    // Both are exponentiated in row order (contiguous, so the exp vectorises); kr is then transposed.
    let mut kr = vec![0.0f64; mr * nc];
    let mut kc_t = vec![0.0f64; mr * nc];
    for (((row, kr_row), kc_row), &rm) in zz
        .chunks_exact(nc)
        .zip(kr.chunks_exact_mut(nc))
        .zip(kc_t.chunks_exact_mut(nc))
        .zip(&rmax)
    {
        for (((&x, r), c), &cm) in row.iter().zip(kr_row.iter_mut()).zip(kc_row.iter_mut()).zip(&cmax) {
            *r = exp_nonpositive_f64(x - rm);
            *c = exp_nonpositive_f64(x - cm);
        }
    }
    let mut kr_t = vec![0.0f64; nc * mr];
    for (a, row) in kr.chunks_exact(nc).enumerate() {
        for (b, &x) in row.iter().enumerate() {
            kr_t[b * mr + a] = x;
        }
    }
    let mut u = vec![0.0f64; mr];
    let mut v = vec![0.0f64; nc];
    let (mut weights, mut sums) = (Vec::new(), Vec::new());
    for _ in 0..iters {
        half_step(&mut u, &kr_t, &rmax, &v, &log_mu, (&mut weights, &mut sums), |a| {
            lse((0..nc).map(|b| zz[a * nc + b] + v[b]))
        });
        half_step(&mut v, &kc_t, &cmax, &u, &log_nu, (&mut weights, &mut sums), |b| {
            lse((0..mr).map(|a| zz[a * nc + b] + u[a]))
        });
    }
    log_assignment(&zz, &u, &v, norm)
}

/// One Sinkhorn half-update: `out_a = log_marg_a − LSE_b(Z_ab + other_b)` for every `a`, with
/// `k[b][a] = exp(Z_ab − kmax_a)` (`other.len()` rows of `out.len()`); `exact(a)` is the plain log-sum-exp
/// used when the fast sum could underflow. `weights` and `sums` are scratch buffers.
#[inline(always)]
fn half_step(
    out: &mut [f64],
    k: &[f64],
    kmax: &[f64],
    other: &[f64],
    log_marg: &[f64],
    (weights, sums): (&mut Vec<f64>, &mut Vec<f64>),
    exact: impl Fn(usize) -> f64,
) {
    // Plain loops, not iterator adapters: their closures would not inherit an AVX2 caller's features.
    let mut omax = f64::NEG_INFINITY;
    for &o in other {
        omax = omax.max(o);
    }
    weights.resize(other.len(), 0.0);
    for (w, &o) in weights.iter_mut().zip(other) {
        *w = exp_nonpositive_f64(o - omax);
    }
    sums.clear();
    sums.resize(out.len(), 0.0);
    for (row, &w) in k.chunks_exact(out.len()).zip(weights.iter()) {
        for (s, &x) in sums.iter_mut().zip(row) {
            *s += x * w;
        }
    }
    for ((o, &s), (&km, &lm)) in out.iter_mut().zip(sums.iter()).zip(kmax.iter().zip(log_marg)) {
        *o = lm - (km + omax + ln_positive_f64(s));
    }
    for (a, &s) in sums.iter().enumerate() {
        if s <= 1e-200 {
            out[a] = log_marg[a] - exact(a);
        }
    }
}

/// The literal float64 log-domain Sinkhorn of §8: the oracle of [`sinkhorn`].
pub fn sinkhorn_naive(z: &[f32], m: usize, n: usize, alpha: f32, iters: usize) -> Vec<f32> {
    let (mr, nc) = (m + 1, n + 1);
    let Transport {
        zz,
        log_mu,
        log_nu,
        norm,
    } = Transport::new(z, m, n, alpha);
    let (mut u, mut v) = (vec![0.0; mr], vec![0.0; nc]);
    for _ in 0..iters {
        for a in 0..mr {
            u[a] = log_mu[a] - lse((0..nc).map(|b| zz[a * nc + b] + v[b]));
        }
        for b in 0..nc {
            v[b] = log_nu[b] - lse((0..mr).map(|a| zz[a * nc + b] + u[a]));
        }
    }
    log_assignment(&zz, &u, &v, norm)
}

/// Mutual top-k of §8 on `c (m, n)`: entries among the `k` largest of their row (ties: smaller column)
/// and of their column (ties: smaller row) with `c ≥ conf`, row-major.
pub fn mutual_topk(c: &[f32], m: usize, n: usize, k: usize, conf: f32) -> Vec<(usize, usize, f32)> {
    let mut row_sel = vec![false; m * n];
    let mut col_sel = vec![false; m * n];
    let mut buf: Vec<usize> = Vec::new();
    for a in 0..m {
        buf.clear();
        buf.extend(0..n);
        buf.sort_by(|&x, &y| c[a * n + y].total_cmp(&c[a * n + x]).then(x.cmp(&y)));
        for &b in buf.iter().take(k) {
            row_sel[a * n + b] = true;
        }
    }
    for b in 0..n {
        buf.clear();
        buf.extend(0..m);
        buf.sort_by(|&x, &y| c[y * n + b].total_cmp(&c[x * n + b]).then(x.cmp(&y)));
        for &a in buf.iter().take(k) {
            col_sel[a * n + b] = true;
        }
    }
    let mut out = Vec::new();
    for a in 0..m {
        for b in 0..n {
            let i = a * n + b;
            if row_sel[i] && col_sel[i] && c[i] >= conf {
                out.push((a, b, c[i]));
            }
        }
    }
    out
}

/// A fine correspondence between dense points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FineMatch {
    /// Position within the reference dense level.
    pub ref_idx: usize,
    /// Position within the source dense level.
    pub src_idx: usize,
    /// Score `C_ab`.
    pub score: f32,
    /// Index of the coarse pair it came from.
    pub pair: usize,
}

/// Fine matching of all coarse pairs (parallel over pairs, pooled in coarse-pair order). Also returns
/// `log P` of pair 0 (for parity checks) when `keep_first` is set.
#[allow(clippy::too_many_arguments)]
pub fn fine_matching(
    fx: &[f32],
    fy: &[f32],
    df: usize,
    patches_x: &[Vec<usize>],
    patches_y: &[Vec<usize>],
    coarse: &[CoarseMatch],
    cfg: &ModelConfig,
    iters: usize,
    alpha: f32,
    keep_first: bool,
) -> (Vec<FineMatch>, Option<Vec<f32>>) {
    let scale = 1.0 / (df as f32).sqrt();
    let results: Vec<(Vec<FineMatch>, Option<Vec<f32>>)> = coarse
        .par_iter()
        .enumerate()
        .map(|(pi, cm)| {
            let px = &patches_x[cm.ref_idx];
            let py = &patches_y[cm.src_idx];
            let (m, n) = (px.len(), py.len());
            let mut z = vec![0.0f32; m * n];
            for (a, &i) in px.iter().enumerate() {
                let fa = &fx[i * df..(i + 1) * df];
                for (b, &j) in py.iter().enumerate() {
                    z[a * n + b] = dot(fa, &fy[j * df..(j + 1) * df]) * scale;
                }
            }
            let lp = sinkhorn(&z, m, n, alpha, iters);
            let mut c = vec![0.0f32; m * n];
            for a in 0..m {
                for b in 0..n {
                    c[a * n + b] = lp[a * (n + 1) + b].exp();
                }
            }
            let sel = mutual_topk(&c, m, n, cfg.fine_topk, cfg.fine_confidence as f32);
            let v = sel
                .into_iter()
                .map(|(a, b, s)| FineMatch {
                    ref_idx: px[a],
                    src_idx: py[b],
                    score: s,
                    pair: pi,
                })
                .collect();
            (v, if keep_first && pi == 0 { Some(lp) } else { None })
        })
        .collect();
    let mut first = None;
    let mut all = Vec::new();
    for (v, lp) in results {
        all.extend(v);
        if lp.is_some() {
            first = lp;
        }
    }
    (all, first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::SplitMix64;

    #[test]
    fn sinkhorn_matches_literal_log_domain() {
        let mut r = SplitMix64::new(3);
        for &(m, n, scale) in &[(5usize, 7usize, 1.0f64), (64, 40, 8.0), (1, 1, 1.0), (30, 30, 60.0)] {
            let z: Vec<f32> = (0..m * n).map(|_| ((r.uniform() * 2.0 - 1.0) * scale) as f32).collect();
            let a = sinkhorn(&z, m, n, 1.3, 50);
            let b = sinkhorn_naive(&z, m, n, 1.3, 50);
            let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst < 2e-5, "m={m} n={n} worst {worst}");
        }
    }

    /// The AVX2 build of the Sinkhorn loop is bitwise the baseline one.
    #[test]
    fn sinkhorn_avx2_matches_baseline_bitwise() {
        let mut r = SplitMix64::new(4);
        let z: Vec<f32> = (0..64 * 50)
            .map(|_| ((r.uniform() * 2.0 - 1.0) * 30.0) as f32)
            .collect();
        crate::tensor::set_scalar_only(true);
        let base = sinkhorn(&z, 64, 50, 0.7, 100);
        crate::tensor::set_scalar_only(false);
        assert_eq!(
            base,
            sinkhorn(&z, 64, 50, 0.7, 100),
            "AVX2 and baseline Sinkhorn differ"
        );
    }

    #[test]
    fn mutual_topk_ties_and_threshold() {
        // 2×3 with ties
        let c = [0.5, 0.5, 0.1, 0.5, 0.2, 0.04];
        let r = mutual_topk(&c, 2, 3, 1, 0.05);
        assert_eq!(r, vec![(0, 0, 0.5)]);
        let r = mutual_topk(&c, 2, 3, 2, 0.05);
        assert_eq!(
            r.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>(),
            vec![(0, 0), (0, 1), (1, 0), (1, 1)]
        );
    }

    #[test]
    fn coarse_topk_order() {
        let fx = [1.0, 0.0, 0.0, 1.0];
        let fy = [1.0, 0.0, 0.0, 1.0, 1.0, 0.0];
        let m = coarse_matching(&fx, &fy, 2, 3, 2, 3);
        assert_eq!(m.len(), 3);
        assert!(m[0].score >= m[1].score && m[1].score >= m[2].score);
        assert_eq!((m[0].ref_idx, m[0].src_idx), (1, 1));
    }
}
