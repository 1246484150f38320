//! The last stage, on the two clouds the model saw (model frame): verification of the leading
//! local-to-global hypotheses by how well the model's features agree where each lays the source onto the
//! reference and how much of the fine matching each explains, then trimmed point-to-plane ICP from the
//! chosen one. Thinning the inputs to the training density costs fine-matching accuracy
//! (models/TRAINING-LOG.md, "Input density"); ICP on the same clouds recovers it. Exact nearest neighbours,
//! PCA normals, invariant features and a step linearised about the pairs' own centroid all commute with
//! rigid motions, so the stage stays equivariant.

use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use rayon::prelude::*;

use crate::geometry::{
    covariance_eigenvalues, knn_with, nearest_within, nearest_within_hinted, KnnIndex, Point, Rigid,
};
use crate::lgr::is_inlier;
use crate::matching::FineMatch;
use crate::tensor::unit_rows;

/// Step size (model units) below which ICP stops.
pub const CONVERGED: f64 = 1e-7;

/// ICP iterations each verified hypothesis gets before its overlap is counted: enough to settle a correct
/// hypothesis onto the surface, far fewer than the final refinement.
pub const VERIFY_ICP_ITERATIONS: usize = 10;

/// Neighbours of each reference point whose principal axes give its normal.
pub const NORMAL_NEIGHBOURS: usize = 16;

/// Weight of the point-to-point term beside the point-to-plane one: small, it only pins the motions a
/// plane leaves free (sliding along a wall), which pure point-to-plane cannot solve for.
pub const POINT_TO_POINT_WEIGHT: f64 = 0.1;

/// The reference side of the refinement: its points, indexed for exact nearest-neighbour queries, and a
/// normal per point (the least principal axis of its [`NORMAL_NEIGHBOURS`]; the sign does not matter).
pub struct Surface<'a> {
    index: KnnIndex<'a>,
    normals: Vec<Vector3<f64>>,
}

impl<'a> Surface<'a> {
    /// Index `points` and estimate their normals.
    pub fn new(points: &'a [Point]) -> Self {
        Self::with_normals(points, point_normals(points))
    }

    /// Index `points` whose [`point_normals`] are known.
    pub fn with_normals(points: &'a [Point], normals: Vec<Vector3<f64>>) -> Self {
        Self {
            index: KnnIndex::new(points),
            normals,
        }
    }

    /// The indexed points.
    pub fn points(&self) -> &'a [Point] {
        self.index.support()
    }
}

/// The normal of each point: the least principal axis of its [`NORMAL_NEIGHBOURS`] (sign arbitrary).
pub fn point_normals(points: &[Point]) -> Vec<Vector3<f64>> {
    surface_normals(points).iter().map(|s| s.normal).collect()
}

/// A point's normal and how well its neighbourhood defines it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceNormal {
    /// The least principal axis of the point's [`NORMAL_NEIGHBOURS`] (sign arbitrary).
    pub normal: Vector3<f64>,
    /// `(λ₂ − λ₁) / λ₂` for the two least eigenvalues λ₁ ≤ λ₂ of their covariance, in [0, 1]: near 0 on a
    /// line or a blob, where the least axis is ill-defined and turns with rounding.
    pub planarity: f64,
}

