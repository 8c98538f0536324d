//! Elementwise kernels of the network: `acc += x` (the sums of the backward
//! pass, a feature used by two branches, and of micro-batch gradients) and
//! the ReLU mask `dz = dy * (y > 0)`.

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, DType, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    len: u32,
    _pad: [u32; 3],
}

/// Records `acc[i] += x[i]` (same shape, f32, different buffers).
pub fn add_assign(stream: &mut Stream, acc: &Tensor, x: &Tensor) -> Result<()> {
    const OP: &str = "add_assign";
    x.expect(OP, &acc.shape, DType::F32)?;
    if acc.dtype != DType::F32 {
        return Err(shape_error(OP, format!("'{}' must be f32", acc.name)));
    }
    if std::sync::Arc::ptr_eq(&acc.buffer, &x.buffer) {
        return Err(shape_error(
            OP,
            format!("'{}' is added to itself", acc.name),
        ));
    }
    if acc.len() > u32::MAX as usize {
        return Err(shape_error(OP, format!("{:?} is too large", acc.shape)));
    }
    if acc.is_empty() {
        return Ok(());
    }
    let (entry, bindings, invocations) = if acc.len().is_multiple_of(4) {
        ("add_assign_vec4", [(3, acc), (4, x)], acc.len() / 4)
    } else {
        ("add_assign", [(1, acc), (2, x)], acc.len())
    };
    dispatch(stream, OP, entry, &bindings, invocations)
}

/// One nn.wgsl elementwise kernel over `invocations` lanes.
fn dispatch(
    stream: &mut Stream,
    op: &'static str,
    entry: &str,
    bindings: &[(u32, &Tensor)],
    invocations: usize,
) -> Result<()> {
    let params = Params {
        len: invocations as u32,
        _pad: [0; 3],
    };
    let gpu = stream.gpu();
    stream.dispatch(
        op,
        gpu.pipeline(&shaders::NN, entry, &[])?,
        bytemuck::bytes_of(&params),
        bindings,
        grid_1d(invocations, shaders::NN_WG),
    )
}

/// Records `dz[i] = dy[i]` where `y[i] > 0`, else 0: the gradient through a
/// ReLU with output `y` (same shape, f32), for ops that need dz itself.
pub fn relu_mask(stream: &mut Stream, dy: &Tensor, y: &Tensor) -> Result<Tensor> {
    const OP: &str = "relu_mask";
    if dy.dtype != DType::F32 {
        return Err(shape_error(OP, format!("'{}' must be f32", dy.name)));
    }
    y.expect(OP, &dy.shape, DType::F32)?;
    if dy.len() > u32::MAX as usize {
        return Err(shape_error(OP, format!("{:?} is too large", dy.shape)));
    }
    let gpu = stream.gpu();
    let dz = gpu.output("relu_mask.dz", &dy.shape, DType::F32)?;
    if dy.is_empty() {
        return Ok(dz);
    }
    let (entry, bindings, invocations) = if dy.len().is_multiple_of(4) {
        ("relu_mask_vec4", [(4, dy), (5, y), (3, &dz)], dy.len() / 4)
    } else {
        ("relu_mask", [(2, dy), (6, y), (1, &dz)], dy.len())
    };
    dispatch(stream, OP, entry, &bindings, invocations)?;
    Ok(dz)
}

pub mod cpu {
    /// CPU twin of `add_assign`: one f32 add per element.
    pub fn add_assign(acc: &mut [f32], x: &[f32]) {
        assert_eq!(acc.len(), x.len());
        for (a, &v) in acc.iter_mut().zip(x) {
            *a += v;
        }
    }

    /// CPU twin of `relu_mask`.
    pub fn relu_mask(dy: &[f32], y: &[f32]) -> Vec<f32> {
        assert_eq!(dy.len(), y.len());
        dy.iter()
            .zip(y)
            .map(|(&g, &v)| if v > 0.0 { g } else { 0.0 })
            .collect()
    }
}
