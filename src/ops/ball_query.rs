//! Ball query: `xyz [B, N, 3]`, `centers [B, S, 3]` -> `[B, S, nsample]` u32 indices.
//!
//! Per centre: the first `nsample` points in index order with squared distance
//! `< radius^2` (strict), remaining slots padded with the first one found; if
//! the ball is empty, every slot holds the nearest point (ties: lowest index).

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, AdapterClass, DType, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    batch: u32,
    n: u32,
    s: u32,
    nsample: u32,
    r2: f32,
    n4: u32,
    _pad: [u32; 2],
}

/// Kernel variants (same indices); `default_variant` picks by adapter class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BallQueryVariant {
    /// One centre per invocation with early exit: hardware GPUs.
    Simple,
    /// 32 centres per invocation sharing every point load, hits as bit masks:
    /// software adapters (lavapipe: 12x faster than `Simple` at SA1 shapes).
    Blocked,
}

/// The variant for the adapter's class.
pub fn default_variant(stream: &Stream) -> BallQueryVariant {
    match stream.gpu().class() {
        AdapterClass::Software => BallQueryVariant::Blocked,
        AdapterClass::Hardware => BallQueryVariant::Simple,
    }
}

const WG_SIMPLE: u32 = 64;
const WG_BLOCKED: u32 = 16;
/// Centres per invocation of the blocked kernel.
const BLOCK: usize = 32;

/// Loop iterations of one invocation at worst (empty balls, or balls that
/// fill only at the last point). Simple: the scan of the `n` points, the
/// nearest-point scan, and the `nsample` slots. Blocked (32 centres): per
/// chunk of 32 points its 8 point quads, one nearest-point scan of `n / 4`
/// quads for all 32 centres, and per centre its `nsample` slots (drained or
/// padded) and its finish step.
pub fn iterations(variant: BallQueryVariant, n: usize, nsample: usize) -> usize {
    match variant {
        BallQueryVariant::Simple => 2 * n + nsample,
        BallQueryVariant::Blocked => {
            n.div_ceil(BLOCK) * (1 + BLOCK / 4) + n.div_ceil(4) + BLOCK * (nsample + 1)
        }
    }
}

/// `preferred`, or Simple where only Simple fits the loop `budget` (the blocked
/// kernel drains and pads 32 balls in one invocation: with large balls one
/// centre per invocation fits where it does not).
pub fn variant_within(
    preferred: BallQueryVariant,
    n: usize,
    nsample: usize,
    budget: Option<usize>,
) -> BallQueryVariant {
    let fits = |v| budget.is_none_or(|budget| iterations(v, n, nsample) <= budget);
    if !fits(preferred) && fits(BallQueryVariant::Simple) {
        BallQueryVariant::Simple
    } else {
        preferred
    }
}

/// Checks shapes and parameters; returns `(B, N, S)`.
pub fn validate(
    op: &'static str,
    xyz: &Tensor,
    centers: &Tensor,
    radius: f32,
    nsample: usize,
) -> Result<(usize, usize, usize)> {
    let [b, n, three] = xyz.dims::<3>(op, DType::F32)?;
    if three != 3 {
        return Err(shape_error(
            op,
            format!("points must be [B, N, 3], got {:?}", xyz.shape),
        ));
    }
    let [bc, s, three] = centers.dims::<3>(op, DType::F32)?;
    if three != 3 || bc != b {
        return Err(shape_error(
            op,
            format!(
                "centers must be [B = {b}, S, 3] like the points {:?}, got {:?}",
                xyz.shape, centers.shape
            ),
        ));
    }
    if b == 0 || n == 0 || s == 0 {
        return Err(shape_error(
            op,
            format!(
                "empty input: points {:?}, centers {:?}",
                xyz.shape, centers.shape
            ),
        ));
    }
    if nsample == 0 {
        return Err(shape_error(
            op,
            "nsample = 0: need at least one neighbour per centre",
        ));
    }
    if !(radius.is_finite() && radius > 0.0) {
        return Err(shape_error(
            op,
            format!("radius = {radius} must be finite and > 0"),
        ));
    }
    // Indices are u32 and the kernel's linear ids too.
    if n > u32::MAX as usize || b * s * nsample > u32::MAX as usize {
        return Err(shape_error(
            op,
            format!("{b} x {s} x {nsample} output is too large for u32 indexing"),
        ));
    }
    Ok((b, n, s))
}

/// Records the ball query; returns `[B, S, nsample]` u32 indices into each cloud.
pub fn ball_query(
    stream: &mut Stream,
    xyz: &Tensor,
    centers: &Tensor,
    radius: f32,
    nsample: usize,
) -> Result<Tensor> {
    let n = xyz.shape.get(1).copied().unwrap_or(0);
    let budget = stream.gpu().loop_budget();
    let variant = variant_within(default_variant(stream), n, nsample, budget);
    ball_query_with(stream, xyz, centers, radius, nsample, variant)
}

