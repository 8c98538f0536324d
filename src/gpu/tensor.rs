use std::sync::Arc;

use wgpu::util::DeviceExt;

use super::Gpu;
use crate::error::{Error, Result};

/// Element types of [`Tensor`]s.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    /// 32-bit float.
    F32,
    /// 32-bit unsigned integer.
    U32,
}

impl DType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        4
    }
}

/// A GPU buffer with a shape and element type. Cloning shares the buffer.
#[derive(Clone, Debug)]
pub struct Tensor {
    /// The storage buffer (shared by clones).
    pub buffer: Arc<wgpu::Buffer>,
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// Element type.
    pub dtype: DType,
    /// A label for errors and GPU debuggers.
    pub name: String,
}

impl Tensor {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether it has no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Size in bytes.
    pub fn bytes(&self) -> u64 {
        (self.len() * self.dtype.size()) as u64
    }

    /// `Err` unless the tensor has exactly `shape` and `dtype`.
    pub fn expect(&self, op: &'static str, shape: &[usize], dtype: DType) -> Result<()> {
        if self.shape != shape || self.dtype != dtype {
            return Err(crate::error::shape_error(
                op,
                format!(
                    "tensor '{}' is {:?} {:?}, expected {:?} {:?}",
                    self.name, self.dtype, self.shape, dtype, shape
                ),
            ));
        }
        Ok(())
    }

    /// `Err` unless the tensor has rank `rank` and `dtype`; returns the shape.
    pub fn dims<const R: usize>(&self, op: &'static str, dtype: DType) -> Result<[usize; R]> {
        if self.shape.len() != R || self.dtype != dtype {
            return Err(crate::error::shape_error(
                op,
                format!(
                    "tensor '{}' is {:?} {:?}, expected a rank-{R} {:?} tensor",
                    self.name, self.dtype, self.shape, dtype
                ),
            ));
        }
        let mut out = [0usize; R];
        out.copy_from_slice(&self.shape);
        Ok(out)
    }
}

/// Idle recycled output memory kept for reuse before the pool is trimmed.
const OUTPUT_POOL_IDLE_BYTES: u64 = 1 << 30;

const STORAGE_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_SRC)
    .union(wgpu::BufferUsages::COPY_DST);

/// Element count of `shape`, or an error if it overflows.
fn element_count(name: &str, shape: &[usize]) -> Result<usize> {
    shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .filter(|n| n.checked_mul(4).is_some())
        .ok_or_else(|| {
            crate::error::shape_error("tensor", format!("'{name}': shape {shape:?} is too large"))
        })
}

impl Gpu {
    /// Largest storage binding: kernels index with u32 arithmetic, so never past 4 GiB.
    fn binding_limit(&self) -> u64 {
        (u32::MAX as u64)
            .min(self.limits.max_storage_buffer_binding_size)
            .min(self.limits.max_buffer_size)
    }

    fn check_size(&self, name: &str, bytes: u64) -> Result<()> {
        let limit = self.binding_limit();
        if bytes > limit {
            return Err(Error::BufferTooLarge {
                name: name.to_string(),
                bytes,
                limit,
                adapter: self.info.name.clone(),
            });
        }
        Ok(())
    }

