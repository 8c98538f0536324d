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
    s_begin: u32,
    s_end: u32,
    _pad: [u32; 3],
}

/// Loop iterations one invocation may run on software adapters
/// ([`crate::gpu::loops`]): one subgroup per cloud of 2400 points stopped
/// picking after 217 of 512 steps when all ran in one dispatch. The FPS steps
/// are split over dispatches that each stay under this budget.
pub use crate::gpu::loops::SOFTWARE_LOOP_BUDGET;

/// Lanes that share one cloud's points in each variant (the workgroup
/// variant's WG, one subgroup otherwise).
fn lanes(variant: FpsVariant, subgroup: usize) -> usize {
    match variant {
        FpsVariant::Workgroup => shaders::FPS_WG as usize,
        FpsVariant::Subgroup => subgroup,
    }
}

/// Loop iterations of one FPS step per invocation: the step, its points and
/// (workgroup variant) the 8 levels of the tree reduction.
fn step_iterations(variant: FpsVariant, n: usize, subgroup: usize) -> usize {
    let reduction = if variant == FpsVariant::Workgroup {
        8
    } else {
        0
    };
    1 + n.div_ceil(lanes(variant, subgroup)) + reduction
}

/// Loop iterations of `fps_subgroup_private` (all steps in one dispatch, four
/// points per iteration): the load, then per step the step and its quads.
fn private_iterations(n: usize, npoint: usize, subgroup: usize) -> usize {
    let quads = n.div_ceil(subgroup).div_ceil(4);
    4 * quads + npoint.saturating_sub(1) * (1 + quads)
}

/// The step ranges of the dispatches: `1..npoint` in one where loops are
/// unbounded (hardware), else chunks within [`SOFTWARE_LOOP_BUDGET`] (the
/// first also initialises the cloud). Err where a single step exceeds it.
fn step_chunks(
    variant: FpsVariant,
    n: usize,
    npoint: usize,
    subgroup: usize,
    software: bool,
) -> Option<Vec<(usize, usize)>> {
    if !software {
        return Some(vec![(1, npoint.max(1))]);
    }
    let per_step = step_iterations(variant, n, subgroup);
    let init = n.div_ceil(lanes(variant, subgroup));
    if per_step + init > SOFTWARE_LOOP_BUDGET {
        return None;
    }
    let mut chunks = Vec::new();
    let mut s = 1;
    while s < npoint || chunks.is_empty() {
        let budget = SOFTWARE_LOOP_BUDGET - if s == 1 { init } else { 0 };
        let end = (s + budget / per_step).min(npoint).max(s);
        chunks.push((s, end));
        s = end;
        if s >= npoint {
            break;
        }
    }
    Some(chunks)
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

/// Checks `xyz` `[B, N, 3]` and `npoint` (1..=N) for `op`; returns `(B, N)`.
pub fn validate(op: &'static str, xyz: &Tensor, npoint: usize) -> Result<(usize, usize)> {
    let (b, n) = super::point_clouds(op, "points", xyz)?;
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
    let mut variant = default_variant(stream);
    let gpu = stream.gpu();
    let n = xyz.shape.get(1).copied().unwrap_or(0);
    let sg = gpu.info.subgroup_size as usize;
    let software = gpu.info.class == AdapterClass::Software;
    if step_chunks(variant, n, npoint, sg, software).is_none() {
        // One subgroup cannot run a step of this many points within the
        // loop budget; 256 lanes can.
        variant = FpsVariant::Workgroup;
    }
    farthest_point_sampling_with(stream, xyz, npoint, variant)
}

/// `farthest_point_sampling` with the variant given.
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
    let params = |s_begin: usize, s_end: usize| Params {
        batch: b as u32,
        n: n as u32,
        npoint: npoint as u32,
        s_begin: s_begin as u32,
        s_end: s_end as u32,
        _pad: [0; 3],
    };
    let sg = gpu.info.subgroup_size as usize;
    let software = gpu.info.class == AdapterClass::Software;
    let chunks = step_chunks(variant, n, npoint, sg, software).ok_or_else(|| {
        // `--kernels hardware` lifts the budget; on a CPU rasteriser its loops would
        // then stop silently, so it is only advised for a real GPU.
        let fix = if gpu.info.device_type == "Cpu" {
            "this adapter is a CPU rasteriser, whose loops stop silently past that budget: sample fewer points here, or run on a GPU with `--adapter NAME --kernels hardware`"
        } else {
            "run with `--kernels hardware` (or MECHKNOW_KERNELS=hardware) for the workgroup variant without that budget, or sample fewer points"
        };
        shape_error(
            OP,
            format!(
                "{n} points per cloud need more loop iterations per FPS step than adapter '{}' runs per invocation ({SOFTWARE_LOOP_BUDGET}); {fix}",
                gpu.info.name
            ),
        )
    })?;
    // Clouds that fit the per-lane arrays keep them in registers (no scratch
    // binding) and run every step in one dispatch, where that fits the budget.
    let in_registers = variant == FpsVariant::Subgroup
        && n <= SUBGROUP_LANE_POINTS * sg
        && (!software || private_iterations(n, npoint, sg) <= SOFTWARE_LOOP_BUDGET);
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
    if in_registers {
        stream.dispatch(
            OP,
            pipeline,
            bytemuck::bytes_of(&params(1, npoint)),
            &[(1, xyz), (3, &picked)],
            [b as u32, 1, 1],
        )?;
    } else {
        let min_dist = gpu.zeros("fps.min_dist", &[b, n], DType::F32)?;
        for (s_begin, s_end) in chunks {
            stream.dispatch(
                OP,
                pipeline.clone(),
                bytemuck::bytes_of(&params(s_begin, s_end)),
                &[(1, xyz), (2, &min_dist), (3, &picked)],
                [b as u32, 1, 1],
            )?;
        }
    }
    Ok(picked)
}

/// CPU twin of farthest point sampling (same ties: the lowest index).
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
