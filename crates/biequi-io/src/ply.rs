//! PLY: ascii, binary little endian and binary big endian.

use std::io::Write;
use std::path::Path;

use crate::{IoError, ParseError, Point};

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Result<Self, ParseError> {
        Ok(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return Err(ParseError::Header(format!("unknown property type {name:?}"))),
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    /// Decode one value; `b` holds exactly `self.size()` bytes.
    fn read(self, b: &[u8], big: bool) -> f64 {
        macro_rules! num {
            ($t:ty) => {{
                let a = b.try_into().expect("slice of the type's size");
                if big {
                    <$t>::from_be_bytes(a) as f64
                } else {
                    <$t>::from_le_bytes(a) as f64
                }
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => num!(i16),
            Scalar::U16 => num!(u16),
            Scalar::I32 => num!(i32),
            Scalar::U32 => num!(u32),
            Scalar::F32 => num!(f32),
            Scalar::F64 => num!(f64),
        }
    }
}

#[derive(Debug)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { count: Scalar, item: Scalar },
}

#[derive(Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    BinaryLe,
    BinaryBe,
}

/// Where the header ends: the byte after the `end_header` line.
fn header_end(bytes: &[u8]) -> Result<usize, ParseError> {
    let mut pos = 0;
    for line in bytes.split(|&b| b == b'\n') {
        pos += line.len() + 1;
        let l = line.strip_suffix(b"\r").unwrap_or(line);
        if l.trim_ascii() == b"end_header" {
            return Ok(pos.min(bytes.len()));
        }
        if pos > 1 << 20 {
            break;
        }
    }
    Err(ParseError::Header("no end_header line".into()))
}

fn parse_header(text: &str) -> Result<(Encoding, Vec<Element>), ParseError> {
    let bad = |m: String| ParseError::Header(m);
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err(bad("missing `ply` magic".into()));
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in lines {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", f, ..] => {
                encoding = Some(match *f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLe,
                    "binary_big_endian" => Encoding::BinaryBe,
                    other => return Err(ParseError::Unsupported(format!("PLY format {other:?}"))),
                })
            }
            ["element", name, count] => {
                let count = count
                    .parse()
                    .map_err(|_| bad(format!("bad count {count:?} of element {name}")))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            ["property", "list", count, item, _name] => {
                let e = elements
                    .last_mut()
                    .ok_or_else(|| bad("property before any element".into()))?;
                e.props.push(Property::List {
                    count: Scalar::parse(count)?,
                    item: Scalar::parse(item)?,
                });
            }
            ["property", ty, name] => {
                let e = elements
                    .last_mut()
                    .ok_or_else(|| bad("property before any element".into()))?;
                e.props.push(Property::Scalar {
                    name: name.to_string(),
                    ty: Scalar::parse(ty)?,
                });
            }
            ["property", ..] | ["element", ..] | ["format"] => return Err(bad(format!("malformed line {line:?}"))),
            _ => {} // comment, obj_info, end_header, blank
        }
    }
    let encoding = encoding.ok_or_else(|| bad("no format line".into()))?;
    Ok((encoding, elements))
}

/// Parse PLY bytes into vertex positions.
pub fn parse_ply(bytes: &[u8]) -> Result<Vec<Point>, ParseError> {
    let end = header_end(bytes)?;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| ParseError::Header("header is not UTF-8".into()))?;
    let (encoding, elements) = parse_header(header)?;
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or(ParseError::MissingXyz("vertex element"))?;
    let vertex = &elements[vi];
    let find = |n: &str| {
        vertex
            .props
            .iter()
            .position(|p| matches!(p, Property::Scalar { name, .. } if name == n))
    };
    let xyz = match (find("x"), find("y"), find("z")) {
        (Some(x), Some(y), Some(z)) => [x, y, z],
        _ => return Err(ParseError::MissingXyz("property in element vertex")),
    };
    let body = &bytes[end..];
    match encoding {
        Encoding::Ascii => read_ascii(header.lines().count(), body, &elements, vi, xyz),
        Encoding::BinaryLe => read_binary(body, &elements, vi, xyz, false),
        Encoding::BinaryBe => read_binary(body, &elements, vi, xyz, true),
    }
}

