//! The readers on the real scans in `../shared/data` (see its README). Skipped, saying so, when absent.

use std::path::PathBuf;

fn data_dir() -> Option<PathBuf> {
    let d = std::env::var_os("BIEQUI_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipped: no real data at {} (set BIEQUI_DATA)", d.display());
        None
    }
}

fn extent(p: &[[f64; 3]]) -> [f64; 3] {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for q in p {
        for k in 0..3 {
            lo[k] = lo[k].min(q[k]);
            hi[k] = hi[k].max(q[k]);
        }
    }
    [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]]
}

fn check(rel: &str, n: usize, min_extent: f64, max_extent: f64) {
    let Some(d) = data_dir() else { return };
    let p = biequi_io::read_point_cloud(d.join(rel)).unwrap();
    assert_eq!(p.len(), n, "{rel}");
    assert!(
        p.iter().flatten().all(|v| v.is_finite()),
        "{rel}: non-finite coordinate"
    );
    let e = extent(&p);
    let m = e.iter().copied().fold(0.0, f64::max);
    assert!((min_extent..max_extent).contains(&m), "{rel}: extent {e:?}");
}

#[test]
fn threedmatch_binary_le_ply() {
    check(
        "3dmatch/fragments/7-scenes-redkitchen/cloud_bin_0.ply",
        18977,
        1.0,
        10.0,
    );
}

#[test]
fn bunny_ascii_ply() {
    check("bunny/bun000.ply", 40256, 0.1, 0.3);
}

#[test]
fn lidar_ply_with_extra_field() {
    check("lidar/source.ply", 69792, 10.0, 1000.0);
}

#[test]
fn readers_binary_pcd() {
    check("readers/cloud_bin_0.pcd", 3903, 0.1, 100.0);
}

#[test]
fn every_real_file_reads() {
    let Some(d) = data_dir() else { return };
    let mut n = 0;
    for sub in ["3dmatch/fragments/7-scenes-redkitchen", "bunny", "lidar", "readers"] {
        for e in std::fs::read_dir(d.join(sub)).unwrap() {
            let p = e.unwrap().path();
            if matches!(p.extension().and_then(|e| e.to_str()), Some("ply" | "pcd")) {
                let c = biequi_io::read_point_cloud(&p).unwrap();
                assert!(c.len() > 1000, "{}: {} points", p.display(), c.len());
                n += 1;
            }
        }
    }
    assert_eq!(n, 4 + 10 + 2 + 2);
}

#[test]
fn gt_log_and_info_of_the_benchmark() {
    let Some(d) = data_dir() else { return };
    let b = d.join("3dmatch/benchmarks/3DLoMatch/7-scenes-redkitchen");
    let log = biequi_io::benchmark::read_gt_log(b.join("gt.log")).unwrap();
    let info = biequi_io::benchmark::read_gt_info(b.join("gt.info")).unwrap();
    assert_eq!(log.len(), 3);
    assert_eq!(info.len(), 3);
    assert_eq!((log[0].i, log[0].j, log[0].n), (0, 34, 60));
    assert_eq!(log[0].m[3], [0.0, 0.0, 0.0, 1.0]);
    assert_eq!(info[0].m[0][0], info[0].m[1][1]);
    let t = biequi_io::read_transform(d.join("lidar/T_target_source.txt")).unwrap();
    assert_eq!(t[3], [0.0, 0.0, 0.0, 1.0]);
}
