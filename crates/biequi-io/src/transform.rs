//! 4×4 transforms as text: four lines of four numbers (the layout of small_gicp's
//! `T_target_source.txt` and of a `gt.log` record body).

use std::fmt::Write as _;
use std::path::Path;

use crate::{IoError, ParseError};

/// Format a row-major 4×4 matrix as 4 lines of 4 numbers (17 significant digits: round-trips exactly).
pub fn format_transform(t: &[[f64; 4]; 4]) -> String {
    let mut s = String::new();
    for row in t {
        let cells: Vec<String> = row.iter().map(|v| format!("{v:.17e}")).collect();
        let _ = writeln!(s, "{}", cells.join(" "));
    }
    s
}

/// Write a 4×4 matrix as text (see [`format_transform`]).
pub fn write_transform(path: impl AsRef<Path>, t: &[[f64; 4]; 4]) -> Result<(), IoError> {
    let path = path.as_ref();
    std::fs::write(path, format_transform(t)).map_err(|e| IoError::io(path, e))
}

/// Parse 16 numbers (whitespace or comma separated, `#` comments allowed) as a row-major 4×4 matrix.
pub fn parse_transform(text: &str) -> Result<[[f64; 4]; 4], ParseError> {
    let mut v = Vec::with_capacity(16);
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        for tok in line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|t| !t.is_empty())
        {
            v.push(tok.parse::<f64>().map_err(|_| ParseError::Line {
                line: i + 1,
                message: format!("not a number: {tok:?}"),
            })?);
        }
    }
    if v.len() != 16 {
        return Err(ParseError::Header(format!(
            "a 4×4 transform needs 16 numbers, found {}",
            v.len()
        )));
    }
    let mut t = [[0.0; 4]; 4];
    for (k, x) in v.into_iter().enumerate() {
        t[k / 4][k % 4] = x;
    }
    Ok(t)
}

/// Read a 4×4 transform text file.
pub fn read_transform(path: impl AsRef<Path>) -> Result<[[f64; 4]; 4], IoError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    parse_transform(&text).map_err(|source| IoError::Transform {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let t = [
            [0.1, -0.2, 0.3, 1e6 + 1.0 / 3.0],
            [0.0, 1.0, 0.0, 2.0],
            [1.0 / 7.0, 0.0, 1.0, 3.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        assert_eq!(parse_transform(&format_transform(&t)).unwrap(), t);
        assert!(parse_transform("1 2 3").unwrap_err().to_string().contains("found 3"));
        assert!(parse_transform("1 2 x").is_err());
    }
}
