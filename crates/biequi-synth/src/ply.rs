//! PLY input and output for point clouds (x, y, z only).
//!
//! Written files are binary little-endian with float32 x, y, z, byte for byte the header of the real 3DMatch
//! fragments. The reader also takes ASCII and big-endian files, any scalar property types, and extra
//! vertex properties (ignored), as long as the vertex element comes first.

use crate::SynthError;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

/// Writes `points` as binary little-endian float32 PLY.
pub fn write_ply(path: &Path, points: &[[f32; 3]]) -> Result<(), SynthError> {
    let mut buf = Vec::with_capacity(128 + points.len() * 12);
    write!(
        buf,
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        points.len()
    )
    .expect("writing to a Vec cannot fail");
    for p in points {
        for c in p {
            buf.extend_from_slice(&c.to_le_bytes());
        }
    }
    std::fs::write(path, buf).map_err(|e| SynthError::io(path, e))
}

fn type_size(t: &str) -> Option<usize> {
    Some(match t {
        "char" | "uchar" | "int8" | "uint8" => 1,
        "short" | "ushort" | "int16" | "uint16" => 2,
        "int" | "uint" | "float" | "int32" | "uint32" | "float32" => 4,
        "double" | "float64" => 8,
        _ => return None,
    })
}

fn decode(t: &str, b: &[u8], little: bool) -> f64 {
    macro_rules! num {
        ($ty:ty) => {{
            let a: [u8; std::mem::size_of::<$ty>()] = b.try_into().unwrap();
            (if little {
                <$ty>::from_le_bytes(a)
            } else {
                <$ty>::from_be_bytes(a)
            }) as f64
        }};
    }
    match t {
        "char" | "int8" => b[0] as i8 as f64,
        "uchar" | "uint8" => b[0] as f64,
        "short" | "int16" => num!(i16),
        "ushort" | "uint16" => num!(u16),
        "int" | "int32" => num!(i32),
        "uint" | "uint32" => num!(u32),
        "float" | "float32" => num!(f32),
        _ => num!(f64),
    }
}

/// Vertices and triangles (indices into the vertices).
pub type Mesh = (Vec<[f32; 3]>, Vec<[u32; 3]>);

/// Reads the x, y, z of every vertex.
pub fn read_ply(path: &Path) -> Result<Vec<[f32; 3]>, SynthError> {
    read_ply_impl(path, false).map(|(v, _)| v)
}

/// Reads a triangle mesh: vertices and faces (polygons are split into fans). Faces are read from binary
/// files whose `face` element follows the vertices with one `list` property of vertex indices.
pub fn read_ply_mesh(path: &Path) -> Result<Mesh, SynthError> {
    read_ply_impl(path, true)
}