/// [`SurfaceNormal`] of each point.
pub fn surface_normals(points: &[Point]) -> Vec<SurfaceNormal> {
    let nn = knn_with(&KnnIndex::new(points), points, NORMAL_NEIGHBOURS);
    (0..points.len())
        .map(|i| {
            let nbrs = &nn.idx[i * nn.k..(i + 1) * nn.k];
            let c = nbrs.iter().fold(Vector3::zeros(), |c, &j| c + Vector3::from(points[j])) / nn.k as f64;
            let cov = nbrs.iter().fold(Matrix3::zeros(), |m, &j| {
                let d = Vector3::from(points[j]) - c;
                m + d * d.transpose()
            });
            let eig = cov.symmetric_eigen();
            let mut ev = [eig.eigenvalues[0], eig.eigenvalues[1], eig.eigenvalues[2]];
            ev.sort_by(f64::total_cmp);
            let (l1, l2) = (ev[0].max(0.0), ev[1]);
            SurfaceNormal {
                normal: eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned(),
                planarity: if l2 > 0.0 {
                    ((l2 - l1) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                },
            }
        })
        .collect()
}

/// Refine `init` (`reference ≈ T · source`): each iteration pairs every moved source point with its nearest
/// reference point, keeps the pairs closer than `radius`, and takes one Gauss-Newton step of point-to-plane
/// distance plus [`POINT_TO_POINT_WEIGHT`] × point-to-point distance, linearised about the kept points'
/// centroid. Stops after `iterations`, when a step is below [`CONVERGED`] (`‖R_step − I‖_F + ‖t_step‖`,
/// pose-invariant), or when fewer than 3 pairs remain.
pub fn icp(reference: &Surface<'_>, source: &[Point], init: &Rigid, radius: f64, iterations: usize) -> Rigid {
    let q = reference.points();
    let mut t = *init;
    // Each point's neighbour of the previous iteration: a short step moves it little, so the search for
    // the new one starts there (the answer does not depend on it).
    let mut hints = vec![None; source.len()];
    for _ in 0..iterations {
        let (moved, pairs) = pairs_within(&reference.index, source, &t, radius, &mut hints);
        if pairs.len() < 3 {
            break;
        }
        let moved_at = |i: usize| Vector3::from(moved[i]);
        let c = pairs.iter().fold(Vector3::zeros(), |c, &(i, _)| c + moved_at(i)) / pairs.len() as f64;
        // Unknowns x = (ω, τ): the moved point p becomes c + (I + [ω]×)(p − c) + τ.
        let (mut a, mut b) = (Matrix6::zeros(), Vector6::zeros());
        for &(i, j) in &pairs {
            let p = moved_at(i) - c;
            let e = Vector3::from(q[j]) - moved_at(i);
            let n = reference.normals[j];
            let pn = p.cross(&n);
            let row = Vector6::new(pn.x, pn.y, pn.z, n.x, n.y, n.z);
            a += row * row.transpose();
            b += row * e.dot(&n);
            // Point-to-point: J = [−[p]×, I], residual e.
            let px = p.cross_matrix();
            let mut j6 = nalgebra::Matrix3x6::zeros();
            j6.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-px));
            j6.fixed_view_mut::<3, 3>(0, 3).copy_from(&Matrix3::identity());
            a += POINT_TO_POINT_WEIGHT * j6.transpose() * j6;
            b += POINT_TO_POINT_WEIGHT * j6.transpose() * e;
        }
        let Some(x) = a.cholesky().map(|ch| ch.solve(&b)) else {
            break;
        };
        let dr = *Rotation3::new(Vector3::new(x[0], x[1], x[2])).matrix();
        let tau = Vector3::new(x[3], x[4], x[5]);
        // The step y ↦ dr (y − c) + c + τ, composed after t.
        let step = Rigid {
            r: dr,
            t: c - dr * c + tau,
        };
        t = step.compose(&t);
        if (dr - Matrix3::identity()).norm() + step.t.norm() < CONVERGED {
            break;
        }
    }
    t
}

/// The source moved by `t`, and (source index, reference index) for every moved point whose nearest
/// reference point lies closer than `radius`. `hints`: each source point's previous neighbour, updated.
fn pairs_within(
    reference: &KnnIndex<'_>,
    source: &[Point],
    t: &Rigid,
    radius: f64,
    hints: &mut [Option<usize>],
) -> (Vec<Point>, Vec<(usize, usize)>) {
    let moved: Vec<Point> = source.iter().map(|p| t.apply(p)).collect();
    let nearest = nearest_within_hinted(reference, &moved, radius, hints);
    for (h, nn) in hints.iter_mut().zip(&nearest) {
        *h = nn.map(|(_, j)| j);
    }
    let pairs = hints
        .iter()
        .enumerate()
        .filter_map(|(i, j)| j.map(|j| (i, j)))
        .collect();
    (moved, pairs)
}

