// Feature propagation. three_nn: for each fine point, the 3 nearest coarse
// points by squared distance (ties: earlier index), weights 1/max(d^2, 1e-10)
// normalised to sum 1; slots beyond M get index 0 and weight 0.
// interpolate: out[b, off+c, n] = sum_t w[b,n,t] * F[b, c, idx[b,n,t]].
// The batch (and channel block) come from the workgroup id, so the coarse /
// feature row addresses are uniform across the SIMD lanes of a workgroup.

struct Params {
    batch: u32,
    n: u32,        // fine points
    m: u32,        // coarse points
    c: u32,        // channels interpolated
    ctot: u32,     // channels of `out`
    offset: u32,   // first output channel
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> fine: array<f32>;             // [B, N, 3]
@group(0) @binding(2) var<storage, read> coarse: array<f32>;           // [B, M, 3]
@group(0) @binding(3) var<storage, read_write> nn_idx: array<u32>;     // [B, N, 3]
@group(0) @binding(4) var<storage, read_write> nn_weight: array<f32>;  // [B, N, 3]

@group(0) @binding(5) var<storage, read> features: array<f32>;         // [B, C, M]
@group(0) @binding(6) var<storage, read> idx: array<u32>;              // [B, N, 3]
@group(0) @binding(7) var<storage, read> weight: array<f32>;           // [B, N, 3]
@group(0) @binding(8) var<storage, read_write> out: array<f32>;        // [B, Ctot, N]

const WG: u32 = 64u;
// Larger than any squared distance of sane coordinates; never selected over a real point.
const FAR: f32 = 3.0e38;

@compute @workgroup_size(WG)
fn three_nn(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let n = wid.x * WG + lid;
    if (n >= params.n) {
        return;
    }
    let b = wid.y;
    let p0 = 3u * (b * params.n + n);
    let p = vec3<f32>(fine[p0], fine[p0 + 1u], fine[p0 + 2u]);
    var d0 = FAR;
    var d1 = FAR;
    var d2 = FAR;
    var i0 = 0u;
    var i1 = 0u;
    var i2 = 0u;
    let q0 = 3u * b * params.m;
    for (var m = 0u; m < params.m; m++) {
        let q = 3u * m + q0;
        let dx = coarse[q] - p.x;
        let dy = coarse[q + 1u] - p.y;
        let dz = coarse[q + 2u] - p.z;
        let d = dx * dx + dy * dy + dz * dz;
        // Branch-free sorted insertion; strict '<' keeps the earlier index on ties.
        let c0 = d < d0;
        let c1 = d < d1;
        let c2 = d < d2;
        d2 = select(d2, select(d, d1, c1), c2);
        i2 = select(i2, select(m, i1, c1), c2);
        d1 = select(d1, select(d, d0, c0), c1);
        i1 = select(i1, select(m, i0, c0), c1);
        d0 = select(d0, d, c0);
        i0 = select(i0, m, c0);
    }
    let r0 = 1.0 / max(d0, 1e-10);
    let r1 = select(0.0, 1.0 / max(d1, 1e-10), params.m > 1u);
    let r2 = select(0.0, 1.0 / max(d2, 1e-10), params.m > 2u);
    let norm = r0 + r1 + r2;
    let o = 3u * (b * params.n + n);
    nn_idx[o] = i0;
    nn_idx[o + 1u] = i1;
    nn_idx[o + 2u] = i2;
    nn_weight[o] = r0 / norm;
    nn_weight[o + 1u] = r1 / norm;
    nn_weight[o + 2u] = r2 / norm;
}

// Channels per invocation: the three indices and weights are loaded once for CB channels.
override CB: u32 = 4u;

@compute @workgroup_size(WG)
fn interpolate(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let n = wid.x * WG + lid;
    if (n >= params.n) {
        return;
    }
    let b = wid.z;
    let e = 3u * (b * params.n + n);
    // An index >= M contributes 0 (as in the backward gather); the clamp keeps the read in range.
    let last = params.m - 1u;
    let i0 = min(idx[e], last);
    let i1 = min(idx[e + 1u], last);
    let i2 = min(idx[e + 2u], last);
    let w0 = select(0.0, weight[e], idx[e] <= last);
    let w1 = select(0.0, weight[e + 1u], idx[e + 1u] <= last);
    let w2 = select(0.0, weight[e + 2u], idx[e + 2u] <= last);
    let c_end = min(wid.y * CB + CB, params.c);
    for (var c = wid.y * CB; c < c_end; c++) {
        let f = (b * params.c + c) * params.m;
        let v = w0 * features[f + i0] + w1 * features[f + i1] + w2 * features[f + i2];
        out[(b * params.ctot + params.offset + c) * params.n + n] = v;
    }
}
