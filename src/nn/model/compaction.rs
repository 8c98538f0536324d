//! Group compaction of SA1 and SA2 (`ops::compact`): whether a stage runs
//! without the ball query's padding copies, and its plan.

use super::{Model, Recorder};
use crate::error::{Error, Result};
use crate::gpu::{DType, Gpu, Stream, Tensor};
use crate::ops::compact::{self, CompactPlan, Compaction};
use crate::ops::pooled_linear;

/// Share of a stage's padded columns that group compaction must drop before
/// [`GroupCompaction::Auto`] uses it. Set, not tuned: lite's SA1 at 12-17%
/// measured within the VM's noise of the padded stage (an A/B against a
/// 20% threshold: 0.985x, 0.77-1.51), lite's SA2 at 33-43% 1.11x per step.
pub const COMPACTION_MIN_SAVING: f64 = 0.1;

/// Whether SA1 and SA2 run without the ball query's padding copies
/// (`ops::compact`): same pooled features, gradients up to summation order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GroupCompaction {
    /// Where the adapter runs the sparse pooled kernels (software adapters)
    /// and the stage drops at least [`COMPACTION_MIN_SAVING`] of its columns.
    #[default]
    Auto,
    /// Wherever the kernels allow (tests).
    Always,
    Never,
}

/// A compacted stage as its backward needs it: the maps and the flat pooled output.
pub(super) struct CompactedStage {
    pub(super) maps: Compaction,
    pub(super) flat_pooled: Tensor,
}

pub(super) fn compacted(
    maps: Option<Compaction>,
    flat_pooled: Option<Tensor>,
) -> Option<CompactedStage> {
    Some(CompactedStage {
        maps: maps?,
        flat_pooled: flat_pooled?,
    })
}

impl Model {
    /// Whether a stage of `layers` (the last pooling `nsample` columns) may
    /// run compacted here at all.
    pub(super) fn compaction_supported(
        &self,
        s: &Stream,
        layers: &std::ops::Range<usize>,
        nsample: usize,
    ) -> bool {
        let cin = self.specs[layers.end - 1].cin;
        self.compaction != GroupCompaction::Never
            && compact::unit_for(nsample).is_some()
            && pooled_linear::default_variant(s, nsample) == pooled_linear::PooledVariant::Sparse
            && pooled_linear::compact_supported(s, nsample, cin)
    }

    /// The compaction of each ball-query stage in `stages` (groups `nb`
    /// `[B, S, K]`, layers, K) that may and should run compacted: one
    /// read-back of the group lengths of all of them (it submits and waits
    /// for what `rec` holds).
    pub(super) fn plan_compactions(
        &self,
        rec: &mut Recorder,
        gpu: &Gpu,
        stages: &[(&Tensor, std::ops::Range<usize>, usize)],
    ) -> Result<Vec<Option<Compaction>>> {
        // Every eligible stage's lengths go into one tensor: one read-back.
        let mut at = Vec::with_capacity(stages.len());
        let mut parts = Vec::new();
        let mut total = 0;
        for (nb, layers, k) in stages {
            let s = rec.s();
            if self.compaction_supported(s, layers, *k) {
                let len = compact::group_lengths(s, nb)?;
                at.push(Some(total));
                total += len.len();
                parts.push(len);
            } else {
                at.push(None);
            }
        }
        if parts.is_empty() {
            return Ok(stages.iter().map(|_| None).collect());
        }
        let all = gpu.output("group_lengths.all", &[total], DType::U32)?;
        let s = rec.s();
        let mut offset = 0;
        for len in &parts {
            s.copy(len, 0, &all, offset, len.len())?;
            offset += len.len();
        }
        rec.flush()?;
        let lengths = gpu.read_u32(&all)?;
        let mut out = Vec::with_capacity(stages.len());
        for ((nb, _, k), at) in stages.iter().zip(at) {
            let Some(at) = at else {
                out.push(None);
                continue;
            };
            let [b, groups, _] = nb.dims::<3>("plan_compactions", DType::U32)?;
            let unit = compact::unit_for(*k).ok_or_else(|| {
                Error::Invalid(format!("internal: no compaction unit for K = {k}"))
            })?;
            let plan = CompactPlan::new(&lengths[at..at + b * groups], b, groups, *k, unit)?;
            let worth = match self.compaction {
                GroupCompaction::Always => true,
                _ => plan.saving() >= COMPACTION_MIN_SAVING,
            };
            out.push(if worth {
                Some(Compaction::upload(gpu, plan)?)
            } else {
                None
            });
        }
        Ok(out)
    }
}
