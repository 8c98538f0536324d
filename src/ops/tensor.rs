//! Channel-block copies between channel-major tensors `[B, C, N]`: the concat
//! `[interpolated, skip]` of the FP layers and the slicing of its gradient.

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    run: u32,
    src_c: u32,
    src_off: u32,
    dst_c: u32,
    dst_off: u32,
    _pad: [u32; 2],
}

const WG: u32 = 64;

/// How a channel block is moved (bit-identical results).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CopyVariant {
    /// One dispatch, one invocation per element.
    Kernel,
    /// One buffer-to-buffer copy per batch (a single one when the blocks are
    /// contiguous). The default: 12x faster than `Kernel` on lavapipe (a memcpy
    /// each), and copy engines do the same on GPUs.
    Copies,
}

/// Checks shapes and ranges; returns `(B, Cs, Cd, N)`.
pub fn validate(
    op: &'static str,
    src: &Tensor,
    src_offset: usize,
    dst: &Tensor,
    dst_offset: usize,
    count: usize,
) -> Result<(usize, usize, usize, usize)> {
    if src.shape.len() != 3 || dst.shape.len() != 3 {
        return Err(shape_error(
            op,
            format!(
                "src {:?} and dst {:?} must both be [B, C, N]",
                src.shape, dst.shape
            ),
        ));
    }
    let (b, cs, n) = (src.shape[0], src.shape[1], src.shape[2]);
    let cd = dst.shape[1];
    if dst.shape[0] != b || dst.shape[2] != n {
        return Err(shape_error(
            op,
            format!(
                "src {:?} and dst {:?} differ in B or N",
                src.shape, dst.shape
            ),
        ));
    }
    if src.dtype != dst.dtype {
        return Err(shape_error(
            op,
            format!("src is {:?}, dst is {:?}", src.dtype, dst.dtype),
        ));
    }
    if src_offset + count > cs {
        return Err(shape_error(
            op,
            format!(
                "src channels {src_offset}..{} out of range for '{}' with {cs} channels",
                src_offset + count,
                src.name
            ),
        ));
    }
    if dst_offset + count > cd {
        return Err(shape_error(
            op,
            format!(
                "dst channels {dst_offset}..{} out of range for '{}' with {cd} channels",
                dst_offset + count,
                dst.name
            ),
        ));
    }
    if std::sync::Arc::ptr_eq(&src.buffer, &dst.buffer) {
        return Err(shape_error(
            op,
            format!("src and dst are the same buffer ('{}')", src.name),
        ));
    }
    Ok((b, cs, cd, n))
}

/// Records `dst[b, dst_offset + c, :] = src[b, src_offset + c, :]` for `c < count`
/// (f32 or u32, bit-exact). `src` and `dst` must be different buffers.
pub fn copy_channels(
    stream: &mut Stream,
    src: &Tensor,
    src_offset: usize,
    dst: &Tensor,
    dst_offset: usize,
    count: usize,
) -> Result<()> {
    copy_channels_with(
        stream,
        src,
        src_offset,
        dst,
        dst_offset,
        count,
        CopyVariant::Copies,
    )
}

pub fn copy_channels_with(
    stream: &mut Stream,
    src: &Tensor,
    src_offset: usize,
    dst: &Tensor,
    dst_offset: usize,
    count: usize,
    variant: CopyVariant,
) -> Result<()> {
    const OP: &str = "copy_channels";
    let (b, cs, cd, n) = validate(OP, src, src_offset, dst, dst_offset, count)?;
    let run = count * n;
    if run == 0 || b == 0 {
        return Ok(());
    }
    match variant {
        CopyVariant::Copies => {
            if (b == 1 || (count == cs && count == cd)) && src_offset == 0 && dst_offset == 0 {
                return stream.copy(src, 0, dst, 0, b * run);
            }
            for bi in 0..b {
                stream.copy(
                    src,
                    (bi * cs + src_offset) * n,
                    dst,
                    (bi * cd + dst_offset) * n,
                    run,
                )?;
            }
            Ok(())
        }
        CopyVariant::Kernel => {
            let mut groups = grid_1d(run, WG);
            groups[2] = b as u32;
            let params = Params {
                n: n as u32,
                run: run as u32,
                src_c: cs as u32,
                src_off: src_offset as u32,
                dst_c: cd as u32,
                dst_off: dst_offset as u32,
                _pad: [0; 2],
            };
            let pipeline = stream
                .gpu()
                .pipeline(&shaders::TENSOR, "copy_channels", &[])?;
            stream.dispatch(
                OP,
                pipeline,
                bytemuck::bytes_of(&params),
                &[(1, src), (2, dst)],
                groups,
            )
        }
    }
}

pub mod cpu {
    /// CPU twin of `copy_channels` on host slices `[B, Cs, N]` -> `[B, Cd, N]`.
    #[allow(clippy::too_many_arguments)]
    pub fn copy_channels<T: Copy>(
        src: &[T],
        cs: usize,
        src_offset: usize,
        dst: &mut [T],
        cd: usize,
        dst_offset: usize,
        count: usize,
        batch: usize,
        n: usize,
    ) {
        assert_eq!(src.len(), batch * cs * n);
        assert_eq!(dst.len(), batch * cd * n);
        for b in 0..batch {
            let s = (b * cs + src_offset) * n;
            let d = (b * cd + dst_offset) * n;
            dst[d..d + count * n].copy_from_slice(&src[s..s + count * n]);
        }
    }
}
