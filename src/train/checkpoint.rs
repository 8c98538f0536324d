//! Training checkpoints: one safetensors file that other tools can read.
//!
//! Tensors: every model parameter under its own name (`sa1.mlp.0.weight`, ...), and
//! the Adam moments as `adam.m.<name>` / `adam.v.<name>`. Metadata (strings):
//! `format = mechknow-checkpoint`, `version`, `config` (the training config, TOML),
//! `epoch` (completed epochs), `step` (Adam steps taken), `samples_seen`,
//! `best_val_loss`, `val_loss`, and `dataset` (the identity of the training data,
//! `data::shard::dataset_identity`; absent in older files and weights-only ones),
//! `vocabulary` (JSON, `vocab::Vocabulary`; absent in older files, which have the
//! default), and for a run started with `--init-from`, `parent` (the path of the
//! checkpoint it started from, as given) and `parent_sha256` (of that file).
//! Shuffles and dropout masks are pure functions of (seed, epoch, step), so seed +
//! epoch + step are the whole RNG state and resuming is exact. The same checkpoint
//! always gives the same bytes (metadata keys sorted).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::config::TrainConfig;
use crate::nn::{parameter_shapes, NamedTensor, Parameters};
use crate::vocab::Vocabulary;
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
    /// Identity of the dataset it was trained on (`data::shard::dataset_identity`);
    /// `None` in files from before it was recorded.
    pub dataset: Option<String>,
    /// The checkpoint a fine-tuning run started from (`--init-from`); `None` for
    /// runs from a seeded initialisation.
    pub parent: Option<Parent>,
    /// The function classes and categories of the training data; `None` in files
    /// from before it was recorded (the default vocabulary, see [`Self::vocabulary`]).
    pub vocabulary: Option<Vocabulary>,
}

/// Where a fine-tuned network's initial weights came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Parent {
    /// The path as given to `--init-from`.
    pub path: String,
    /// SHA-256 of that file, lowercase hex.
    pub sha256: String,
}

impl std::fmt::Display for Parent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} (sha256 {})", self.path, self.sha256)
    }
}

fn view<'a>(shape: &[usize], data: &'a [f32]) -> Result<TensorView<'a>> {
    TensorView::new(Dtype::F32, shape.to_vec(), bytemuck::cast_slice(data))
        .map_err(|e| Error::checkpoint("checkpoint tensor", e.to_string()))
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
        let mut metadata: HashMap<String, String> = [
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
        if let Some(id) = &self.dataset {
            metadata.insert("dataset".into(), id.clone());
        }
        if let Some(p) = &self.parent {
            metadata.insert("parent".into(), p.path.clone());
            metadata.insert("parent_sha256".into(), p.sha256.clone());
        }
        if let Some(v) = &self.vocabulary {
            metadata.insert("vocabulary".into(), v.to_json());
        }
        let bytes = safetensors::serialize(views, Some(metadata))
            .map_err(|e| Error::checkpoint("serialising checkpoint", e.to_string()))?;
        sort_header(bytes)
    }

    /// Writes atomically: an interrupted save leaves the previous file intact.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::io::atomic::write_bytes(path, &self.to_bytes()?)
    }

    /// Parses and checks a checkpoint; `origin` names it in errors. The parameter
    /// list must match `expected` (names and shapes in order) when given.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Checkpoint> {
        let bad = |m: String| Error::checkpoint(origin, m);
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
        let ckpt = Checkpoint {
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
            dataset: meta.get("dataset").filter(|d| !d.is_empty()).cloned(),
            parent: match (meta.get("parent"), meta.get("parent_sha256")) {
                (Some(path), Some(sha256)) => Some(Parent {
                    path: path.clone(),
                    sha256: sha256.clone(),
                }),
                (None, None) => None,
                _ => {
                    return Err(bad(
                        "metadata has only one of 'parent' and 'parent_sha256'".into()
                    ))
                }
            },
            vocabulary: meta
                .get("vocabulary")
                .map(|v| Vocabulary::from_json(v, &format!("{origin} (vocabulary)")))
                .transpose()?,
        };
        if let Some(v) = &ckpt.vocabulary {
            if v.classes() != ckpt.config.model.classes {
                return Err(bad(format!(
                    "the vocabulary has {} classes but the model {} (model.classes)",
                    v.classes(),
                    ckpt.config.model.classes
                )));
            }
        }
        Ok(ckpt)
    }

    /// The vocabulary it was trained with: the recorded one, or the default (with a
    /// warning, once) for files from before it was recorded.
    pub fn vocabulary(&self) -> Vocabulary {
        crate::vocab::or_default(self.vocabulary.clone(), "a checkpoint")
    }

    /// Loads and checks a checkpoint; every error names `path`.
    pub fn load(path: &Path) -> Result<Checkpoint> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }
}

