//! Weight files: safetensors with self-describing metadata (docs/MODEL.md §10), and a `VarBuilder`-like
//! prefix helper ([`Vb`]) so that the module tree spells the weight names.
//!
//! ```
//! use biequi_core::{ModelConfig, ModelWeights};
//! let bytes = ModelWeights::random(&ModelConfig::tiny(), 7);
//! let w = ModelWeights::from_bytes(&bytes).unwrap();
//! assert_eq!(w.config, ModelConfig::tiny());
//! ```

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Mutex;

use safetensors::{Dtype, SafeTensors};

use crate::confidence::ConfidenceModel;
use crate::config::ModelConfig;
use crate::error::WeightsError;

/// How a tensor is initialised when a random model is generated (ignored when loading a file).
#[derive(Debug, Clone, Copy)]
pub enum Init {
    /// Uniform in ±1/sqrt(fan_in) (PyTorch's default for `Linear`).
    Fan(usize),
    /// Uniform in `c ± spread`.
    Around(f32, f32),
}

/// One float32 tensor.
#[derive(Debug, Clone)]
pub struct Tensor {
    /// Shape, outermost first.
    pub shape: Vec<usize>,
    /// Row-major data.
    pub data: Vec<f32>,
}

enum Source {
    File(HashMap<String, Tensor>),
    Random(u64),
}

/// Holds the tensors and records which ones the model read.
pub struct VarStore {
    source: Source,
    used: Mutex<BTreeMap<String, Tensor>>,
}

impl VarStore {
    /// A store backed by loaded tensors.
    pub fn from_tensors(t: HashMap<String, Tensor>) -> Self {
        Self {
            source: Source::File(t),
            used: Mutex::new(BTreeMap::new()),
        }
    }

    /// A store that invents seeded random tensors on request.
    pub fn random(seed: u64) -> Self {
        Self {
            source: Source::Random(seed),
            used: Mutex::new(BTreeMap::new()),
        }
    }

    /// The root builder.
    pub fn root(&self) -> Vb<'_> {
        Vb {
            store: self,
            prefix: String::new(),
        }
    }

    /// Names present in the file that were never requested (sorted).
    pub fn unused(&self) -> Vec<String> {
        let used = self.used.lock().unwrap_or_else(|e| e.into_inner());
        match &self.source {
            Source::File(t) => {
                let mut v: Vec<String> = t.keys().filter(|k| !used.contains_key(*k)).cloned().collect();
                v.sort();
                v
            }
            Source::Random(_) => Vec::new(),
        }
    }

    /// Every tensor requested so far (for writing random models).
    pub fn requested(&self) -> BTreeMap<String, Tensor> {
        self.used.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    fn get(&self, name: &str, shape: &[usize], init: Init) -> Result<Vec<f32>, WeightsError> {
        let t = match &self.source {
            Source::File(t) => {
                let t = t
                    .get(name)
                    .ok_or_else(|| WeightsError::MissingTensor { name: name.to_string() })?;
                if t.shape != shape {
                    return Err(WeightsError::ShapeMismatch {
                        name: name.to_string(),
                        expected: shape.to_vec(),
                        got: t.shape.clone(),
                    });
                }
                t.clone()
            }
            Source::Random(seed) => {
                let n: usize = shape.iter().product();
                let mut rng = SplitMix64::new(seed ^ fnv1a(name));
                let data = (0..n)
                    .map(|_| {
                        let u = rng.uniform() as f32 * 2.0 - 1.0; // [-1, 1)
                        match init {
                            Init::Fan(fan) => u / (fan.max(1) as f32).sqrt(),
                            Init::Around(c, s) => c + s * u,
                        }
                    })
                    .collect();
                Tensor {
                    shape: shape.to_vec(),
                    data,
                }
            }
        };
        let data = t.data.clone();
        self.used
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name.to_string(), t);
        Ok(data)
    }
}

/// A prefix into a [`VarStore`], like candle's `VarBuilder`: `vb.pp("blocks").pp(0).get(..., "weight")`
/// reads `blocks.0.weight`.
#[derive(Clone)]
pub struct Vb<'a> {
    store: &'a VarStore,
    prefix: String,
}

impl<'a> Vb<'a> {
    /// Descend one level of the name tree.
    pub fn pp(&self, name: impl std::fmt::Display) -> Vb<'a> {
        let prefix = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{}", self.prefix, name)
        };
        Vb {
            store: self.store,
            prefix,
        }
    }

    /// The full name of `name` under this prefix.
    pub fn path(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{}", self.prefix, name)
        }
    }

    /// Read (or, for random stores, create) the tensor `prefix.name` of the given shape.
    pub fn get(&self, shape: &[usize], name: &str, init: Init) -> Result<Vec<f32>, WeightsError> {
        self.store.get(&self.path(name), shape, init)
    }
}

/// A parsed weight file: its config and the store of its tensors.
pub struct ModelWeights {
    /// The config from `__metadata__`.
    pub config: ModelConfig,
    /// Free-text `name` metadata, if any.
    pub name: Option<String>,
    /// The calibrated confidence model (metadata key [`crate::confidence::METADATA_KEY`]), if the file has
    /// one.
    pub confidence: Option<ConfidenceModel>,
    /// The tensors.
    pub store: VarStore,
}

