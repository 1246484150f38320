//! Layers of the network: `Linear`, VN-linear, norms, `HybridConv`, `HybridUnary`, `HybridFFN`
//! (docs/MODEL.md §4–5). Each constructor takes a [`Vb`] at its own prefix, so the call tree spells the
//! weight names.

use rayon::prelude::*;

use crate::error::WeightsError;
use crate::geometry::{Knn, Point};
use crate::tensor::{
    add_bias, gemm_seq, layer_norm, layer_norm_row, leaky, matmul_nt, sigmoid, sigmoid_bias_rows, use_avx2,
    vn_norms_point, vn_rms, vn_rms_point,
};
use crate::weights::{Init, Vb};

type R<T> = Result<T, WeightsError>;

/// Scalars `(N, C_s)` and vectors `(N, 3, C_v)` of a point set (see [`crate::tensor`] for the layout).
#[derive(Debug, Clone, PartialEq)]
pub struct Feats {
    /// Number of points.
    pub n: usize,
    /// Scalar channels.
    pub cs: usize,
    /// Vector channels.
    pub cv: usize,
    /// `(N, C_s)` row-major.
    pub s: Vec<f32>,
    /// `(N, 3, C_v)` row-major.
    pub v: Vec<f32>,
}

impl Feats {
    /// Rows `idx` of both parts.
    pub fn gather(&self, idx: &[usize]) -> Feats {
        let mut s = Vec::with_capacity(idx.len() * self.cs);
        let mut v = Vec::with_capacity(idx.len() * 3 * self.cv);
        for &i in idx {
            s.extend_from_slice(&self.s[i * self.cs..(i + 1) * self.cs]);
            v.extend_from_slice(&self.v[i * 3 * self.cv..(i + 1) * 3 * self.cv]);
        }
        Feats {
            n: idx.len(),
            cs: self.cs,
            cv: self.cv,
            s,
            v,
        }
    }

    /// Channel-axis concatenation `[self, other]` of both parts.
    pub fn concat(&self, o: &Feats) -> Feats {
        assert_eq!(self.n, o.n);
        let (cs, cv) = (self.cs + o.cs, self.cv + o.cv);
        let mut s = Vec::with_capacity(self.n * cs);
        let mut v = Vec::with_capacity(self.n * 3 * cv);
        for p in 0..self.n {
            s.extend_from_slice(&self.s[p * self.cs..(p + 1) * self.cs]);
            s.extend_from_slice(&o.s[p * o.cs..(p + 1) * o.cs]);
            for k in 0..3 {
                v.extend_from_slice(&self.v[(p * 3 + k) * self.cv..(p * 3 + k + 1) * self.cv]);
                v.extend_from_slice(&o.v[(p * 3 + k) * o.cv..(p * 3 + k + 1) * o.cv]);
            }
        }
        Feats {
            n: self.n,
            cs,
            cv,
            s,
            v,
        }
    }
}

/// `y = x·Wᵀ + b` with `weight (out, in)` and optional `bias (out)`.
#[derive(Debug, Clone)]
pub struct Linear {
    /// `(out, in)`.
    pub weight: Vec<f32>,
    /// `(out)`.
    pub bias: Option<Vec<f32>>,
    /// Input width.
    pub d_in: usize,
    /// Output width.
    pub d_out: usize,
}

impl Linear {
    /// `vb.weight`, and `vb.bias` when `bias`.
    pub fn new(vb: Vb<'_>, d_in: usize, d_out: usize, bias: bool) -> R<Self> {
        let weight = vb.get(&[d_out, d_in], "weight", Init::Fan(d_in))?;
        let bias = if bias {
            Some(vb.get(&[d_out], "bias", Init::Fan(d_in))?)
        } else {
            None
        };
        Ok(Self {
            weight,
            bias,
            d_in,
            d_out,
        })
    }

    /// Apply to `n` rows of `x`.
    pub fn forward(&self, x: &[f32], n: usize) -> Vec<f32> {
        let mut y = matmul_nt(x, n, self.d_in, &self.weight, self.d_out);
        if let Some(b) = &self.bias {
            add_bias(&mut y, b);
        }
        y
    }

    /// Apply as a VN-linear map to `(N, 3, C_in)` vectors.
    pub fn forward_vec(&self, v: &[f32], n: usize) -> Vec<f32> {
        matmul_nt(v, 3 * n, self.d_in, &self.weight, self.d_out)
    }
}

