//! `RegisterOptions::second_look`: below the threshold the answer is the plain registration at
//! `SECOND_LOOK_POINTS`× `max_points` if it is more confident by `SECOND_LOOK_MARGIN`, else the one at
//! `max_points`, bitwise, for raw and prepared clouds; at or above it, and without a confidence model, the
//! plain registration.

mod common;

use biequi::synthetic::room_pair;
use biequi::{
    Cloud, Error, ModelConfig, ModelWeights, RegisterOptions, Registrar, Registration, SECOND_LOOK_MARGIN,
    SECOND_LOOK_POINTS,
};

/// The result without its timings, which differ from run to run.
fn untimed(r: Result<Registration, Error>) -> Registration {
    let mut r = r.expect("registers");
    r.timings = Default::default();
    r
}

#[test]
fn a_second_look_keeps_the_more_confident_of_two_plain_registrations() {
    let (x, y) = room_pair(60_000, 4);
    let cap = 3000;
    let once = RegisterOptions::default().with_threads(2).with_second_look(0.0);
    let mut chosen = [0, 0];
    for seed in 1..=4 {
        let reg = common::random_registrar_with_confidence(&ModelConfig::tiny(), seed);
        let first = untimed(reg.register_with(&x, &y, &once.clone().with_max_points(cap)));
        let denser = (cap as f64 * SECOND_LOOK_POINTS).round() as usize;
        let second = untimed(reg.register_with(&x, &y, &once.clone().with_max_points(denser)));
        assert_eq!((first.looks, first.max_points, second.max_points), (1, cap, denser));
        let p = first.confidence.expect("the weights carry a confidence model");
        let mut expected = if second.confidence.unwrap() > p + SECOND_LOOK_MARGIN {
            chosen[1] += 1;
            second.clone()
        } else {
            chosen[0] += 1;
            first.clone()
        };
        expected.looks = 2;

        let looking = RegisterOptions::default()
            .with_threads(2)
            .with_max_points(cap)
            .with_second_look(1.0);
        assert_eq!(untimed(reg.register_with(&x, &y, &looking)), expected, "seed {seed}");
        // Prepared clouds make their second-look density once and keep it.
        let px = reg.prepare_with(&x, Cloud::Reference, &looking).unwrap();
        let py = reg.prepare_with(&y, Cloud::Source, &looking).unwrap();
        for _ in 0..2 {
            assert_eq!(
                untimed(reg.register_prepared(&px, &py, &looking)),
                expected,
                "seed {seed}, prepared"
            );
        }
        assert_eq!(
            untimed(reg.register_prepared(&x, &py, &looking)),
            expected,
            "seed {seed}, one prepared"
        );

        // Not below the threshold: one look.
        let at = looking.clone().with_second_look(p);
        assert_eq!(
            untimed(reg.register_with(&x, &y, &at)),
            first,
            "seed {seed}, at the threshold"
        );
    }
    // Both outcomes were exercised, or the test proves half of what it says.
    assert!(chosen[0] > 0 && chosen[1] > 0, "first kept / second kept: {chosen:?}");
}

#[test]
fn without_a_confidence_model_or_thinning_there_is_no_second_look() {
    let (x, y) = room_pair(40_000, 4);
    let reg = Registrar::new(&ModelWeights::random(&ModelConfig::tiny(), 5)).unwrap();
    let always = RegisterOptions::default().with_threads(2).with_second_look(1.0);
    assert_eq!(reg.register_with(&x, &y, &always).unwrap().looks, 1);
    let reg = common::random_registrar_with_confidence(&ModelConfig::tiny(), 1);
    let r = reg.register_with(&x, &y, &always.clone().with_max_points(0)).unwrap();
    assert_eq!((r.looks, r.max_points), (1, 0));
}

#[test]
fn a_second_look_threshold_outside_0_1_is_refused() {
    let (x, y) = room_pair(20_000, 4);
    let reg = common::random_registrar_with_confidence(&ModelConfig::tiny(), 1);
    for p in [-0.1, 1.5, f64::NAN] {
        let e = reg
            .register_with(&x, &y, &RegisterOptions::default().with_second_look(p))
            .unwrap_err();
        assert!(
            matches!(&e, Error::InvalidOptions(m) if m.contains("second_look")),
            "{p}: {e}"
        );
    }
}
