//! The 3DMatch benchmark files: `gt.log` (ground-truth transforms) and `gt.info` (6×6 information
//! matrices), both in blocks led by a header line `i j n`.
//!
//! Convention: a record `i j n` (i < j, n fragments in the scene) holds `T_ref_src`, mapping
//! `cloud_bin_j` (the source) into `cloud_bin_i`'s frame (the reference).

use std::path::Path;

use crate::{IoError, ParseError};

/// One block of a `gt.log` or `gt.info` file.
#[derive(Debug, Clone, PartialEq)]
pub struct Record<const R: usize, const C: usize> {
    /// Reference fragment index.
    pub i: usize,
    /// Source fragment index.
    pub j: usize,
    /// Fragments in the scene.
    pub n: usize,
    /// The matrix (row-major).
    pub m: [[f64; C]; R],
}

/// A `gt.log` record: `m` is `T_ref_src`.
pub type GtLogRecord = Record<4, 4>;
/// A `gt.info` record: `m` is the information matrix Σ, ordered (translation, rotation).
pub type GtInfoRecord = Record<6, 6>;

/// Parse blocks of a header line `i j n` and `R` lines of `C` numbers.
pub fn parse_records<const R: usize, const C: usize>(text: &str) -> Result<Vec<Record<R, C>>, ParseError> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let mut out = Vec::new();
    while let Some((no, head)) = lines.next() {
        let bad_header = || ParseError::Line {
            line: no + 1,
            message: format!("expected a header `i j n`, got {head:?}"),
        };
        let h: Vec<usize> = head
            .split_whitespace()
            .map(|t| t.parse())
            .collect::<Result<_, _>>()
            .map_err(|_| bad_header())?;
        let [i, j, n] = h[..] else {
            return Err(bad_header());
        };
        let mut m = [[0.0; C]; R];
        for row in m.iter_mut() {
            let Some((no, l)) = lines.next() else {
                return Err(ParseError::Truncated {
                    read: out.len(),
                    expected: out.len() + 1,
                    what: "records",
                });
            };
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|t| t.parse())
                .collect::<Result<_, _>>()
                .map_err(|_| ParseError::Line {
                    line: no + 1,
                    message: format!("not {C} numbers: {l:?}"),
                })?;
            if v.len() != C {
                return Err(ParseError::Line {
                    line: no + 1,
                    message: format!("expected {C} numbers, got {}", v.len()),
                });
            }
            row.copy_from_slice(&v);
        }
        out.push(Record { i, j, n, m });
    }
    Ok(out)
}

fn read<const R: usize, const C: usize>(path: &Path) -> Result<Vec<Record<R, C>>, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    parse_records(&text).map_err(|source| IoError::Benchmark {
        path: path.to_path_buf(),
        source,
    })
}

/// Read a `gt.log` file.
pub fn read_gt_log(path: impl AsRef<Path>) -> Result<Vec<GtLogRecord>, IoError> {
    read(path.as_ref())
}

/// Read a `gt.info` file.
pub fn read_gt_info(path: impl AsRef<Path>) -> Result<Vec<GtInfoRecord>, IoError> {
    read(path.as_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_and_info() {
        let log = "0\t6\t60\n1 0 0 0.5\n0 1 0 0\n0 0 1 0\n0 0 0 1\n6 21 60\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";
        let r: Vec<GtLogRecord> = parse_records(log).unwrap();
        assert_eq!((r.len(), r[0].i, r[0].j, r[0].n, r[0].m[0][3]), (2, 0, 6, 60, 0.5));
        let info: String = "0 6 60\n".to_string() + &" 5.0e+03 0 0 0 0 0\n".repeat(6);
        let r: Vec<GtInfoRecord> = parse_records(&info).unwrap();
        assert_eq!(r[0].m[5][0], 5000.0);
        assert_eq!(
            parse_records::<4, 4>("0 1 2\n1 0 0 0\n").unwrap_err().to_string(),
            "truncated after 0 of 1 records"
        );
        assert!(parse_records::<4, 4>("0 1\n").is_err());
        assert!(parse_records::<4, 4>("0 1 2\n1 0 0\n")
            .unwrap_err()
            .to_string()
            .starts_with("line 2: expected 4 numbers"));
    }
}
