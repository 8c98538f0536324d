//! Inverse index of an index tensor, and the gather-sum over it that the
//! backward passes of grouping and interpolation use instead of float atomics.
//!
//! For `idx [B, E]` (any rank >= 2, flattened per batch) over `M` targets, the
//! inverse index is a CSR per batch: the bucket of target `m` lists the entries
//! `e` with `idx[b, e] == m`, sorted ascending, so every sum over it is
//! deterministic. Indices `>= M` belong to no bucket (ignored, never written
//! anywhere): the GPU cannot report them, so they cannot corrupt memory either.

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, AdapterClass, DType, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    batch: u32,
    e: u32,
    m: u32,
    q: u32,
    ctot: u32,
    c_off: u32,
    channels: u32,
    blocks: u32,
}

const WG: u32 = shaders::INVERSE_INDEX_WG;
/// Channels per gather_sum invocation (`CB` in the shader).
const CB: usize = 8;

/// Loop iterations of one `build_serial` invocation (one per batch): a count
/// and a fill pass over the `entries` and a scan over the `targets`.
pub fn serial_build_iterations(entries: usize, targets: usize) -> usize {
    2 * entries + targets
}

/// Loop iterations of one `gather_sum` invocation at worst: a bucket holding
/// every one of the `entries` (one coarse point that all fine points refer
/// to), then the stores of its `CB` channels.
pub fn gather_sum_iterations(entries: usize) -> usize {
    entries + CB
}

/// Per-batch CSR: bucket `m` of batch `b` is
/// `entries[b, offsets[b, m] .. offsets[b, m + 1]]`, ascending.
/// `entries[b, offsets[b, M] ..]` (left by ignored indices) is zero.
#[derive(Clone, Debug)]
pub struct InverseIndex {
    /// `[B, M + 1]` u32, per batch (starts at 0 in every batch).
    pub offsets: Tensor,
    /// `[B, E]` u32, entry numbers within the batch.
    pub entries: Tensor,
    /// Clouds (B).
    pub batch: usize,
    /// Targets per cloud (M).
    pub targets: usize,
    /// Entries per cloud (E).
    pub entries_per_batch: usize,
}

impl InverseIndex {
    /// Checks that the tensors have the shapes the fields claim.
    pub fn validate(&self, op: &'static str) -> Result<()> {
        self.offsets
            .expect(op, &[self.batch, self.targets + 1], DType::U32)?;
        self.entries
            .expect(op, &[self.batch, self.entries_per_batch], DType::U32)?;
        if self.batch == 0 || self.targets == 0 || self.entries_per_batch == 0 {
            return Err(shape_error(
                op,
                format!(
                    "empty inverse index: {} batches, {} targets, {} entries",
                    self.batch, self.targets, self.entries_per_batch
                ),
            ));
        }
        Ok(())
    }
}

/// How the index is built (identical results).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BuildVariant {
    /// One invocation per batch, count, scan and fill in entry order: software
    /// adapters, where it needs 30x less time than `Atomic`.
    Serial,
    /// Parallel count and fill with integer atomics, a workgroup scan, then a
    /// sort of every bucket: hardware adapters.
    Atomic,
}

/// The build variant for the adapter's class.
pub fn default_variant(stream: &Stream) -> BuildVariant {
    match stream.gpu().class() {
        AdapterClass::Software => BuildVariant::Serial,
        AdapterClass::Hardware => BuildVariant::Atomic,
    }
}

/// Records the build of the inverse index of `idx` over `targets` targets.
pub fn build(stream: &mut Stream, idx: &Tensor, targets: usize) -> Result<InverseIndex> {
    let variant = default_variant(stream);
    build_with(stream, idx, targets, variant)
}

