//! Criterion benches of the shared MLP layer (1x1 convolution) at the paper
//! network's shapes: both kernel variants, forward (fresh output, as the
//! network calls it, and into a reused output) and backward (dX when the layer
//! needs it, dW, db). Throughput is counted in FLOP, so criterion's "elem/s"
//! reads as FLOP/s; a GFLOP/s table of the best iteration of each case is
//! printed at the end. Each iteration records the calls on one Stream and
//! submits and waits.
//!
//! `cargo bench --bench mlp`; a subset of layers: `MLP_BENCH_LAYERS=SA2.1,FC
//! cargo bench --bench mlp` (criterion's own filter also works, but every
//! layer's inputs would still be built).

use std::cell::RefCell;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use mechknow::gpu::{AdapterClass, DType, Gpu, Stream, Tensor};
use mechknow::ops::mlp::{self, MlpVariant};

struct Case {
    name: &'static str,
    b: usize,
    cin: usize,
    cout: usize,
    p: usize,
    /// The first layer of the network needs no dX.
    need_dx: bool,
}

// SA2 runs at B = 16: at B = 32 its activations (e.g. 67 x 16384 x 32 floats,
// 140 MB) exceed lavapipe's 128 MiB storage binding limit, so the network has
// to split the batch there anyway.
const CASES: &[Case] = &[
    Case {
        name: "SA1.1",
        b: 32,
        cin: 4,
        cout: 32,
        p: 512 * 32,
        need_dx: false,
    },
    Case {
        name: "SA1.2",
        b: 32,
        cin: 32,
        cout: 32,
        p: 512 * 32,
        need_dx: true,
    },
    Case {
        name: "SA1.3",
        b: 32,
        cin: 32,
        cout: 64,
        p: 512 * 32,
        need_dx: true,
    },
    Case {
        name: "SA2.1",
        b: 16,
        cin: 67,
        cout: 64,
        p: 256 * 64,
        need_dx: true,
    },
    Case {
        name: "SA2.2",
        b: 16,
        cin: 64,
        cout: 64,
        p: 256 * 64,
        need_dx: true,
    },
    Case {
        name: "SA2.3",
        b: 16,
        cin: 64,
        cout: 128,
        p: 256 * 64,
        need_dx: true,
    },
    Case {
        name: "FP1.1",
        b: 32,
        cin: 68,
        cout: 64,
        p: 2400,
        need_dx: true,
    },
    Case {
        name: "FP1.2",
        b: 32,
        cin: 64,
        cout: 64,
        p: 2400,
        need_dx: true,
    },
    Case {
        name: "P2400",
        b: 32,
        cin: 128,
        cout: 64,
        p: 2400,
        need_dx: true,
    },
    Case {
        name: "head",
        b: 32,
        cin: 64,
        cout: 128,
        p: 2400,
        need_dx: true,
    },
    Case {
        name: "FC",
        b: 32,
        cin: 512,
        cout: 256,
        p: 1,
        need_dx: true,
    },
];

/// Calls per submit: bounds the fresh outputs alive at once.
const CHUNK: u64 = 4;

struct Row {
    case: &'static str,
    shape: String,
    variant: MlpVariant,
    fwd: f64,
    fwd_into: f64,
    bwd: f64,
}

fn random(n: usize, seed: u32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(2654435761) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        })
        .collect()
}

/// Times `iters` calls of `op` in chunks; returns the total and updates `best`
/// (seconds per call).
fn timed(gpu: &Gpu, iters: u64, best: &RefCell<f64>, op: &dyn Fn(&mut Stream)) -> Duration {
    let mut total = Duration::ZERO;
    let mut left = iters;
    while left > 0 {
        let n = left.min(CHUNK);
        let t = Instant::now();
        let mut s = Stream::new(gpu);
        for _ in 0..n {
            op(&mut s);
        }
        s.submit_and_wait().unwrap();
        let e = t.elapsed();
        total += e;
        let per = e.as_secs_f64() / n as f64;
        let mut b = best.borrow_mut();
        *b = b.min(per);
        left -= n;
    }
    total
}