/// The model's invariant dense-level features of both clouds (docs/MODEL.md §8, `f_p`), scaled to unit
/// length, with the reference's dense positions indexed and their normals: what [`verify`] compares once a
/// hypothesis has laid the source onto the reference.
pub struct DenseFeatures<'a> {
    reference: KnnIndex<'a>,
    reference_normals: Vec<SurfaceNormal>,
    reference_features: Vec<f32>,
    source_features: Vec<f32>,
    dim: usize,
}

impl<'a> DenseFeatures<'a> {
    /// `reference`: the reference's dense positions, and `reference_normals` the [`surface_normals`] of
    /// each; `reference_features`, `source_features`: row-major `(points, dim)`, one row per dense point of
    /// each cloud in the order the source is later given.
    pub fn new(
        reference: &'a [Point],
        reference_normals: Vec<SurfaceNormal>,
        reference_features: &[f32],
        source_features: &[f32],
        dim: usize,
    ) -> Self {
        Self {
            reference: KnnIndex::new(reference),
            reference_normals,
            reference_features: unit_rows(reference_features, dim),
            source_features: unit_rows(source_features, dim),
            dim,
        }
    }

    /// Feature agreement of `t`: over every dense source point that `t` moves within `radius` of a dense
    /// reference point, the sum of the cosine similarities of the two points' features. Overlap alone
    /// rewards any surface laid on any other (a wall slid along a wall); agreement also asks that the
    /// points it pairs look alike to the model.
    pub fn agreement(&self, source: &[Point], t: &Rigid, radius: f64) -> f64 {
        self.compare(source, t, radius).agreement
    }

    /// How `t` lays the dense `source` onto the dense reference: the source points it moves within
    /// `radius` of a reference point, their squared distances, their feature agreement and the normals of
    /// the reference points they meet.
    pub fn compare(&self, source: &[Point], t: &Rigid, radius: f64) -> Comparison {
        let d = self.dim;
        let moved: Vec<Point> = source.iter().map(|p| t.apply(p)).collect();
        let mut c = Comparison::default();
        for (i, nn) in nearest_within(&self.reference, &moved, radius).into_iter().enumerate() {
            let Some((d2, j)) = nn else { continue };
            let (a, b) = (
                &self.source_features[i * d..(i + 1) * d],
                &self.reference_features[j * d..(j + 1) * d],
            );
            let n = self.reference_normals[j];
            c.pairs += 1;
            c.squared_distance += d2;
            c.agreement += a.iter().zip(b).map(|(x, y)| (x * y) as f64).sum::<f64>();
            // Weighted by planarity: an ill-defined normal, which a rotation of the input can turn, counts for
            // little, so the sum stays continuous in the points.
            c.normal_scatter += n.planarity * n.normal * n.normal.transpose();
        }
        c
    }

    /// How much of the fine matching `t` explains: the `matches` (positions within the dense levels: the
    /// reference's indexed here, the `source` given) whose points `t` lays within `radius` of each other, the
    /// LGR inlier test.
    pub fn consensus(&self, source: &[Point], matches: &[FineMatch], t: &Rigid, radius: f64) -> Consensus {
        let reference = self.reference.support();
        let (mut score, mut points) = (0.0, Vec::new());
        for m in matches
            .iter()
            .filter(|m| is_inlier(t, &reference[m.ref_idx], &source[m.src_idx], radius))
        {
            score += m.score as f64;
            points.push(source[m.src_idx]);
        }
        Consensus {
            score,
            spread: if points.len() < 3 {
                0.0
            } else {
                covariance_eigenvalues(&points)[0].max(0.0).sqrt()
            },
        }
    }
}

