// Throwaway: times the real MLP API (deleted at the end).
use mechknow::gpu::{Gpu, Stream};
use mechknow::ops::mlp::{self, MlpVariant};
use std::time::Instant;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let variant = if a[1] == "rb" { MlpVariant::RegisterBlocked } else { MlpVariant::Tiled };
    let n: Vec<usize> = a[2..7].iter().map(|s| s.parse().unwrap()).collect();
    let (b, cin, cout, p, iters) = (n[0], n[1], n[2], n[3], n[4]);
    let bwd = a.get(7).map(|s| s == "bwd").unwrap_or(false);
    let gpu = Gpu::from_env().unwrap();
    let mut seed = 1u32;
    let mut rnd = |n: usize| -> Vec<f32> {
        (0..n).map(|_| { seed = seed.wrapping_mul(1664525).wrapping_add(1013904223); (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5 }).collect()
    };
    let x = gpu.upload_f32("x", &rnd(b * cin * p), &[b, cin, p]).unwrap();
    let w = gpu.upload_f32("w", &rnd(cout * cin), &[cout, cin]).unwrap();
    let bb = gpu.upload_f32("b", &rnd(cout), &[cout]).unwrap();
    let dy = gpu.upload_f32("dy", &rnd(b * cout * p), &[b, cout, p]).unwrap();
    let mut s = Stream::new(&gpu);
    let y = mlp::linear_forward_with(&mut s, &x, &w, &bb, true, variant).unwrap();
    s.submit_and_wait().unwrap();
    let run = |k: usize| {
        let mut s = Stream::new(&gpu);
        for _ in 0..k {
            if bwd {
                mlp::linear_backward_with(&mut s, &x, &w, &y, &dy, true, true, variant).unwrap();
            } else {
                mlp::linear_forward_with(&mut s, &x, &w, &bb, true, variant).unwrap();
            }
        }
        s.submit_and_wait().unwrap();
    };
    run(1);
    {
        let mut s = Stream::timed(&gpu);
        for _ in 0..iters {
            if bwd {
                mlp::linear_backward_with(&mut s, &x, &w, &y, &dy, true, true, variant).unwrap();
            } else {
                mlp::linear_forward_with(&mut s, &x, &w, &bb, true, variant).unwrap();
            }
        }
        let t = s.submit_and_wait().unwrap();
        let f = mlp::flops_forward(b, cin, cout, p) * if bwd { 2.0 } else { 1.0 } * iters as f64;
        let tot: f64 = t.by_label().iter().map(|x| x.1).sum();
        println!("  timed: {:?} -> kernels {:.1} GFLOP/s", t.by_label(), f / (tot * 1e-3) * 1e-9);
    }
    let mut best = f64::MAX;
    for _ in 0..3 {
        let t = Instant::now();
        run(iters);
        best = best.min(t.elapsed().as_secs_f64() / iters as f64);
    }
    let f = mlp::flops_forward(b, cin, cout, p) * if bwd { 2.0 } else { 1.0 };
    println!("{:?} {} B={b} {cin}->{cout} P={p}: {:.2} ms {:.2} GFLOP/s", variant, if bwd { "bwd" } else { "fwd" }, best * 1e3, f / best * 1e-9);
}
