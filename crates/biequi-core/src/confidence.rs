//! How far to trust a registration: pose-invariant [`Signals`] the pipeline measures of its own answer, a
//! calibrated [`ConfidenceModel`] that turns them into the probability that the transform meets the
//! 3DMatch success criterion (RMSE below 0.2 m at model scale), and a [`Verdict`].
//!
//! Every signal is a count, a ratio or a length measured between the two clouds after the transform has
//! laid one onto the other, so moving either input moves nothing here (tests/equivariance.rs checks it).
//! The model is fitted on synthetic pairs only (`python -m biequi_ref.confidence`), never on real scans,
//! and travels in the weight file's `__metadata__` under [`METADATA_KEY`]; a file without it still loads,
//! and its registrations then carry no confidence and no verdict.

use serde::{Deserialize, Serialize};

use crate::error::WeightsError;
use crate::geometry::{Point, Rigid};
use crate::lgr::LgrResult;
use crate::refine::{DenseFeatures, Verified};

/// The `__metadata__` key of the confidence model in a weight file.
pub const METADATA_KEY: &str = "confidence";

/// The version of the confidence model's JSON this engine reads.
pub const CONFIDENCE_VERSION: u32 = 1;

/// Default threshold of [`Verdict::Registered`]: confidence at or above it, "more likely right than wrong".
/// What it keeps and turns away on the real validation scenes and the synthetic test splits is in the model
/// card (models/README.md, "Confidence"; `python -m biequi_ref.confidence report`). The model is fitted on
/// synthetic pairs only; no threshold reaches both 95 % kept and 99 % turned away on the real scenes.
pub const REGISTERED_CONFIDENCE: f64 = 0.5;

/// Default threshold of [`Verdict::NoOverlap`]: confidence below it (figures: models/README.md, "Confidence").
pub const NO_OVERLAP_CONFIDENCE: f64 = 0.2;

/// What the engine measured of its own answer (model frame; lengths as multiples of the acceptance
/// radius). The default options (verification and ICP on) are what [`ConfidenceModel`]s are fitted under.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Signals {
    /// Pooled fine correspondences.
    pub correspondences: usize,
    /// Correspondences within the acceptance radius under the final transform.
    pub inlier_count: usize,
    /// `inlier_count / correspondences`.
    pub inlier_ratio: f64,
    /// Inliers of the best local-to-global hypothesis that is [`distinct`] from the winner, over the
    /// winner's (0 when there is none): near 1 when the correspondences cannot decide.
    pub lgr_runner_up: f64,
    /// Share of the source's dense points that the final transform lays within the acceptance radius
    /// of a dense reference point.
    pub overlap: f64,
    /// Root mean square distance of those points to their reference point, over the acceptance radius.
    pub residual: f64,
    /// Mean cosine similarity of the model's features over the dense source points laid within the
    /// verification radius (the voxel size) of a reference point.
    pub agreement: f64,
    /// The sum of those similarities over the count of dense source points.
    pub agreement_share: f64,
    /// Feature agreement of the best verified hypothesis that is [`distinct`] from the verification's
    /// winner, over the winner's (0 when there is none or verification was off).
    pub verify_runner_up: f64,
    /// The same for the verification's score ([`crate::refine::verification_score`]), the quantity the
    /// verification chooses by.
    pub score_runner_up: f64,
    /// Superpoints of the smaller of the two clouds.
    pub superpoints: usize,
}

impl Signals {
    /// The names [`Signals::get`] knows, as in the model JSON.
    pub const NAMES: [&'static str; 11] = [
        "correspondences",
        "inlier_count",
        "inlier_ratio",
        "lgr_runner_up",
        "overlap",
        "residual",
        "agreement",
        "agreement_share",
        "verify_runner_up",
        "score_runner_up",
        "superpoints",
    ];

