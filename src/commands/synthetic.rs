//! Synthetic scenes for benchmarks.

/// A deterministic object-pair-like scene: B clouds of N points on two spheres
/// (radii 5 and 7 cm, 30 cm apart), so neighbourhood sizes at the paper's radii are realistic.
pub fn synthetic_scene(batch: usize, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let mut xyz = Vec::with_capacity(batch * n * 3);
    let mut flag = Vec::with_capacity(batch * n);
    for _ in 0..batch {
        for i in 0..n {
            let first = i < n / 2;
            let (r, cx) = if first { (0.05, -0.15) } else { (0.07, 0.15) };
            let z = 2.0 * next() - 1.0;
            let phi = std::f32::consts::TAU * next();
            let s = (1.0 - z * z).max(0.0).sqrt();
            xyz.extend_from_slice(&[cx + r * s * phi.cos(), r * s * phi.sin(), r * z]);
            flag.push(if first { 1.0 } else { 0.0 });
        }
    }
    (xyz, flag)
}
