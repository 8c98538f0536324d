// First shared-MLP layer of a set-abstraction stage on grouped features,
// without materialising the grouped tensor (src/ops/grouped_linear.rs):
//   y[b, o, col] = act(H[b, o, nb[b, col]] + sum_{d<3} Wxyz[o, d] rel[b, d, col]),
// H = Wf F + bias precomputed at the N source points. Indices >= N are clamped
// to N - 1, as group_points does.
//
// H is first transposed (transpose_h) to point-major quads of channels,
// ht[b, chunk, m, q] = H[b, chunk * CH + 4q .. +4, m], so one gathered vec4
// brings four channels of a point. Output channels come in chunks of CH (one
// dispatch per chunk) so that a chunk's Wxyz fits the uniform `wu`, and, with
// UNIFORM_H, one batch's chunk of H fits the uniform `hu` (one dispatch per
// batch and chunk): on lavapipe a gather from a uniform buffer is ~10x cheaper
// than from a storage buffer, whose every access with a lane-dependent offset
// runs as a loop over the 8 SIMD lanes. Stores, one vec4 of four columns per
// output channel, then dominate.

struct Params {
    b0: u32,     // first batch of this dispatch
    batches: u32, // batches in this dispatch
    n: u32,      // source points
    cols: u32,   // S * K output columns
    cout: u32,   // output channels
    chunks: u32, // channel chunks
    ch: u32,     // channels per chunk, a multiple of 4
    chunk: u32,  // this dispatch's chunk
    relu: u32,   // 1: ReLU on the output
    total: u32,  // invocations of this dispatch
    q0: u32,     // grouped_linear4_flat: first entry of flat_quads of this dispatch
    pq: u32,     // grouped_linear4_flat: quads per channel row of the flat output
}

@group(0) @binding(0) var<uniform> params: Params;
// grouped_linear1 / grouped_linear4: scalar and vec4 views of idx, rel and y.
@group(0) @binding(1) var<storage, read> idx: array<u32>;             // [B, S * K]
@group(0) @binding(2) var<storage, read> rel: array<f32>;             // [B, 3, S * K]
@group(0) @binding(3) var<storage, read_write> y: array<f32>;         // [B, Cout, S * K]
@group(0) @binding(4) var<storage, read> idx4: array<vec4<u32>>;
@group(0) @binding(5) var<storage, read> rel4: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> y4: array<vec4<f32>>;
// H quads: storage [B, chunks, N, CH / 4] (UNIFORM_H false) or this batch's chunk [N, CH / 4].
@group(0) @binding(7) var<storage, read> ht: array<vec4<f32>>;
@group(0) @binding(8) var<uniform> hu: array<vec4<f32>, 4096>;
// This chunk's Wxyz as [3, CH / 4] quads of channels (CH <= 1024).
@group(0) @binding(9) var<uniform> wu: array<vec4<f32>, 768>;
// transpose_h: H [B, Cout, N] -> ht_out; prep_w: Wxyz [Cout, 3] -> [chunks, 3, CH].
@group(0) @binding(10) var<storage, read> h: array<f32>;
@group(0) @binding(11) var<storage, read_write> ht_out: array<vec4<f32>>;
@group(0) @binding(12) var<storage, read> w_xyz: array<f32>;
@group(0) @binding(13) var<storage, read_write> w_out: array<f32>;
// grouped_linear4_flat (a compacted stage, src/ops/compact.rs): the flat
// quads to compute, cloud by cloud, and flat column -> padded column b * S * K + col.
@group(0) @binding(14) var<storage, read> flat_quads: array<u32>;
@group(0) @binding(15) var<storage, read> flat_map: array<u32>;

// H quads from the uniform block (one dispatch per batch and chunk).
override UNIFORM_H: bool = false;

// Quad q of this chunk's channels at source point m of batch b.
fn h_quad(b: u32, m: u32, q: u32) -> vec4<f32> {
    let chq = params.ch / 4u;
    if (UNIFORM_H) {
        return hu[m * chq + q];
    }
    return ht[((b * params.chunks + params.chunk) * params.n + m) * chq + q];
}

fn act(z: vec4<f32>) -> vec4<f32> {
    if (params.relu != 0u) {
        return max(z, vec4<f32>(0.0));
    }
    return z;
}

// ht_out[b, j, m, q] = H[b, j * CH + 4q + i, m] for i < 4 (0 past Cout).
@compute @workgroup_size(WG)
fn transpose_h(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.total) {
        return;
    }
    // Lanes run along m: consecutive loads of H.
    let n = params.n;
    let chq = params.ch / 4u;
    let m = id % n;
    let rest = id / n;
    let q = rest % chq;
    let bj = rest / chq; // b * chunks + j
    let j = bj % params.chunks;
    let b = bj / params.chunks;
    let c = j * params.ch + 4u * q;
    var v = vec4<f32>(0.0);
    let base = (b * params.cout + c) * n + m;
    if (c < params.cout) {
        v.x = h[base];
    }
    if (c + 1u < params.cout) {
        v.y = h[base + n];
    }
    if (c + 2u < params.cout) {
        v.z = h[base + 2u * n];
    }
    if (c + 3u < params.cout) {
        v.w = h[base + 3u * n];
    }
    ht_out[(bj * n + m) * chq + q] = v;
}

