// Backward of a shared-MLP layer followed by max-pooling over the K neighbours
// of each group (the last layer of every set abstraction):
//   Y = act(W X + b) [B, Cout, S*K],  F = max over k of Y [B, Cout, S] (arg-max A).
// Only the arg-max column of each (b, o, s) receives gradient, so with
// dz = dF * (F > 0 under ReLU):
//   dW[o, i] = sum_{b,s} dz[b,o,s] X[b, i, s*K + A[b,o,s]],   db[o] = sum dz,
//   dX[b, i, s*K + k] = sum_{o : A[b,o,s] = k} W[o, i] dz[b,o,s]   (o ascending).
// That is Cout*Cin multiply-adds per group instead of the dense K*Cout*Cin.
//
// Layout: one lane per group (b, s) and per block of IB input channels (grid
// y); a workgroup is one subgroup of 8 lanes. A lane copies its group's X block
// [IB, K] into its own slice of workgroup memory once (vec4 loads), then walks
// o: per o it loads A and dF (on lavapipe every storage load costs a loop over
// the SIMD lanes), gathers X[i][A] for dW and scatters W[o, i] dz into its dX
// block, which it finally stores as vec4 rows. Lanes never touch each other's
// slices, so there are no barriers. (Private arrays would be the natural home,
// but on lavapipe a shader with an indirectly indexed 4096-float private array
// did not finish compiling in ten minutes.) dW: each subgroup
// sums its lanes' contributions with subgroupAdd and writes one split-K row of
// partials [split, Cout, Cin + 1] (column Cin = db), reduced in split order by
// mlp_reduce: deterministic, no atomics.

struct Params {
    groups: u32, // B * S
    s: u32,      // groups per batch
    cin: u32,
    cout: u32,
    flags: u32,  // bit 0: ReLU mask, bit 1: compute dX
    k: u32,      // neighbours per group, a multiple of 4
    ib: u32,     // input channels per lane; ib * k <= PER
    _pad0: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x4: array<vec4<f32>>;       // [B, Cin, S*K/4]
@group(0) @binding(2) var<storage, read> w: array<f32>;              // [Cout, Cin]
@group(0) @binding(3) var<storage, read> pooled: array<f32>;         // [B, Cout, S]
@group(0) @binding(4) var<storage, read> argmax: array<u32>;         // [B, Cout, S]
@group(0) @binding(5) var<storage, read> grad: array<f32>;           // [B, Cout, S]
@group(0) @binding(6) var<storage, read_write> dx4: array<vec4<f32>>; // [B, Cin, S*K/4]
@group(0) @binding(7) var<storage, read_write> part: array<f32>;     // [splits, Cout, Cin + 1]

// K and IB are runtime values, not pipeline constants, on purpose: with
// constants lavapipe unrolls the loops and LLVM spent minutes compiling.
const WG: u32 = 8u;
// Floats of workgroup memory per lane and array: 2 * 8 * 512 * 4 bytes = 32 KiB.
const PER: u32 = 512u;

var<workgroup> xs: array<f32, 4096>;
var<workgroup> dxs: array<f32, 4096>;

@compute @workgroup_size(8)
fn pooled_linear_backward(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(subgroup_id) sub: u32,
    @builtin(num_subgroups) subs: u32,
) {
    let cin = params.cin;
    let cout = params.cout;
    let K = params.k;
    let IB = params.ib;
    let k4 = K / 4u;
    let gq = wid.x * WG + lid;
    // Lanes past the last group take part in the subgroup sums with zeros.
    let valid = gq < params.groups;
    let g = min(gq, params.groups - 1u);
    let b = g / params.s;
    let q = g - b * params.s;
    let i0 = wid.y * IB;
    let split = wid.x * subs + sub;
    let relu = (params.flags & 1u) != 0u;
    let need_dx = (params.flags & 2u) != 0u;
    let base = lid * PER;

    for (var i = 0u; i < IB; i++) {
        let ch = min(i0 + i, cin - 1u);
        let row = ((b * cin + ch) * params.s + q) * k4;
        for (var j = 0u; j < k4; j++) {
            let v = x4[row + j];
            let e = base + i * K + 4u * j;
            xs[e] = v.x;
            xs[e + 1u] = v.y;
            xs[e + 2u] = v.z;
            xs[e + 3u] = v.w;
            dxs[e] = 0.0;
            dxs[e + 1u] = 0.0;
            dxs[e + 2u] = 0.0;
            dxs[e + 3u] = 0.0;
        }
    }

    for (var o = 0u; o < cout; o++) {
        let idx = (b * cout + o) * params.s + q;
        let a = base + min(argmax[idx], K - 1u);
        var dz = grad[idx];
        if (relu) {
            dz = select(0.0, dz, pooled[idx] > 0.0);
        }
        dz = select(0.0, dz, valid);
        let prow = (split * cout + o) * (cin + 1u);
        if (wid.y == 0u) {
            let db = subgroupAdd(dz);
            if (lane == 0u) {
                part[prow + cin] = db;
            }
        }
        for (var i = 0u; i < IB; i++) {
            let ch = i0 + i;
            let dw = subgroupAdd(dz * xs[a + i * K]);
            if (lane == 0u && ch < cin) {
                part[prow + ch] = dw;
            }
            if (need_dx) {
                dxs[a + i * K] += w[o * cin + min(ch, cin - 1u)] * dz;
            }
        }
    }

    if (!(valid && need_dx)) {
        return;
    }
    for (var i = 0u; i < IB; i++) {
        let ch = i0 + i;
        if (ch >= cin) {
            break;
        }
        let row = ((b * cin + ch) * params.s + q) * k4;
        for (var j = 0u; j < k4; j++) {
            let e = base + i * K + 4u * j;
            dx4[row + j] = vec4(dxs[e], dxs[e + 1u], dxs[e + 2u], dxs[e + 3u]);
        }
    }
}
