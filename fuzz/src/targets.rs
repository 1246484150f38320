//! The fuzz targets, their seeds and the allocation bound, shared by the AFL binary (`fuzz/src/main.rs`)
//! and the corpus replay test (`tests/fuzz_corpus.rs`, included there with `#[path]`), so that CI replays
//! exactly what the fuzzer ran.
//!
//! Each target feeds arbitrary bytes to parsers and asserts what must hold for every input: no panic,
//! no point more than the bytes could hold, a mesh's vertices equal to the cloud's, and no allocation
//! larger than [`allocation_bound`] of the input's size (a parser must not trust a declared count).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

/// A fuzz target: its name (the folder of its corpus) and the function that checks one input.
pub struct Target {
    /// `ply`, `pcd`, `npy`, `text` or `weights`.
    pub name: &'static str,
    /// Runs the parsers on one input and panics if a property fails.
    pub check: fn(&[u8]),
    /// Seed inputs: (file name, bytes).
    pub seeds: fn() -> Vec<(String, Vec<u8>)>,
}

/// Every target.
pub const TARGETS: &[Target] = &[
    Target {
        name: "ply",
        check: check_ply,
        seeds: ply_seeds,
    },
    Target {
        name: "pcd",
        check: check_pcd,
        seeds: pcd_seeds,
    },
    Target {
        name: "npy",
        check: check_npy,
        seeds: npy_seeds,
    },
    Target {
        name: "text",
        check: check_text,
        seeds: text_seeds,
    },
    Target {
        name: "weights",
        check: check_weights,
        seeds: weights_seeds,
    },
];

/// The target called `name`.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

thread_local! {
    /// The largest single allocation (bytes) this thread requested since [`largest_allocation_reset`].
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

/// A global allocator that records, per thread, the largest allocation requested.
pub struct TrackingAlloc;

fn note(size: usize) {
    // `try_with`: the thread-local may already be gone while a thread exits.
    let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
}

// SAFETY: every call is forwarded unchanged to the system allocator; only a size is recorded.
unsafe impl GlobalAlloc for TrackingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller's contract for `alloc` is passed on as is.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// The largest single allocation any parse may make for an input of `len` bytes: 64 bytes per input
/// byte (a point is 24 bytes and needs at least 3 input bytes; vectors may double) plus 1 MiB of
/// headroom for fixed-size work. A parser that sizes a buffer by a declared count exceeds it.
pub fn allocation_bound(len: usize) -> usize {
    64 * len + (1 << 20)
}

/// Run `check` on `data` and panic if it allocated more than [`allocation_bound`] at once.
/// Only meaningful when [`TrackingAlloc`] is the global allocator.
pub fn run_bounded(target: &Target, data: &[u8]) {
    LARGEST.with(|c| c.set(0));
    (target.check)(data);
    let largest = LARGEST.with(Cell::get);
    let bound = allocation_bound(data.len());
    assert!(
        largest <= bound,
        "{}: one allocation of {largest} bytes for a {}-byte input (bound {bound})",
        target.name,
        data.len()
    );
}

/// Each point costs at least 3 bytes of input (three 1-byte binary values; text needs more).
fn assert_plausible(points: &[[f64; 3]], len: usize, what: &str) {
    assert!(
        3 * points.len() <= len,
        "{what}: {} points from {len} bytes",
        points.len()
    );
}

fn check_ply(data: &[u8]) {
    let cloud = biequi_io::parse_ply(data);
    if let Ok(points) = &cloud {
        assert_plausible(points, data.len(), "PLY");
    }
    if let Ok(mesh) = biequi_io::parse_ply_mesh(data) {
        // The mesh reads everything the cloud does, and more: it succeeding means the cloud did too.
        let points = cloud.expect("a PLY that parses as a mesh parses as a cloud");
        assert!(
            points.len() == mesh.vertices.len()
                && points
                    .iter()
                    .zip(&mesh.vertices)
                    .all(|(a, b)| a.map(f64::to_bits) == b.map(f64::to_bits)),
            "PLY: the mesh's vertices differ from the cloud's"
        );
        assert!(
            mesh.faces.iter().flatten().all(|&i| (i as usize) < mesh.vertices.len()),
            "PLY: a face index out of range"
        );
    }
}

fn check_pcd(data: &[u8]) {
    if let Ok(points) = biequi_io::parse_pcd(data) {
        assert_plausible(&points, data.len(), "PCD");
    }
}

fn check_npy(data: &[u8]) {
    if let Ok(points) = biequi_io::parse_npy(data) {
        // A float32 NPY row is 12 bytes.
        assert!(
            12 * points.len() <= data.len(),
            "NPY: {} rows from {} bytes",
            points.len(),
            data.len()
        );
    }
}

/// The text formats: XYZ/CSV point lists, 4×4 transform files and the 3DMatch `gt.log` / `gt.info`.
fn check_text(data: &[u8]) {
    if let Ok(points) = biequi_io::parse_xyz(data) {
        assert_plausible(&points, data.len(), "XYZ");
    }
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = biequi_io::parse_transform(text);
        let _ = biequi_io::benchmark::parse_records::<4, 4>(text);
        let _ = biequi_io::benchmark::parse_records::<6, 6>(text);
    }
}