/// What [`DenseFeatures::compare`] measures of one transform.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Comparison {
    /// Source points within the radius of a reference point.
    pub pairs: usize,
    /// Sum of their squared distances to that point.
    pub squared_distance: f64,
    /// Sum of the cosine similarities of their features ([`DenseFeatures::agreement`]).
    pub agreement: f64,
    /// Sum of `planarity · n nᵀ` over the [`SurfaceNormal`]s of the reference points they meet.
    pub normal_scatter: Matrix3<f64>,
}

impl Comparison {
    /// How firmly the surface met pins the translation down: the least eigenvalue of the mean of
    /// [`Comparison::normal_scatter`] (0 without pairs; at most 1/3). Near 0 when every normal is
    /// perpendicular to one direction — one plane laid on another, or a wall along a floor — along which
    /// a wrong hypothesis can slide.
    pub fn normal_spread(&self) -> f64 {
        if self.pairs == 0 {
            return 0.0;
        }
        let e = (self.normal_scatter / self.pairs as f64).symmetric_eigenvalues();
        e.min().max(0.0)
    }
}

/// What [`DenseFeatures::consensus`] measures of one transform.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Consensus {
    /// Sum of the scores of the explained matches.
    pub score: f64,
    /// The least standard deviation of their source points (model units; 0 with fewer than 3): near 0
    /// when they lie on one plane.
    pub spread: f64,
}

/// Relative margin within which two verification scores count as a tie. The features are float32 and pass
/// through many layers, so a rotated input perturbs an agreement by about 1e-6 of itself; without a margin
/// two candidates that agree equally (an untrained model's nearly constant features) could swap with the pose.
pub const AGREEMENT_TIE: f64 = 1e-4;

/// The outcome of [`verify`].
#[derive(Debug, Clone, PartialEq)]
pub struct Verified {
    /// The winner after its short ICP.
    pub transform: Rigid,
    /// Index of the winner among the candidates.
    pub winner: usize,
    /// Every candidate after its short ICP, in the candidates' order.
    pub refined: Vec<Rigid>,
    /// The feature agreement of each of `refined`.
    pub agreements: Vec<f64>,
    /// The score of each of `refined` ([`verification_score`]).
    pub scores: Vec<f64>,
}

/// The verification score of a hypothesis: its feature agreement (0 if negative) times its consensus score,
/// times `√(normal spread × consensus spread)`, how firmly the surface it lays together and the matches it
/// explains pin the pose down. Agreement alone prefers a wrong hypothesis that lays large look-alike
/// surfaces together (a floor on a floor), the matches alone the one that explains the most of a repeated
/// structure; a correct one has both (models/TRAINING-LOG.md, "Verification by agreement and consensus").
/// Among those that have both, a wrong one often lays planes on planes and explains matches on one plane,
/// where it can slide; the spreads are near 0 there (models/TRAINING-LOG.md, "Verification by spread").
pub fn verification_score(comparison: &Comparison, consensus: &Consensus) -> f64 {
    comparison.agreement.max(0.0) * consensus.score * (comparison.normal_spread() * consensus.spread).sqrt()
}

