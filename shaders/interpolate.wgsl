// Feature propagation. three_nn: for each fine point, the 3 nearest coarse
// points by squared distance (ties: earlier index), weights 1/max(d^2, 1e-10)
// normalised to sum 1; slots beyond M get index 0 and weight 0.
// interpolate: out[b, off+c, n] = sum_t w[b,n,t] * F[b, c, idx[b,n,t]], or
// with flags bit 0 out = act(out + that sum) (act: ReLU if bit 1).
// Coordinates must be finite with squared distances below FAR.
// Software adapters (lavapipe) run every storage access as a loop over the
// SIMD lanes, whatever its width: the blocked kernels exist to do fewer,
// wider accesses. The batch comes from the workgroup id (no division).

struct Params {
    batch: u32,
    n: u32,        // fine points
    m: u32,        // coarse points
    c: u32,        // channels interpolated
    ctot: u32,     // channels of `out`
    offset: u32,   // first output channel
    flags: u32,    // bit 0: accumulate into out; bit 1: ReLU after accumulating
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
@group(0) @binding(10) var<storage, read> coarse4: array<vec4<f32>>;   // coarse as vec4
// Blocked interpolation (C % 4 == 0, N % 4 == 0): features transposed to
// [B, M, C] so one vec4 load fetches 4 channels of a neighbour.
@group(0) @binding(11) var<storage, read_write> ft_out: array<vec4<f32>>; // [B, M, C/4]
@group(0) @binding(12) var<storage, read> ft: array<vec4<f32>>;           // [B, M, C/4]
@group(0) @binding(13) var<storage, read> idx4: array<vec4<u32>>;         // idx as vec4
@group(0) @binding(14) var<storage, read> weight4: array<vec4<f32>>;      // weight as vec4
@group(0) @binding(15) var<storage, read_write> out4: array<vec4<f32>>;   // out as vec4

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
    var t = Top3(vec3<f32>(FAR), vec3<u32>(0u));
    let q0 = 3u * b * params.m;
    for (var m = 0u; m < params.m; m++) {
        let q = 3u * m + q0;
        t = push(t, dist2(vec3<f32>(coarse[q], coarse[q + 1u], coarse[q + 2u]), p), m);
    }
    finish(t, 3u * (b * params.n + n));
}

// Sorted top 3 (nearest first) of one fine point.
struct Top3 {
    d: vec3<f32>,
    i: vec3<u32>,
}

fn dist2(q: vec3<f32>, p: vec3<f32>) -> f32 {
    let dx = q.x - p.x;
    let dy = q.y - p.y;
    let dz = q.z - p.z;
    return dx * dx + dy * dy + dz * dz;
}

// Branch-free sorted insertion; strict '<' keeps the earlier index on ties.
fn push(t: Top3, d: f32, m: u32) -> Top3 {
    let c0 = d < t.d.x;
    let c1 = d < t.d.y;
    let c2 = d < t.d.z;
    return Top3(
        vec3<f32>(select(t.d.x, d, c0), select(t.d.y, select(d, t.d.x, c0), c1), select(t.d.z, select(d, t.d.y, c1), c2)),
        vec3<u32>(select(t.i.x, m, c0), select(t.i.y, select(m, t.i.x, c0), c1), select(t.i.z, select(m, t.i.y, c1), c2)),
    );
}

// Weights 1 / max(d^2, 1e-10) normalised; slots beyond M weigh 0 (index 0).
fn finish(t: Top3, o: u32) {
    let r0 = 1.0 / max(t.d.x, 1e-10);
    let r1 = select(0.0, 1.0 / max(t.d.y, 1e-10), params.m > 1u);
    let r2 = select(0.0, 1.0 / max(t.d.z, 1e-10), params.m > 2u);
    let norm = r0 + r1 + r2;
    nn_idx[o] = t.i.x;
    nn_idx[o + 1u] = t.i.y;
    nn_idx[o + 2u] = t.i.z;
    nn_weight[o] = r0 / norm;
    nn_weight[o + 1u] = r1 / norm;
    nn_weight[o + 2u] = r2 / norm;
}

// Blocked variants: FP fine points per invocation share every coarse load
// (storage accesses dominate on software adapters); the _vec4 one reads the
// coarse points as 3 vec4 per 4 points (M % 4 == 0).
const FP: u32 = 16u;

struct Block {
    p: array<vec3<f32>, FP>,
    t: array<Top3, FP>,
}

fn load_block(b: u32, n0: u32) -> Block {
    var k: Block;
    for (var f = 0u; f < FP; f++) {
        // Past the end: a copy of the last point, computed but never stored.
        let p0 = 3u * (b * params.n + min(n0 + f, params.n - 1u));
        k.p[f] = vec3<f32>(fine[p0], fine[p0 + 1u], fine[p0 + 2u]);
        k.t[f] = Top3(vec3<f32>(FAR), vec3<u32>(0u));
    }
    return k;
}

fn store_block(k: Block, b: u32, n0: u32) {
    for (var f = 0u; f < FP; f++) {
        if (n0 + f < params.n) {
            finish(k.t[f], 3u * (b * params.n + n0 + f));
        }
    }
}