    /// The signal called `name`, or None for an unknown name.
    pub fn get(&self, name: &str) -> Option<f64> {
        Some(match name {
            "correspondences" => self.correspondences as f64,
            "inlier_count" => self.inlier_count as f64,
            "inlier_ratio" => self.inlier_ratio,
            "lgr_runner_up" => self.lgr_runner_up,
            "overlap" => self.overlap,
            "residual" => self.residual,
            "agreement" => self.agreement,
            "agreement_share" => self.agreement_share,
            "verify_runner_up" => self.verify_runner_up,
            "score_runner_up" => self.score_runner_up,
            "superpoints" => self.superpoints as f64,
            _ => return None,
        })
    }
}

/// What the pipeline hands [`measure`]: the final transform and what led to it, all in the model frame.
pub struct Evidence<'a> {
    /// The source's dense points (the rows of `features`' source features).
    pub dense_source: &'a [Point],
    /// The dense features of both clouds.
    pub features: &'a DenseFeatures<'a>,
    /// The final `T_ref_src`.
    pub transform: &'a Rigid,
    /// The local-to-global hypotheses.
    pub lgr: &'a LgrResult,
    /// The verification's scores, when it ran.
    pub verified: Option<&'a Verified>,
    /// Inliers of the final transform among `correspondences`.
    pub inlier_count: usize,
    /// Pooled fine correspondences.
    pub correspondences: usize,
    /// Superpoints of reference and source.
    pub superpoints: [usize; 2],
    /// The LGR acceptance radius (model units).
    pub acceptance_radius: f64,
    /// The verification's pairing radius (the voxel size, model units).
    pub pair_radius: f64,
}

/// Whether transforms `a` and `b` lay `points` apart by more than `radius` (root mean square of
/// `‖a·p − b·p‖`): two hypotheses that agree this closely are one answer, not rivals.
pub fn distinct(a: &Rigid, b: &Rigid, points: &[Point], radius: f64) -> bool {
    let sum: f64 = points
        .iter()
        .map(|p| {
            let (u, v) = (a.apply(p), b.apply(p));
            (0..3).map(|k| (u[k] - v[k]).powi(2)).sum::<f64>()
        })
        .sum();
    sum > radius * radius * points.len() as f64
}

/// The best score among rivals distinct from `winner`, over the winner's score (0 without rivals).
fn runner_up(
    winner: &Rigid,
    winner_score: f64,
    rivals: impl Iterator<Item = (Rigid, f64)>,
    points: &[Point],
    radius: f64,
) -> f64 {
    let best = rivals
        .filter(|(t, _)| distinct(winner, t, points, radius))
        .map(|(_, s)| s)
        .fold(0.0, f64::max);
    if winner_score > 0.0 {
        best / winner_score
    } else {
        0.0
    }
}

/// Measure the [`Signals`] of a finished registration.
pub fn measure(e: &Evidence<'_>) -> Signals {
    let n = e.dense_source.len().max(1) as f64;
    let near = e.features.compare(e.dense_source, e.transform, e.acceptance_radius);
    let close = e.features.compare(e.dense_source, e.transform, e.pair_radius);
    let lgr = e.lgr;
    let lgr_runner_up = runner_up(
        &lgr.transform,
        lgr.inlier_counts.first().copied().unwrap_or(0) as f64,
        lgr.candidates
            .iter()
            .zip(&lgr.inlier_counts)
            .skip(1)
            .map(|(t, &c)| (*t, c as f64)),
        e.dense_source,
        e.acceptance_radius,
    );
    let verified_runner_up = |scores: fn(&Verified) -> &[f64]| {
        e.verified.map_or(0.0, |v| {
            runner_up(
                &v.transform,
                scores(v)[v.winner],
                v.refined.iter().copied().zip(scores(v).iter().copied()),
                e.dense_source,
                e.acceptance_radius,
            )
        })
    };
    Signals {
        correspondences: e.correspondences,
        inlier_count: e.inlier_count,
        inlier_ratio: e.inlier_count as f64 / e.correspondences.max(1) as f64,
        lgr_runner_up,
        overlap: near.pairs as f64 / n,
        residual: (near.squared_distance / near.pairs.max(1) as f64).sqrt() / e.acceptance_radius,
        agreement: close.agreement / close.pairs.max(1) as f64,
        agreement_share: close.agreement / n,
        verify_runner_up: verified_runner_up(|v| &v.agreements),
        score_runner_up: verified_runner_up(|v| &v.scores),
        superpoints: e.superpoints[0].min(e.superpoints[1]),
    }
}