/// `build` with the variant given.
pub fn build_with(
    stream: &mut Stream,
    idx: &Tensor,
    targets: usize,
    variant: BuildVariant,
) -> Result<InverseIndex> {
    const OP: &str = "inverse_index";
    if idx.shape.len() < 2 || idx.dtype != DType::U32 {
        return Err(shape_error(
            OP,
            format!(
                "indices '{}' are {:?} {:?}, expected a u32 tensor [B, ...]",
                idx.name, idx.dtype, idx.shape
            ),
        ));
    }
    let b = idx.shape[0];
    let e: usize = idx.shape[1..].iter().product();
    if b == 0 || e == 0 {
        return Err(shape_error(OP, format!("empty indices {:?}", idx.shape)));
    }
    if targets == 0 {
        return Err(shape_error(OP, "targets = 0: nothing to index into"));
    }
    if b * (targets + 1) > u32::MAX as usize || b * e > u32::MAX as usize {
        return Err(shape_error(
            OP,
            format!("{b} x {e} entries over {targets} targets overflow u32 indexing"),
        ));
    }
    let gpu = stream.gpu();
    let counts = gpu.zeros("inverse_index.counts", &[b, targets], DType::U32)?;
    let offsets = gpu.zeros("inverse_index.offsets", &[b, targets + 1], DType::U32)?;
    let entries = gpu.zeros("inverse_index.entries", &[b, e], DType::U32)?;
    let params = Params {
        batch: b as u32,
        e: e as u32,
        m: targets as u32,
        q: 0,
        ctot: 0,
        c_off: 0,
        channels: 0,
        blocks: 0,
    };
    let params = bytemuck::bytes_of(&params);
    let pipe = |entry: &str| gpu.pipeline(&shaders::INVERSE_INDEX, entry, &[]);
    let inverse = InverseIndex {
        offsets,
        entries,
        batch: b,
        targets,
        entries_per_batch: e,
    };
    let (offsets, entries) = (&inverse.offsets, &inverse.entries);
    if variant == BuildVariant::Serial {
        gpu.check_loops(
            "inverse_index.build_serial",
            || format!("E = {e} entries over M = {targets} targets per batch"),
            serial_build_iterations(e, targets),
        )?;
        stream.dispatch(
            "inverse_index.build",
            pipe("build_serial")?,
            params,
            &[(1, idx), (3, offsets), (4, entries), (10, &counts)],
            grid_1d(b, shaders::INVERSE_INDEX_SERIAL_WG),
        )?;
        return Ok(inverse);
    }
    stream.dispatch(
        "inverse_index.count",
        pipe("count")?,
        params,
        &[(1, idx), (2, &counts)],
        grid_1d(b * e, WG),
    )?;
    stream.dispatch(
        "inverse_index.scan",
        pipe("scan_workgroup")?,
        params,
        &[(2, &counts), (3, offsets)],
        [b as u32, 1, 1],
    )?;
    stream.dispatch(
        "inverse_index.fill",
        pipe("fill")?,
        params,
        &[(1, idx), (2, &counts), (3, offsets), (4, entries)],
        grid_1d(b * e, WG),
    )?;
    sort_buckets(stream, &inverse)?;
    Ok(inverse)
}
/// Records the in-place ascending sort of every bucket (the last step of
/// `build`, which fills buckets in atomic order). Public so tests can feed it
/// adversarial orders.
pub fn sort_buckets(stream: &mut Stream, inverse: &InverseIndex) -> Result<()> {
    inverse.validate("inverse_index.sort")?;
    let params = Params {
        batch: inverse.batch as u32,
        e: inverse.entries_per_batch as u32,
        m: inverse.targets as u32,
        q: 0,
        ctot: 0,
        c_off: 0,
        channels: 0,
        blocks: 0,
    };
    let pipeline = stream
        .gpu()
        .pipeline(&shaders::INVERSE_INDEX, "sort_buckets", &[])?;
    stream.dispatch(
        "inverse_index.sort",
        pipeline,
        bytemuck::bytes_of(&params),
        &[(3, &inverse.offsets), (4, &inverse.entries)],
        grid_1d(inverse.batch * inverse.targets, WG),
    )
}

/// `out[b, c, m] = sum over e in bucket(m), ascending, of weight(e) * grad[b, channel_offset + c, e / entries_per_column]`
/// for `grad [B, Ctot, Q]`, `weights [B, E]` (any rank >= 2 with E per batch; `None`: all 1)
/// and `E = Q * entries_per_column`. Returns `[B, channels, M]`.
pub fn gather_sum(
    stream: &mut Stream,
    grad: &Tensor,
    channel_offset: usize,
    channels: usize,
    inverse: &InverseIndex,
    weights: Option<&Tensor>,
    entries_per_column: usize,
) -> Result<Tensor> {
    record_gather_sum(
        stream,
        grad,
        (channel_offset, channels),
        inverse,
        weights,
        entries_per_column,
        None,
    )
}

