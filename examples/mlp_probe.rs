// Throwaway timing probe for MLP kernel experiments (deleted at the end).
use mechknow::gpu::{Gpu, Shader, Stream};
use std::time::Instant;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    batch: u32,
    cin: u32,
    cout: u32,
    p: u32,
    p4: u32,
    relu: u32,
    a: u32,
    b: u32,
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let file = &a[1];
    let entry = &a[2];
    let mode = &a[3];
    let nums: Vec<usize> = a[4..9].iter().map(|s| s.parse().unwrap()).collect();
    let (b, cin, cout, p, iters) = (nums[0], nums[1], nums[2], nums[3], nums[4]);
    let consts: Vec<(String, f64)> = a[9..]
        .iter()
        .map(|s| {
            let (k, v) = s.split_once('=').unwrap();
            (k.to_string(), v.parse().unwrap())
        })
        .collect();
    let gpu = Gpu::from_env().unwrap();
    let src: &'static str = Box::leak(std::fs::read_to_string(file).unwrap().into_boxed_str());
    let name: &'static str = Box::leak(file.clone().into_boxed_str());
    let shader = Shader {
        name,
        source: src,
        needs_subgroups: false,
    };
    let cs: Vec<(&str, f64)> = consts.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    let t0 = Instant::now();
    let pipe = gpu.pipeline(&shader, entry, &cs).unwrap();
    let compile = t0.elapsed().as_secs_f64();
    let mut seed = 1u32;
    let mut rnd = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| {
                seed = seed.wrapping_mul(1664525).wrapping_add(1013904223);
                (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
            })
            .collect()
    };
    let xs = rnd(b * cin * p);
    let ws = rnd(cout * cin);
    let bs = rnd(cout);
    let x = gpu.upload_f32("x", &xs, &[b, cin, p]).unwrap();
    let w = if std::env::var("UBO").is_ok() {
        use wgpu::util::DeviceExt;
        let buf = gpu
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("wubo"),
                contents: bytemuck::cast_slice(&{
                    let mut v = ws.clone();
                    v.resize(16384, 0.0);
                    v
                }),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            });
        mechknow::gpu::Tensor {
            buffer: std::sync::Arc::new(buf),
            shape: vec![cout, cin],
            dtype: mechknow::gpu::DType::F32,
            name: "wubo".into(),
        }
    } else {
        gpu.upload_f32("w", &ws, &[cout, cin]).unwrap()
    };
    eprintln!("max ubo {}", gpu.limits.max_uniform_buffer_binding_size);
    let bb = gpu.upload_f32("b", &bs, &[cout]).unwrap();
    let y = gpu
        .zeros("y", &[b, cout, p], mechknow::gpu::DType::F32)
        .unwrap();
    let new_layout = std::env::var("NEW").is_ok();
    let params = if new_layout {
        Params {
            batch: b as u32,
            cin: cin as u32,
            cout: cout as u32,
            p: p as u32,
            p4: p.div_ceil(4) as u32,
            relu: cin.div_ceil(4) as u32,
            a: 2,
            b: 0,
        }
    } else {
        Params {
            batch: b as u32,
            cin: cin as u32,
            cout: cout as u32,
            p: p as u32,
            p4: p.div_ceil(4) as u32,
            relu: 0,
            a: 0,
            b: 0,
        }
    };
    let p4 = p.div_ceil(4);
    // mode: pl:WG:CO  (x over vec4 points in groups of WG, y over Cout/CO) ; ol:PB:OB (x over points / PB, y over cout/OB)
    let parts: Vec<&str> = mode.split(':').collect();
    let n1: usize = parts[1].parse().unwrap();
    let n2: usize = parts[2].parse().unwrap();
    let groups = match parts[0] {
        "pl" => [p4.div_ceil(n1) as u32, cout.div_ceil(n2) as u32, b as u32],
        "pls" => [p.div_ceil(n1) as u32, cout.div_ceil(n2) as u32, b as u32],
        "ol" => [p.div_ceil(n1) as u32, cout.div_ceil(n2) as u32, b as u32],
        _ => panic!(),
    };
    let run = |n: usize| {
        let mut s = Stream::new(&gpu);
        for _ in 0..n {
            if new_layout {
                s.dispatch(
                    "probe",
                    pipe.clone(),
                    bytemuck::bytes_of(&params),
                    &[(1, &x), (2, &w), (3, &bb), (4, &x), (5, &y)],
                    groups,
                )
                .unwrap();
            } else {
                s.dispatch(
                    "probe",
                    pipe.clone(),
                    bytemuck::bytes_of(&params),
                    &[(1, &x), (2, &w), (3, &bb), (4, &y)],
                    groups,
                )
                .unwrap();
            }
        }
        s.submit_and_wait().unwrap();
    };
    run(1);
    // correctness spot check
    let got = gpu.read_f32(&y).unwrap();
    let mut maxerr = 0f32;
    let mut rng = 7usize;
    for _ in 0..2000 {
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let idx = (rng >> 20) % (b * cout * p);
        let (bi, o, pi) = (idx / (cout * p), (idx / p) % cout, idx % p);
        let mut acc = bs[o];
        for i in 0..cin {
            acc += ws[o * cin + i] * xs[(bi * cin + i) * p + pi];
        }
        maxerr = maxerr.max((acc - got[idx]).abs());
    }
    let mut dt = f64::MAX;
    let mut cpu = f64::MAX;
    for _ in 0..3 {
        let c0 = cpu_s();
        let t = Instant::now();
        run(iters);
        dt = dt.min(t.elapsed().as_secs_f64() / iters as f64);
        cpu = cpu.min((cpu_s() - c0) / iters as f64);
    }
    let flops = 2.0 * (b * cin * cout * p) as f64;
    println!(
        "{entry} {mode} B={b} {cin}->{cout} P={p} {:?}: {:.2} ms  {:.2} GFLOP/s wall, {:.2} GFLOP/s per 2 cpu-s, maxerr {maxerr:.2e} compile {:.0} ms",
        consts,
        dt * 1e3,
        flops / dt * 1e-9,
        2.0 * flops / cpu * 1e-9,
        compile * 1e3
    );
}

fn cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap();
    let rest = &s[s.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split(' ').collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}
