use std::sync::Arc;

use super::{reflect, Gpu, Kernel, Tensor};
use crate::error::{Error, Result};

/// Largest workgroup count per dimension that every adapter accepts.
const MAX_GROUPS: u32 = 65535;

/// Workgroup counts for `invocations` threads in groups of `workgroup`:
/// spills into y past 65535 groups. Shaders rebuild the linear id as
/// `(wid.y * nwg.x + wid.x) * WG + lid.x` and bounds-check it.
pub fn grid_1d(invocations: usize, workgroup: u32) -> [u32; 3] {
    let groups = invocations.div_ceil(workgroup as usize).max(1) as u64;
    if groups <= MAX_GROUPS as u64 {
        [groups as u32, 1, 1]
    } else {
        [MAX_GROUPS, groups.div_ceil(MAX_GROUPS as u64) as u32, 1]
    }
}

/// A storage binding: slot number and tensor.
pub type Binding<'a> = (u32, &'a Tensor);

/// Bytes of one buffer of dispatch parameters: every dispatch's uniform is a
/// range of such a buffer, written once at submit, instead of a buffer of
/// its own (hundreds per training step).
const UNIFORM_CHUNK: u64 = 64 << 10;

/// A buffer of dispatch parameters and the bytes recorded into it so far.
struct UniformChunk {
    buffer: wgpu::Buffer,
    bytes: Vec<u8>,
}

enum Command {
    Dispatch {
        label: &'static str,
        pipeline: Arc<wgpu::ComputePipeline>,
        bind_group: wgpu::BindGroup,
        groups: [u32; 3],
        /// Keeps the bound buffers out of `Gpu::output`'s recycling until the
        /// stream is submitted, so a later-recorded stream submitted earlier
        /// cannot overwrite them.
        _held: Vec<Arc<wgpu::Buffer>>,
    },
    Clear {
        buffer: Arc<wgpu::Buffer>,
    },
    Copy {
        src: Arc<wgpu::Buffer>,
        src_offset: u64,
        dst: Arc<wgpu::Buffer>,
        dst_offset: u64,
        bytes: u64,
    },
}

/// Per-dispatch GPU durations from timestamp queries.
#[derive(Debug, Clone, Default)]
pub struct Timing {
    /// `(dispatch name, milliseconds)` in recording order.
    pub entries: Vec<(&'static str, f64)>,
}

impl Timing {
    /// Total milliseconds per label, in first-seen order.
    pub fn by_label(&self) -> Vec<(&'static str, f64)> {
        let mut out: Vec<(&'static str, f64)> = Vec::new();
        for &(label, ms) in &self.entries {
            match out.iter_mut().find(|(l, _)| *l == label) {
                Some(slot) => slot.1 += ms,
                None => out.push((label, ms)),
            }
        }
        out
    }
}

/// Records dispatches, clears and copies in order; `submit` encodes them in one
/// command buffer (one compute pass per run of dispatches; wgpu inserts the
/// barriers between dependent dispatches).
pub struct Stream<'g> {
    gpu: &'g Gpu,
    commands: Vec<Command>,
    timed: bool,
    uniforms: Vec<UniformChunk>,
}

impl<'g> Stream<'g> {
    /// An empty stream on `gpu`.
    pub fn new(gpu: &'g Gpu) -> Self {
        Stream {
            gpu,
            commands: Vec::new(),
            timed: false,
            uniforms: Vec::new(),
        }
    }

    /// A stream whose dispatches are timed with timestamp queries where the adapter has them.
    pub fn timed(gpu: &'g Gpu) -> Self {
        Stream {
            gpu,
            commands: Vec::new(),
            timed: gpu.info.timestamps,
            uniforms: Vec::new(),
        }
    }

    /// The GPU it records for.
    pub fn gpu(&self) -> &'g Gpu {
        self.gpu
    }

