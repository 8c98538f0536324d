//! The network's parameters: stable names in a fixed order, seeded
//! initialisation, host copies and safetensors (de)serialisation.
//!
//! Layout: every layer is `Y = act(W X + b)` on channel-major features, so a
//! weight is `[C_out, C_in]` row-major (`W[o * C_in + i]`, the layout of
//! `ops::mlp::linear_forward`, PyTorch's `Conv1d`/`Linear` without the kernel
//! dimension) and a bias is `[C_out]`.
//!
//! Initialisation (seeded, `Pcg64Mcg`): layers followed by a ReLU get He /
//! Kaiming uniform weights, `U(-sqrt(6 / C_in), sqrt(6 / C_in))`; the two
//! output layers (function logits, poses) get Xavier / Glorot uniform,
//! `U(-sqrt(6 / (C_in + C_out)), +...)`; every bias is 0. Tensors are drawn in
//! parameter order from one generator, so a seed fixes every value.

use std::collections::HashMap;

use rand::{RngExt, SeedableRng};

use super::config::ModelConfig;
use crate::error::{Error, Result};

/// How a layer's weights are initialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Init {
    /// He / Kaiming uniform (layer followed by ReLU).
    HeUniform,
    /// Xavier / Glorot uniform (linear output layer).
    XavierUniform,
}

/// One `act(W X + b)` layer of the network.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerSpec {
    /// Name prefix, e.g. `sa1.mlp.0`; parameters are `{prefix}.weight` / `{prefix}.bias`.
    pub name: String,
    pub cin: usize,
    pub cout: usize,
    pub relu: bool,
    pub init: Init,
}

/// Layers of one stage (names `{stage}.{kind}.{i}`) from `cin` through `widths`.
fn stage(
    out: &mut Vec<LayerSpec>,
    prefix: &str,
    mut cin: usize,
    widths: &[usize],
    last_linear: bool,
) {
    for (i, &cout) in widths.iter().enumerate() {
        let linear = last_linear && i + 1 == widths.len();
        out.push(LayerSpec {
            name: format!("{prefix}.{i}"),
            cin,
            cout,
            relu: !linear,
            init: if linear {
                Init::XavierUniform
            } else {
                Init::HeUniform
            },
        });
        cin = cout;
    }
}

/// Every layer in parameter order: sa1, sa2, sa3, fp3, fp2, fp1, head, pose.
pub fn layer_specs(config: &ModelConfig) -> Vec<LayerSpec> {
    let w = config.widths();
    let mut out = Vec::new();
    let features = config.point_features();
    stage(&mut out, "sa1.mlp", 3 + features, &config.sa1.mlp, false);
    stage(&mut out, "sa2.mlp", 3 + w.sa1, &config.sa2.mlp, false);
    stage(&mut out, "sa3.mlp", 3 + w.sa2, &config.sa3.mlp, false);
    stage(&mut out, "fp3.mlp", w.sa3 + w.sa2, &config.fp3, false);
    stage(&mut out, "fp2.mlp", w.fp3 + w.sa1, &config.fp2, false);
    // FP1's skip features are [xyz, point features].
    stage(
        &mut out,
        "fp1.mlp",
        w.fp2 + 3 + features,
        &config.fp1,
        false,
    );
    stage(
        &mut out,
        "head.conv",
        w.fp1,
        &[config.head_hidden, config.classes],
        true,
    );
    let mut pose = config.pose_hidden.clone();
    pose.push(config.pose_outputs());
    stage(&mut out, "pose.fc", w.sa3, &pose, true);
    out
}

/// A named host tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Names and shapes of every parameter in order: weight then bias per layer.
pub fn parameter_shapes(config: &ModelConfig) -> Vec<(String, Vec<usize>)> {
    layer_specs(config)
        .iter()
        .flat_map(|l| {
            [
                (format!("{}.weight", l.name), vec![l.cout, l.cin]),
                (format!("{}.bias", l.name), vec![l.cout]),
            ]
        })
        .collect()
}

/// Host copy of all parameters, in [`parameter_shapes`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameters {
    pub tensors: Vec<NamedTensor>,
}

impl Parameters {
    /// Seeded initialisation (see the module docs).
    pub fn init(config: &ModelConfig, seed: u64) -> Parameters {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut tensors = Vec::new();
        for l in layer_specs(config) {
            let bound = match l.init {
                Init::HeUniform => (6.0 / l.cin as f64).sqrt(),
                Init::XavierUniform => (6.0 / (l.cin + l.cout) as f64).sqrt(),
            } as f32;
            let weight = (0..l.cout * l.cin)
                .map(|_| rng.random_range(-bound..bound))
                .collect();
            tensors.push(NamedTensor {
                name: format!("{}.weight", l.name),
                shape: vec![l.cout, l.cin],
                data: weight,
            });
            tensors.push(NamedTensor {
                name: format!("{}.bias", l.name),
                shape: vec![l.cout],
                data: vec![0.0; l.cout],
            });
        }
        Parameters { tensors }
    }