fn read_ascii(
    header_lines: usize,
    body: &[u8],
    elements: &[Element],
    vi: usize,
    xyz: [usize; 3],
) -> Result<Vec<Point>, ParseError> {
    let text = std::str::from_utf8(body).map_err(|_| ParseError::Line {
        line: header_lines + 1,
        message: "body is not UTF-8 text".into(),
    })?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1 + header_lines, l))
        .filter(|(_, l)| !l.trim().is_empty());
    for e in &elements[..vi] {
        for read in 0..e.count {
            if lines.next().is_none() {
                return Err(ParseError::Truncated {
                    read,
                    expected: e.count,
                    what: "elements before the vertices",
                });
            }
        }
    }
    let v = &elements[vi];
    let mut out = Vec::with_capacity(v.count);
    // Column of each scalar property when the vertex has no list property (the common case).
    for read in 0..v.count {
        let Some((no, line)) = lines.next() else {
            return Err(ParseError::Truncated {
                read,
                expected: v.count,
                what: "vertices",
            });
        };
        let tokens: Vec<&str> = line.split_whitespace().collect();
        let mut col = 0;
        let mut p = [0.0; 3];
        for (k, prop) in v.props.iter().enumerate() {
            let tok = |c: usize| {
                tokens.get(c).copied().ok_or_else(|| ParseError::Line {
                    line: no,
                    message: format!("expected at least {} values, got {}", c + 1, tokens.len()),
                })
            };
            match prop {
                Property::Scalar { .. } => {
                    if let Some(axis) = xyz.iter().position(|&i| i == k) {
                        let t = tok(col)?;
                        p[axis] = t.parse().map_err(|_| ParseError::Line {
                            line: no,
                            message: format!("not a number: {t:?}"),
                        })?;
                    }
                    col += 1;
                }
                Property::List { .. } => {
                    let t = tok(col)?;
                    let n: usize = t.parse().map_err(|_| ParseError::Line {
                        line: no,
                        message: format!("bad list length {t:?}"),
                    })?;
                    col += 1 + n;
                }
            }
        }
        if col > tokens.len() {
            return Err(ParseError::Line {
                line: no,
                message: format!("expected {col} values, got {}", tokens.len()),
            });
        }
        out.push(p);
    }
    Ok(out)
}

fn read_binary(
    body: &[u8],
    elements: &[Element],
    vi: usize,
    xyz: [usize; 3],
    big: bool,
) -> Result<Vec<Point>, ParseError> {
    let mut pos = 0usize;
    // Skip one element instance; `None` when the data ends inside it.
    let skip = |pos: &mut usize, e: &Element| -> Option<()> {
        for p in &e.props {
            match *p {
                Property::Scalar { ty, .. } => *pos += ty.size(),
                Property::List { count, item } => {
                    let n = count.read(body.get(*pos..*pos + count.size())?, big);
                    *pos += count.size() + (n.max(0.0) as usize) * item.size();
                }
            }
        }
        (*pos <= body.len()).then_some(())
    };
    for e in &elements[..vi] {
        for read in 0..e.count {
            skip(&mut pos, e).ok_or(ParseError::Truncated {
                read,
                expected: e.count,
                what: "elements before the vertices",
            })?;
        }
    }
    let v = &elements[vi];
    let fixed: Option<Vec<Scalar>> = v
        .props
        .iter()
        .map(|p| {
            if let Property::Scalar { ty, .. } = p {
                Some(*ty)
            } else {
                None
            }
        })
        .collect();
    let truncated = |read| ParseError::Truncated {
        read,
        expected: v.count,
        what: "vertices",
    };
    let mut out = Vec::with_capacity(v.count.min(body.len()));
    if let Some(types) = fixed {
        // Fixed stride: one slice per vertex.
        let offs: Vec<usize> = types
            .iter()
            .scan(0, |a, t| {
                let o = *a;
                *a += t.size();
                Some(o)
            })
            .collect();
        let stride: usize = types.iter().map(|t| t.size()).sum();
        let data = &body[pos.min(body.len())..];
        let complete = data.len().checked_div(stride).unwrap_or(v.count);
        if complete < v.count {
            return Err(truncated(complete));
        }
        for r in data.chunks_exact(stride.max(1)).take(v.count) {
            let g = |i: usize| types[i].read(&r[offs[i]..offs[i] + types[i].size()], big);
            out.push([g(xyz[0]), g(xyz[1]), g(xyz[2])]);
        }
    } else {
        for read in 0..v.count {
            let start = pos;
            skip(&mut pos, v).ok_or_else(|| truncated(read))?;
            let mut q = start;
            let mut p = [0.0; 3];
            for (k, prop) in v.props.iter().enumerate() {
                match *prop {
                    Property::Scalar { ty, .. } => {
                        if let Some(axis) = xyz.iter().position(|&i| i == k) {
                            p[axis] = ty.read(&body[q..q + ty.size()], big);
                        }
                        q += ty.size();
                    }
                    Property::List { count, item } => {
                        let n = count.read(&body[q..q + count.size()], big);
                        q += count.size() + (n.max(0.0) as usize) * item.size();
                    }
                }
            }
            out.push(p);
        }
    }
    Ok(out)
}