/// LayerNorm affine parameters (ε = 1e-5).
#[derive(Debug, Clone)]
pub struct LayerNorm {
    /// γ.
    pub weight: Vec<f32>,
    /// β.
    pub bias: Vec<f32>,
}

impl LayerNorm {
    /// `vb.weight`, `vb.bias` of width `d`.
    pub fn new(vb: Vb<'_>, d: usize) -> R<Self> {
        Ok(Self {
            weight: vb.get(&[d], "weight", Init::Around(1.0, 0.1))?,
            bias: vb.get(&[d], "bias", Init::Around(0.0, 0.1))?,
        })
    }
    /// Normalise every row of `(N, d)` in place.
    pub fn forward(&self, x: &mut [f32]) {
        layer_norm(x, self.weight.len(), &self.weight, &self.bias);
    }
    /// Normalise one row in place.
    pub fn forward_row(&self, x: &mut [f32]) {
        layer_norm_row(x, &self.weight, &self.bias);
    }
}

/// VNRMS norm `γ_c V_c / sqrt(mean_c ‖V_c‖² + 1e-6)`.
#[derive(Debug, Clone)]
pub struct VnRms {
    /// γ (C_v).
    pub weight: Vec<f32>,
}

impl VnRms {
    /// `vb.weight` of width `c`.
    pub fn new(vb: Vb<'_>, c: usize) -> R<Self> {
        Ok(Self {
            weight: vb.get(&[c], "weight", Init::Around(1.0, 0.1))?,
        })
    }
    /// Normalise all points of `(N, 3, C)` in place.
    pub fn forward(&self, v: &mut [f32]) {
        vn_rms(v, self.weight.len(), &self.weight);
    }
}

/// Queries per independently processed edge chunk in [`HybridConv`].
const QUERY_CHUNK: usize = 32;

/// Borrowed inputs of one [`HybridConv`] edge chunk.
struct EdgeCtx<'a> {
    qpos: &'a [Point],
    spos: &'a [Point],
    knn: &'a Knn,
    a: &'a [f32],
    b: &'a [f32],
    am: Option<&'a [f32]>,
    bm: Option<&'a [f32]>,
    sca_norm_t: faer::MatRef<'a, f32>,
    gate_t: faer::MatRef<'a, f32>,
    gate_b: &'a [f32],
}

/// `HybridConv` (§4.1): neighbourhood aggregation of scalars and Vector-Neuron vectors.
#[derive(Debug, Clone)]
pub struct HybridConv {
    /// Input scalar / vector channels.
    pub cs_in: usize,
    /// Input vector channels (0 for the stem).
    pub cv_in: usize,
    /// Output scalar channels.
    pub cs: usize,
    /// Output vector channels.
    pub cv: usize,
    /// Neighbourhood radius r (relative vectors are divided by it).
    pub radius: f64,
    vec_nbr: Option<Linear>,
    vec_ctr: Option<Linear>,
    vec_rel: Vec<f32>,
    sca_nbr: Linear,
    sca_ctr: Linear,
    sca_rel: Vec<f32>,
    sca_norm: Linear,
    gate: Linear,
    norm_s: LayerNorm,
    norm_v: VnRms,
}

impl HybridConv {
    /// Weights at prefix `vb` (see the table in §4.1).
    pub fn new(vb: Vb<'_>, (cs_in, cv_in): (usize, usize), (cs, cv): (usize, usize), radius: f64) -> R<Self> {
        let (vec_nbr, vec_ctr) = if cv_in > 0 {
            (
                Some(Linear::new(vb.pp("vec_nbr"), cv_in, cv, false)?),
                Some(Linear::new(vb.pp("vec_ctr"), cv_in, cv, false)?),
            )
        } else {
            (None, None)
        };
        Ok(Self {
            cs_in,
            cv_in,
            cs,
            cv,
            radius,
            vec_nbr,
            vec_ctr,
            vec_rel: vb.pp("vec_rel").get(&[cv, 1], "weight", Init::Fan(1))?,
            sca_nbr: Linear::new(vb.pp("sca_nbr"), cs_in, cs, false)?,
            sca_ctr: Linear::new(vb.pp("sca_ctr"), cs_in, cs, true)?,
            sca_rel: vb.pp("sca_rel").get(&[cs, 1], "weight", Init::Fan(1))?,
            sca_norm: Linear::new(vb.pp("sca_norm"), cv, cs, false)?,
            gate: Linear::new(vb.pp("gate"), cs, cv, true)?,
            norm_s: LayerNorm::new(vb.pp("norm_s"), cs)?,
            norm_v: VnRms::new(vb.pp("norm_v"), cv)?,
        })
    }

