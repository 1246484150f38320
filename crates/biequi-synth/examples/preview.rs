//! Renders a fragment of a synthetic scene to PNG images for a visual check.
//!
//! `cargo run -p biequi-synth --release --example preview -- SEED FRAGMENT OUT_PREFIX`
//! writes `OUT_PREFIX_view.png` (the fragment seen from behind and above its first camera, shaded by
//! depth-gradient) and `OUT_PREFIX_top.png` (top view of the fragment in world coordinates).

use biequi_synth::SynthConfig;
use nalgebra::{Point3, Rotation3, Vector3};

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// Grey-scale PNG with stored (uncompressed) deflate blocks.
fn write_png(path: &str, w: usize, h: usize, px: &[u8]) {
    let mut raw = Vec::with_capacity((w + 1) * h);
    for row in px.chunks(w) {
        raw.push(0);
        raw.extend_from_slice(row);
    }
    let mut z = vec![0x78, 0x01];
    for (k, chunk) in raw.chunks(65535).enumerate() {
        let last = (k + 1) * 65535 >= raw.len();
        z.push(last as u8);
        z.extend_from_slice(&(chunk.len() as u16).to_le_bytes());
        z.extend_from_slice(&(!(chunk.len() as u16)).to_le_bytes());
        z.extend_from_slice(chunk);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &x in &raw {
        a = (a + x as u32) % 65521;
        b = (b + a) % 65521;
    }
    z.extend_from_slice(&((b << 16) | a).to_be_bytes());
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut chunk = |t: &[u8], d: &[u8]| {
        out.extend_from_slice(&(d.len() as u32).to_be_bytes());
        let mut td = t.to_vec();
        td.extend_from_slice(d);
        out.extend_from_slice(&td);
        out.extend_from_slice(&crc32(&td).to_be_bytes());
    };
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&(w as u32).to_be_bytes());
    ihdr.extend_from_slice(&(h as u32).to_be_bytes());
    ihdr.extend_from_slice(&[8, 0, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &z);
    chunk(b"IEND", &[]);
    std::fs::write(path, out).unwrap();
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let seed: u64 = a.get(1).map_or(0, |s| s.parse().unwrap());
    let k: usize = a.get(2).map_or(0, |s| s.parse().unwrap());
    let nfrag: usize = a.get(4).map_or(k + 2, |s| s.parse().unwrap());
    let prefix = a.get(3).cloned().unwrap_or_else(|| "/tmp/preview".into());
    let mut cfg = SynthConfig {
        fragments_per_scene: nfrag.max(k + 2),
        ..Default::default()
    };
    // BIEQUI_ROOM_SHARE=1 makes the scene a whole furnished room of the library.
    if let Some(v) = std::env::var_os("BIEQUI_ROOM_SHARE") {
        cfg.mesh_room_share = v.to_str().unwrap().parse().unwrap();
    }
    // BIEQUI_ASSETS=DIR mixes in catalogue meshes.
    let lib = std::env::var_os("BIEQUI_ASSETS")
        .map(|d| biequi_synth::assets::AssetLibrary::load(std::path::Path::new(&d)).expect("mesh library"));
    let data = biequi_synth::dataset::generate_scene_data_with(&cfg, seed, lib.as_ref());
    println!(
        "{}: {} catalogue meshes in the scene",
        data.source,
        data.meshes_used.len()
    );
    let frag = &data.fragments[k];
    println!(
        "scene {} fragment {k}: {} points, {} pairs in the scene",
        data.name,
        frag.points.len(),
        data.pairs.len()
    );
    // Virtual camera: 1.2 m behind and 0.6 m above the first camera, looking at the fragment's centroid.
    let (w, h) = (800usize, 600usize);
    let f = 420.0;
    let n = frag.points.len().max(1) as f64;
    let c = frag.points.iter().fold(Vector3::zeros(), |a, p| {
        a + Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    }) / n;
    let eye = Vector3::new(0.3, -0.5, -0.8);
    let fwd = (c - eye).normalize();
    let x = fwd.cross(&Vector3::new(0.0, -1.0, 0.0)).normalize();
    let y = fwd.cross(&x);
    let rot = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, fwd]));
    let mut zbuf = vec![f64::INFINITY; w * h];
    for p in &frag.points {
        let q = rot.inverse() * (Point3::new(p[0] as f64, p[1] as f64, p[2] as f64).coords - eye);
        if q.z < 0.1 {
            continue;
        }
        let u = (f * q.x / q.z + w as f64 / 2.0) as i64;
        let v = (f * q.y / q.z + h as f64 / 2.0) as i64;
        for du in 0..2 {
            for dv in 0..2 {
                let (uu, vv) = (u + du, v + dv);
                if uu >= 0 && vv >= 0 && (uu as usize) < w && (vv as usize) < h {
                    let i = vv as usize * w + uu as usize;
                    if q.z < zbuf[i] {
                        zbuf[i] = q.z;
                    }
                }
            }
        }
    }
    let mut img = vec![0u8; w * h];
    for v in 1..h - 1 {
        for u in 1..w - 1 {
            let z = zbuf[v * w + u];
            if !z.is_finite() {
                continue;
            }
            let zx = zbuf[v * w + u + 1];
            let zy = zbuf[(v + 1) * w + u];
            let gx = if zx.is_finite() { (zx - z) * f / z } else { 0.0 };
            let gy = if zy.is_finite() { (zy - z) * f / z } else { 0.0 };
            let n = Vector3::new(-gx, -gy, 1.0).normalize();
            let l = Vector3::new(0.4, -0.6, 0.7).normalize();
            let shade = 0.25 + 0.75 * n.dot(&l).max(0.0);
            img[v * w + u] = (40.0 + 215.0 * shade / (1.0 + 0.15 * z)) as u8;
        }
    }
    write_png(&format!("{prefix}_view.png"), w, h, &img);
    // Top view of the whole scene's fragments in world coordinates, this fragment brighter.
    let (tw, th) = (800usize, 800usize);
    let mut top = vec![0u8; tw * th];
    let scale = 80.0; // px per metre
    for (fi, fr) in data.fragments.iter().enumerate() {
        for p in fr.points.iter().step_by(if fi == k { 1 } else { 4 }) {
            let q = fr.pose * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            if q.z > 2.0 || q.z < 0.05 {
                continue;
            }
            let u = (q.x * scale + 50.0) as i64;
            let v = (th as f64 - (q.y * scale + 50.0)) as i64;
            if u >= 0 && v >= 0 && (u as usize) < tw && (v as usize) < th {
                let c = &mut top[v as usize * tw + u as usize];
                *c = if fi == k { 255 } else { (*c).max(110) };
            }
        }
    }
    write_png(&format!("{prefix}_top.png"), tw, th, &top);
}
