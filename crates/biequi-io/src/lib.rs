//! # biequi-io: point-cloud files in, results out
//!
//! One call reads the positions of any common point-cloud file:
//!
//! ```no_run
//! let points: Vec<[f64; 3]> = biequi_io::read_point_cloud("scan.ply")?;
//! # Ok::<(), biequi_io::IoError>(())
//! ```
//!
//! | format | extension | variants read | notes |
//! | --- | --- | --- | --- |
//! | PLY | `.ply` | ascii, binary little and big endian | any vertex properties; x/y/z of any scalar type; other elements (faces, …) skipped |
//! | PCD | `.pcd` | ascii, binary | `binary_compressed` is rejected with [`ParseError::Unsupported`] |
//! | XYZ | `.xyz`, `.txt`, `.csv`, `.pts`, `.asc` | text | whitespace or comma separated; first 3 columns; `#` comments; one header line allowed |
//! | NPY | `.npy` | float32/float64, either byte order, C or Fortran order | shape must be (N, 3) |
//!
//! The format is chosen by magic bytes where a format has them (PLY, NPY, PCD) and by the extension
//! otherwise. Points are returned exactly as stored (non-finite values included; callers decide). Every
//! error names the file and the problem, e.g. `scan.ply: PLY: truncated after 120 of 18977 vertices`.
//!
//! Triangle meshes: [`read_ply_mesh`] (PLY vertices and faces, polygons split into fans).
//!
//! Writers: [`write_ply`] (binary little-endian PLY, float64 x/y/z, optional uchar RGB), [`write_ply_f32`]
//! (float32 x/y/z only, the 3DMatch fragment layout), [`write_npy`] ((N, 3) float64) and
//! [`write_transform`] / [`read_transform`] (a 4×4 matrix as 4 text lines).
//!
//! The parsers work on bytes too ([`parse_ply`], [`parse_ply_mesh`], [`parse_pcd`], [`parse_xyz`],
//! [`parse_npy`]).

use std::fmt;
use std::path::{Path, PathBuf};

pub mod benchmark;
mod npy;
mod pcd;
mod ply;
mod transform;
mod xyz;

pub use npy::{parse_npy, write_npy};
pub use pcd::parse_pcd;
pub use ply::{parse_ply, parse_ply_mesh, read_ply_mesh, write_ply, write_ply_bytes, write_ply_f32, PlyMesh};
pub use transform::{format_transform, parse_transform, read_transform, write_transform};
pub use xyz::parse_xyz;

/// A point position, `[x, y, z]`.
pub type Point = [f64; 3];

/// A point-cloud file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Format {
    /// Stanford polygon file.
    Ply,
    /// Point Cloud Library file.
    Pcd,
    /// Delimited text, one point per line.
    Xyz,
    /// NumPy array file.
    Npy,
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Format::Ply => "PLY",
            Format::Pcd => "PCD",
            Format::Xyz => "XYZ",
            Format::Npy => "NPY",
        })
    }
}

impl Format {
    /// The format an extension stands for (case-insensitive, without the dot).
    pub fn from_extension(ext: &str) -> Option<Self> {
        match ext.to_ascii_lowercase().as_str() {
            "ply" => Some(Format::Ply),
            "pcd" => Some(Format::Pcd),
            "xyz" | "txt" | "csv" | "pts" | "asc" => Some(Format::Xyz),
            "npy" => Some(Format::Npy),
            _ => None,
        }
    }

    /// The format the first bytes of a file announce, if they announce one.
    pub fn from_magic(bytes: &[u8]) -> Option<Self> {
        if bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n") {
            Some(Format::Ply)
        } else if bytes.starts_with(b"\x93NUMPY") {
            Some(Format::Npy)
        } else if bytes.starts_with(b"# .PCD") || bytes.starts_with(b"VERSION") {
            Some(Format::Pcd)
        } else {
            None
        }
    }

    /// Magic bytes first, then the extension.
    pub fn detect(path: &Path, bytes: &[u8]) -> Option<Self> {
        Self::from_magic(bytes).or_else(|| path.extension().and_then(|e| e.to_str()).and_then(Self::from_extension))
    }
}

