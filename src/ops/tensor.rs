//! Channel-block copies between channel-major tensors `[B, C, N]`, and the
//! column blocks of a weight matrix `[rows, cols]` (a layer whose input is a
//! concatenation runs its parts separately; its gradient is joined back).

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, DType, Stream, Tensor};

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

const WG: u32 = shaders::TENSOR_WG;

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

/// `copy_channels` with the variant given.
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

/// `[rows, cols]` seen as `[rows, cols, 1]`, so that `copy_channels` moves
/// column blocks (the same buffer, no copy).
fn as_channels(t: &Tensor) -> Tensor {
    Tensor {
        shape: vec![t.shape[0], t.shape[1], 1],
        ..t.clone()
    }
}

/// Records the split of `w` `[rows, cols]` at column `at` (0 < at < cols)
/// into `[rows, at]` and `[rows, cols - at]`.
pub fn split_columns(stream: &mut Stream, w: &Tensor, at: usize) -> Result<(Tensor, Tensor)> {
    const OP: &str = "split_columns";
    let [rows, cols] = w.dims::<2>(OP, DType::F32)?;
    if rows == 0 || at == 0 || at >= cols {
        return Err(shape_error(
            OP,
            format!("cannot split '{}' {:?} at column {at}", w.name, w.shape),
        ));
    }
    let gpu = stream.gpu();
    let left = gpu.output(&format!("{}[:, ..{at}]", w.name), &[rows, at], DType::F32)?;
    let right = gpu.output(
        &format!("{}[:, {at}..]", w.name),
        &[rows, cols - at],
        DType::F32,
    )?;
    // One dispatch each; `Copies` would be one copy per row.
    let src = as_channels(w);
    copy_channels_with(
        stream,
        &src,
        0,
        &as_channels(&left),
        0,
        at,
        CopyVariant::Kernel,
    )?;
    let rest = cols - at;
    copy_channels_with(
        stream,
        &src,
        at,
        &as_channels(&right),
        0,
        rest,
        CopyVariant::Kernel,
    )?;
    Ok((left, right))
}

/// Records `[left | right]`: `[rows, a]` and `[rows, b]` -> `[rows, a + b]`.
pub fn join_columns(
    stream: &mut Stream,
    left: &Tensor,
    right: &Tensor,
    name: &str,
) -> Result<Tensor> {
    const OP: &str = "join_columns";
    let [rows, a] = left.dims::<2>(OP, DType::F32)?;
    let [rrows, b] = right.dims::<2>(OP, DType::F32)?;
    if rows != rrows || rows == 0 || a == 0 || b == 0 {
        return Err(shape_error(
            OP,
            format!(
                "'{}' {:?} and '{}' {:?} must be non-empty with the same rows",
                left.name, left.shape, right.name, right.shape
            ),
        ));
    }
    let out = stream.gpu().output(name, &[rows, a + b], DType::F32)?;
    let dst = as_channels(&out);
    copy_channels_with(
        stream,
        &as_channels(left),
        0,
        &dst,
        0,
        a,
        CopyVariant::Kernel,
    )?;
    copy_channels_with(
        stream,
        &as_channels(right),
        0,
        &dst,
        a,
        b,
        CopyVariant::Kernel,
    )?;
    Ok(out)
}

/// CPU twins of the tensor copies.
pub mod cpu {
    /// CPU twin of `split_columns` on a host matrix `[rows, cols]`.
    pub fn split_columns(w: &[f32], rows: usize, at: usize) -> (Vec<f32>, Vec<f32>) {
        assert!(rows > 0 && w.len().is_multiple_of(rows));
        let cols = w.len() / rows;
        assert!(at > 0 && at < cols);
        let mut left = Vec::with_capacity(rows * at);
        let mut right = Vec::with_capacity(rows * (cols - at));
        for row in w.chunks_exact(cols) {
            left.extend_from_slice(&row[..at]);
            right.extend_from_slice(&row[at..]);
        }
        (left, right)
    }

    /// CPU twin of `join_columns`.
    pub fn join_columns(left: &[f32], right: &[f32], rows: usize) -> Vec<f32> {
        let (a, b) = (left.len() / rows, right.len() / rows);
        assert_eq!(left.len(), rows * a);
        assert_eq!(right.len(), rows * b);
        let mut out = Vec::with_capacity(rows * (a + b));
        for r in 0..rows {
            out.extend_from_slice(&left[r * a..(r + 1) * a]);
            out.extend_from_slice(&right[r * b..(r + 1) * b]);
        }
        out
    }

    /// CPU twin of `copy_channels` on host slices `[B, Cs, N]` -> `[B, Cd, N]`:
    /// channels `src_offset..+count` into `dst_offset..+count`; Cs and Cd follow
    /// from the slices' lengths.
    ///
    /// ```
    /// use mechknow::ops::tensor::cpu::copy_channels;
    /// // B = 1, N = 2: source channel 1 of 2 into destination channel 0 of 3.
    /// let src = [1, 2, 3, 4];
    /// let mut dst = [0; 6];
    /// copy_channels(&src, 1, &mut dst, 0, 1, 1, 2);
    /// assert_eq!(dst, [3, 4, 0, 0, 0, 0]);
    /// ```
    pub fn copy_channels<T: Copy>(
        src: &[T],
        src_offset: usize,
        dst: &mut [T],
        dst_offset: usize,
        count: usize,
        batch: usize,
        n: usize,
    ) {
        let rows = batch * n;
        if rows == 0 {
            return;
        }
        assert!(src.len().is_multiple_of(rows) && dst.len().is_multiple_of(rows));
        let (cs, cd) = (src.len() / rows, dst.len() / rows);
        assert!(src_offset + count <= cs && dst_offset + count <= cd);
        for b in 0..batch {
            let s = (b * cs + src_offset) * n;
            let d = (b * cd + dst_offset) * n;
            dst[d..d + count * n].copy_from_slice(&src[s..s + count * n]);
        }
    }
}