    /// Checks names, order, shapes and finiteness against `config`.
    pub fn check(&self, config: &ModelConfig) -> Result<()> {
        let expected = parameter_shapes(config);
        if self.tensors.len() != expected.len() {
            return Err(Error::Invalid(format!(
                "parameters: {} tensors, the architecture has {}",
                self.tensors.len(),
                expected.len()
            )));
        }
        for (t, (name, shape)) in self.tensors.iter().zip(&expected) {
            if &t.name != name || &t.shape != shape {
                return Err(Error::Invalid(format!(
                    "parameters: found '{}' {:?} where the architecture has '{name}' {shape:?}",
                    t.name, t.shape
                )));
            }
            check_tensor(t)?;
        }
        Ok(())
    }

    pub fn count(&self) -> usize {
        self.tensors.iter().map(|t| t.data.len()).sum()
    }

    /// safetensors bytes (f32, little-endian) with string `metadata`.
    pub fn to_safetensors_bytes(&self, metadata: &HashMap<String, String>) -> Result<Vec<u8>> {
        tensors_to_safetensors(&self.tensors, metadata)
    }

    /// Reads parameters for `config`: every expected tensor must be present
    /// with its shape, f32 and finite; a tensor the architecture does not have
    /// is an error too (a checkpoint of another architecture).
    pub fn from_safetensors_bytes(bytes: &[u8], config: &ModelConfig) -> Result<Parameters> {
        let (mut found, _) = tensors_from_safetensors(bytes)?;
        let expected = parameter_shapes(config);
        let mut tensors = Vec::with_capacity(expected.len());
        for (name, shape) in &expected {
            let Some(pos) = found.iter().position(|t| &t.name == name) else {
                return Err(Error::Invalid(format!(
                    "checkpoint: tensor '{name}' {shape:?} is missing (a checkpoint of another architecture?)"
                )));
            };
            let t = found.swap_remove(pos);
            if &t.shape != shape {
                return Err(Error::Invalid(format!(
                    "checkpoint: tensor '{name}' has shape {:?}, the architecture needs {shape:?} (a checkpoint of another architecture?)",
                    t.shape
                )));
            }
            tensors.push(t);
        }
        if let Some(extra) = found.iter().map(|t| &t.name).min() {
            return Err(Error::Invalid(format!(
                "checkpoint: tensor '{extra}' is not a parameter of this architecture"
            )));
        }
        Ok(Parameters { tensors })
    }
}

fn check_tensor(t: &NamedTensor) -> Result<()> {
    if t.data.len() != t.shape.iter().product::<usize>() {
        return Err(Error::Invalid(format!(
            "tensor '{}': {} values for shape {:?}",
            t.name,
            t.data.len(),
            t.shape
        )));
    }
    if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
        return Err(Error::Invalid(format!(
            "tensor '{}': element {i} is {} (not finite)",
            t.name, t.data[i]
        )));
    }
    Ok(())
}

/// Any list of named f32 tensors as safetensors bytes (checkpoints use it for Adam moments too).
pub fn tensors_to_safetensors(
    tensors: &[NamedTensor],
    metadata: &HashMap<String, String>,
) -> Result<Vec<u8>> {
    let views = tensors
        .iter()
        .map(|t| {
            check_tensor(t)?;
            let view = safetensors::tensor::TensorView::new(
                safetensors::Dtype::F32,
                t.shape.clone(),
                bytemuck::cast_slice(&t.data),
            )
            .map_err(|e| Error::Invalid(format!("tensor '{}': {e}", t.name)))?;
            Ok((t.name.clone(), view))
        })
        .collect::<Result<Vec<_>>>()?;
    let metadata = (!metadata.is_empty()).then(|| metadata.clone());
    safetensors::serialize(views, metadata)
        .map_err(|e| Error::Invalid(format!("writing safetensors: {e}")))
}

/// All tensors of safetensors bytes (sorted by name) and the metadata; each
/// must be f32 with finite values.
pub fn tensors_from_safetensors(
    bytes: &[u8],
) -> Result<(Vec<NamedTensor>, HashMap<String, String>)> {
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| Error::Invalid(format!("not a valid safetensors file: {e}")))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| Error::Invalid(format!("not a valid safetensors file: {e}")))?;
    let mut names: Vec<String> = st.names().into_iter().map(String::from).collect();
    names.sort();
    let mut out = Vec::with_capacity(names.len());
    for name in names {
        let view = st
            .tensor(&name)
            .map_err(|e| Error::Invalid(format!("tensor '{name}': {e}")))?;
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(Error::Invalid(format!(
                "tensor '{name}' is {:?}, expected F32",
                view.dtype()
            )));
        }
        let t = NamedTensor {
            name: name.clone(),
            shape: view.shape().to_vec(),
            data: bytemuck::pod_collect_to_vec(view.data()),
        };
        check_tensor(&t)?;
        out.push(t);
    }
    Ok((out, header.metadata().clone().unwrap_or_default()))
}

/// Markdown table of every parameter's name and shape, with the total.
pub fn parameter_table(config: &ModelConfig) -> String {
    let mut out = String::from("| parameter | shape | values |\n|---|---|---:|\n");
    let mut total = 0;
    for (name, shape) in parameter_shapes(config) {
        let n: usize = shape.iter().product();
        total += n;
        let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
        out += &format!("| `{name}` | [{}] | {n} |\n", dims.join(", "));
    }
    out += &format!("| total | | {total} |\n");
    out
}
