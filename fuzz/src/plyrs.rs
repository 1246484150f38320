//! A fuzz target for ply-rs-bw, the PLY crate considered in docs/DEPENDENCIES.md: its two read paths, the
//! typed one (a struct filled through `PropertyAccess`) and the plain one (`read_ply` into `DefaultElement`
//! maps), on the same inputs as the `ply` target. Only run by AFL (`scripts/fuzz plyrs SECONDS`), not
//! replayed by `cargo test`: it is a measurement of the crate, not a property of this project. It checks no
//! panic and no hang; no allocation bound (ply-rs-bw's response to declared counts is measured with
//! `deps-bench -- alloc`), so AFL runs it under a memory limit instead.

use std::io::{BufReader, Cursor};

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{DefaultElement, Property, PropertyAccess, PropertyAccessResult};

use crate::targets::{target, Target};

/// The target: the `ply` target's seeds; scripts/fuzz adds the committed `ply` corpus.
pub const TARGET: Target = Target {
    name: "plyrs",
    check: check,
    seeds: seeds,
};

fn seeds() -> Vec<(String, Vec<u8>)> {
    (target("ply").expect("the ply target").seeds)()
}

struct Vertex([f64; 3]);

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex([f64::NAN; 3])
    }
    fn set_property(&mut self, name: &str, p: Property) -> PropertyAccessResult {
        let k = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return PropertyAccessResult::Ignored,
        };
        match scalar(&p) {
            Some(v) => {
                self.0[k] = v;
                PropertyAccessResult::Set
            }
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

fn typed(bytes: &[u8]) -> Option<Vec<[f64; 3]>> {
    let mut reader = Reader::new(BufReader::new(Cursor::new(bytes)));
    let vertices = Parser::<Vertex>::new();
    let skip = Parser::<DefaultElement>::new();
    let header = vertices.read_header(&mut reader).ok()?;
    for (name, def) in &header.elements {
        if name == "vertex" {
            let v = vertices.read_payload_for_element(&mut reader, def, &header).ok()?;
            return Some(v.into_iter().map(|v| v.0).collect());
        }
        skip.read_payload_for_element(&mut reader, def, &header).ok()?;
    }
    None
}

fn default(bytes: &[u8]) -> Option<Vec<[f64; 3]>> {
    let ply = Parser::<DefaultElement>::new().read_ply(&mut Cursor::new(bytes)).ok()?;
    let vertices = ply.payload.get("vertex")?;
    vertices
        .iter()
        .map(|v| {
            let get = |k: &str| v.get(k).and_then(scalar);
            Some([get("x")?, get("y")?, get("z")?])
        })
        .collect()
}

fn check(data: &[u8]) {
    std::hint::black_box(typed(data));
    std::hint::black_box(default(data));
}
