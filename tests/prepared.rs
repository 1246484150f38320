//! `Registrar::prepare_with` + `register_prepared` give bitwise the plain call's result for every mix of
//! prepared and raw clouds, reuse one prepared cloud across calls and roles, and refuse a prepared cloud
//! made with other options.

use biequi::synthetic::room_pair;
use biequi::{Cloud, Error, ModelConfig, ModelWeights, RegisterOptions, Registrar, Registration};

/// The result without its timings, which differ from run to run.
fn untimed(r: Result<Registration, Error>) -> Result<Registration, String> {
    r.map(|mut r| {
        r.timings = Default::default();
        r
    })
    .map_err(|e| e.to_string())
}

#[test]
fn prepared_clouds_register_bitwise_like_raw_ones() {
    let reg = Registrar::new(&ModelWeights::random(&ModelConfig::tiny(), 5)).unwrap();
    let (x, y) = room_pair(60_000, 4);
    for opts in [
        RegisterOptions::default().with_threads(2),
        RegisterOptions::default()
            .with_threads(1)
            .with_max_points(0)
            .with_voxel_size(0.03),
        RegisterOptions::default().with_threads(2).with_refine_iterations(0),
    ] {
        let plain = untimed(reg.register_with(&x, &y, &opts));
        assert!(plain.is_ok(), "{plain:?}");
        let px = reg.prepare_with(&x, Cloud::Reference, &opts).unwrap();
        let py = reg.prepare_with(&y, Cloud::Source, &opts).unwrap();
        assert!(px.timings().total > 0.0 && px.timings().subsample > 0.0);
        assert_eq!(
            untimed(reg.register_prepared(&px, &y, &opts)),
            plain,
            "prepared reference"
        );
        assert_eq!(untimed(reg.register_prepared(&x, &py, &opts)), plain, "prepared source");
        assert_eq!(untimed(reg.register_prepared(&px, &py, &opts)), plain, "both prepared");
        // again, and with the roles swapped: the cached stages are not changed by use
        assert_eq!(untimed(reg.register_prepared(&px, &py, &opts)), plain, "reused");
        let swapped = untimed(reg.register_with(&y, &x, &opts));
        assert_eq!(
            untimed(reg.register_prepared(&py, &px, &opts)),
            swapped,
            "roles swapped"
        );
    }
}

#[test]
fn a_cloud_prepared_with_other_options_is_refused() {
    let reg = Registrar::new(&ModelWeights::random(&ModelConfig::tiny(), 5)).unwrap();
    let (x, y) = room_pair(20_000, 4);
    let px = reg.prepare(&x, Cloud::Reference).unwrap();
    for opts in [
        RegisterOptions::default().with_max_points(1000),
        RegisterOptions::default().with_voxel_size(0.05),
    ] {
        match reg.register_prepared(&px, &y, &opts) {
            Err(Error::InvalidOptions(m)) => assert!(m.contains("prepared reference"), "{m}"),
            other => panic!("expected InvalidOptions, got {:?}", other.map(|r| r.t_ref_src)),
        }
    }
    let other = Registrar::new(&ModelWeights::random(&ModelConfig::tiny(), 6)).unwrap();
    match other.register_prepared(&px, &y, &RegisterOptions::default()) {
        Err(Error::InvalidOptions(m)) => assert!(m.contains("another Registrar"), "{m}"),
        other => panic!("expected InvalidOptions, got {:?}", other.map(|r| r.t_ref_src)),
    }
    // the errors of preparation name the role given
    match reg.prepare(&[] as &[[f64; 3]], Cloud::Source) {
        Err(Error::EmptyCloud { cloud }) => assert_eq!(cloud, Cloud::Source),
        other => panic!("expected EmptyCloud, got {:?}", other.map(|p| p.frame().points.len())),
    }
}

#[test]
fn with_an_automatic_voxel_size_a_prepared_cloud_brings_its_own() {
    let reg = Registrar::new(&ModelWeights::random(&ModelConfig::tiny(), 5)).unwrap();
    let (x, y) = room_pair(20_000, 4);
    // 40× the training scale: the estimate leaves the model's own voxel size
    let big = |p: &[[f64; 3]]| p.iter().map(|q| q.map(|v| v * 40.0)).collect::<Vec<_>>();
    let (x, y) = (big(&x), big(&y));
    let opts = RegisterOptions::default().with_threads(2);
    let px = reg.prepare_with(&x, Cloud::Reference, &opts).unwrap();
    let model_voxel = reg.config().voxel_size;
    let own = biequi::voxel::voxel_for_radius(biequi::voxel::robust_radius(&x), model_voxel).unwrap();
    assert_eq!(px.voxel_size(), own);
    assert!(own > 10.0 * model_voxel, "{own}");
    let at_own = untimed(reg.register_with(&x, &y, &opts.clone().with_voxel_size(own)));
    assert!(at_own.is_ok(), "{at_own:?}");
    assert_eq!(untimed(reg.register_prepared(&px, &y, &opts)), at_own);
    assert_eq!(reg.register_prepared(&px, &y, &opts).unwrap().voxel_size, own);
    // a source prepared at another size cannot join it
    let small: Vec<[f64; 3]> = y.iter().map(|q| q.map(|v| v / 40.0)).collect();
    let ps = reg.prepare_with(&small, Cloud::Source, &opts).unwrap();
    match reg.register_prepared(&px, &ps, &opts) {
        Err(Error::InvalidOptions(m)) => assert!(m.contains("prepared source"), "{m}"),
        other => panic!("expected InvalidOptions, got {:?}", other.map(|r| r.t_ref_src)),
    }
}
