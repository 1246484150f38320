//! The file readers: ours (`biequi_io`) against ply-rs-bw, npyz and pcd-rs, same output (`Vec<[f64; 3]>`).

use std::path::{Path, PathBuf};

use crate::ply_rs::{ply_rs_default, ply_rs_typed};
use crate::{alloc, best_ms, data_dir, same_bits};

/// The shared PLY files: 3DMatch fragments (binary), the LiDAR pair (binary, an extra field), the bunny
/// scans (ascii, with a range-grid element).
fn ply_files(d: &Path) -> Vec<PathBuf> {
    let mut f: Vec<PathBuf> = ["0", "6", "21", "34"]
        .iter()
        .map(|k| d.join(format!("3dmatch/fragments/7-scenes-redkitchen/cloud_bin_{k}.ply")))
        .collect();
    f.push(d.join("3dmatch-val/fragments/sun3d-hotel_umd-maryland_hotel3/cloud_bin_0.ply"));
    f.push(d.join("lidar/source.ply"));
    f.push(d.join("lidar/target.ply"));
    for b in ["bun000", "bun045", "top2", "chin"] {
        f.push(d.join(format!("bunny/{b}.ply")));
    }
    f
}

fn encoding(bytes: &[u8]) -> &'static str {
    let head = String::from_utf8_lossy(&bytes[..bytes.len().min(200)]).into_owned();
    if head.contains("format ascii") {
        "ascii"
    } else if head.contains("binary_little_endian") {
        "binary LE"
    } else {
        "binary BE"
    }
}

