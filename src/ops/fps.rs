//! Farthest point sampling: `[B, N, 3]` -> `[B, npoint]` indices.

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{shaders, AdapterClass, DType, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    batch: u32,
    n: u32,
    npoint: u32,
    _pad: u32,
}

/// `LANE_POINTS` of fps_subgroup.wgsl.
const SUBGROUP_LANE_POINTS: usize = 512;

/// Kernel variants; `mechknow bench` measures both on the adapter in use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FpsVariant {
    /// 256 invocations per cloud, tree reduction in workgroup memory.
    Workgroup,
    /// One subgroup per cloud, reductions by subgroup operations (no barriers).
    Subgroup,
}

/// The variant that measured fastest for the adapter class: the subgroup
/// kernel on software adapters (barriers cost ~µs there), the workgroup one
/// on hardware (one 8-wide subgroup would leave a GPU idle).
pub fn default_variant(stream: &Stream) -> FpsVariant {
    let info = &stream.gpu().info;
    if info.class == AdapterClass::Software && info.subgroups {
        FpsVariant::Subgroup
    } else {
        FpsVariant::Workgroup
    }
}

pub fn validate(op: &'static str, xyz: &Tensor, npoint: usize) -> Result<(usize, usize)> {
    let [b, n, three] = xyz.dims::<3>(op, DType::F32)?;
    if three != 3 {
        return Err(shape_error(
            op,
            format!("points must be [B, N, 3], got {:?}", xyz.shape),
        ));
    }
    if n == 0 || b == 0 {
        return Err(shape_error(
            op,
            format!("empty point cloud {:?}", xyz.shape),
        ));
    }
    if npoint == 0 || npoint > n {
        return Err(shape_error(
            op,
            format!("npoint = {npoint} must be in 1..={n} (the cloud size)"),
        ));
    }
    Ok((b, n))
}

/// Records FPS with the adapter's default variant.
pub fn farthest_point_sampling(stream: &mut Stream, xyz: &Tensor, npoint: usize) -> Result<Tensor> {
    let variant = default_variant(stream);
    farthest_point_sampling_with(stream, xyz, npoint, variant)
}

pub fn farthest_point_sampling_with(
    stream: &mut Stream,
    xyz: &Tensor,
    npoint: usize,
    variant: FpsVariant,
) -> Result<Tensor> {
    const OP: &str = "farthest_point_sampling";
    let (b, n) = validate(OP, xyz, npoint)?;
    let gpu = stream.gpu();
    let picked = gpu.zeros("fps.indices", &[b, npoint], DType::U32)?;
    let params = Params {
        batch: b as u32,
        n: n as u32,
        npoint: npoint as u32,
        _pad: 0,
    };
    let sg = gpu.info.subgroup_size as usize;
    // Clouds that fit the per-lane arrays keep them in registers (no scratch binding).
    let in_registers = variant == FpsVariant::Subgroup && n <= SUBGROUP_LANE_POINTS * sg;
    let pipeline = match variant {
        FpsVariant::Workgroup => gpu.pipeline(&shaders::FPS, "fps_workgroup", &[])?,
        FpsVariant::Subgroup => {
            let entry = if in_registers {
                "fps_subgroup_private"
            } else {
                "fps_subgroup"
            };
            gpu.pipeline(&shaders::FPS_SUBGROUP, entry, &[("SG", sg as f64)])?
        }
    };
    let params = bytemuck::bytes_of(&params);
    if in_registers {
        stream.dispatch(
            OP,
            pipeline,
            params,
            &[(1, xyz), (3, &picked)],
            [b as u32, 1, 1],
        )?;
    } else {
        let min_dist = gpu.zeros("fps.min_dist", &[b, n], DType::F32)?;
        stream.dispatch(
            OP,
            pipeline,
            params,
            &[(1, xyz), (2, &min_dist), (3, &picked)],
            [b as u32, 1, 1],
        )?;
    }
    Ok(picked)
}

pub mod cpu {
    /// CPU twin of the FPS kernels: identical indices.
    pub fn farthest_point_sampling(xyz: &[f32], batch: usize, n: usize, npoint: usize) -> Vec<u32> {
        assert_eq!(xyz.len(), batch * n * 3);
        let mut out = Vec::with_capacity(batch * npoint);
        let mut min_dist = vec![0f32; n];
        for b in 0..batch {
            let pts = &xyz[b * n * 3..(b + 1) * n * 3];
            min_dist.fill(1e10);
            let mut last = 0usize;
            out.push(0);
            for _ in 1..npoint {
                let c = [pts[3 * last], pts[3 * last + 1], pts[3 * last + 2]];
                let (mut best, mut best_i) = (-1.0f32, 0usize);
                for i in 0..n {
                    let (dx, dy, dz) = (
                        pts[3 * i] - c[0],
                        pts[3 * i + 1] - c[1],
                        pts[3 * i + 2] - c[2],
                    );
                    let d = dx * dx + dy * dy + dz * dz;
                    let m = min_dist[i].min(d);
                    min_dist[i] = m;
                    if m > best {
                        best = m;
                        best_i = i;
                    }
                }
                last = best_i;
                out.push(last as u32);
            }
        }
        out
    }
}
