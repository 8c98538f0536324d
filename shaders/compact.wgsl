// Group compaction (src/ops/compact.rs): the ball query pads each group of K
// neighbours with copies of its first one, and those copies change neither a
// max-pool nor its gradient. A compacted stage keeps only the first K_c
// columns of each group (K_c >= its length, a multiple of 4) in one flat
// `[1, C, P]` tensor, groups sorted into classes of equal K_c.

struct Params {
    count: u32, // group_lengths: groups; gather_columns: output columns Bo * Po
    k: u32,     // group_lengths: neighbours per group
    po: u32,    // gather_columns: columns per output cloud
    ps: u32,    // gather_columns: columns per source cloud
    c: u32,     // gather_columns: channels
    src_cols: u32, // gather_columns: Bs * Ps
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> idx: array<u32>;           // [G, K]
@group(0) @binding(2) var<storage, read_write> lengths: array<u32>; // [G]
@group(0) @binding(3) var<storage, read> src: array<f32>;           // [Bs, C, Ps]
@group(0) @binding(4) var<storage, read> map: array<u32>;           // [Bo, Po]
@group(0) @binding(5) var<storage, read_write> out: array<f32>;     // [Bo, C, Po]
// gather_columns4: the same src, map and out as vec4s of columns.
@group(0) @binding(6) var<storage, read> src4: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> out4: array<vec4<f32>>;

// A map entry that reads zeros.
const NONE: u32 = 0xffffffffu;

// lengths[g] = 1 + the last k whose index differs from the group's first:
// every column from there on repeats column 0.
@compute @workgroup_size(WG)
fn group_lengths(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let g = linear_id(wid, nwg, lid, WG);
    if (g >= params.count) {
        return;
    }
    let row = g * params.k;
    let first = idx[row];
    var len = 1u;
    for (var k = 1u; k < params.k; k++) {
        if (idx[row + k] != first) {
            len = k + 1u;
        }
    }
    lengths[g] = len;
}

// out[bo, c, p] = src[m / Ps, c, m % Ps] with m = map[bo * Po + p]; 0 where m = NONE.
@compute @workgroup_size(WG)
fn gather_columns(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.count) {
        return;
    }
    let bo = id / params.po;
    let p = id - bo * params.po;
    var o = bo * params.c * params.po + p;
    let m = map[id];
    if (m == NONE) {
        for (var ch = 0u; ch < params.c; ch++) {
            out[o] = 0.0;
            o += params.po;
        }
        return;
    }
    // Entries past the source (a map builder's bug) read its last column.
    let mc = min(m, params.src_cols - 1u);
    let bs = mc / params.ps;
    var i = bs * params.c * params.ps + (mc - bs * params.ps);
    for (var ch = 0u; ch < params.c; ch++) {
        out[o] = src[i];
        o += params.po;
        i += params.ps;
    }
}

// gather_columns where Po and Ps are multiples of 4 and the map moves whole
// aligned quads (map[4q + i] = map[4q] + i, or NONE for all four): one
// invocation per output quad, by vec4 copies (on lavapipe a vec4 access
// costs about what a scalar one does). params.count = Bo * Po / 4; the
// caller checks the quads.
@compute @workgroup_size(WG)
fn gather_columns4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.count) {
        return;
    }
    let po4 = params.po / 4u;
    let ps4 = params.ps / 4u;
    let bo = id / po4;
    let p = id - bo * po4;
    var o = bo * params.c * po4 + p;
    let m = map[4u * id];
    if (m == NONE) {
        for (var ch = 0u; ch < params.c; ch++) {
            out4[o] = vec4(0.0);
            o += po4;
        }
        return;
    }
    let mc = min(m, params.src_cols - 4u) / 4u;
    let bs = mc / ps4;
    var i = bs * params.c * ps4 + (mc - bs * ps4);
    for (var ch = 0u; ch < params.c; ch++) {
        out4[o] = src4[i];
        o += po4;
        i += ps4;
    }
}
