//! Training checkpoints: one safetensors file that other tools can read.
//!
//! Tensors: every model parameter under its own name (`sa1.mlp.0.weight`, ...), and
//! the Adam moments as `adam.m.<name>` / `adam.v.<name>`. Metadata (strings):
//! `format = mechknow-checkpoint`, `version`, `config` (the training config, TOML),
//! `epoch` (completed epochs), `step` (Adam steps taken), `samples_seen`,
//! `best_val_loss`, `val_loss`. Shuffles and dropout masks are pure functions of
//! (seed, epoch, step), so seed + epoch + step are the whole RNG state and resuming
//! is exact.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::config::TrainConfig;
use crate::nn::{parameter_shapes, NamedTensor, Parameters};
use crate::{Error, Result};

pub const FORMAT: &str = "mechknow-checkpoint";
pub const VERSION: u32 = 1;

#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub config: TrainConfig,
    pub params: Parameters,
    /// Adam first and second moments, same order and shapes as `params`; empty in
    /// weights-only files.
    pub adam_m: Vec<Vec<f32>>,
    pub adam_v: Vec<Vec<f32>>,
    pub epoch: usize,
    pub step: u64,
    pub samples_seen: u64,
    pub val_loss: Option<f64>,
    pub best_val_loss: Option<f64>,
    /// Best validation function accuracy so far (files from before it was recorded:
    /// none).
    pub best_val_accuracy: Option<f64>,
}

fn view<'a>(shape: &[usize], data: &'a [f32]) -> Result<TensorView<'a>> {
    TensorView::new(Dtype::F32, shape.to_vec(), bytemuck::cast_slice(data))
        .map_err(|e| Error::Invalid(format!("checkpoint tensor: {e}")))
}

impl Checkpoint {
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut views: Vec<(String, TensorView)> = Vec::new();
        for (i, p) in self.params.tensors.iter().enumerate() {
            views.push((p.name.clone(), view(&p.shape, &p.data)?));
            if let (Some(m), Some(v)) = (self.adam_m.get(i), self.adam_v.get(i)) {
                views.push((format!("adam.m.{}", p.name), view(&p.shape, m)?));
                views.push((format!("adam.v.{}", p.name), view(&p.shape, v)?));
            }
        }
        let opt = |v: Option<f64>| v.map(|x| format!("{x:e}")).unwrap_or_default();
        let metadata: HashMap<String, String> = [
            ("format", FORMAT.to_string()),
            ("version", VERSION.to_string()),
            ("config", self.config.to_toml()),
            ("epoch", self.epoch.to_string()),
            ("step", self.step.to_string()),
            ("samples_seen", self.samples_seen.to_string()),
            ("val_loss", opt(self.val_loss)),
            ("best_val_loss", opt(self.best_val_loss)),
            ("best_val_accuracy", opt(self.best_val_accuracy)),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        safetensors::serialize(views, Some(metadata))
            .map_err(|e| Error::Invalid(format!("serialising checkpoint: {e}")))
    }

    /// Writes atomically: an interrupted save leaves the previous file intact.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::io::atomic::write_bytes(path, &self.to_bytes()?)
    }

    /// Parses and checks a checkpoint; `origin` names it in errors. The parameter
    /// list must match `expected` (names and shapes in order) when given.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Checkpoint> {
        let bad = |m: String| Error::Invalid(format!("{origin}: {m}"));
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| bad(format!("not a safetensors checkpoint ({e})")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |k: &str| {
            meta.get(k)
                .ok_or_else(|| bad(format!("metadata key '{k}' is missing")))
        };
        if get("format")? != FORMAT {
            return Err(bad(format!(
                "metadata format is '{}', expected '{FORMAT}'",
                get("format")?
            )));
        }
        let version: u32 = get("version")?
            .parse()
            .map_err(|_| bad("metadata 'version' is not a number".into()))?;
        if version != VERSION {
            return Err(bad(format!(
                "checkpoint version {version}, this build reads version {VERSION}"
            )));
        }
        let config =
            TrainConfig::from_toml_str(get("config")?, &format!("{origin} (config)"), &[])?;
        let number = |k: &str| -> Result<u64> {
            get(k)?
                .parse()
                .map_err(|_| bad(format!("metadata '{k}' is not a number")))
        };
        let float = |k: &str| -> Result<Option<f64>> {
            let s = get(k)?;
            if s.is_empty() {
                return Ok(None);
            }
            s.parse()
                .map(Some)
                .map_err(|_| bad(format!("metadata '{k}' is not a number")))
        };
        let tensors = SafeTensors::deserialize(bytes)
            .map_err(|e| bad(format!("corrupted tensor data ({e})")))?;
        let read = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let t = tensors
                .tensor(name)
                .map_err(|_| bad(format!("tensor '{name}' is missing")))?;
            if t.dtype() != Dtype::F32 {
                return Err(bad(format!(
                    "tensor '{name}' is {:?}, expected F32",
                    t.dtype()
                )));
            }
            if t.shape() != shape {
                return Err(bad(format!(
                    "tensor '{name}' has shape {:?}, this architecture needs {:?}",
                    t.shape(),
                    shape
                )));
            }
            let data: Vec<f32> = t
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            if let Some(i) = data.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!(
                    "tensor '{name}' has a non-finite value at {i}"
                )));
            }
            Ok(data)
        };
        let expected = parameter_shapes(&config.model);
        let mut params = Vec::with_capacity(expected.len());
        let mut adam_m = Vec::new();
        let mut adam_v = Vec::new();
        let has_adam = tensors.names().iter().any(|n| n.starts_with("adam."));
        for (name, shape) in &expected {
            params.push(NamedTensor {
                name: name.clone(),
                shape: shape.clone(),
                data: read(name, shape)?,
            });
            if has_adam {
                adam_m.push(read(&format!("adam.m.{name}"), shape)?);
                adam_v.push(read(&format!("adam.v.{name}"), shape)?);
            }
        }
        let known = expected.len() * if has_adam { 3 } else { 1 };
        if tensors.len() != known {
            let extra = tensors
                .names()
                .into_iter()
                .find(|n| {
                    let base = n
                        .strip_prefix("adam.m.")
                        .or_else(|| n.strip_prefix("adam.v."))
                        .unwrap_or(n);
                    !expected.iter().any(|(e, _)| e == base)
                })
                .unwrap_or("?")
                .to_string();
            return Err(bad(format!(
                "tensor '{extra}' does not belong to this architecture (another model?)"
            )));
        }
        Ok(Checkpoint {
            config,
            params: Parameters { tensors: params },
            adam_m,
            adam_v,
            epoch: number("epoch")? as usize,
            step: number("step")?,
            samples_seen: number("samples_seen")?,
            val_loss: float("val_loss")?,
            best_val_loss: float("best_val_loss")?,
            best_val_accuracy: if meta.contains_key("best_val_accuracy") {
                float("best_val_accuracy")?
            } else {
                None
            },
        })
    }

    pub fn load(path: &Path) -> Result<Checkpoint> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }
}
