//! PLY: ascii, binary little endian and binary big endian; point clouds and triangle meshes.

use std::io::Write;
use std::path::Path;

use crate::{Format, IoError, ParseError, Point};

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
    List { name: String, count: Scalar, item: Scalar },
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
            ["property", "list", count, item, name] => {
                let e = elements
                    .last_mut()
                    .ok_or_else(|| bad("property before any element".into()))?;
                e.props.push(Property::List {
                    name: name.to_string(),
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

/// A triangle mesh: vertex positions and triangles (indices into `vertices`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlyMesh {
    /// Vertex positions.
    pub vertices: Vec<Point>,
    /// Triangles; polygons with more corners are split into fans `[0, k, k + 1]`.
    pub faces: Vec<[u32; 3]>,
}

/// Parse PLY bytes into vertex positions (faces and other elements after the vertices are not read).
pub fn parse_ply(bytes: &[u8]) -> Result<Vec<Point>, ParseError> {
    parse(bytes, false).map(|mesh| mesh.vertices)
}

/// Parse PLY bytes into a triangle mesh: the `vertex` element's x, y, z and the `face` element's
/// `vertex_indices` (or `vertex_index`, or its only list property).
pub fn parse_ply_mesh(bytes: &[u8]) -> Result<PlyMesh, ParseError> {
    parse(bytes, true)
}

/// Read a triangle mesh from a PLY file (see [`parse_ply_mesh`]).
pub fn read_ply_mesh(path: impl AsRef<Path>) -> Result<PlyMesh, IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    parse_ply_mesh(&bytes).map_err(|source| IoError::Parse {
        path: path.to_path_buf(),
        format: Format::Ply,
        source,
    })
}

/// What to take from each instance of an element.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Take {
    /// Nothing: the element lies before one that is read. Holds what its instances are called in errors.
    Skip(&'static str),
    /// The scalar properties at these indices, as x, y, z.
    Xyz([usize; 3]),
    /// The list property at index `list`: a polygon over `vertices` vertices.
    Polygon { list: usize, vertices: usize },
}

impl Take {
    fn what(self) -> &'static str {
        match self {
            Take::Skip(what) => what,
            Take::Xyz(_) => "vertices",
            Take::Polygon { .. } => "faces",
        }
    }
}

/// The face element and the index of its vertex-index list.
fn face_list(elements: &[Element]) -> Result<(usize, usize), ParseError> {
    let fi = elements
        .iter()
        .position(|e| e.name == "face")
        .ok_or(ParseError::MissingFaces("element"))?;
    let lists: Vec<(usize, &str)> = elements[fi]
        .props
        .iter()
        .enumerate()
        .filter_map(|(k, p)| match p {
            Property::List { name, .. } => Some((k, name.as_str())),
            Property::Scalar { .. } => None,
        })
        .collect();
    let named = lists
        .iter()
        .find(|(_, name)| matches!(*name, "vertex_indices" | "vertex_index"));
    match (named, lists.as_slice()) {
        (Some(&(k, _)), _) | (None, &[(k, _)]) => Ok((fi, k)),
        _ => Err(ParseError::MissingFaces("vertex_indices list")),
    }
}

fn parse(bytes: &[u8], with_faces: bool) -> Result<PlyMesh, ParseError> {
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
    let faces = if with_faces { Some(face_list(&elements)?) } else { None };
    // Elements after the last one read are never looked at.
    let last = faces.map_or(vi, |(fi, _)| fi.max(vi));
    let takes: Vec<Take> = (0..=last)
        .map(|i| match faces {
            _ if i == vi => Take::Xyz(xyz),
            Some((fi, list)) if i == fi => Take::Polygon {
                list,
                vertices: vertex.count,
            },
            _ if i < vi => Take::Skip("elements before the vertices"),
            _ => Take::Skip("elements before the faces"),
        })
        .collect();
    let body = &bytes[end..];
    match encoding {
        Encoding::Ascii => read_ascii(header.lines().count(), body, &elements, &takes),
        Encoding::BinaryLe => read_binary(body, &elements, &takes, false),
        Encoding::BinaryBe => read_binary(body, &elements, &takes, true),
    }
}

