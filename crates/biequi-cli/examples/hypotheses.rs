//! Diagnostic behind the verification score (models/TRAINING-LOG.md, "Refinement stage"): for every scored pair
//! (j − i > 1) of synthetic datasets in the 3DMatch layout, and for each of its K best local-to-global
//! hypotheses, one TSV row: the hypothesis' LGR inlier count, its errors against the ground truth before
//! and after the verification ICP, and what a score could use after that ICP — overlap of the dense source
//! with the reference at one and two voxels (`ov1`, `ov2`), coarse-feature similarity of superpoints within
//! four voxels (`csim`, `ccount`), fine-feature cosine agreement of dense points within a voxel (`fcos`,
//! `fcount`; the engine's score), how many dense source points land within the acceptance radius of
//! their nearest reference point in fine-feature space (`nn4`; `mnn4`: mutual nearest only), how many of the
//! `fcos` pairs have a cosine above 0.5 / 0.7 / 0.9 (`hi5`, `hi7`, `hi9`), a soft feature-nearest-neighbour
//! count over the same pairs (`soft05`, `soft20`: Σ exp((cos − the source point's best cosine) / τ), τ = 0.05
//! and 0.2), the scores of the fine correspondences it lays within the acceptance radius (`cons`: the
//! sum of the scores), how firmly they pin the pose down (`nspread`: `Comparison::normal_spread` of the `fcos`
//! pairs; `cspread`: the least standard deviation of the explained matches' source points, model units), the
//! engine's score (`score`: `refine::verification_score`) and the hypothesis itself (`[R | t]` row-major, model frame,
//! before its ICP). Run it on validation splits only.
//!
//!     cargo run --release -p biequi-cli --example hypotheses -- WEIGHTS K DATASET... > hypotheses.tsv
use biequi_core::geometry::{dist2, nearest_within, KnnIndex, Point, Rigid};
use biequi_core::model::{RunParams, Timings};
use biequi_core::refine::{icp, surface_normals, verification_score, DenseFeatures, Surface, VERIFY_ICP_ITERATIONS};
use biequi_core::registrar::{prepare, TRAINING_POINT_LIMIT};
use biequi_core::tensor::{matmul_nt, unit_rows};
use biequi_core::{Cloud, Registrar};
use std::path::Path;