/// How a signal enters the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transform {
    /// The value as it is.
    Identity,
    /// `ln(1 + value)`, for counts.
    Log1p,
}

/// One input of the logistic model: `weight · (transform(signal) − mean) / scale`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Feature {
    /// One of [`Signals::NAMES`].
    pub signal: String,
    /// How the signal is transformed first.
    pub transform: Transform,
    /// Standardisation: mean of the transformed signal on the fitting pairs.
    pub mean: f64,
    /// Standardisation: its standard deviation there (> 0).
    pub scale: f64,
    /// Logistic weight of the standardised value.
    pub weight: f64,
}

/// A logistic model on a few [`Signals`]: the probability that a registration meets the 3DMatch
/// criterion. Stored as JSON under [`METADATA_KEY`]; [`ConfidenceModel::from_json`] checks it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfidenceModel {
    /// [`CONFIDENCE_VERSION`].
    pub version: u32,
    /// Intercept.
    pub bias: f64,
    /// The inputs.
    pub features: Vec<Feature>,
    /// Free text: what it was fitted on (pairs, seeds, the command).
    #[serde(default)]
    pub fitted_on: String,
}

impl ConfidenceModel {
    /// Parse and check the JSON of a weight file's [`METADATA_KEY`].
    pub fn from_json(s: &str) -> Result<Self, WeightsError> {
        let bad = |m: String| WeightsError::Confidence(m);
        let m: Self = serde_json::from_str(s).map_err(|e| bad(e.to_string()))?;
        if m.version != CONFIDENCE_VERSION {
            return Err(bad(format!(
                "version {} (this engine reads {CONFIDENCE_VERSION})",
                m.version
            )));
        }
        if m.features.is_empty() {
            return Err(bad("no features".into()));
        }
        if !m.bias.is_finite() {
            return Err(bad("bias is not finite".into()));
        }
        for f in &m.features {
            if !Signals::NAMES.contains(&f.signal.as_str()) {
                return Err(bad(format!(
                    "unknown signal {:?} (known: {})",
                    f.signal,
                    Signals::NAMES.join(", ")
                )));
            }
            if !(f.mean.is_finite() && f.weight.is_finite() && f.scale.is_finite() && f.scale > 0.0) {
                return Err(bad(format!(
                    "signal {:?}: mean, weight and scale must be finite, scale > 0",
                    f.signal
                )));
            }
        }
        Ok(m)
    }

    /// The JSON form stored in weight files.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("confidence model serialises")
    }

    /// The probability that the registration these signals describe is correct.
    pub fn confidence(&self, s: &Signals) -> f64 {
        let z = self.features.iter().fold(self.bias, |z, f| {
            let v = s.get(&f.signal).expect("checked on load");
            let v = match f.transform {
                Transform::Identity => v,
                Transform::Log1p => v.max(0.0).ln_1p(),
            };
            z + f.weight * (v - f.mean) / f.scale
        });
        1.0 / (1.0 + (-z).exp())
    }
}

/// What to make of a registration, from its confidence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Confidence at least [`REGISTERED_CONFIDENCE`]: use the transform.
    Registered,
    /// In between: the transform may be right; check it another way.
    Uncertain,
    /// Confidence below [`NO_OVERLAP_CONFIDENCE`]: nothing the engine found lays the scans onto each
    /// other; most likely they do not overlap.
    NoOverlap,
}

impl Verdict {
    /// The verdict of `confidence` at the default thresholds.
    pub fn of(confidence: f64) -> Self {
        if confidence >= REGISTERED_CONFIDENCE {
            Verdict::Registered
        } else if confidence < NO_OVERLAP_CONFIDENCE {
            Verdict::NoOverlap
        } else {
            Verdict::Uncertain
        }
    }