/// Re-emits a safetensors file's header with its keys sorted. `safetensors::serialize`
/// (0.8) writes the metadata in the iteration order of a `HashMap`, which changes from
/// map to map, so two saves of one checkpoint would differ in their header bytes. The
/// tensor layout (order, offsets, alignment padding to 8 bytes) stays the crate's.
fn sort_header(bytes: Vec<u8>) -> Result<Vec<u8>> {
    let bad = |m: String| Error::checkpoint("serialising checkpoint", m);
    let len = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize)
        .ok_or_else(|| bad("no header".into()))?;
    let body = bytes
        .get(8..8 + len)
        .ok_or_else(|| bad("header length past the end".into()))?;
    let mut header: BTreeMap<String, serde_json::Value> =
        serde_json::from_slice(body).map_err(|e| bad(e.to_string()))?;
    if let Some(meta) = header.get_mut("__metadata__") {
        // Explicitly sorted, whichever map type serde_json was built with.
        let sorted: BTreeMap<String, String> =
            serde_json::from_value(meta.take()).map_err(|e| bad(e.to_string()))?;
        *meta = serde_json::to_value(sorted).map_err(|e| bad(e.to_string()))?;
    }
    let mut text = serde_json::to_vec(&header).map_err(|e| bad(e.to_string()))?;
    text.resize(text.len().div_ceil(8) * 8, b' ');
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - len);
    out.extend((text.len() as u64).to_le_bytes());
    out.extend(text);
    out.extend_from_slice(&bytes[8 + len..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_checkpoint() -> Checkpoint {
        let config = TrainConfig::from_toml_str("model = \"tiny\"", "test", &[]).unwrap();
        let tensors: Vec<NamedTensor> = parameter_shapes(&config.model)
            .into_iter()
            .enumerate()
            .map(|(i, (name, shape))| NamedTensor {
                data: (0..shape.iter().product::<usize>())
                    .map(|k| (i * 31 + k) as f32 * 1e-3)
                    .collect(),
                name,
                shape,
            })
            .collect();
        let moments: Vec<Vec<f32>> = tensors.iter().map(|t| vec![0.5; t.data.len()]).collect();
        Checkpoint {
            config,
            params: Parameters { tensors },
            adam_m: moments.clone(),
            adam_v: moments,
            epoch: 3,
            step: 12,
            samples_seen: 96,
            val_loss: Some(1.25),
            best_val_loss: Some(1.0),
            best_val_accuracy: Some(0.5),
            dataset: Some("ab".repeat(32)),
            parent: Some(Parent {
                path: "runs/old/checkpoint-best.safetensors".into(),
                sha256: "cd".repeat(32),
            }),
            vocabulary: Some(Vocabulary::default()),
        }
    }

    #[test]
    fn saves_of_one_checkpoint_are_byte_identical() {
        let ckpt = tiny_checkpoint();
        let first = ckpt.to_bytes().unwrap();
        // Each serialisation builds a new HashMap with its own random order.
        for _ in 0..8 {
            assert!(ckpt.to_bytes().unwrap() == first, "checkpoint bytes differ");
        }
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        ckpt.save(&a).unwrap();
        ckpt.save(&b).unwrap();
        assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap());
        // Still a safetensors file that round-trips, dataset identity included.
        let back = Checkpoint::from_bytes(&first, "test").unwrap();
        assert_eq!(back, ckpt);
        let (n, _) = SafeTensors::read_metadata(&first).unwrap();
        assert_eq!(n % 8, 0);
    }

    /// A config doctored past the limits is refused by the loader, naming the file,
    /// before anything is sized from it.
    #[test]
    fn errors_are_typed_by_what_was_read() {
        let bytes = tiny_checkpoint().to_bytes().unwrap();
        let e = Checkpoint::from_bytes(&bytes[..bytes.len() / 2], "cut.safetensors").err();
        assert!(
            matches!(&e, Some(Error::Checkpoint { origin, .. }) if origin == "cut.safetensors"),
            "{e:?}"
        );
        let e = TrainConfig::from_toml_str("epochs = [", "bad.toml", &[]).err();
        assert!(
            matches!(&e, Some(Error::Config { origin, .. }) if origin == "bad.toml"),
            "{e:?}"
        );
        let missing = tempfile::tempdir().unwrap().path().join("nothing");
        let e = crate::data::shard::dataset_identity(&missing).err();
        assert!(
            matches!(&e, Some(Error::Dataset { message, .. }) if message.contains("no such dataset")),
            "{e:?}"
        );
    }

    #[test]
    fn doctored_sizes_are_refused_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("doctored.safetensors");
        for (key, doctor) in [
            (
                "num_points",
                &(|c: &mut TrainConfig| c.model.num_points = 1 << 62) as &dyn Fn(&mut TrainConfig),
            ),
            ("sa1.nsample", &|c: &mut TrainConfig| {
                c.model.sa1.nsample = 1 << 40
            }),
            ("sa2.nsample", &|c: &mut TrainConfig| {
                c.model.sa2.nsample = 100_000
            }),
        ] {
            let mut ckpt = tiny_checkpoint();
            doctor(&mut ckpt.config);
            ckpt.save(&path).unwrap();
            let e = Checkpoint::load(&path).unwrap_err().to_string();
            assert!(e.contains("doctored.safetensors") && e.contains(key), "{e}");
        }
    }

    #[test]
    fn files_without_a_dataset_identity_load() {
        let mut ckpt = tiny_checkpoint();
        ckpt.dataset = None;
        let bytes = ckpt.to_bytes().unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        assert!(!header.metadata().as_ref().unwrap().contains_key("dataset"));
        assert_eq!(Checkpoint::from_bytes(&bytes, "old").unwrap().dataset, None);
    }
}