// w_out[j, d, c] = Wxyz[j * CH + c, d] (0 past Cout).
@compute @workgroup_size(WG)
fn prep_w(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.total) {
        return;
    }
    let ch = params.ch;
    let c = id % ch;
    let d = (id / ch) % 3u;
    let j = id / (3u * ch);
    let o = j * ch + c;
    var v = 0.0;
    if (o < params.cout) {
        v = w_xyz[3u * o + d];
    }
    w_out[id] = v;
}

// Four consecutive columns per invocation (S * K % 4 == 0), one vec4 store per channel.
@compute @workgroup_size(WG)
fn grouped_linear4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.total) {
        return;
    }
    let quads = params.cols / 4u;
    let b = params.b0 + id / quads;
    let col4 = id % quads;
    let c0 = params.chunk * params.ch;
    quad(b, col4, (b * params.cout + c0) * quads + col4, quads);
}

// grouped_linear4 into a compacted stage's flat [1, Cout, P] output: flat
// quad f = flat_quads[q0 + id] holds padded quad flat_map[4f] / 4 (groups
// keep whole quads), so it computes that quad and stores it at column 4f.
@compute @workgroup_size(WG)
fn grouped_linear4_flat(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.total) {
        return;
    }
    let f = flat_quads[params.q0 + id];
    let m = flat_map[4u * f];
    let b = m / params.cols;
    let col4 = (m - b * params.cols) / 4u;
    let c0 = params.chunk * params.ch;
    quad(b, col4, c0 * params.pq + f, params.pq);
}

// Channels c0 .. of this chunk at padded quad col4 of cloud b, stored as
// vec4s from y4[o], `stride` vec4s per channel.
fn quad(b: u32, col4: u32, o_first: u32, stride: u32) {
    let quads = params.cols / 4u;
    let j = min(idx4[b * quads + col4], vec4<u32>(params.n - 1u));
    let r0 = rel4[(3u * b) * quads + col4];
    let r1 = rel4[(3u * b + 1u) * quads + col4];
    let r2 = rel4[(3u * b + 2u) * quads + col4];
    let chq = params.ch / 4u;
    let c0 = params.chunk * params.ch;
    var o = o_first;
    for (var q = 0u; q < chq; q++) {
        let h0 = h_quad(b, j.x, q);
        let h1 = h_quad(b, j.y, q);
        let h2 = h_quad(b, j.z, q);
        let h3 = h_quad(b, j.w, q);
        let wx = wu[q];
        let wy = wu[chq + q];
        let wz = wu[2u * chq + q];
        // Channels 4q .. 4q + 3, unrolled (constant component indices).
        let left = params.cout - (c0 + 4u * q);
        y4[o] = act(vec4<f32>(h0.x, h1.x, h2.x, h3.x) + wx.x * r0 + wy.x * r1 + wz.x * r2);
        if (left == 1u) {
            return;
        }
        y4[o + stride] = act(vec4<f32>(h0.y, h1.y, h2.y, h3.y) + wx.y * r0 + wy.y * r1 + wz.y * r2);
        if (left == 2u) {
            return;
        }
        y4[o + 2u * stride] = act(vec4<f32>(h0.z, h1.z, h2.z, h3.z) + wx.z * r0 + wy.z * r1 + wz.z * r2);
        if (left == 3u) {
            return;
        }
        y4[o + 3u * stride] = act(vec4<f32>(h0.w, h1.w, h2.w, h3.w) + wx.w * r0 + wy.w * r1 + wz.w * r2);
        o += 4u * stride;
    }
}

// One column per invocation (any S * K).
@compute @workgroup_size(WG)
fn grouped_linear1(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.total) {
        return;
    }
    let cols = params.cols;
    let b = params.b0 + id / cols;
    let col = id % cols;
    let j = min(idx[b * cols + col], params.n - 1u);
    let r0 = rel[(3u * b) * cols + col];
    let r1 = rel[(3u * b + 1u) * cols + col];
    let r2 = rel[(3u * b + 2u) * cols + col];
    let chq = params.ch / 4u;
    let c0 = params.chunk * params.ch;
    var o = (b * params.cout + c0) * cols + col;
    for (var q = 0u; q < chq; q++) {
        let hv = h_quad(b, j, q);
        let wx = wu[q];
        let wy = wu[chq + q];
        let wz = wu[2u * chq + q];
        for (var i = 0u; i < 4u; i++) {
            if (c0 + 4u * q + i >= params.cout) {
                return;
            }
            y[o] = act(vec4<f32>(hv[i] + wx[i] * r0 + wy[i] * r1 + wz[i] * r2)).x;
            o += cols;
        }
    }
}
