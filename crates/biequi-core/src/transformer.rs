//! The coarse transformer on superpoints (§5): geometric structure embedding, self-attention with the
//! embedding folded into the queries, invariant cross-attention, equivariant pair attention, HybridFFN.

use rayon::prelude::*;

use crate::config::ModelConfig;
use crate::error::WeightsError;
use crate::geometry::{dist2, knn, Point};
use crate::layers::{Feats, HybridFfn, LayerNorm, Linear, VnRms};
use crate::tensor::{gemm_seq, matmul_nn, matmul_nt, softmax_row, use_avx2, vn_norms_point};
use crate::weights::{Init, Vb};

type R<T> = Result<T, WeightsError>;

/// Rows of the geometric embedding computed per task.
const GEO_ROWS: usize = 4;

/// Spacing in ρ of the tabulated distance embedding (cubic Hermite, as the angular one): its interpolation
/// error is at most `h⁴/384 · ‖dist_proj‖` ≈ 2.5e-9·‖dist_proj‖ (ω ≤ 1), far below float32 rounding.
const DIST_TABLE_STEP: f64 = 1.0 / 32.0;

/// Intervals of the tabulated angular embedding over α ∈ [0, 180/σ_a] (cubic Hermite; small enough
/// to stay in L2 cache: 2 × 2049 × d_g floats).
pub const ANGLE_TABLE_INTERVALS: usize = 1 << 11;

/// The geometric structure embedding `r_ij` (§5.2): `transformer.geo`.
#[derive(Debug, Clone)]
pub struct GeoEmbedding {
    dist_proj: Linear,
    angle_proj: Linear,
    dg: usize,
    sigma_d: f64,
    sigma_a: f64,
    angle_k: usize,
    omega: Vec<f32>,
    angle_table: std::sync::OnceLock<Vec<f32>>,
    dist_table: DistTable,
}

/// `dist_proj(S(ρ)) + bias` and `dist_proj(S'(ρ))` at `ρ_k = k·DIST_TABLE_STEP` (see [`tabulate`]), grown on
/// demand to the largest ρ a cloud needs; its rows do not depend on how far or in which order it grew.
#[derive(Debug, Default)]
struct DistTable(std::sync::Mutex<std::sync::Arc<Vec<f32>>>);

impl Clone for DistTable {
    fn clone(&self) -> Self {
        Self(std::sync::Mutex::new(
            self.0.lock().unwrap_or_else(|e| e.into_inner()).clone(),
        ))
    }
}

impl GeoEmbedding {
    /// Weights under `transformer.geo`.
    pub fn new(vb: Vb<'_>, cfg: &ModelConfig) -> R<Self> {
        let dg = cfg.geo_dim;
        let omega = (0..dg / 2)
            .map(|t| (-2.0 * t as f64 * 10000f64.ln() / dg as f64).exp() as f32)
            .collect();
        Ok(Self {
            dist_proj: Linear::new(vb.pp("dist_proj"), dg, dg, true)?,
            angle_proj: Linear::new(vb.pp("angle_proj"), dg, dg, true)?,
            dg,
            sigma_d: cfg.sigma_d,
            sigma_a: cfg.sigma_a,
            angle_k: cfg.angle_k,
            omega,
            angle_table: std::sync::OnceLock::new(),
            dist_table: DistTable::default(),
        })
    }

    /// Width d_g.
    pub fn dim(&self) -> usize {
        self.dg
    }

    /// `angle_proj(S(α)) + bias` and its derivative `angle_proj(S'(α))`, tabulated (see [`tabulate`]) at
    /// `ANGLE_TABLE_INTERVALS + 1` equally spaced α in `[0, 180/σ_a]`, built once per model. Cubic Hermite
    /// interpolation in it differs from the formula by at most `h⁴/384 · max|f⁗| · ‖angle_proj‖` ≈
    /// 3e-12·‖angle_proj‖ (h = 5.9e-3, ω ≤ 1), far below float32 rounding, and replaces a d_g × d_g product
    /// and d_g/2 sin/cos per (i, j, m) by 4·d_g flops.
    fn angle_table(&self) -> &[f32] {
        self.angle_table.get_or_init(|| {
            let step = 180.0 / self.sigma_a / ANGLE_TABLE_INTERVALS as f64;
            tabulate(&self.angle_proj, &self.omega, 0..ANGLE_TABLE_INTERVALS + 1, step)
        })
    }

    /// The distance table with at least `rows` rows (see [`DistTable`]); replaces a d_g × d_g product and
    /// d_g/2 sin/cos per (i, j) by 4·d_g flops.
    fn dist_rows(&self, rows: usize) -> std::sync::Arc<Vec<f32>> {
        let dg = self.dg;
        let mut table = self.dist_table.0.lock().unwrap_or_else(|e| e.into_inner());
        let have = table.len() / (2 * dg);
        if have < rows {
            let mut grown = Vec::with_capacity(rows * 2 * dg);
            grown.extend_from_slice(&table);
            grown.extend(tabulate(&self.dist_proj, &self.omega, have..rows, DIST_TABLE_STEP));
            *table = std::sync::Arc::new(grown);
        }
        table.clone()
    }

