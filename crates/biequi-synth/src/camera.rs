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

/// Casts one frame. `pose` is `T_world_cam`; `phase` is the index of the cast frame (selects the pixel-grid
/// offset). Calls `emit` with each valid point in camera coordinates, in row-major pixel order.
pub fn render_frame(bvh: &Bvh, cam: &CameraConfig, pose: &Isometry3<f64>, phase: usize, rng: &mut SplitMix64, mut emit: impl FnMut(V3)) {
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
                if !((zn - z).abs() <= thr) {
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
            let zm = cam.measure(z, rng);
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

    /// A camera 2 m in front of a wall, looking straight at it: depth is 2 m everywhere, the noise has the
    /// stated σ, quantised depths lie on the disparity lattice, and a wall seen at 85° gives no returns.
    #[test]
    fn wall_depth_noise_and_grazing() {
        let wall = Primitive::aabox(V3::new(-10.0, 2.0, -10.0), V3::new(10.0, 2.1, 10.0));
        let bvh = Bvh::build(vec![wall]);
        // Camera z (forward) = world +y; camera x = world +x; camera y (down) = world −z.
        let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0));
        let pose = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.0), UnitQuaternion::from_rotation_matrix(&r));
        let mut rng = SplitMix64::new(1);
        let cam = CameraConfig { disparity_subpixel: 0.0, base_dropout: 0.0, ..Default::default() };
        let mut zs = Vec::new();
        render_frame(&bvh, &cam, &pose, 0, &mut rng, |p| zs.push(p.z));
        assert!(zs.len() > 70_000, "{}", zs.len());
        let mean = zs.iter().sum::<f64>() / zs.len() as f64;
        let sd = (zs.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / zs.len() as f64).sqrt();
        assert!((mean - 2.0).abs() < 1e-3, "mean {mean}");
        assert!((sd - 0.0015 * 4.0).abs() < 3e-4, "sd {sd}");
        // Quantised: every depth is fx·b / (k / 8).
        let camq = CameraConfig::default();
        render_frame(&bvh, &camq, &pose, 1, &mut rng, |p| {
            let d8 = camq.fx * camq.baseline / p.z * 8.0;
            assert!((d8 - d8.round()).abs() < 1e-6);
        });
        // Grazing: rotate the camera 85° about world z; the wall is then seen at ≥ 85° incidence near the centre.
        let yaw = UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), 85f64.to_radians());
        let pose2 = Isometry3::from_parts(pose.translation, yaw * pose.rotation);
        let mut n_centre = 0;
        render_frame(&bvh, &cam, &pose2, 0, &mut rng, |p| {
            if p.x.abs() / p.z < 0.05 {
                n_centre += 1;
            }
        });
        assert_eq!(n_centre, 0);
    }
}