    /// Records one dispatch. `params` go to a uniform at binding 0 (if non-empty),
    /// `buffers` to their storage slots.
    pub fn dispatch(
        &mut self,
        label: &'static str,
        kernel: Kernel,
        params: &[u8],
        buffers: &[Binding<'_>],
        groups: [u32; 3],
    ) -> Result<()> {
        let ids: Vec<reflect::Bound> = buffers
            .iter()
            .map(|(slot, t)| (*slot, Arc::as_ptr(&t.buffer) as usize, t.buffer.size()))
            .collect();
        reflect::check_dispatch(label, &kernel.entry, &kernel.slots, params.len(), &ids)?;
        let pipeline = kernel.pipeline;
        for &g in &groups {
            if g > self.gpu.limits.max_compute_workgroups_per_dimension {
                return Err(Error::LimitTooSmall {
                    adapter: self.gpu.info.name.clone(),
                    limit: "max_compute_workgroups_per_dimension",
                    have: self.gpu.limits.max_compute_workgroups_per_dimension as u64,
                    need: g as u64,
                });
            }
        }
        if groups.contains(&0) {
            return Ok(());
        }
        let mut entries = Vec::with_capacity(buffers.len() + 1);
        let uniform = if params.is_empty() {
            None
        } else {
            Some(self.push_params(label, params))
        };
        if let Some((chunk, offset, size)) = uniform {
            entries.push(wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &self.uniforms[chunk].buffer,
                    offset,
                    size: Some(size),
                }),
            });
        }
        for (slot, tensor) in buffers {
            entries.push(wgpu::BindGroupEntry {
                binding: *slot,
                resource: tensor.buffer.as_entire_binding(),
            });
        }
        let bind_group = self
            .gpu
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &entries,
            });
        self.commands.push(Command::Dispatch {
            label,
            pipeline,
            bind_group,
            groups,
            _held: buffers.iter().map(|(_, t)| t.buffer.clone()).collect(),
        });
        Ok(())
    }

    /// Places `params`, padded to 16 bytes as uniform structs are, in the
    /// stream's parameter buffers: (buffer index, byte offset, size).
    fn push_params(
        &mut self,
        label: &'static str,
        params: &[u8],
    ) -> (usize, u64, std::num::NonZeroU64) {
        let size = (params.len().div_ceil(16) * 16) as u64;
        let align = (self.gpu.limits.min_uniform_buffer_offset_alignment as u64).max(16);
        let fits = |c: &UniformChunk| {
            (c.bytes.len() as u64).div_ceil(align) * align + size <= c.buffer.size()
        };
        if !self.uniforms.last().is_some_and(fits) {
            let buffer = self.gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: UNIFORM_CHUNK.max(size),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.uniforms.push(UniformChunk {
                buffer,
                bytes: Vec::new(),
            });
        }
        let chunk = self.uniforms.len() - 1;
        let bytes = &mut self.uniforms[chunk].bytes;
        let offset = (bytes.len() as u64).div_ceil(align) * align;
        bytes.resize(offset as usize, 0);
        bytes.extend_from_slice(params);
        bytes.resize((offset + size) as usize, 0);
        let size = std::num::NonZeroU64::new(size).expect("params are not empty");
        (chunk, offset, size)
    }

    /// Records a zero fill of the whole tensor.
    pub fn clear(&mut self, tensor: &Tensor) {
        self.commands.push(Command::Clear {
            buffer: tensor.buffer.clone(),
        });
    }

    /// Records a copy of `count` elements between tensors (element offsets).
    pub fn copy(
        &mut self,
        src: &Tensor,
        src_offset: usize,
        dst: &Tensor,
        dst_offset: usize,
        count: usize,
    ) -> Result<()> {
        let fits =
            |offset: usize, len: usize| offset.checked_add(count).is_some_and(|end| end <= len);
        if !fits(src_offset, src.len()) || !fits(dst_offset, dst.len()) {
            return Err(crate::error::shape_error(
                "copy",
                format!(
                    "{count} elements from '{}'+{src_offset} to '{}'+{dst_offset} out of range",
                    src.name, dst.name
                ),
            ));
        }
        if count > 0 {
            self.commands.push(Command::Copy {
                src: src.buffer.clone(),
                src_offset: src_offset as u64 * 4,
                dst: dst.buffer.clone(),
                dst_offset: dst_offset as u64 * 4,
                bytes: count as u64 * 4,
            });
        }
        Ok(())
    }

    /// Encodes and submits everything recorded; does not wait.
    pub fn submit(self) -> Result<()> {
        self.finish(false).map(|_| ())
    }

    /// Submits, waits, and returns the per-dispatch durations (empty without timestamp support).
    pub fn submit_and_wait(self) -> Result<Timing> {
        self.finish(true)
    }

    fn finish(self, wait: bool) -> Result<Timing> {
        let gpu = self.gpu;
        // The queue runs these writes before the command buffer below.
        for chunk in &self.uniforms {
            gpu.queue.write_buffer(&chunk.buffer, 0, &chunk.bytes);
        }
        let mut encoder = gpu.device.create_command_encoder(&Default::default());
        let dispatches = self
            .commands
            .iter()
            .filter(|c| matches!(c, Command::Dispatch { .. }))
            .count() as u32;
        let timed = self.timed && wait && dispatches > 0;
        let query_count = (dispatches * 2).min(wgpu::QUERY_SET_MAX_QUERIES);
        let queries = timed.then(|| {
            gpu.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: query_count,
            })
        });
        let mut labels = Vec::new();
        let mut i = 0;
        while i < self.commands.len() {
            match &self.commands[i] {
                Command::Dispatch { .. } => {
                    // A run of dispatches shares a pass unless timed (one pass each).
                    let writes_index = labels.len() as u32 * 2;
                    let timestamp_writes = queries
                        .as_ref()
                        .filter(|_| writes_index + 1 < query_count)
                        .map(|q| wgpu::ComputePassTimestampWrites {
                            query_set: q,
                            beginning_of_pass_write_index: Some(writes_index),
                            end_of_pass_write_index: Some(writes_index + 1),
                        });
                    let one_per_pass = timestamp_writes.is_some();
                    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: None,
                        timestamp_writes,
                    });
                    while let Some(Command::Dispatch {
                        label,
                        pipeline,
                        bind_group,
                        groups,
                        ..
                    }) = self.commands.get(i)
                    {
                        // Names the op in validation errors and GPU captures.
                        pass.insert_debug_marker(label);
                        pass.set_pipeline(pipeline);
                        pass.set_bind_group(0, bind_group, &[]);
                        pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
                        i += 1;
                        if one_per_pass {
                            labels.push(*label);
                            break;
                        }
                    }
                }
                Command::Clear { buffer } => {
                    encoder.clear_buffer(buffer, 0, None);
                    i += 1;
                }
                Command::Copy {
                    src,
                    src_offset,
                    dst,
                    dst_offset,
                    bytes,
                } => {
                    encoder.copy_buffer_to_buffer(src, *src_offset, dst, *dst_offset, *bytes);
                    i += 1;
                }
            }
        }
        let resolve = queries.as_ref().map(|q| {
            let bytes = query_count as u64 * 8;
            let resolved = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps resolved"),
                size: bytes,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            let readable = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps readback"),
                size: bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            encoder.resolve_query_set(q, 0..query_count, &resolved, 0);
            encoder.copy_buffer_to_buffer(&resolved, 0, &readable, 0, bytes);
            readable
        });
        gpu.queue.submit([encoder.finish()]);
        if !wait {
            return gpu.check_device_error().map(|_| Timing::default());
        }
        let mut timing = Timing::default();
        match resolve {
            // map_read waits for the queue, so the submission is done either way.
            Some(readable) => {
                let stamps: Vec<u64> =
                    bytemuck::pod_collect_to_vec(&gpu.map_read(&readable, "timestamps")?);
                let period_ns = gpu.queue.get_timestamp_period() as f64;
                for (k, label) in labels.iter().enumerate() {
                    let ticks = stamps[2 * k + 1].saturating_sub(stamps[2 * k]);
                    timing
                        .entries
                        .push((label, ticks as f64 * period_ns * 1e-6));
                }
            }
            None => gpu.wait()?,
        }
        Ok(timing)
    }
}