fn errors(a: &Rigid, b: &Rigid) -> (f64, f64) {
    let c = (((a.r.transpose() * b.r).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    (c.acos().to_degrees(), (a.t - b.t).norm())
}

/// Source points, moved by `t`, within `radius` of a reference point.
fn overlap(reference: &KnnIndex<'_>, source: &[Point], t: &Rigid, radius: f64) -> usize {
    let moved: Vec<Point> = source.iter().map(|p| t.apply(p)).collect();
    nearest_within(reference, &moved, radius).iter().flatten().count()
}

/// The hypothesis (model frame, before its ICP) as 12 comma-separated numbers, rows of `[R | t]`.
fn row_major(t: &Rigid) -> String {
    (0..3)
        .flat_map(|i| [t.r[(i, 0)], t.r[(i, 1)], t.r[(i, 2)], t.t[i]])
        .map(|v| format!("{v:.6}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// Position of the largest value (the first of equals).
fn argmax(values: impl Iterator<Item = f32>) -> usize {
    values
        .enumerate()
        .fold(
            (0, f32::NEG_INFINITY),
            |best, (k, v)| if v > best.1 { (k, v) } else { best },
        )
        .0
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (*x as f64) * (*y as f64)).sum()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let reg = Registrar::from_file(&args[1])?;
    let k_max: usize = args[2].parse()?;
    let model = reg.model();
    let cfg = reg.config().clone();
    let params = RunParams {
        num_correspondences: cfg.num_correspondences,
        sinkhorn_iterations: cfg.sinkhorn_iterations,
        acceptance_radius: cfg.acceptance_radius,
    };
    println!("set\tbench\tscene\ti\tj\trank\tlgr\trre0\trte0\trre\trte\tov1\tov2\tndense\tcsim\tccount\tfcos\tfcount\tnn4\tmnn4\thi5\thi7\thi9\tsoft05\tsoft20\tcons\tnspread\tcspread\tscore\thypothesis");
    for dir in &args[3..] {
        let dir = Path::new(dir);
        let set = dir.file_name().unwrap().to_string_lossy().to_string();
        for bench in ["3DMatch", "3DLoMatch"] {
            let root = dir.join("benchmarks").join(bench);
            let mut scenes: Vec<String> = std::fs::read_dir(&root)?
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect();
            scenes.sort();
            for s in &scenes {
                let log = biequi_io::benchmark::read_gt_log(root.join(s).join("gt.log"))?;
                for r in log.into_iter().filter(|r| r.j > r.i + 1) {
                    let frag = dir.join("fragments").join(s);
                    let xi = biequi_io::read_point_cloud(frag.join(format!("cloud_bin_{}.ply", r.i)))?;
                    let yj = biequi_io::read_point_cloud(frag.join(format!("cloud_bin_{}.ply", r.j)))?;
                    let xp = prepare(&xi, Cloud::Reference, 1.0, cfg.voxel_size, TRAINING_POINT_LIMIT)?;
                    let yp = prepare(&yj, Cloud::Source, 1.0, cfg.voxel_size, TRAINING_POINT_LIMIT)?;
                    let (x, cx, y, cy) = (xp.points, xp.centroid, yp.points, yp.centroid);
                    let gt = Rigid::from_array(&r.m);
                    // x_m = R y_m + (R cy + t − cx)
                    let gt_m = Rigid {
                        r: gt.r,
                        t: gt.r * nalgebra::Vector3::from(cy) + gt.t - nalgebra::Vector3::from(cx),
                    };
                    let mut timings = Timings::default();
                    let (trace, lgr) = model.run(&x, &y, &params, &mut timings)?;
                    let Ok(lgr) = lgr else { continue };
                    let dl = cfg.dense_level;
                    let sl = cfg.num_levels - 1;
                    let pyr = |c: usize, l: usize| &trace.clouds[c].pyramid.points[l];
                    let dense_y: Vec<Point> = pyr(1, dl).clone();
                    let dense_x = pyr(0, dl);
                    let sup_x = pyr(0, sl);
                    let sup_y = pyr(1, sl);
                    let normals = surface_normals(&x);
                    let surface = Surface::with_normals(&x, normals.iter().map(|n| n.normal).collect());
                    let full_index = KnnIndex::new(&x);
                    let dense_index = KnnIndex::new(dense_x);
                    let sup_index = KnnIndex::new(sup_x);
                    let d = cfg.d_model;
                    let df = trace.clouds[0].fine_features.len() / dense_x.len();
                    let fx = &trace.clouds[0].fine_features;
                    let fy = &trace.clouds[1].fine_features;
                    let cxf = &trace.clouds[0].coarse_features;
                    let cyf = &trace.clouds[1].coarse_features;
                    // Feature nearest neighbours over all dense points: source → reference, and mutual pairs.
                    let (nx, ny) = (dense_x.len(), dense_y.len());
                    let sim = matmul_nt(&unit_rows(fy, df), ny, df, &unit_rows(fx, df), nx);
                    let src_nn: Vec<usize> = sim.chunks_exact(nx).map(|row| argmax(row.iter().copied())).collect();
                    let ref_nn: Vec<usize> = (0..nx).map(|j| argmax((0..ny).map(|i| sim[i * nx + j]))).collect();
                    let feature_inliers = |t: &Rigid, radius: f64, mutual: bool| {
                        (0..ny)
                            .filter(|&i| !mutual || ref_nn[src_nn[i]] == i)
                            .filter(|&i| dist2(&t.apply(&dense_y[i]), &dense_x[src_nn[i]]) < radius * radius)
                            .count()
                    };
                    // The engine's own consensus measure (`refine::verify`).
                    let dense_normals = trace.clouds[0].pyramid.indices[dl]
                        .iter()
                        .map(|&k| normals[k])
                        .collect();
                    let engine_features = DenseFeatures::new(dense_x, dense_normals, fx, fy, df);
                    let xs: Vec<Point> = trace.fine.iter().map(|c| dense_x[c.ref_idx]).collect();
                    let ys: Vec<Point> = trace.fine.iter().map(|c| dense_y[c.src_idx]).collect();
                    for (rank, c) in lgr.candidates.iter().take(k_max).enumerate() {
                        let lgr_count = xs
                            .iter()
                            .zip(&ys)
                            .filter(|(a, b)| biequi_core::lgr::is_inlier(c, a, b, params.acceptance_radius))
                            .count();
                        let (rre0, rte0) = errors(c, &gt_m);
                        let t = icp(&surface, &dense_y, c, params.acceptance_radius, VERIFY_ICP_ITERATIONS);
                        let (rre, rte) = errors(&t, &gt_m);
                        let ov1 = overlap(&full_index, &dense_y, &t, cfg.voxel_size);
                        let ov2 = overlap(&full_index, &dense_y, &t, 2.0 * cfg.voxel_size);
                        // Coarse: moved source superpoints near a reference superpoint.
                        let moved_s: Vec<Point> = sup_y.iter().map(|p| t.apply(p)).collect();
                        let nn_s = nearest_within(&sup_index, &moved_s, 4.0 * cfg.voxel_size);
                        let (mut csim, mut ccount) = (0.0, 0);
                        for (i, nn) in nn_s.iter().enumerate() {
                            if let Some((_, j)) = nn {
                                csim += dot(&cyf[i * d..(i + 1) * d], &cxf[j * d..(j + 1) * d]);
                                ccount += 1;
                            }
                        }
                        // Fine: moved dense source points near a dense reference point.
                        let moved_d: Vec<Point> = dense_y.iter().map(|p| t.apply(p)).collect();
                        let nn_d = nearest_within(&dense_index, &moved_d, cfg.voxel_size);
                        let (mut fcos, mut fcount) = (0.0, 0);
                        // Pairs above cosine 0.5 / 0.7 / 0.9, and soft feature-nearest-neighbour counts:
                        // exp((cos − the source point's best cosine) / τ) for τ = 0.05 and 0.2.
                        let (mut high, mut soft) = ([0usize; 3], [0.0f64; 2]);
                        for (i, nn) in nn_d.iter().enumerate() {
                            if let Some((_, j)) = nn {
                                let a = &fy[i * df..(i + 1) * df];
                                let b = &fx[j * df..(j + 1) * df];
                                let cos = dot(a, b) / (dot(a, a).sqrt() * dot(b, b).sqrt()).max(1e-12);
                                fcos += cos;
                                fcount += 1;
                                for (h, level) in high.iter_mut().zip([0.5, 0.7, 0.9]) {
                                    *h += usize::from(cos > level);
                                }
                                let best = sim[i * nx + src_nn[i]] as f64;
                                for (s, tau) in soft.iter_mut().zip([0.05, 0.2]) {
                                    *s += ((cos - best) / tau).exp();
                                }
                            }
                        }
                        let consensus = engine_features.consensus(&dense_y, &trace.fine, &t, params.acceptance_radius);
                        let comparison = engine_features.compare(&dense_y, &t, cfg.voxel_size);
                        let (cons, nspread, cspread) = (consensus.score, comparison.normal_spread(), consensus.spread);
                        let score = verification_score(&comparison, &consensus);
                        let nn4 = feature_inliers(&t, params.acceptance_radius, false);
                        let mnn4 = feature_inliers(&t, params.acceptance_radius, true);
                        println!(
                            "{set}\t{bench}\t{s}\t{}\t{}\t{rank}\t{lgr_count}\t{rre0:.3}\t{rte0:.4}\t{rre:.3}\t{rte:.4}\t{ov1}\t{ov2}\t{}\t{csim:.4}\t{ccount}\t{fcos:.4}\t{fcount}\t{nn4}\t{mnn4}\t{}\t{}\t{}\t{:.4}\t{:.4}\t{cons:.4}\t{nspread:.5}\t{cspread:.4}\t{score:.4}\t{}",
                            r.i,
                            r.j,
                            dense_y.len(),
                            high[0],
                            high[1],
                            high[2],
                            soft[0],
                            soft[1],
                            row_major(c)
                        );
                    }
                    eprintln!("{set} {bench} {s} {} {}", r.i, r.j);
                }
            }
        }
    }
    Ok(())
}