/// Append a polygon's triangle fan, after checking every index; `face` numbers it in errors.
fn push_fan(polygon: &[f64], vertices: usize, face: usize, faces: &mut Vec<[u32; 3]>) -> Result<(), ParseError> {
    if let Some(&index) = polygon
        .iter()
        .find(|&&v| !(v >= 0.0 && v < vertices as f64 && v.fract() == 0.0))
    {
        return Err(ParseError::BadIndex { face, index, vertices });
    }
    for k in 1..polygon.len().saturating_sub(1) {
        faces.push([polygon[0] as u32, polygon[k] as u32, polygon[k + 1] as u32]);
    }
    Ok(())
}

fn read_ascii(header_lines: usize, body: &[u8], elements: &[Element], takes: &[Take]) -> Result<PlyMesh, ParseError> {
    let text = std::str::from_utf8(body).map_err(|_| ParseError::Line {
        line: header_lines + 1,
        message: "body is not UTF-8 text".into(),
    })?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1 + header_lines, l))
        .filter(|(_, l)| !l.trim().is_empty());
    let mut mesh = PlyMesh::default();
    let mut polygon = Vec::new();
    for (e, &take) in elements.iter().zip(takes) {
        if let Take::Xyz(_) = take {
            mesh.vertices.reserve(e.count.min(body.len()));
        }
        for read in 0..e.count {
            let Some((no, line)) = lines.next() else {
                return Err(ParseError::Truncated {
                    read,
                    expected: e.count,
                    what: take.what(),
                });
            };
            let tokens: Vec<&str> = line.split_whitespace().collect();
            let tok = |c: usize| {
                tokens.get(c).copied().ok_or_else(|| ParseError::Line {
                    line: no,
                    message: format!("expected at least {} values, got {}", c + 1, tokens.len()),
                })
            };
            let number = |c: usize| {
                let t = tok(c)?;
                t.parse::<f64>().map_err(|_| ParseError::Line {
                    line: no,
                    message: format!("not a number: {t:?}"),
                })
            };
            let mut col = 0;
            let mut p = [0.0; 3];
            polygon.clear();
            for (k, prop) in e.props.iter().enumerate() {
                match prop {
                    Property::Scalar { .. } => {
                        if let Take::Xyz(xyz) = take {
                            if let Some(axis) = xyz.iter().position(|&i| i == k) {
                                p[axis] = number(col)?;
                            }
                        }
                        col += 1;
                    }
                    Property::List { .. } => {
                        let t = tok(col)?;
                        // A length beyond the line's values would overrun the line (and `col`).
                        let n =
                            t.parse::<usize>()
                                .ok()
                                .filter(|&n| n < tokens.len())
                                .ok_or_else(|| ParseError::Line {
                                    line: no,
                                    message: format!("bad list length {t:?} for a line of {} values", tokens.len()),
                                })?;
                        if matches!(take, Take::Polygon { list, .. } if list == k) {
                            for c in col + 1..col + 1 + n {
                                polygon.push(number(c)?);
                            }
                        }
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
            match take {
                Take::Skip(_) => {}
                Take::Xyz(_) => mesh.vertices.push(p),
                Take::Polygon { vertices, .. } => push_fan(&polygon, vertices, read, &mut mesh.faces)?,
            }
        }
    }
    Ok(mesh)
}

/// Read one element instance at `*pos`, moving past it: `take`'s x, y, z into `p`, its polygon into
/// `polygon`. `None` when the data ends inside the instance.
fn read_binary_instance(
    body: &[u8],
    pos: &mut usize,
    e: &Element,
    take: Take,
    big: bool,
    p: &mut Point,
    polygon: &mut Vec<f64>,
) -> Option<()> {
    let mut field = |size: usize| {
        let end = pos.checked_add(size)?;
        let b = body.get(*pos..end)?;
        *pos = end;
        Some(b)
    };
    for (k, prop) in e.props.iter().enumerate() {
        match *prop {
            Property::Scalar { ty, .. } => {
                let b = field(ty.size())?;
                if let Take::Xyz(xyz) = take {
                    if let Some(axis) = xyz.iter().position(|&i| i == k) {
                        p[axis] = ty.read(b, big);
                    }
                }
            }
            Property::List { count, item, .. } => {
                let n = count.read(field(count.size())?, big).max(0.0) as usize;
                if matches!(take, Take::Polygon { list, .. } if list == k) {
                    for _ in 0..n {
                        polygon.push(item.read(field(item.size())?, big));
                    }
                } else {
                    field(n.checked_mul(item.size())?)?;
                }
            }
        }
    }
    Some(())
}

fn read_binary(body: &[u8], elements: &[Element], takes: &[Take], big: bool) -> Result<PlyMesh, ParseError> {
    let mut pos = 0usize;
    let mut mesh = PlyMesh::default();
    let mut polygon = Vec::new();
    for (e, &take) in elements.iter().zip(takes) {
        let truncated = |read| ParseError::Truncated {
            read,
            expected: e.count,
            what: take.what(),
        };
        let fixed: Option<Vec<Scalar>> = e
            .props
            .iter()
            .map(|p| match p {
                Property::Scalar { ty, .. } => Some(*ty),
                Property::List { .. } => None,
            })
            .collect();
        if let (Take::Xyz(_) | Take::Skip(_), Some(types)) = (take, fixed) {
            // Fixed stride (the common case): one slice per instance, none at all for an element without
            // properties, whatever its declared count.
            let stride: usize = types.iter().map(|t| t.size()).sum();
            let data = &body[pos.min(body.len())..];
            let complete = data.len().checked_div(stride).unwrap_or(e.count);
            if complete < e.count {
                return Err(truncated(complete));
            }
            if let Take::Xyz(xyz) = take {
                let offs = crate::offsets(types.iter().map(|t| t.size()));
                mesh.vertices.reserve(e.count);
                for r in data.chunks_exact(stride).take(e.count) {
                    let g = |i: usize| types[i].read(&r[offs[i]..offs[i] + types[i].size()], big);
                    mesh.vertices.push([g(xyz[0]), g(xyz[1]), g(xyz[2])]);
                }
            }
            pos += stride * e.count;
            continue;
        }
        for read in 0..e.count {
            let mut p = [0.0; 3];
            polygon.clear();
            read_binary_instance(body, &mut pos, e, take, big, &mut p, &mut polygon).ok_or_else(|| truncated(read))?;
            match take {
                Take::Skip(_) => {}
                Take::Xyz(_) => mesh.vertices.push(p),
                Take::Polygon { vertices, .. } => push_fan(&polygon, vertices, read, &mut mesh.faces)?,
            }
        }
    }
    Ok(mesh)
}

/// A coordinate type the writers store.
trait Coordinate: Copy {
    /// Its PLY property type.
    const PLY_TYPE: &'static str;
    fn extend_le(self, out: &mut Vec<u8>);
}

impl Coordinate for f32 {
    const PLY_TYPE: &'static str = "float";
    fn extend_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

impl Coordinate for f64 {
    const PLY_TYPE: &'static str = "double";
    fn extend_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

/// A binary little-endian PLY: an optional comment line, `T` x, y, z and optional uchar red, green, blue.
fn encode<T: Coordinate>(points: &[[T; 3]], comment: Option<&str>, colors: Option<&[[u8; 3]]>) -> Vec<u8> {
    if let Some(c) = colors {
        assert_eq!(c.len(), points.len(), "one colour per point");
    }
    let mut out = Vec::with_capacity(points.len() * (3 * size_of::<T>() + 3) + 256);
    out.extend_from_slice(b"ply\nformat binary_little_endian 1.0\n");
    if let Some(c) = comment {
        let _ = writeln!(out, "comment {c}");
    }
    let t = T::PLY_TYPE;
    let _ = write!(
        out,
        "element vertex {}\nproperty {t} x\nproperty {t} y\nproperty {t} z\n",
        points.len()
    );
    if colors.is_some() {
        out.extend_from_slice(b"property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    out.extend_from_slice(b"end_header\n");
    for (i, p) in points.iter().enumerate() {
        for &v in p {
            v.extend_le(&mut out);
        }
        if let Some(c) = colors {
            out.extend_from_slice(&c[i]);
        }
    }
    out
}

/// Encode a binary little-endian PLY: float64 x, y, z and, when `colors` is given, uchar red, green, blue.
///
/// Panics if `colors` is given with a length other than `points.len()`.
pub fn write_ply_bytes(points: &[Point], colors: Option<&[[u8; 3]]>) -> Vec<u8> {
    encode(points, Some("written by biequi"), colors)
}

/// Write a binary little-endian PLY (see [`write_ply_bytes`]).
pub fn write_ply(path: impl AsRef<Path>, points: &[Point], colors: Option<&[[u8; 3]]>) -> Result<(), IoError> {
    let path = path.as_ref();
    std::fs::write(path, write_ply_bytes(points, colors)).map_err(|e| IoError::io(path, e))
}

/// Write a binary little-endian PLY of float32 x, y, z and nothing else: the 3DMatch fragments' layout,
/// header byte for byte.
pub fn write_ply_f32(path: impl AsRef<Path>, points: &[[f32; 3]]) -> Result<(), IoError> {
    let path = path.as_ref();
    std::fs::write(path, encode(points, None, None)).map_err(|e| IoError::io(path, e))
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
    fn declared_counts_are_not_trusted() {
        // Found while writing the fuzz targets: an element without properties declared 2^64 − 1 times took no bytes but
        // was walked instance by instance (a hang); a list length read as a float, or one larger than
        // the line, overflowed the byte or column arithmetic.
        let mut empty = format!(
            "ply\nformat binary_little_endian 1.0\nelement nothing {}\nelement vertex 1\n{XYZ3}end_header\n",
            usize::MAX
        )
        .into_bytes();
        [1f32, 2.0, 3.0].iter().for_each(|v| empty.extend(v.to_le_bytes()));
        assert_eq!(parse_ply(&empty).unwrap(), vec![[1.0, 2.0, 3.0]]);
        let mut float_len = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty list double int n\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        float_len.extend(1e300f64.to_be_bytes());
        assert_eq!(
            parse_ply(&float_len).unwrap_err(),
            ParseError::Truncated {
                read: 0,
                expected: 1,
                what: "vertices"
            }
        );
        let long_list = format!(
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar int n\n{XYZ3}end_header\n{} 1 2 3\n",
            usize::MAX
        );
        assert!(
            parse_ply(long_list.as_bytes())
                .unwrap_err()
                .to_string()
                .starts_with("line 9: bad list length"),
            "{:?}",
            parse_ply(long_list.as_bytes())
        );
    }

    /// A binary mesh: four vertices, then `faces` (count uchar, int indices) and, after the faces, an
    /// `edge` element that is never read.
    fn binary_mesh(big: bool, faces: &[&[i32]]) -> Vec<u8> {
        let mut b = format!(
            "ply\nformat {} 1.0\nelement vertex 4\n{XYZ3}element face {}\nproperty list uchar int vertex_indices\nelement edge 1\nproperty int vertex1\nend_header\n",
            if big { "binary_big_endian" } else { "binary_little_endian" },
            faces.len()
        )
        .into_bytes();
        for v in [[0f32, 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.]] {
            v.iter()
                .for_each(|c| b.extend(if big { c.to_be_bytes() } else { c.to_le_bytes() }));
        }
        for f in faces {
            b.push(f.len() as u8);
            f.iter()
                .for_each(|i| b.extend(if big { i.to_be_bytes() } else { i.to_le_bytes() }));
        }
        b
    }

    #[test]
    fn mesh_polygons_become_fans() {
        let square = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
        for big in [false, true] {
            let mesh = parse_ply_mesh(&binary_mesh(big, &[&[0, 1, 2, 3], &[2, 3, 0]])).unwrap();
            assert_eq!(mesh.vertices, square, "big={big}");
            assert_eq!(mesh.faces, vec![[0, 1, 2], [0, 2, 3], [2, 3, 0]], "big={big}");
        }
        // ASCII, faces first, with another face property and an element in between.
        let a = format!("ply\nformat ascii 1.0\nelement face 2\nproperty uchar flags\nproperty list uchar int vertex_index\nelement note 1\nproperty list uchar uchar text\nelement vertex 3\n{XYZ3}end_header\n1 3 2 1 0\n0 2 0 1\n2 104 105\n0 0 0\n1 0 0\n0 1 0\n");
        let mesh = parse_ply_mesh(a.as_bytes()).unwrap();
        assert_eq!(mesh.vertices.len(), 3);
        assert_eq!(mesh.faces, vec![[2, 1, 0]]);
        assert_eq!(parse_ply(a.as_bytes()).unwrap(), mesh.vertices);
    }

    #[test]
    fn mesh_errors() {
        let e = parse_ply_mesh(&binary_mesh(false, &[&[0, 1, 2], &[3, 4, 0]])).unwrap_err();
        assert_eq!(e.to_string(), "face 1: vertex index 4 out of range for 4 vertices");
        let e = parse_ply_mesh(&binary_mesh(false, &[&[0, -1, 2]])).unwrap_err();
        assert!(matches!(e, ParseError::BadIndex { face: 0, .. }), "{e}");
        let b = binary_mesh(false, &[&[0, 1, 2], &[1, 2, 3]]);
        let e = parse_ply_mesh(&b[..b.len() - 1]).unwrap_err();
        assert_eq!(e.to_string(), "truncated after 1 of 2 faces");
        // The points alone do not need the faces.
        assert_eq!(parse_ply(&b[..b.len() - 1]).unwrap().len(), 4);
        let cloud = format!("ply\nformat ascii 1.0\nelement vertex 1\n{XYZ3}end_header\n1 2 3\n");
        assert_eq!(
            parse_ply_mesh(cloud.as_bytes()).unwrap_err().to_string(),
            "no face element"
        );
        let no_list = format!(
            "ply\nformat ascii 1.0\nelement vertex 1\n{XYZ3}element face 0\nproperty int a\nend_header\n1 2 3\n"
        );
        assert_eq!(
            parse_ply_mesh(no_list.as_bytes()).unwrap_err().to_string(),
            "no face vertex_indices list"
        );
    }

    #[test]
    fn read_ply_mesh_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("chair.ply");
        std::fs::write(&p, binary_mesh(false, &[&[0, 1, 9]])).unwrap();
        let e = read_ply_mesh(&p).unwrap_err().to_string();
        assert!(
            e.ends_with("chair.ply: PLY: face 0: vertex index 9 out of range for 4 vertices"),
            "{e}"
        );
        std::fs::write(&p, binary_mesh(false, &[&[0, 1, 3]])).unwrap();
        assert_eq!(read_ply_mesh(&p).unwrap().faces, vec![[0, 1, 3]]);
    }

    #[test]
    fn f32_writer_is_the_fragment_layout() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cloud_bin_0.ply");
        let pts: Vec<[f32; 3]> = (0..1000)
            .map(|i| [i as f32 * 0.001, -(i as f32) * 1e-7, 3.25 + i as f32])
            .collect();
        write_ply_f32(&p, &pts).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let header = "ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
        assert!(bytes.starts_with(header.as_bytes()));
        assert_eq!(bytes.len(), header.len() + 12 * pts.len());
        let back: Vec<Point> = pts.iter().map(|p| p.map(f64::from)).collect();
        assert_eq!(parse_ply(&bytes).unwrap(), back);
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
