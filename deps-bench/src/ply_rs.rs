//! ply-rs-bw's two read paths as the measurements use them, x, y, z of the `vertex` element into
//! `Vec<[f64; 3]>`. One file for both crates that exercise the crate: deps-bench times it, and fuzz/ compiles
//! it (`#[path]`) into its `plyrs` target, so the code fuzzed is the code measured.

use std::io::{BufReader, Cursor};

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{DefaultElement, Property, PropertyAccess, PropertyAccessResult};

/// A vertex as ply-rs-bw's typed path fills it: x, y, z of any scalar type, every other property ignored.
struct Vertex([f64; 3]);

impl Vertex {
    fn set(&mut self, name: &str, v: f64) -> PropertyAccessResult {
        let k = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return PropertyAccessResult::Ignored,
        };
        self.0[k] = v;
        PropertyAccessResult::Set
    }
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex([f64::NAN; 3])
    }
    fn set_float(&mut self, name: &str, v: f32) -> PropertyAccessResult {
        self.set(name, v as f64)
    }
    fn set_double(&mut self, name: &str, v: f64) -> PropertyAccessResult {
        self.set(name, v)
    }
    fn set_property(&mut self, name: &str, p: Property) -> PropertyAccessResult {
        match scalar(&p) {
            Some(v) => self.set(name, v),
            None => PropertyAccessResult::Ignored,
        }
    }
}

fn scalar(p: &Property) -> Option<f64> {
    Some(match *p {
        Property::Char(v) => v as f64,
        Property::UChar(v) => v as f64,
        Property::Short(v) => v as f64,
        Property::UShort(v) => v as f64,
        Property::Int(v) => v as f64,
        Property::UInt(v) => v as f64,
        Property::Float(v) => v as f64,
        Property::Double(v) => v,
        _ => return None,
    })
}

/// The points of a PLY's `vertex` element through ply-rs-bw's typed path (header, then each element in
/// order until the vertices, earlier elements as `DefaultElement`s and dropped).
pub fn ply_rs_typed(bytes: &[u8]) -> Result<Vec<[f64; 3]>, String> {
    let mut reader = Reader::new(BufReader::new(Cursor::new(bytes)));
    let vertices = Parser::<Vertex>::new();
    let skip = Parser::<DefaultElement>::new();
    let header = vertices.read_header(&mut reader).map_err(|e| e.to_string())?;
    for (name, def) in &header.elements {
        if name == "vertex" {
            let v = vertices
                .read_payload_for_element(&mut reader, def, &header)
                .map_err(|e| e.to_string())?;
            return Ok(v.into_iter().map(|v| v.0).collect());
        }
        skip.read_payload_for_element(&mut reader, def, &header)
            .map_err(|e| e.to_string())?;
    }
    Err("no vertex element".into())
}

/// The same through ply-rs-bw's plain API: `read_ply` into `DefaultElement` maps, then x, y, z looked up.
pub fn ply_rs_default(bytes: &[u8]) -> Result<Vec<[f64; 3]>, String> {
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut Cursor::new(bytes))
        .map_err(|e| e.to_string())?;
    let vertices = ply.payload.get("vertex").ok_or("no vertex element")?;
    vertices
        .iter()
        .map(|v| {
            let get = |k: &str| v.get(k).and_then(scalar).ok_or(format!("vertex without {k}"));
            Ok([get("x")?, get("y")?, get("z")?])
        })
        .collect()
}
