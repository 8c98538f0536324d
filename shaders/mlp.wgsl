// Shared MLP (1x1 convolution), register-blocked kernels for software adapters
// (lavapipe). Forward: Y[b, o, p] = act(sum_k W[o, k] X[b, k, p] + bias[o]) with
// channel-major X [B, K, P]; the same kernel computes dX = W^T dZ (W transposed
// by the host, MASK applies the ReLU derivative on load). mlp_dw_* computes the
// split-K partial sums of dW and db.
//
// Why this shape: on lavapipe (Mesa 22.3) every storage-buffer access whose
// offset is not a compile-time constant runs as a branchy loop over the 8 SIMD
// lanes (~250 instructions per vec4), so these loads and stores, not FMAs,
// bound the kernel. A lane owns 4 points (a vec4) and 8 * NB output channels.
// The 8 lanes of a subgroup each load one W row chunk (a vec4 along K) and
// share it with subgroupBroadcast: one W load feeds 8 lanes x 32 FMAs, one X
// load 8 * NB outputs. W comes from a uniform buffer, whose non-uniform loads
// lavapipe compiles to straight-line gathers (~10x cheaper than the storage
// loop). No workgroup memory, no barriers. Needs subgroups whose size is a
// multiple of 8 (lavapipe: 8) and 64 KiB uniform bindings.
//
// Bindings are shared by slot: the vec4 entries (P % 4 == 0) and the scalar
// ones (any P; 4 points per lane gathered by scalar loads) declare the same
// slots with different element types.