@compute @workgroup_size(WG)
fn three_nn_blocked(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let n0 = (wid.x * WG + lid) * FP;
    if (n0 >= params.n) {
        return;
    }
    let b = wid.y;
    var k = load_block(b, n0);
    let q0 = 3u * b * params.m;
    for (var m = 0u; m < params.m; m++) {
        let q = vec3<f32>(coarse[q0 + 3u * m], coarse[q0 + 3u * m + 1u], coarse[q0 + 3u * m + 2u]);
        for (var f = 0u; f < FP; f++) {
            k.t[f] = push(k.t[f], dist2(q, k.p[f]), m);
        }
    }
    store_block(k, b, n0);
}

@compute @workgroup_size(WG)
fn three_nn_blocked_vec4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let n0 = (wid.x * WG + lid) * FP;
    if (n0 >= params.n) {
        return;
    }
    let b = wid.y;
    var k = load_block(b, n0);
    let q0 = 3u * b * (params.m / 4u);
    for (var m4 = 0u; m4 < params.m / 4u; m4++) {
        let a = coarse4[q0 + 3u * m4];
        let c = coarse4[q0 + 3u * m4 + 1u];
        let e = coarse4[q0 + 3u * m4 + 2u];
        let q = array<vec3<f32>, 4>(a.xyz, vec3<f32>(a.w, c.xy), vec3<f32>(c.zw, e.x), e.yzw);
        for (var j = 0u; j < 4u; j++) {
            for (var f = 0u; f < FP; f++) {
                k.t[f] = push(k.t[f], dist2(q[j], k.p[f]), 4u * m4 + j);
            }
        }
    }
    store_block(k, b, n0);
}

// The accumulating store's activation (flags bit 1).
fn store_act(v: f32) -> f32 {
    return select(v, max(v, 0.0), (params.flags & 2u) != 0u);
}

fn store4(o: u32, v: vec4<f32>) {
    if ((params.flags & 1u) != 0u) {
        let sum = out4[o] + v;
        out4[o] = select(sum, max(sum, vec4(0.0)), (params.flags & 2u) != 0u);
    } else {
        out4[o] = v;
    }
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
        let o = (b * params.ctot + params.offset + c) * params.n + n;
        if ((params.flags & 1u) != 0u) {
            out[o] = store_act(out[o] + v);
        } else {
            out[o] = v;
        }
    }
}

// ft[b, m, 4q .. 4q+3] = features[b, 4q .. 4q+3, m]; grid (M / WG, C / 4, B).
@compute @workgroup_size(WG)
fn transpose_features(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let m = wid.x * WG + lid;
    if (m >= params.m) {
        return;
    }
    let q = wid.y;
    let b = wid.z;
    let f = (b * params.c + 4u * q) * params.m + m;
    let stride = params.m;
    let v = vec4<f32>(features[f], features[f + stride], features[f + 2u * stride], features[f + 3u * stride]);
    ft_out[(b * params.m + m) * (params.c / 4u) + q] = v;
}

// Channel quads per invocation of interpolate_blocked.
override CQ: u32 = 4u;

// One invocation: 4 consecutive fine points x CQ channel quads; grid (N / 4 / WG, C / 4 / CQ, B).
@compute @workgroup_size(WG)
fn interpolate_blocked(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let n4 = wid.x * WG + lid;
    if (4u * n4 >= params.n) {
        return;
    }
    let b = wid.z;
    // Entries of points 4*n4 .. 4*n4+3: 12 u32 / f32 = 3 vec4 each.
    let e4 = 3u * (b * (params.n / 4u) + n4);
    let ia = idx4[e4];
    let ib = idx4[e4 + 1u];
    let ic = idx4[e4 + 2u];
    let wa = weight4[e4];
    let wb = weight4[e4 + 1u];
    let wc = weight4[e4 + 2u];
    let raw = array<vec3<u32>, 4>(ia.xyz, vec3<u32>(ia.w, ib.xy), vec3<u32>(ib.zw, ic.x), ic.yzw);
    let wraw = array<vec3<f32>, 4>(wa.xyz, vec3<f32>(wa.w, wb.xy), vec3<f32>(wb.zw, wc.x), wc.yzw);
    let last = vec3<u32>(params.m - 1u);
    let cq = params.c / 4u;
    var rows: array<vec3<u32>, 4>;
    var w: array<vec3<f32>, 4>;
    for (var f = 0u; f < 4u; f++) {
        // An index >= M contributes 0; the clamp keeps the read in range.
        rows[f] = (vec3<u32>(b * params.m) + min(raw[f], last)) * cq;
        w[f] = select(vec3<f32>(0.0), wraw[f], raw[f] <= last);
    }
    let stride = params.n / 4u;
    let q_end = min(wid.y * CQ + CQ, cq);
    for (var q = wid.y * CQ; q < q_end; q++) {
        var v: array<vec4<f32>, 4>;
        for (var f = 0u; f < 4u; f++) {
            v[f] = w[f].x * ft[rows[f].x + q] + w[f].y * ft[rows[f].y + q] + w[f].z * ft[rows[f].z + q];
        }
        // 4 points x 4 channels -> one vec4 along N per channel.
        let o = (b * params.ctot + params.offset + 4u * q) * stride + n4;
        store4(o, vec4<f32>(v[0].x, v[1].x, v[2].x, v[3].x));
        store4(o + stride, vec4<f32>(v[0].y, v[1].y, v[2].y, v[3].y));
        store4(o + 2u * stride, vec4<f32>(v[0].z, v[1].z, v[2].z, v[3].z));
        store4(o + 3u * stride, vec4<f32>(v[0].w, v[1].w, v[2].w, v[3].w));
    }
}
