//! Triangle meshes of real furniture and props (`../shared/assets`, see its README) for the procedural
//! rooms. Nothing here is needed: without a library the generator builds primitives only.
//!
//! The library is read from a folder with `catalog.tsv` (path, category, what, triangles, bbox_m, licence,
//! attribution, ...) and `meshes/<category>/<name>.ply` (binary PLY, metres, z up, bounding box centred in
//! x and y, lowest point at z = 0). Catalogue order fixes the indices, so a seed picks the same meshes
//! whenever the library is the same.

use crate::geom::V3;
use crate::SynthError;
use serde::Serialize;
use std::path::Path;

/// What a mesh is used as.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum MeshRole {
    /// Stands on the floor, against a wall or free.
    Furniture,
    /// Small object on a surface.
    Prop,
    /// A whole furnished room or house, in its own coordinates (floor at z = 0).
    Room,
}

/// One mesh, in its own frame (x, y centred, floor at z = 0).
#[derive(Clone, Debug)]
pub struct MeshAsset {
    /// Path relative to the library folder, e.g. `meshes/furniture/bullet_table.ply`.
    pub path: String,
    pub role: MeshRole,
    pub what: String,
    pub licence: String,
    /// Credit required by the licence, or `none`.
    pub attribution: String,
    pub triangles: Vec<[V3; 3]>,
    /// Bounding-box size.
    pub size: V3,
}

/// The credit line of a mesh used in a dataset (written to `metadata.json`).
#[derive(Clone, Debug, Serialize, PartialEq, Eq, PartialOrd, Ord)]
pub struct AssetCredit {
    pub path: String,
    pub licence: String,
    pub attribution: String,
}

/// The meshes that fit indoor rooms: furniture up to 3 m × 3 m × 2.2 m, props up to 0.45 m and 20 000
/// triangles (larger ones are skipped), and the whole furnished rooms.
#[derive(Clone, Debug, Default)]
pub struct AssetLibrary {
    pub meshes: Vec<MeshAsset>,
}

impl AssetLibrary {
    pub fn load(dir: &Path) -> Result<Self, SynthError> {
        let cat_path = dir.join("catalog.tsv");
        let text = std::fs::read_to_string(&cat_path).map_err(|e| SynthError::io(&cat_path, e))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split('\t').collect();
        let col = |name: &str| {
            header
                .iter()
                .position(|h| *h == name)
                .ok_or_else(|| SynthError::Config(format!("{}: no column {name}", cat_path.display())))
        };
        let (c_path, c_cat, c_what, c_lic, c_att) = (
            col("path")?,
            col("category")?,
            col("what")?,
            col("licence")?,
            col("attribution")?,
        );
        let mut meshes = Vec::new();
        for line in lines {
            let f: Vec<&str> = line.split('\t').collect();
            if f.len() <= c_att.max(c_lic).max(c_what).max(c_cat).max(c_path) {
                continue;
            }
            let role = match f[c_cat] {
                "furniture" => MeshRole::Furniture,
                "prop" => MeshRole::Prop,
                "room" => MeshRole::Room,
                _ => continue,
            };
            let mesh = biequi_io::read_ply_mesh(dir.join(f[c_path]))?;
            if mesh.faces.is_empty() || (role == MeshRole::Prop && mesh.faces.len() > 20_000) {
                continue;
            }
            let v: Vec<V3> = mesh.vertices.iter().map(|&p| V3::from(p)).collect();
            let (mut lo, mut hi) = (V3::repeat(f64::INFINITY), V3::repeat(f64::NEG_INFINITY));
            for p in &v {
                lo = lo.inf(p);
                hi = hi.sup(p);
            }
            let size = hi - lo;
            let fits = match role {
                MeshRole::Furniture => size.x <= 3.0 && size.y <= 3.0 && size.z <= 2.2 && size.z >= 0.2,
                MeshRole::Prop => size.x.max(size.y).max(size.z) <= 0.45 && size.x.max(size.y) >= 0.03,
                MeshRole::Room => true,
            };
            if !fits {
                continue;
            }
            // Re-centre pieces exactly (x, y about the box centre, z from the lowest point); rooms stay put.
            let c = if role == MeshRole::Room {
                V3::zeros()
            } else {
                V3::new((lo.x + hi.x) * 0.5, (lo.y + hi.y) * 0.5, lo.z)
            };
            let triangles = mesh
                .faces
                .iter()
                .map(|t| [v[t[0] as usize] - c, v[t[1] as usize] - c, v[t[2] as usize] - c])
                .collect();
            meshes.push(MeshAsset {
                path: f[c_path].to_string(),
                role,
                what: f[c_what].to_string(),
                licence: f[c_lic].to_string(),
                attribution: f[c_att].to_string(),
                triangles,
                size,
            });
        }
        Ok(AssetLibrary { meshes })
    }

    /// Indices of the meshes with the given role.
    pub fn with_role(&self, role: MeshRole) -> Vec<usize> {
        (0..self.meshes.len())
            .filter(|&i| self.meshes[i].role == role)
            .collect()
    }

    pub fn credit(&self, i: usize) -> AssetCredit {
        let m = &self.meshes[i];
        AssetCredit {
            path: m.path.clone(),
            licence: m.licence.clone(),
            attribution: m.attribution.clone(),
        }
    }
}
