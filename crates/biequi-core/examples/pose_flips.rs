//! Which discrete decision flips when a posed cloud is rounded to float32 (`biequi eval --round f32`).
//!
//!     cargo run --release -p biequi-core --example pose_flips -- DATASET [BENCHMARK] [EVERY] [POSES]
//!
//! DATASET is a 3DMatch layout (e.g. ../shared/data/3dmatch-val), BENCHMARK 3DMatch (default) or
//! 3DLoMatch. For every EVERY-th scored pair (default 4) and POSES seeded random rotations (default 6,
//! alternately of the source and of the reference), it registers the canonical pair and the rotated one
//! with its coordinates rounded to float32, and reports the first stage whose discrete outcome differs:
//! input thinning (kept points), subsampling (pyramid levels), k-NN (neighbour lists), coarse top-k,
//! fine matches, the hypothesis ranking (LGR's winner and candidate count), or none (only the continuous
//! values and the refinement moved), with the deviation of the final transform from the canonical one.

use std::collections::BTreeMap;
use std::path::Path;

use biequi_core::nalgebra::{Matrix3, Rotation3, Vector3};
use biequi_core::registrar::{prepare, TRAINING_POINT_LIMIT};
use biequi_core::{Cloud, RegisterOptions, Registrar, Rigid, SplitMix64, Trace};

/// The stages in pipeline order, with whether the posed run's outcome matches the canonical one.
fn first_difference(canonical: &Trace, posed: &Trace, thinned: [bool; 2]) -> &'static str {
    let [a, b] = [&canonical.clouds, &posed.clouds];
    if thinned != [true, true] {
        return "thinning";
    }
    if (0..2).any(|c| a[c].pyramid.indices != b[c].pyramid.indices) {
        return "subsampling";
    }
    let knn_idx = |t: &[biequi_core::model::CloudTrace; 2], c: usize| {
        let p = &t[c].pyramid;
        (
            p.knn_down.iter().map(|k| k.idx.clone()).collect::<Vec<_>>(),
            p.knn_self.iter().map(|k| k.idx.clone()).collect::<Vec<_>>(),
            p.knn_up.iter().map(|k| k.idx.clone()).collect::<Vec<_>>(),
        )
    };
    if (0..2).any(|c| knn_idx(a, c) != knn_idx(b, c)) {
        return "k-NN";
    }
    let coarse = |t: &Trace| t.coarse.iter().map(|m| (m.ref_idx, m.src_idx)).collect::<Vec<_>>();
    if coarse(canonical) != coarse(posed) {
        return "coarse top-k";
    }
    let fine = |t: &Trace| {
        t.fine
            .iter()
            .map(|m| (m.ref_idx, m.src_idx, m.pair))
            .collect::<Vec<_>>()
    };
    if fine(canonical) != fine(posed) {
        return "fine matches";
    }
    let ranking = |t: &Trace| t.lgr.as_ref().map(|l| (l.winner, l.candidates.len()));
    if ranking(canonical) != ranking(posed) {
        return "hypothesis ranking";
    }
    "none"
}

fn deviation(a: &Rigid, b: &Rigid) -> (f64, f64) {
    let dr = (a.r - b.r).norm() / 2f64.sqrt();
    ((2.0 * (dr / 2.0).min(1.0).asin()).to_degrees(), (a.t - b.t).norm())
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = Path::new(
        args.first()
            .expect("usage: pose_flips DATASET [BENCHMARK] [EVERY] [POSES]"),
    );
    let benchmark = args.get(1).map_or("3DMatch", String::as_str);
    let every: usize = args.get(2).map_or(4, |v| v.parse().expect("EVERY"));
    let poses: usize = args.get(3).map_or(6, |v| v.parse().expect("POSES"));
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/biequi-small.safetensors");
    let reg = Registrar::from_file(weights).expect("shipped weights");
    let options = RegisterOptions::default().with_threads(2);
    let voxel = reg.config().voxel_size;

    let mut scenes: Vec<_> = std::fs::read_dir(root.join("benchmarks").join(benchmark))
        .expect("DATASET/benchmarks/BENCHMARK")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    scenes.sort();
    let mut pairs = Vec::new();
    for s in &scenes {
        let log = biequi_io::benchmark::read_gt_log(root.join("benchmarks").join(benchmark).join(s).join("gt.log"))
            .expect("gt.log");
        pairs.extend(log.into_iter().filter(|r| r.j > r.i + 1).map(|r| (s.clone(), r.i, r.j)));
    }
    let mut rng = SplitMix64::new(54);
    let mut counts: BTreeMap<&str, (usize, f64, f64)> = BTreeMap::new();
    println!("pair                                            pose  rotated    first difference     dev °      dev m");
    for (s, i, j) in pairs.iter().step_by(every.max(1)) {
        let read = |k: usize| {
            biequi_io::read_point_cloud(root.join("fragments").join(s).join(format!("cloud_bin_{k}.ply"))).unwrap()
        };
        let (x, y) = (read(*i), read(*j));
        let Ok((canon, canon_trace)) = reg.register_traced(&x, &y, &options) else {
            println!("{s} {i}-{j}: the canonical pair does not register; skipped");
            continue;
        };
        let kept = |p: &[[f64; 3]], c| prepare(p, c, 1.0, voxel, TRAINING_POINT_LIMIT).unwrap().input_index;
        let canon_kept = [kept(&x, Cloud::Reference), kept(&y, Cloud::Source)];
        for pose in 0..poses {
            let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
            let r: Matrix3<f64> = *Rotation3::from_scaled_axis(axis * (0.5 + rng.uniform() * 2.6)).matrix();
            let rotate = |p: &[[f64; 3]]| -> Vec<[f64; 3]> {
                p.iter()
                    .map(|q| (r * Vector3::from(*q)).map(|v| v as f32 as f64).into())
                    .collect()
            };
            let source_rotated = pose % 2 == 0;
            let (xs, ys) = if source_rotated {
                (x.clone(), rotate(&y))
            } else {
                (rotate(&x), y.clone())
            };
            let thinned = [
                kept(&xs, Cloud::Reference) == canon_kept[0],
                kept(&ys, Cloud::Source) == canon_kept[1],
            ];
            let (stage, dev) = match reg.register_traced(&xs, &ys, &options) {
                Ok((posed, posed_trace)) => {
                    // Back to the canonical frames: T = Rx⁻¹ · T' · Ry.
                    let rot = Rigid { r, t: Vector3::zeros() };
                    let est = if source_rotated {
                        posed.rigid().compose(&rot)
                    } else {
                        rot.inverse().compose(&posed.rigid())
                    };
                    (
                        first_difference(&canon_trace, &posed_trace, thinned),
                        deviation(&est, &canon.rigid()),
                    )
                }
                Err(_) => ("no registration", (f64::NAN, f64::NAN)),
            };
            let e = counts.entry(stage).or_default();
            e.0 += 1;
            e.1 = e.1.max(dev.0);
            e.2 = e.2.max(dev.1);
            println!(
                "{:<46} {pose:>5}  {:<9}  {stage:<18} {:>9.2e} {:>9.2e}",
                format!("{s} {i}-{j}"),
                if source_rotated { "source" } else { "reference" },
                dev.0,
                dev.1
            );
        }
    }
    println!("\nfirst difference      poses   largest dev °   largest dev m");
    for (stage, (n, deg, m)) in &counts {
        println!("{stage:<20} {n:>6} {deg:>15.2e} {m:>15.2e}");
    }
}