/// [`gather_sum`] (unweighted, one entry per column, all channels) of a
/// compacted stage's flat `grad [1, C, P]`: entry `e` of batch `b` reads
/// flat column `column_map[b, e]` (`compact::NONE`: a dropped column,
/// zero gradient, skipped). The sums are those of `gather_sum` on the
/// padded gradient (zeros in the dropped columns), in the same order.
pub fn gather_sum_compacted(
    stream: &mut Stream,
    grad: &Tensor,
    inverse: &InverseIndex,
    column_map: &Tensor,
) -> Result<Tensor> {
    const OP: &str = "gather_sum";
    column_map.expect(OP, &[inverse.batch, inverse.entries_per_batch], DType::U32)?;
    let channels = grad.shape.get(1).copied().unwrap_or(0);
    record_gather_sum(
        stream,
        grad,
        (0, channels),
        inverse,
        None,
        1,
        Some(column_map),
    )
}

fn record_gather_sum(
    stream: &mut Stream,
    grad: &Tensor,
    (channel_offset, channels): (usize, usize),
    inverse: &InverseIndex,
    weights: Option<&Tensor>,
    entries_per_column: usize,
    column_map: Option<&Tensor>,
) -> Result<Tensor> {
    const OP: &str = "gather_sum";
    inverse.validate(OP)?;
    let [gb, ctot, q] = grad.dims::<3>(OP, DType::F32)?;
    let (e, m) = (inverse.entries_per_batch, inverse.targets);
    // A mapped grad is one flat batch for all of the index's.
    let b = if column_map.is_some() && gb == 1 {
        inverse.batch
    } else {
        gb
    };
    if column_map.is_some() && (gb != 1 || q == 0) {
        return Err(shape_error(
            OP,
            format!(
                "a compacted grad must be [1, C, P > 0], got {:?}",
                grad.shape
            ),
        ));
    }
    if inverse.batch != b {
        return Err(shape_error(
            OP,
            format!(
                "grad {:?} has B = {b}, the inverse index {}",
                grad.shape, inverse.batch
            ),
        ));
    }
    if channel_offset + channels > ctot {
        return Err(shape_error(
            OP,
            format!(
                "channels {channel_offset}..{} out of range for grad {:?}",
                channel_offset + channels,
                grad.shape
            ),
        ));
    }
    if column_map.is_none() && (entries_per_column == 0 || q * entries_per_column != e) {
        return Err(shape_error(
            OP,
            format!(
                "grad has {q} columns x {entries_per_column} entries per column, the inverse index {e} entries per batch"
            ),
        ));
    }
    if let Some(w) = weights {
        let per_batch: usize = w.shape.iter().skip(1).product();
        if w.dtype != DType::F32 || w.shape.len() < 2 || w.shape[0] != b || per_batch != e {
            return Err(shape_error(
                OP,
                format!(
                    "weights '{}' are {:?} {:?}, expected f32 [B = {b}, E = {e}]",
                    w.name, w.dtype, w.shape
                ),
            ));
        }
    }
    let gpu = stream.gpu();
    gpu.check_loops(
        OP,
        || format!("E = {e} entries per batch (all of them in one bucket at worst)"),
        gather_sum_iterations(e),
    )?;
    let out = gpu.output("gather_sum.out", &[b, channels, m], DType::F32)?;
    if channels == 0 {
        return Ok(out);
    }
    let blocks = channels.div_ceil(CB);
    if b * blocks * m > u32::MAX as usize {
        return Err(shape_error(
            OP,
            format!("{b} x {channels} x {m} output overflows u32 indexing"),
        ));
    }
    let params = Params {
        batch: b as u32,
        e: e as u32,
        m: m as u32,
        q: q as u32,
        ctot: ctot as u32,
        c_off: channel_offset as u32,
        channels: channels as u32,
        blocks: blocks as u32,
    };
    let pipeline = gpu.pipeline(
        &shaders::INVERSE_INDEX,
        "gather_sum",
        &[
            ("EPC", entries_per_column as f64),
            ("WEIGHTED", weights.is_some() as u8 as f64),
            ("MAPPED", column_map.is_some() as u8 as f64),
        ],
    )?;
    // Unweighted: the (unread) weight slot gets grad, also a read-only f32
    // buffer; unmapped, the map slot gets the entries.
    let w = weights.unwrap_or(grad);
    let map = column_map.unwrap_or(&inverse.entries);
    stream.dispatch(
        OP,
        pipeline,
        bytemuck::bytes_of(&params),
        &[
            (5, &inverse.offsets),
            (6, &inverse.entries),
            (7, grad),
            (8, w),
            (9, &out),
            (11, map),
        ],
        grid_1d(b * blocks * m, WG),
    )?;
    Ok(out)
}