impl ModelWeights {
    /// Parse a safetensors file: checks `format_version`, `architecture`, the config, the confidence model
    /// when there is one, and every dtype.
    /// Shapes are checked when the model is built (see [`crate::Model::new`]).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, WeightsError> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| WeightsError::Parse(e.to_string()))?;
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| WeightsError::Parse(e.to_string()))?;
        let md = meta.metadata().clone().unwrap_or_default();
        let version = md
            .get("format_version")
            .ok_or(WeightsError::MissingMetadata("format_version"))?;
        if version != "1" {
            return Err(WeightsError::FormatVersion { found: version.clone() });
        }
        let arch = md
            .get("architecture")
            .ok_or(WeightsError::MissingMetadata("architecture"))?;
        if arch != "biequiformer" {
            return Err(WeightsError::Architecture { found: arch.clone() });
        }
        let cfg = md.get("config").ok_or(WeightsError::MissingMetadata("config"))?;
        let config = ModelConfig::from_json(cfg)?;
        let confidence = md
            .get(crate::confidence::METADATA_KEY)
            .map(|s| ConfidenceModel::from_json(s))
            .transpose()?;
        let mut map = HashMap::new();
        let mut names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
        names.sort();
        for name in names {
            let view = st.tensor(&name).map_err(|e| WeightsError::Parse(e.to_string()))?;
            if view.dtype() != Dtype::F32 {
                return Err(WeightsError::Dtype {
                    name,
                    got: format!("{:?}", view.dtype()),
                });
            }
            let data: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            if data.iter().any(|v| !v.is_finite()) {
                return Err(WeightsError::NonFiniteTensor { name });
            }
            map.insert(
                name,
                Tensor {
                    shape: view.shape().to_vec(),
                    data,
                },
            );
        }
        Ok(Self {
            config,
            name: md.get("name").cloned(),
            confidence,
            store: VarStore::from_tensors(map),
        })
    }

    /// A valid in-memory weight file of a seeded random model of `config` (for tests, docs and benches
    /// before trained weights exist). The same seed always gives the same bytes.
    pub fn random(config: &ModelConfig, seed: u64) -> Vec<u8> {
        let store = VarStore::random(seed);
        crate::model::Model::new(config, store.root()).expect("random store never fails");
        let mut meta = HashMap::new();
        meta.insert("name".to_string(), format!("random-seed-{seed}"));
        Self::serialize(config, &store.requested(), meta)
    }

    /// Write tensors plus metadata (`format_version`, `architecture`, `config`, and `extra`) as safetensors.
    pub fn serialize(
        config: &ModelConfig,
        tensors: &BTreeMap<String, Tensor>,
        extra: HashMap<String, String>,
    ) -> Vec<u8> {
        let mut meta = extra;
        meta.insert("format_version".into(), "1".into());
        meta.insert("architecture".into(), "biequiformer".into());
        meta.insert("config".into(), config.to_json());
        ModelWeights::serialize_raw(tensors, meta)
    }

    /// Names of all tensors in a store that were requested, sorted (for tables and tests).
    pub fn tensor_names(store: &VarStore) -> BTreeSet<String> {
        store.requested().keys().cloned().collect()
    }
}

/// Small deterministic PRNG (SplitMix64), used for random models and test data.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

/// Any numeric tensor of a safetensors file, converted to f64 (for golden files and tests).
#[derive(Debug, Clone)]
pub struct AnyTensor {
    /// Shape.
    pub shape: Vec<usize>,
    /// Values (f32, f64, i64 and i32 convert exactly within 2^53).
    pub data: Vec<f64>,
}

/// Every tensor of a safetensors file by name, and the file's metadata (what [`read_any`] returns).
pub type TensorsAndMetadata = (BTreeMap<String, AnyTensor>, HashMap<String, String>);

/// Read every tensor of a safetensors file (F32, F64, I64, I32) as f64, plus its metadata.
pub fn read_any(bytes: &[u8]) -> Result<TensorsAndMetadata, WeightsError> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| WeightsError::Parse(e.to_string()))?;
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| WeightsError::Parse(e.to_string()))?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        let b = view.data();
        let data: Vec<f64> = match view.dtype() {
            Dtype::F32 => b
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            Dtype::F64 => b
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            Dtype::I64 => b
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            Dtype::I32 => b
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            d => {
                return Err(WeightsError::Dtype {
                    name,
                    got: format!("{d:?}"),
                })
            }
        };
        out.insert(
            name,
            AnyTensor {
                shape: view.shape().to_vec(),
                data,
            },
        );
    }
    Ok((out, meta.metadata().clone().unwrap_or_default()))
}

impl ModelWeights {
    /// The tensors of a seeded random model (what [`ModelWeights::random`] writes), for tests that edit
    /// weight files.
    pub fn random_tensors(config: &ModelConfig, seed: u64) -> BTreeMap<String, Tensor> {
        let store = VarStore::random(seed);
        crate::model::Model::new(config, store.root()).expect("random store never fails");
        store.requested()
    }

    /// Write tensors with exactly the given `__metadata__` (no keys added), for tests of bad files.
    pub fn serialize_raw(tensors: &BTreeMap<String, Tensor>, meta: HashMap<String, String>) -> Vec<u8> {
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
            .iter()
            .map(|(k, t)| {
                (
                    k.clone(),
                    t.shape.clone(),
                    t.data.iter().flat_map(|x| x.to_le_bytes()).collect(),
                )
            })
            .collect();
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
            .iter()
            .map(|(k, s, b)| {
                (
                    k.clone(),
                    safetensors::tensor::TensorView::new(Dtype::F32, s.clone(), b).expect("consistent"),
                )
            })
            .collect();
        safetensors::serialize(views, Some(meta)).expect("serialise")
    }
}
