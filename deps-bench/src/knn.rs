//! The nearest-neighbour queries of ICP and verification (`biequi_core::geometry::nearest_within`, the grid)
//! against kiddo's `ImmutableKdTree` answering the same contract exactly: the support of smallest
//! ([`tie_key`] of d², index) among those with d² < radius², or None.

use std::num::NonZero;

use biequi_core::geometry::{centroid, dist2, nearest_within, subsample, thin, tie_key, KnnIndex, Point, Rigid};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

/// Queries that took the tie path of [`kiddo_nearest_within`] (a second support within the tie margin).
static TIE_PATH: AtomicUsize = AtomicUsize::new(0);

use crate::{best_ms, data_dir};

type Tree = ImmutableKdTree<f64, 3>;
type Nearest = Option<(f64, usize)>;

/// Relative width within which two squared distances may share a tie key (a key keeps 8 significant
/// bits: at most 2⁻⁸ relative, twice that across a binade edge), with room for kiddo's own rounding.
const TIE_MARGIN: f64 = 1.0 / 64.0;

/// [`KnnIndex::nearest_within`]'s answer from the k-d tree: the two nearest within the radius; when the
/// second could tie the first (or the first sits at the radius), every support within the tie margin is
/// ranked by (tie key, index), as the grid ranks them.
fn kiddo_nearest_within(tree: &Tree, support: &[Point], q: &Point, radius: f64) -> Nearest {
    let r2 = radius * radius;
    let two = tree
        .query(q)
        .nearest_n::<SquaredEuclidean<f64>>(NonZero::new(2).expect("2 > 0"))
        .within(r2 * (1.0 + TIE_MARGIN))
        .execute();
    let first = two.first()?;
    let j0 = first.item as usize;
    let d0 = dist2(q, &support[j0]);
    let reach = d0 * (1.0 + TIE_MARGIN);
    let tie = two.get(1).is_some_and(|s| dist2(q, &support[s.item as usize]) <= reach);
    if !tie && d0 < r2 * (1.0 - TIE_MARGIN) {
        return Some((d0, j0));
    }
    TIE_PATH.fetch_add(1, Relaxed);
    tree.query(q)
        .within::<SquaredEuclidean<f64>>(reach)
        .unsorted()
        .execute()
        .into_iter()
        .map(|e| (dist2(q, &support[e.item as usize]), e.item as usize))
        .filter(|e| e.0 < r2)
        .min_by(|a, b| tie_key(a.0).total_cmp(&tie_key(b.0)).then(a.1.cmp(&b.1)))
}

fn kiddo_batch(tree: &Tree, support: &[Point], queries: &[Point], radius: f64) -> Vec<Nearest> {
    queries
        .par_iter()
        .map(|q| kiddo_nearest_within(tree, support, q, radius))
        .collect()
}

/// One measured situation: a support, the queries (already moved by the ground truth) and the radius.
struct Case {
    what: String,
    support: Vec<Point>,
    queries: Vec<Point>,
    radius: f64,
    /// Query batches against one index in a registration (ICP and verification iterations).
    batches: usize,
}

fn centred(p: &[Point]) -> (Vec<Point>, Point) {
    let c = centroid(p);
    (p.iter().map(|q| [q[0] - c[0], q[1] - c[1], q[2] - c[2]]).collect(), c)
}

fn pick(p: &[Point], idx: &[usize]) -> Vec<Point> {
    idx.iter().map(|&i| p[i]).collect()
}

fn read_rigid(m: &[f64]) -> Rigid {
    let mut a = [[0.0; 4]; 4];
    for (k, v) in m.iter().enumerate() {
        a[k / 4][k % 4] = *v;
    }
    Rigid::from_array(&a)
}

