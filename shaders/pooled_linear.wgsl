// Backward of a shared-MLP layer followed by max-pooling over the K neighbours
// of each group (the last layer of every set abstraction):
//   Y = act(W X + b) [B, Cout, S*K],  F = max over k of Y [B, Cout, S] (arg-max A).
// Only the arg-max column of each (b, o, s) receives gradient, so with
// dz = dF * (F > 0 under ReLU):
//   dW[o, i] = sum_{b,s} dz[b,o,s] X[b, i, s*K + A[b,o,s]],   db[o] = sum dz,
//   dX[b, i, s*K + k] = sum_{o : A[b,o,s] = k} W[o, i] dz[b,o,s]   (o ascending).
// That is Cout*Cin multiply-adds per group instead of the dense K*Cout*Cin.
//
// Two kernels, neither with subgroup operations or barriers:
// - pooled_linear_dw: lane = output channel o, 32 input channels per lane,
//   a contiguous range of groups per workgroup (a split). Per group the lane
//   loads its dz and arg-max and gathers the 32 X values of that column into
//   its accumulators; one partial row per split [split, Cout, Cin + 1]
//   (column Cin = db), reduced in split order by mlp_reduce: deterministic,
//   no atomics.
// - pooled_linear_dx: one lane per group and per block of IB input channels;
//   it zeroes its own slice of workgroup memory (its dX block [IB, K]), walks
//   o adding W[o, i] dz at the arg-max column, then stores the block as vec4
//   rows. It never reads X. (Private arrays would be the natural home for the
//   block, but on lavapipe a shader with an indirectly indexed 4096-float
//   private array did not finish compiling in ten minutes.)
// - pooled_linear_dx4: the same as vec4s, where the block rows are whole
//   vec4s (IB % 4 == 0) and W fits a 64 KiB uniform block: the block is laid
//   out [K][IB] (channels fastest), so the update of one o is IB / 4 vec4
//   read-modify-writes instead of IB scalar ones, W[o, i..i+4] is one
//   uniform-block load (straight-line gathers on lavapipe, where a storage
//   load runs a loop over the lanes), and the block leaves by 4 x 4
//   transposes. Same sums in the same order as
//   pooled_linear_dx, hence the same values.
// The first version did both in one kernel (X block in workgroup memory, dW
// by subgroupAdd and one partial row per 8 groups); splitting measured
// 1.1-1.34x faster on lavapipe (README, kernel variants table).

