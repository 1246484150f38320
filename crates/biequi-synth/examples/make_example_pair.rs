//! Writes the repository's example pair: `cargo run -p biequi-synth --release --example make_example_pair -- examples/pair`
//!
//! Generates scene `TEST_SEEDS.start` (seed 2000000) with the default configuration, picks the pair with
//! overlap closest to 55 % among those with 40–70 % overlap (preferring j − i > 1, which the benchmark
//! scores), thins both fragments on the finest voxel grid (2.5 cm, 3 cm, ...) that leaves at most 25 000 points
//! per cloud (the generator's own deterministic thinning) and
//! writes `ref.ply` (cloud_bin_i), `src.ply` (cloud_bin_j) and `T_ref_src.txt` (row-major 4 × 4, maps src
//! into ref, 17 significant digits).

use biequi_synth::{generate_scene_data, overlap, voxel_thin, SynthConfig, TEST_SEEDS};
use std::io::Write;
use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "examples/pair".into()));
    std::fs::create_dir_all(&out).unwrap();
    let cfg = SynthConfig::default();
    let seed = TEST_SEEDS.start;
    let data = generate_scene_data(&cfg, seed);
    let best = data
        .pairs
        .iter()
        .filter(|p| (0.4..=0.7).contains(&p.overlap))
        .min_by(|a, b| {
            let key = |p: &biequi_synth::PairRecord| {
                (
                    (p.j - p.i <= 1) as u8,
                    ((p.overlap - 0.55).abs() * 1e6) as i64,
                    p.i,
                    p.j,
                )
            };
            key(a).cmp(&key(b))
        })
        .expect("no pair with 40-70 % overlap in the scene");
    let thin = |k: usize, voxel: f64| {
        voxel_thin(
            data.fragments[k]
                .points
                .iter()
                .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]),
            voxel,
        )
    };
    // The finest voxel (in 5 mm steps from 2.5 cm) that leaves both clouds at most 25 000 points.
    let mut mm = 25;
    let (voxel, r, s) = loop {
        let voxel = mm as f64 / 1000.0;
        let (r, s) = (thin(best.i, voxel), thin(best.j, voxel));
        if r.len().max(s.len()) <= 25_000 {
            break (voxel, r, s);
        }
        mm += 5;
    };
    biequi_io::write_ply_f32(out.join("ref.ply"), &r).unwrap();
    biequi_io::write_ply_f32(out.join("src.ply"), &s).unwrap();
    let mut f = std::fs::File::create(out.join("T_ref_src.txt")).unwrap();
    for row in 0..4 {
        let v: Vec<String> = (0..4).map(|c| format!("{:.16e}", best.t_ref_src[(row, c)])).collect();
        writeln!(f, "{}", v.join(" ")).unwrap();
    }
    let ov = overlap(&r, &s, &best.t_ref_src, cfg.overlap_radius);
    let rot = nalgebra::Rotation3::from_matrix(&best.t_ref_src.fixed_view::<3, 3>(0, 0).into_owned());
    println!(
        "scene {} pair cloud_bin_{} (ref, {} -> {} points) / cloud_bin_{} (src, {} -> {} points): overlap {:.3} at 6 mm, {:.3} after thinning to {voxel} m; rotation {:.1} deg, translation {:.3} m",
        data.name,
        best.i,
        data.fragments[best.i].points.len(),
        r.len(),
        best.j,
        data.fragments[best.j].points.len(),
        s.len(),
        best.overlap,
        ov,
        rot.angle().to_degrees(),
        best.t_ref_src.fixed_view::<3, 1>(0, 3).norm()
    );
}