struct Params {
    batch: u32,
    k: u32,     // input channels (reduction length)
    n: u32,     // output channels
    p: u32,     // points
    p4: u32,    // ceil(p / 4)
    k4: u32,    // row length of wu in vec4s: K padded to a multiple of 4 with zeros
    flags: u32, // bit 0: ReLU on the output, bit 1: add bias
    o_base: u32, // first output row of this dispatch (row 0 of wu)
    o_end: u32,  // end of this dispatch's rows (<= n)
    groups: u32, // mlp_max_pool: groups per cloud (S); p = S * nsample
    nsample: u32, // mlp_max_pool: columns per group (K), a multiple of 4
    drop_key: u32,       // DROPOUT: pcg(seed)
    drop_threshold: u32, // DROPOUT: floor(rate * 2^32)
    drop_scale: f32,     // DROPOUT: 1 / (1 - rate)
    classes: u32,        // mlp_v4_logits: C, the rows of G (<= 8)
    // mlp_max_pool on a range of a compacted stage (src/ops/compact.rs):
    // group q is columns p_base + q * K / 4 .. (vec4s) and pools into
    // element (b * n + o) * g_stride + g_base + q. Whole stage: 0, S, 0.
    g_base: u32,
    g_stride: u32,
    p_base: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x4: array<vec4<f32>>;       // [B, K, P/4]
@group(0) @binding(1) var<storage, read> x1: array<f32>;             // [B, K, P]
@group(0) @binding(2) var<uniform> wu: array<vec4<f32>, 4096>;      // rows o_base.. of W, K4 vec4s each
@group(0) @binding(3) var<storage, read> bias: array<f32>;           // [N], or a dummy
@group(0) @binding(4) var<storage, read> mask4: array<vec4<f32>>;    // [B, K, P/4], MASK only
@group(0) @binding(4) var<storage, read> mask1: array<f32>;
@group(0) @binding(5) var<storage, read_write> y4: array<vec4<f32>>; // [B, N, P/4]
@group(0) @binding(5) var<storage, read_write> y1: array<f32>;       // [B, N, P]
@group(0) @binding(6) var<storage, read_write> argmax: array<u32>;   // mlp_max_pool: [B, N, S]
@group(0) @binding(7) var<storage, read> omask4: array<vec4<f32>>;   // [B, N, P/4], OUT_MASK only
@group(0) @binding(7) var<storage, read> omask1: array<f32>;
@group(0) @binding(8) var<storage, read> glog4: array<vec4<f32>>;   // [B, C, P/4], *_logits only
@group(0) @binding(10) var<uniform> w1u: array<vec4<f32>, 4096>;    // [K][2], *_logits only

// Output blocks of 8 channels per invocation (1..8), set per layer by the host.
override NB: u32 = 4u;
// Lanes per workgroup of mlp_v4 / mlp_v1 (8..64, a multiple of the subgroup
// size), set by the host to cover P/4 with little waste: lanes past P/4 run
// the whole reduction for nothing (their broadcasts feed the others), which
// halved the throughput of P = 128 layers at 64 lanes, and FC layers (P = 1)
// ran 64 lanes for one.
override WG: u32 = 64u;
// Input is X * (mask > 0): the ReLU backward applied to dY while computing dX.
override MASK: bool = false;
// Output is Y * (omask > 0): dX leaves already multiplied by the ReLU
// derivative of the layer below, so that layer's kernels read no mask and
// no separate masking pass runs (a store and two loads of [B, N, P] saved).
override OUT_MASK: bool = false;
// Output is dropout(act(W X + b)) with dropout_mask.wgsl's mask over the flat
// index of Y, exactly as dropout.wgsl would apply it after this kernel: the
// separate pass (a load and a store of Y) disappears.
override DROPOUT: bool = false;
// mlp_v4_logits and mlp_dw_v4_logits (the dX and dW of a function head's
// hidden layer) are mlp_v4 and mlp_dw_v4 whose input dZ is not read from
// memory but computed on load as (mask > 0) * (V G), with G [B, C, P] the
// logits' gradient (binding 8) and V [K, 8] (binding 10; C <= 8,
// zero-padded) the output layer's transposed and scaled weights: the
// multiply-adds of mlp_v4 computing V G, in the same order, so the values
// equal those of storing dZ and loading it, bit for bit. The [B, K, P] dZ
// (K = 128 hidden channels at 2400 points) is never stored, nor read back
// twice. Separate entry points, not an override: a branch on one in the
// shared kernels doubled their compile times on lavapipe.

struct Acc8 {
    a0: vec4<f32>,
    a1: vec4<f32>,
    a2: vec4<f32>,
    a3: vec4<f32>,
    a4: vec4<f32>,
    a5: vec4<f32>,
    a6: vec4<f32>,
    a7: vec4<f32>,
}

fn fma4(w: vec4<f32>, x0: vec4<f32>, x1: vec4<f32>, x2: vec4<f32>, x3: vec4<f32>, a: vec4<f32>) -> vec4<f32> {
    return fma(vec4(w.w), x3, fma(vec4(w.z), x2, fma(vec4(w.y), x1, fma(vec4(w.x), x0, a))));
}

// Lane j of the subgroup holds W[row j][k..k+4] in `wv`; accumulates all 8 rows.
fn step8(acc: Acc8, wv: vec4<f32>, x0: vec4<f32>, x1: vec4<f32>, x2: vec4<f32>, x3: vec4<f32>) -> Acc8 {
    var r = acc;
    r.a0 = fma4(subgroupBroadcast(wv, 0u), x0, x1, x2, x3, r.a0);
    r.a1 = fma4(subgroupBroadcast(wv, 1u), x0, x1, x2, x3, r.a1);
    r.a2 = fma4(subgroupBroadcast(wv, 2u), x0, x1, x2, x3, r.a2);
    r.a3 = fma4(subgroupBroadcast(wv, 3u), x0, x1, x2, x3, r.a3);
    r.a4 = fma4(subgroupBroadcast(wv, 4u), x0, x1, x2, x3, r.a4);
    r.a5 = fma4(subgroupBroadcast(wv, 5u), x0, x1, x2, x3, r.a5);
    r.a6 = fma4(subgroupBroadcast(wv, 6u), x0, x1, x2, x3, r.a6);
    r.a7 = fma4(subgroupBroadcast(wv, 7u), x0, x1, x2, x3, r.a7);
    return r;
}

// Bias of rows o0 .. o0 + 7 (lane j loads row o0 + j), or zeros.
fn init8(o0: u32, lane: u32) -> Acc8 {
    let has_bias = (params.flags & 2u) != 0u;
    // Index 0 of the dummy binding when there is no bias: never out of range.
    let bv = select(0.0, bias[select(0u, min(o0 + lane, params.n - 1u), has_bias)], has_bias);
    return Acc8(
        vec4(subgroupBroadcast(bv, 0u)), vec4(subgroupBroadcast(bv, 1u)),
        vec4(subgroupBroadcast(bv, 2u)), vec4(subgroupBroadcast(bv, 3u)),
        vec4(subgroupBroadcast(bv, 4u)), vec4(subgroupBroadcast(bv, 5u)),
        vec4(subgroupBroadcast(bv, 6u)), vec4(subgroupBroadcast(bv, 7u)),
    );
}

fn act(v: vec4<f32>) -> vec4<f32> {
    return select(v, max(v, vec4(0.0)), (params.flags & 1u) != 0u);
}

// Input channel `ci` of batch `b` at vec4 `q`; zero past K (the W padding is
// zero too, but 0 * inf would not be).
fn load_x4(b: u32, ci: u32, q: u32) -> vec4<f32> {
    let i = (b * params.k + min(ci, params.k - 1u)) * params.p4 + q;
    var v = x4[i];
    if (MASK) {
        v = select(vec4(0.0), v, mask4[i] > vec4(0.0));
    }
    return select(vec4(0.0), v, ci < params.k);
}

// Points 4q .. 4q + 3 by scalar loads (clamped to P - 1: lanes past P never store).
fn load_x1(b: u32, ci: u32, q: u32) -> vec4<f32> {
    let row = (b * params.k + min(ci, params.k - 1u)) * params.p;
    let last = params.p - 1u;
    let i = vec4(row) + min(vec4(4u * q) + vec4(0u, 1u, 2u, 3u), vec4(last));
    var v = vec4(x1[i.x], x1[i.y], x1[i.z], x1[i.w]);
    if (MASK) {
        let m = vec4(mask1[i.x], mask1[i.y], mask1[i.z], mask1[i.w]);
        v = select(vec4(0.0), v, m > vec4(0.0));
    }
    return select(vec4(0.0), v, ci < params.k);
}

fn store4(yb: u32, o: u32, v: vec4<f32>) {
    if (o < params.o_end) {
        var r = act(v);
        if (DROPOUT) {
            let e = vec4(4u * yb) + vec4(0u, 1u, 2u, 3u);
            r = select(vec4(0.0), r * params.drop_scale, dropout_keep4(e, params.drop_key, params.drop_threshold));
        }
        if (OUT_MASK) {
            r = select(vec4(0.0), r, omask4[yb] > vec4(0.0));
        }
        y4[yb] = r;
    }
}

fn store8_v4(a: Acc8, o0: u32, b: u32, q: u32) {
    let p4 = params.p4;
    let yb = (b * params.n + o0) * p4 + q;
    store4(yb, o0, a.a0);
    store4(yb + p4, o0 + 1u, a.a1);
    store4(yb + 2u * p4, o0 + 2u, a.a2);
    store4(yb + 3u * p4, o0 + 3u, a.a3);
    store4(yb + 4u * p4, o0 + 4u, a.a4);
    store4(yb + 5u * p4, o0 + 5u, a.a5);
    store4(yb + 6u * p4, o0 + 6u, a.a6);
    store4(yb + 7u * p4, o0 + 7u, a.a7);
}

// store4's dropout and output mask for element i.
fn epilogue1(i: u32, v: f32) -> f32 {
    var r = v;
    if (DROPOUT) {
        r = select(0.0, r * params.drop_scale, dropout_keep(i, params.drop_key, params.drop_threshold));
    }
    if (OUT_MASK) {
        r = select(0.0, r, omask1[i] > 0.0);
    }
    return r;
}

fn store1(row: u32, o: u32, q: u32, v: vec4<f32>) {
    if (o < params.o_end) {
        let r = act(v);
        let p0 = 4u * q;
        let i = row * params.p + p0;
        y1[i] = epilogue1(i, r.x);
        if (p0 + 1u < params.p) {
            y1[i + 1u] = epilogue1(i + 1u, r.y);
        }
        if (p0 + 2u < params.p) {
            y1[i + 2u] = epilogue1(i + 2u, r.z);
        }
        if (p0 + 3u < params.p) {
            y1[i + 3u] = epilogue1(i + 3u, r.w);
        }
    }
}

fn store8_v1(a: Acc8, o0: u32, b: u32, q: u32) {
    let row = b * params.n + o0;
    store1(row, o0, q, a.a0);
    store1(row + 1u, o0 + 1u, q, a.a1);
    store1(row + 2u, o0 + 2u, q, a.a2);
    store1(row + 3u, o0 + 3u, q, a.a3);
    store1(row + 4u, o0 + 4u, q, a.a4);
    store1(row + 5u, o0 + 5u, q, a.a5);
    store1(row + 6u, o0 + 6u, q, a.a6);
    store1(row + 7u, o0 + 7u, q, a.a7);
}

// W row chunk index of block m for this lane (rows past this dispatch's end
// are clamped and never stored).
fn wrow(o0: u32, m: u32, lane: u32) -> u32 {
    return (min(o0 + 8u * m + lane, params.o_end - 1u) - params.o_base) * params.k4;
}

// The 8 * NB accumulators of a lane; blocks past NB are dead code once NB is set.
struct Accs {
    b0: Acc8,
    b1: Acc8,
    b2: Acc8,
    b3: Acc8,
    b4: Acc8,
    b5: Acc8,
    b6: Acc8,
    b7: Acc8,
}

fn init_all(o0: u32, lane: u32) -> Accs {
    var a: Accs;
    a.b0 = init8(o0, lane);
    if (NB > 1u) { a.b1 = init8(o0 + 8u, lane); }
    if (NB > 2u) { a.b2 = init8(o0 + 16u, lane); }
    if (NB > 3u) { a.b3 = init8(o0 + 24u, lane); }
    if (NB > 4u) { a.b4 = init8(o0 + 32u, lane); }
    if (NB > 5u) { a.b5 = init8(o0 + 40u, lane); }
    if (NB > 6u) { a.b6 = init8(o0 + 48u, lane); }
    if (NB > 7u) { a.b7 = init8(o0 + 56u, lane); }
    return a;
}

// Input channels 4c .. 4c + 3 (x0 .. x3) into every block.
fn kstep(acc: Accs, o0: u32, lane: u32, c: u32, x0: vec4<f32>, x1: vec4<f32>, x2: vec4<f32>, x3: vec4<f32>) -> Accs {
    var a = acc;
    a.b0 = step8(a.b0, wu[wrow(o0, 0u, lane) + c], x0, x1, x2, x3);
    if (NB > 1u) { a.b1 = step8(a.b1, wu[wrow(o0, 1u, lane) + c], x0, x1, x2, x3); }
    if (NB > 2u) { a.b2 = step8(a.b2, wu[wrow(o0, 2u, lane) + c], x0, x1, x2, x3); }
    if (NB > 3u) { a.b3 = step8(a.b3, wu[wrow(o0, 3u, lane) + c], x0, x1, x2, x3); }
    if (NB > 4u) { a.b4 = step8(a.b4, wu[wrow(o0, 4u, lane) + c], x0, x1, x2, x3); }
    if (NB > 5u) { a.b5 = step8(a.b5, wu[wrow(o0, 5u, lane) + c], x0, x1, x2, x3); }
    if (NB > 6u) { a.b6 = step8(a.b6, wu[wrow(o0, 6u, lane) + c], x0, x1, x2, x3); }
    if (NB > 7u) { a.b7 = step8(a.b7, wu[wrow(o0, 7u, lane) + c], x0, x1, x2, x3); }
    return a;
}

// *_logits: G's C rows at points 4q .. 4q + 3 of cloud b; rows past C are
// zero, as load_x4 reads channels past K.
struct Logits {
    g0: vec4<f32>,
    g1: vec4<f32>,
    g2: vec4<f32>,
    g3: vec4<f32>,
    g4: vec4<f32>,
    g5: vec4<f32>,
    g6: vec4<f32>,
    g7: vec4<f32>,
}

fn load_logits(b: u32, q: u32, p4: u32, c: u32) -> Logits {
    let base = b * c * p4 + q;
    var l: Logits;
    l.g0 = glog4[base];
    if (c > 1u) { l.g1 = glog4[base + p4]; }
    if (c > 2u) { l.g2 = glog4[base + 2u * p4]; }
    if (c > 3u) { l.g3 = glog4[base + 3u * p4]; }
    if (c > 4u) { l.g4 = glog4[base + 4u * p4]; }
    if (c > 5u) { l.g5 = glog4[base + 5u * p4]; }
    if (c > 6u) { l.g6 = glog4[base + 6u * p4]; }
    if (c > 7u) { l.g7 = glog4[base + 7u * p4]; }
    return l;
}

// Row r of V G at the lane's 4 points from V[r] = (lo, hi): fma4 of init8's
// zero over the k-steps of C <= 4 or C <= 8 classes, as mlp_v4 computes it.
fn logit_row(l: Logits, lo: vec4<f32>, hi: vec4<f32>, classes: u32) -> vec4<f32> {
    var a = fma4(lo, l.g0, l.g1, l.g2, l.g3, vec4(0.0));
    if (classes > 4u) {
        a = fma4(hi, l.g4, l.g5, l.g6, l.g7, a);
    }
    return a;
}

// mlp_v4_logits: the 4 dZ channels 4c .. 4c + 3 of mlp_v4's k-step c, masked like
// load_x4. Lane j holds the j-th vec4 of V rows 4c.. (2 per row).
struct Dz4 {
    x0: vec4<f32>,
    x1: vec4<f32>,
    x2: vec4<f32>,
    x3: vec4<f32>,
}

fn masked_dz(b: u32, ci: u32, q: u32, dz: vec4<f32>) -> vec4<f32> {
    let i = (b * params.k + min(ci, params.k - 1u)) * params.p4 + q;
    let v = select(vec4(0.0), dz, mask4[i] > vec4(0.0));
    return select(vec4(0.0), v, ci < params.k);
}

fn logits_step(l: Logits, b: u32, step: u32, q: u32, lane: u32) -> Dz4 {
    let i0 = 4u * step;
    let vl = w1u[min(2u * i0 + lane, 2u * params.k - 1u)];
    let c = params.classes;
    var d: Dz4;
    d.x0 = masked_dz(b, i0, q, logit_row(l, subgroupBroadcast(vl, 0u), subgroupBroadcast(vl, 1u), c));
    d.x1 = masked_dz(b, i0 + 1u, q, logit_row(l, subgroupBroadcast(vl, 2u), subgroupBroadcast(vl, 3u), c));
    d.x2 = masked_dz(b, i0 + 2u, q, logit_row(l, subgroupBroadcast(vl, 4u), subgroupBroadcast(vl, 5u), c));
    d.x3 = masked_dz(b, i0 + 3u, q, logit_row(l, subgroupBroadcast(vl, 6u), subgroupBroadcast(vl, 7u), c));
    return d;
}

// Grid: x = ceil(P4 / WG), y = ceil((o_end - o_base) / (8 NB)), z = B.
@compute @workgroup_size(WG)
fn mlp_v4(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(subgroup_invocation_id) sid: u32,
) {
    let lane = sid % 8u;
    let q = min(gid.x, params.p4 - 1u);
    let b = wid.z;
    let o0 = params.o_base + wid.y * 8u * NB;
    var a = init_all(o0, lane);
    for (var c = 0u; c < params.k4; c++) {
        let i0 = 4u * c;
        a = kstep(a, o0, lane, c, load_x4(b, i0, q), load_x4(b, i0 + 1u, q), load_x4(b, i0 + 2u, q), load_x4(b, i0 + 3u, q));
    }
    store_all_v4(a, o0, b, q, gid.x < params.p4);
}

// mlp_v4 whose input is a head's dZ computed on load (see the top).
@compute @workgroup_size(WG)
fn mlp_v4_logits(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(subgroup_invocation_id) sid: u32,
) {
    let lane = sid % 8u;
    let q = min(gid.x, params.p4 - 1u);
    let b = wid.z;
    let o0 = params.o_base + wid.y * 8u * NB;
    var a = init_all(o0, lane);
    let l = load_logits(b, q, params.p4, params.classes);
    for (var c = 0u; c < params.k4; c++) {
        let d = logits_step(l, b, c, q, lane);
        a = kstep(a, o0, lane, c, d.x0, d.x1, d.x2, d.x3);
    }
    store_all_v4(a, o0, b, q, gid.x < params.p4);
}

fn store_all_v4(a: Accs, o0: u32, b: u32, q: u32, live: bool) {
    if (live) {
        store8_v4(a.b0, o0, b, q);
        if (NB > 1u) { store8_v4(a.b1, o0 + 8u, b, q); }
        if (NB > 2u) { store8_v4(a.b2, o0 + 16u, b, q); }
        if (NB > 3u) { store8_v4(a.b3, o0 + 24u, b, q); }
        if (NB > 4u) { store8_v4(a.b4, o0 + 32u, b, q); }
        if (NB > 5u) { store8_v4(a.b5, o0 + 40u, b, q); }
        if (NB > 6u) { store8_v4(a.b6, o0 + 48u, b, q); }
        if (NB > 7u) { store8_v4(a.b7, o0 + 56u, b, q); }
    }
}

// Any P: the same with 4 points per lane gathered by scalar loads.
@compute @workgroup_size(WG)
fn mlp_v1(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(subgroup_invocation_id) sid: u32,
) {
    let lane = sid % 8u;
    let q = min(gid.x, params.p4 - 1u);
    let b = wid.z;
    let o0 = params.o_base + wid.y * 8u * NB;
    var a = init_all(o0, lane);
    for (var c = 0u; c < params.k4; c++) {
        let i0 = 4u * c;
        a = kstep(a, o0, lane, c, load_x1(b, i0, q), load_x1(b, i0 + 1u, q), load_x1(b, i0 + 2u, q), load_x1(b, i0 + 3u, q));
    }
    if (gid.x < params.p4) {
        store8_v1(a.b0, o0, b, q);
        if (NB > 1u) { store8_v1(a.b1, o0 + 8u, b, q); }
        if (NB > 2u) { store8_v1(a.b2, o0 + 16u, b, q); }
        if (NB > 3u) { store8_v1(a.b3, o0 + 24u, b, q); }
        if (NB > 4u) { store8_v1(a.b4, o0 + 32u, b, q); }
        if (NB > 5u) { store8_v1(a.b5, o0 + 40u, b, q); }
        if (NB > 6u) { store8_v1(a.b6, o0 + 48u, b, q); }
        if (NB > 7u) { store8_v1(a.b7, o0 + 56u, b, q); }
    }
}

// ---------------------------------------------------------------------------
// The last layer of a set abstraction fused with its max-pool:
// pooled[b, o, g] = max over the K columns of group g of act(W X + b), and the
// arg-max k (ties: first, like pool.wgsl's strict '>', so NaN at column 0
// wins and NaN elsewhere loses). The [B, N, S*K] layer output is never
// stored: on lavapipe its stores cost 35-50% of the unfused layer.
//
// A lane owns one group (columns g*K .. g*K+K-1, K/4 vec4 chunks in turn) and
// 8 * NB output rows; W is shared by subgroupBroadcast exactly as in mlp_v4,
// and each row's sums run in the same order (bias, then k ascending), so the
// values are bit-identical to mlp_v4's output. Grid: x = ceil(B*S / POOL_WG),
// y = ceil((o_end - o_base) / (8 NB)). Lanes past B*S compute a clamped
// group (their broadcasts feed the others) and store nothing.
// The broadcasts need whole groups of 8 lanes in every workgroup.
const_assert POOL_WG % 8u == 0u;

struct Best {
    m: f32,
    a: u32,
}

fn best_of(cur: Best, v: vec4<f32>, col: u32, first: bool) -> Best {
    var r = cur;
    let t0 = first || v.x > r.m;
    r.m = select(r.m, v.x, t0);
    r.a = select(r.a, col, t0);
    let t1 = v.y > r.m;
    r.m = select(r.m, v.y, t1);
    r.a = select(r.a, col + 1u, t1);
    let t2 = v.z > r.m;
    r.m = select(r.m, v.z, t2);
    r.a = select(r.a, col + 2u, t2);
    let t3 = v.w > r.m;
    r.m = select(r.m, v.w, t3);
    r.a = select(r.a, col + 3u, t3);
    return r;
}

struct Best8 {
    r0: Best,
    r1: Best,
    r2: Best,
    r3: Best,
    r4: Best,
    r5: Best,
    r6: Best,
    r7: Best,
}

fn best8(cur: Best8, a: Acc8, col: u32, first: bool) -> Best8 {
    var r = cur;
    r.r0 = best_of(r.r0, act(a.a0), col, first);
    r.r1 = best_of(r.r1, act(a.a1), col, first);
    r.r2 = best_of(r.r2, act(a.a2), col, first);
    r.r3 = best_of(r.r3, act(a.a3), col, first);
    r.r4 = best_of(r.r4, act(a.a4), col, first);
    r.r5 = best_of(r.r5, act(a.a5), col, first);
    r.r6 = best_of(r.r6, act(a.a6), col, first);
    r.r7 = best_of(r.r7, act(a.a7), col, first);
    return r;
}

struct Bests {
    c0: Best8,
    c1: Best8,
    c2: Best8,
    c3: Best8,
    c4: Best8,
    c5: Best8,
    c6: Best8,
    c7: Best8,
}

fn best_all(cur: Bests, a: Accs, col: u32, first: bool) -> Bests {
    var r = cur;
    r.c0 = best8(r.c0, a.b0, col, first);
    if (NB > 1u) { r.c1 = best8(r.c1, a.b1, col, first); }
    if (NB > 2u) { r.c2 = best8(r.c2, a.b2, col, first); }
    if (NB > 3u) { r.c3 = best8(r.c3, a.b3, col, first); }
    if (NB > 4u) { r.c4 = best8(r.c4, a.b4, col, first); }
    if (NB > 5u) { r.c5 = best8(r.c5, a.b5, col, first); }
    if (NB > 6u) { r.c6 = best8(r.c6, a.b6, col, first); }
    if (NB > 7u) { r.c7 = best8(r.c7, a.b7, col, first); }
    return r;
}

fn store_best(i: u32, o: u32, r: Best) {
    if (o < params.o_end) {
        y1[i] = r.m;
        argmax[i] = r.a;
    }
}

// Rows o0 .. o0 + 7 of group q of cloud b.
fn store_best8(r: Best8, o0: u32, b: u32, q: u32) {
    let s = params.g_stride;
    let i = (b * params.n + o0) * s + params.g_base + q;
    store_best(i, o0, r.r0);
    store_best(i + s, o0 + 1u, r.r1);
    store_best(i + 2u * s, o0 + 2u, r.r2);
    store_best(i + 3u * s, o0 + 3u, r.r3);
    store_best(i + 4u * s, o0 + 4u, r.r4);
    store_best(i + 5u * s, o0 + 5u, r.r5);
    store_best(i + 6u * s, o0 + 6u, r.r6);
    store_best(i + 7u * s, o0 + 7u, r.r7);
}

@compute @workgroup_size(POOL_WG)
fn mlp_max_pool(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(subgroup_invocation_id) sid: u32,
) {
    let lane = sid % 8u;
    let total = params.batch * params.groups;
    let g = min(gid.x, total - 1u);
    let b = g / params.groups;
    let q = g - b * params.groups;
    let chunks = params.nsample / 4u;
    let o0 = params.o_base + wid.y * 8u * NB;
    let start = init_all(o0, lane);
    var best: Bests;
    for (var t = 0u; t < chunks; t++) {
        let p = params.p_base + q * chunks + t;
        var a = start;
        for (var c = 0u; c < params.k4; c++) {
            let i0 = 4u * c;
            a = kstep(a, o0, lane, c, load_x4(b, i0, p), load_x4(b, i0 + 1u, p), load_x4(b, i0 + 2u, p), load_x4(b, i0 + 3u, p));
        }
        best = best_all(best, a, 4u * t, t == 0u);
    }
    if (gid.x < total) {
        store_best8(best.c0, o0, b, q);
        if (NB > 1u) { store_best8(best.c1, o0 + 8u, b, q); }
        if (NB > 2u) { store_best8(best.c2, o0 + 16u, b, q); }
        if (NB > 3u) { store_best8(best.c3, o0 + 24u, b, q); }
        if (NB > 4u) { store_best8(best.c4, o0 + 32u, b, q); }
        if (NB > 5u) { store_best8(best.c5, o0 + 40u, b, q); }
        if (NB > 6u) { store_best8(best.c6, o0 + 48u, b, q); }
        if (NB > 7u) { store_best8(best.c7, o0 + 56u, b, q); }
    }
}

// ---------------------------------------------------------------------------
// dW and db, split-K: part[s, o, i] = sum over the points of split s of
// dZ[b, o, p] X[b, i, p] (i < K), part[s, o, K] = sum of dZ[b, o, p], where
// dZ = dY, times (Y > 0) when MASK. Points are summed in order within a split
// (4 per step, x y z w), splits are summed in order by mlp_backward.wgsl's
// reduction: deterministic, no atomics.
//
// One workgroup = one subgroup of DW_WG = 8 lanes, the broadcast group of
// dstep (larger subgroups keep 8 active lanes). Lane l owns output rows
// o0 + l + 8j (j < NBO) and all 8 * NBI input rows i0 + 8m + kk: each lane
// loads one X row chunk per block and the subgroup shares them by
// subgroupBroadcast. Grid (one workgroup each): x = splits, y = output blocks
// of 8 NBO rows, z = input blocks of 8 NBI rows. NBO and NBI go up to 8
// (64 x 64 per subgroup, 512 accumulators per lane, spilled): each broadcast
// then feeds 8 rows, which measured faster than smaller blocks.

struct DwParams {
    batch: u32,
    k: u32,     // input channels
    n: u32,     // output channels
    p: u32,
    p4: u32,
    steps: u32, // vec4 steps per split
    total: u32, // B * P4
    classes: u32, // mlp_dw_v4_logits: C
}

@group(0) @binding(0) var<uniform> dwp: DwParams;
@group(0) @binding(2) var<storage, read> dy4: array<vec4<f32>>;      // [B, N, P/4]
@group(0) @binding(2) var<storage, read> dy1: array<f32>;            // [B, N, P]
@group(0) @binding(5) var<storage, read_write> part: array<f32>;     // [S, N, K + 1]

override NBO: u32 = 2u;
override NBI: u32 = 4u;
// dstep broadcasts from lanes 0..7 and every lane's rows step by 8: written
// for workgroups of exactly one 8-lane group.
const_assert DW_WG == 8u;

struct Dot8 {
    s0: f32,
    s1: f32,
    s2: f32,
    s3: f32,
    s4: f32,
    s5: f32,
    s6: f32,
    s7: f32,
}

fn dot_acc(a: vec4<f32>, b: vec4<f32>, s: f32) -> f32 {
    return fma(a.w, b.w, fma(a.z, b.z, fma(a.y, b.y, fma(a.x, b.x, s))));
}

// Input rows held by lanes 0..7 in `xv` against this lane's dZ chunk.
fn dstep(acc: Dot8, dz: vec4<f32>, xv: vec4<f32>) -> Dot8 {
    var r = acc;
    r.s0 = dot_acc(dz, subgroupBroadcast(xv, 0u), r.s0);
    r.s1 = dot_acc(dz, subgroupBroadcast(xv, 1u), r.s1);
    r.s2 = dot_acc(dz, subgroupBroadcast(xv, 2u), r.s2);
    r.s3 = dot_acc(dz, subgroupBroadcast(xv, 3u), r.s3);
    r.s4 = dot_acc(dz, subgroupBroadcast(xv, 4u), r.s4);
    r.s5 = dot_acc(dz, subgroupBroadcast(xv, 5u), r.s5);
    r.s6 = dot_acc(dz, subgroupBroadcast(xv, 6u), r.s6);
    r.s7 = dot_acc(dz, subgroupBroadcast(xv, 7u), r.s7);
    return r;
}

// This lane's chunk of each of the NBI input blocks.
struct XBlock {
    x0: vec4<f32>,
    x1: vec4<f32>,
    x2: vec4<f32>,
    x3: vec4<f32>,
    x4: vec4<f32>,
    x5: vec4<f32>,
    x6: vec4<f32>,
    x7: vec4<f32>,
}

// One output row against the NBI input blocks, plus its db sum.
struct DRow {
    m0: Dot8,
    m1: Dot8,
    m2: Dot8,
    m3: Dot8,
    m4: Dot8,
    m5: Dot8,
    m6: Dot8,
    m7: Dot8,
    bsum: vec4<f32>,
}

fn drow_step(acc: DRow, dz: vec4<f32>, x: XBlock) -> DRow {
    var r = acc;
    r.m0 = dstep(r.m0, dz, x.x0);
    if (NBI > 1u) { r.m1 = dstep(r.m1, dz, x.x1); }
    if (NBI > 2u) { r.m2 = dstep(r.m2, dz, x.x2); }
    if (NBI > 3u) { r.m3 = dstep(r.m3, dz, x.x3); }
    if (NBI > 4u) { r.m4 = dstep(r.m4, dz, x.x4); }
    if (NBI > 5u) { r.m5 = dstep(r.m5, dz, x.x5); }
    if (NBI > 6u) { r.m6 = dstep(r.m6, dz, x.x6); }
    if (NBI > 7u) { r.m7 = dstep(r.m7, dz, x.x7); }
    r.bsum += dz;
    return r;
}

fn dw_store8(d: Dot8, base: u32, i: u32) {
    let k = dwp.k;
    if (i < k) { part[base + i] = d.s0; }
    if (i + 1u < k) { part[base + i + 1u] = d.s1; }
    if (i + 2u < k) { part[base + i + 2u] = d.s2; }
    if (i + 3u < k) { part[base + i + 3u] = d.s3; }
    if (i + 4u < k) { part[base + i + 4u] = d.s4; }
    if (i + 5u < k) { part[base + i + 5u] = d.s5; }
    if (i + 6u < k) { part[base + i + 6u] = d.s6; }
    if (i + 7u < k) { part[base + i + 7u] = d.s7; }
}

fn drow_store(r: DRow, s: u32, o: u32, i0: u32, first_block: bool) {
    if (o < dwp.n) {
        let base = (s * dwp.n + o) * (dwp.k + 1u);
        dw_store8(r.m0, base, i0);
        if (NBI > 1u) { dw_store8(r.m1, base, i0 + 8u); }
        if (NBI > 2u) { dw_store8(r.m2, base, i0 + 16u); }
        if (NBI > 3u) { dw_store8(r.m3, base, i0 + 24u); }
        if (NBI > 4u) { dw_store8(r.m4, base, i0 + 32u); }
        if (NBI > 5u) { dw_store8(r.m5, base, i0 + 40u); }
        if (NBI > 6u) { dw_store8(r.m6, base, i0 + 48u); }
        if (NBI > 7u) { dw_store8(r.m7, base, i0 + 56u); }
        if (first_block) {
            part[base + dwp.k] = (r.bsum.x + r.bsum.y) + (r.bsum.z + r.bsum.w);
        }
    }
}

fn dz_v4(b: u32, o: u32, q: u32) -> vec4<f32> {
    let i = (b * dwp.n + min(o, dwp.n - 1u)) * dwp.p4 + q;
    var v = dy4[i];
    if (MASK) {
        v = select(vec4(0.0), v, mask4[i] > vec4(0.0));
    }
    return v;
}

// mlp_dw_v4_logits: dZ row o from V[o] = (lo, hi), masked like dz_v4.
fn dz_logits(b: u32, o: u32, q: u32, l: Logits, lo: vec4<f32>, hi: vec4<f32>) -> vec4<f32> {
    let i = (b * dwp.n + min(o, dwp.n - 1u)) * dwp.p4 + q;
    let v = logit_row(l, lo, hi, dwp.classes);
    return select(vec4(0.0), v, mask4[i] > vec4(0.0));
}

fn dx_v4(b: u32, i: u32, q: u32) -> vec4<f32> {
    return x4[(b * dwp.k + min(i, dwp.k - 1u)) * dwp.p4 + q];
}

// Scalar path: points past P read as zero (they must not add to the sums).
fn pidx(row: u32, q: u32) -> vec4<u32> {
    return vec4(row) + min(vec4(4u * q) + vec4(0u, 1u, 2u, 3u), vec4(dwp.p - 1u));
}

fn pvalid(q: u32) -> vec4<bool> {
    return vec4(4u * q) + vec4(0u, 1u, 2u, 3u) < vec4(dwp.p);
}

fn dz_v1(b: u32, o: u32, q: u32) -> vec4<f32> {
    let i = pidx((b * dwp.n + min(o, dwp.n - 1u)) * dwp.p, q);
    var v = vec4(dy1[i.x], dy1[i.y], dy1[i.z], dy1[i.w]);
    if (MASK) {
        let m = vec4(mask1[i.x], mask1[i.y], mask1[i.z], mask1[i.w]);
        v = select(vec4(0.0), v, m > vec4(0.0));
    }
    return select(vec4(0.0), v, pvalid(q));
}

fn dx_v1(b: u32, i: u32, q: u32) -> vec4<f32> {
    let j = pidx((b * dwp.k + min(i, dwp.k - 1u)) * dwp.p, q);
    return select(vec4(0.0), vec4(x1[j.x], x1[j.y], x1[j.z], x1[j.w]), pvalid(q));
}

struct DAcc {
    r0: DRow,
    r1: DRow,
    r2: DRow,
    r3: DRow,
    r4: DRow,
    r5: DRow,
    r6: DRow,
    r7: DRow,
}

fn dw_store_all(a: DAcc, wid: vec3<u32>, o0: u32, i0: u32) {
    let first = wid.z == 0u;
    drow_store(a.r0, wid.x, o0, i0, first);
    if (NBO > 1u) { drow_store(a.r1, wid.x, o0 + 8u, i0, first); }
    if (NBO > 2u) { drow_store(a.r2, wid.x, o0 + 16u, i0, first); }
    if (NBO > 3u) { drow_store(a.r3, wid.x, o0 + 24u, i0, first); }
    if (NBO > 4u) { drow_store(a.r4, wid.x, o0 + 32u, i0, first); }
    if (NBO > 5u) { drow_store(a.r5, wid.x, o0 + 40u, i0, first); }
    if (NBO > 6u) { drow_store(a.r6, wid.x, o0 + 48u, i0, first); }
    if (NBO > 7u) { drow_store(a.r7, wid.x, o0 + 56u, i0, first); }
}

// This lane's chunk of the X blocks at vec4 q of cloud b.
fn load_xblock(b: u32, i0: u32, lane: u32, q: u32) -> XBlock {
    var x: XBlock;
    x.x0 = dx_v4(b, i0 + lane, q);
    if (NBI > 1u) { x.x1 = dx_v4(b, i0 + 8u + lane, q); }
    if (NBI > 2u) { x.x2 = dx_v4(b, i0 + 16u + lane, q); }
    if (NBI > 3u) { x.x3 = dx_v4(b, i0 + 24u + lane, q); }
    if (NBI > 4u) { x.x4 = dx_v4(b, i0 + 32u + lane, q); }
    if (NBI > 5u) { x.x5 = dx_v4(b, i0 + 40u + lane, q); }
    if (NBI > 6u) { x.x6 = dx_v4(b, i0 + 48u + lane, q); }
    if (NBI > 7u) { x.x7 = dx_v4(b, i0 + 56u + lane, q); }
    return x;
}

@compute @workgroup_size(DW_WG)
fn mlp_dw_v4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(subgroup_invocation_id) sid: u32) {
    let lane = sid % 8u;
    let o0 = wid.y * 8u * NBO + lane;
    let i0 = wid.z * 8u * NBI;
    var a: DAcc;
    let t0 = wid.x * dwp.steps;
    let t1 = min(t0 + dwp.steps, dwp.total);
    for (var t = t0; t < t1; t++) {
        let b = t / dwp.p4;
        let q = t - b * dwp.p4;
        let x = load_xblock(b, i0, lane, q);
        a.r0 = drow_step(a.r0, dz_v4(b, o0, q), x);
        if (NBO > 1u) { a.r1 = drow_step(a.r1, dz_v4(b, o0 + 8u, q), x); }
        if (NBO > 2u) { a.r2 = drow_step(a.r2, dz_v4(b, o0 + 16u, q), x); }
        if (NBO > 3u) { a.r3 = drow_step(a.r3, dz_v4(b, o0 + 24u, q), x); }
        if (NBO > 4u) { a.r4 = drow_step(a.r4, dz_v4(b, o0 + 32u, q), x); }
        if (NBO > 5u) { a.r5 = drow_step(a.r5, dz_v4(b, o0 + 40u, q), x); }
        if (NBO > 6u) { a.r6 = drow_step(a.r6, dz_v4(b, o0 + 48u, q), x); }
        if (NBO > 7u) { a.r7 = drow_step(a.r7, dz_v4(b, o0 + 56u, q), x); }
    }
    dw_store_all(a, wid, o0, i0);
}