struct Params {
    groups: u32, // B * S
    s: u32,      // groups per batch
    cin: u32,
    cout: u32,
    flags: u32,  // bit 0: ReLU mask
    k: u32,      // neighbours per group, a multiple of 4
    ib: u32,     // pooled_linear_dx: input channels per lane; ib * k <= PER
    steps: u32,  // pooled_linear_dw: groups per split
    // A range of groups of a flat compacted stage (src/ops/compact.rs), or
    // the whole padded stage: col0 = 0, stride = S * K, g0 = 0, gstride = S.
    col0: u32,    // first column of the range, a multiple of 4
    stride: u32,  // columns per channel row of X and dX, a multiple of 4
    g0: u32,      // first group of the range in the pooled rows
    gstride: u32, // groups per channel row of pooled, argmax and grad
    split0: u32,  // pooled_linear_dw: first partial row of this dispatch
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

// Pooled element (b, o, q): q is the group within this range.
fn pooled_index(b: u32, o: u32, q: u32) -> u32 {
    return (b * params.cout + o) * params.gstride + params.g0 + q;
}

// vec4 index of dX row (b, ch) at column 0 of group q.
fn dx_row4(b: u32, ch: u32, q: u32) -> u32 {
    return ((b * params.cin + ch) * params.stride + params.col0 + q * params.k) / 4u;
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(2) var<storage, read> w: array<f32>;              // [Cout, Cin]
@group(0) @binding(3) var<storage, read> pooled: array<f32>;         // [B, Cout, S]
@group(0) @binding(4) var<storage, read> argmax: array<u32>;         // [B, Cout, S]
@group(0) @binding(5) var<storage, read> grad: array<f32>;           // [B, Cout, S]
@group(0) @binding(6) var<storage, read_write> dx4: array<vec4<f32>>; // [B, Cin, S*K/4]
@group(0) @binding(7) var<storage, read_write> part: array<f32>;     // [splits, Cout, Cin + 1]

// K and IB are runtime values, not pipeline constants, on purpose: with
// constants lavapipe unrolls the loops and LLVM spent minutes compiling.
// Floats of workgroup memory per lane: 8 * 512 * 4 bytes = 16 KiB.
const PER: u32 = 512u;

// dX leaves multiplied by (omask > 0): the ReLU derivative of the layer
// below, which then reads no mask (see OUT_MASK in mlp.wgsl).
override OUT_MASK: bool = false;
@group(0) @binding(9) var<storage, read> omask4: array<vec4<f32>>;  // [B, Cin, S*K/4], OUT_MASK only

fn store_dx(i: u32, v: vec4<f32>) {
    if (OUT_MASK) {
        dx4[i] = select(vec4(0.0), v, omask4[i] > vec4(0.0));
    } else {
        dx4[i] = v;
    }
}

var<workgroup> dxs: array<f32, 4096>;
var<workgroup> dxs4: array<vec4<f32>, 1024>;

// dz of pooled output `idx`: its gradient, zero where ReLU clipped it.
fn masked_grad(idx: u32, relu: bool) -> f32 {
    return select(grad[idx], select(0.0, grad[idx], pooled[idx] > 0.0), relu);
}

// ---------------------------------------------------------------------------
// pooled_linear_dw: 8 output channels per workgroup (grid y), 32 input
// channels per lane (grid z), `steps` groups per workgroup (grid x = splits):
//   part[split, o, i] = sum over the split's groups, in order, of dz X[i, col],
//   part[split, o, Cin] = sum of dz (grid z == 0 only).

@group(0) @binding(1) var<storage, read> x1: array<f32>;             // [B, Cin, S*K]

fn gather4(base: u32, stride: u32, i: u32) -> vec4<f32> {
    let c = min(vec4(i) + vec4(0u, 1u, 2u, 3u), vec4(params.cin - 1u));
    let v = vec4(x1[base + c.x * stride], x1[base + c.y * stride], x1[base + c.z * stride], x1[base + c.w * stride]);
    return select(vec4(0.0), v, vec4(i) + vec4(0u, 1u, 2u, 3u) < vec4(params.cin));
}

@compute @workgroup_size(WG)
fn pooled_linear_dw(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let cin = params.cin;
    let cout = params.cout;
    let o = min(wid.y * 8u + lane, cout - 1u);
    let i0 = wid.z * 32u;
    let relu = (params.flags & 1u) != 0u;
    let cols = params.stride;
    let g0 = wid.x * params.steps;
    let g1 = min(g0 + params.steps, params.groups);
    var a0 = vec4(0.0);
    var a1 = vec4(0.0);
    var a2 = vec4(0.0);
    var a3 = vec4(0.0);
    var a4 = vec4(0.0);
    var a5 = vec4(0.0);
    var a6 = vec4(0.0);
    var a7 = vec4(0.0);
    var db = 0.0;
    for (var g = g0; g < g1; g++) {
        let b = g / params.s;
        let q = g - b * params.s;
        let idx = pooled_index(b, o, q);
        let dz = masked_grad(idx, relu);
        db += dz;
        let base = b * cin * cols + params.col0 + q * params.k + min(argmax[idx], params.k - 1u);
        let d = vec4(dz);
        a0 = fma(d, gather4(base, cols, i0), a0);
        a1 = fma(d, gather4(base, cols, i0 + 4u), a1);
        a2 = fma(d, gather4(base, cols, i0 + 8u), a2);
        a3 = fma(d, gather4(base, cols, i0 + 12u), a3);
        a4 = fma(d, gather4(base, cols, i0 + 16u), a4);
        a5 = fma(d, gather4(base, cols, i0 + 20u), a5);
        a6 = fma(d, gather4(base, cols, i0 + 24u), a6);
        a7 = fma(d, gather4(base, cols, i0 + 28u), a7);
    }
    if (wid.y * 8u + lane >= cout) {
        return;
    }
    let row = ((params.split0 + wid.x) * cout + o) * (cin + 1u);
    if (wid.z == 0u) {
        part[row + cin] = db;
    }
    var acc = array<vec4<f32>, 8>(a0, a1, a2, a3, a4, a5, a6, a7);
    for (var r = 0u; r < 8u; r++) {
        for (var c = 0u; c < 4u; c++) {
            let i = i0 + 4u * r + c;
            if (i < cin) {
                part[row + i] = acc[r][c];
            }
        }
    }
}

// pooled_linear_dx: see the top of the file.
@compute @workgroup_size(WG)
fn pooled_linear_dx(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let cin = params.cin;
    let cout = params.cout;
    let K = params.k;
    let IB = params.ib;
    let k4 = K / 4u;
    let gq = wid.x * WG + lid;
    if (gq >= params.groups) {
        return;
    }
    let b = gq / params.s;
    let q = gq - b * params.s;
    let i0 = wid.y * IB;
    let relu = (params.flags & 1u) != 0u;
    let base = lid * PER;
    for (var e = 0u; e < IB * K; e++) {
        dxs[base + e] = 0.0;
    }
    for (var o = 0u; o < cout; o++) {
        let idx = pooled_index(b, o, q);
        let a = base + min(argmax[idx], K - 1u);
        let dz = masked_grad(idx, relu);
        for (var i = 0u; i < IB; i++) {
            dxs[a + i * K] += w[o * cin + min(i0 + i, cin - 1u)] * dz;
        }
    }
    for (var i = 0u; i < IB; i++) {
        let ch = i0 + i;
        if (ch >= cin) {
            break;
        }
        let row = dx_row4(b, ch, q);
        for (var j = 0u; j < k4; j++) {
            let e = base + i * K + 4u * j;
            store_dx(row + j, vec4(dxs[e], dxs[e + 1u], dxs[e + 2u], dxs[e + 3u]));
        }
    }
}

// W [Cout, Cin4] (rows padded to whole vec4s with zeros), pooled_linear_dx4 only.
@group(0) @binding(8) var<uniform> wu: array<vec4<f32>, 4096>;

// pooled_linear_dx4: see the top of the file. Lane block: K rows of IB / 4
// vec4s at lid * PER / 4.
@compute @workgroup_size(WG)
fn pooled_linear_dx4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let cin = params.cin;
    let cout = params.cout;
    let K = params.k;
    let ib4 = params.ib / 4u;
    let k4 = K / 4u;
    let cin4 = (cin + 3u) / 4u;
    let gq = wid.x * WG + lid;
    if (gq >= params.groups) {
        return;
    }
    let b = gq / params.s;
    let q = gq - b * params.s;
    let c0 = wid.y * ib4;
    let relu = (params.flags & 1u) != 0u;
    let base = lid * (PER / 4u);
    for (var e = 0u; e < K * ib4; e++) {
        dxs4[base + e] = vec4(0.0);
    }
    for (var o = 0u; o < cout; o++) {
        let idx = pooled_index(b, o, q);
        let row = base + min(argmax[idx], K - 1u) * ib4;
        let dz = masked_grad(idx, relu);
        // Channel vec4s past Cin4 (the last block) are never stored.
        let wrow = o * cin4;
        for (var j = 0u; j < ib4; j++) {
            dxs4[row + j] += wu[wrow + min(c0 + j, cin4 - 1u)] * dz;
        }
    }
    for (var j = 0u; j < ib4; j++) {
        let ch = 4u * (c0 + j);
        if (ch >= cin) {
            break;
        }
        // Rows of channels ch .. ch + 3 of group q (columns as vec4s).
        let r0 = dx_row4(b, ch, q);
        let rs = params.stride / 4u;
        for (var c = 0u; c < k4; c++) {
            let e = base + 4u * c * ib4 + j;
            // Columns 4c .. 4c + 3, each holding channels ch .. ch + 3.
            let v0 = dxs4[e];
            let v1 = dxs4[e + ib4];
            let v2 = dxs4[e + 2u * ib4];
            let v3 = dxs4[e + 3u * ib4];
            store_dx(r0 + c, vec4(v0.x, v1.x, v2.x, v3.x));
            if (ch + 1u < cin) {
                store_dx(r0 + rs + c, vec4(v0.y, v1.y, v2.y, v3.y));
            }
            if (ch + 2u < cin) {
                store_dx(r0 + 2u * rs + c, vec4(v0.z, v1.z, v2.z, v3.z));
            }
            if (ch + 3u < cin) {
                store_dx(r0 + 3u * rs + c, vec4(v0.w, v1.w, v2.w, v3.w));
            }
        }
    }
}
