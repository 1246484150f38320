//! NPY (NumPy array files): (N, 3) float32 or float64, either byte order, C or Fortran order.

use std::path::Path;

use crate::{IoError, ParseError, Point};

const MAGIC: &[u8] = b"\x93NUMPY";

/// Value of `'key':` in a NumPy header dict (a Python literal), as raw text.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let k = header
        .find(&format!("'{key}'"))
        .or_else(|| header.find(&format!("\"{key}\"")))?;
    let rest = header[k + key.len() + 2..].trim_start().strip_prefix(':')?.trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else if rest.starts_with('\'') || rest.starts_with('"') {
        rest[1..].find(['\'', '"'])? + 2
    } else {
        rest.find([',', '}']).unwrap_or(rest.len())
    };
    Some(rest[..end].trim())
}

/// Parse an NPY file holding an (N, 3) float array.
pub fn parse_npy(bytes: &[u8]) -> Result<Vec<Point>, ParseError> {
    let bad = |m: String| ParseError::Header(m);
    if !bytes.starts_with(MAGIC) || bytes.len() < 10 {
        return Err(bad("missing \\x93NUMPY magic".into()));
    }
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize, 12),
        v => return Err(ParseError::Unsupported(format!("NPY version {v}"))),
    };
    let header = bytes
        .get(start..start + len)
        .ok_or_else(|| bad("header runs past the end of the file".into()))?;
    let header = std::str::from_utf8(header).map_err(|_| bad("header is not text".into()))?;
    let descr = dict_value(header, "descr")
        .ok_or_else(|| bad("no 'descr'".into()))?
        .trim_matches(['\'', '"']);
    let fortran = match dict_value(header, "fortran_order") {
        Some("True") => true,
        Some("False") => false,
        other => return Err(bad(format!("bad 'fortran_order' {other:?}"))),
    };
    let shape_text = dict_value(header, "shape").ok_or_else(|| bad("no 'shape'".into()))?;
    let shape: Vec<usize> = shape_text
        .trim_matches(['(', ')'])
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.trim_end_matches('L')
                .parse::<usize>()
                .map_err(|_| bad(format!("bad shape {shape_text}")))
        })
        .collect::<Result<_, _>>()?;
    let (big, size) = match descr {
        "<f4" | "|f4" | "=f4" => (false, 4),
        "<f8" | "|f8" | "=f8" => (false, 8),
        ">f4" => (true, 4),
        ">f8" => (true, 8),
        other => {
            return Err(ParseError::Unsupported(format!(
                "NPY dtype {other:?} (float32 or float64 needed)"
            )))
        }
    };
    let n = match shape.as_slice() {
        [n, 3] => *n,
        _ => {
            return Err(ParseError::Unsupported(format!(
                "NPY shape {shape_text}: (N, 3) needed"
            )))
        }
    };
    let data = &bytes[start + len..];
    let complete = data.len() / (3 * size);
    if complete < n {
        // C order: complete rows; Fortran order: a cut file lacks (part of) the z column.
        return Err(ParseError::Truncated {
            read: if fortran { 0 } else { complete },
            expected: n,
            what: "rows",
        });
    }
    let get = |k: usize| -> f64 {
        let b = &data[k * size..(k + 1) * size];
        match (size, big) {
            (4, false) => f32::from_le_bytes(b.try_into().unwrap()) as f64,
            (4, true) => f32::from_be_bytes(b.try_into().unwrap()) as f64,
            (_, false) => f64::from_le_bytes(b.try_into().unwrap()),
            (_, true) => f64::from_be_bytes(b.try_into().unwrap()),
        }
    };
    Ok((0..n)
        .map(|i| {
            if fortran {
                [get(i), get(n + i), get(2 * n + i)]
            } else {
                [get(3 * i), get(3 * i + 1), get(3 * i + 2)]
            }
        })
        .collect())
}

/// Write an (N, 3) little-endian float64 C-order NPY file (what `numpy.load` reads back as `float64`).
pub fn write_npy(path: impl AsRef<Path>, points: &[Point]) -> Result<(), IoError> {
    let path = path.as_ref();
    let mut header = format!(
        "{{'descr': '<f8', 'fortran_order': False, 'shape': ({}, 3), }}",
        points.len()
    );
    // Pad so that the data starts on a 64-byte boundary, ending the header with a newline.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + points.len() * 24);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for p in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, out).map_err(|e| IoError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, fortran: bool, shape: &str, data: &[u8], version: u8) -> Vec<u8> {
        let h = format!(
            "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}\n",
            if fortran { "True" } else { "False" }
        );
        let mut b = MAGIC.to_vec();
        b.extend([version, 0]);
        if version == 1 {
            b.extend((h.len() as u16).to_le_bytes());
        } else {
            b.extend((h.len() as u32).to_le_bytes());
        }
        b.extend(h.as_bytes());
        b.extend(data);
        b
    }

    #[test]
    fn dtypes_orders_versions() {
        let rows = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.5]];
        let c: Vec<f64> = rows.iter().flatten().copied().collect();
        let f: Vec<f64> = (0..3).flat_map(|k| rows.iter().map(move |r| r[k])).collect();
        for (vals, fortran) in [(&c, false), (&f, true)] {
            let le8: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
            let be4: Vec<u8> = vals.iter().flat_map(|v| (*v as f32).to_be_bytes()).collect();
            assert_eq!(parse_npy(&npy("<f8", fortran, "(2, 3)", &le8, 1)).unwrap(), rows);
            assert_eq!(parse_npy(&npy(">f4", fortran, "(2,3)", &be4, 2)).unwrap(), rows);
        }
    }

    #[test]
    fn rejects() {
        let d = [0u8; 48];
        assert_eq!(
            parse_npy(&npy("<i4", false, "(2, 3)", &d, 1)).unwrap_err().to_string(),
            "unsupported NPY dtype \"<i4\" (float32 or float64 needed)"
        );
        assert_eq!(
            parse_npy(&npy("<f8", false, "(3, 2)", &d, 1)).unwrap_err().to_string(),
            "unsupported NPY shape (3, 2): (N, 3) needed"
        );
        assert_eq!(
            parse_npy(&npy("<f8", false, "(6,)", &d, 1)).unwrap_err().to_string(),
            "unsupported NPY shape (6,): (N, 3) needed"
        );
        assert_eq!(
            parse_npy(&npy("<f8", false, "(3, 3)", &d, 1)).unwrap_err().to_string(),
            "truncated after 2 of 3 rows"
        );
        assert!(matches!(
            parse_npy(b"\x93NUMPY\x01\x00\xff\x00{'descr'"),
            Err(ParseError::Header(_))
        ));
        assert!(parse_npy(b"not npy").is_err());
    }

    #[test]
    fn write_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let pts = vec![[1.0, 2.0, 3.0], [-0.5, 1e-9, 7.25]];
        write_npy(&p, &pts).unwrap();
        let b = std::fs::read(&p).unwrap();
        assert_eq!((10 + u16::from_le_bytes([b[8], b[9]]) as usize) % 64, 0);
        assert_eq!(parse_npy(&b).unwrap(), pts);
    }
}