/// The weight loader end to end: safetensors header, `__metadata__` (format version, architecture, the
/// JSON config and its validation), every tensor's dtype, shape and finiteness, unused tensors.
fn check_weights(data: &[u8]) {
    let _ = biequi_core::Registrar::new(data);
}

/// A few points of a synthetic room (the project's own scene generator), at float32 precision so that
/// every writer stores them exactly.
fn scan(n: usize, seed: u64) -> Vec<[f64; 3]> {
    biequi_core::synthetic::room(n, seed)
        .into_iter()
        .map(|p| p.map(|v| v as f32 as f64))
        .collect()
}

fn ascii_ply(points: &[[f64; 3]], header_extra: &str, faces: &str) -> Vec<u8> {
    let mut s = format!(
        "ply\nformat ascii 1.0\ncomment seed\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n{header_extra}end_header\n",
        points.len()
    );
    for p in points {
        s += &format!("{} {} {}\n", p[0], p[1], p[2]);
    }
    s += faces;
    s.into_bytes()
}

fn ply_seeds() -> Vec<(String, Vec<u8>)> {
    let pts = scan(12, 1);
    let f32_pts: Vec<[f32; 3]> = pts.iter().map(|p| p.map(|v| v as f32)).collect();
    let mut big_endian =
        b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\nproperty uchar red\nend_header\n"
            .to_vec();
    for p in &pts[..3] {
        p.iter().for_each(|v| big_endian.extend(v.to_be_bytes()));
        big_endian.push(7);
    }
    let mut mesh = b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
    for p in &f32_pts[..4] {
        p.iter().for_each(|v| mesh.extend(v.to_le_bytes()));
    }
    for face in [[0i32, 1, 2, 3].as_slice(), &[3, 2, 1]] {
        mesh.push(face.len() as u8);
        face.iter().for_each(|i| mesh.extend(i.to_le_bytes()));
    }
    let ascii_mesh = ascii_ply(
        &pts[..4],
        "element face 2\nproperty list uchar int vertex_indices\n",
        "3 0 1 2\n4 0 1 2 3\n",
    );
    let list_in_vertex = b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_index\nelement vertex 2\nproperty list uchar float n\nproperty short z\nproperty ushort y\nproperty char x\nproperty uint w\nproperty int v\nend_header\n3 0 1 1\n2 9 9 3 2 1 4 5\n0 -3 2 1 0 0\n".to_vec();
    vec![
        (
            "binary_f64_colors.ply".into(),
            biequi_io::write_ply_bytes(&pts, Some(&[[200, 10, 0]; 12])),
        ),
        ("binary_f64.ply".into(), biequi_io::write_ply_bytes(&pts[..4], None)),
        ("binary_f32_fragment.ply".into(), f32_fragment(&f32_pts)),
        ("binary_be_f64.ply".into(), big_endian),
        ("binary_mesh.ply".into(), mesh),
        ("ascii.ply".into(), ascii_ply(&pts[..5], "", "")),
        ("ascii_mesh.ply".into(), ascii_mesh),
        ("ascii_lists.ply".into(), list_in_vertex),
    ]
}

/// What [`biequi_io::write_ply_f32`] writes (it only writes to a path): the 3DMatch fragment layout.
fn f32_fragment(points: &[[f32; 3]]) -> Vec<u8> {
    let path = temp_path("fragment.ply");
    biequi_io::write_ply_f32(&path, points).expect("temporary file");
    read_and_remove(&path)
}

fn temp_path(name: &str) -> std::path::PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    std::env::temp_dir().join(format!("biequi-fuzz-seed-{}-{n}-{name}", std::process::id()))
}

fn read_and_remove(path: &std::path::Path) -> Vec<u8> {
    let bytes = std::fs::read(path).expect("temporary file");
    let _ = std::fs::remove_file(path);
    bytes
}

fn pcd_header(fields: &str, size: &str, ty: &str, count: &str, n: usize, data: &str) -> String {
    format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\nCOUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )
}

