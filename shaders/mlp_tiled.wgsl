// Shared MLP (1x1 convolution), workgroup-tiled kernels for hardware GPUs:
// 64 x 64 output tiles, 16-deep K tiles staged in workgroup memory, 4 x 4
// outputs per invocation. Same semantics and summation order as mlp.wgsl's
// register-blocked kernels (bias first, then K ascending), no subgroups.

struct Params {
    batch: u32,
    k: u32,     // input channels (reduction length)
    n: u32,     // output channels
    p: u32,     // points
    flags: u32, // bit 0: ReLU, bit 1: add bias, bit 2: W is given transposed ([K, N])
    drop_key: u32,       // DROPOUT (see mlp.wgsl)
    drop_threshold: u32,
    drop_scale: f32,
    w_scale: f32,        // W is multiplied by this as it is loaded
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;            // [B, K, P]
@group(0) @binding(2) var<storage, read> w: array<f32>;            // [N, K], or [K, N] when transposed
@group(0) @binding(3) var<storage, read> bias: array<f32>;         // [N], or a dummy
@group(0) @binding(4) var<storage, read> mask: array<f32>;         // [B, K, P], MASK only
@group(0) @binding(5) var<storage, read_write> y: array<f32>;      // [B, N, P]
@group(0) @binding(7) var<storage, read> omask: array<f32>;        // [B, N, P], OUT_MASK only

// Input is X * (mask > 0): the ReLU backward applied to dY while computing dX.
override MASK: bool = false;
// Output is Y * (omask > 0) (see mlp.wgsl).
override OUT_MASK: bool = false;
// Output is dropout(act(W X + b)) (see mlp.wgsl).
override DROPOUT: bool = false;

// Workgroups are SIDE x SIDE invocations, each owning 4 x 4 outputs of a tile.
const T: u32 = 4u * SIDE; // output tile edge (channels and points)
const TK: u32 = 16u;      // reduction tile depth
// Staging a tile takes 4 loads per invocation (the `j < 4u` loops).
const_assert TK * T == 4u * SIDE * SIDE;

var<workgroup> ws: array<f32, TK * T>; // [TK][T] weights
var<workgroup> xs: array<f32, TK * T>; // [TK][T] inputs

fn weight(o: u32, k: u32) -> f32 {
    if (o >= params.n || k >= params.k) {
        return 0.0;
    }
    if ((params.flags & 4u) != 0u) {
        return params.w_scale * w[k * params.n + o];
    }
    return params.w_scale * w[o * params.k + k];
}

fn input(b: u32, k: u32, p: u32) -> f32 {
    if (k >= params.k || p >= params.p) {
        return 0.0;
    }
    let i = (b * params.k + k) * params.p + p;
    var v = x[i];
    if (MASK && !(mask[i] > 0.0)) {
        v = 0.0;
    }
    return v;
}

fn act(v: f32) -> f32 {
    return select(v, max(v, 0.0), (params.flags & 1u) != 0u);
}

// Invocation (tx, ty) owns outputs o0 + 4 ty + r and points p0 + tx + SIDE c.
// Grid: x = ceil(P / T), y = ceil(N / T), z = B.
@compute @workgroup_size(SIDE, SIDE)
fn mlp_tiled(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let tx = lid.x;
    let ty = lid.y;
    let tid = ty * SIDE + tx;
    let p0 = wid.x * T;
    let o0 = wid.y * T;
    let b = wid.z;
    let ob = o0 + 4u * ty;
    var bv = vec4(0.0);
    if ((params.flags & 2u) != 0u) {
        let last = params.n - 1u;
        bv = vec4(bias[min(ob, last)], bias[min(ob + 1u, last)], bias[min(ob + 2u, last)], bias[min(ob + 3u, last)]);
    }
    var a0 = vec4(bv.x);
    var a1 = vec4(bv.y);
    var a2 = vec4(bv.z);
    var a3 = vec4(bv.w);
    for (var k0 = 0u; k0 < params.k; k0 += TK) {
        for (var j = 0u; j < 4u; j++) {
            let e = tid + SIDE * SIDE * j;
            // Consecutive invocations read consecutive k of a W row ...
            ws[(e % TK) * T + e / TK] = weight(o0 + e / TK, k0 + e % TK);
            // ... and consecutive points of an X row.
            xs[e] = input(b, k0 + e / T, p0 + e % T);
        }
        workgroupBarrier();
        for (var kk = 0u; kk < TK; kk++) {
            let wr = kk * T + 4u * ty;
            let xr = kk * T + tx;
            let xv = vec4(xs[xr], xs[xr + SIDE], xs[xr + 2u * SIDE], xs[xr + 3u * SIDE]);
            a0 = fma(vec4(ws[wr]), xv, a0);
            a1 = fma(vec4(ws[wr + 1u]), xv, a1);
            a2 = fma(vec4(ws[wr + 2u]), xv, a2);
            a3 = fma(vec4(ws[wr + 3u]), xv, a3);
        }
        workgroupBarrier();
    }
    let acc = array<vec4<f32>, 4>(a0, a1, a2, a3);
    for (var r = 0u; r < 4u; r++) {
        let o = ob + r;
        if (o < params.n) {
            for (var c = 0u; c < 4u; c++) {
                let p = p0 + tx + SIDE * c;
                if (p < params.p) {
                    let i = (b * params.n + o) * params.p + p;
                    var v = act(acc[r][c]);
                    if (DROPOUT) {
                        v = select(0.0, v * params.drop_scale, dropout_keep(i, params.drop_key, params.drop_threshold));
                    }
                    if (OUT_MASK && !(omask[i] > 0.0)) {
                        v = 0.0;
                    }
                    y[i] = v;
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------
// dW and db partial sums, split-K over the flattened points t = b P + p:
// part[s, o, i] = sum over t in split s of dZ[o, t] X[i, t], with the input
// row i = K standing for the constant 1 (so column K is db). dZ = dY, times
// (Y > 0) when MASK. Points are summed in order; mlp_backward.wgsl sums the
// splits in order. Grid: x = ceil((K + 1) / T), y = ceil(N / T), z = splits.

struct DwParams {
    batch: u32,
    k: u32,
    n: u32,
    p: u32,
    steps: u32, // points per split
    total: u32, // B * P
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> dwp: DwParams;
@group(0) @binding(2) var<storage, read> dy: array<f32>;           // [B, N, P]
@group(0) @binding(5) var<storage, read_write> part: array<f32>;  // [S, N, K + 1]

fn dz_at(o: u32, t: u32, t1: u32) -> f32 {
    if (o >= dwp.n || t >= t1) {
        return 0.0;
    }
    let b = t / dwp.p;
    let i = (b * dwp.n + o) * dwp.p + (t - b * dwp.p);
    var v = dy[i];
    if (MASK && !(mask[i] > 0.0)) {
        v = 0.0;
    }
    return v;
}

fn x_at(i: u32, t: u32, t1: u32) -> f32 {
    if (i > dwp.k || t >= t1) {
        return 0.0;
    }
    if (i == dwp.k) {
        return 1.0;
    }
    let b = t / dwp.p;
    return x[(b * dwp.k + i) * dwp.p + (t - b * dwp.p)];
}

// Invocation (tx, ty) owns outputs o0 + 4 ty + r and inputs i0 + tx + SIDE c.
@compute @workgroup_size(SIDE, SIDE)
fn mlp_dw_tiled(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let tx = lid.x;
    let ty = lid.y;
    let tid = ty * SIDE + tx;
    let i0 = wid.x * T;
    let o0 = wid.y * T;
    let s = wid.z;
    let t0 = s * dwp.steps;
    let t1 = min(t0 + dwp.steps, dwp.total);
    var a0 = vec4(0.0);
    var a1 = vec4(0.0);
    var a2 = vec4(0.0);
    var a3 = vec4(0.0);
    for (var tb = t0; tb < t1; tb += TK) {
        for (var j = 0u; j < 4u; j++) {
            let e = tid + SIDE * SIDE * j;
            // Consecutive invocations read consecutive points.
            ws[e] = dz_at(o0 + e / TK, tb + e % TK, t1);
            xs[e] = x_at(i0 + e / TK, tb + e % TK, t1);
        }
        workgroupBarrier();
        for (var tt = 0u; tt < TK; tt++) {
            let xv = vec4(xs[tx * TK + tt], xs[(tx + SIDE) * TK + tt], xs[(tx + 2u * SIDE) * TK + tt], xs[(tx + 3u * SIDE) * TK + tt]);
            let wr = 4u * ty * TK + tt;
            a0 = fma(vec4(ws[wr]), xv, a0);
            a1 = fma(vec4(ws[wr + TK]), xv, a1);
            a2 = fma(vec4(ws[wr + 2u * TK]), xv, a2);
            a3 = fma(vec4(ws[wr + 3u * TK]), xv, a3);
        }
        workgroupBarrier();
    }
    let acc = array<vec4<f32>, 4>(a0, a1, a2, a3);
    let row = dwp.k + 1u;
    for (var r = 0u; r < 4u; r++) {
        let o = o0 + 4u * ty + r;
        if (o < dwp.n) {
            for (var c = 0u; c < 4u; c++) {
                let i = i0 + tx + SIDE * c;
                if (i <= dwp.k) {
                    part[(s * dwp.n + o) * row + i] = acc[r][c];
                }
            }
        }
    }
}
