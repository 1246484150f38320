//! Bad input gives a typed error, never a panic.

mod common;

use std::collections::HashMap;

use safetensors::tensor::TensorView;
use safetensors::Dtype;

use biequi::{
    Cloud, Degeneracy, Error, ModelConfig, ModelWeights, RegisterOptions, Registrar, SplitMix64, WeightsError,
};

fn registrar() -> Registrar {
    Registrar::new(&ModelWeights::random(&ModelConfig::tiny(), 5)).unwrap()
}

fn good() -> Vec<[f64; 3]> {
    common::room_pair(6000, 1).0
}

#[test]
fn empty_clouds() {
    let r = registrar();
    assert!(matches!(
        r.register(&Vec::<[f64; 3]>::new(), &good()),
        Err(Error::EmptyCloud {
            cloud: Cloud::Reference
        })
    ));
    assert!(matches!(
        r.register(&good(), &Vec::<[f64; 3]>::new()),
        Err(Error::EmptyCloud { cloud: Cloud::Source })
    ));
}

#[test]
fn nan_and_inf() {
    let r = registrar();
    let mut x = good();
    x[5][1] = f64::NAN;
    assert!(matches!(
        r.register(&x, &good()),
        Err(Error::NonFinite {
            cloud: Cloud::Reference,
            index: 5
        })
    ));
    let mut y = good();
    y[17][2] = f64::INFINITY;
    assert!(matches!(
        r.register(&good(), &y),
        Err(Error::NonFinite {
            cloud: Cloud::Source,
            index: 17
        })
    ));
}

#[test]
fn identical_collinear_and_too_few() {
    let r = registrar();
    let same = vec![[1.0, 2.0, 3.0]; 500];
    assert!(matches!(
        r.register(&same, &good()),
        Err(Error::Degenerate {
            kind: Degeneracy::AllIdentical,
            ..
        })
    ));
    let mut rng = SplitMix64::new(2);
    // a 4 m line with millimetre noise: collinear at the model's resolution
    let line: Vec<[f64; 3]> = (0..3000)
        .map(|_| {
            let t = rng.uniform() * 4.0;
            [t, 0.5 * t + 0.001 * rng.normal(), -t + 0.001 * rng.normal()]
        })
        .collect();
    assert!(matches!(
        r.register(&good(), &line),
        Err(Error::Degenerate {
            cloud: Cloud::Source,
            kind: Degeneracy::Collinear
        })
    ));
    // a small blob: too few superpoints (radius 0.2 m) at the last level at the model's scale (the auto
    // voxel size would enlarge it)
    let blob: Vec<[f64; 3]> = (0..400)
        .map(|_| [rng.uniform() * 0.3, rng.uniform() * 0.3, rng.uniform() * 0.3])
        .collect();
    match r.register_with(&blob, &good(), &RegisterOptions::default().with_voxel_size(0.025)) {
        Err(Error::TooFewPoints {
            cloud: Cloud::Reference,
            level,
            got,
            needed,
        }) => {
            assert!(got < needed && level <= 3, "{level} {got} {needed}")
        }
        other => panic!("expected TooFewPoints, got {other:?}"),
    }
    // two points
    assert!(matches!(
        r.register(&[[0.0; 3], [1.0, 1.0, 1.0]], &good()),
        Err(Error::Degenerate { .. } | Error::TooFewPoints { .. })
    ));
}

#[test]
fn planar_clouds_are_accepted() {
    // A rigid transform between planar clouds is determined (the Kabsch sign fix removes the mirror),
    // so planar input is not an error: it registers (or, with random weights, may find no matches).
    let r = registrar();
    let mut rng = SplitMix64::new(4);
    let plane: Vec<[f64; 3]> = (0..6000)
        .map(|_| [rng.uniform() * 4.0, rng.uniform() * 4.0, 0.0])
        .collect();
    let moved: Vec<[f64; 3]> = plane.iter().map(|p| [p[1] + 0.3, -p[0], 0.0]).collect();
    match r.register(&plane, &moved) {
        Ok(reg) => {
            let rr = reg.rigid().r;
            assert!(
                (rr.determinant() - 1.0).abs() < 1e-9
                    && (rr * rr.transpose() - biequi::nalgebra::Matrix3::identity()).norm() < 1e-9
            );
        }
        Err(Error::NoCorrespondences { .. }) => {}
        Err(e) => panic!("planar cloud rejected: {e}"),
    }
}

