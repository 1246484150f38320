//! A simulated structured-light depth camera (Kinect v1-like) that ray-casts the scene.
//!
//! Camera coordinates follow 3DMatch and the Kinect: x right, y down, z forward (metres). The sensor model,
//! applied per pixel in this order:
//! 1. exact ray cast from the optical centre through the pixel at `(u, v)`, giving the true depth `z`;
//! 2. no return where nothing is hit, where `z` is outside `[min_depth, max_depth]`, where the angle of
//!    incidence exceeds `max_incidence_deg`, at depth discontinuities (a 4-neighbour on the cast grid whose
//!    true depth differs by more than `edge_jump + edge_jump_rel · z`, or that sees nothing), with probability
//!    `base_dropout`, and with the hit material's own dropout (dark or glossy surfaces);
//! 3. Gaussian depth noise with `σ(z) = noise_z2 · z²` (1.5 mm at 1 m by default);
//! 4. Kinect-style quantisation in disparity: `d = fx · baseline / z` is rounded to `1 / disparity_subpixel`
//!    pixel and converted back, so the depth step grows as `z² / (fx · baseline · subpixel)` (2.8 mm at 1 m,
//!    4.6 cm at 4 m with the defaults); `disparity_subpixel = 0` turns quantisation off.
//!
//! For speed the camera casts every `pixel_stride`-th pixel in each direction; the grid offset cycles over
//! the `pixel_stride²` phases from one cast frame to the next, so a fragment still samples the full
//! 640 × 480 lattice. Fragments are thinned to ~6 mm afterwards, so nothing that survives thinning is lost.

use crate::bvh::Bvh;
use crate::geom::{Ray, V3};
use crate::rng::SplitMix64;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// Intrinsics and sensor model. Defaults: a Kinect v1 at 640 × 480.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CameraConfig {
    /// Image width and height in pixels (640 × 480).
    pub width: u32,
    pub height: u32,
    /// Focal lengths and principal point in pixels (585, 585, 320, 240).
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Valid depth range in metres (0.4 – 5.0).
    pub min_depth: f64,
    pub max_depth: f64,
    /// Depth noise: σ(z) = noise_z2 · z² metres (0.0015).
    pub noise_z2: f64,
    /// Projector–camera baseline in metres for disparity quantisation (0.075).
    pub baseline: f64,
    /// Disparity resolution, steps per pixel (8: Kinect's 1/8-pixel sub-pixel disparity); 0 = no quantisation.
    pub disparity_subpixel: f64,
    /// No return beyond this angle of incidence, in degrees (78).
    pub max_incidence_deg: f64,
    /// Depth discontinuity that blanks both sides: absolute part in metres (0.04) ...
    pub edge_jump: f64,
    /// ... plus this fraction of the depth (0.02).
    pub edge_jump_rel: f64,
    /// Probability of a missing return anywhere (0.01).
    pub base_dropout: f64,
    /// Cast every n-th pixel in u and v (2), cycling the phase over frames.
    pub pixel_stride: u32,
    /// Raw measurements that each cast sample stands for and averages, as TSDF fusion of all the
    /// fragment's frames at full resolution would (0 = set it to `frame_stride · pixel_stride²`, 20 with
    /// the defaults; 1 = raw single-frame depth). See [`CameraConfig::measure_fused`].
    pub fusion_average: u32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            fx: 585.0,
            fy: 585.0,
            cx: 320.0,
            cy: 240.0,
            min_depth: 0.4,
            max_depth: 5.0,
            noise_z2: 0.0015,
            baseline: 0.075,
            disparity_subpixel: 8.0,
            max_incidence_deg: 78.0,
            edge_jump: 0.04,
            edge_jump_rel: 0.02,
            base_dropout: 0.01,
            pixel_stride: 2,
            fusion_average: 0,
        }
    }
}

impl CameraConfig {
    /// A noise-free camera: no noise, no quantisation, no random dropout (edges and grazing still apply).
    pub fn noise_free(mut self) -> Self {
        self.noise_z2 = 0.0;
        self.disparity_subpixel = 0.0;
        self.base_dropout = 0.0;
        self
    }