// mlp_dw_v4 whose dZ is a head's, computed on load (see the top).
@compute @workgroup_size(DW_WG)
fn mlp_dw_v4_logits(@builtin(workgroup_id) wid: vec3<u32>, @builtin(subgroup_invocation_id) sid: u32) {
    let lane = sid % 8u;
    let o0 = wid.y * 8u * NBO + lane;
    let i0 = wid.z * 8u * NBI;
    var a: DAcc;
    let t0 = wid.x * dwp.steps;
    let t1 = min(t0 + dwp.steps, dwp.total);
    // V rows of this lane's output rows, (lo, hi) each.
    var v: array<vec4<f32>, 16>;
    let last = dwp.n - 1u;
    v[0] = w1u[2u * min(o0, last)];
    v[1] = w1u[2u * min(o0, last) + 1u];
    if (NBO > 1u) { v[2] = w1u[2u * min(o0 + 8u, last)]; v[3] = w1u[2u * min(o0 + 8u, last) + 1u]; }
    if (NBO > 2u) { v[4] = w1u[2u * min(o0 + 16u, last)]; v[5] = w1u[2u * min(o0 + 16u, last) + 1u]; }
    if (NBO > 3u) { v[6] = w1u[2u * min(o0 + 24u, last)]; v[7] = w1u[2u * min(o0 + 24u, last) + 1u]; }
    if (NBO > 4u) { v[8] = w1u[2u * min(o0 + 32u, last)]; v[9] = w1u[2u * min(o0 + 32u, last) + 1u]; }
    if (NBO > 5u) { v[10] = w1u[2u * min(o0 + 40u, last)]; v[11] = w1u[2u * min(o0 + 40u, last) + 1u]; }
    if (NBO > 6u) { v[12] = w1u[2u * min(o0 + 48u, last)]; v[13] = w1u[2u * min(o0 + 48u, last) + 1u]; }
    if (NBO > 7u) { v[14] = w1u[2u * min(o0 + 56u, last)]; v[15] = w1u[2u * min(o0 + 56u, last) + 1u]; }
    for (var t = t0; t < t1; t++) {
        let b = t / dwp.p4;
        let q = t - b * dwp.p4;
        let x = load_xblock(b, i0, lane, q);
        let l = load_logits(b, q, dwp.p4, dwp.classes);
        a.r0 = drow_step(a.r0, dz_logits(b, o0, q, l, v[0], v[1]), x);
        if (NBO > 1u) { a.r1 = drow_step(a.r1, dz_logits(b, o0 + 8u, q, l, v[2], v[3]), x); }
        if (NBO > 2u) { a.r2 = drow_step(a.r2, dz_logits(b, o0 + 16u, q, l, v[4], v[5]), x); }
        if (NBO > 3u) { a.r3 = drow_step(a.r3, dz_logits(b, o0 + 24u, q, l, v[6], v[7]), x); }
        if (NBO > 4u) { a.r4 = drow_step(a.r4, dz_logits(b, o0 + 32u, q, l, v[8], v[9]), x); }
        if (NBO > 5u) { a.r5 = drow_step(a.r5, dz_logits(b, o0 + 40u, q, l, v[10], v[11]), x); }
        if (NBO > 6u) { a.r6 = drow_step(a.r6, dz_logits(b, o0 + 48u, q, l, v[12], v[13]), x); }
        if (NBO > 7u) { a.r7 = drow_step(a.r7, dz_logits(b, o0 + 56u, q, l, v[14], v[15]), x); }
    }
    dw_store_all(a, wid, o0, i0);
}

