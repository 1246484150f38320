//! The last stage: trimmed point-to-point ICP from the local-to-global transform, on the two clouds the
//! model saw (model frame). Thinning the inputs to the training density costs fine-matching accuracy
//! (models/README.md, "Input density"); ICP on the same clouds recovers it without changing which hypothesis
//! won. Exact nearest neighbours and Kabsch commute with rigid motions, so the stage stays equivariant.

use crate::geometry::{kabsch, knn_with, KnnIndex, Point, Rigid};

/// Step size (model units) below which ICP stops.
pub const CONVERGED: f64 = 1e-7;

/// Refine `init` (`reference ≈ T · source`): each iteration pairs every moved source point with its nearest
/// reference point, keeps the pairs closer than `radius`, and solves Kabsch on them. Stops after
/// `iterations`, when a step is below [`CONVERGED`] (`‖R_step − I‖_F + ‖t_step‖`, pose-invariant; kept pairs
/// that repeat give a step of exactly 0), or when fewer than 3 pairs remain.
pub fn icp(reference: &[Point], source: &[Point], init: &Rigid, radius: f64, iterations: usize) -> Rigid {
    let index = KnnIndex::new(reference);
    let r2 = radius * radius;
    let mut t = *init;
    for _ in 0..iterations {
        let moved: Vec<Point> = source.iter().map(|p| t.apply(p)).collect();
        let nn = knn_with(&index, &moved, 1);
        let pairs: Vec<(usize, usize)> = (0..source.len())
            .filter(|&i| nn.dist2[i] < r2)
            .map(|i| (i, nn.idx[i]))
            .collect();
        if pairs.len() < 3 {
            break;
        }
        let src: Vec<Point> = pairs.iter().map(|&(i, _)| source[i]).collect();
        let dst: Vec<Point> = pairs.iter().map(|&(_, j)| reference[j]).collect();
        let next = kabsch(&src, &dst, &vec![1.0; pairs.len()]);
        // The step as a motion in the reference frame: next · t⁻¹ = (R_n R_tᵀ, t_n − R_n R_tᵀ t_t).
        let dr = next.r * t.r.transpose();
        let step = (dr - nalgebra::Matrix3::identity()).norm() + (next.t - dr * t.t).norm();
        t = next;
        if step < CONVERGED {
            break;
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::room_pair;

    fn rotation_error(a: &Rigid, b: &Rigid) -> f64 {
        let c = (((a.r.transpose() * b.r).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        c.acos()
    }

    #[test]
    fn recovers_a_perturbed_transform_on_partial_overlap() {
        let (x, y) = room_pair(30_000, 2);
        // Both crops are in the room frame, so the true transform is the identity.
        let truth = Rigid::identity();
        let axis = nalgebra::Unit::new_normalize(nalgebra::Vector3::new(0.3, -0.5, 0.8));
        let start = Rigid {
            r: *nalgebra::Rotation3::from_axis_angle(&axis, 4f64.to_radians()).matrix(),
            t: nalgebra::Vector3::new(0.05, -0.03, 0.02),
        };
        let got = icp(&x, &y, &start, 0.1, 50);
        assert!(
            rotation_error(&got, &truth) < 0.2f64.to_radians(),
            "{}",
            rotation_error(&got, &truth)
        );
        assert!(got.t.norm() < 0.01, "{}", got.t.norm());
        // Already at the optimum: the first solve reproduces it.
        let again = icp(&x, &y, &got, 0.1, 50);
        assert!(rotation_error(&again, &got) < 1e-9);
    }
}