    /// The mean of `k` independent raw measurements of true depth `z`. For `k = 1` this is [`Self::measure`];
    /// for larger `k` the exact mean and variance of one quantised noisy measurement are summed over the
    /// disparity levels within ±5σ, and the result is that mean plus Gaussian noise of variance `var / k`
    /// (central limit). The quantisation bias survives averaging, as it does in TSDF fusion.
    pub fn measure_fused(&self, z: f64, k: u32, rng: &mut SplitMix64) -> f64 {
        if k <= 1 || self.noise_z2 <= 0.0 {
            return self.measure(z, rng);
        }
        if self.disparity_subpixel <= 0.0 {
            return z + self.noise_z2 * z * z * rng.normal() / (k as f64).sqrt();
        }
        // Depth noise σ_z = c·z² is, to first order, disparity noise σ_d = c·fx·b, the same at any depth.
        let kb = self.fx * self.baseline;
        let d = kb / z;
        let sd = self.noise_z2 * kb;
        let step = 1.0 / self.disparity_subpixel;
        let lo = ((d - 5.0 * sd) / step).floor() as i64;
        let hi = ((d + 5.0 * sd) / step).ceil() as i64;
        let (mut m1, mut m2, mut mass) = (0.0, 0.0, 0.0);
        for j in lo..=hi {
            let dj = j as f64 * step;
            if dj <= 0.0 {
                continue;
            }
            let p = phi((dj + 0.5 * step - d) / sd) - phi((dj - 0.5 * step - d) / sd);
            let zj = kb / dj;
            m1 += p * zj;
            m2 += p * zj * zj;
            mass += p;
        }
        let mean = m1 / mass;
        let var = (m2 / mass - mean * mean).max(0.0);
        mean + (var / k as f64).sqrt() * rng.normal()
    }

    /// Measured depth for true depth `z`: noise then disparity quantisation.
    pub fn measure(&self, z: f64, rng: &mut SplitMix64) -> f64 {
        let mut zm = z;
        if self.noise_z2 > 0.0 {
            zm += self.noise_z2 * z * z * rng.normal();
        }
        if self.disparity_subpixel > 0.0 {
            let k = self.fx * self.baseline;
            let d = (k / zm * self.disparity_subpixel).round() / self.disparity_subpixel;
            zm = k / d;
        }
        zm
    }
}

/// [`CameraConfig::measure_fused`] made fast: the first two moments of the quantisation offset
/// `δ = d_q − d` depend only on where `d` falls between two disparity levels, so they are tabulated once
/// (1024 bins, linear interpolation) and carried to depth with `Z = fx·b/(d + δ)` to second order
/// (relative error ~ (δ/d)³, below 1e-5 inside the 5 m range).
#[derive(Clone, Debug)]
pub struct FusedNoise {
    k: u32,
    kb: f64,
    step: f64,
    /// E[δ] and E[δ²] in disparity pixels at fractional positions 0, 1/N, ..., 1.
    table: Vec<(f64, f64)>,
}

const FUSED_BINS: usize = 1024;

impl FusedNoise {
    /// `None` when the exact per-sample path should be used (k ≤ 1, no noise or no quantisation).
    pub fn new(cam: &CameraConfig, k: u32) -> Option<Self> {
        if k <= 1 || cam.noise_z2 <= 0.0 || cam.disparity_subpixel <= 0.0 {
            return None;
        }
        let kb = cam.fx * cam.baseline;
        let sd = cam.noise_z2 * kb;
        let step = 1.0 / cam.disparity_subpixel;
        let reach = (5.0 * sd / step).ceil() as i64 + 1;
        let table = (0..=FUSED_BINS)
            .map(|b| {
                // d sits a fraction `f` of a step above level 0.
                let d = b as f64 / FUSED_BINS as f64 * step;
                let (mut m1, mut m2, mut mass) = (0.0, 0.0, 0.0);
                for j in -reach..=reach + 1 {
                    let dj = j as f64 * step;
                    let p = phi((dj + 0.5 * step - d) / sd) - phi((dj - 0.5 * step - d) / sd);
                    m1 += p * (dj - d);
                    m2 += p * (dj - d) * (dj - d);
                    mass += p;
                }
                (m1 / mass, m2 / mass)
            })
            .collect();
        Some(FusedNoise { k, kb, step, table })
    }