/// The cases, built as the registrar builds its clouds (MODEL.md: thinned at half the 2.5 cm voxel,
/// capped at 6,000 points, centred; the dense level is the pyramid's level 1).
fn cases() -> Option<Vec<Case>> {
    let d = data_dir()?;
    let read = |p: &str| biequi_io::read_point_cloud(d.join(p)).expect("a shared file");
    let tsv = std::fs::read_to_string(d.join("3dmatch/pairs.tsv")).ok()?;
    let row: Vec<&str> = tsv.lines().nth(1)?.split('\t').collect();
    let (src_raw, ref_raw) = (
        read(&format!("3dmatch/{}", row[2])),
        read(&format!("3dmatch/{}", row[3])),
    );
    let gt = read_rigid(
        &row[4]
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect::<Vec<f64>>(),
    );
    let (voxel, cap, acceptance) = (0.025, biequi_core::registrar::TRAINING_POINT_LIMIT, 0.1);
    let mut out = Vec::new();
    for (label, limit) in [("capped 6,000 (default)", cap), ("uncapped", 0)] {
        let (rc, cr) = centred(&ref_raw);
        let (sc, cs) = centred(&src_raw);
        let (rc, _) = centred(&pick(&rc, &thin(&rc, 0.5 * voxel, limit)));
        let (sc, _) = centred(&pick(&sc, &thin(&sc, 0.5 * voxel, limit)));
        // Ground truth between the recentred clouds (the re-centring shifts are small; exactness does not
        // depend on the pose, only the pair count does).
        let t = Rigid {
            r: gt.r,
            t: gt.r * nalgebra::Vector3::from(cs) + gt.t - nalgebra::Vector3::from(cr),
        };
        let ref_dense = pick(&rc, &subsample(&rc, voxel, 2)[1]);
        let src_dense: Vec<Point> = pick(&sc, &subsample(&sc, voxel, 2)[1])
            .iter()
            .map(|p| t.apply(p))
            .collect();
        out.push(Case {
            what: format!("3DMatch 6→0 {label}: ICP, thinned reference ← dense source, r = {acceptance}"),
            support: rc.clone(),
            queries: src_dense.clone(),
            radius: acceptance,
            batches: 16 * 10 + 30,
        });
        out.push(Case {
            what: format!("3DMatch 6→0 {label}: verification, dense reference ← dense source, r = {voxel}"),
            support: ref_dense,
            queries: src_dense,
            radius: voxel,
            batches: 16,
        });
    }
    let lidar = std::fs::read_to_string(d.join("lidar/T_target_source.txt")).ok()?;
    let t = read_rigid(
        &lidar
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect::<Vec<f64>>(),
    );
    let target = read("lidar/target.ply");
    let source: Vec<Point> = read("lidar/source.ply").iter().map(|p| t.apply(p)).collect();
    for radius in [0.1, 1.0] {
        out.push(Case {
            what: format!("LiDAR whole scans (no thinning): target ← source, r = {radius}"),
            support: target.clone(),
            queries: source.clone(),
            radius,
            batches: 30,
        });
    }
    Some(out)
}

/// The table: per case, index build and one query batch for each side (1 thread, best of `reps`), a
/// registration's worth (build + batches × query), and whether kiddo's answers equal the grid's with 1 and
/// with 2 threads.
pub fn table(reps: usize) {
    let Some(cases) = cases() else {
        println!("skipped: ../shared/data is missing");
        return;
    };
    let pool = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().expect("a pool");
    let (one, two) = (pool(1), pool(2));
    println!("| case | support | queries | pairs | grid build ms | kiddo build ms | grid query ms | kiddo query ms | per registration grid / kiddo ms | kiddo tie path | identical (1 and 2 threads) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for c in cases {
        let grid = KnnIndex::new(&c.support);
        let tree = Tree::new_from_slice(&c.support).expect("a k-d tree");
        let expected = one.install(|| nearest_within(&grid, &c.queries, c.radius));
        TIE_PATH.store(0, Relaxed);
        let identical = [&one, &two].iter().all(|p| {
            p.install(|| kiddo_batch(&tree, &c.support, &c.queries, c.radius)) == expected
                && p.install(|| nearest_within(&grid, &c.queries, c.radius)) == expected
        });
        let pairs = expected.iter().flatten().count();
        let ties = TIE_PATH.load(Relaxed) / 2;
        let (gb, kb, gq, kq) = one.install(|| {
            (
                best_ms(reps, || drop(std::hint::black_box(KnnIndex::new(&c.support)))),
                best_ms(reps, || drop(std::hint::black_box(Tree::new_from_slice(&c.support)))),
                best_ms(reps, || {
                    drop(std::hint::black_box(nearest_within(&grid, &c.queries, c.radius)))
                }),
                best_ms(reps, || {
                    drop(std::hint::black_box(kiddo_batch(
                        &tree, &c.support, &c.queries, c.radius,
                    )))
                }),
            )
        });
        let n = c.batches as f64;
        println!(
            "| {} | {} | {} | {pairs} | {gb:.2} | {kb:.2} | {gq:.2} | {kq:.2} | {:.0} / {:.0} ({} batches) | {ties} | {} |",
            c.what,
            c.support.len(),
            c.queries.len(),
            gb + n * gq,
            kb + n * kq,
            c.batches,
            if identical { "yes" } else { "NO" }
        );
        assert!(identical, "{}: kiddo's answers differ from the grid's", c.what);
    }
}