    /// `registered`, `uncertain` or `no_overlap` (as in JSON).
    pub fn as_str(&self) -> &'static str {
        match self {
            Verdict::Registered => "registered",
            Verdict::Uncertain => "uncertain",
            Verdict::NoOverlap => "no_overlap",
        }
    }
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> ConfidenceModel {
        ConfidenceModel {
            version: CONFIDENCE_VERSION,
            bias: -1.0,
            features: vec![
                Feature {
                    signal: "inlier_ratio".into(),
                    transform: Transform::Identity,
                    mean: 0.1,
                    scale: 0.1,
                    weight: 2.0,
                },
                Feature {
                    signal: "inlier_count".into(),
                    transform: Transform::Log1p,
                    mean: 3.0,
                    scale: 1.0,
                    weight: 0.5,
                },
            ],
            fitted_on: "test".into(),
        }
    }

    #[test]
    fn logistic_of_standardised_signals() {
        let m = model();
        let s = Signals {
            inlier_ratio: 0.3,
            inlier_count: 99,
            ..Default::default()
        };
        let z = -1.0 + 2.0 * (0.3 - 0.1) / 0.1 + 0.5 * (100f64.ln() - 3.0);
        assert!((m.confidence(&s) - 1.0 / (1.0 + (-z).exp())).abs() < 1e-15);
        assert_eq!(ConfidenceModel::from_json(&m.to_json()).unwrap(), m);
        // More inliers, more confidence.
        let more = Signals { inlier_count: 500, ..s };
        assert!(m.confidence(&more) > m.confidence(&s));
    }

    #[test]
    fn bad_models_are_typed_errors() {
        let with = |f: &dyn Fn(&mut ConfidenceModel)| {
            let mut m = model();
            f(&mut m);
            ConfidenceModel::from_json(&m.to_json()).unwrap_err().to_string()
        };
        assert!(with(&|m| m.version = 2).contains("version 2"));
        assert!(with(&|m| m.features[0].signal = "luck".into()).contains("unknown signal \"luck\""));
        assert!(with(&|m| m.features[1].scale = 0.0).contains("inlier_count"));
        assert!(with(&|m| m.features.clear()).contains("no features"));
        let e = ConfidenceModel::from_json("{\"version\": 1}").unwrap_err();
        assert!(matches!(e, WeightsError::Confidence(_)), "{e}");
        assert!(e.to_string().starts_with("invalid confidence model"), "{e}");
    }

    #[test]
    fn every_name_is_a_signal() {
        let s = Signals::default();
        assert!(Signals::NAMES.iter().all(|n| s.get(n).is_some()));
        assert_eq!(s.get("luck"), None);
    }

    #[test]
    fn verdict_thresholds() {
        assert_eq!(Verdict::of(REGISTERED_CONFIDENCE), Verdict::Registered);
        assert_eq!(Verdict::of(NO_OVERLAP_CONFIDENCE), Verdict::Uncertain);
        assert_eq!(Verdict::of(0.0), Verdict::NoOverlap);
        assert_eq!(Verdict::NoOverlap.to_string(), "no_overlap");
    }

    #[test]
    fn rivals_closer_than_the_radius_are_the_same_answer() {
        let points: Vec<Point> = (0..50).map(|i| [i as f64 * 0.1, (i % 7) as f64, 0.5]).collect();
        let a = Rigid::identity();
        let shifted = |d: f64| Rigid {
            r: nalgebra::Matrix3::identity(),
            t: nalgebra::Vector3::new(d, 0.0, 0.0),
        };
        assert!(!distinct(&a, &shifted(0.05), &points, 0.1));
        assert!(distinct(&a, &shifted(0.2), &points, 0.1));
        // Only the distinct rival counts, relative to the winner's score.
        let r = runner_up(
            &a,
            10.0,
            [(shifted(0.01), 9.0), (shifted(1.0), 4.0)].into_iter(),
            &points,
            0.1,
        );
        assert_eq!(r, 0.4);
    }
}
