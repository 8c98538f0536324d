//! Fine-tuning starts (`gpu-train --init-from CKPT`): a new run whose weights come
//! from a trained checkpoint, with fresh Adam moments, step 0 and a fresh learning
//! rate schedule (unlike `--resume`, which continues a run exactly).
//!
//! The network must be the checkpoint's, tensor for tensor, except the logits layer
//! (the last function-head layer), which may have more rows when the vocabulary
//! adds classes: old rows are copied, new rows are drawn as the seeded
//! initialisation of the new config draws them (Xavier uniform weights, zero bias).
//! A new `model.input_scale` rescales the weights that read coordinates, and a
//! `model.radial_feature` that the parent lacks gets zero weights in the two layers
//! that read point features, so the fine-tuned network starts as its parent's
//! function.

use std::path::Path;

use super::checkpoint::{Checkpoint, Parent};
use crate::nn::params::layer_specs;
use crate::nn::{ModelConfig, Parameters};
use crate::vocab::Vocabulary;
use crate::{Error, Result};

/// A checkpoint read for `--init-from`, with its provenance.
pub struct InitFrom {
    pub checkpoint: Checkpoint,
    pub parent: Parent,
}

impl InitFrom {
    /// Reads `path` and hashes its bytes.
    pub fn load(path: &Path) -> Result<InitFrom> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let checkpoint = Checkpoint::from_bytes(&bytes, &path.display().to_string())?;
        Ok(InitFrom {
            checkpoint,
            parent: Parent {
                path: path.display().to_string(),
                sha256: crate::data::shard::sha256_hex(&bytes),
            },
        })
    }
}

/// The name prefix of the logits layer (the last function-head layer).
pub fn logits_layer(model: &ModelConfig) -> String {
    layer_specs(model)
        .into_iter()
        .rfind(|l| l.name.starts_with("head."))
        .map(|l| l.name)
        .unwrap_or_default()
}

/// Parameters for `model` (seed `seed`) from `ckpt`: every tensor copied, the
/// logits layer widened when `model` has more classes, the coordinate columns
/// rescaled when `model` has another `input_scale` (the same function either way). Errors name the first
/// tensor whose shape differs, with both shapes. `origin` names the checkpoint.
pub fn init_parameters(
    model: &ModelConfig,
    seed: u64,
    ckpt: &Checkpoint,
    origin: &str,
) -> Result<Parameters> {
    let mut params = Parameters::init(model, seed);
    let logits = logits_layer(model);
    let growable = [format!("{logits}.weight"), format!("{logits}.bias")];
    let needs = "--init-from needs the same network (only the logits layer may have more rows, for added classes, and the point-feature layers a radial column)";
    let radial_added = model.radial_feature && !ckpt.config.model.radial_feature;
    let feature_layers = ["sa1.mlp.0.weight", "fp1.mlp.0.weight"];
    if params.tensors.len() != ckpt.params.tensors.len() {
        return Err(Error::Invalid(format!(
            "{origin}: the checkpoint's network has {} parameter tensors, the config's {}; {needs}",
            ckpt.params.tensors.len(),
            params.tensors.len()
        )));
    }
    for (new, old) in params.tensors.iter_mut().zip(&ckpt.params.tensors) {
        if new.name != old.name {
            return Err(Error::Invalid(format!(
                "{origin}: tensor '{}' of the checkpoint is '{}' in the config's network; {needs}",
                old.name, new.name
            )));
        }
        if new.shape == old.shape {
            new.data.clone_from(&old.data);
            continue;
        }
        // Rows are the leading dimension (`[C_out, C_in]` weights, `[C_out]` biases).
        let widened = growable.contains(&new.name)
            && new.shape.len() == old.shape.len()
            && new.shape[1..] == old.shape[1..]
            && new.shape[0] > old.shape[0];
        // The radial feature is the last input column of both layers that read
        // point features; zero weights there leave the parent's function.
        let radial_column = radial_added
            && feature_layers.contains(&new.name.as_str())
            && new.shape.len() == 2
            && old.shape.len() == 2
            && new.shape[0] == old.shape[0]
            && new.shape[1] == old.shape[1] + 1;
        if radial_column {
            let (cin_new, cin_old) = (new.shape[1], old.shape[1]);
            for (row, old_row) in new
                .data
                .chunks_exact_mut(cin_new)
                .zip(old.data.chunks_exact(cin_old))
            {
                row[..cin_old].copy_from_slice(old_row);
                row[cin_old] = 0.0;
            }
            continue;
        }
        if !widened {
            return Err(Error::Invalid(format!(
                "{origin}: tensor '{}' has shape {:?} in the checkpoint but {:?} in the config's network; {needs}",
                new.name, old.shape, new.shape
            )));
        }
        new.data[..old.data.len()].copy_from_slice(&old.data);
    }
    rescale_coordinate_weights(
        &mut params,
        model,
        ckpt.config.model.input_scale / model.input_scale,
    );
    Ok(params)
}

/// The weight columns that read input coordinates, as (tensor name, first
/// column): the grouped `[xyz, features]` of SA1-SA3 and FP1's `[xyz, point
/// features]` skip.
pub fn coordinate_columns(model: &ModelConfig) -> [(String, usize); 4] {
    let w = model.widths();
    [
        ("sa1.mlp.0.weight".into(), 0),
        ("sa2.mlp.0.weight".into(), 0),
        ("sa3.mlp.0.weight".into(), 0),
        ("fp1.mlp.0.weight".into(), w.fp2),
    ]
}

/// Multiplies the three coordinate columns of every [`coordinate_columns`] layer
/// by `factor` (the parent's `input_scale` over the new one), so that a network
/// fine-tuned at another input scale starts as the same function: its inputs are
/// `1 / factor` times the parent's. The radii need nothing, being metres in both.
fn rescale_coordinate_weights(params: &mut Parameters, model: &ModelConfig, factor: f32) {
    if factor == 1.0 {
        return;
    }
    for (name, first) in coordinate_columns(model) {
        let Some(t) = params.tensors.iter_mut().find(|t| t.name == name) else {
            continue;
        };
        let cin = t.shape[1];
        for row in t.data.chunks_exact_mut(cin) {
            row[first..first + 3].iter_mut().for_each(|v| *v *= factor);
        }
    }
}

/// Checks a fine-tuning start before any GPU work: the data's vocabulary keeps the
/// checkpoint's classes, and the config's network fits the checkpoint.
pub fn check_init(
    model: &ModelConfig,
    seed: u64,
    vocabulary: &Vocabulary,
    from: &InitFrom,
) -> Result<Parameters> {
    let origin = &from.parent.path;
    let old = from.checkpoint.vocabulary();
    vocabulary.check_extends(
        &old,
        &format!("--init-from {origin}: the training data's vocabulary"),
    )?;
    init_parameters(model, seed, &from.checkpoint, origin)
}

/// Whether `model` differs from the checkpoint's beyond its classes (sample counts,
/// radii, dropout, centring, scale, the radial feature), worth a note.
pub fn differs_beyond_classes(model: &ModelConfig, from: &InitFrom) -> bool {
    let mut same = model.clone();
    same.classes = from.checkpoint.config.model.classes;
    same != from.checkpoint.config.model
}
