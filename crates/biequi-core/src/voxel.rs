//! `voxel_size = auto` (the default): the input's scale estimated from the data, so that scans at any
//! scale (an object in millimetres, outdoor LiDAR in metres, a room in centimetres) register without
//! flags.
//!
//! The statistic is each cloud's robust radius, the median distance of its points to their centroid:
//! invariant under rigid motions, proportional to the input's units, and computed serially (independent
//! of the thread count). The pair's radius is the geometric mean of the two (symmetric in the inputs).
//! Within a factor of [`SCALE_TOLERANCE`] of [`TRAINING_ROBUST_RADIUS`] the data is taken to be at the
//! model's own metric scale (voxel `config.voxel_size`, bit for bit the result of giving it explicitly);
//! beyond, the voxel size scales the pair to the training radius, the ratio rounded to a step of
//! 2^(1/16) (4.4 %) so that the rounding of a rotated input cannot change it (except at a step's edge).
//! A [`PreparedCloud`](crate::PreparedCloud) is prepared at its own radius's size, which the pair then
//! uses, so that one prepared map serves every scan.
//!
//! Measured (`biequi eval`, shipped model): the Stanford bunny (radius 0.05 m) registers 19 of 23 pairs
//! at voxel 0.0016 and 22 at 0.00125, so a power-of-two grid is too coarse; outdoor LiDAR (4.0 m)
//! registers at 0.1 as at 0.2 or 0.3.

use crate::geometry::{centroid, Point};

/// The robust radius (median distance to the centroid, metres) of the fragments the model works on at
/// scale 1: 3DMatch-like indoor scans. Synthetic training fragments (`biequi synth`) measure 0.27–1.93 m
/// (geometric mean 1.10 m over 174), the real 3DMatch fragments of ../shared/data 0.50–1.41 m (0.95 m
/// over the 75 fragments of the two validation scenes).
pub const TRAINING_ROBUST_RADIUS: f64 = 1.0;

/// Pairs whose radius lies within this factor of [`TRAINING_ROBUST_RADIUS`] register at the model's own
/// scale. Single fragments measure 0.50–1.41 m on the real validation scenes and 0.30–1.91 m on the
/// synthetic validation and test splits, so a factor of 2 would rescale some small indoor pairs that the
/// model handles at its own scale; outdoor LiDAR (4.0 m) is still corrected, to a voxel of 0.1 m.
pub const SCALE_TOLERANCE: f64 = 3.0;

/// Steps per octave of the scale correction beyond [`SCALE_TOLERANCE`].
const STEPS_PER_OCTAVE: f64 = 16.0;

/// The median distance of `points` to their centroid (the upper median for an even count); 0 for an
/// empty cloud.
pub fn robust_radius(points: &[Point]) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let c = centroid(points);
    let mut d: Vec<f64> = points
        .iter()
        .map(|p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt())
        .collect();
    let mid = d.len() / 2;
    *d.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// The voxel size (input units) at which the pair looks like the model's training data (see the
/// module docs): [`voxel_for_radius`] of the geometric mean of the two robust radii. `None` when the
/// clouds have no extent (a single point, or non-finite coordinates): registration rejects those with
/// its own error.
pub fn auto_voxel_size(reference: &[Point], source: &[Point], model_voxel: f64) -> Option<f64> {
    voxel_for_radius(pair_radius(reference, source), model_voxel)
}

/// The pair's robust radius: the geometric mean of the two clouds' (symmetric in the inputs).
pub fn pair_radius(reference: &[Point], source: &[Point]) -> f64 {
    (robust_radius(reference) * robust_radius(source)).sqrt()
}

/// The voxel size (input units) for clouds of this robust radius (see the module docs); `None` unless the
/// radius is positive and finite. A prepared cloud with an automatic voxel size gets its own radius's.
pub fn voxel_for_radius(radius: f64, model_voxel: f64) -> Option<f64> {
    if !(radius > 0.0 && radius.is_finite()) {
        return None;
    }
    let ratio = radius / TRAINING_ROBUST_RADIUS;
    if (1.0 / SCALE_TOLERANCE..=SCALE_TOLERANCE).contains(&ratio) {
        return Some(model_voxel);
    }
    let steps = (ratio.log2() * STEPS_PER_OCTAVE).round();
    Some(model_voxel * (steps / STEPS_PER_OCTAVE).exp2())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Rigid;
    use crate::SplitMix64;

    fn room(n: usize, size: f64, seed: u64) -> Vec<Point> {
        let mut r = SplitMix64::new(seed);
        (0..n)
            .map(|_| [r.uniform() * size, r.uniform() * size, r.uniform() * 0.5 * size])
            .collect()
    }

    #[test]
    fn training_scale_keeps_the_model_voxel_and_other_scales_follow() {
        let x = room(3000, 2.5, 1);
        let y = room(2500, 2.5, 2);
        assert_eq!(auto_voxel_size(&x, &y, 0.025), Some(0.025));
        let r = (robust_radius(&x) * robust_radius(&y)).sqrt();
        for f in [0.01, 0.1, 0.2, 5.0, 10.0, 100.0] {
            let s = |p: &[Point]| p.iter().map(|q| q.map(|v| v * f)).collect::<Vec<_>>();
            let v = auto_voxel_size(&s(&x), &s(&y), 0.025).unwrap();
            // the pair is brought to the training radius, to within half a step
            let seen = r * f * 0.025 / v;
            assert!(
                (seen.log2() * STEPS_PER_OCTAVE).abs() <= 0.5 + 1e-9,
                "×{f}: radius {seen} as the model sees it"
            );
        }
    }

    #[test]
    fn the_estimate_ignores_poses_and_input_order() {
        let x = room(3000, 2.5, 3);
        let y = room(2000, 2.5, 4);
        let base = auto_voxel_size(&x, &y, 0.025);
        let mut r = SplitMix64::new(9);
        for _ in 0..20 {
            let axis = nalgebra::Vector3::new(r.normal(), r.normal(), r.normal());
            let t = Rigid {
                r: *nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), r.uniform() * 6.0)
                    .matrix(),
                t: nalgebra::Vector3::new(r.uniform(), r.uniform(), r.uniform()) * 50.0,
            };
            let moved = |p: &[Point]| p.iter().map(|q| t.apply(q)).collect::<Vec<_>>();
            let (xt, yt) = (moved(&x), moved(&y));
            assert_eq!(auto_voxel_size(&xt, &yt, 0.025), base);
            assert_eq!(auto_voxel_size(&yt, &xt, 0.025), base);
        }
        // the point order only moves the centroid's rounding
        let rev: Vec<Point> = x.iter().rev().copied().collect();
        assert!((robust_radius(&rev) / robust_radius(&x) - 1.0).abs() < 1e-12);
        assert_eq!(auto_voxel_size(&rev, &y, 0.025), base);
    }

    #[test]
    fn clouds_without_extent_have_no_estimate() {
        assert_eq!(auto_voxel_size(&[], &[[0.0; 3]], 0.025), None);
        assert_eq!(auto_voxel_size(&[[1.0; 3]; 4], &[[1.0; 3]; 4], 0.025), None);
        assert_eq!(auto_voxel_size(&[[f64::NAN; 3]; 4], &room(10, 1.0, 1), 0.025), None);
    }
}
