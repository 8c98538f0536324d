// Helpers of the shared MLP used by both kernel variants (no subgroups, no
// workgroup memory): the weight re-layout for the register-blocked kernels
// and the in-order reduction of the split-K dW / db partial sums.

struct PrepParams {
    rows: u32,   // output rows
    cols: u32,   // valid columns
    cols4: u32,  // output row length (cols rounded up to a multiple of 4)
    trans: u32,  // 1: out[r, c] = src[c, r] (src is [cols, rows]); 0: src[r, c]
    total: u32,  // rows * cols4
    scale: f32,  // every value is multiplied by this
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> pp: PrepParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(5) var<storage, read_write> dst: array<f32>;

// W padded to rows of a multiple of 4 (zeros), optionally transposed and
// scaled: the register-blocked kernels read W rows as vec4s. Grid: grid_1d(total, 64).
@compute @workgroup_size(WG)
fn mlp_prep_w(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let e = linear_id(wid, nwg, lid, WG);
    if (e >= pp.total) {
        return;
    }
    let r = e / pp.cols4;
    let c = e - r * pp.cols4;
    var v = 0.0;
    if (c < pp.cols) {
        v = pp.scale * select(src[r * pp.cols + c], src[c * pp.rows + r], pp.trans != 0u);
    }
    dst[e] = v;
}

struct RedParams {
    n: u32,       // output channels
    k: u32,       // input channels; partial rows hold k + 1 values (the last is db)
    splits: u32,
    total: u32,   // n * (k + 1)
}

@group(0) @binding(0) var<uniform> rp: RedParams;
@group(0) @binding(1) var<storage, read> part: array<f32>;        // [S, N, K + 1]
@group(0) @binding(5) var<storage, read_write> dw: array<f32>;    // [N, K]
@group(0) @binding(6) var<storage, read_write> db: array<f32>;    // [N]

// dW[o, i] = sum over s = 0, 1, ... of part[s, o, i], in that order, so the
// result is bit-identical from run to run. Grid: grid_1d(total, 64).
@compute @workgroup_size(WG)
fn mlp_reduce(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let e = linear_id(wid, nwg, lid, WG);
    if (e >= rp.total) {
        return;
    }
    var acc = 0.0;
    for (var s = 0u; s < rp.splits; s++) {
        acc += part[s * rp.total + e];
    }
    let o = e / (rp.k + 1u);
    let i = e - o * (rp.k + 1u);
    if (i < rp.k) {
        dw[o * rp.k + i] = acc;
    } else {
        db[o] = acc;
    }
}
