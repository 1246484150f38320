//! Parity with the PyTorch reference: `tests/golden/` (made by `python -m biequi_ref.golden`), stage by
//! stage. Indices must be identical, features within 1e-4 (max abs, f32), the transform within 1e-5.
//! A failure lists every stage that mismatched with its worst element and both values.

use std::path::Path;

use biequi::tensor::vectors_to_nc3;
use biequi::weights::{read_any, AnyTensor};
use biequi::{RegisterOptions, Registrar};

const FEAT_TOL: f64 = 1e-4;
const TRANSFORM_TOL: f64 = 1e-5;

struct Checker {
    golden: std::collections::BTreeMap<String, AnyTensor>,
    failures: Vec<String>,
    passed: Vec<String>,
}

impl Checker {
    fn get(&mut self, name: &str) -> Option<&AnyTensor> {
        let t = self.golden.get(name);
        if t.is_none() {
            self.failures.push(format!("{name}: missing from golden.safetensors"));
        }
        t
    }

    fn close(&mut self, name: &str, got: &[f64], tol: f64) {
        let Some(g) = self.get(name).cloned() else { return };
        if g.data.len() != got.len() {
            self.failures.push(format!(
                "{name}: {} values in golden (shape {:?}), {} in Rust",
                g.data.len(),
                g.shape,
                got.len()
            ));
            return;
        }
        let mut worst = (0.0f64, 0usize);
        for (i, (a, b)) in g.data.iter().zip(got).enumerate() {
            let d = (a - b).abs();
            if d > worst.0 || d.is_nan() {
                worst = (if d.is_nan() { f64::INFINITY } else { d }, i);
            }
        }
        let (d, i) = worst;
        let msg = format!(
            "{name}: max |diff| {d:.3e} at flat index {i} (of shape {:?}): reference {} vs rust {}",
            g.shape,
            g.data.get(i).copied().unwrap_or(f64::NAN),
            got.get(i).copied().unwrap_or(f64::NAN)
        );
        if d <= tol {
            self.passed.push(msg);
        } else {
            self.failures.push(msg);
        }
    }

    fn exact(&mut self, name: &str, got: &[i64]) {
        let Some(g) = self.get(name).cloned() else { return };
        let gi: Vec<i64> = g.data.iter().map(|&v| v as i64).collect();
        if gi == got {
            self.passed.push(format!("{name}: {} indices identical", gi.len()));
            return;
        }
        let first = gi
            .iter()
            .zip(got)
            .position(|(a, b)| a != b)
            .unwrap_or(gi.len().min(got.len()));
        self.failures.push(format!(
            "{name}: indices differ (reference {} values, rust {}); first difference at {first}: reference {:?} vs rust {:?}",
            gi.len(),
            got.len(),
            gi.get(first),
            got.get(first)
        ));
    }
}

fn f32s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

#[test]
fn parity_with_reference_golden_vectors() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let (wp, gp) = (dir.join("tiny.safetensors"), dir.join("golden.safetensors"));
    if !wp.exists() || !gp.exists() {
        eprintln!(
            "SKIP parity: {} or {} missing (run `python -m biequi_ref.golden`)",
            wp.display(),
            gp.display()
        );
        return;
    }
    let reg = Registrar::from_file(&wp).expect("golden weights load");
    let (golden, meta) = read_any(&std::fs::read(&gp).unwrap()).expect("golden file parses");
    eprintln!("golden metadata: {meta:?}");
    let pts = |t: &AnyTensor| -> Vec<[f64; 3]> { t.data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() };
    let x = pts(&golden["ref.points"]);
    let y = pts(&golden["src.points"]);
    let (result, trace) = reg
        // The reference's `register` is the model alone: no input thinning, no ICP refinement.
        .register_traced(
            &x,
            &y,
            &RegisterOptions::default().with_max_points(0).with_refine_iterations(0),
        )
        .expect("registration runs");
    let cfg = reg.config().clone();
    let mut ck = Checker {
        golden,
        failures: vec![],
        passed: vec![],
    };
    for (c, name) in ["ref", "src"].iter().enumerate() {
        let ct = &trace.clouds[c];
        for l in 0..cfg.num_levels {
            let idx: Vec<i64> = ct.pyramid.indices[l].iter().map(|&i| i as i64).collect();
            ck.exact(&format!("{name}.level{l}.indices"), &idx);
            let f = &ct.backbone.encoder[l];
            ck.close(&format!("{name}.level{l}.scalars"), &f32s(&f.s), FEAT_TOL);
            ck.close(
                &format!("{name}.level{l}.vectors"),
                &f32s(&vectors_to_nc3(&f.v, f.cv)),
                FEAT_TOL,
            );
        }
        let d = ct.backbone.dense(&cfg);
        ck.close(&format!("{name}.dense.scalars"), &f32s(&d.s), FEAT_TOL);
        ck.close(
            &format!("{name}.dense.vectors"),
            &f32s(&vectors_to_nc3(&d.v, d.cv)),
            FEAT_TOL,
        );
        ck.close(&format!("{name}.fine_features"), &f32s(&ct.fine_features), FEAT_TOL);
        let mut pat = Vec::new();
        for p in &ct.patches {
            for s in 0..cfg.patch_size {
                pat.push(p.get(s).map_or(-1, |&v| v as i64));
            }
        }
        ck.exact(&format!("{name}.patches"), &pat);
        ck.close(&format!("{name}.geo_embedding"), &f32s(&ct.geo), FEAT_TOL);
        for (b, blk) in trace.transformer.blocks.iter().enumerate() {
            ck.close(&format!("{name}.block{b}.scalars"), &f32s(&blk[c].s), FEAT_TOL);
            ck.close(
                &format!("{name}.block{b}.vectors"),
                &f32s(&vectors_to_nc3(&blk[c].v, blk[c].cv)),
                FEAT_TOL,
            );
        }
        ck.close(&format!("{name}.coarse_features"), &f32s(&ct.coarse_features), FEAT_TOL);
    }
    ck.exact(
        "coarse.ref",
        &trace.coarse.iter().map(|m| m.ref_idx as i64).collect::<Vec<_>>(),
    );
    ck.exact(
        "coarse.src",
        &trace.coarse.iter().map(|m| m.src_idx as i64).collect::<Vec<_>>(),
    );
    ck.close(
        "coarse.scores",
        &trace.coarse.iter().map(|m| m.score as f64).collect::<Vec<_>>(),
        FEAT_TOL,
    );
    ck.close(
        "fine.pair0.log_p",
        &f32s(trace.pair0_log_p.as_deref().unwrap_or(&[])),
        FEAT_TOL,
    );
    ck.exact(
        "fine.ref",
        &trace.fine.iter().map(|m| m.ref_idx as i64).collect::<Vec<_>>(),
    );
    ck.exact(
        "fine.src",
        &trace.fine.iter().map(|m| m.src_idx as i64).collect::<Vec<_>>(),
    );
    ck.close(
        "fine.scores",
        &trace.fine.iter().map(|m| m.score as f64).collect::<Vec<_>>(),
        FEAT_TOL,
    );
    let t: Vec<f64> = result.t_ref_src.iter().flatten().copied().collect();
    ck.close("transform", &t, TRANSFORM_TOL);
    for p in &ck.passed {
        eprintln!("ok   {p}");
    }
    for f in &ck.failures {
        eprintln!("FAIL {f}");
    }
    assert!(
        ck.failures.is_empty(),
        "{} parity stage(s) failed:\n{}",
        ck.failures.len(),
        ck.failures.join("\n")
    );
}
