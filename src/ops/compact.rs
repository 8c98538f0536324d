//! Group compaction: a set abstraction without the ball query's padding.
//!
//! Ball query fills each group of K neighbours up with copies of its first
//! one (shaders/ball_query.wgsl). A copy has the same grouped column as the
//! original, so it changes neither the max-pool (ties go to the first k) nor
//! any gradient (a copy is never the arg-max, so it gets none). Where the
//! balls are sparse most of a stage's work is on copies: on data-small, 43%
//! of the lite network's SA2 columns and 15% of its SA1 columns.
//!
//! A compacted stage keeps the first `K_c` columns of each group, with
//! `K_c` its length rounded up to a multiple of `unit` (a multiple of 4, for
//! the vec4 kernels). Groups are sorted into classes of equal `K_c` (group
//! order kept inside a class), and the classes' columns are concatenated in
//! one flat `[1, C, P]` tensor: the shared-MLP layers run on it unchanged
//! (batch 1), the pooled last layer runs once per class
//! (`pooled_linear::*_ranges`), and [`gather_columns`] moves tensors between
//! the padded `[B, C, S * K]` / `[B, C, S]` layouts and the flat ones.
//!
//! The values of the pooled features are those of the padded stage bit for
//! bit (each column is computed alike); weight gradients are the same sums in
//! another order. The host needs the group lengths to size the tensors: one
//! read-back of `B * S` integers per stage.

use bytemuck::{Pod, Zeroable};

use super::mlp::GroupRange;
use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, DType, Gpu, Stream, Tensor};

/// A [`gather_columns`] map entry that reads zeros.
pub const NONE: u32 = u32::MAX;

const WG: u32 = shaders::COMPACT_WG;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    count: u32,
    k: u32,
    po: u32,
    ps: u32,
    c: u32,
    src_cols: u32,
    _pad: [u32; 2],
}

fn u32_of(v: usize, op: &'static str, what: &str) -> Result<u32> {
    u32::try_from(v).map_err(|_| shape_error(op, format!("{what} = {v} exceeds 2^32")))
}

/// `idx [B, S, K]` u32 -> `[B, S]` u32: per group, 1 + the last `k` whose
/// index differs from the group's first (every later column repeats column 0).
pub fn group_lengths(stream: &mut Stream, idx: &Tensor) -> Result<Tensor> {
    const OP: &str = "group_lengths";
    let [b, s, k] = idx.dims::<3>(OP, DType::U32)?;
    if b * s * k == 0 {
        return Err(shape_error(
            OP,
            format!("indices must be [B, S, K > 0], got {:?}", idx.shape),
        ));
    }
    // One group per invocation: a scan of its K slots.
    stream
        .gpu()
        .check_loops(OP, || format!("K = {k} slots per group"), k)?;
    let out = stream.gpu().output("group_lengths", &[b, s], DType::U32)?;
    let params = Params {
        count: u32_of(b * s, OP, "B * S")?,
        k: u32_of(k, OP, "K")?,
        po: 0,
        ps: 0,
        c: 0,
        src_cols: 0,
        _pad: [0; 2],
    };
    let pipeline = stream
        .gpu()
        .pipeline(&shaders::COMPACT, "group_lengths", &[])?;
    stream.dispatch(
        OP,
        pipeline,
        bytemuck::bytes_of(&params),
        &[(1, idx), (2, &out)],
        grid_1d(b * s, WG),
    )?;
    Ok(out)
}

/// `src [Bs, C, Ps]`, `map [Bo, Po]` u32 -> `[Bo, C, Po]`: output column
/// `(bo, p)` is source column `m = map[bo, p]` (`m / Ps` the cloud, `m % Ps`
/// the column), zeros where `m` is [`NONE`]. Entries past the source are an
/// error of the map's builder; they are clamped to the last column.
/// `quads`: the caller promises that the map moves whole aligned quads of
/// columns (`map[4q + i] = map[4q] + i` with `map[4q] % 4 == 0`, or four
/// NONEs) and Po, Ps are multiples of 4; the vec4 kernel then copies them.
pub fn gather_columns(stream: &mut Stream, src: &Tensor, map: &Tensor) -> Result<Tensor> {
    gather_columns_with(stream, src, map, false)
}