/// CPU twins of the build and the gather sum.
pub mod cpu {
    /// Host copy of an inverse index, same layout as the GPU tensors.
    #[derive(Clone, Debug, PartialEq, Eq)]
    pub struct InverseIndex {
        /// `[B, M + 1]`, per cloud.
        pub offsets: Vec<u32>,
        /// `[B, E]`, entry numbers within the cloud.
        pub entries: Vec<u32>,
        /// Clouds (B).
        pub batch: usize,
        /// Targets per cloud (M).
        pub targets: usize,
        /// Entries per cloud (E).
        pub entries_per_batch: usize,
    }

    /// CPU twin of `build`: identical offsets and entries (buckets ascending, ignored tail zero).
    pub fn build(idx: &[u32], batch: usize, e: usize, targets: usize) -> InverseIndex {
        assert_eq!(idx.len(), batch * e);
        let mut offsets = vec![0u32; batch * (targets + 1)];
        let mut entries = vec![0u32; batch * e];
        for b in 0..batch {
            let ids = &idx[b * e..(b + 1) * e];
            let off = &mut offsets[b * (targets + 1)..(b + 1) * (targets + 1)];
            for &t in ids {
                if (t as usize) < targets {
                    off[t as usize + 1] += 1;
                }
            }
            for m in 0..targets {
                off[m + 1] += off[m];
            }
            let mut cursor: Vec<u32> = off[..targets].to_vec();
            for (j, &t) in ids.iter().enumerate() {
                if (t as usize) < targets {
                    entries[b * e + cursor[t as usize] as usize] = j as u32;
                    cursor[t as usize] += 1;
                }
            }
        }
        InverseIndex {
            offsets,
            entries,
            batch,
            targets,
            entries_per_batch: e,
        }
    }

    /// CPU twin of `gather_sum`: `[B, channels, M]`, same summation order.
    pub fn gather_sum(
        grad: &[f32],
        channel_offset: usize,
        channels: usize,
        inv: &InverseIndex,
        weights: Option<&[f32]>,
        entries_per_column: usize,
    ) -> Vec<f32> {
        let (batch, e, m) = (inv.batch, inv.entries_per_batch, inv.targets);
        // The gradient is `[B, Ctot, Q]` over the index's columns Q.
        assert!(entries_per_column > 0 && e.is_multiple_of(entries_per_column));
        let q = e / entries_per_column;
        let rows = batch * q;
        let ctot = grad.len().checked_div(rows).unwrap_or(0);
        assert_eq!(grad.len(), rows * ctot);
        assert!(channel_offset + channels <= ctot || rows == 0);
        let mut out = vec![0f32; batch * channels * m];
        for b in 0..batch {
            let off = &inv.offsets[b * (m + 1)..(b + 1) * (m + 1)];
            for c in 0..channels {
                let row = &grad[(b * ctot + channel_offset + c) * q..][..q];
                for t in 0..m {
                    let mut acc = 0f32;
                    for &en in &inv.entries[b * e + off[t] as usize..b * e + off[t + 1] as usize] {
                        let g = row[en as usize / entries_per_column];
                        acc += match weights {
                            Some(w) => w[b * e + en as usize] * g,
                            None => g,
                        };
                    }
                    out[(b * channels + c) * m + t] = acc;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::loops::SOFTWARE_LOOP_BUDGET as BUDGET;

    use crate::gpu::loops::assert_budget_edge as edge;

    #[test]
    fn serial_build_accepts_2e_plus_m_up_to_the_budget() {
        // M = 2400 points: E = 28800 entries is the most one cloud may hold.
        assert_eq!(serial_build_iterations(28_800, 2_400), BUDGET);
        let over = serial_build_iterations(28_801, 2_400);
        edge(
            "inverse_index.build_serial",
            serial_build_iterations(28_800, 2_400),
            over,
        );
        // The paper's SA1 (512 x 32 entries over 2400 points) is well inside.
        assert!(serial_build_iterations(512 * 32, 2_400) < BUDGET);
    }

    #[test]
    fn gather_sum_accepts_one_bucket_of_all_entries_up_to_the_budget() {
        let at = BUDGET - CB;
        edge(
            "gather_sum",
            gather_sum_iterations(at),
            gather_sum_iterations(at + 1),
        );
    }
}