@compute @workgroup_size(DW_WG)
fn mlp_dw_v1(@builtin(workgroup_id) wid: vec3<u32>, @builtin(subgroup_invocation_id) sid: u32) {
    let lane = sid % 8u;
    let o0 = wid.y * 8u * NBO + lane;
    let i0 = wid.z * 8u * NBI;
    var a: DAcc;
    let t0 = wid.x * dwp.steps;
    let t1 = min(t0 + dwp.steps, dwp.total);
    for (var t = t0; t < t1; t++) {
        let b = t / dwp.p4;
        let q = t - b * dwp.p4;
        var x: XBlock;
        x.x0 = dx_v1(b, i0 + lane, q);
        if (NBI > 1u) { x.x1 = dx_v1(b, i0 + 8u + lane, q); }
        if (NBI > 2u) { x.x2 = dx_v1(b, i0 + 16u + lane, q); }
        if (NBI > 3u) { x.x3 = dx_v1(b, i0 + 24u + lane, q); }
        if (NBI > 4u) { x.x4 = dx_v1(b, i0 + 32u + lane, q); }
        if (NBI > 5u) { x.x5 = dx_v1(b, i0 + 40u + lane, q); }
        if (NBI > 6u) { x.x6 = dx_v1(b, i0 + 48u + lane, q); }
        if (NBI > 7u) { x.x7 = dx_v1(b, i0 + 56u + lane, q); }
        a.r0 = drow_step(a.r0, dz_v1(b, o0, q), x);
        if (NBO > 1u) { a.r1 = drow_step(a.r1, dz_v1(b, o0 + 8u, q), x); }
        if (NBO > 2u) { a.r2 = drow_step(a.r2, dz_v1(b, o0 + 16u, q), x); }
        if (NBO > 3u) { a.r3 = drow_step(a.r3, dz_v1(b, o0 + 24u, q), x); }
        if (NBO > 4u) { a.r4 = drow_step(a.r4, dz_v1(b, o0 + 32u, q), x); }
        if (NBO > 5u) { a.r5 = drow_step(a.r5, dz_v1(b, o0 + 40u, q), x); }
        if (NBO > 6u) { a.r6 = drow_step(a.r6, dz_v1(b, o0 + 48u, q), x); }
        if (NBO > 7u) { a.r7 = drow_step(a.r7, dz_v1(b, o0 + 56u, q), x); }
    }
    dw_store_all(a, wid, o0, i0);
}