    pub fn sample(&self, z: f64, rng: &mut SplitMix64) -> f64 {
        let d = self.kb / z;
        let x = d / self.step;
        let f = (x - x.floor()) * FUSED_BINS as f64;
        let b = (f as usize).min(FUSED_BINS - 1);
        let w = f - b as f64;
        let (a0, a1) = self.table[b];
        let (b0, b1) = self.table[b + 1];
        let e1 = a0 + w * (b0 - a0);
        let e2 = a1 + w * (b1 - a1);
        // Z = kb/(d+δ) ≈ (kb/d)(1 − δ/d + δ²/d²).
        let z0 = self.kb / d;
        let mean = z0 * (1.0 - e1 / d + e2 / (d * d));
        let var = (z0 / d).powi(2) * (e2 - e1 * e1).max(0.0);
        mean + (var / self.k as f64).sqrt() * rng.normal()
    }
}

/// Standard normal CDF, via the complementary error function (Numerical Recipes' erfc, |ε| < 1.2e-7).
fn phi(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * z);
    let erfc = t
        * (-z * z - 1.26551223
            + t * (1.00002368
                + t * (0.37409196
                    + t * (0.09678418
                        + t * (-0.18628806
                            + t * (0.27886807
                                + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277)))))))))
            .exp();
    if x >= 0.0 {
        1.0 - 0.5 * erfc
    } else {
        0.5 * erfc
    }
}

