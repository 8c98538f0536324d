// Throwaway: cost of allocating + first-touching output buffers on lavapipe.
use mechknow::gpu::{DType, Gpu, Stream};
use std::time::Instant;
fn main() {
    let gpu = Gpu::from_env().unwrap();
    for _ in 0..3 {
        let t = Instant::now();
        let mut s = Stream::new(&gpu);
        let mut keep = vec![];
        for _ in 0..4 {
            let y = gpu.zeros("y", &[32, 32, 16384], DType::F32).unwrap();
            s.clear(&y);
            keep.push(y);
        }
        s.submit_and_wait().unwrap();
        println!("4 x 64 MiB zeros+clear: {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let mut s = Stream::new(&gpu);
        for y in &keep { s.clear(y); }
        s.submit_and_wait().unwrap();
        println!("4 x 64 MiB clear (warm): {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    }
}
