//! Shared helpers of the integration tests: a synthetic structured scene, crops, poses, metrics.
#![allow(dead_code)]

use biequi::nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use biequi::{RegisterOptions, Registrar, Registration, Rigid, SplitMix64};

pub mod thin_reference;

#[allow(unused_imports)]
pub use biequi::synthetic::{crop, room, room_pair, room_pair_radius};

/// Apply a rigid transform to a cloud.
pub fn transform(t: &Rigid, p: &[[f64; 3]]) -> Vec<[f64; 3]> {
    p.iter().map(|q| t.apply(q)).collect()
}

/// `(x, y)` registered with `opts` as given, and again with every coordinate and the voxel size scaled by
/// `s`: (as given, scaled). The two should differ only in units.
pub fn register_at_scale(
    reg: &Registrar,
    opts: &RegisterOptions,
    x: &[[f64; 3]],
    y: &[[f64; 3]],
    s: f64,
) -> (Registration, Registration) {
    let scaled = |p: &[[f64; 3]]| -> Vec<[f64; 3]> { p.iter().map(|q| [q[0] * s, q[1] * s, q[2] * s]).collect() };
    let base = reg.register_with(x, y, opts).unwrap();
    let voxel = base.voxel_size;
    let small = reg
        .register_with(&scaled(x), &scaled(y), &opts.clone().with_voxel_size(voxel * s))
        .unwrap();
    (base, small)
}

/// Rotation about `axis` by `angle` radians.
pub fn rotation(axis: Vector3<f64>, angle: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Unit::new_normalize(axis), angle).matrix()
}

/// A uniformly random unit vector.
pub fn random_axis(r: &mut SplitMix64) -> Vector3<f64> {
    loop {
        let v = Vector3::new(r.normal(), r.normal(), r.normal());
        if v.norm() > 1e-6 {
            return v.normalize();
        }
    }
}

/// A random rigid motion: uniform rotation, translation uniform in ±`t_range` per axis.
pub fn random_pose(r: &mut SplitMix64, t_range: f64) -> Rigid {
    let axis = random_axis(r);
    let angle = r.uniform() * std::f64::consts::PI * 2.0;
    let t = Vector3::new(
        r.uniform() * 2.0 - 1.0,
        r.uniform() * 2.0 - 1.0,
        r.uniform() * 2.0 - 1.0,
    ) * t_range;
    Rigid {
        r: rotation(axis, angle),
        t,
    }
}

/// The seed paper's 27 rotations: 9 seeded uniform axes × 3 seeded uniform angles each.
pub fn protocol_rotations(seed: u64) -> Vec<Matrix3<f64>> {
    let mut r = SplitMix64::new(seed);
    let mut out = Vec::new();
    for _ in 0..9 {
        let axis = random_axis(&mut r);
        for _ in 0..3 {
            out.push(rotation(axis, r.uniform() * std::f64::consts::PI * 2.0));
        }
    }
    out
}

/// (rotation deviation in radians, translation deviation) between two transforms.
pub fn deviation(a: &Rigid, b: &Rigid) -> (f64, f64) {
    // ‖R_a − R_b‖_F / √2 equals 2·sin(θ/2) ≈ θ, precise for tiny angles (unlike acos of the trace).
    let dr = (a.r - b.r).norm() / 2f64.sqrt();
    ((2.0 * (dr / 2.0).min(1.0).asin()), (a.t - b.t).norm())
}

/// A real pair: (pair_id, reference, source, ground-truth T_ref_src).
pub type RealPair = (String, Vec<[f64; 3]>, Vec<[f64; 3]>, [[f64; 4]; 4]);

/// The real pairs listed in `../shared/data/DATASET/pairs.tsv` (pair_id, reference, source, ground-truth
/// T_ref_src), if present. Columns are found by their header names (`source`, `reference`,
/// `T_ref_src_row_major`), paths are relative to the list.
pub fn shared_pairs(dataset: &str) -> Vec<RealPair> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(dataset);
    let tsv = root.join("pairs.tsv");
    let Ok(text) = std::fs::read_to_string(&tsv) else {
        eprintln!("SKIP real data: {} not found", tsv.display());
        return Vec::new();
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split('\t').collect();
    let column = |name: &str| header.iter().position(|h| *h == name);
    let (Some(src), Some(refc), Some(tc)) = (column("source"), column("reference"), column("T_ref_src_row_major"))
    else {
        panic!(
            "{}: no source, reference and T_ref_src_row_major columns",
            tsv.display()
        );
    };
    let mut out = Vec::new();
    for line in lines {
        let f: Vec<&str> = line.split('\t').collect();
        if f.len() <= src.max(refc).max(tc) {
            continue;
        }
        let t: Vec<f64> = f[tc].split_whitespace().filter_map(|x| x.parse().ok()).collect();
        if t.len() != 16 {
            continue;
        }
        let mut m = [[0.0; 4]; 4];
        for i in 0..16 {
            m[i / 4][i % 4] = t[i];
        }
        match (
            biequi_io::read_point_cloud(root.join(f[refc])),
            biequi_io::read_point_cloud(root.join(f[src])),
        ) {
            (Ok(r), Ok(s)) => out.push((f[0].to_string(), r, s, m)),
            (e1, e2) => eprintln!("SKIP pair {}: {:?} {:?}", f[0], e1.err(), e2.err()),
        }
    }
    out
}

/// A seeded random model of `config` whose weight file carries a confidence model on every signal, with
/// weights small enough that the probability stays away from 0 and 1, where it would hide differences.
pub fn random_registrar_with_confidence(config: &biequi::ModelConfig, seed: u64) -> Registrar {
    use biequi::confidence::{ConfidenceModel, Feature, Transform, CONFIDENCE_VERSION, METADATA_KEY};
    let model = ConfidenceModel {
        version: CONFIDENCE_VERSION,
        bias: -0.5,
        features: biequi::Signals::NAMES
            .iter()
            .enumerate()
            .map(|(k, name)| Feature {
                signal: name.to_string(),
                transform: Transform::Log1p,
                mean: 0.5,
                scale: 2.0,
                weight: if k % 2 == 0 { 0.3 } else { -0.2 },
            })
            .collect(),
        fitted_on: "tests".into(),
    };
    let meta = std::collections::HashMap::from([(METADATA_KEY.to_string(), model.to_json())]);
    let bytes = biequi::ModelWeights::serialize(config, &biequi::ModelWeights::random_tensors(config, seed), meta);
    Registrar::new(&bytes).expect("random weights with a confidence model load")
}

/// The largest difference between two registrations' signals and confidences (counts compared exactly:
/// any difference there is returned as infinity).
pub fn confidence_deviation(a: &Registration, b: &Registration) -> f64 {
    let (sa, sb) = (&a.signals, &b.signals);
    if (sa.correspondences, sa.inlier_count, sa.superpoints) != (sb.correspondences, sb.inlier_count, sb.superpoints) {
        return f64::INFINITY;
    }
    let signals = biequi::Signals::NAMES
        .iter()
        .map(|n| (sa.get(n).unwrap() - sb.get(n).unwrap()).abs())
        .fold(0.0, f64::max);
    match (a.confidence, b.confidence) {
        (Some(p), Some(q)) => signals.max((p - q).abs()),
        _ => f64::INFINITY,
    }
}
