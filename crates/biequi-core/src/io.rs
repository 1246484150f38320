//! Minimal PLY reader (vertex x, y, z; ASCII or binary little-endian), for tests and benches on real
//! scans.

use std::path::Path;

use crate::error::{Error, Result};

fn type_size(t: &str) -> Option<usize> {
    Some(match t {
        "char" | "uchar" | "int8" | "uint8" => 1,
        "short" | "ushort" | "int16" | "uint16" => 2,
        "int" | "uint" | "float" | "int32" | "uint32" | "float32" => 4,
        "double" | "float64" => 8,
        _ => return None,
    })
}

fn read_scalar(t: &str, b: &[u8]) -> f64 {
    match t {
        "char" | "int8" => b[0] as i8 as f64,
        "uchar" | "uint8" => b[0] as f64,
        "short" | "int16" => i16::from_le_bytes([b[0], b[1]]) as f64,
        "ushort" | "uint16" => u16::from_le_bytes([b[0], b[1]]) as f64,
        "int" | "int32" => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        "uint" | "uint32" => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        "float" | "float32" => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        _ => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
    }
}

/// Read the vertex positions of a PLY file.
pub fn read_ply(path: impl AsRef<Path>) -> Result<Vec<[f64; 3]>> {
    parse_ply(&std::fs::read(path)?)
}

/// Parse PLY bytes (the `vertex` element must come first).
pub fn parse_ply(bytes: &[u8]) -> Result<Vec<[f64; 3]>> {
    let bad = |m: &str| Error::Format(m.to_string());
    let end = bytes
        .windows(10)
        .position(|w| w == b"end_header")
        .ok_or_else(|| bad("no end_header"))?;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| bad("header is not UTF-8"))?;
    let mut body = end + 10;
    if bytes.get(body) == Some(&b'\r') {
        body += 1;
    }
    if bytes.get(body) == Some(&b'\n') {
        body += 1;
    }
    let mut lines = header.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err(bad("missing ply magic"));
    }
    let mut format = "";
    let mut n = None;
    let mut props: Vec<(String, String)> = Vec::new();
    let mut in_vertex = false;
    for line in lines {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", f, ..] => format = f,
            ["element", "vertex", c] => {
                n = Some(c.parse::<usize>().map_err(|_| bad("bad vertex count"))?);
                in_vertex = true;
            }
            ["element", ..] => {
                if n.is_none() {
                    return Err(bad("vertex must be the first element"));
                }
                in_vertex = false;
            }
            ["property", "list", ..] if in_vertex => return Err(bad("list property in vertex")),
            ["property", t, name] if in_vertex => props.push((t.to_string(), name.to_string())),
            _ => {}
        }
    }
    let n = n.ok_or_else(|| bad("no vertex element"))?;
    let pos = |name: &str| {
        props
            .iter()
            .position(|(_, p)| p == name)
            .ok_or_else(|| bad("missing x/y/z property"))
    };
    let (ix, iy, iz) = (pos("x")?, pos("y")?, pos("z")?);
    let mut out = Vec::with_capacity(n);
    match format {
        "binary_little_endian" => {
            let sizes: Vec<usize> = props
                .iter()
                .map(|(t, _)| type_size(t).ok_or_else(|| bad("unknown type")))
                .collect::<Result<_>>()?;
            let offs: Vec<usize> = sizes
                .iter()
                .scan(0, |a, s| {
                    let o = *a;
                    *a += s;
                    Some(o)
                })
                .collect();
            let stride: usize = sizes.iter().sum();
            let data = bytes
                .get(body..body + n * stride)
                .ok_or_else(|| bad("truncated body"))?;
            for r in data.chunks_exact(stride) {
                let g = |i: usize| read_scalar(&props[i].0, &r[offs[i]..offs[i] + sizes[i]]);
                out.push([g(ix), g(iy), g(iz)]);
            }
        }
        "ascii" => {
            let text = std::str::from_utf8(&bytes[body..]).map_err(|_| bad("body is not UTF-8"))?;
            for line in text.lines().filter(|l| !l.trim().is_empty()).take(n) {
                let v: Vec<f64> = line
                    .split_whitespace()
                    .map(|t| t.parse::<f64>().unwrap_or(f64::NAN))
                    .collect();
                if v.len() < props.len() {
                    return Err(bad("short vertex line"));
                }
                out.push([v[ix], v[iy], v[iz]]);
            }
            if out.len() != n {
                return Err(bad("truncated body"));
            }
        }
        _ => return Err(bad("unsupported PLY format")),
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #[test]
    fn ascii_and_binary() {
        let a = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 5 6\n";
        assert_eq!(super::parse_ply(a).unwrap(), vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nend_header\n".to_vec();
        for v in [1.5f32, -2.0, 3.25] {
            b.extend(v.to_le_bytes());
        }
        b.push(7);
        assert_eq!(super::parse_ply(&b).unwrap(), vec![[1.5, -2.0, 3.25]]);
        assert!(super::parse_ply(b"garbage").is_err());
    }
}
