//! Results do not depend on the thread count.

mod common;

use biequi::{ModelConfig, ModelWeights, RegisterOptions, Registrar};

#[test]
fn one_and_two_threads_agree() {
    for cfg in [ModelConfig::tiny(), ModelConfig::small()] {
        let reg = Registrar::new(&ModelWeights::random(&cfg, 11)).unwrap();
        let (x, y) = common::room_pair(12_000, 9);
        let a = reg
            .register_with(&x, &y, &RegisterOptions::default().with_threads(1))
            .unwrap();
        let b = reg
            .register_with(&x, &y, &RegisterOptions::default().with_threads(2))
            .unwrap();
        let ca: Vec<_> = a
            .correspondences
            .iter()
            .map(|c| (c.ref_index, c.src_index, c.score))
            .collect();
        let cb: Vec<_> = b
            .correspondences
            .iter()
            .map(|c| (c.ref_index, c.src_index, c.score))
            .collect();
        assert_eq!(ca, cb, "correspondences differ between 1 and 2 threads");
        let worst = a
            .t_ref_src
            .iter()
            .flatten()
            .zip(b.t_ref_src.iter().flatten())
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "{} correspondences; max |T1 − T2| = {worst:.3e} (bitwise equal: {})",
            ca.len(),
            a.t_ref_src == b.t_ref_src
        );
        assert!(worst <= 1e-6);
    }
}
