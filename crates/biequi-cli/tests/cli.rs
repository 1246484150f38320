//! The `biequi` binary end to end: exit codes, messages, --json shape, files written, a real
//! registration with the tiny golden model (tests/golden), and `eval` on a small 3DMatch layout.
//! Runs compared with the reference's golden transform pass `--max-points 0 --refine-iterations 0`: the
//! reference is the model alone, the CLI thins its inputs and refines by ICP by default.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tiny() -> PathBuf {
    root().join("tests/golden/tiny.safetensors")
}

fn biequi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_biequi"))
        .args(args)
        .output()
        .expect("runs")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Assert exit code 2 with a single-line message containing every `needle`.
fn input_error(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    assert_eq!(e.trim_end().lines().count(), 1, "one line expected: {e}");
    assert!(!e.contains("panicked") && !e.contains("backtrace"), "{e}");
    let parts: Vec<&str> = e.trim_end().split(": ").collect();
    assert!(parts.windows(2).all(|w| w[0] != w[1]), "a cause is repeated: {e}");
    for n in needles {
        assert!(e.contains(n), "{n:?} not in {e:?}");
    }
}

/// `biequi ARGS` as the golden vectors were made: the model alone, without input thinning or ICP.
fn model_alone(args: &[&str]) -> Output {
    biequi(&[args, &["--max-points", "0", "--refine-iterations", "0"]].concat())
}

/// (`ref.points`, `src.points`, transform) of the golden file.
type GoldenPair = (Vec<[f64; 3]>, Vec<[f64; 3]>, [[f64; 4]; 4]);

/// The golden pair (`ref.points`, `src.points`) and the golden transform.
fn golden() -> GoldenPair {
    let b = std::fs::read(root().join("tests/golden/golden.safetensors")).unwrap();
    let (t, _) = biequi_core::weights::read_any(&b).unwrap();
    let pts = |k: &str| {
        t[k].data
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect::<Vec<_>>()
    };
    let m = &t["transform"].data;
    let tf = std::array::from_fn(|r| std::array::from_fn(|c| m[4 * r + c]));
    (pts("ref.points"), pts("src.points"), tf)
}

fn write_pair(dir: &Path) -> (PathBuf, PathBuf, [[f64; 4]; 4]) {
    let (x, y, t) = golden();
    let (rp, sp) = (dir.join("ref.ply"), dir.join("src.ply"));
    biequi_io::write_ply(&rp, &x, None).unwrap();
    biequi_io::write_ply(&sp, &y, None).unwrap();
    (rp, sp, t)
}

fn has_embedded_model() -> bool {
    biequi(&["info"]).status.success()
}

#[test]
fn usage_errors_exit_2() {
    assert_eq!(biequi(&[]).status.code(), Some(2));
    assert_eq!(biequi(&["register", "only-one.ply"]).status.code(), Some(2));
    assert_eq!(biequi(&["frobnicate"]).status.code(), Some(2));
    assert_eq!(biequi(&["eval", "x", "--poses", "7"]).status.code(), Some(2));
    assert!(biequi(&["--help"]).status.success());
    assert!(biequi(&["--version"]).status.success());
}