    fn tensor_from_bytes(
        &self,
        name: &str,
        bytes: &[u8],
        shape: &[usize],
        dtype: DType,
    ) -> Result<Tensor> {
        let len: usize = shape.iter().product();
        if len * dtype.size() != bytes.len() {
            return Err(crate::error::shape_error(
                "upload",
                format!(
                    "tensor '{name}': shape {shape:?} needs {len} elements, got {}",
                    bytes.len() / 4
                ),
            ));
        }
        self.check_size(name, bytes.len() as u64)?;
        // Zero-sized bindings are invalid; keep one element of padding.
        let padded;
        let contents = if bytes.is_empty() {
            padded = [0u8; 4];
            &padded[..]
        } else {
            bytes
        };
        let buffer = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(name),
                contents,
                usage: STORAGE_USAGE,
            });
        Ok(Tensor {
            buffer: Arc::new(buffer),
            shape: shape.to_vec(),
            dtype,
            name: name.to_string(),
        })
    }

    /// A new tensor of `shape` holding `data` (its length must match).
    pub fn upload_f32(&self, name: &str, data: &[f32], shape: &[usize]) -> Result<Tensor> {
        self.tensor_from_bytes(name, bytemuck::cast_slice(data), shape, DType::F32)
    }

    /// A new u32 tensor of `shape` holding `data` (its length must match).
    pub fn upload_u32(&self, name: &str, data: &[u32], shape: &[usize]) -> Result<Tensor> {
        self.tensor_from_bytes(name, bytemuck::cast_slice(data), shape, DType::U32)
    }

    /// A zero-filled tensor (wgpu zero-initialises new buffers).
    pub fn zeros(&self, name: &str, shape: &[usize], dtype: DType) -> Result<Tensor> {
        let len = element_count(name, shape)?;
        let bytes = (len.max(1) * dtype.size()) as u64;
        self.check_size(name, bytes)?;
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(name),
            size: bytes,
            usage: STORAGE_USAGE,
            mapped_at_creation: false,
        });
        Ok(Tensor {
            buffer: Arc::new(buffer),
            shape: shape.to_vec(),
            dtype,
            name: name.to_string(),
        })
    }

    /// A uniform buffer of `vec4s` vec4s as an f32 tensor `[4 * vec4s]`, for
    /// kernels that read a block of a larger tensor through the uniform path (it
    /// is filled by copies).
    pub fn uniform_f32(&self, name: &str, vec4s: usize) -> Tensor {
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(name),
            size: (vec4s * 16) as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Tensor {
            buffer: Arc::new(buffer),
            shape: vec![vec4s * 4],
            dtype: DType::F32,
            name: name.to_string(),
        }
    }

    /// An output tensor whose contents are unspecified (recycled): for kernels
    /// that overwrite every element. Fresh buffers cost lavapipe page faults
    /// plus wgpu's zero fill (~90 ms for 128 MiB), so outputs of the same size
    /// are reused once no `Tensor` refers to them. Reuse is safe without any
    /// fence: the queue runs commands in recording order, so every command that
    /// used the old tensor runs before any command that writes the new one.
    ///
    /// Buffers come in size classes of 1/16 of a power of two (at most 12.5%
    /// over the tensor, no kernel reads past its shape): compacted stages
    /// (`ops::compact`) have a column count that changes from batch to batch,
    /// and exact sizes would allocate their tensors afresh at every step.
    pub fn output(&self, name: &str, shape: &[usize], dtype: DType) -> Result<Tensor> {
        let len = element_count(name, shape)?;
        let bytes = (len.max(1) * dtype.size()) as u64;
        self.check_size(name, bytes)?;
        let bytes = size_class(bytes).min(self.binding_limit()).max(bytes);
        let mut pool = self.output_pool.lock().unwrap_or_else(|p| p.into_inner());
        let idle = |b: &Arc<wgpu::Buffer>| Arc::strong_count(b) == 1;
        let buffer = match pool.iter().find(|b| b.size() == bytes && idle(b)) {
            Some(b) => b.clone(),
            None => {
                // Keep at most OUTPUT_POOL_IDLE_BYTES of idle buffers around.
                let idle_bytes: u64 = pool.iter().filter(|b| idle(b)).map(|b| b.size()).sum();
                if idle_bytes + bytes > OUTPUT_POOL_IDLE_BYTES {
                    pool.retain(|b| !idle(b));
                }
                let buffer = Arc::new(self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(name),
                    size: bytes,
                    usage: STORAGE_USAGE,
                    mapped_at_creation: false,
                }));
                pool.push(buffer.clone());
                buffer
            }
        };
        drop(pool);
        if self.poison_outputs {
            // Test mode: all-ones bits (NaN / u32::MAX) expose kernels that skip elements.
            self.queue
                .write_buffer(&buffer, 0, &vec![0xFF; bytes as usize]);
        }
        Ok(Tensor {
            buffer,
            shape: shape.to_vec(),
            dtype,
            name: name.to_string(),
        })
    }

    /// Bytes held by the output pool (in use and idle).
    pub fn output_pool_bytes(&self) -> u64 {
        let pool = self.output_pool.lock().unwrap_or_else(|p| p.into_inner());
        pool.iter().map(|b| b.size()).sum()
    }

    /// Overwrites a tensor's contents from the host.
    pub fn write_f32(&self, tensor: &Tensor, data: &[f32]) -> Result<()> {
        if tensor.dtype != DType::F32 || data.len() != tensor.len() {
            return Err(crate::error::shape_error(
                "write",
                format!(
                    "tensor '{}' {:?} {:?} cannot take {} f32",
                    tensor.name,
                    tensor.dtype,
                    tensor.shape,
                    data.len()
                ),
            ));
        }
        self.queue
            .write_buffer(&tensor.buffer, 0, bytemuck::cast_slice(data));
        Ok(())
    }

    fn read_bytes(&self, tensor: &Tensor) -> Result<Vec<u8>> {
        let size = tensor.bytes();
        if size == 0 {
            return Ok(Vec::new());
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(&tensor.buffer, 0, &staging, 0, size);
        self.queue.submit([encoder.finish()]);
        self.map_read(&staging, &tensor.name)
    }

    /// Maps a MAP_READ buffer once the queue is idle and copies its bytes out.
    pub(super) fn map_read(&self, buffer: &wgpu::Buffer, what: &str) -> Result<Vec<u8>> {
        let slice = buffer.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.wait()?;
        rx.recv()
            .map_err(|_| Error::Device(format!("readback of '{what}': callback never ran")))?
            .map_err(|e| Error::Device(format!("mapping '{what}' for readback failed: {e}")))?;
        let data = slice
            .get_mapped_range()
            .map_err(|e| Error::Device(format!("reading back '{what}': {e}")))?
            .to_vec();
        buffer.unmap();
        Ok(data)
    }

    /// Reads an f32 tensor back (waits for the queue).
    pub fn read_f32(&self, tensor: &Tensor) -> Result<Vec<f32>> {
        self.read_as(tensor, DType::F32, "f32")
    }

    /// Reads a u32 tensor back (waits for the queue).
    pub fn read_u32(&self, tensor: &Tensor) -> Result<Vec<u32>> {
        self.read_as(tensor, DType::U32, "u32")
    }

    /// Reads `tensor` back as `T` once it is checked to be `dtype` (named `what`).
    fn read_as<T: bytemuck::Pod>(
        &self,
        tensor: &Tensor,
        dtype: DType,
        what: &str,
    ) -> Result<Vec<T>> {
        if tensor.dtype != dtype {
            return Err(crate::error::shape_error(
                "read",
                format!("tensor '{}' is not {what}", tensor.name),
            ));
        }
        Ok(bytemuck::pod_collect_to_vec(&self.read_bytes(tensor)?))
    }
}

/// `bytes` rounded up to a multiple of 1/16 of the next power of two (and of 4).
fn size_class(bytes: u64) -> u64 {
    let step = (bytes.next_power_of_two() / 16).max(4);
    bytes.div_ceil(step) * step
}
