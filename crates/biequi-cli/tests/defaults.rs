//! Every default that the docs quote comes from the engine: the README, the Python package's docstrings
//! and README, and the CLI's help. A quote is a segment (a paragraph, table cell, docstring argument or
//! help entry) that names one option and gives its default (`default: N`, ``None``: N, `[default: N]`, or
//! "the sixteen best hypotheses verified"); each must equal the engine's constant.

use std::path::PathBuf;
use std::process::Command;

use biequi_core::{ModelConfig, REFINE_ITERATIONS, SECOND_LOOK_BELOW, TRAINING_POINT_LIMIT, VERIFY_HYPOTHESES};
use regex::Regex;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// (spellings of an option, its default as the engine has it).
fn knobs() -> Vec<(Vec<&'static str>, f64)> {
    let c = ModelConfig::small();
    vec![
        (vec!["max_points", "max-points"], TRAINING_POINT_LIMIT as f64),
        (vec!["refine_iterations", "refine-iterations"], REFINE_ITERATIONS as f64),
        (
            vec!["verify_hypotheses", "verify-hypotheses", "hypotheses"],
            VERIFY_HYPOTHESES as f64,
        ),
        (
            vec!["num_correspondences", "num-correspondences"],
            c.num_correspondences as f64,
        ),
        (
            vec!["sinkhorn_iterations", "sinkhorn-iterations"],
            c.sinkhorn_iterations as f64,
        ),
        (vec!["acceptance_radius", "acceptance-radius"], c.acceptance_radius),
        (vec!["second_look", "second-look"], SECOND_LOOK_BELOW),
    ]
}

fn number(word: &str) -> Option<f64> {
    const WORDS: [&str; 21] = [
        "zero",
        "one",
        "two",
        "three",
        "four",
        "five",
        "six",
        "seven",
        "eight",
        "nine",
        "ten",
        "eleven",
        "twelve",
        "thirteen",
        "fourteen",
        "fifteen",
        "sixteen",
        "seventeen",
        "eighteen",
        "nineteen",
        "twenty",
    ];
    let w = word.to_lowercase();
    WORDS
        .iter()
        .position(|x| *x == w)
        .map(|k| k as f64)
        .or_else(|| w.replace([',', '_'], "").trim_end_matches('.').parse().ok())
}

/// The defaults quoted in `text`: (option, quoted value, the segment).
fn quotes(text: &str) -> Vec<(&'static str, f64, String)> {
    // Segments end at blank lines and table cells, and where a new docstring argument or help entry begins.
    let blocks = Regex::new(r"\n\s*\n|\|").unwrap();
    let entry = Regex::new(r"\n\s*(?:--[a-z]|[a-z_]+(?:, [a-z_]+)*: )").unwrap();
    let segments = blocks.split(text).flat_map(|b| {
        let mut cuts: Vec<usize> = entry.find_iter(b).map(|m| m.start()).collect();
        cuts.insert(0, 0);
        cuts.push(b.len());
        cuts.windows(2).map(|w| &b[w[0]..w[1]]).collect::<Vec<_>>()
    });
    let default = Regex::new(
        r"(?i)(?:\bdefault\b\)?:?\s*|``None``:\s*(?:``[A-Z_]+``\s*=\s*)?|\bNone\b:\s*)(\d[\d,_]*(?:\.\d+)?)|\b(\w+) (?:best )?(?:hypotheses|candidates)(?: are)? verified(?: \(default\))?",
    )
    .unwrap();
    let mut out = Vec::new();
    for seg in segments {
        let seg_l = seg.to_lowercase();
        let named: Vec<_> = knobs()
            .into_iter()
            .filter(|(names, _)| names.iter().any(|n| seg_l.contains(n)))
            .collect();
        if named.len() != 1 {
            continue;
        }
        let name = named[0].0[0];
        for m in default.captures_iter(seg) {
            let value = match (m.get(1), m.get(2)) {
                (Some(v), _) => number(v.as_str()),
                // "N hypotheses verified" quotes the default only where the segment says so.
                (_, Some(w))
                    if name == "verify_hypotheses" && (m[0].ends_with("(default)") || seg_l.contains("default")) =>
                {
                    number(w.as_str())
                }
                _ => None,
            };
            if let Some(v) = value {
                out.push((name, v, seg.split_whitespace().collect::<Vec<_>>().join(" ")));
            }
        }
    }
    out
}

fn check(source: &str, text: &str) -> usize {
    let found = quotes(text);
    let knobs = knobs();
    for (name, v, seg) in &found {
        let want = knobs.iter().find(|(n, _)| n[0] == *name).unwrap().1;
        eprintln!("{source}: {name} = {v}");
        assert_eq!(
            *v, want,
            "{source} quotes {name} = {v}, the engine's default is {want}: {seg:?}"
        );
    }
    found.len()
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

#[test]
fn cli_help_quotes_the_engine_defaults() {
    let mut n = 0;
    for cmd in ["register", "eval"] {
        let o = Command::new(env!("CARGO_BIN_EXE_biequi"))
            .args([cmd, "--help"])
            .output()
            .unwrap();
        n += check(&format!("biequi {cmd} --help"), &String::from_utf8_lossy(&o.stdout));
    }
    // clap prints `[default: N]` for max-points, refine-iterations and verify-hypotheses in both commands
    assert!(n >= 6, "only {n} defaults found in the help");
}

#[test]
fn python_docstrings_and_readmes_quote_the_engine_defaults() {
    let python = check(
        "python/biequi/__init__.py",
        &read("crates/biequi-py/python/biequi/__init__.py"),
    );
    assert!(
        python >= 2,
        "the Registrar docstring quotes max_points and refine_iterations ({python} found)"
    );
    for f in [
        "crates/biequi-py/python/biequi/_biequi.pyi",
        "crates/biequi-py/README.md",
        "README.md",
    ] {
        check(f, &read(f));
    }
}

#[test]
fn a_stale_quote_is_caught() {
    let stale = "    verify_hypotheses: how many to verify (``0`` or ``1``: the winner; ``None``: 8).\n";
    assert_eq!(
        quotes(stale).first().map(|q| (q.0, q.1)),
        Some(("verify_hypotheses", 8.0))
    );
    let prose = "the defaults: inputs thinned, the sixteen best hypotheses verified by feature agreement";
    assert_eq!(quotes(prose).first().map(|q| q.1), Some(16.0));
    assert!(quotes("verified 8 hypotheses vs 16").is_empty());
}
