//! Criterion benches of the sampling/grouping kernels at the paper network's
//! shapes (B = 32, N = 2400). `mechknow bench` reports the same cases as a table.

use criterion::{criterion_group, criterion_main, Criterion};
use mechknow::commands::sample_scene::synthetic_scene;
use mechknow::gpu::{Gpu, Stream};
use mechknow::ops::fps::{self, FpsVariant};

fn bench_fps(c: &mut Criterion) {
    let gpu = Gpu::from_env().expect("benches need an adapter");
    eprintln!("adapter: {}", gpu.info);
    let (b, n) = (32, 2400);
    let (xyz, _) = synthetic_scene(b, n, 1);
    let xyz = gpu.upload_f32("xyz", &xyz, &[b, n, 3]).unwrap();
    let mut group = c.benchmark_group("fps 32x2400->512");
    group.sample_size(10);
    let mut variants = vec![("workgroup", FpsVariant::Workgroup)];
    if gpu.info.subgroups {
        variants.push(("subgroup", FpsVariant::Subgroup));
    }
    for (name, variant) in variants {
        group.bench_function(name, |bench| {
            bench.iter(|| {
                let mut s = Stream::new(&gpu);
                fps::farthest_point_sampling_with(&mut s, &xyz, 512, variant).unwrap();
                s.submit().unwrap();
                gpu.wait().unwrap();
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_fps);
criterion_main!(benches);