    /// Aggregate `sup` (features at `spos`) onto the queries `qpos`. `ctr` holds the queries' own input
    /// features (for strided layers, the features of the query point at the support level). `knn` lists
    /// the neighbours of each query in `spos`. No residual (callers add it for non-strided layers).
    pub fn forward(&self, qpos: &[Point], spos: &[Point], knn: &Knn, sup: &Feats, ctr: &Feats) -> Feats {
        let (nq, ns) = (qpos.len(), spos.len());
        let (cs, cv) = (self.cs, self.cv);
        // Hoisted per-node linear maps (exact: the maps are linear in the gathered features).
        let a = self.sca_nbr.forward(&sup.s, ns); // (Ns, cs)
        let b = self.sca_ctr.forward(&ctr.s, nq); // (Nq, cs) incl. bias
        let am = self.vec_nbr.as_ref().map(|l| l.forward_vec(&sup.v, ns)); // (Ns, 3, cv)
        let bm = self.vec_ctr.as_ref().map(|l| l.forward_vec(&ctr.v, nq)); // (Nq, 3, cv)
        let mut out_s = vec![0.0f32; nq * cs];
        let mut out_v = vec![0.0f32; nq * 3 * cv];
        let b = &b[..];
        let sca_norm_t = faer::MatRef::from_row_major_slice(&self.sca_norm.weight, cs, cv).transpose();
        let gate_t = faer::MatRef::from_row_major_slice(&self.gate.weight, cv, cs).transpose();
        let gate_b: &[f32] = self.gate.bias.as_deref().unwrap_or(&[]);
        out_s
            .par_chunks_mut(QUERY_CHUNK * cs)
            .zip(out_v.par_chunks_mut(QUERY_CHUNK * 3 * cv))
            .enumerate()
            .for_each(|(ci, (os, ov))| {
                let ctx = EdgeCtx {
                    qpos,
                    spos,
                    knn,
                    a: &a,
                    b,
                    am: am.as_deref(),
                    bm: bm.as_deref(),
                    sca_norm_t,
                    gate_t,
                    gate_b,
                };
                #[cfg(target_arch = "x86_64")]
                if use_avx2() {
                    // SAFETY: the CPU supports AVX2 and FMA (`use_avx2` checked it at runtime).
                    return unsafe { self.edge_chunk_avx2(&ctx, ci, os, ov) };
                }
                self.edge_chunk(&ctx, ci, os, ov)
            });
        Feats {
            n: nq,
            cs,
            cv,
            s: out_s,
            v: out_v,
        }
    }