    /// The angular anchors of every superpoint: its `k_a = min(angle_k, N−1)` nearest others.
    pub fn anchors(&self, x: &[Point]) -> Vec<Vec<usize>> {
        let n = x.len();
        let ka = self.angle_k.min(n.saturating_sub(1));
        if ka == 0 {
            return vec![Vec::new(); n];
        }
        let nn = knn(x, x, ka + 1);
        (0..n)
            .map(|i| {
                let row = nn.row(i);
                let mut v: Vec<usize> = row.iter().copied().filter(|&j| j != i).collect();
                v.truncate(ka);
                v
            })
            .collect()
    }

    /// `r` as `(N, N, d_g)` row-major, computed in blocks of rows.
    pub fn forward(&self, x: &[Point]) -> Vec<f32> {
        let n = x.len();
        let dg = self.dg;
        let anchors = self.anchors(x);
        let ka = anchors.first().map_or(0, Vec::len);
        let mut out = vec![0.0f32; n * n * dg];
        // The rows the Hermite steps below read: up to the largest ρ_ij.
        let diameter = x
            .iter()
            .enumerate()
            .flat_map(|(i, p)| x[i + 1..].iter().map(move |q| dist2(p, q)))
            .fold(0.0f64, f64::max)
            .sqrt();
        let dist_rows = (diameter / self.sigma_d / DIST_TABLE_STEP) as usize + 2;
        let dist_table = self.dist_rows(dist_rows);
        let inv_sa = 180.0 / std::f64::consts::PI / self.sigma_a;
        let table = if ka > 0 { self.angle_table() } else { &[][..] };
        let tscale = ANGLE_TABLE_INTERVALS as f64 / (180.0 / self.sigma_a);
        let hstep = ((180.0 / self.sigma_a) / ANGLE_TABLE_INTERVALS as f64) as f32;
        let ctx = GeoCtx {
            x,
            anchors: &anchors,
            ka,
            dist_table: &dist_table[..dist_rows * 2 * dg],
            inv_sa,
            table,
            tscale,
            hstep,
        };
        out.par_chunks_mut(GEO_ROWS * n * dg).enumerate().for_each(|(ci, blk)| {
            #[cfg(target_arch = "x86_64")]
            if use_avx2() {
                // SAFETY: the CPU supports AVX2 and FMA (`use_avx2` checked it at runtime).
                return unsafe { self.rows_avx2(&ctx, ci, blk) };
            }
            self.rows(&ctx, ci, blk)
        });
        out
    }

