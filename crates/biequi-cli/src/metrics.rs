//! Registration error measures: the official 3DMatch success test, RRE, RTE, inlier ratio.

use nalgebra::{Matrix3, Matrix4, Matrix6, Rotation3, UnitQuaternion, Vector3, Vector6};

/// A row-major 4×4 homogeneous transform.
pub type T4 = [[f64; 4]; 4];

pub fn to_m4(t: &T4) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| t[r][c])
}

pub fn from_m4(m: &Matrix4<f64>) -> T4 {
    let mut t = [[0.0; 4]; 4];
    for (r, row) in t.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    t
}

/// The nearest rotation (SVD projection onto SO(3)); gt.log rotations are off by up to 5e-4.
pub fn project_so3(r: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = r.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let d = (u * vt).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt
}

/// Rigid inverse of a homogeneous transform whose rotation block is projected onto SO(3).
pub fn rigid(t: &T4) -> Matrix4<f64> {
    let m = to_m4(t);
    let r = project_so3(&m.fixed_view::<3, 3>(0, 0).into_owned());
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&m.fixed_view::<3, 1>(0, 3));
    out
}

pub fn rigid_inverse(m: &Matrix4<f64>) -> Matrix4<f64> {
    let r = m.fixed_view::<3, 3>(0, 0).transpose();
    let t = -(r * m.fixed_view::<3, 1>(0, 3));
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    out
}

/// The official 3DMatch error `eᵀ Σ e / Σ₀₀` with `e = [Δt; q_xyz(ΔR)]`, ΔT = T_gt⁻¹·T_est, q the unit
/// quaternion of the active rotation ΔR with w ≥ 0. (The official MATLAB code writes `−q_xyz` of
/// `dcm2quat(ΔR)`; `dcm2quat` reads ΔR as a direction cosine matrix, i.e. returns the conjugate, so the
/// two agree.) Success when the error is below `0.2²` (m², 3DMatch scale).
pub fn transform_error(t_gt: &T4, t_est: &T4, info: &[[f64; 6]; 6]) -> f64 {
    let d = rigid_inverse(&rigid(t_gt)) * rigid(t_est);
    let r = Rotation3::from_matrix_unchecked(d.fixed_view::<3, 3>(0, 0).into_owned());
    let mut q = *UnitQuaternion::from_rotation_matrix(&r).quaternion();
    if q.w < 0.0 {
        q = -q;
    }
    let e = Vector6::new(d[(0, 3)], d[(1, 3)], d[(2, 3)], q.i, q.j, q.k);
    let s = Matrix6::from_fn(|r, c| info[r][c]);
    (e.transpose() * s * e)[(0, 0)] / info[0][0]
}

/// Mean squared distance between the source points mapped by the estimate and by the ground truth
/// (the squared RMSE of the registration), for pair lists without a `gt.info`.
pub fn point_mse(t_gt: &T4, t_est: &T4, source: &[[f64; 3]]) -> f64 {
    let d2 = |p: &[f64; 3]| {
        let (a, b) = (apply(t_gt, p), apply(t_est, p));
        (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>()
    };
    source.iter().map(d2).sum::<f64>() / source.len().max(1) as f64
}

/// Relative rotation error in degrees: arccos((tr(R_estᵀ R_gt) − 1) / 2).
pub fn rre_deg(t_gt: &T4, t_est: &T4) -> f64 {
    let (g, e) = (rigid(t_gt), rigid(t_est));
    let r = e.fixed_view::<3, 3>(0, 0).transpose() * g.fixed_view::<3, 3>(0, 0);
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Relative translation error ‖t_gt − t_est‖.
pub fn rte(t_gt: &T4, t_est: &T4) -> f64 {
    ((0..3).map(|k| (t_gt[k][3] - t_est[k][3]).powi(2)).sum::<f64>()).sqrt()
}

/// How far apart two transforms are: the rotation angle between them in degrees, from
/// 2·asin(‖R_a − R_b‖_F / √8) (exactly 0 for equal rotations and precise for tiny angles, unlike
/// [`rre_deg`]'s arccos), and the translation distance.
pub fn deviation(a: &T4, b: &T4) -> (f64, f64) {
    let frobenius = (0..3)
        .flat_map(|r| (0..3).map(move |c| (a[r][c] - b[r][c]).powi(2)))
        .sum::<f64>()
        .sqrt();
    let angle = 2.0 * (frobenius / 8f64.sqrt()).min(1.0).asin();
    (angle.to_degrees(), rte(a, b))
}

/// Apply a homogeneous transform to a point.
pub fn apply(t: &T4, p: &[f64; 3]) -> [f64; 3] {
    let mut o = [0.0; 3];
    for (k, v) in o.iter_mut().enumerate() {
        *v = t[k][0] * p[0] + t[k][1] * p[1] + t[k][2] * p[2] + t[k][3];
    }
    o
}

/// How many `(ref, src)` pairs have ‖ref − T_gt·src‖ < radius: the true correspondences.
pub fn true_correspondences(t_gt: &T4, pairs: impl Iterator<Item = ([f64; 3], [f64; 3])>, radius: f64) -> usize {
    pairs
        .filter(|(x, y)| {
            let z = apply(t_gt, y);
            (0..3).map(|i| (x[i] - z[i]).powi(2)).sum::<f64>() < radius * radius
        })
        .count()
}

/// Rotation by `angle` radians about a unit `axis`, as a homogeneous transform.
pub fn rotation(axis: [f64; 3], angle: f64) -> T4 {
    let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::from(axis)), angle);
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
    from_m4(&m)
}