fn read_ply_impl(path: &Path, want_faces: bool) -> Result<Mesh, SynthError> {
    let bad = |msg: String| SynthError::Ply {
        path: path.to_path_buf(),
        msg,
    };
    let file = std::fs::File::open(path).map_err(|e| SynthError::io(path, e))?;
    let mut rd = BufReader::new(file);
    let mut line = String::new();
    let mut format = String::new();
    let mut n_vertex: Option<usize> = None;
    let mut in_vertex = false;
    let mut props: Vec<(String, String)> = Vec::new();
    let mut first = true;
    let mut n_face: Option<usize> = None;
    let mut face_list: Option<(String, String)> = None;
    let mut in_face = false;
    let mut after_face = false;
    loop {
        line.clear();
        if rd.read_line(&mut line).map_err(|e| SynthError::io(path, e))? == 0 {
            return Err(bad("no end_header".into()));
        }
        let l = line.trim_end();
        if first {
            if l != "ply" {
                return Err(bad("not a PLY file".into()));
            }
            first = false;
            continue;
        }
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.as_slice() {
            ["format", f, _] => format = f.to_string(),
            ["element", name, n] => {
                if in_face {
                    after_face = true;
                }
                in_face = *name == "face" && n_vertex.is_some() && !after_face;
                if in_face {
                    n_face = Some(n.parse().map_err(|_| bad(format!("bad count {n}")))?);
                }
                in_vertex = *name == "vertex";
                if in_vertex {
                    if n_vertex.is_some() || !props.is_empty() {
                        return Err(bad("duplicate vertex element".into()));
                    }
                    n_vertex = Some(n.parse().map_err(|_| bad(format!("bad count {n}")))?);
                } else if n_vertex.is_none() {
                    return Err(bad("the vertex element must come first".into()));
                }
            }
            ["property", "list", ..] if in_vertex => return Err(bad("list property in vertex".into())),
            ["property", "list", ct, it, _] if in_face => {
                if face_list.is_some() {
                    return Err(bad("more than one face property".into()));
                }
                face_list = Some((ct.to_string(), it.to_string()));
            }
            ["property", ..] if in_face => return Err(bad("face properties other than one list".into())),
            ["property", t, name] if in_vertex => props.push((t.to_string(), name.to_string())),
            ["end_header"] => break,
            _ => {}
        }
    }
    let n = n_vertex.ok_or_else(|| bad("no vertex element".into()))?;
    let idx = |c: &str| {
        props
            .iter()
            .position(|(_, nm)| nm == c)
            .ok_or_else(|| bad(format!("no property {c}")))
    };
    let (ix, iy, iz) = (idx("x")?, idx("y")?, idx("z")?);
    let mut out = Vec::with_capacity(n);
    let mut faces: Vec<[u32; 3]> = Vec::new();
    match format.as_str() {
        "ascii" => {
            for _ in 0..n {
                line.clear();
                rd.read_line(&mut line).map_err(|e| SynthError::io(path, e))?;
                let v: Vec<f64> = line
                    .split_whitespace()
                    .map(|s| s.parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| bad("bad number".into()))?;
                if v.len() < props.len() {
                    return Err(bad("short vertex line".into()));
                }
                out.push([v[ix] as f32, v[iy] as f32, v[iz] as f32]);
            }
        }
        "binary_little_endian" | "binary_big_endian" => {
            let little = format == "binary_little_endian";
            let mut offs = Vec::with_capacity(props.len());
            let mut stride = 0;
            for (t, _) in &props {
                offs.push(stride);
                stride += type_size(t).ok_or_else(|| bad(format!("unknown type {t}")))?;
            }
            let mut data = vec![0u8; n * stride];
            rd.read_exact(&mut data)
                .map_err(|_| bad("truncated vertex data".into()))?;
            for rec in data.chunks_exact(stride) {
                let get = |k: usize| {
                    let t = &props[k].0;
                    decode(t, &rec[offs[k]..offs[k] + type_size(t).unwrap()], little) as f32
                };
                out.push([get(ix), get(iy), get(iz)]);
            }
            if want_faces {
                let (Some(nf), Some((ct, it))) = (n_face, face_list.as_ref()) else {
                    return Err(bad("no face element".into()));
                };
                let (cs, is) = (
                    type_size(ct).ok_or_else(|| bad(format!("bad type {ct}")))?,
                    type_size(it).ok_or_else(|| bad(format!("bad type {it}")))?,
                );
                let mut rest = Vec::new();
                rd.read_to_end(&mut rest).map_err(|e| SynthError::io(path, e))?;
                let mut pos = 0usize;
                let mut idx: Vec<u32> = Vec::with_capacity(8);
                for _ in 0..nf {
                    if pos + cs > rest.len() {
                        return Err(bad("truncated face data".into()));
                    }
                    let c = decode(ct, &rest[pos..pos + cs], little) as usize;
                    pos += cs;
                    if pos + c * is > rest.len() {
                        return Err(bad("truncated face data".into()));
                    }
                    idx.clear();
                    for k in 0..c {
                        let v = decode(it, &rest[pos + k * is..pos + (k + 1) * is], little);
                        if v < 0.0 || v as usize >= n {
                            return Err(bad(format!("vertex index {v} out of range")));
                        }
                        idx.push(v as u32);
                    }
                    pos += c * is;
                    for k in 1..c.saturating_sub(1) {
                        faces.push([idx[0], idx[k], idx[k + 1]]);
                    }
                }
            }
        }
        f => return Err(bad(format!("unknown format {f}"))),
    }
    if want_faces && format == "ascii" {
        return Err(bad("ASCII meshes are not supported".into()));
    }
    Ok((out, faces))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_ascii() {
        let dir = std::env::temp_dir().join(format!("biequi-synth-ply-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let pts: Vec<[f32; 3]> = (0..1000)
            .map(|i| [i as f32 * 0.001, -(i as f32) * 1e-7, 3.25 + i as f32])
            .collect();
        let p = dir.join("a.ply");
        write_ply(&p, &pts).unwrap();
        assert_eq!(read_ply(&p).unwrap(), pts);
        let bytes = std::fs::read(&p).unwrap();
        assert!(bytes.starts_with(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\n"));
        let q = dir.join("b.ply");
        std::fs::write(&q, "ply\nformat ascii 1.0\nelement vertex 2\nproperty double z\nproperty double x\nproperty double y\nproperty uchar red\nend_header\n1 2 3 255\n4 5 6 0\n").unwrap();
        assert_eq!(read_ply(&q).unwrap(), vec![[2.0, 3.0, 1.0], [5.0, 6.0, 4.0]]);
        // A binary mesh: a quad (split in two) and a triangle.
        let m = dir.join("m.ply");
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
        for v in [[0f32, 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.]] {
            for c in v {
                b.extend_from_slice(&c.to_le_bytes());
            }
        }
        b.push(4);
        for i in [0i32, 1, 2, 3] {
            b.extend_from_slice(&i.to_le_bytes());
        }
        b.push(3);
        for i in [2i32, 3, 0] {
            b.extend_from_slice(&i.to_le_bytes());
        }
        std::fs::write(&m, b).unwrap();
        let (v, f) = read_ply_mesh(&m).unwrap();
        assert_eq!(v.len(), 4);
        assert_eq!(f, vec![[0, 1, 2], [0, 2, 3], [2, 3, 0]]);
        std::fs::remove_dir_all(&dir).ok();
    }
}