#[test]
fn far_from_origin_is_exact() {
    // Coordinates ~1e7: centring first keeps full precision; the answer moves exactly with the offset.
    let r = registrar();
    let (x, y) = common::room_pair(8000, 3);
    let base = r.register(&x, &y).unwrap();
    let o = [1.0e7, -2.0e7, 3.0e7];
    let shift =
        |p: &[[f64; 3]]| -> Vec<[f64; 3]> { p.iter().map(|q| [q[0] + o[0], q[1] + o[1], q[2] + o[2]]).collect() };
    let far = r.register(&shift(&x), &shift(&y)).unwrap();
    let key = |g: &biequi::Registration| {
        let mut v = g
            .correspondences
            .iter()
            .map(|c| (c.ref_index, c.src_index))
            .collect::<Vec<_>>();
        v.sort();
        v
    };
    // Adding 1e7 rounds every input coordinate to ~2e-9 m, a float32-noise-level perturbation: the
    // correspondence set must survive it (their order may swap on float32 near-ties of coarse scores).
    assert_eq!(key(&base), key(&far));
    // Compare where the two transforms send the (shifted) source points: at ~1e7 m a rotation difference
    // of 1e-9 rad is centimetres of *translation* about the origin, but nanometres at the data.
    let (tb, tf) = (base.rigid(), far.rigid());
    let mut worst = 0.0f64;
    for q in &y {
        let a = tb.apply(q);
        let b = tf.apply(&[q[0] + o[0], q[1] + o[1], q[2] + o[2]]);
        worst = worst
            .max(((b[0] - o[0] - a[0]).powi(2) + (b[1] - o[1] - a[1]).powi(2) + (b[2] - o[2] - a[2]).powi(2)).sqrt());
    }
    let dr = common::deviation(&tb, &biequi::Rigid { r: tf.r, t: tb.t }).0;
    eprintln!("1e7 offset: rotation deviation {dr:.3e} rad, worst displacement of a source point {worst:.3e} m");
    assert!(dr < 1e-6 && worst < 1e-5, "{dr} {worst}");
}

#[test]
fn voxel_scaling_is_exact() {
    // The same scene at 1/20 scale with voxel_size = 0.025/20 gives the same correspondences and the
    // transform scaled back. This random model's hypotheses are ill-conditioned: rounding at the two scales
    // sends the verification ICP of two of its best sixteen to different places (agreement 20.5 against
    // 6.5), so the LGR winner is refined without verification here; tests/trained_model.rs checks the
    // default path with trained features.
    let r = registrar();
    let (x, y) = common::room_pair(8000, 6);
    let s = 0.05;
    let (base, g) = common::register_at_scale(&r, &RegisterOptions::default().with_verify_hypotheses(1), &x, &y, s);
    assert_eq!(g.correspondences.len(), base.correspondences.len());
    let (a, b) = (g.rigid(), base.rigid());
    assert!((a.r - b.r).norm() < 1e-6 && (a.t - b.t * s).norm() < 1e-6 * s.max(1e-3));
}

#[test]
fn invalid_options_and_no_correspondences() {
    let r = registrar();
    let (x, y) = common::room_pair(6000, 1);
    assert!(matches!(
        r.register_with(&x, &y, &RegisterOptions::default().with_threads(0)),
        Err(Error::InvalidOptions(_))
    ));
    assert!(matches!(
        r.register_with(&x, &y, &RegisterOptions::default().with_voxel_size(-1.0)),
        Err(Error::InvalidOptions(_))
    ));
    assert!(matches!(
        r.register_with(&x, &y, &RegisterOptions::default().with_acceptance_radius(f64::NAN)),
        Err(Error::InvalidOptions(_))
    ));
    // a model whose confidence threshold no score reaches
    let mut cfg = ModelConfig::tiny();
    cfg.fine_confidence = 1.5;
    let strict = Registrar::new(&ModelWeights::random(&cfg, 5)).unwrap();
    assert!(matches!(
        strict.register(&x, &y),
        Err(Error::NoCorrespondences { found: 0 })
    ));
}

fn meta(cfg: &ModelConfig) -> HashMap<String, String> {
    let mut m = HashMap::new();
    m.insert("format_version".into(), "1".into());
    m.insert("architecture".into(), "biequiformer".into());
    m.insert("config".into(), cfg.to_json());
    m
}