#[test]
fn missing_and_corrupt_inputs_exit_2_naming_the_file() {
    let d = tempfile::tempdir().unwrap();
    let (rp, _, _) = write_pair(d.path());
    let w = tiny();
    let missing = d.path().join("nope.ply");
    input_error(
        &biequi(&["register", s(&rp), s(&missing), "--weights", s(&w)]),
        &["nope.ply", "No such file"],
    );
    // a truncated binary PLY
    let bytes = std::fs::read(&rp).unwrap();
    let cut = d.path().join("cut.ply");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    input_error(
        &biequi(&["register", s(&rp), s(&cut), "--weights", s(&w)]),
        &["cut.ply", "truncated after", "of 2000 vertices"],
    );
    // a PLY without z
    let noz = d.path().join("noz.ply");
    std::fs::write(
        &noz,
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
    )
    .unwrap();
    input_error(
        &biequi(&["register", s(&noz), s(&rp), "--weights", s(&w)]),
        &["noz.ply", "no x/y/z"],
    );
    // an unsupported PCD
    let pcd = d.path().join("c.pcd");
    std::fs::write(&pcd, "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary_compressed\n").unwrap();
    input_error(
        &biequi(&["register", s(&pcd), s(&rp), "--weights", s(&w)]),
        &["c.pcd", "unsupported PCD DATA binary_compressed"],
    );
    // an unknown format
    let bin = d.path().join("c.bin");
    std::fs::write(&bin, "1 2 3\n").unwrap();
    input_error(
        &biequi(&["register", s(&bin), s(&rp), "--weights", s(&w)]),
        &["c.bin", "unknown point cloud format"],
    );
    // degenerate geometry: all points identical
    let same = d.path().join("same.xyz");
    std::fs::write(&same, "1 2 3\n".repeat(100)).unwrap();
    input_error(
        &biequi(&["register", s(&same), s(&rp), "--weights", s(&w)]),
        &["reference", "identical"],
    );
    // bad options and weights
    input_error(
        &biequi(&["register", s(&rp), s(&rp), "--weights", s(&w), "--voxel-size", "0"]),
        &["--voxel-size"],
    );
    input_error(
        &biequi(&["register", s(&rp), s(&rp), "--weights", s(&w), "--threads", "0"]),
        &["--threads"],
    );
    input_error(
        &biequi(&["register", s(&rp), s(&rp), "--weights", s(&cut)]),
        &["cut.ply", "safetensors"],
    );
    input_error(
        &biequi(&["register", s(&rp), s(&rp), "--weights", s(&missing)]),
        &["nope.ply"],
    );
}

