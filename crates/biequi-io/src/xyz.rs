//! Delimited text (`.xyz`, `.txt`, `.csv`, `.pts`, `.asc`): one point per line, the first three columns.

use crate::{ParseError, Point};

/// Parse text with one point per line: values separated by whitespace and/or commas (or semicolons),
/// the first three taken as x, y, z, further columns ignored. Blank lines and `#` comments (whole-line
/// or trailing) are skipped. The first data line may be a header (`x,y,z`) if it holds no number.
pub fn parse_xyz(bytes: &[u8]) -> Result<Vec<Point>, ParseError> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let line = bytes[..e.valid_up_to()].iter().filter(|&&b| b == b'\n').count() + 1;
        ParseError::Line {
            line,
            message: "not UTF-8 text".into(),
        }
    })?;
    let mut out = Vec::new();
    let mut first = true;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let tokens: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',' || c == ';')
            .filter(|t| !t.is_empty())
            .collect();
        let header = first && tokens.iter().all(|t| t.parse::<f64>().is_err());
        first = false;
        if header {
            continue;
        }
        if tokens.len() < 3 {
            return Err(ParseError::Line {
                line: i + 1,
                message: format!("expected at least 3 values, got {}", tokens.len()),
            });
        }
        let mut p = [0.0; 3];
        for (k, t) in tokens[..3].iter().enumerate() {
            p[k] = t.parse().map_err(|_| ParseError::Line {
                line: i + 1,
                message: format!("not a number: {t:?}"),
            })?;
        }
        out.push(p);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separators_comments_header() {
        let s = "# exported\nx, y, z, intensity\n1 2 3\n4,5,6,0.5\n\n 7\t8 ;9 # trailing\n1e-3,-2E2,+3\n";
        assert_eq!(
            parse_xyz(s.as_bytes()).unwrap(),
            vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0], [1e-3, -200.0, 3.0]]
        );
    }

    #[test]
    fn bad_lines() {
        assert_eq!(
            parse_xyz(b"1 2 3\n4 5\n").unwrap_err().to_string(),
            "line 2: expected at least 3 values, got 2"
        );
        assert_eq!(
            parse_xyz(b"1 2 3\n4 x 6\n").unwrap_err().to_string(),
            "line 2: not a number: \"x\""
        );
        assert_eq!(
            parse_xyz(b"1 2 3\n\xff\xfe\n").unwrap_err().to_string(),
            "line 2: not UTF-8 text"
        );
        assert!(parse_xyz(b"").unwrap().is_empty());
    }
}
