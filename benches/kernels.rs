//! Criterion benches of the sampling, grouping, pooling and interpolation
//! kernels at the paper network's shapes (B = 32, N = 2400). `mechknow bench`
//! reports the same cases (and the shared MLP) as one table; benches/mlp.rs
//! covers the shared MLP in detail.

use criterion::{criterion_group, criterion_main, Criterion};
use mechknow::commands::synthetic::synthetic_scene;
use mechknow::gpu::{DType, Gpu, Stream, Tensor};
use mechknow::ops::fps::{self, FpsVariant};
use mechknow::ops::{ball_query, group, interpolate, pool};

const B: usize = 32;
const N: usize = 2400;

struct Inputs {
    gpu: Gpu,
    xyz: Tensor,
    flag: Tensor,
    centers: Tensor,
}

fn inputs() -> Inputs {
    let gpu = Gpu::from_env().expect("benches need an adapter");
    eprintln!("adapter: {}", gpu.info);
    let (xyz, flag) = synthetic_scene(B, N, 1);
    let xyz = gpu.upload_f32("xyz", &xyz, &[B, N, 3]).unwrap();
    let flag = gpu.upload_f32("flag", &flag, &[B, 1, N]).unwrap();
    let mut s = Stream::new(&gpu);
    let idx = fps::farthest_point_sampling(&mut s, &xyz, 512).unwrap();
    let centers = group::gather_points(&mut s, &xyz, &idx).unwrap();
    s.submit().unwrap();
    Inputs {
        gpu,
        xyz,
        flag,
        centers,
    }
}

/// One run: record on a fresh stream, submit, wait.
fn run(gpu: &Gpu, record: impl Fn(&mut Stream)) {
    let mut s = Stream::new(gpu);
    record(&mut s);
    s.submit().unwrap();
    gpu.wait().unwrap();
}

fn kernels(c: &mut Criterion) {
    let inp = inputs();
    let g = &inp.gpu;
    let mut group_ = c.benchmark_group("paper shapes B=32 N=2400");
    group_.sample_size(10);

    let mut variants = vec![("fps 2400->512 workgroup", FpsVariant::Workgroup)];
    if g.info.subgroups {
        variants.push(("fps 2400->512 subgroup", FpsVariant::Subgroup));
    }
    for (name, variant) in variants {
        group_.bench_function(name, |b| {
            b.iter(|| {
                run(g, |s| {
                    drop(fps::farthest_point_sampling_with(s, &inp.xyz, 512, variant).unwrap())
                })
            })
        });
    }
    group_.bench_function("ball_query sa1 r0.02 k32", |b| {
        b.iter(|| {
            run(g, |s| {
                drop(ball_query::ball_query(s, &inp.xyz, &inp.centers, 0.02, 32).unwrap())
            })
        })
    });
    let mut s = Stream::new(g);
    let idx = ball_query::ball_query(&mut s, &inp.xyz, &inp.centers, 0.02, 32).unwrap();
    s.submit().unwrap();
    group_.bench_function("group sa1 (3+1) 512x32", |b| {
        b.iter(|| {
            run(g, |s| {
                drop(group::group_points(s, &inp.xyz, &inp.centers, Some(&inp.flag), &idx).unwrap())
            })
        })
    });
    let pooled = g.zeros("pool_in", &[B, 64, 512 * 32], DType::F32).unwrap();
    group_.bench_function("max_pool sa1 64x512x32", |b| {
        b.iter(|| run(g, |s| drop(pool::max_pool(s, &pooled, 32).unwrap())))
    });
    let coarse = g.zeros("coarse", &[B, 128, 512], DType::F32).unwrap();
    group_.bench_function("three_nn+interpolate fp1 2400<-512 128ch", |b| {
        b.iter(|| {
            run(g, |s| {
                let (i, w) = interpolate::three_nn(s, &inp.xyz, &inp.centers).unwrap();
                drop(interpolate::interpolate_new(s, &coarse, &i, &w).unwrap());
            })
        })
    });
    group_.finish();
}

/// Issue 3 target: 10 partial views of a 100,000-point instance in <= 0.6 s.
fn views(c: &mut Criterion) {
    use mechknow::data::views::{fixtures, partial_views, ViewConfig};
    let gpu = Gpu::from_env().expect("benches need an adapter");
    let mesh = fixtures::uv_sphere("bench_sphere", 0.1, 70, 72);
    let cloud = mechknow::data::surface::sample_surface(&mesh, 100_000, 0).unwrap();
    let config = ViewConfig::default();
    let mut group = c.benchmark_group("views");
    group.sample_size(10);
    group.bench_function("10 views, 100k points, 9936-triangle sphere", |b| {
        b.iter(|| partial_views(&gpu, &mesh, &cloud, &config, 0).unwrap())
    });
    group.finish();
}

criterion_group!(benches, kernels, views);
criterion_main!(benches);