#[test]
fn no_embedded_model_means_weights_required() {
    if has_embedded_model() {
        eprintln!("skipped: this build embeds a model");
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let (rp, sp, _) = write_pair(d.path());
    input_error(&biequi(&["register", s(&rp), s(&sp)]), &["--weights FILE"]);
}

#[test]
fn register_json_shape_and_files_match_the_golden_transform() {
    let d = tempfile::tempdir().unwrap();
    let (rp, sp, golden_t) = write_pair(d.path());
    let tf = d.path().join("T.txt");
    let merged = d.path().join("merged.ply");
    let gt = d.path().join("gt.txt");
    biequi_io::write_transform(&gt, &golden_t).unwrap();
    let w = tiny();
    let o = model_alone(&[
        "register",
        s(&rp),
        s(&sp),
        "--weights",
        s(&w),
        "--json",
        "--threads",
        "2",
        "--out-transform",
        s(&tf),
        "--merged",
        s(&merged),
        "--gt",
        s(&gt),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("stdout is one JSON object");
    let t: [[f64; 4]; 4] = serde_json::from_value(j["t_ref_src"].clone()).unwrap();
    let worst = (0..16)
        .map(|k| (t[k / 4][k % 4] - golden_t[k / 4][k % 4]).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-5, "transform differs from the golden one by {worst}");
    assert_eq!(t[3], [0.0, 0.0, 0.0, 1.0]);
    let (n, k) = (
        j["num_correspondences"].as_u64().unwrap(),
        j["inlier_count"].as_u64().unwrap(),
    );
    assert!(n >= 3 && k <= n);
    assert!((j["inlier_ratio"].as_f64().unwrap() - k as f64 / n as f64).abs() < 1e-12);
    assert_eq!(j["reference"]["points"], 2000);
    assert_eq!(j["source"]["points"], 2000);
    assert!(j["timings"]["total"].as_f64().unwrap() > 0.0);
    for key in ["backbone", "transformer", "fine_matching", "lgr"] {
        assert!(j["timings"][key].is_number(), "timings.{key}");
    }
    assert!(j["num_superpoints"].as_array().unwrap().len() == 2);
    assert!(j["ground_truth"]["rre_deg"].as_f64().unwrap() < 1e-3);
    assert!(j["ground_truth"]["rte"].as_f64().unwrap() < 1e-4);
    // --out-transform holds the same matrix (JSON parsing may round the last bit)
    let tt = biequi_io::read_transform(&tf).unwrap();
    assert!(
        (0..16).all(|k| (tt[k / 4][k % 4] - t[k / 4][k % 4]).abs() < 1e-14),
        "{tt:?}"
    );
    // --merged: the reference, then the source moved by T
    let m = biequi_io::read_point_cloud(&merged).unwrap();
    let (x, y, _) = golden();
    assert_eq!(m.len(), 4000);
    assert_eq!(m[..2000], x[..]);
    let p = y[7];
    let q = [0, 1, 2].map(|r| t[r][0] * p[0] + t[r][1] * p[1] + t[r][2] * p[2] + t[r][3]);
    assert!((0..3).all(|k| (m[2007][k] - q[k]).abs() < 1e-12));
}

#[test]
fn register_human_output_and_other_formats() {
    let d = tempfile::tempdir().unwrap();
    let (x, y, golden_t) = golden();
    // the same pair as XYZ (with a NaN row, dropped) and as NPY
    let rx = d.path().join("ref.xyz");
    let mut text: String = "# x y z\n".into();
    for p in &x {
        text += &format!("{:.17e} {:.17e} {:.17e}\n", p[0], p[1], p[2]);
    }
    text += "nan nan nan\n";
    std::fs::write(&rx, text).unwrap();
    let sn = d.path().join("src.npy");
    biequi_io::write_npy(&sn, &y).unwrap();
    let w = tiny();
    let o = model_alone(&["register", s(&rx), s(&sn), "--weights", s(&w)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("dropped 1 point(s) with non-finite coordinates"),
        "{}",
        stderr(&o)
    );
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(out.starts_with("T_ref_src"), "{out}");
    let row: Vec<f64> = out
        .lines()
        .nth(1)
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert!((0..4).all(|c| (row[c] - golden_t[0][c]).abs() < 1e-5), "{out}");
    assert!(out.contains("inliers") && out.contains("time"), "{out}");
}

#[test]
fn info_and_config() {
    let w = tiny();
    let o = biequi(&["info", s(&w)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(
        out.contains("format_version  1")
            && out.contains("architecture    biequiformer")
            && out.contains("loads           ok"),
        "{out}"
    );
    let o = biequi(&["info", s(&w), "--json"]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j["parameters"].as_u64().unwrap() > 1000);
    assert_eq!(j["config"]["d_model"], 16);
    let d = tempfile::tempdir().unwrap();
    let bad = d.path().join("bad.safetensors");
    std::fs::write(&bad, b"not a weight file").unwrap();
    input_error(&biequi(&["info", s(&bad)]), &["bad.safetensors"]);
    let o = biequi(&["config"]);
    assert!(o.status.success());
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(
        out.contains("model_voxel_size = 0.025") && out.contains("[eval]") && out.contains("rmse_threshold = 0.2"),
        "{out}"
    );
    let o = biequi(&["config", "--json", "--weights", s(&w)]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["register"]["num_correspondences"], 32);
}

/// A one-scene 3DMatch layout: fragments 0 (reference), 1 and 2 (both the source), records 0-1
/// (consecutive: not scored) and 0-2 with the golden transform as ground truth.
fn layout(dir: &Path) {
    let (x, y, t) = golden();
    let f = dir.join("fragments/scene-a");
    std::fs::create_dir_all(&f).unwrap();
    biequi_io::write_ply(f.join("cloud_bin_0.ply"), &x, None).unwrap();
    biequi_io::write_ply(f.join("cloud_bin_1.ply"), &y, None).unwrap();
    biequi_io::write_ply(f.join("cloud_bin_2.ply"), &y, None).unwrap();
    let b = dir.join("benchmarks/3DMatch/scene-a");
    std::fs::create_dir_all(&b).unwrap();
    let m: String = t
        .iter()
        .map(|r| r.map(|v| format!("{v:.17e}")).join(" ") + "\n")
        .collect();
    std::fs::write(b.join("gt.log"), format!("0 1 3\n{m}0 2 3\n{m}")).unwrap();
    let mut info = String::new();
    for rec in ["0 1 3", "0 2 3"] {
        info += &format!("{rec}\n");
        for r in 0..6 {
            info += &(0..6)
                .map(|c| if r == c { "1000.0" } else { "0.0" })
                .collect::<Vec<_>>()
                .join(" ");
            info += "\n";
        }
    }
    std::fs::write(b.join("gt.info"), info).unwrap();
}

#[test]
fn eval_canonical_and_54_poses() {
    let d = tempfile::tempdir().unwrap();
    layout(d.path());
    let w = tiny();
    let csv = d.path().join("out.csv");
    let o = model_alone(&["eval", s(d.path()), "--weights", s(&w), "--json", "--csv", s(&csv)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["overall"]["pairs"], 1, "the consecutive pair 0-1 must not count");
    assert_eq!(j["overall"]["rr"], 1.0);
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 2);
    // The model is bi-equivariant: every rotated pose must succeed too (random weights or not).
    let o = model_alone(&[
        "eval",
        s(d.path()),
        "--weights",
        s(&w),
        "--poses",
        "54",
        "--csv",
        s(&csv),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(out.contains("MeanRR %") && out.contains("RobustRR %"), "{out}");
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(rows.lines().count(), 1 + 55);
    let success: Vec<&str> = rows.lines().skip(1).map(|l| l.split(',').nth(10).unwrap()).collect();
    assert!(success.iter().all(|&v| v == "1"), "{rows}");
    let overall = out.lines().find(|l| l.starts_with("overall")).unwrap();
    assert!(overall.contains("100.0"), "{out}");
}

#[test]
fn eval_54_poses_with_float32_coordinates() {
    let d = tempfile::tempdir().unwrap();
    layout(d.path());
    let w = tiny();
    let csv = d.path().join("out.csv");
    let args = [
        "eval",
        s(d.path()),
        "--weights",
        s(&w),
        "--poses",
        "54",
        "--round",
        "f32",
    ];
    let o = model_alone(&[&args[..], &["--json", "--csv", s(&csv)]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["round"], "f32");
    let rows = std::fs::read_to_string(&csv).unwrap();
    let header: Vec<&str> = rows.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (deg, dist) = (col("deviation_deg"), col("deviation"));
    let rows: Vec<Vec<&str>> = rows.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 55);
    assert_eq!(
        (rows[0][deg], rows[0][dist]),
        ("0.000e0", "0.000e0"),
        "the canonical pose deviates from itself"
    );
    // Rounding to float32 moves the rotated inputs, so some estimate moves too, but the largest deviation is reported.
    let largest = j["overall"]["max_deviation_deg"].as_f64().unwrap();
    let from_rows = rows[1..]
        .iter()
        .filter_map(|r| r[deg].parse::<f64>().ok())
        .fold(0.0, f64::max);
    assert!(
        (largest - from_rows).abs() <= 1e-3 * largest.max(1e-9),
        "{largest} vs {from_rows}"
    );
    assert!(j["overall"]["max_deviation"].as_f64().is_some());
    // float64 (the default) is exact: bi-equivariance leaves nothing to deviate but rounding noise.
    let o = model_alone(&["eval", s(d.path()), "--weights", s(&w), "--poses", "54", "--json"]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["round"], "f64");
    assert!(
        j["overall"]["max_deviation_deg"].as_f64().unwrap() < 1e-3,
        "{}",
        j["overall"]
    );
}

#[test]
fn eval_pair_list() {
    let d = tempfile::tempdir().unwrap();
    let (_, _, t) = write_pair(d.path());
    let row = |m: &[[f64; 4]; 4]| {
        m.iter()
            .flatten()
            .map(|v| format!("{v:.17e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut wrong = t;
    wrong[0][3] += 1.0; // a ground truth 1 m off: the (correct) estimate must fail the 0.2 m test
    let list = d.path().join("pairs.tsv");
    std::fs::write(
        &list,
        format!(
            "pair_id\tsource\treference\tT_ref_src_row_major\na\tsrc.ply\tref.ply\t{}\nb\tsrc.ply\tref.ply\t{}\n",
            row(&t),
            row(&wrong)
        ),
    )
    .unwrap();
    let w = tiny();
    let csv = d.path().join("out.csv");
    let o = model_alone(&["eval", s(&list), "--weights", s(&w), "--json", "--csv", s(&csv)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["overall"]["pairs"], 2);
    assert_eq!(j["overall"]["rr"], 0.5);
    let rows = std::fs::read_to_string(&csv).unwrap();
    let success: Vec<&str> = rows.lines().skip(1).map(|l| l.split(',').nth(10).unwrap()).collect();
    assert_eq!(success, ["1", "0"], "{rows}");
    let error: f64 = rows
        .lines()
        .nth(2)
        .unwrap()
        .split(',')
        .nth(11)
        .unwrap()
        .parse()
        .unwrap();
    assert!((error - 1.0).abs() < 1e-3, "point MSE of a 1 m offset is 1 m²: {rows}");
    std::fs::write(&list, "source\treference\nsrc.ply\tref.ply\n").unwrap();
    input_error(
        &biequi(&["eval", s(&list), "--weights", s(&w)]),
        &["pairs.tsv", "T_ref_src_row_major"],
    );
    std::fs::write(
        &list,
        "source\treference\tT_ref_src_row_major\nsrc.ply\tref.ply\t1 0 0\n",
    )
    .unwrap();
    input_error(
        &biequi(&["eval", s(&list), "--weights", s(&w)]),
        &["row 1", "3 numbers"],
    );
}

/// A pair far from the model's scale, whose clouds alone would get different automatic voxel sizes: eval
/// prepares both at the pair's one (as a plain registration chooses it), not each at its own.
#[test]
fn eval_pair_list_at_an_automatic_voxel_size() {
    let d = tempfile::tempdir().unwrap();
    let (x, y, mut t) = golden();
    let scale = |c: &[[f64; 3]]| c.iter().map(|p| p.map(|v| v * 0.01)).collect::<Vec<_>>();
    let (x, y) = (scale(&x), scale(&y));
    let model_voxel = biequi_core::ModelConfig::tiny().voxel_size;
    let own = |c: &[[f64; 3]]| {
        biequi_core::voxel::voxel_for_radius(biequi_core::voxel::robust_radius(c), model_voxel).unwrap()
    };
    assert_ne!(
        own(&x),
        own(&y),
        "the clouds alone must disagree for this test to mean anything"
    );
    for row in t.iter_mut().take(3) {
        row[3] *= 0.01;
    }
    biequi_io::write_ply(d.path().join("ref.ply"), &x, None).unwrap();
    biequi_io::write_ply(d.path().join("src.ply"), &y, None).unwrap();
    let m: Vec<String> = t.iter().flatten().map(|v| format!("{v:.17e}")).collect();
    let list = d.path().join("pairs.tsv");
    std::fs::write(
        &list,
        format!(
            "source\treference\tT_ref_src_row_major\nsrc.ply\tref.ply\t{}\n",
            m.join(" ")
        ),
    )
    .unwrap();
    let w = tiny();
    let o = model_alone(&["eval", s(&list), "--weights", s(&w), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["overall"]["pairs"], 1);
}

#[test]
fn eval_input_errors() {
    let d = tempfile::tempdir().unwrap();
    let w = tiny();
    input_error(
        &biequi(&["eval", s(d.path()), "--weights", s(&w)]),
        &["benchmarks/3DMatch"],
    );
    layout(d.path());
    std::fs::remove_file(d.path().join("fragments/scene-a/cloud_bin_2.ply")).unwrap();
    input_error(
        &biequi(&["eval", s(d.path()), "--weights", s(&w)]),
        &["cloud_bin_2.ply"],
    );
    input_error(
        &biequi(&["eval", s(d.path()), "--weights", s(&w), "--scene", "nope"]),
        &["no scene nope"],
    );
    // only the consecutive pair 0-1 left: nothing to score unless --all-pairs
    let b = d.path().join("benchmarks/3DMatch/scene-a/gt.log");
    let log = std::fs::read_to_string(&b).unwrap();
    std::fs::write(&b, log.lines().take(5).collect::<Vec<_>>().join("\n")).unwrap();
    input_error(
        &biequi(&["eval", s(d.path()), "--weights", s(&w)]),
        &["no pair to score", "--all-pairs"],
    );
    let o = biequi(&["eval", s(d.path()), "--weights", s(&w), "--all-pairs", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["overall"]["pairs"], 1);
}

#[test]
fn synth_print_config() {
    let o = biequi(&["synth", "--print-config", "--split", "test", "--scenes", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["num_scenes"], 3);
    assert_eq!(j["seed"], 2_000_000);
    assert_eq!(biequi(&["synth"]).status.code(), Some(2));
}

/// The tiny golden model with a confidence model of constant probability σ(`bias`) (one zero-weight input).
/// `value` without the keys that hold seconds.
fn without_times(mut value: serde_json::Value) -> serde_json::Value {
    for key in ["timings", "read_seconds", "load_seconds"] {
        value.as_object_mut().unwrap().remove(key);
    }
    value
}

#[test]
fn register_several_sources_one_line_each_as_single_runs_give_them() {
    let d = tempfile::tempdir().unwrap();
    let (rp, sp, _) = write_pair(d.path());
    // A second source: the golden source moved rigidly, so that its result differs from the first.
    let (_, y, _) = golden();
    let moved: Vec<[f64; 3]> = y.iter().map(|p| [p[1] + 0.3, -p[0], p[2] - 0.1]).collect();
    let sp2 = d.path().join("moved.npy");
    biequi_io::write_npy(&sp2, &moved).unwrap();
    let missing = d.path().join("nope.ply");
    let w = tiny();
    let single = |src: &Path| {
        let o = biequi(&[
            "register",
            s(&rp),
            s(src),
            "--weights",
            s(&w),
            "--json",
            "--threads",
            "2",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        without_times(serde_json::from_slice(&o.stdout).unwrap())
    };
    let o = biequi(&[
        "register",
        s(&rp),
        s(&sp),
        s(&missing),
        s(&sp2),
        "--weights",
        s(&w),
        "--json",
        "--threads",
        "2",
    ]);
    // The missing file is reported, the others still registered; the exit code is the failure's.
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("nope.ply") && e.contains("1 of 3 sources failed"), "{e}");
    let lines: Vec<serde_json::Value> = String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    assert_eq!(lines.len(), 3);
    assert_eq!(without_times(lines[0].clone()), single(&sp));
    assert_eq!(lines[1]["source"]["path"], s(&missing));
    assert!(lines[1]["error"].as_str().unwrap().contains("No such file"));
    assert_eq!(without_times(lines[2].clone()), single(&sp2));
    assert_ne!(lines[0]["t_ref_src"], lines[2]["t_ref_src"]);
    // Text output: one block per source under its name; options for a single pair are refused.
    let o = biequi(&["register", s(&rp), s(&sp), s(&sp2), "--weights", s(&w)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    assert_eq!(out.matches("T_ref_src").count(), 2, "{out}");
    assert!(out.contains("(2 of 2)"), "{out}");
    let tf = d.path().join("T.txt");
    input_error(
        &biequi(&["register", s(&rp), s(&sp), s(&sp2), "--out-transform", s(&tf)]),
        &["--out-transform takes a single SRC, got 2"],
    );
    assert!(!tf.exists());
    // A reference that cannot be prepared ends the run once, whatever the sources.
    let line: Vec<[f64; 3]> = (0..500).map(|i| [i as f64 * 0.01, 0.0, 0.0]).collect();
    let bad_ref = d.path().join("line.npy");
    biequi_io::write_npy(&bad_ref, &line).unwrap();
    input_error(
        &biequi(&["register", s(&bad_ref), s(&sp), s(&sp2), "--weights", s(&w)]),
        &["preparing", "line.npy", "collinear"],
    );
    // Below --min-confidence: every result printed and flagged, exit 3 with a count.
    let wc = tiny_with_confidence(d.path(), -5.0);
    let o = biequi(&[
        "register",
        s(&rp),
        s(&sp),
        s(&sp2),
        "--weights",
        s(&wc),
        "--json",
        "--min-confidence",
        "0.5",
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("2 of 2 registrations below --min-confidence 0.5"),
        "{}",
        stderr(&o)
    );
    let flagged = String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .filter(|l| l.contains(r#""below_min_confidence":true"#))
        .count();
    assert_eq!(flagged, 2);
}

fn tiny_with_confidence(dir: &Path, bias: f64) -> PathBuf {
    let (tensors, mut meta) = biequi_core::weights::read_any(&std::fs::read(tiny()).unwrap()).unwrap();
    let tensors = tensors
        .into_iter()
        .map(|(k, t)| {
            let data = t.data.iter().map(|&v| v as f32).collect();
            (k, biequi_core::weights::Tensor { shape: t.shape, data })
        })
        .collect();
    let model = format!(
        r#"{{"version": 1, "bias": {bias}, "features": [{{"signal": "inlier_ratio", "transform": "identity", "mean": 0, "scale": 1, "weight": 0}}]}}"#
    );
    meta.insert("confidence".into(), model);
    let path = dir.join("tiny-confidence.safetensors");
    std::fs::write(&path, biequi_core::ModelWeights::serialize_raw(&tensors, meta)).unwrap();
    path
}

#[test]
fn min_confidence_exits_3_and_still_prints_the_transform() {
    let d = tempfile::tempdir().unwrap();
    let (rp, sp, _) = write_pair(d.path());
    let (w, plain) = (tiny_with_confidence(d.path(), -5.0), tiny());
    let o = model_alone(&[
        "register",
        s(&rp),
        s(&sp),
        "--weights",
        s(&w),
        "--json",
        "--min-confidence",
        "0.5",
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(stderr(&o).contains("below --min-confidence 0.5"), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("the result is still printed");
    let p = j["confidence"].as_f64().unwrap();
    assert!((p - 1.0 / (1.0 + 5f64.exp())).abs() < 1e-12, "{p}");
    assert_eq!(
        (j["verdict"].as_str(), j["below_min_confidence"].as_bool()),
        (Some("no_overlap"), Some(true))
    );
    assert!(j["t_ref_src"].is_array() && j["signals"]["inlier_ratio"].is_number());
    let o = model_alone(&[
        "register",
        s(&rp),
        s(&sp),
        "--weights",
        s(&w),
        "--min-confidence",
        "0.001",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("confidence    0.007 (no_overlap)"));
    // Weights without a confidence model cannot honour the flag; a probability outside [0, 1] is a usage error.
    let o = model_alone(&[
        "register",
        s(&rp),
        s(&sp),
        "--weights",
        s(&plain),
        "--min-confidence",
        "0.5",
    ]);
    input_error(&o, &["--min-confidence", "no confidence model"]);
    assert_eq!(
        biequi(&["register", s(&rp), s(&sp), "--min-confidence", "2"])
            .status
            .code(),
        Some(2)
    );
}

#[test]
fn eval_reports_confidence_columns_and_calibration() {
    let d = tempfile::tempdir().unwrap();
    layout(d.path());
    let w = tiny_with_confidence(d.path(), 0.0);
    let csv = d.path().join("out.csv");
    let o = model_alone(&["eval", s(d.path()), "--weights", s(&w), "--csv", s(&csv)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    // One successful pair: AUROC needs both outcomes; ECE is |0.5 − 1|.
    assert!(
        out.contains("confidence over 1 registrations: AUROC -, ECE (10 bins) 0.500"),
        "{out}"
    );
    let rows = std::fs::read_to_string(&csv).unwrap();
    let head: Vec<&str> = rows.lines().next().unwrap().split(',').collect();
    let row: Vec<&str> = rows.lines().nth(1).unwrap().split(',').collect();
    let col = |name: &str| row[head.iter().position(|h| *h == name).unwrap()];
    assert_eq!((col("confidence"), col("verdict")), ("0.500000", "registered"));
    assert!(col("signal_overlap").parse::<f64>().unwrap() > 0.0);
}