/// One table: per file, points, size, best-of-`reps` parse time of each reader from bytes in memory, and
/// whether all three gave identical points.
pub fn ply_table(reps: usize) {
    let Some(d) = data_dir() else {
        println!("skipped: ../shared/data is missing");
        return;
    };
    println!("| file | encoding | points | MB | biequi-io ms | ply-rs-bw typed ms | ply-rs-bw DefaultElement ms | typed / ours | identical |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let (mut ours_total, mut typed_total, mut default_total) = (0.0, 0.0, 0.0);
    for path in ply_files(&d) {
        let bytes = std::fs::read(&path).expect("a readable shared file");
        let ours = biequi_io::parse_ply(&bytes).expect("our reader reads the shared file");
        let typed = ply_rs_typed(&bytes).expect("ply-rs-bw reads the shared file");
        let default = ply_rs_default(&bytes).expect("ply-rs-bw reads the shared file");
        // Our ascii path keeps the text's float64 value of a `float` property; ply-rs-bw parses it as the
        // declared float32. Compare those after rounding ours to float32 (binary files: no rounding).
        let ours32: Vec<[f64; 3]> = ours.iter().map(|p| p.map(|v| v as f32 as f64)).collect();
        let exact = same_bits(&ours, &typed) && same_bits(&ours, &default);
        let identical = exact || (same_bits(&ours32, &typed) && same_bits(&ours32, &default));
        let worst = ours
            .iter()
            .zip(&typed)
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
            .fold(0.0f64, f64::max);
        let t_ours = best_ms(reps, || drop(std::hint::black_box(biequi_io::parse_ply(&bytes))));
        let t_typed = best_ms(reps, || drop(std::hint::black_box(ply_rs_typed(&bytes))));
        let t_default = best_ms(reps, || drop(std::hint::black_box(ply_rs_default(&bytes))));
        ours_total += t_ours;
        typed_total += t_typed;
        default_total += t_default;
        let name = path.strip_prefix(&d).unwrap_or(&path).display().to_string();
        println!(
            "| {name} | {} | {} | {:.2} | {t_ours:.2} | {t_typed:.2} | {t_default:.2} | {:.1}× | {} |",
            encoding(&bytes),
            ours.len(),
            bytes.len() as f64 / 1e6,
            t_typed / t_ours,
            if exact {
                "yes".to_string()
            } else if identical {
                format!("as float32 (ours keeps the text's float64: up to {worst:.1e} apart)")
            } else {
                "NO".to_string()
            }
        );
        assert!(identical, "{name}: the readers disagree");
    }
    println!(
        "| all | | | | {ours_total:.1} | {typed_total:.1} | {default_total:.1} | {:.1}× | |",
        typed_total / ours_total
    );
}

/// A 33-byte-payload PLY whose header declares `count` vertices, binary and ascii: each reader's result,
/// its largest single allocation and its peak live bytes.
pub fn huge_count() {
    println!("| input | reader | result | largest allocation | peak live bytes |");
    println!("|---|---|---|---|---|");
    for count in [4_000_000_000u64, 100_000_000] {
        for format in ["binary_little_endian", "ascii"] {
            let mut bytes = format!(
                "ply\nformat {format} 1.0\nelement vertex {count}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
            )
            .into_bytes();
            if format == "ascii" {
                bytes.extend_from_slice(b"1 2 3\n4 5 6\n");
            } else {
                bytes.extend((0..6).flat_map(|i| (i as f32).to_le_bytes()));
            }
            let input = format!("{} B, {format}, {count} declared", bytes.len());
            let readers: [(&str, fn(&[u8]) -> Result<Vec<[f64; 3]>, String>); 3] = [
                ("biequi-io", |b| biequi_io::parse_ply(b).map_err(|e| e.to_string())),
                ("ply-rs-bw typed", ply_rs_typed),
                ("ply-rs-bw DefaultElement", ply_rs_default),
            ];
            for (name, read) in readers {
                let (r, largest, peak) = alloc::measure(|| read(&bytes));
                let result = match r {
                    Ok(p) => format!("Ok({} points)", p.len()),
                    Err(e) => format!(
                        "Err({})",
                        e.lines().next().unwrap_or("").chars().take(70).collect::<String>()
                    ),
                };
                println!("| {input} | {name} | {result} | {largest} | {peak} |");
            }
        }
    }
}

/// NPY: ours against npyz on the shared fragments written as (N, 3) float64 (our writer) and float32.
pub fn npy_table(reps: usize) {
    let Some(d) = data_dir() else {
        println!("skipped: ../shared/data is missing");
        return;
    };
    let dir = std::env::temp_dir().join("biequi-deps-bench");
    std::fs::create_dir_all(&dir).expect("a scratch folder");
    println!("| file | points | dtype | biequi-io ms | npyz ms | npyz / ours | identical |");
    println!("|---|---|---|---|---|---|---|");
    for src in [
        "3dmatch/fragments/7-scenes-redkitchen/cloud_bin_21.ply",
        "lidar/source.ply",
    ] {
        let points = biequi_io::read_point_cloud(d.join(src)).expect("a shared file");
        let f64_path = dir.join("cloud.npy");
        biequi_io::write_npy(&f64_path, &points).expect("a scratch file");
        let f64_bytes = std::fs::read(&f64_path).expect("the scratch file");
        // float32: the same header with '<f4' and the values narrowed.
        let header_len = u16::from_le_bytes([f64_bytes[8], f64_bytes[9]]) as usize;
        let header = String::from_utf8_lossy(&f64_bytes[10..10 + header_len]).replace("<f8", "<f4");
        let mut f32_bytes = f64_bytes[..8].to_vec();
        f32_bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        f32_bytes.extend_from_slice(header.as_bytes());
        f32_bytes.extend(points.iter().flatten().flat_map(|&v| (v as f32).to_le_bytes()));
        for (dtype, bytes) in [("<f8", &f64_bytes), ("<f4", &f32_bytes)] {
            let npyz = |b: &[u8]| -> Vec<[f64; 3]> {
                let f = npyz::NpyFile::new(b).expect("npyz reads it");
                assert_eq!(f.shape(), &[points.len() as u64, 3]);
                let flat: Vec<f64> = if dtype == "<f8" {
                    f.into_vec::<f64>().expect("float64")
                } else {
                    f.into_vec::<f32>()
                        .expect("float32")
                        .into_iter()
                        .map(f64::from)
                        .collect()
                };
                flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
            };
            let ours = biequi_io::parse_npy(bytes).expect("our reader reads it");
            let theirs = npyz(bytes);
            let identical = same_bits(&ours, &theirs);
            let t_ours = best_ms(reps, || drop(std::hint::black_box(biequi_io::parse_npy(bytes))));
            let t_npyz = best_ms(reps, || drop(std::hint::black_box(npyz(bytes))));
            println!(
                "| {src} | {} | {dtype} | {t_ours:.2} | {t_npyz:.2} | {:.1}× | {} |",
                ours.len(),
                t_npyz / t_ours,
                if identical { "yes" } else { "NO" }
            );
            assert!(identical, "{src} {dtype}: the readers disagree");
        }
    }
}

/// PCD: ours against pcd-rs's dynamic reader (x, y, z the first three fields) on the shared PCD files.
pub fn pcd_table(reps: usize) {
    let Some(d) = data_dir() else {
        println!("skipped: ../shared/data is missing");
        return;
    };
    println!("| file | points | biequi-io ms | pcd-rs ms | pcd-rs / ours | identical |");
    println!("|---|---|---|---|---|---|");
    for name in ["readers/cloud_bin_0.pcd", "readers/cloud_bin_1.pcd"] {
        let bytes = std::fs::read(d.join(name)).expect("a shared file");
        let pcd = |b: &[u8]| -> Vec<[f64; 3]> {
            pcd_rs::DynReader::from_bytes(b)
                .expect("pcd-rs reads the header")
                .map(|r| {
                    let p = r.expect("a record").to_xyz::<f32>().expect("x, y, z as float32");
                    p.map(f64::from)
                })
                .collect()
        };
        let ours = biequi_io::parse_pcd(&bytes).expect("our reader reads it");
        let theirs = pcd(&bytes);
        let identical = same_bits(&ours, &theirs);
        let t_ours = best_ms(reps, || drop(std::hint::black_box(biequi_io::parse_pcd(&bytes))));
        let t_pcd = best_ms(reps, || drop(std::hint::black_box(pcd(&bytes))));
        println!(
            "| {name} | {} | {t_ours:.2} | {t_pcd:.2} | {:.1}× | {} |",
            ours.len(),
            t_pcd / t_ours,
            if identical { "yes" } else { "NO" }
        );
        assert!(identical, "{name}: the readers disagree");
    }
}