pub fn mul(a: &T4, b: &T4) -> T4 {
    from_m4(&(to_m4(a) * to_m4(b)))
}

pub fn inv(a: &T4) -> T4 {
    from_m4(&rigid_inverse(&to_m4(a)))
}

/// Area under the ROC curve of `(score, positive)` pairs: the probability that a random positive scores
/// above a random negative, ties counting half. None without both classes.
pub fn auroc(scored: &[(f64, bool)]) -> Option<f64> {
    let mut v = scored.to_vec();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let positives = v.iter().filter(|s| s.1).count();
    let negatives = v.len() - positives;
    if positives == 0 || negatives == 0 {
        return None;
    }
    // Sum of the positives' ranks (1-based, ties share their mean rank): Mann–Whitney U.
    let (mut rank_sum, mut i) = (0.0, 0);
    while i < v.len() {
        let j = i + v[i..].iter().take_while(|s| s.0 == v[i].0).count();
        let mean_rank = (i + 1 + j) as f64 / 2.0;
        rank_sum += mean_rank * v[i..j].iter().filter(|s| s.1).count() as f64;
        i = j;
    }
    let p = positives as f64;
    Some((rank_sum - p * (p + 1.0) / 2.0) / (p * negatives as f64))
}

/// Expected calibration error of `(probability, outcome)` pairs over `bins` equal-width bins of the
/// probability: the count-weighted mean of |mean probability − success rate| per bin (0 when empty).
pub fn expected_calibration_error(scored: &[(f64, bool)], bins: usize) -> f64 {
    let mut sums = vec![(0usize, 0.0, 0.0); bins];
    for &(p, ok) in scored {
        let b = ((p * bins as f64) as usize).min(bins - 1);
        sums[b].0 += 1;
        sums[b].1 += p;
        sums[b].2 += ok as u8 as f64;
    }
    let n = scored.len().max(1) as f64;
    sums.iter()
        .filter(|s| s.0 > 0)
        .map(|&(_, p, k)| (p - k).abs() / n)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(n: f64) -> [[f64; 6]; 6] {
        let mut m = [[0.0; 6]; 6];
        for (k, row) in m.iter_mut().enumerate() {
            row[k] = n;
        }
        m
    }

    #[test]
    fn error_of_pure_translation_and_rotation() {
        let gt = mul(
            &rotation([0.3, -1.0, 0.2], 1.1),
            &[
                [1.0, 0.0, 0.0, 0.5],
                [0.0, 1.0, 0.0, -2.0],
                [0.0, 0.0, 1.0, 1.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
        );
        assert!(transform_error(&gt, &gt, &info(5000.0)) < 1e-20);
        // est = gt · (shift by 0.1 m along x): ΔT = that shift, error = 0.01 with Σ ∝ I.
        let shift = [
            [1.0, 0.0, 0.0, 0.1],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let est = mul(&gt, &shift);
        assert!((transform_error(&gt, &est, &info(5000.0)) - 0.01).abs() < 1e-12);
        assert!((rte(&gt, &est) - 0.1).abs() < 1e-12);
        // ΔR = 10° about z: q_xyz = (0, 0, sin 5°).
        let est = mul(&gt, &rotation([0.0, 0.0, 1.0], 10f64.to_radians()));
        let want = 5f64.to_radians().sin().powi(2);
        assert!((transform_error(&gt, &est, &info(1.0)) - want).abs() < 1e-12);
        assert!((rre_deg(&gt, &est) - 10.0).abs() < 1e-9);
    }

    #[test]
    fn quaternion_sign_convention_matters_with_cross_terms() {
        // Σ with a translation–rotation cross term: the sign of q_xyz enters. Rotation +θ about z and a
        // translation +a along z give e = (0, 0, a, 0, 0, sin(θ/2)) and error = a² + s² + 2·c·a·s.
        let mut s = info(1.0);
        s[2][5] = 0.5;
        s[5][2] = 0.5;
        let gt = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let mut est = rotation([0.0, 0.0, 1.0], 0.2);
        est[2][3] = 0.1;
        let q = 0.1f64.sin();
        let want = 0.01 + q * q + 2.0 * 0.5 * 0.1 * q;
        assert!((transform_error(&gt, &est, &s) - want).abs() < 1e-12);
    }

    #[test]
    fn deviation_is_exact_for_equal_and_tiny_rotations() {
        let a = rotation([1.0, 2.0, 3.0], 0.4);
        assert_eq!(deviation(&a, &a), (0.0, 0.0));
        let mut b = mul(&a, &rotation([0.0, 1.0, 0.0], 1e-9));
        b[2][3] += 3e-7;
        let (deg, dist) = deviation(&a, &b);
        assert!(
            (deg.to_radians() - 1e-9).abs() < 1e-15 && (dist - 3e-7).abs() < 1e-15,
            "{deg} {dist}"
        );
    }

    #[test]
    fn projection_and_inlier_ratio() {
        let mut r = rotation([1.0, 1.0, 0.0], 0.7);
        r[0][0] += 4e-4;
        let p = project_so3(&to_m4(&r).fixed_view::<3, 3>(0, 0).into_owned());
        assert!((p * p.transpose() - Matrix3::identity()).norm() < 1e-12);
        let id = inv(&inv(&rotation([0.0, 1.0, 0.0], 0.3)));
        let pairs = vec![([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), ([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])];
        let t = inv(&id);
        let back = mul(&t, &id);
        assert!((0..4).all(|i| (back[i][i] - 1.0).abs() < 1e-12));
        assert_eq!(
            true_correspondences(
                &[
                    [1.0, 0.0, 0.0, 0.0],
                    [0.0, 1.0, 0.0, 0.0],
                    [0.0, 0.0, 1.0, 0.0],
                    [0.0, 0.0, 0.0, 1.0]
                ],
                pairs.into_iter(),
                0.1
            ),
            1
        );
    }

    #[test]
    fn auroc_counts_ordered_pairs_and_ties_half() {
        assert_eq!(auroc(&[(0.9, true), (0.1, false)]), Some(1.0));
        assert_eq!(auroc(&[(0.1, true), (0.9, false)]), Some(0.0));
        assert_eq!(auroc(&[(0.5, true), (0.5, false)]), Some(0.5));
        // 2 positives × 2 negatives: 3 of 4 pairs ordered, the tie with 0.4 counts half.
        let s = [(0.8, true), (0.4, true), (0.4, false), (0.2, false)];
        assert_eq!(auroc(&s), Some(3.5 / 4.0));
        assert_eq!(auroc(&[(0.3, true)]), None);
    }

    #[test]
    fn calibration_error_of_binned_probabilities() {
        // Bin [0.2, 0.3): mean 0.25, 1 of 2 right → |0.25 − 0.5|; bin [0.9, 1]: 1.0 and right → 0.
        let s = [(0.2, true), (0.3 - 1e-9, false), (1.0, true)];
        let e = expected_calibration_error(&s, 10);
        assert!((e - 2.0 / 3.0 * (0.5 - (0.5 - 1e-9) / 2.0)).abs() < 1e-12, "{e}");
        let e = expected_calibration_error(&[(0.7, true), (0.7, false), (0.7, true)], 10);
        assert!((e - (0.7 - 2.0 / 3.0)).abs() < 1e-12, "{e}");
    }
}