/// `ball_query` with the variant given.
pub fn ball_query_with(
    stream: &mut Stream,
    xyz: &Tensor,
    centers: &Tensor,
    radius: f32,
    nsample: usize,
    variant: BallQueryVariant,
) -> Result<Tensor> {
    const OP: &str = "ball_query";
    let (b, n, s) = validate(OP, xyz, centers, radius, nsample)?;
    let gpu = stream.gpu();
    gpu.check_loops(
        OP,
        || format!("{variant:?} at N = {n} points, nsample = {nsample}"),
        iterations(variant, n, nsample),
    )?;
    let out = gpu.output("ball_query.idx", &[b, s, nsample], DType::U32)?;
    let n4 = n.next_multiple_of(4);
    let params = Params {
        batch: b as u32,
        n: n as u32,
        s: s as u32,
        nsample: nsample as u32,
        r2: radius * radius,
        n4: n4 as u32,
        _pad: [0; 2],
    };
    let params = bytemuck::bytes_of(&params);
    match variant {
        BallQueryVariant::Simple => {
            let pipeline = gpu.pipeline(
                &shaders::BALL_QUERY,
                "ball_query",
                &[("WG", WG_SIMPLE as f64)],
            )?;
            let mut groups = grid_1d(s, WG_SIMPLE);
            groups[2] = b as u32;
            stream.dispatch(
                OP,
                pipeline,
                params,
                &[(1, xyz), (2, centers), (3, &out)],
                groups,
            )?;
        }
        BallQueryVariant::Blocked => {
            // vec4 loads need every cloud to start on a 16-byte boundary:
            // pad clouds to a multiple of 4 points (the kernel masks the padding).
            let packed = if n4 == n {
                xyz.clone()
            } else {
                let padded = gpu.zeros("ball_query.xyz_padded", &[b, n4, 3], DType::F32)?;
                for bi in 0..b {
                    stream.copy(xyz, bi * n * 3, &padded, bi * n4 * 3, n * 3)?;
                }
                padded
            };
            let pipeline = gpu.pipeline(
                &shaders::BALL_QUERY,
                "ball_query_blocked",
                &[("WG", WG_BLOCKED as f64)],
            )?;
            let mut groups = grid_1d(s.div_ceil(BLOCK), WG_BLOCKED);
            groups[2] = b as u32;
            stream.dispatch(
                OP,
                pipeline,
                params,
                &[(2, centers), (3, &out), (4, &packed)],
                groups,
            )?;
        }
    }
    Ok(out)
}

/// CPU twin of the ball query.
pub mod cpu {
    fn dist2(p: &[f32], c: &[f32]) -> f32 {
        let (dx, dy, dz) = (p[0] - c[0], p[1] - c[1], p[2] - c[2]);
        dx * dx + dy * dy + dz * dz
    }

    /// CPU twin of the ball-query kernel: identical indices, `[B, S, nsample]`.
    pub fn ball_query(
        xyz: &[f32],
        centers: &[f32],
        batch: usize,
        n: usize,
        s: usize,
        radius: f32,
        nsample: usize,
    ) -> Vec<u32> {
        assert_eq!(xyz.len(), batch * n * 3);
        assert_eq!(centers.len(), batch * s * 3);
        let r2 = radius * radius;
        let mut out = Vec::with_capacity(batch * s * nsample);
        for b in 0..batch {
            let pts = &xyz[b * n * 3..(b + 1) * n * 3];
            for c in centers[b * s * 3..(b + 1) * s * 3].chunks_exact(3) {
                let start = out.len();
                for j in 0..n {
                    if dist2(&pts[3 * j..3 * j + 3], c) < r2 {
                        out.push(j as u32);
                        if out.len() - start == nsample {
                            break;
                        }
                    }
                }
                let first = if out.len() > start {
                    out[start]
                } else {
                    let mut best = dist2(&pts[0..3], c);
                    let mut best_j = 0;
                    for j in 1..n {
                        let d = dist2(&pts[3 * j..3 * j + 3], c);
                        if d < best {
                            best = d;
                            best_j = j as u32;
                        }
                    }
                    best_j
                };
                out.resize(start + nsample, first);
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
    fn ball_query_accepts_clouds_up_to_the_loop_budget() {
        use BallQueryVariant::*;
        let at = |v, n, k| iterations(v, n, k);
        edge(
            "ball_query",
            at(Blocked, 110_944, 32),
            at(Blocked, 110_945, 32),
        );
        edge(
            "ball_query",
            at(Blocked, 51_200, 1_024),
            at(Blocked, 51_201, 1_024),
        );
        edge("ball_query", at(Simple, 29_984, 32), at(Simple, 29_985, 32));
    }

    #[test]
    fn large_balls_fall_back_to_one_centre_per_invocation_where_that_fits() {
        use BallQueryVariant::*;
        let within = |n, k| variant_within(Blocked, n, k, Some(BUDGET));
        assert_eq!(within(2_400, 32), Blocked);
        // 32 balls of 1024 slots (32800 iterations) and 40000 points: Blocked
        // needs 32800 + 21250, so it stays; past 51200 points only Simple
        // could, and it cannot either, so Blocked is kept for the error.
        assert_eq!(within(40_000, 1_024), Blocked);
        assert_eq!(within(60_000, 1_024), Blocked);
        // 1900 slots: 32 balls exceed the budget at any N, one ball does not.
        assert_eq!(within(2_400, 1_900), Simple);
        assert_eq!(variant_within(Blocked, 1 << 20, 1_900, None), Blocked);
    }
}