/// [`gather_columns`] with `quads` given.
pub fn gather_columns_with(
    stream: &mut Stream,
    src: &Tensor,
    map: &Tensor,
    quads: bool,
) -> Result<Tensor> {
    const OP: &str = "gather_columns";
    let [bs, c, ps] = src.dims::<3>(OP, DType::F32)?;
    let [bo, po] = map.dims::<2>(OP, DType::U32)?;
    // One column (or quad) per invocation: a copy of its C channels.
    stream
        .gpu()
        .check_loops(OP, || format!("C = {c} channels"), c)?;
    if bs * c * ps == 0 || bo * po == 0 {
        return Err(shape_error(
            OP,
            format!(
                "empty source {:?} [Bs, C, Ps] or map {:?} [Bo, Po]",
                src.shape, map.shape
            ),
        ));
    }
    if quads && !(po.is_multiple_of(4) && ps.is_multiple_of(4)) {
        return Err(shape_error(
            OP,
            format!("quads need Po = {po} and Ps = {ps} to be multiples of 4"),
        ));
    }
    let count = u32_of(bo * po, OP, "Bo * Po")?;
    u32_of(bs * c * ps, OP, "source elements")?;
    u32_of(bo * c * po, OP, "output elements")?;
    let out = stream
        .gpu()
        .output("gather_columns", &[bo, c, po], DType::F32)?;
    let (entry, count, threads) = if quads {
        ("gather_columns4", count / 4, bo * po / 4)
    } else {
        ("gather_columns", count, bo * po)
    };
    let params = Params {
        count,
        k: 0,
        po: po as u32,
        ps: ps as u32,
        c: c as u32,
        src_cols: (bs * ps) as u32,
        _pad: [0; 2],
    };
    let pipeline = stream.gpu().pipeline(&shaders::COMPACT, entry, &[])?;
    let bindings: &[(u32, &Tensor)] = if quads {
        &[(4, map), (6, src), (7, &out)]
    } else {
        &[(3, src), (4, map), (5, &out)]
    };
    stream.dispatch(
        OP,
        pipeline,
        bytemuck::bytes_of(&params),
        bindings,
        grid_1d(threads, WG),
    )?;
    Ok(out)
}

/// Column unit of a stage with `k` neighbours per group: class widths are
/// multiples of it (None: K is not a multiple of 4, no compaction).
pub fn unit_for(k: usize) -> Option<usize> {
    match k {
        _ if k == 0 || !k.is_multiple_of(4) => None,
        _ if k >= 32 && k.is_multiple_of(8) => Some(8),
        _ => Some(4),
    }
}

/// Where each group of a stage goes in the flat layout (host side).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompactPlan {
    /// Clouds (B).
    pub batch: usize,
    /// Groups per cloud (S) and columns per padded group (K).
    pub groups: usize,
    /// Columns per padded group (K).
    pub nsample: usize,
    /// One per class, by ascending width; they tile the flat columns and groups.
    pub ranges: Vec<GroupRange>,
    /// Flat columns P.
    pub columns: usize,
    /// Flat column -> padded column `b * S * K + s * K + k` (`[1, P]`).
    pub flat_from_padded: Vec<u32>,
    /// Padded column -> flat column or [`NONE`] (`[B, S * K]`).
    pub padded_from_flat: Vec<u32>,
    /// Flat group -> group `b * S + s` (`[1, B * S]`).
    pub flat_groups: Vec<u32>,
    /// Group `b * S + s` -> flat group (`[B, S]`).
    pub groups_from_flat: Vec<u32>,
    /// The flat column quads (columns `4f .. 4f + 4`) cloud by cloud, each
    /// cloud's ascending, and where each cloud's start (`B + 1` entries):
    /// for kernels that work cloud by cloud (`grouped_linear`).
    pub cloud_quads: Vec<u32>,
    /// Where each cloud's quads start in `cloud_quads`.
    pub cloud_quad_offsets: Vec<usize>,
}