fn pcd_seeds() -> Vec<(String, Vec<u8>)> {
    let pts = scan(6, 2);
    let mut ascii = pcd_header("x y z rgb", "4 4 4 4", "F F F U", "1 1 1 1", pts.len(), "ascii");
    for p in &pts {
        ascii += &format!("{} {} {} 4278190080\n", p[0], p[1], p[2]);
    }
    let mut binary = pcd_header("x y z normal", "4 4 4 4", "F F F F", "1 1 1 3", pts.len(), "binary").into_bytes();
    for p in &pts {
        p.iter().for_each(|&v| binary.extend((v as f32).to_le_bytes()));
        [0f32, 0.0, 1.0].iter().for_each(|v| binary.extend(v.to_le_bytes()));
    }
    let mut ints = "VERSION .7\nFIELDS intensity x y z\nSIZE 1 8 2 8\nTYPE U F I I\nWIDTH 2\nDATA binary\n"
        .to_string()
        .into_bytes();
    for k in 0..2u8 {
        ints.push(k);
        ints.extend(0.5f64.to_le_bytes());
        ints.extend((-3i16).to_le_bytes());
        ints.extend(9i64.to_le_bytes());
    }
    let compressed = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 1, "binary_compressed").into_bytes();
    vec![
        ("ascii.pcd".into(), ascii.into_bytes()),
        ("binary_counts.pcd".into(), binary),
        ("binary_ints_width.pcd".into(), ints),
        ("binary_compressed.pcd".into(), compressed),
    ]
}

fn npy_seeds() -> Vec<(String, Vec<u8>)> {
    let pts = scan(4, 3);
    let path = temp_path("cloud.npy");
    biequi_io::write_npy(&path, &pts).expect("temporary file");
    let written = read_and_remove(&path);
    let npy = |version: u8, header: &str, data: &[u8]| {
        let mut b = b"\x93NUMPY".to_vec();
        b.extend([version, 0]);
        if version == 1 {
            b.extend((header.len() as u16).to_le_bytes());
        } else {
            b.extend((header.len() as u32).to_le_bytes());
        }
        b.extend(header.as_bytes());
        b.extend(data);
        b
    };
    let f32_be: Vec<u8> = pts.iter().flatten().flat_map(|&v| (v as f32).to_be_bytes()).collect();
    let fortran: Vec<u8> = (0..3)
        .flat_map(|k| pts.iter().map(move |p| p[k]))
        .flat_map(|v: f64| v.to_le_bytes())
        .collect();
    vec![
        ("written_f8.npy".into(), written),
        (
            "v2_f4_big_endian.npy".into(),
            npy(
                2,
                "{'descr': '>f4', 'fortran_order': False, 'shape': (4, 3), }\n",
                &f32_be,
            ),
        ),
        (
            "v1_fortran.npy".into(),
            npy(
                1,
                "{\"descr\": \"<f8\", \"fortran_order\": True, \"shape\": (4L, 3L)}\n",
                &fortran,
            ),
        ),
    ]
}

fn text_seeds() -> Vec<(String, Vec<u8>)> {
    let pts = scan(5, 4);
    let mut xyz = "# x y z intensity\nx,y,z,i\n".to_string();
    for p in &pts {
        xyz += &format!("{},{};{}\t0.5 # trailing\n", p[0], p[1], p[2]);
    }
    let t = [
        [0.0, -1.0, 0.0, 0.5],
        [1.0, 0.0, 0.0, -2.0],
        [0.0, 0.0, 1.0, 1e-3],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let transform = biequi_io::format_transform(&t);
    let gt_log = format!("0 2 3\n{transform}1 2 3\n{transform}");
    let row = "1000 0 0 0 0 0\n";
    let gt_info = format!("0 2 3\n{}", row.repeat(6));
    vec![
        ("points.csv".into(), xyz.into_bytes()),
        ("T_ref_src.txt".into(), transform.into_bytes()),
        ("gt.log".into(), gt_log.into_bytes()),
        ("gt.info".into(), gt_info.into_bytes()),
    ]
}

/// The smallest config the model accepts: every width 1 or 2, so that a whole weight file is a few
/// kilobytes and mutations reach the metadata and every tensor check quickly.
fn micro_config() -> biequi_core::ModelConfig {
    biequi_core::ModelConfig {
        num_levels: 2,
        knn: 2,
        blocks_per_level: 1,
        scalar_dims: vec![2, 2],
        vector_dims: vec![1, 1],
        d_model: 2,
        d_vector: 1,
        num_heads: 1,
        num_blocks: 1,
        geo_dim: 2,
        gram_dim: 1,
        ..biequi_core::ModelConfig::tiny()
    }
}

fn weights_seeds() -> Vec<(String, Vec<u8>)> {
    let micro = biequi_core::ModelWeights::random(&micro_config(), 5);
    // Valid metadata, no tensors: the loader gets as far as the first missing tensor.
    let config = micro_config().to_json();
    let header = format!(
        "{{\"__metadata__\":{{\"format_version\":\"1\",\"architecture\":\"biequiformer\",\"config\":{}}}}}",
        serde_json::Value::String(config)
    );
    let mut empty = (header.len() as u64).to_le_bytes().to_vec();
    empty.extend(header.as_bytes());
    vec![
        ("micro.safetensors".into(), micro),
        ("no_tensors.safetensors".into(), empty),
    ]
}
