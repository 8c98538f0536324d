//! The adapter's multiply-add ceiling (`shaders/fma_ceiling.wgsl`), measured
//! next to every benchmark: a software adapter's speed follows the machine's
//! load, and on a shared 2-core VM the same build measured 2.5x apart within
//! an hour (2026-12-14), so a figure means little without the ceiling of its
//! minutes.

use std::time::Instant;

use bytemuck::{Pod, Zeroable};

use super::{shaders, DType, Gpu, Stream, Tensor};
use crate::error::Result;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    iterations: u32,
    _pad: [u32; 3],
}

const WG: usize = shaders::FMA_CEILING_WG as usize;
/// FLOP per invocation and loop iteration: 4 chains of vec4 multiply-adds.
pub const FLOP_PER_ITERATION: f64 = 32.0;

/// Records one dispatch of `invocations` (a multiple of 64) running
/// `iterations` steps each; `out` `[invocations, 4]` receives their sums.
pub fn record(stream: &mut Stream, out: &Tensor, iterations: u32) -> Result<()> {
    const OP: &str = "fma_ceiling";
    let [n, four] = out.dims::<2>(OP, DType::F32)?;
    if four != 4 || n == 0 || !n.is_multiple_of(WG) {
        return Err(crate::error::shape_error(
            OP,
            format!("out must be [64 k, 4], got {:?}", out.shape),
        ));
    }
    let pipeline = stream
        .gpu()
        .pipeline(&shaders::FMA_CEILING, "fma_ceiling", &[])?;
    let params = Params {
        iterations,
        _pad: [0; 3],
    };
    stream.dispatch(
        OP,
        pipeline,
        bytemuck::bytes_of(&params),
        &[(1, out)],
        [(n / WG) as u32, 1, 1],
    )
}

/// GFLOP/s of the ceiling kernel: median of `runs` timed runs (after one
/// warm-up) of 8 dispatches of 4096 invocations x 4096 iterations (4.3 GFLOP).
pub fn measure(gpu: &Gpu, runs: usize) -> Result<f64> {
    let (invocations, iterations, dispatches) = (4096, 4096u32, 8);
    let out = gpu.zeros("fma_ceiling.out", &[invocations, 4], DType::F32)?;
    let mut times = Vec::with_capacity(runs);
    for i in 0..=runs.max(1) {
        let started = Instant::now();
        let mut stream = Stream::new(gpu);
        for _ in 0..dispatches {
            record(&mut stream, &out, iterations)?;
        }
        stream.submit()?;
        gpu.wait()?;
        if i > 0 {
            times.push(started.elapsed().as_secs_f64());
        }
    }
    times.sort_by(f64::total_cmp);
    let flop = (invocations * dispatches) as f64 * iterations as f64 * FLOP_PER_ITERATION;
    Ok(flop / times[times.len() / 2] / 1e9)
}

/// CPU twin of the FMA ceiling kernel.
pub mod cpu {
    /// CPU twin: the sums invocation `i` stores after `iterations` steps.
    pub fn fma_chains(i: u32, iterations: u32) -> [f32; 4] {
        let mut sum = [0f32; 4];
        for c in 0..4 {
            for (lane, s) in sum.iter_mut().enumerate() {
                let mut x = (i % 256) as f32 / 256.0 + c as f32 / 8.0 + lane as f32 / 64.0;
                for _ in 0..iterations {
                    x = x.mul_add(0.999, 0.001);
                }
                *s += x;
            }
        }
        sum
    }
}