/// Encode a binary little-endian PLY: float64 x, y, z and, when `colors` is given, uchar red, green, blue.
///
/// Panics if `colors` is given with a length other than `points.len()`.
pub fn write_ply_bytes(points: &[Point], colors: Option<&[[u8; 3]]>) -> Vec<u8> {
    if let Some(c) = colors {
        assert_eq!(c.len(), points.len(), "one colour per point");
    }
    let mut out = Vec::with_capacity(points.len() * 27 + 256);
    let _ = write!(out, "ply\nformat binary_little_endian 1.0\ncomment written by biequi\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\n", points.len());
    if colors.is_some() {
        out.extend_from_slice(b"property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    out.extend_from_slice(b"end_header\n");
    for (i, p) in points.iter().enumerate() {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(c) = colors {
            out.extend_from_slice(&c[i]);
        }
    }
    out
}

/// Write a binary little-endian PLY (see [`write_ply_bytes`]).
pub fn write_ply(path: impl AsRef<Path>, points: &[Point], colors: Option<&[[u8; 3]]>) -> Result<(), IoError> {
    let path = path.as_ref();
    std::fs::write(path, write_ply_bytes(points, colors)).map_err(|e| IoError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    const XYZ3: &str = "property float x\nproperty float y\nproperty float z\n";

    fn binary(big: bool, extra: bool, pts: &[[f32; 3]]) -> Vec<u8> {
        let mut b = format!(
            "ply\nformat {} 1.0\ncomment test\nelement vertex {}\n{}{}element face 1\nproperty list uchar int vertex_indices\nend_header\n",
            if big { "binary_big_endian" } else { "binary_little_endian" },
            pts.len(),
            if extra { "property uchar red\nproperty double intensity\n" } else { "" },
            XYZ3
        )
        .into_bytes();
        for p in pts {
            if extra {
                b.push(200);
                b.extend(if big {
                    0.5f64.to_be_bytes()
                } else {
                    0.5f64.to_le_bytes()
                });
            }
            for v in p {
                b.extend(if big { v.to_be_bytes() } else { v.to_le_bytes() });
            }
        }
        b.extend([3, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 2]); // one face (little endian ints; never read)
        b
    }

    #[test]
    fn ascii_with_extra_properties_and_faces() {
        let a = format!("ply\r\nformat ascii 1.0\r\nobj_info x\r\nelement vertex 2\r\nproperty uchar red\r\n{}property float confidence\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n7 1 2 3 0.5\r\n8 4 5 6e0 0.25\r\n3 0 1 1\r\n", XYZ3.replace('\n', "\r\n"));
        assert_eq!(parse_ply(a.as_bytes()).unwrap(), vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
    }

    #[test]
    fn ascii_faces_before_vertices_and_list_in_vertex() {
        let a = "ply\nformat ascii 1.0\nelement face 2\nproperty list uchar int vertex_indices\nelement vertex 1\nproperty list uchar float n\nproperty double z\nproperty double y\nproperty double x\nend_header\n3 0 1 2\n3 0 1 2\n2 9 9 3 2 1\n";
        assert_eq!(parse_ply(a.as_bytes()).unwrap(), vec![[1.0, 2.0, 3.0]]);
    }

    #[test]
    fn binary_both_endians() {
        let pts = [[1.5f32, -2.0, 3.25], [0.0, 1e-3, -7.0]];
        let want: Vec<Point> = pts.iter().map(|p| p.map(|v| v as f64)).collect();
        for big in [false, true] {
            for extra in [false, true] {
                assert_eq!(
                    parse_ply(&binary(big, extra, &pts)).unwrap(),
                    want,
                    "big={big} extra={extra}"
                );
            }
        }
    }

    #[test]
    fn binary_list_property_in_vertex() {
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty list uchar ushort idx\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        for (n, p) in [(2u8, [1f32, 2.0, 3.0]), (0u8, [4.0, 5.0, 6.0])] {
            b.push(n);
            b.extend(std::iter::repeat_n(9u8, 2 * n as usize));
            p.iter().for_each(|v| b.extend(v.to_le_bytes()));
        }
        assert_eq!(parse_ply(&b).unwrap(), vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        b.truncate(b.len() - 1);
        assert_eq!(
            parse_ply(&b).unwrap_err(),
            ParseError::Truncated {
                read: 1,
                expected: 2,
                what: "vertices"
            }
        );
    }

    #[test]
    fn truncated_and_corrupt() {
        let pts = [[1f32, 2.0, 3.0]; 5];
        let b = binary(false, false, &pts);
        let header = b.len() - 13 - 5 * 12;
        let e = parse_ply(&b[..header + 2 * 12 + 5]).unwrap_err();
        assert_eq!(e.to_string(), "truncated after 2 of 5 vertices");
        let no_z = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n";
        assert_eq!(
            parse_ply(no_z.as_bytes()).unwrap_err().to_string(),
            "no x/y/z property in element vertex"
        );
        let no_end = "ply\nformat ascii 1.0\nelement vertex 1\n";
        assert!(matches!(parse_ply(no_end.as_bytes()), Err(ParseError::Header(_))));
        let bad_num = format!("ply\nformat ascii 1.0\nelement vertex 1\n{XYZ3}end_header\n1 two 3\n");
        assert_eq!(
            parse_ply(bad_num.as_bytes()).unwrap_err().to_string(),
            "line 8: not a number: \"two\""
        );
        let short = format!("ply\nformat ascii 1.0\nelement vertex 1\n{XYZ3}property float w\nend_header\n1 2 3\n");
        assert!(matches!(
            parse_ply(short.as_bytes()),
            Err(ParseError::Line { line: 9, .. })
        ));
        let bad_type = "ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n";
        assert!(parse_ply(bad_type.as_bytes()).unwrap_err().to_string().contains("quad"));
        assert!(parse_ply(b"\x00\x01garbage").is_err());
    }

    #[test]
    fn writer_round_trip() {
        let pts = vec![[1.0, -2.5, 1e6 + 0.125], [0.1, 0.2, 0.3]];
        assert_eq!(parse_ply(&write_ply_bytes(&pts, None)).unwrap(), pts);
        let colored = write_ply_bytes(&pts, Some(&[[255, 0, 0], [0, 0, 255]]));
        assert_eq!(parse_ply(&colored).unwrap(), pts);
        assert!(String::from_utf8_lossy(&colored[..220]).contains("property uchar red\n"));
        assert_eq!(colored.len(), write_ply_bytes(&pts, None).len() + 3 * 2 + 60);
    }
}
