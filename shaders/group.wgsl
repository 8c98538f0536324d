// Gathering and grouping. One invocation per output column, looping over the
// channels: consecutive invocations (SIMD lanes) write consecutive columns of
// the channel-major output. Indices are clamped to N - 1 (the GPU cannot
// report errors; the CPU twin clamps the same way).

struct Params {
    batch: u32,
    n: u32,     // points per cloud
    s: u32,     // centres (or gathered points) per cloud
    k: u32,     // neighbours per centre
    c: u32,     // feature channels (0: none)
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> xyz: array<f32>;          // [B, N, 3]
@group(0) @binding(2) var<storage, read> centers: array<f32>;      // [B, S, 3]
@group(0) @binding(3) var<storage, read> features: array<f32>;     // [B, C, N]
@group(0) @binding(4) var<storage, read> idx: array<u32>;          // [B, S] or [B, S, K]
@group(0) @binding(5) var<storage, read_write> out: array<f32>;
// group_points4: the same idx and out, four columns at a time.
@group(0) @binding(6) var<storage, read> idx4: array<vec4<u32>>;
@group(0) @binding(7) var<storage, read_write> out4: array<vec4<f32>>;

// out [B, S, 3] = xyz[b, idx[b, s], :]
@compute @workgroup_size(WG)
fn gather_points(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.batch * params.s) {
        return;
    }
    let b = id / params.s;
    let p = 3u * (b * params.n + min(idx[id], params.n - 1u));
    out[3u * id] = xyz[p];
    out[3u * id + 1u] = xyz[p + 1u];
    out[3u * id + 2u] = xyz[p + 2u];
}

// out [B, 3 + C, S * K]: column s * K + k = [xyz[j] - centre[s], features[:, j]], j = idx[b, s, k].
@compute @workgroup_size(WG)
fn group_points(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    let cols = params.s * params.k;
    if (id >= params.batch * cols) {
        return;
    }
    let b = id / cols;
    let col = id - b * cols;
    let centre = 3u * (b * params.s + col / params.k);
    let j = min(idx[id], params.n - 1u);
    let p = 3u * (b * params.n + j);
    let channels = 3u + params.c;
    var o = b * channels * cols + col;
    out[o] = xyz[p] - centers[centre];
    out[o + cols] = xyz[p + 1u] - centers[centre + 1u];
    out[o + 2u * cols] = xyz[p + 2u] - centers[centre + 2u];
    o += 3u * cols;
    var f = b * params.c * params.n + j;
    for (var ch = 0u; ch < params.c; ch++) {
        out[o] = features[f];
        o += cols;
        f += params.n;
    }
}

// group_points for K % 4 == 0: four columns (of one centre) per invocation,
// written as vec4s. lavapipe runs each storage access as a loop over the SIMD
// lanes; a vec4 store costs about what a scalar one does.
@compute @workgroup_size(WG)
fn group_points4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    let quads = params.s * params.k / 4u;
    if (id >= params.batch * quads) {
        return;
    }
    let n = params.n;
    let b = id / quads;
    let q = id - b * quads;
    let centre = 3u * (b * params.s + (4u * q) / params.k);
    let j = min(idx4[id], vec4<u32>(n - 1u));
    let p = 3u * (vec4<u32>(b * n) + j);
    let channels = 3u + params.c;
    var o = b * channels * quads + q;
    for (var d = 0u; d < 3u; d++) {
        let x = vec4<f32>(xyz[p.x + d], xyz[p.y + d], xyz[p.z + d], xyz[p.w + d]);
        out4[o] = x - vec4<f32>(centers[centre + d]);
        o += quads;
    }
    var f = vec4<u32>(b * params.c * n) + j;
    for (var ch = 0u; ch < params.c; ch++) {
        out4[o] = vec4<f32>(features[f.x], features[f.y], features[f.z], features[f.w]);
        o += quads;
        f += vec4<u32>(n);
    }
}

// out [B, 3 + C, N] = [xyz (absolute, transposed), features].
@compute @workgroup_size(WG)
fn group_all(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    let n = params.n;
    if (id >= params.batch * n) {
        return;
    }
    let b = id / n;
    let j = id - b * n;
    var o = b * (3u + params.c) * n + j;
    out[o] = xyz[3u * id];
    out[o + n] = xyz[3u * id + 1u];
    out[o + 2u * n] = xyz[3u * id + 2u];
    o += 3u * n;
    var f = b * params.c * n + j;
    for (var ch = 0u; ch < params.c; ch++) {
        out[o] = features[f];
        o += n;
        f += n;
    }
}
