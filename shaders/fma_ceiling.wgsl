// The FMA ceiling of the adapter, for calibrating benchmarks: each invocation
// runs 4 independent vec4 chains x <- fma(x, A, B) (32 FLOP per iteration)
// and stores their sum, so nothing is dead code. No memory traffic inside the
// loop: the rate is the adapter's multiply-add throughput. A = 0.999 and
// B = 0.001 draw every chain towards 1 (no overflow, no denormals).
// `iterations` stays under lavapipe's 65535 loop iterations per invocation.

struct Params {
    iterations: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> out: array<vec4<f32>>;

const A: f32 = 0.999;
const B: f32 = 0.001;

// Chain c of invocation i starts at (i % 256) / 256 + c / 8 + (0, 1, 2, 3) / 64.
fn start(i: u32, c: u32) -> vec4<f32> {
    return vec4(f32(i % 256u) / 256.0 + f32(c) / 8.0) + vec4(0.0, 1.0, 2.0, 3.0) / 64.0;
}

@compute @workgroup_size(WG)
fn fma_ceiling(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let a = vec4(A);
    let b = vec4(B);
    var x0 = start(i, 0u);
    var x1 = start(i, 1u);
    var x2 = start(i, 2u);
    var x3 = start(i, 3u);
    for (var k = 0u; k < params.iterations; k++) {
        x0 = fma(x0, a, b);
        x1 = fma(x1, a, b);
        x2 = fma(x2, a, b);
        x3 = fma(x3, a, b);
    }
    out[i] = x0 + x1 + x2 + x3;
}