/// Choose among `candidates` (best first): every candidate gets [`VERIFY_ICP_ITERATIONS`] of [`icp`] within
/// `radius`, then the earliest candidate whose [`verification_score`] comes within [`AGREEMENT_TIE`] of the
/// largest wins, with [`DenseFeatures::compare`] at `pair_radius` and the [`DenseFeatures::consensus`] of
/// the fine `matches` at `radius`. `source`: the source's dense points, the rows of `features`' source
/// features. Returns the winner after its ICP and every candidate's scores, or None without candidates.
pub fn verify(
    reference: &Surface<'_>,
    source: &[Point],
    features: &DenseFeatures<'_>,
    matches: &[FineMatch],
    candidates: &[Rigid],
    radius: f64,
    pair_radius: f64,
) -> Option<Verified> {
    // In parallel over the candidates; the results keep the candidates' order whatever the thread count.
    let refined: Vec<(Rigid, f64, f64)> = candidates
        .par_iter()
        .map(|c| {
            let t = icp(reference, source, c, radius, VERIFY_ICP_ITERATIONS);
            let comparison = features.compare(source, &t, pair_radius);
            let consensus = features.consensus(source, matches, &t, radius);
            (t, comparison.agreement, verification_score(&comparison, &consensus))
        })
        .collect();
    let best = refined.iter().map(|r| r.2).fold(f64::NEG_INFINITY, f64::max);
    let winner = refined.iter().position(|r| r.2 >= best - AGREEMENT_TIE * best.abs())?;
    Some(Verified {
        transform: refined[winner].0,
        winner,
        agreements: refined.iter().map(|r| r.1).collect(),
        scores: refined.iter().map(|r| r.2).collect(),
        refined: refined.into_iter().map(|r| r.0).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::room_pair;

    fn rotation_error(a: &Rigid, b: &Rigid) -> f64 {
        let c = (((a.r.transpose() * b.r).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        c.acos()
    }

    fn rotation(axis: [f64; 3], degrees: f64, t: [f64; 3]) -> Rigid {
        let axis = nalgebra::Unit::new_normalize(nalgebra::Vector3::from(axis));
        Rigid {
            r: *nalgebra::Rotation3::from_axis_angle(&axis, degrees.to_radians()).matrix(),
            t: nalgebra::Vector3::from(t),
        }
    }

    #[test]
    fn recovers_a_perturbed_transform_on_partial_overlap() {
        let (x, y) = room_pair(30_000, 2);
        // Both crops are in the room frame, so the true transform is the identity.
        let truth = Rigid::identity();
        let start = rotation([0.3, -0.5, 0.8], 4.0, [0.05, -0.03, 0.02]);
        let index = Surface::new(&x);
        // Point-to-plane settles within ten iterations (point-to-point needed about fifty here).
        let got = icp(&index, &y, &start, 0.1, 10);
        assert!(
            rotation_error(&got, &truth) < 0.2f64.to_radians(),
            "{}",
            rotation_error(&got, &truth)
        );
        assert!(got.t.norm() < 0.01, "{}", got.t.norm());
        // Already at the optimum: the first solve stays there, within one converged step (2e-8 here; nearest
        // neighbours whose distances share a tie key go by index, so the pairs need not be the exact minimisers).
        let again = icp(&index, &y, &got, 0.1, 50);
        let moved = (rotation_error(&again, &got), (again.t - got.t).norm());
        assert!(moved.0 < CONVERGED && moved.1 < CONVERGED, "{moved:?}");
    }

    /// Features that tell points apart by where they lie in the room (both crops share its frame).
    fn room_features(p: &[Point]) -> Vec<f32> {
        p.iter()
            .flat_map(|q| q.iter().flat_map(|&v| [(5.0 * v).sin() as f32, (5.0 * v).cos() as f32]))
            .collect()
    }

    /// Every 10th point of `y` matched to the nearest point of `x` in the room frame (the truth), score 1.
    fn true_matches(x: &[Point], y: &[Point]) -> Vec<FineMatch> {
        let index = KnnIndex::new(x);
        let sampled: Vec<Point> = y.iter().step_by(10).copied().collect();
        nearest_within(&index, &sampled, 0.05)
            .into_iter()
            .enumerate()
            .filter_map(|(i, nn)| {
                nn.map(|(_, j)| FineMatch {
                    ref_idx: j,
                    src_idx: 10 * i,
                    score: 1.0,
                    pair: 0,
                })
            })
            .collect()
    }

    #[test]
    fn verification_prefers_the_candidate_whose_features_agree() {
        let (x, y) = room_pair(30_000, 2);
        let index = Surface::new(&x);
        let features = DenseFeatures::new(&x, surface_normals(&x), &room_features(&x), &room_features(&y), 6);
        let matches = true_matches(&x, &y);
        let wrong = rotation([0.0, 0.0, 1.0], 90.0, [0.4, 0.0, 0.0]);
        let near = rotation([0.3, -0.5, 0.8], 4.0, [0.05, -0.03, 0.02]);
        // Ranked first by the correspondences, the wrong candidate still loses.
        let verified = verify(&index, &y, &features, &matches, &[wrong, near], 0.1, 0.025).unwrap();
        let got = verified.transform;
        assert_eq!((verified.winner, verified.scores.len()), (1, 2));
        assert!(rotation_error(&got, &Rigid::identity()) < 0.2f64.to_radians());
        assert!(got.t.norm() < 0.01);
        let agreement = |t: &Rigid| features.agreement(&y, t, 0.025);
        assert!(
            agreement(&got) > 2.0 * agreement(&wrong),
            "{} {}",
            agreement(&got),
            agreement(&wrong)
        );
        // Each score is the verification score of the comparison and the consensus of the matches.
        for (i, t) in verified.refined.iter().enumerate() {
            assert_eq!(verified.agreements[i], agreement(t));
            let (comparison, consensus) = (features.compare(&y, t, 0.025), features.consensus(&y, &matches, t, 0.1));
            assert_eq!(verified.scores[i], verification_score(&comparison, &consensus));
        }
        // The winner comes back after its short ICP; no candidates, no answer.
        assert_eq!(got, icp(&index, &y, &near, 0.1, VERIFY_ICP_ITERATIONS));
        assert!(verify(&index, &y, &features, &matches, &[], 0.1, 0.025).is_none());
    }

    #[test]
    fn verification_asks_for_the_matches_as_well_as_the_agreement() {
        let (x, y) = room_pair(30_000, 2);
        let index = Surface::new(&x);
        let matches = true_matches(&x, &y);
        let near = rotation([0.3, -0.5, 0.8], 4.0, [0.05, -0.03, 0.02]);
        let slid = rotation([0.0, 0.0, 1.0], 0.0, [0.3, 0.0, 0.0]);
        // Features that vary along x with a period of 1.25 m: the source's look like the reference's where
        // `slid` lays them (a look-alike surface), and barely alike (cosine 0.06) where the truth does.
        let wave = |p: &[Point], shift: f64| -> Vec<f32> {
            let k = 2.0 * std::f64::consts::PI / 1.25;
            p.iter()
                .flat_map(|q| [(k * (q[0] + shift)).sin() as f32, (k * (q[0] + shift)).cos() as f32])
                .collect()
        };
        let features = DenseFeatures::new(&x, surface_normals(&x), &wave(&x, 0.0), &wave(&y, 0.3), 2);
        let verified = verify(&index, &y, &features, &matches, &[slid, near], 0.1, 0.025).unwrap();
        assert!(
            verified.agreements[0] > verified.agreements[1],
            "agreement alone prefers the slid candidate: {:?}",
            verified.agreements
        );
        assert_eq!(verified.winner, 1, "{:?}", verified.scores);
        let explained = |t: &Rigid| features.consensus(&y, &matches, t, 0.1).score / matches.len() as f64;
        assert!(
            explained(&verified.refined[0]) < 0.5,
            "{}",
            explained(&verified.refined[0])
        );
        assert!(
            explained(&verified.transform) > 0.9,
            "{}",
            explained(&verified.transform)
        );
    }

    #[test]
    fn consensus_sums_the_scores_of_the_matches_laid_together() {
        let (x, y) = room_pair(30_000, 2);
        let features = DenseFeatures::new(&x, surface_normals(&x), &vec![1.0; x.len()], &vec![1.0; y.len()], 1);
        let mut matches = true_matches(&x, &y);
        for (i, m) in matches.iter_mut().enumerate() {
            m.score = (i % 3) as f32 * 0.5;
        }
        let t = Rigid::identity();
        let inside: f64 = matches
            .iter()
            .filter(|m| is_inlier(&t, &x[m.ref_idx], &y[m.src_idx], 0.1))
            .map(|m| m.score as f64)
            .sum();
        assert!(inside > 0.0);
        assert_eq!(features.consensus(&y, &matches, &t, 0.1).score, inside);
        // Moved far away, nothing is explained.
        let away = Rigid {
            r: nalgebra::Matrix3::identity(),
            t: nalgebra::Vector3::new(10.0, 0.0, 0.0),
        };
        assert_eq!(features.consensus(&y, &matches, &away, 0.1), Consensus::default());
    }

    #[test]
    fn agreement_of_identical_features_counts_the_overlapping_points() {
        let (x, y) = room_pair(30_000, 2);
        let features = DenseFeatures::new(&x, surface_normals(&x), &vec![2.0; x.len()], &vec![-3.0; y.len()], 1);
        let t = Rigid::identity();
        let count = pairs_within(&KnnIndex::new(&x), &y, &t, 0.025, &mut vec![None; y.len()])
            .1
            .len();
        assert!(count > 1000, "{count}");
        // Unit length makes every feature ±1: each overlapping point adds −1.
        assert_eq!(features.agreement(&y, &t, 0.025), -(count as f64));
    }

    /// Points on a grid of `side` × `side` in the plane spanned by `u` and `v` through `origin`.
    fn plane(origin: [f64; 3], u: [f64; 3], v: [f64; 3], side: usize, step: f64) -> Vec<Point> {
        (0..side * side)
            .map(|k| {
                let (a, b) = ((k % side) as f64 * step, (k / side) as f64 * step);
                [0, 1, 2].map(|i| origin[i] + a * u[i] + b * v[i])
            })
            .collect()
    }

    #[test]
    fn spreads_are_near_zero_on_one_plane_and_not_in_a_corner() {
        let floor = plane([0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 40, 0.025);
        let corner: Vec<Point> = [
            floor.clone(),
            plane([0.0; 3], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], 40, 0.025),
            plane([0.0; 3], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 40, 0.025),
        ]
        .concat();
        let spreads = |p: &[Point]| {
            let features = DenseFeatures::new(p, surface_normals(p), &vec![1.0; p.len()], &vec![1.0; p.len()], 1);
            let matches: Vec<FineMatch> = (0..p.len())
                .map(|i| FineMatch {
                    ref_idx: i,
                    src_idx: i,
                    score: 1.0,
                    pair: 0,
                })
                .collect();
            let t = Rigid::identity();
            let (comparison, consensus) = (features.compare(p, &t, 0.01), features.consensus(p, &matches, &t, 0.01));
            assert_eq!((comparison.pairs, consensus.score), (p.len(), p.len() as f64));
            (comparison.normal_spread(), consensus.spread)
        };
        // A floor pins no motion within it: both spreads vanish, and so does the score.
        let (normal, matched) = spreads(&floor);
        assert!(normal < 1e-12 && matched < 1e-12, "{normal} {matched}");
        // Three perpendicular planes pin every translation: a third of the normals' scatter each way.
        let (normal, matched) = spreads(&corner);
        assert!(normal > 0.3 && normal <= 1.0 / 3.0 + 1e-12, "{normal}");
        assert!(matched > 0.1, "{matched}");
    }

    #[test]
    fn planarity_is_one_on_a_plane_and_near_zero_on_a_line() {
        let floor = plane([0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 20, 0.025);
        for n in surface_normals(&floor) {
            assert!(n.planarity > 1.0 - 1e-9 && n.normal.z.abs() > 1.0 - 1e-9, "{n:?}");
        }
        // A thin rod: the two least axes are about equal, so its normal means nothing.
        let rod: Vec<Point> = (0..200)
            .map(|k| {
                let a = k as f64 * 0.7;
                [k as f64 * 0.01, 1e-3 * a.cos(), 1e-3 * a.sin()]
            })
            .collect();
        let middle = surface_normals(&rod)[100];
        assert!(middle.planarity < 0.2, "{middle:?}");
    }
}