/// What is wrong inside a file (without the file name; [`IoError`] adds it).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ParseError {
    /// The data ends before the header's point count.
    #[error("truncated after {read} of {expected} {what}")]
    Truncated {
        /// Complete items read.
        read: usize,
        /// Items the header announced.
        expected: usize,
        /// What the items are (`vertices`, `points`, …).
        what: &'static str,
    },
    /// No x, y and z coordinates.
    #[error("no x/y/z {0}")]
    MissingXyz(&'static str),
    /// A mesh without a face element or without a list of vertex indices in it.
    #[error("no face {0}")]
    MissingFaces(&'static str),
    /// A face refers to a vertex that does not exist.
    #[error("face {face}: vertex index {index} out of range for {vertices} vertices")]
    BadIndex {
        /// 0-based face number.
        face: usize,
        /// The index as stored.
        index: f64,
        /// Vertices in the file.
        vertices: usize,
    },
    /// A valid file of a variant this reader does not read.
    #[error("unsupported {0}")]
    Unsupported(String),
    /// The header is malformed.
    #[error("bad header: {0}")]
    Header(String),
    /// A text line does not parse.
    #[error("line {line}: {message}")]
    Line {
        /// 1-based line number in the file.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// The file holds no points at all.
    #[error("no points")]
    Empty,
}

/// An error of reading or writing a file; its message names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IoError {
    /// The operating system could not read or write the file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Neither magic bytes nor the extension tell the format.
    #[error("{}: unknown point cloud format (expected .ply, .pcd, .xyz, .txt, .csv or .npy)", path.display())]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// A transform text file does not hold a 4×4 matrix.
    #[error("{}: transform: {source}", path.display())]
    Transform {
        /// The file.
        path: PathBuf,
        /// The problem.
        source: ParseError,
    },
    /// A 3DMatch benchmark file (`gt.log`, `gt.info`) is malformed.
    #[error("{}: {source}", path.display())]
    Benchmark {
        /// The file.
        path: PathBuf,
        /// The problem.
        source: ParseError,
    },
    /// The file's content is malformed or unsupported.
    #[error("{}: {format}: {source}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The format it was read as.
        format: Format,
        /// The problem.
        source: ParseError,
    },
}

impl IoError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            IoError::Io { path, .. }
            | IoError::UnknownFormat { path }
            | IoError::Transform { path, .. }
            | IoError::Benchmark { path, .. }
            | IoError::Parse { path, .. } => path,
        }
    }

    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        IoError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Start of each item in a packed sequence of items of the given sizes (exclusive prefix sums).
fn offsets(sizes: impl IntoIterator<Item = usize>) -> Vec<usize> {
    sizes
        .into_iter()
        .scan(0, |at, size| {
            let start = *at;
            *at += size;
            Some(start)
        })
        .collect()
}

/// Parse bytes in a given format.
pub fn parse(format: Format, bytes: &[u8]) -> Result<Vec<Point>, ParseError> {
    match format {
        Format::Ply => parse_ply(bytes),
        Format::Pcd => parse_pcd(bytes),
        Format::Xyz => parse_xyz(bytes),
        Format::Npy => parse_npy(bytes),
    }
}

/// Read the point positions of a file, choosing the format by magic bytes, then by extension.
///
/// An empty cloud is an error ([`ParseError::Empty`]): no caller wants one.
pub fn read_point_cloud(path: impl AsRef<Path>) -> Result<Vec<Point>, IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    let format = Format::detect(path, &bytes).ok_or_else(|| IoError::UnknownFormat {
        path: path.to_path_buf(),
    })?;
    let wrap = |source| IoError::Parse {
        path: path.to_path_buf(),
        format,
        source,
    };
    let points = parse(format, &bytes).map_err(wrap)?;
    if points.is_empty() {
        return Err(wrap(ParseError::Empty));
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detection_prefers_magic() {
        assert_eq!(Format::detect(Path::new("a.txt"), b"ply\nformat"), Some(Format::Ply));
        assert_eq!(
            Format::detect(Path::new("a.bin"), b"\x93NUMPY\x01\x00"),
            Some(Format::Npy)
        );
        assert_eq!(Format::detect(Path::new("a.PCD"), b"1 2 3"), Some(Format::Pcd));
        assert_eq!(Format::detect(Path::new("a.csv"), b"1,2,3"), Some(Format::Xyz));
        assert_eq!(Format::detect(Path::new("a.bin"), b"1 2 3"), None);
    }

    #[test]
    fn errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cut.ply");
        std::fs::write(&p, b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n").unwrap();
        let e = read_point_cloud(&p).unwrap_err().to_string();
        assert!(
            e.contains("cut.ply") && e.ends_with("PLY: truncated after 1 of 3 vertices"),
            "{e}"
        );
        let e = read_point_cloud(dir.path().join("missing.ply"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.ply"), "{e}");
        let q = dir.path().join("points.bin");
        std::fs::write(&q, b"1 2 3").unwrap();
        assert!(matches!(read_point_cloud(&q), Err(IoError::UnknownFormat { .. })));
        let r = dir.path().join("empty.xyz");
        std::fs::write(&r, b"# nothing\n").unwrap();
        let e = read_point_cloud(&r).unwrap_err().to_string();
        assert!(e.ends_with("empty.xyz: XYZ: no points"), "{e}");
    }
}
