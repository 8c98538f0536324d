//! Micro-batches: the largest chunk of a batch whose tensors fit the
//! adapter's binding limit and a memory budget, and each chunk's dropout seed.

use super::Model;
use crate::gpu::Gpu;

/// Activation memory a micro-batch may hold (forward tape and gradients), so
/// that paper-preset training stays well under 4 GB.
pub(super) const CHUNK_MEMORY_BUDGET: u64 = 2 << 30;

/// The dropout seed of the micro-batch that starts at sample `first`: the
/// mask indexes elements within a chunk, so chunks need distinct seeds (the
/// first chunk keeps `seed`, so an unchunked batch uses it as given).
pub fn chunk_dropout_seed(seed: u32, first: usize) -> u32 {
    seed.wrapping_add((first as u32).wrapping_mul(0x9E37_79B9))
}

impl Model {
    /// Elements per sample of the largest tensor and of all activations a
    /// training micro-batch holds (forward tape plus gradients, approximately).
    pub(super) fn per_sample_elements(&self) -> (usize, usize) {
        let c = &self.config;
        let w = c.widths();
        let q1 = c.sa1.npoint * c.sa1.nsample;
        let q2 = c.sa2.npoint * c.sa2.nsample;
        fn widths(cin: usize, mlp: &[usize]) -> impl Iterator<Item = usize> + '_ {
            std::iter::once(cin).chain(mlp.iter().copied())
        }
        let levels = [
            (q1, widths(4, &c.sa1.mlp).collect::<Vec<_>>()),
            (q2, widths(3 + w.sa1, &c.sa2.mlp).collect()),
            (c.sa2.npoint, widths(3 + w.sa2, &c.sa3.mlp).collect()),
            // FP stages store their layer outputs only (no concatenated input).
            (c.sa2.npoint, c.fp3.clone()),
            (c.sa1.npoint, c.fp2.clone()),
            (c.num_points, c.fp1.clone()),
            (
                c.num_points,
                vec![w.fp1, c.head_hidden, c.head_hidden, c.classes],
            ),
        ];
        let largest = levels
            .iter()
            .map(|(p, ws)| p * ws.iter().max().copied().unwrap_or(0))
            .max()
            .unwrap_or(1);
        // Activations and their gradients: twice the tape.
        let total = 2 * levels
            .iter()
            .map(|(p, ws)| p * ws.iter().sum::<usize>())
            .sum::<usize>();
        (largest, total)
    }

    /// The largest micro-batch whose tensors fit the binding limit and the memory budget.
    pub fn auto_micro_batch(&self, gpu: &Gpu) -> usize {
        let (largest, total) = self.per_sample_elements();
        let binding = gpu
            .info
            .max_storage_binding_bytes
            .min(gpu.limits.max_buffer_size);
        let by_binding = binding / (largest as u64 * 4).max(1);
        let by_memory = CHUNK_MEMORY_BUDGET / (total as u64 * 4).max(1);
        by_binding.min(by_memory).max(1) as usize
    }

    /// Equal chunks (the last may be smaller) of at most the micro-batch size.
    pub fn chunks(&self, gpu: &Gpu, batch: usize) -> Vec<std::ops::Range<usize>> {
        let fit = self
            .micro_batch
            .unwrap_or_else(|| self.auto_micro_batch(gpu))
            .clamp(1, batch.max(1));
        let count = batch.div_ceil(fit);
        let size = batch.div_ceil(count.max(1));
        (0..batch)
            .step_by(size.max(1))
            .map(|s| s..(s + size).min(batch))
            .collect()
    }
}
