//! PCD (Point Cloud Library): ascii and binary; `binary_compressed` is reported as unsupported.

use crate::{ParseError, Point};

#[derive(Debug, Clone, Copy)]
struct Field {
    ty: u8, // b'F', b'I' or b'U'
    size: usize,
    count: usize,
}

fn decode(f: Field, b: &[u8]) -> f64 {
    let a = |n: usize| -> [u8; 8] {
        let mut x = [0u8; 8];
        x[..n].copy_from_slice(&b[..n]);
        x
    };
    match (f.ty, f.size) {
        (b'F', 4) => f32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
        (b'F', 8) => f64::from_le_bytes(b[..8].try_into().unwrap()),
        (b'I', 1) => b[0] as i8 as f64,
        (b'I', 2) => i16::from_le_bytes(b[..2].try_into().unwrap()) as f64,
        (b'I', 4) => i32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
        (b'I', 8) => i64::from_le_bytes(a(8)) as f64,
        (b'U', n) => u64::from_le_bytes(a(n)) as f64,
        _ => unreachable!("validated in the header"),
    }
}

/// Parse PCD bytes into point positions (fields `x`, `y`, `z`).
pub fn parse_pcd(bytes: &[u8]) -> Result<Vec<Point>, ParseError> {
    let bad = |m: String| ParseError::Header(m);
    let mut names: Vec<String> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    let mut types: Vec<u8> = Vec::new();
    let mut counts: Vec<usize> = Vec::new();
    let (mut width, mut height, mut points) = (None::<usize>, 1usize, None::<usize>);
    let mut data = None;
    let mut pos = 0usize;
    let mut line_no = 0usize;
    while pos < bytes.len() {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |e| pos + e);
        let line =
            std::str::from_utf8(&bytes[pos..end]).map_err(|_| bad(format!("line {} is not text", line_no + 1)))?;
        pos = (end + 1).min(bytes.len());
        line_no += 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut w = line.split_whitespace();
        let key = w.next().unwrap_or_default().to_ascii_uppercase();
        let rest: Vec<&str> = w.collect();
        let num = |s: &str| {
            s.parse::<usize>()
                .map_err(|_| bad(format!("{key}: not a count: {s:?}")))
        };
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => names = rest.iter().map(|s| s.to_string()).collect(),
            "SIZE" => sizes = rest.iter().map(|s| num(s)).collect::<Result<_, _>>()?,
            "TYPE" => {
                types = rest
                    .iter()
                    .map(|s| s.bytes().next().unwrap_or(b'?').to_ascii_uppercase())
                    .collect()
            }
            "COUNT" => counts = rest.iter().map(|s| num(s)).collect::<Result<_, _>>()?,
            "WIDTH" => width = Some(num(rest.first().copied().unwrap_or(""))?),
            "HEIGHT" => height = num(rest.first().copied().unwrap_or(""))?,
            "POINTS" => points = Some(num(rest.first().copied().unwrap_or(""))?),
            "DATA" => {
                data = Some(rest.first().copied().unwrap_or("").to_ascii_lowercase());
                break;
            }
            _ => return Err(bad(format!("line {line_no}: unknown key {key:?}"))),
        }
    }
    let data = data.ok_or_else(|| bad("no DATA line".into()))?;
    if counts.is_empty() {
        counts = vec![1; names.len()];
    }
    if names.is_empty() || sizes.len() != names.len() || types.len() != names.len() || counts.len() != names.len() {
        return Err(bad(format!(
            "FIELDS, SIZE, TYPE and COUNT have {}, {}, {} and {} entries",
            names.len(),
            sizes.len(),
            types.len(),
            counts.len()
        )));
    }
    let fields: Vec<Field> = (0..names.len())
        .map(|i| Field {
            ty: types[i],
            size: sizes[i],
            count: counts[i],
        })
        .collect();
    for (n, f) in names.iter().zip(&fields) {
        let ok = matches!((f.ty, f.size), (b'F', 4 | 8) | (b'I' | b'U', 1 | 2 | 4 | 8));
        if !ok {
            return Err(bad(format!(
                "field {n}: unsupported TYPE {} SIZE {}",
                f.ty as char, f.size
            )));
        }
    }
    let n = match (points, width) {
        (Some(p), _) => p,
        (None, Some(w)) => w
            .checked_mul(height)
            .ok_or_else(|| bad(format!("WIDTH {w} × HEIGHT {height} overflows")))?,
        (None, None) => return Err(bad("neither POINTS nor WIDTH".into())),
    };
    let find = |k: &str| names.iter().position(|s| s == k);
    let (ix, iy, iz) = match (find("x"), find("y"), find("z")) {
        (Some(x), Some(y), Some(z)) => (x, y, z),
        _ => return Err(ParseError::MissingXyz("field")),
    };
    if let Some(&i) = [ix, iy, iz].iter().find(|&&i| fields[i].count == 0) {
        return Err(bad(format!("field {}: COUNT 0", names[i])));
    }
    // Bytes per point (at least 3: x, y and z are there); it bounds every count and offset below.
    let stride = fields
        .iter()
        .try_fold(0usize, |sum, f| sum.checked_add(f.count.checked_mul(f.size)?))
        .ok_or_else(|| bad("COUNT × SIZE overflows".into()))?;
    // Column (ascii) and byte offset (binary) of each field's first element.
    let cols = crate::offsets(fields.iter().map(|f| f.count));
    let offs = crate::offsets(fields.iter().map(|f| f.count * f.size));
    let body = &bytes[pos..];
    let mut out = Vec::with_capacity(n.min(body.len()));
    match data.as_str() {
        "ascii" => {
            let text = std::str::from_utf8(body).map_err(|_| ParseError::Line {
                line: line_no + 1,
                message: "data is not text".into(),
            })?;
            let ncols: usize = fields.iter().map(|f| f.count).sum();
            let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
            for read in 0..n {
                let Some((i, l)) = lines.next() else {
                    return Err(ParseError::Truncated {
                        read,
                        expected: n,
                        what: "points",
                    });
                };
                let no = line_no + 1 + i;
                let t: Vec<&str> = l.split_whitespace().collect();
                if t.len() < ncols {
                    return Err(ParseError::Line {
                        line: no,
                        message: format!("expected {ncols} values, got {}", t.len()),
                    });
                }
                let g = |c: usize| {
                    t[cols[c]].parse::<f64>().map_err(|_| ParseError::Line {
                        line: no,
                        message: format!("not a number: {:?}", t[cols[c]]),
                    })
                };
                out.push([g(ix)?, g(iy)?, g(iz)?]);
            }
        }
        "binary" => {
            let complete = body.len() / stride;
            if complete < n {
                return Err(ParseError::Truncated {
                    read: complete,
                    expected: n,
                    what: "points",
                });
            }
            for r in body.chunks_exact(stride).take(n) {
                let g = |c: usize| decode(fields[c], &r[offs[c]..]);
                out.push([g(ix), g(iy), g(iz)]);
            }
        }
        "binary_compressed" => {
            return Err(ParseError::Unsupported(
                "PCD DATA binary_compressed (convert with `pcl_convert_pcd_ascii_binary IN OUT 1`)".into(),
            ))
        }
        other => return Err(bad(format!("unknown DATA {other:?}"))),
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str = "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb normal\nSIZE 4 4 8 4 4\nTYPE F F F U F\nCOUNT 1 1 1 1 3\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n";

    #[test]
    fn ascii() {
        let s = format!("{HEAD}DATA ascii\n1 2 3 4278190080 0 0 1\n-4.5 5 6e-1 0 0 1 0\n");
        assert_eq!(
            parse_pcd(s.as_bytes()).unwrap(),
            vec![[1.0, 2.0, 3.0], [-4.5, 5.0, 0.6]]
        );
        let cut = format!("{HEAD}DATA ascii\n1 2 3 4278190080 0 0 1\n");
        assert_eq!(
            parse_pcd(cut.as_bytes()).unwrap_err().to_string(),
            "truncated after 1 of 2 points"
        );
        let short = format!("{HEAD}DATA ascii\n1 2 3\n");
        assert_eq!(
            parse_pcd(short.as_bytes()).unwrap_err().to_string(),
            "line 12: expected 7 values, got 3"
        );
    }

    #[test]
    fn binary() {
        let mut b = format!("{HEAD}DATA binary\n").into_bytes();
        for p in [[1.0f64, 2.0, 3.0], [-1.0, 0.5, 1e-3]] {
            b.extend((p[0] as f32).to_le_bytes());
            b.extend((p[1] as f32).to_le_bytes());
            b.extend(p[2].to_le_bytes());
            b.extend(7u32.to_le_bytes());
            b.extend([0u8; 12]);
        }
        assert_eq!(parse_pcd(&b).unwrap(), vec![[1.0, 2.0, 3.0], [-1.0, 0.5, 1e-3]]);
        assert_eq!(
            parse_pcd(&b[..b.len() - 1]).unwrap_err(),
            ParseError::Truncated {
                read: 1,
                expected: 2,
                what: "points"
            }
        );
    }

    #[test]
    fn declared_counts_are_not_trusted() {
        // Found while writing the fuzz targets: COUNT 0 on every field divided by a zero stride, COUNT 0 on x read past
        // a point's bytes, and WIDTH × HEIGHT or COUNT × SIZE overflowed.
        let header = |count: &str, size: &str, dims: &str| {
            format!("FIELDS x y z\nSIZE {size}\nTYPE F F F\nCOUNT {count}\n{dims}\nDATA binary\n\0\0\0\0")
        };
        let error = |s: String| parse_pcd(s.as_bytes()).unwrap_err().to_string();
        assert_eq!(
            error(header("0 0 0", "4 4 4", "POINTS 1")),
            "bad header: field x: COUNT 0"
        );
        assert_eq!(
            error(header("1 1 0", "4 4 4", "POINTS 1")),
            "bad header: field z: COUNT 0"
        );
        let big = usize::MAX / 2;
        assert_eq!(
            error(header(&format!("1 1 {big}"), "4 4 4", "POINTS 1")),
            "bad header: COUNT × SIZE overflows"
        );
        assert!(error(header("1 1 1", "4 4 4", &format!("WIDTH {big}\nHEIGHT 4"))).ends_with("overflows"));
    }

    #[test]
    fn unsupported_and_malformed() {
        let s = format!("{HEAD}DATA binary_compressed\n\x01\x02");
        assert!(parse_pcd(s.as_bytes())
            .unwrap_err()
            .to_string()
            .starts_with("unsupported PCD DATA binary_compressed"));
        let no_xyz = "FIELDS a b c\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n";
        assert_eq!(parse_pcd(no_xyz.as_bytes()).unwrap_err().to_string(), "no x/y/z field");
        let mismatch = "FIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n";
        assert!(matches!(parse_pcd(mismatch.as_bytes()), Err(ParseError::Header(_))));
        let f2 = "FIELDS x y z\nSIZE 2 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n";
        assert!(parse_pcd(f2.as_bytes())
            .unwrap_err()
            .to_string()
            .contains("field x: unsupported TYPE F SIZE 2"));
        assert!(matches!(parse_pcd(b"FIELDS x y z\n"), Err(ParseError::Header(_))));
    }
}