fn bench(c: &mut Criterion) {
    let gpu = Gpu::from_env().expect("benches need an adapter");
    eprintln!("adapter: {}", gpu.info);
    let mut variants = vec![MlpVariant::Tiled];
    if mlp::register_blocked_supported(&gpu) {
        variants.insert(0, MlpVariant::RegisterBlocked);
    }
    let software = gpu.info.class == AdapterClass::Software;
    let only = std::env::var("MLP_BENCH_LAYERS").ok();
    let selected = |name: &str| {
        only.as_ref()
            .is_none_or(|l| l.split(',').any(|n| n == name))
    };
    let mut rows = Vec::new();
    for case in CASES.iter().filter(|c| selected(c.name)) {
        for &variant in &variants {
            // Tiling is for GPUs; on a CPU adapter it runs at ~1 GFLOP/s, so a
            // smaller batch keeps its cases short (throughput barely depends on B).
            let b = if software && variant == MlpVariant::Tiled {
                (case.b / 16).max(1)
            } else {
                case.b
            };
            let (cin, cout, p) = (case.cin, case.cout, case.p);
            let x = gpu
                .upload_f32("x", &random(b * cin * p, 1), &[b, cin, p])
                .unwrap();
            let w = gpu
                .upload_f32("w", &random(cout * cin, 2), &[cout, cin])
                .unwrap();
            let bias = gpu.upload_f32("b", &random(cout, 3), &[cout]).unwrap();
            let dy = gpu
                .upload_f32("dy", &random(b * cout * p, 4), &[b, cout, p])
                .unwrap();
            let out = gpu.zeros("y", &[b, cout, p], DType::F32).unwrap();
            let mut s = Stream::new(&gpu);
            let y: Tensor = mlp::Linear::new(&x, &w)
                .bias(&bias)
                .relu(true)
                .variant(variant)
                .forward(&mut s)
                .unwrap();
            s.submit_and_wait().unwrap();

            let flops = mlp::flops_forward(b, cin, cout, p);
            let bwd_flops = flops * if case.need_dx { 2.0 } else { 1.0 };
            let label = format!("{variant:?}");
            let (best_fwd, best_into, best_bwd) = (
                RefCell::new(f64::MAX),
                RefCell::new(f64::MAX),
                RefCell::new(f64::MAX),
            );
            let mut group =
                c.benchmark_group(format!("mlp/{} B={b} {cin}->{cout} P={p}", case.name));
            group
                .sample_size(10)
                .warm_up_time(Duration::from_millis(500))
                .measurement_time(Duration::from_secs(2));
            group.throughput(Throughput::Elements(flops as u64));
            group.bench_function(BenchmarkId::new("forward", &label), |bch| {
                bch.iter_custom(|iters| {
                    timed(&gpu, iters, &best_fwd, &|s| {
                        mlp::Linear::new(&x, &w)
                            .bias(&bias)
                            .relu(true)
                            .variant(variant)
                            .forward(s)
                            .unwrap();
                    })
                })
            });
            group.bench_function(BenchmarkId::new("forward_into", &label), |bch| {
                bch.iter_custom(|iters| {
                    timed(&gpu, iters, &best_into, &|s| {
                        mlp::Linear::new(&x, &w)
                            .bias(&bias)
                            .relu(true)
                            .variant(variant)
                            .forward_into(s, &out)
                            .unwrap();
                    })
                })
            });
            group.throughput(Throughput::Elements(bwd_flops as u64));
            group.bench_function(BenchmarkId::new("backward", &label), |bch| {
                bch.iter_custom(|iters| {
                    timed(&gpu, iters, &best_bwd, &|s| {
                        mlp::Linear::new(&x, &w)
                            .relu(true)
                            .variant(variant)
                            .backward(s, &y, &dy, mlp::Dx::plain_if(case.need_dx))
                            .unwrap();
                    })
                })
            });
            group.finish();
            let rate = |f: f64, t: &RefCell<f64>| f / *t.borrow() * 1e-9;
            rows.push(Row {
                case: case.name,
                shape: format!("B={b} {cin}->{cout} P={p}"),
                variant,
                fwd: rate(flops, &best_fwd),
                fwd_into: rate(flops, &best_into),
                bwd: rate(bwd_flops, &best_bwd),
            });
        }
    }
    println!(
        "\nshared MLP on {} (best iteration, GFLOP/s; backward = dX + dW + db, no dX for SA1.1)",
        gpu.info
    );
    println!("| layer | shape | variant | forward | forward into reused output | backward |");
    println!("|---|---|---|---|---|---|");
    for r in rows {
        println!(
            "| {} | {} | {:?} | {:.2} | {:.2} | {:.2} |",
            r.case, r.shape, r.variant, r.fwd, r.fwd_into, r.bwd
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