    /// The per-chunk edge loop of [`HybridConv::forward`] (queries `ci·QUERY_CHUNK..`), inlined into the
    /// baseline and the AVX2 entry points (one body, bitwise-identical results: no FMA contraction).
    #[inline(always)]
    fn edge_chunk(&self, c: &EdgeCtx<'_>, ci: usize, os: &mut [f32], ov: &mut [f32]) {
        let (cs, cv) = (self.cs, self.cv);
        let (qpos, spos, knn, a, b) = (c.qpos, c.spos, c.knn, c.a, c.b);
        let (sca_norm_t, gate_t, gate_b) = (c.sca_norm_t, c.gate_t, c.gate_b);
        let k = knn.k;
        let inv_k = 1.0 / k as f32;
        let inv_r = 1.0 / self.radius;
        let q0 = ci * QUERY_CHUNK;
        let nqc = os.len() / cs;
        let e = nqc * k;
        let mut m = vec![0.0f32; e * 3 * cv];
        let mut nrm = vec![0.0f32; e * cv];
        let mut h = vec![0.0f32; e * cs];
        for qi in 0..nqc {
            let q = q0 + qi;
            let bq = &b[q * cs..(q + 1) * cs];
            for (t, &j) in knn.row(q).iter().enumerate() {
                let ed = qi * k + t;
                let d = [
                    (spos[j][0] - qpos[q][0]) * inv_r,
                    (spos[j][1] - qpos[q][1]) * inv_r,
                    (spos[j][2] - qpos[q][2]) * inv_r,
                ];
                let rho = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() as f32;
                let me = &mut m[ed * 3 * cv..(ed + 1) * 3 * cv];
                let vec_rel = &self.vec_rel[..cv];
                for (kk, row) in me.chunks_exact_mut(cv).enumerate() {
                    let dk = d[kk] as f32;
                    if let (Some(am), Some(bm)) = (c.am, c.bm) {
                        let ar = &am[(j * 3 + kk) * cv..(j * 3 + kk + 1) * cv];
                        let br = &bm[(q * 3 + kk) * cv..(q * 3 + kk + 1) * cv];
                        for (((r, &w), &x), &y) in row.iter_mut().zip(vec_rel).zip(ar).zip(br) {
                            *r = w * dk + (x + y);
                        }
                    } else {
                        for (r, &w) in row.iter_mut().zip(vec_rel) {
                            *r = w * dk;
                        }
                    }
                }
                vn_norms_point(me, cv, &mut nrm[ed * cv..(ed + 1) * cv]);
                let he = &mut h[ed * cs..(ed + 1) * cs];
                let aj = &a[j * cs..(j + 1) * cs];
                for (((hv, &x), &y), &w) in he.iter_mut().zip(aj).zip(bq).zip(&self.sca_rel[..cs]) {
                    *hv = x + y + rho * w;
                }
            }
        }
        // h += n · sca_normᵀ ; gate logits = h · gateᵀ
        gemm_seq(&mut h, &nrm, e, cv, sca_norm_t, true);
        let mut g = vec![0.0f32; e * cv];
        gemm_seq(&mut g, &h, e, cs, gate_t, false);
        sigmoid_bias_rows(&mut g, gate_b);
        for qi in 0..nqc {
            let osr = &mut os[qi * cs..(qi + 1) * cs];
            let ovr = &mut ov[qi * 3 * cv..(qi + 1) * 3 * cv];
            for t in 0..k {
                let ed = qi * k + t;
                let he = &h[ed * cs..(ed + 1) * cs];
                for (o, &x) in osr.iter_mut().zip(he) {
                    *o += leaky(x);
                }
                let ge = &g[ed * cv..(ed + 1) * cv];
                let me = &m[ed * 3 * cv..(ed + 1) * 3 * cv];
                for (orow, mrow) in ovr.chunks_exact_mut(cv).zip(me.chunks_exact(cv)) {
                    for ((o, &x), &gg) in orow.iter_mut().zip(mrow).zip(ge.iter()) {
                        *o += gg * x;
                    }
                }
            }
            for x in osr.iter_mut() {
                *x *= inv_k;
            }
            for x in ovr.iter_mut() {
                *x *= inv_k;
            }
            self.norm_s.forward_row(osr);
            vn_rms_point(ovr, cv, &self.norm_v.weight);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn edge_chunk_avx2(&self, c: &EdgeCtx<'_>, ci: usize, os: &mut [f32], ov: &mut [f32]) {
        self.edge_chunk(c, ci, os, ov)
    }
}

/// `HybridUnary` (§4.2): pointwise hybrid layer.
#[derive(Debug, Clone)]
pub struct HybridUnary {
    vec: Linear,
    sca: Linear,
    sca_norm: Linear,
    gate: Linear,
    norm_s: LayerNorm,
    norm_v: VnRms,
}

impl HybridUnary {
    /// Weights at prefix `vb`.
    pub fn new(vb: Vb<'_>, (cs_in, cv_in): (usize, usize), (cs, cv): (usize, usize)) -> R<Self> {
        Ok(Self {
            vec: Linear::new(vb.pp("vec"), cv_in, cv, false)?,
            sca: Linear::new(vb.pp("sca"), cs_in, cs, true)?,
            sca_norm: Linear::new(vb.pp("sca_norm"), cv, cs, false)?,
            gate: Linear::new(vb.pp("gate"), cs, cv, true)?,
            norm_s: LayerNorm::new(vb.pp("norm_s"), cs)?,
            norm_v: VnRms::new(vb.pp("norm_v"), cv)?,
        })
    }

    /// Apply to a point set.
    pub fn forward(&self, x: &Feats) -> Feats {
        let n = x.n;
        let (cs, cv) = (self.sca.d_out, self.vec.d_out);
        let mut m = self.vec.forward_vec(&x.v, n); // (N, 3, cv)
        let mut nrm = vec![0.0f32; n * cv];
        for p in 0..n {
            vn_norms_point(&m[p * 3 * cv..(p + 1) * 3 * cv], cv, &mut nrm[p * cv..(p + 1) * cv]);
        }
        let mut h = self.sca.forward(&x.s, n);
        let hn = self.sca_norm.forward(&nrm, n);
        for (a, b) in h.iter_mut().zip(&hn) {
            *a += *b;
        }
        let g = self.gate.forward(&h, n);
        for v in h.iter_mut() {
            *v = leaky(*v);
        }
        self.norm_s.forward(&mut h);
        for p in 0..n {
            for kk in 0..3 {
                for c in 0..cv {
                    m[(p * 3 + kk) * cv + c] *= sigmoid(g[p * cv + c]);
                }
            }
        }
        self.norm_v.forward(&mut m);
        Feats { n, cs, cv, s: h, v: m }
    }
}

/// `HybridFFN` (§5.4): feed-forward block with residuals on both parts.
#[derive(Debug, Clone)]
pub struct HybridFfn {
    vec_in: Linear,
    vec_out: Linear,
    fc1: Linear,
    fc2: Linear,
    gate: Linear,
    norm_s: LayerNorm,
    norm_v: VnRms,
}

impl HybridFfn {
    /// Weights at prefix `vb` for width d, d_v.
    pub fn new(vb: Vb<'_>, d: usize, dv: usize) -> R<Self> {
        Ok(Self {
            vec_in: Linear::new(vb.pp("vec_in"), dv, dv, false)?,
            vec_out: Linear::new(vb.pp("vec_out"), dv, dv, false)?,
            fc1: Linear::new(vb.pp("fc1"), d + dv, 2 * d, true)?,
            fc2: Linear::new(vb.pp("fc2"), 2 * d, d, true)?,
            gate: Linear::new(vb.pp("gate"), 2 * d, dv, true)?,
            norm_s: LayerNorm::new(vb.pp("norm_s"), d)?,
            norm_v: VnRms::new(vb.pp("norm_v"), dv)?,
        })
    }

    /// Update `x` in place.
    pub fn forward(&self, x: &mut Feats) {
        let (n, d, dv) = (x.n, x.cs, x.cv);
        let vi = self.vec_in.forward_vec(&x.v, n);
        let mut cat = vec![0.0f32; n * (d + dv)];
        for p in 0..n {
            cat[p * (d + dv)..p * (d + dv) + d].copy_from_slice(&x.s[p * d..(p + 1) * d]);
            vn_norms_point(
                &vi[p * 3 * dv..(p + 1) * 3 * dv],
                dv,
                &mut cat[p * (d + dv) + d..(p + 1) * (d + dv)],
            );
        }
        let mut h = self.fc1.forward(&cat, n);
        for v in h.iter_mut() {
            *v = v.max(0.0);
        }
        let f2 = self.fc2.forward(&h, n);
        for (a, b) in x.s.iter_mut().zip(&f2) {
            *a += *b;
        }
        self.norm_s.forward(&mut x.s);
        let g = self.gate.forward(&h, n);
        let vo = self.vec_out.forward_vec(&x.v, n);
        for p in 0..n {
            for kk in 0..3 {
                for c in 0..dv {
                    let i = (p * 3 + kk) * dv + c;
                    x.v[i] += sigmoid(g[p * dv + c]) * vo[i];
                }
            }
        }
        self.norm_v.forward(&mut x.v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::knn;
    use crate::weights::{SplitMix64, VarStore};

    /// The AVX2 build of the edge loop is bitwise the baseline one (and both are independent of threads).
    #[test]
    fn hybrid_conv_avx2_matches_baseline_bitwise() {
        let mut r = SplitMix64::new(7);
        let pts: Vec<Point> = (0..700)
            .map(|_| [r.uniform(), r.uniform(), r.uniform() * 0.2])
            .collect();
        let nn = knn(&pts, &pts, 16);
        let store = VarStore::random(3);
        for (cin, cout) in [((1, 0), (32, 8)), ((64, 16), (96, 24))] {
            let conv = HybridConv::new(store.root().pp(format!("c{}", cout.0)), cin, cout, 0.1).unwrap();
            let n = pts.len();
            let mut f = |len: usize| (0..len).map(|_| r.uniform() as f32 * 2.0 - 1.0).collect::<Vec<f32>>();
            let x = Feats {
                n,
                cs: cin.0,
                cv: cin.1,
                s: f(n * cin.0),
                v: f(n * 3 * cin.1),
            };
            crate::tensor::set_scalar_only(true);
            let base = conv.forward(&pts, &pts, &nn, &x, &x);
            crate::tensor::set_scalar_only(false);
            let fast = conv.forward(&pts, &pts, &nn, &x, &x);
            assert!(
                base.s == fast.s && base.v == fast.v,
                "AVX2 and baseline HybridConv differ"
            );
            let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
            assert_eq!(pool.install(|| conv.forward(&pts, &pts, &nn, &x, &x)), fast);
        }
    }
}