/// Casts one frame. `pose` is `T_world_cam`; `phase` is the index of the cast frame (selects the pixel-grid
/// offset). Calls `emit` with each valid point in camera coordinates, in row-major pixel order.
pub fn render_frame(
    bvh: &Bvh,
    cam: &CameraConfig,
    pose: &Isometry3<f64>,
    phase: usize,
    fusion: Option<&FusedNoise>,
    rng: &mut SplitMix64,
    mut emit: impl FnMut(V3),
) {
    let s = cam.pixel_stride.max(1) as usize;
    let ou = phase % s;
    let ov = (phase / s) % s;
    let nu = (cam.width as usize).saturating_sub(ou).div_ceil(s);
    let nv = (cam.height as usize).saturating_sub(ov).div_ceil(s);
    let rot = pose.rotation.to_rotation_matrix();
    let origin = pose.translation.vector;
    let cos_max = cam.max_incidence_deg.to_radians().cos();
    // Pass 1: true depth (INF for no hit) and validity before edge tests.
    let mut z_true = vec![f64::INFINITY; nu * nv];
    let mut ok = vec![false; nu * nv];
    for j in 0..nv {
        let v = (ov + j * s) as f64;
        for i in 0..nu {
            let u = (ou + i * s) as f64;
            let dc = V3::new((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
            let len = dc.norm();
            let d = rot * (dc / len);
            let ray = Ray { o: origin, d };
            if let Some(hit) = bvh.intersect(&ray, 1e-6, cam.max_depth * len * 1.2 + 0.1) {
                let z = hit.t / len;
                z_true[j * nu + i] = z;
                let cos_inc = -hit.n.dot(&d);
                let drop_mat = bvh.prims[hit.prim as usize].dropout as f64;
                let keep_mat = drop_mat <= 0.0 || !rng.chance(drop_mat);
                ok[j * nu + i] = z >= cam.min_depth && z <= cam.max_depth && cos_inc >= cos_max && keep_mat;
            }
        }
    }
    // Pass 2: depth discontinuities, random dropout, noise and quantisation.
    for j in 0..nv {
        let v = (ov + j * s) as f64;
        for i in 0..nu {
            let k = j * nu + i;
            if !ok[k] {
                continue;
            }
            let z = z_true[k];
            let thr = cam.edge_jump + cam.edge_jump_rel * z;
            let mut edge = false;
            for (di, dj) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let ii = i as i64 + di;
                let jj = j as i64 + dj;
                if ii < 0 || jj < 0 || ii >= nu as i64 || jj >= nv as i64 {
                    continue;
                }
                let zn = z_true[jj as usize * nu + ii as usize];
                // An infinite neighbour (no hit) counts as a jump.
                let near = (zn - z).abs() <= thr;
                if !near {
                    edge = true;
                    break;
                }
            }
            if edge {
                continue;
            }
            if cam.base_dropout > 0.0 && rng.chance(cam.base_dropout) {
                continue;
            }
            let zm = match fusion {
                Some(f) => f.sample(z, rng),
                None => cam.measure(z, rng),
            };
            if !(zm >= cam.min_depth && zm <= cam.max_depth) {
                continue;
            }
            let u = (ou + i * s) as f64;
            emit(V3::new((u - cam.cx) / cam.fx * zm, (v - cam.cy) / cam.fy * zm, zm));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Primitive;
    use nalgebra::{Rotation3, Translation3, UnitQuaternion};

    #[test]
    fn fused_measurement_matches_averaged_raw_measurements() {
        let cam = CameraConfig::default();
        let mut rng = SplitMix64::new(9);
        let fast = FusedNoise::new(&cam, 20).unwrap();
        for z in [0.8, 1.7, 3.3, 4.9] {
            let n = 20_000;
            let k = 20;
            let (mut a1, mut a2, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0);
            for _ in 0..n {
                let avg = (0..k).map(|_| cam.measure(z, &mut rng)).sum::<f64>() / k as f64;
                let f = fast.sample(z, &mut rng);
                let _ = cam.measure_fused(z, k, &mut rng);
                a1 += avg;
                a2 += avg * avg;
                b1 += f;
                b2 += f * f;
            }
            let (ma, mb) = (a1 / n as f64, b1 / n as f64);
            let (sa, sb) = ((a2 / n as f64 - ma * ma).sqrt(), (b2 / n as f64 - mb * mb).sqrt());
            assert!((ma - mb).abs() < 0.05 * sa + 1e-5, "z {z}: mean {ma} vs {mb}");
            assert!((sa / sb - 1.0).abs() < 0.05, "z {z}: sd {sa} vs {sb}");
        }
    }

    /// A camera 2 m in front of a wall, looking straight at it: depth is 2 m everywhere, the noise has the
    /// stated σ, quantised depths lie on the disparity lattice, and a wall seen at 85° gives no returns.
    #[test]
    fn wall_depth_noise_and_grazing() {
        let wall = Primitive::aabox(V3::new(-10.0, 2.0, -10.0), V3::new(10.0, 2.1, 10.0));
        let bvh = Bvh::build(vec![wall]);
        // Camera z (forward) = world +y; camera x = world +x; camera y (down) = world −z.
        let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0));
        let pose = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.0),
            UnitQuaternion::from_rotation_matrix(&r),
        );
        let mut rng = SplitMix64::new(1);
        let cam = CameraConfig {
            disparity_subpixel: 0.0,
            base_dropout: 0.0,
            ..Default::default()
        };
        let mut zs = Vec::new();
        render_frame(&bvh, &cam, &pose, 0, None, &mut rng, |p| zs.push(p.z));
        assert!(zs.len() > 70_000, "{}", zs.len());
        let mean = zs.iter().sum::<f64>() / zs.len() as f64;
        let sd = (zs.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / zs.len() as f64).sqrt();
        assert!((mean - 2.0).abs() < 1e-3, "mean {mean}");
        assert!((sd - 0.0015 * 4.0).abs() < 3e-4, "sd {sd}");
        // Quantised: every depth is fx·b / (k / 8).
        let camq = CameraConfig::default();
        render_frame(&bvh, &camq, &pose, 1, None, &mut rng, |p| {
            let d8 = camq.fx * camq.baseline / p.z * 8.0;
            assert!((d8 - d8.round()).abs() < 1e-6);
        });
        // Grazing: rotate the camera 85° about world z; the wall is then seen at ≥ 85° incidence near the centre.
        let yaw = UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), 85f64.to_radians());
        let pose2 = Isometry3::from_parts(pose.translation, yaw * pose.rotation);
        let mut n_centre = 0;
        render_frame(&bvh, &cam, &pose2, 0, None, &mut rng, |p| {
            if p.x.abs() / p.z < 0.05 {
                n_centre += 1;
            }
        });
        assert_eq!(n_centre, 0);
    }
}