    /// Rows `ci·GEO_ROWS..` of [`GeoEmbedding::forward`] into `blk`: one body inlined into the baseline
    /// and the AVX2 entry points (bitwise-identical results: no FMA contraction).
    #[inline(always)]
    fn rows(&self, c: &GeoCtx<'_>, ci: usize, blk: &mut [f32]) {
        let (x, anchors, ka, dist_table) = (c.x, c.anchors, c.ka, c.dist_table);
        let (inv_sa, table, tscale, hstep) = (c.inv_sa, c.table, c.tscale, c.hstep);
        let (n, dg) = (x.len(), self.dg);
        let rows = blk.len() / (n * dg);
        let last_dist_interval = dist_table.len() / (2 * dg) - 2;
        let dist_step = DIST_TABLE_STEP as f32;
        let mut picks: Vec<([f32; 4], [&[f32]; 4])> = Vec::with_capacity(ka);
        for ri in 0..rows {
            let i = ci * GEO_ROWS + ri;
            let dst = &mut blk[ri * n * dg..(ri + 1) * n * dg];
            for (j, row) in dst.chunks_exact_mut(dg).enumerate() {
                let pos = dist2(&x[i], &x[j]).sqrt() / self.sigma_d / DIST_TABLE_STEP;
                let k = (pos as usize).min(last_dist_interval);
                let [h00, h10, h01, h11] = hermite_basis((pos - k as f64) as f32, dist_step);
                let [v0, d0, v1, d1] = interval(dist_table, k, dg);
                for ((((r, &a0), &a1), &b0), &b1) in row.iter_mut().zip(v0).zip(v1).zip(d0).zip(d1) {
                    *r = h00 * a0 + h10 * b0 + h01 * a1 + h11 * b1;
                }
            }
            if ka == 0 {
                continue;
            }
            for j in 0..n {
                let bj = [x[j][0] - x[i][0], x[j][1] - x[i][1], x[j][2] - x[i][2]];
                // Each anchor's Hermite basis and table interval, then the channels' maximum over anchors
                // in registers, CHANNELS at a time (a running maximum kept in memory compiled to a masked
                // store that stalled the next anchor's load of the same channels).
                picks.clear();
                for &m in &anchors[i] {
                    let a = [x[m][0] - x[i][0], x[m][1] - x[i][1], x[m][2] - x[i][2]];
                    let b = bj;
                    // j = i gives b = 0: the dot is a sum of signed zeros whose sign must not pick
                    // atan2(0, −0) = π; the reference (a reduction starting from +0) gives 0, and 0
                    // keeps the diagonal invariant under rotations (which flip the zeros' signs).
                    let ang = if j == i {
                        0.0
                    } else {
                        let cr = [
                            a[1] * b[2] - a[2] * b[1],
                            a[2] * b[0] - a[0] * b[2],
                            a[0] * b[1] - a[1] * b[0],
                        ];
                        let sn = (cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2]).sqrt();
                        let cs = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
                        sn.atan2(cs) * inv_sa
                    };
                    let pos = (ang * tscale).clamp(0.0, ANGLE_TABLE_INTERVALS as f64);
                    let k = (pos as usize).min(ANGLE_TABLE_INTERVALS - 1);
                    picks.push((hermite_basis((pos - k as f64) as f32, hstep), interval(table, k, dg)));
                }
                let out = &mut dst[j * dg..(j + 1) * dg];
                for c0 in (0..dg).step_by(CHANNELS) {
                    if c0 + CHANNELS <= dg {
                        let mx = anchor_max::<CHANNELS>(&picks, c0);
                        for (d, m) in out[c0..c0 + CHANNELS].iter_mut().zip(&mx) {
                            *d += *m;
                        }
                    } else {
                        for (c, d) in out.iter_mut().enumerate().skip(c0) {
                            *d += anchor_max::<1>(&picks, c)[0];
                        }
                    }
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_avx2(&self, c: &GeoCtx<'_>, ci: usize, blk: &mut [f32]) {
        self.rows(c, ci, blk)
    }
}

/// Rows `k ∈ ks` of `proj(S(u)) + bias` and `proj(S'(u))` at `u = k·step`, interleaved per row
/// (`[value (d_g) | derivative (d_g)]`). Each row is computed alone in float64 (each channel summed over the
/// inputs in a fixed order), so it does not depend on the others or on the thread count.
fn tabulate(proj: &Linear, omega: &[f32], ks: std::ops::Range<usize>, step: f64) -> Vec<f32> {
    let dg = proj.d_out;
    let wt: Vec<f64> = (0..dg * dg)
        .map(|i| proj.weight[(i % dg) * dg + i / dg] as f64)
        .collect();
    let bias: Vec<f64> = match &proj.bias {
        Some(b) => b.iter().map(|&v| v as f64).collect(),
        None => vec![0.0; dg],
    };
    ks.into_par_iter()
        .flat_map_iter(|k| {
            let u = k as f64 * step;
            let (mut value, mut slope) = (bias.clone(), vec![0.0f64; dg]);
            for (t, &om) in omega.iter().enumerate() {
                let om = om as f64;
                let (sn, cs) = (om * u).sin_cos();
                let (w_sin, w_cos) = (
                    &wt[2 * t * dg..(2 * t + 1) * dg],
                    &wt[(2 * t + 1) * dg..(2 * t + 2) * dg],
                );
                for (((v, d), &a), &b) in value.iter_mut().zip(&mut slope).zip(w_sin).zip(w_cos) {
                    *v += a * sn + b * cs;
                    *d += om * (a * cs - b * sn);
                }
            }
            value.into_iter().chain(slope).map(|v| v as f32)
        })
        .collect()
}

/// Channels of the angular embedding's maximum over anchors computed together (one AVX2 register).
const CHANNELS: usize = 8;

/// Channels `c0..c0 + W` of the Hermite-interpolated rows `picks` (basis, interval), their maximum over
/// the picks in order (as `if v > max { max = v }` from −∞).
#[inline(always)]
fn anchor_max<const W: usize>(picks: &[([f32; 4], [&[f32]; 4])], c0: usize) -> [f32; W] {
    let mut mx = [f32::NEG_INFINITY; W];
    for ([h00, h10, h01, h11], [v0, d0, v1, d1]) in picks {
        let (v0, d0, v1, d1) = (&v0[c0..c0 + W], &d0[c0..c0 + W], &v1[c0..c0 + W], &d1[c0..c0 + W]);
        for t in 0..W {
            let v = h00 * v0[t] + h10 * d0[t] + h01 * v1[t] + h11 * d1[t];
            mx[t] = if v > mx[t] { v } else { mx[t] };
        }
    }
    mx
}

/// Value and derivative at both ends of interval `k` of a [`tabulate`]d table: `[v_k, d_k, v_k+1, d_k+1]`.
#[inline(always)]
fn interval(table: &[f32], k: usize, dg: usize) -> [&[f32]; 4] {
    let rows = &table[k * 2 * dg..(k + 2) * 2 * dg];
    [&rows[..dg], &rows[dg..2 * dg], &rows[2 * dg..3 * dg], &rows[3 * dg..]]
}

/// The cubic Hermite basis `[h00, h10·h, h01, h11·h]` at `t ∈ [0, 1]` of an interval of width `h`.
#[inline(always)]
fn hermite_basis(t: f32, h: f32) -> [f32; 4] {
    let (t2, t3) = (t * t, t * t * t);
    [
        2.0 * t3 - 3.0 * t2 + 1.0,
        (t3 - 2.0 * t2 + t) * h,
        -2.0 * t3 + 3.0 * t2,
        (t3 - t2) * h,
    ]
}

/// Borrowed inputs of one [`GeoEmbedding::forward`] row block.
struct GeoCtx<'a> {
    x: &'a [Point],
    anchors: &'a [Vec<usize>],
    ka: usize,
    /// The rows of the distance table this block may read.
    dist_table: &'a [f32],
    inv_sa: f64,
    table: &'a [f32],
    tscale: f64,
    hstep: f32,
}

/// Columns `[h·dh, (h+1)·dh)` of an `(n, d)` matrix, contiguous `(n, dh)`.
fn head_cols(x: &[f32], n: usize, d: usize, h: usize, dh: usize) -> Vec<f32> {
    let mut o = Vec::with_capacity(n * dh);
    for p in 0..n {
        o.extend_from_slice(&x[p * d + h * dh..p * d + (h + 1) * dh]);
    }
    o
}

/// Vector channels of head h from `(n, 3, dv)` as contiguous `(n, 3·ch)`.
fn head_vec(v: &[f32], n: usize, dv: usize, h: usize, ch: usize) -> Vec<f32> {
    let mut o = Vec::with_capacity(n * 3 * ch);
    for p in 0..n {
        for k in 0..3 {
            o.extend_from_slice(&v[(p * 3 + k) * dv + h * ch..(p * 3 + k) * dv + (h + 1) * ch]);
        }
    }
    o
}

/// Raw per-head logits `Q^h·K^hᵀ` (each `(nq, nk)`).
fn qk_logits(q: &[f32], k: &[f32], nq: usize, nk: usize, d: usize, heads: usize) -> Vec<Vec<f32>> {
    let dh = d / heads;
    (0..heads)
        .map(|h| {
            let qh = head_cols(q, nq, d, h, dh);
            let kh = head_cols(k, nk, d, h, dh);
            matmul_nt(&qh, nq, dh, &kh, nk)
        })
        .collect()
}

/// `concat_h a^h · Vs^h` → `(nq, d)`.
fn apply_scalar(a: &[Vec<f32>], vs: &[f32], nq: usize, nk: usize, d: usize) -> Vec<f32> {
    let heads = a.len();
    let dh = d / heads;
    let mut out = vec![0.0f32; nq * d];
    for (h, ah) in a.iter().enumerate() {
        let vh = head_cols(vs, nk, d, h, dh);
        let o = matmul_nn(ah, nq, nk, &vh, dh);
        for p in 0..nq {
            out[p * d + h * dh..p * d + (h + 1) * dh].copy_from_slice(&o[p * dh..(p + 1) * dh]);
        }
    }
    out
}

/// `U_i[c] = Σ_j a_ij^{h(c)} W_j[c]` for `(nk, 3, dv)` vectors → `(nq, 3, dv)`.
fn apply_vector(a: &[Vec<f32>], w: &[f32], nq: usize, nk: usize, dv: usize) -> Vec<f32> {
    let heads = a.len();
    let ch = dv / heads;
    let mut out = vec![0.0f32; nq * 3 * dv];
    for (h, ah) in a.iter().enumerate() {
        let wh = head_vec(w, nk, dv, h, ch);
        let o = matmul_nn(ah, nq, nk, &wh, 3 * ch);
        for p in 0..nq {
            for k in 0..3 {
                out[(p * 3 + k) * dv + h * ch..(p * 3 + k) * dv + (h + 1) * ch]
                    .copy_from_slice(&o[(p * 3 + k) * ch..(p * 3 + k + 1) * ch]);
            }
        }
    }
    out
}

/// Add the vector logit `Qv_i^h · Kv_j^h` (both `(n, 3, H)`) to per-head logits.
fn add_vector_logits(e: &mut [Vec<f32>], qv: &[f32], kv: &[f32], _nq: usize, nk: usize) {
    let heads = e.len();
    for (h, eh) in e.iter_mut().enumerate() {
        eh.par_chunks_mut(nk).enumerate().for_each(|(i, row)| {
            let qi = [
                qv[(i * 3) * heads + h],
                qv[(i * 3 + 1) * heads + h],
                qv[(i * 3 + 2) * heads + h],
            ];
            for (j, r) in row.iter_mut().enumerate() {
                *r += qi[0] * kv[(j * 3) * heads + h]
                    + qi[1] * kv[(j * 3 + 1) * heads + h]
                    + qi[2] * kv[(j * 3 + 2) * heads + h];
            }
        });
    }
}

fn softmax_rows(e: &mut [Vec<f32>], nk: usize) {
    for eh in e.iter_mut() {
        eh.par_chunks_mut(nk).for_each(softmax_row);
    }
}

fn scale_all(e: &mut [Vec<f32>], s: f32) {
    for eh in e.iter_mut() {
        for v in eh.iter_mut() {
            *v *= s;
        }
    }
}

fn residual_ln(s: &mut [f32], delta: &[f32], ln: &LayerNorm) {
    for (a, b) in s.iter_mut().zip(delta) {
        *a += *b;
    }
    ln.forward(s);
}

fn residual_vnrms(v: &mut [f32], delta: &[f32], norm: &VnRms) {
    for (a, b) in v.iter_mut().zip(delta) {
        *a += *b;
    }
    norm.forward(v);
}

/// Self-attention with geometric embedding (§5.4 a).
#[derive(Debug, Clone)]
pub struct SelfAttn {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    geo_proj: Vec<f32>,
    qv: Linear,
    kv: Linear,
    vv: Linear,
    ov: Linear,
    norm_s: LayerNorm,
    norm_v: VnRms,
    heads: usize,
    dg: usize,
}

impl SelfAttn {
    /// Weights at prefix `vb`.
    pub fn new(vb: Vb<'_>, cfg: &ModelConfig) -> R<Self> {
        let (d, dv, h, dg) = (cfg.d_model, cfg.d_vector, cfg.num_heads, cfg.geo_dim);
        Ok(Self {
            q: Linear::new(vb.pp("q"), d, d, true)?,
            k: Linear::new(vb.pp("k"), d, d, true)?,
            v: Linear::new(vb.pp("v"), d, d, true)?,
            o: Linear::new(vb.pp("o"), d, d, true)?,
            geo_proj: vb.pp("geo_proj").get(&[d, dg], "weight", Init::Fan(dg))?,
            qv: Linear::new(vb.pp("qv"), dv, h, false)?,
            kv: Linear::new(vb.pp("kv"), dv, h, false)?,
            vv: Linear::new(vb.pp("vv"), dv, dv, false)?,
            ov: Linear::new(vb.pp("ov"), dv, dv, false)?,
            norm_s: LayerNorm::new(vb.pp("norm_s"), d)?,
            norm_v: VnRms::new(vb.pp("norm_v"), dv)?,
            heads: h,
            dg,
        })
    }

    /// Update `x` in place; `geo` is the cloud's `(N, N, d_g)` embedding.
    pub fn forward(&self, x: &mut Feats, geo: &[f32]) {
        let (n, d, dv, hh, dg) = (x.n, x.cs, x.cv, self.heads, self.dg);
        let dh = d / hh;
        let q = self.q.forward(&x.s, n);
        let k = self.k.forward(&x.s, n);
        let vs = self.v.forward(&x.s, n);
        let qv = self.qv.forward_vec(&x.v, n); // (N, 3, H)
        let kv = self.kv.forward_vec(&x.v, n);
        // Q̃_i^h = geo_proj_hᵀ Q_i^h, stored (N, H, d_g)
        let mut qt = vec![0.0f32; n * hh * dg];
        for h in 0..hh {
            let qh = head_cols(&q, n, d, h, dh);
            let t = matmul_nn(&qh, n, dh, &self.geo_proj[h * dh * dg..(h + 1) * dh * dg], dg);
            for p in 0..n {
                qt[(p * hh + h) * dg..(p * hh + h + 1) * dg].copy_from_slice(&t[p * dg..(p + 1) * dg]);
            }
        }
        let mut e = qk_logits(&q, &k, n, n, d, hh);
        // geometric bias per row: r_i (N × d_g) · Q̃_iᵀ (d_g × H)
        let mut bias = vec![0.0f32; n * n * hh];
        bias.par_chunks_mut(n * hh).enumerate().for_each(|(i, b)| {
            let qti = faer::MatRef::from_row_major_slice(&qt[i * hh * dg..(i + 1) * hh * dg], hh, dg).transpose();
            gemm_seq(b, &geo[i * n * dg..(i + 1) * n * dg], n, dg, qti, false);
        });
        let scale = 1.0 / (dh as f32).sqrt();
        for (h, eh) in e.iter_mut().enumerate() {
            eh.par_chunks_mut(n).enumerate().for_each(|(i, row)| {
                for (j, r) in row.iter_mut().enumerate() {
                    *r = (*r + bias[(i * n + j) * hh + h]) * scale;
                }
            });
        }
        add_vector_logits(&mut e, &qv, &kv, n, n);
        softmax_rows(&mut e, n);
        let o = self.o.forward(&apply_scalar(&e, &vs, n, n, d), n);
        residual_ln(&mut x.s, &o, &self.norm_s);
        let w = self.vv.forward_vec(&x.v, n);
        let u = apply_vector(&e, &w, n, n, dv);
        let du = self.ov.forward_vec(&u, n);
        residual_vnrms(&mut x.v, &du, &self.norm_v);
    }
}

/// Invariant cross-attention on scalars (§5.4 b).
#[derive(Debug, Clone)]
pub struct CrossAttn {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    norm_s: LayerNorm,
    heads: usize,
}

impl CrossAttn {
    /// Weights at prefix `vb`.
    pub fn new(vb: Vb<'_>, cfg: &ModelConfig) -> R<Self> {
        let d = cfg.d_model;
        Ok(Self {
            q: Linear::new(vb.pp("q"), d, d, true)?,
            k: Linear::new(vb.pp("k"), d, d, true)?,
            v: Linear::new(vb.pp("v"), d, d, true)?,
            o: Linear::new(vb.pp("o"), d, d, true)?,
            norm_s: LayerNorm::new(vb.pp("norm_s"), d)?,
            heads: cfg.num_heads,
        })
    }

    /// X ← Y: returns the new `s_x (nx, d)` and the soft assignment `A_xy = mean_h a^h (nx, ny)`.
    pub fn forward(&self, sx: &[f32], sy: &[f32], nx: usize, ny: usize) -> (Vec<f32>, Vec<f32>) {
        let d = self.q.d_out;
        let dh = d / self.heads;
        let q = self.q.forward(sx, nx);
        let k = self.k.forward(sy, ny);
        let vs = self.v.forward(sy, ny);
        let mut e = qk_logits(&q, &k, nx, ny, d, self.heads);
        scale_all(&mut e, 1.0 / (dh as f32).sqrt());
        softmax_rows(&mut e, ny);
        let mut a = vec![0.0f32; nx * ny];
        for eh in &e {
            for (x, y) in a.iter_mut().zip(eh) {
                *x += *y;
            }
        }
        let inv = 1.0 / self.heads as f32;
        for x in a.iter_mut() {
            *x *= inv;
        }
        let o = self.o.forward(&apply_scalar(&e, &vs, nx, ny, d), nx);
        let mut s = sx.to_vec();
        residual_ln(&mut s, &o, &self.norm_s);
        (s, a)
    }
}

/// Equivariant pair cross-attention (§5.4 c).
#[derive(Debug, Clone)]
pub struct PairAttn {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    qv: Linear,
    kv: Linear,
    vv: Linear,
    ov: Linear,
    phi_norm: LayerNorm,
    norm_s: LayerNorm,
    norm_v: VnRms,
    heads: usize,
}

impl PairAttn {
    /// Weights at prefix `vb`.
    pub fn new(vb: Vb<'_>, cfg: &ModelConfig) -> R<Self> {
        let (d, dv, h) = (cfg.d_model, cfg.d_vector, cfg.num_heads);
        Ok(Self {
            q: Linear::new(vb.pp("q"), d, d, true)?,
            k: Linear::new(vb.pp("k"), d, d, true)?,
            v: Linear::new(vb.pp("v"), d, d, true)?,
            o: Linear::new(vb.pp("o"), d, d, true)?,
            qv: Linear::new(vb.pp("qv"), dv, h, false)?,
            kv: Linear::new(vb.pp("kv"), dv, h, false)?,
            vv: Linear::new(vb.pp("vv"), dv, dv, false)?,
            ov: Linear::new(vb.pp("ov"), dv, dv, false)?,
            phi_norm: LayerNorm::new(vb.pp("phi_norm"), dv)?,
            norm_s: LayerNorm::new(vb.pp("norm_s"), d)?,
            norm_v: VnRms::new(vb.pp("norm_v"), dv)?,
            heads: h,
        })
    }

    /// The aligned partner vectors `α (nx, 3, dv)` from `V_x`, partner vectors `P (nx, 3, dv)`.
    pub fn align(&self, vx: &[f32], p: &[f32], nx: usize, dv: usize) -> Vec<f32> {
        let mut alpha = vec![0.0f32; nx * 3 * dv];
        alpha.par_chunks_mut(3 * dv).enumerate().for_each(|(j, out)| {
            let vj = &vx[j * 3 * dv..(j + 1) * 3 * dv];
            let pj = &p[j * 3 * dv..(j + 1) * 3 * dv];
            let mut nv = vec![0.0f32; dv];
            let mut np = vec![0.0f32; dv];
            vn_norms_point(vj, dv, &mut nv);
            vn_norms_point(pj, dv, &mut np);
            let mut lam: Vec<f32> = nv.iter().zip(&np).map(|(a, b)| a * b).collect();
            self.phi_norm.forward_row(&mut lam);
            // B = (1/dv) Σ_c λ_c (V_c/‖V_c‖ₑ)(P_c/‖P_c‖ₑ)ᵀ
            let mut b = [[0.0f32; 3]; 3];
            for c in 0..dv {
                let f = lam[c] / (nv[c] * np[c]);
                for r in 0..3 {
                    let vr = vj[r * dv + c] * f;
                    for s in 0..3 {
                        b[r][s] += vr * pj[s * dv + c];
                    }
                }
            }
            let inv = 1.0 / dv as f32;
            for r in b.iter_mut() {
                for x in r.iter_mut() {
                    *x *= inv;
                }
            }
            for c in 0..dv {
                let pc = [pj[c], pj[dv + c], pj[2 * dv + c]];
                for r in 0..3 {
                    out[r * dv + c] = b[r][0] * pc[0] + b[r][1] * pc[1] + b[r][2] * pc[2];
                }
            }
        });
        alpha
    }

    /// X ← Y. `x` holds s_x after cross-attention and V_x; `y_pre` the partner's features before the
    /// cross-attention; `a_xy (nx, ny)` the soft assignment.
    pub fn forward(&self, x: &Feats, y_pre: &Feats, a_xy: &[f32]) -> Feats {
        let (nx, ny, d, dv, hh) = (x.n, y_pre.n, x.cs, x.cv, self.heads);
        let dh = d / hh;
        let s_hat = matmul_nn(a_xy, nx, ny, &y_pre.s, d); // (nx, d)
        let p = matmul_nn(a_xy, nx, ny, &y_pre.v, 3 * dv); // (nx, 3, dv)
        let alpha = self.align(&x.v, &p, nx, dv);
        let q = self.q.forward(&x.s, nx);
        let k = self.k.forward(&s_hat, nx);
        let vs = self.v.forward(&s_hat, nx);
        let qv = self.qv.forward_vec(&x.v, nx);
        let kv = self.kv.forward_vec(&alpha, nx);
        let mut e = qk_logits(&q, &k, nx, nx, d, hh);
        scale_all(&mut e, 1.0 / (dh as f32).sqrt());
        add_vector_logits(&mut e, &qv, &kv, nx, nx);
        softmax_rows(&mut e, nx);
        let o = self.o.forward(&apply_scalar(&e, &vs, nx, nx, d), nx);
        let mut out = x.clone();
        residual_ln(&mut out.s, &o, &self.norm_s);
        let w = self.vv.forward_vec(&alpha, nx);
        let u = apply_vector(&e, &w, nx, nx, dv);
        let du = self.ov.forward_vec(&u, nx);
        residual_vnrms(&mut out.v, &du, &self.norm_v);
        out
    }
}

/// One transformer block (`transformer.blocks.{b}`).
#[derive(Debug, Clone)]
pub struct Block {
    /// (a)
    pub self_attn: SelfAttn,
    /// after (a)
    pub self_ffn: HybridFfn,
    /// (b)
    pub cross_attn: CrossAttn,
    /// (c)
    pub pair_attn: PairAttn,
    /// after (c)
    pub pair_ffn: HybridFfn,
}

impl Block {
    /// Weights at prefix `vb`.
    pub fn new(vb: Vb<'_>, cfg: &ModelConfig) -> R<Self> {
        Ok(Self {
            self_attn: SelfAttn::new(vb.pp("self_attn"), cfg)?,
            self_ffn: HybridFfn::new(vb.pp("self_ffn"), cfg.d_model, cfg.d_vector)?,
            cross_attn: CrossAttn::new(vb.pp("cross_attn"), cfg)?,
            pair_attn: PairAttn::new(vb.pp("pair_attn"), cfg)?,
            pair_ffn: HybridFfn::new(vb.pp("pair_ffn"), cfg.d_model, cfg.d_vector)?,
        })
    }

    /// Update both clouds (parallel update semantics of §5.4).
    pub fn forward(&self, x: &mut Feats, y: &mut Feats, geo_x: &[f32], geo_y: &[f32]) {
        rayon::join(|| self.self_stage(x, geo_x), || self.self_stage(y, geo_y));
        self.pair_stage(x, y);
    }

    /// (a) and its feed-forward layer: one cloud alone.
    pub fn self_stage(&self, x: &mut Feats, geo: &[f32]) {
        self.self_attn.forward(x, geo);
        self.self_ffn.forward(x);
    }

    /// (b), (c) and (c)'s feed-forward layer, on both clouds after their [`Block::self_stage`].
    pub fn pair_stage(&self, x: &mut Feats, y: &mut Feats) {
        let (x_pre, y_pre) = (x.clone(), y.clone());
        let ((sx, a_xy), (sy, a_yx)) = rayon::join(
            || self.cross_attn.forward(&x_pre.s, &y_pre.s, x_pre.n, y_pre.n),
            || self.cross_attn.forward(&y_pre.s, &x_pre.s, y_pre.n, x_pre.n),
        );
        x.s = sx;
        y.s = sy;
        let (mut nx, mut ny) = rayon::join(
            || self.pair_attn.forward(x, &y_pre, &a_xy),
            || self.pair_attn.forward(y, &x_pre, &a_yx),
        );
        rayon::join(|| self.pair_ffn.forward(&mut nx), || self.pair_ffn.forward(&mut ny));
        *x = nx;
        *y = ny;
    }
}

/// The coarse transformer (`transformer.*`).
#[derive(Debug, Clone)]
pub struct Transformer {
    /// `in_proj_s`.
    pub in_proj_s: Linear,
    /// `in_proj_v` (VN-linear).
    pub in_proj_v: Linear,
    /// `geo`.
    pub geo: GeoEmbedding,
    /// `blocks.{b}`.
    pub blocks: Vec<Block>,
    /// `out_proj`.
    pub out_proj: Linear,
}

/// Intermediate results of the transformer, kept for parity checks.
#[derive(Debug, Clone, Default)]
pub struct TransformerTrace {
    /// Features after each block, for X and Y.
    pub blocks: Vec<[Feats; 2]>,
}

impl Transformer {
    /// Weights under `transformer`.
    pub fn new(vb: Vb<'_>, cfg: &ModelConfig) -> R<Self> {
        let (l, d, dv) = (cfg.num_levels - 1, cfg.d_model, cfg.d_vector);
        Ok(Self {
            in_proj_s: Linear::new(vb.pp("in_proj_s"), cfg.scalar_dims[l], d, true)?,
            in_proj_v: Linear::new(vb.pp("in_proj_v"), cfg.vector_dims[l], dv, false)?,
            geo: GeoEmbedding::new(vb.pp("geo"), cfg)?,
            blocks: (0..cfg.num_blocks)
                .map(|b| Block::new(vb.pp("blocks").pp(b), cfg))
                .collect::<R<_>>()?,
            out_proj: Linear::new(vb.pp("out_proj"), d, d, true)?,
        })
    }

    /// Input projection of superpoint features.
    pub fn project_in(&self, f: &Feats) -> Feats {
        Feats {
            n: f.n,
            cs: self.in_proj_s.d_out,
            cv: self.in_proj_v.d_out,
            s: self.in_proj_s.forward(&f.s, f.n),
            v: self.in_proj_v.forward_vec(&f.v, f.n),
        }
    }

    /// Normalised output features `(n, d)`.
    pub fn project_out(&self, f: &Feats) -> Vec<f32> {
        let mut o = self.out_proj.forward(&f.s, f.n);
        let d = self.out_proj.d_out;
        for row in o.chunks_exact_mut(d) {
            let nrm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
            for v in row.iter_mut() {
                *v /= nrm;
            }
        }
        o
    }

    /// The part of the transformer that sees one cloud alone: the input projection of its superpoint
    /// features `f` and the first block's [`Block::self_stage`] (`geo`: its [`GeoEmbedding::forward`]).
    pub fn first_self_stage(&self, f: &Feats, geo: &[f32]) -> Feats {
        let mut x = self.project_in(f);
        if let Some(b) = self.blocks.first() {
            b.self_stage(&mut x, geo);
        }
        x
    }

    /// Coarse features `F_x, F_y` from the clouds' [`Transformer::first_self_stage`] outputs `x0, y0` and
    /// geometric embeddings; optionally traced.
    pub fn forward(
        &self,
        x0: &Feats,
        y0: &Feats,
        geo_x: &[f32],
        geo_y: &[f32],
        trace: Option<&mut TransformerTrace>,
    ) -> (Vec<f32>, Vec<f32>) {
        let (mut x, mut y) = (x0.clone(), y0.clone());
        let mut blocks = Vec::new();
        for (k, b) in self.blocks.iter().enumerate() {
            if k == 0 {
                b.pair_stage(&mut x, &mut y);
            } else {
                b.forward(&mut x, &mut y, geo_x, geo_y);
            }
            if trace.is_some() {
                blocks.push([x.clone(), y.clone()]);
            }
        }
        if let Some(t) = trace {
            t.blocks = blocks;
        }
        (self.project_out(&x), self.project_out(&y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::{SplitMix64, VarStore};

    /// `S(u)` of §5.2 into `out (d_g)`, interleaved sin/cos.
    fn sinusoid(g: &GeoEmbedding, u: f32, out: &mut [f32]) {
        for (t, &w) in g.omega.iter().enumerate() {
            let (s, c) = (u as f64 * w as f64).sin_cos();
            (out[2 * t], out[2 * t + 1]) = (s as f32, c as f32);
        }
    }

    /// The literal §5.2 formula (d_g×d_g products of exact sinusoids), the oracle of the tabulated path.
    fn geo_naive(g: &GeoEmbedding, x: &[Point]) -> Vec<f32> {
        let (n, dg) = (x.len(), g.dg);
        let anchors = g.anchors(x);
        let mut out = vec![0.0f32; n * n * dg];
        let mut s = vec![0.0f32; dg];
        for i in 0..n {
            for j in 0..n {
                sinusoid(g, (dist2(&x[i], &x[j]).sqrt() / g.sigma_d) as f32, &mut s);
                let mut r = g.dist_proj.forward(&s, 1);
                let mut best = vec![f32::NEG_INFINITY; dg];
                for &m in &anchors[i] {
                    let a = nalgebra::Vector3::from(x[m]) - nalgebra::Vector3::from(x[i]);
                    let b = nalgebra::Vector3::from(x[j]) - nalgebra::Vector3::from(x[i]);
                    let ang = if i == j {
                        0.0
                    } else {
                        a.cross(&b).norm().atan2(a.dot(&b)).to_degrees() / g.sigma_a
                    };
                    sinusoid(g, ang as f32, &mut s);
                    for (bb, v) in best.iter_mut().zip(g.angle_proj.forward(&s, 1)) {
                        *bb = bb.max(v);
                    }
                }
                if !anchors[i].is_empty() {
                    for (a, b) in r.iter_mut().zip(&best) {
                        *a += *b;
                    }
                }
                out[(i * n + j) * dg..(i * n + j + 1) * dg].copy_from_slice(&r);
            }
        }
        out
    }

    #[test]
    fn geo_embedding_matches_formula() {
        let cfg = ModelConfig::small();
        let store = VarStore::random(9);
        let g = GeoEmbedding::new(store.root().pp("geo"), &cfg).unwrap();
        let mut r = SplitMix64::new(4);
        let x: Vec<Point> = (0..40)
            .map(|_| [r.uniform() * 3.0, r.uniform() * 3.0, r.uniform()])
            .collect();
        let fast = g.forward(&x);
        let slow = geo_naive(&g, &x);
        let worst = fast
            .iter()
            .zip(&slow)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 2e-5, "worst {worst}");
    }

    /// The distance table grows on demand; what a cloud gets does not depend on what ran before it.
    #[test]
    fn geo_embedding_does_not_depend_on_earlier_calls() {
        let cfg = ModelConfig::small();
        let store = VarStore::random(9);
        let mut r = SplitMix64::new(6);
        let mut cloud = |scale: f64, n: usize| -> Vec<Point> {
            (0..n)
                .map(|_| [r.uniform() * scale, r.uniform() * scale, r.uniform()])
                .collect()
        };
        let (small, large) = (cloud(1.0, 20), cloud(8.0, 45));
        let fresh = GeoEmbedding::new(store.root().pp("geo"), &cfg).unwrap();
        let large_first = fresh.forward(&large);
        let used = GeoEmbedding::new(store.root().pp("geo"), &cfg).unwrap();
        let small_first = used.forward(&small);
        assert_eq!(used.forward(&large), large_first);
        assert_eq!(fresh.forward(&small), small_first);
    }

    /// The AVX2 build of the row loop is bitwise the baseline one.
    #[test]
    fn geo_embedding_avx2_matches_baseline_bitwise() {
        let cfg = ModelConfig::small();
        let store = VarStore::random(9);
        let g = GeoEmbedding::new(store.root().pp("geo"), &cfg).unwrap();
        let mut r = SplitMix64::new(5);
        let x: Vec<Point> = (0..57)
            .map(|_| [r.uniform() * 3.0, r.uniform() * 3.0, r.uniform()])
            .collect();
        crate::tensor::set_scalar_only(true);
        let base = g.forward(&x);
        crate::tensor::set_scalar_only(false);
        assert!(g.forward(&x) == base, "AVX2 and baseline geometric embedding differ");
    }
}
