//! One `Registrar` shared by 8 threads gives, call for call, bitwise the results of serial calls.

mod common;

use biequi::{ModelConfig, ModelWeights, RegisterOptions, Registrar, Registration, Rigid, SplitMix64};

/// Everything of a registration but its timings, bit for bit.
fn fingerprint(r: &biequi::Result<Registration>) -> String {
    match r {
        Ok(r) => {
            let t: Vec<u64> = r.t_ref_src.iter().flatten().map(|v| v.to_bits()).collect();
            let c: Vec<(usize, usize, u32, bool)> = r
                .correspondences
                .iter()
                .map(|c| (c.ref_index, c.src_index, c.score.to_bits(), c.inlier))
                .collect();
            format!(
                "{t:?} {c:?} {} {} {:?}",
                r.inlier_count,
                r.inlier_ratio.to_bits(),
                r.num_superpoints
            )
        }
        Err(e) => format!("error: {e}"),
    }
}

/// The shipped model when present (it finds correspondences on these pairs), else a seeded random one.
fn registrar() -> Registrar {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/biequi-small.safetensors");
    if path.exists() {
        Registrar::from_file(&path).expect("shipped weights load")
    } else {
        eprintln!("models/biequi-small.safetensors absent: a random small model instead");
        Registrar::new(&ModelWeights::random(&ModelConfig::small(), 3)).unwrap()
    }
}

#[test]
fn eight_threads_sharing_one_registrar_match_serial_calls() {
    let reg = registrar();
    let mut rng = SplitMix64::new(29);
    let pairs: Vec<_> = (0..4)
        .map(|k| {
            let (x, y) = common::room_pair(9_000, 40 + k);
            let pose: Rigid = common::random_pose(&mut rng, 1.0);
            (x, common::transform(&pose, &y))
        })
        .collect();
    // Half the calls on a pool of their own, half on the global pool that all threads then share.
    let options = [RegisterOptions::default().with_threads(1), RegisterOptions::default()];
    let serial: Vec<Vec<String>> = options
        .iter()
        .map(|o| {
            pairs
                .iter()
                .map(|(x, y)| fingerprint(&reg.register_with(x, y, o)))
                .collect()
        })
        .collect();
    assert!(
        serial.iter().flatten().any(|f| !f.starts_with("error")),
        "no pair registered: the comparison would be empty"
    );
    let concurrent: Vec<Vec<(usize, usize, String)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..8)
            .map(|thread| {
                let (reg, pairs, options) = (&reg, &pairs, &options);
                s.spawn(move || {
                    (0..4)
                        .map(|call| {
                            let (p, o) = ((thread + call) % 4, (thread + call / 2) % 2);
                            let (x, y) = &pairs[p];
                            (p, o, fingerprint(&reg.register_with(x, y, &options[o])))
                        })
                        .collect()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("no thread panics"))
            .collect()
    });
    for (thread, calls) in concurrent.iter().enumerate() {
        for (p, o, f) in calls {
            assert_eq!(
                f, &serial[*o][*p],
                "thread {thread}: pair {p}, options {o} differ from the serial call"
            );
        }
    }
    eprintln!("32 concurrent calls on 8 threads: bitwise equal to the serial calls");
}