#[test]
fn bad_weight_files() {
    let cfg = ModelConfig::tiny();
    let t = ModelWeights::random_tensors(&cfg, 1);
    assert!(Registrar::new(&ModelWeights::serialize_raw(&t, meta(&cfg))).is_ok());
    let err = |bytes: Vec<u8>| match Registrar::new(&bytes) {
        Err(Error::Weights(w)) => w,
        other => panic!("expected a weights error, got {other:?}"),
    };
    assert!(matches!(
        err(b"not a safetensors file".to_vec()),
        WeightsError::Parse(_)
    ));
    let mut m = meta(&cfg);
    m.insert("format_version".into(), "2".into());
    assert!(matches!(err(ModelWeights::serialize_raw(&t, m)), WeightsError::FormatVersion { found } if found == "2"));
    let mut m = meta(&cfg);
    m.insert("architecture".into(), "geotransformer".into());
    assert!(matches!(
        err(ModelWeights::serialize_raw(&t, m)),
        WeightsError::Architecture { .. }
    ));
    let mut m = meta(&cfg);
    m.remove("config");
    assert!(matches!(
        err(ModelWeights::serialize_raw(&t, m)),
        WeightsError::MissingMetadata("config")
    ));
    // A confidence model is optional, but checked when present.
    assert!(Registrar::new(&ModelWeights::serialize_raw(&t, meta(&cfg)))
        .unwrap()
        .confidence_model()
        .is_none());
    let mut m = meta(&cfg);
    m.insert(
        "confidence".into(),
        "{\"version\": 7, \"bias\": 0, \"features\": []}".into(),
    );
    assert!(matches!(
        err(ModelWeights::serialize_raw(&t, m)),
        WeightsError::Confidence(msg) if msg.contains("version 7")
    ));
    let mut m = meta(&cfg);
    m.insert("config".into(), "{\"voxel_size\": 0.025}".into());
    assert!(matches!(
        err(ModelWeights::serialize_raw(&t, m)),
        WeightsError::Config(_)
    ));
    // missing tensor
    let mut t2 = t.clone();
    t2.remove("transformer.blocks.0.pair_attn.phi_norm.weight");
    assert!(matches!(err(ModelWeights::serialize_raw(&t2, meta(&cfg))),
        WeightsError::MissingTensor { name } if name == "transformer.blocks.0.pair_attn.phi_norm.weight"));
    // wrong shape (a small config's tensor in a tiny file)
    let mut t3 = t.clone();
    let big = ModelWeights::random_tensors(&ModelConfig::small(), 1);
    t3.insert(
        "backbone.levels.1.down.sca_nbr.weight".into(),
        big["backbone.levels.1.down.sca_nbr.weight"].clone(),
    );
    match err(ModelWeights::serialize_raw(&t3, meta(&cfg))) {
        WeightsError::ShapeMismatch { name, expected, got } => {
            assert_eq!(name, "backbone.levels.1.down.sca_nbr.weight");
            assert_eq!((expected, got), (vec![8, 8], vec![64, 32]));
        }
        e => panic!("{e}"),
    }
    // unused tensor
    let mut t4 = t.clone();
    t4.insert("transformer.blocks.7.extra.weight".into(), t["fine.dustbin"].clone());
    assert!(matches!(err(ModelWeights::serialize_raw(&t4, meta(&cfg))),
        WeightsError::UnusedTensors { names } if names == vec!["transformer.blocks.7.extra.weight".to_string()]));
    // NaN weight
    let mut t5 = t.clone();
    t5.get_mut("fine.gram.bias").unwrap().data[0] = f32::NAN;
    assert!(
        matches!(err(ModelWeights::serialize_raw(&t5, meta(&cfg))), WeightsError::NonFiniteTensor { name } if name == "fine.gram.bias")
    );
    // a float64 tensor among float32 ones
    let f64_bytes: Vec<u8> = t["fine.dustbin"]
        .data
        .iter()
        .flat_map(|&x| f64::from(x).to_le_bytes())
        .collect();
    let f32_bytes: Vec<(String, Vec<u8>)> = t
        .iter()
        .filter(|(k, _)| k.as_str() != "fine.dustbin")
        .map(|(k, v)| (k.clone(), v.data.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let mut views: Vec<(String, TensorView<'_>)> = f32_bytes
        .iter()
        .map(|(k, b)| (k.clone(), TensorView::new(Dtype::F32, t[k].shape.clone(), b).unwrap()))
        .collect();
    views.push((
        "fine.dustbin".into(),
        TensorView::new(Dtype::F64, t["fine.dustbin"].shape.clone(), &f64_bytes).unwrap(),
    ));
    assert!(matches!(err(safetensors::serialize(views, Some(meta(&cfg))).unwrap()),
        WeightsError::Dtype { name, got } if name == "fine.dustbin" && got == "F64"));
    // missing file
    assert!(matches!(
        Registrar::from_file("/nonexistent/model.safetensors"),
        Err(Error::Io(_))
    ));
}