impl CompactPlan {
    /// The plan for `lengths [B * S]` (from [`group_lengths`]), with class
    /// widths in multiples of `unit` (a multiple of 4, at most K; see
    /// [`unit_for`]), capped at K.
    pub fn new(
        lengths: &[u32],
        batch: usize,
        groups: usize,
        nsample: usize,
        unit: usize,
    ) -> Result<CompactPlan> {
        const OP: &str = "compact_plan";
        if lengths.len() != batch * groups || batch * groups == 0 {
            return Err(shape_error(
                OP,
                format!("{} lengths for B = {batch}, S = {groups}", lengths.len()),
            ));
        }
        if unit == 0 || !unit.is_multiple_of(4) || !nsample.is_multiple_of(4) || unit > nsample {
            return Err(shape_error(
                OP,
                format!("unit {unit} must be a multiple of 4 of at most K = {nsample}, K % 4 == 0"),
            ));
        }
        let width = |len: u32| {
            (len.max(1) as usize)
                .div_ceil(unit)
                .saturating_mul(unit)
                .min(nsample)
        };
        let mut widths: Vec<usize> = lengths.iter().map(|&l| width(l)).collect();
        widths.sort_unstable();
        widths.dedup();
        let total = batch * groups;
        let mut plan = CompactPlan {
            batch,
            groups,
            nsample,
            ranges: Vec::with_capacity(widths.len()),
            columns: 0,
            flat_from_padded: Vec::new(),
            padded_from_flat: vec![NONE; total * nsample],
            flat_groups: Vec::with_capacity(total),
            groups_from_flat: vec![0; total],
            cloud_quads: Vec::new(),
            cloud_quad_offsets: Vec::new(),
        };
        for kc in widths {
            let (col0, g0) = (plan.columns, plan.flat_groups.len());
            for (g, &len) in lengths.iter().enumerate() {
                if width(len) != kc {
                    continue;
                }
                plan.groups_from_flat[g] = plan.flat_groups.len() as u32;
                plan.flat_groups.push(g as u32);
                for k in 0..kc {
                    let padded = g * nsample + k;
                    plan.padded_from_flat[padded] = plan.flat_from_padded.len() as u32;
                    plan.flat_from_padded.push(padded as u32);
                }
            }
            let groups = plan.flat_groups.len() - g0;
            plan.columns += groups * kc;
            plan.ranges.push(GroupRange {
                col0,
                groups,
                nsample: kc,
                g0,
            });
        }
        if plan.columns > u32::MAX as usize || total * nsample > u32::MAX as usize {
            return Err(shape_error(OP, "more than 2^32 columns"));
        }
        // Class widths are multiples of 4, so every quad lies in one group.
        let mut per_cloud = vec![Vec::new(); batch];
        for f in 0..plan.columns / 4 {
            let cloud = plan.flat_from_padded[4 * f] as usize / (groups * nsample);
            per_cloud[cloud].push(f as u32);
        }
        plan.cloud_quad_offsets.push(0);
        for quads in per_cloud {
            plan.cloud_quads.extend(quads);
            plan.cloud_quad_offsets.push(plan.cloud_quads.len());
        }
        Ok(plan)
    }

    /// The share of the padded columns the flat layout drops.
    pub fn saving(&self) -> f64 {
        1.0 - self.columns as f64 / (self.batch * self.groups * self.nsample) as f64
    }
}

/// A [`CompactPlan`] with its maps on the GPU.
pub struct Compaction {
    /// The host-side plan.
    pub plan: CompactPlan,
    /// `[1, P]`: padded `[B, C, S * K]` -> flat `[1, C, P]`.
    pub flat_from_padded: Tensor,
    /// `[B, S * K]`: flat -> padded (zeros in the dropped columns).
    pub padded_from_flat: Tensor,
    /// `[1, B * S]`: pooled `[B, C, S]` -> flat pooled `[1, C, B * S]`.
    pub flat_groups: Tensor,
    /// `[B, S]`: flat pooled -> `[B, C, S]`.
    pub groups_from_flat: Tensor,
    /// `[P / 4]`: [`CompactPlan::cloud_quads`].
    pub cloud_quads: Tensor,
}

impl Compaction {
    /// Uploads the plan's maps.
    pub fn upload(gpu: &Gpu, plan: CompactPlan) -> Result<Compaction> {
        let (b, s, k) = (plan.batch, plan.groups, plan.nsample);
        Ok(Compaction {
            flat_from_padded: gpu.upload_u32(
                "compact.flat_from_padded",
                &plan.flat_from_padded,
                &[1, plan.columns],
            )?,
            padded_from_flat: gpu.upload_u32(
                "compact.padded_from_flat",
                &plan.padded_from_flat,
                &[b, s * k],
            )?,
            flat_groups: gpu.upload_u32("compact.flat_groups", &plan.flat_groups, &[1, b * s])?,
            groups_from_flat: gpu.upload_u32(
                "compact.groups_from_flat",
                &plan.groups_from_flat,
                &[b, s],
            )?,
            cloud_quads: gpu.upload_u32(
                "compact.cloud_quads",
                &plan.cloud_quads,
                &[plan.cloud_quads.len()],
            )?,
            plan,
        })
    }
}

pub mod cpu {
    //! CPU twins, same semantics.

    use super::NONE;

    /// Twin of [`super::group_lengths`] for `idx [G, K]`.
    pub fn group_lengths(idx: &[u32], k: usize) -> Vec<u32> {
        idx.chunks_exact(k)
            .map(|g| {
                g.iter()
                    .rposition(|&j| j != g[0])
                    .map_or(1, |last| last as u32 + 1)
            })
            .collect()
    }

    /// Twin of [`super::gather_columns`]: `src [Bs, C, Ps]`, `map [Bo * Po]`.
    pub fn gather_columns(src: &[f32], c: usize, ps: usize, map: &[u32], po: usize) -> Vec<f32> {
        let bo = map.len() / po;
        let last = src.len() / (c * ps) * ps - 1;
        let mut out = vec![0f32; bo * c * po];
        for (id, &m) in map.iter().enumerate() {
            if m == NONE {
                continue;
            }
            let m = (m as usize).min(last);
            let (b, p) = (id / po, id % po);
            let (bs, sp) = (m / ps, m % ps);
            for ch in 0..c {
                out[(b * c + ch) * po + p] = src[(bs * c + ch) * ps + sp];
            }
        }
        out
    }
}
