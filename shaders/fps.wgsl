// Farthest point sampling, one workgroup per cloud, tree reduction in
// workgroup memory. The portable variant (hardware adapters and adapters
// without subgroups). Semantics: start at index 0; running minimum of squared
// distance initialised to 1e10; next = argmax, ties to the lowest index.

struct Params {
    batch: u32,
    n: u32,
    npoint: u32,
    // Steps s_begin .. s_end of this dispatch (src/ops/fps.rs splits the
    // steps where lavapipe's per-invocation loop budget would cut them);
    // s_begin == 1 starts the cloud, a later chunk resumes from min_dist and
    // the last pick.
    s_begin: u32,
    s_end: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> xyz: array<f32>;            // [B, N, 3]
@group(0) @binding(2) var<storage, read_write> min_dist: array<f32>; // [B, N] scratch
@group(0) @binding(3) var<storage, read_write> picked: array<u32>;   // [B, npoint]

var<workgroup> best_dist: array<f32, WG>;
var<workgroup> best_index: array<u32, WG>;

fn point(i: u32) -> vec3<f32> {
    return vec3<f32>(xyz[3u * i], xyz[3u * i + 1u], xyz[3u * i + 2u]);
}

@compute @workgroup_size(WG)
fn fps_workgroup(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let cloud = wid.x;
    let n = params.n;
    let base = cloud * n;
    let first = params.s_begin == 1u;
    if (first) {
        for (var i = lid; i < n; i += WG) {
            min_dist[base + i] = 1e10;
        }
        if (lid == 0u) {
            picked[cloud * params.npoint] = 0u;
        }
    }
    var last = select(picked[cloud * params.npoint + params.s_begin - 1u], 0u, first);
    for (var s = params.s_begin; s < params.s_end; s++) {
        let c = point(base + last);
        var bd = -1.0;
        var bi = 0u;
        for (var i = lid; i < n; i += WG) {
            let d3 = point(base + i) - c;
            let d = d3.x * d3.x + d3.y * d3.y + d3.z * d3.z;
            let m = min(min_dist[base + i], d);
            min_dist[base + i] = m;
            // Strict '>' keeps the lowest index among this invocation's points.
            if (m > bd) {
                bd = m;
                bi = i;
            }
        }
        best_dist[lid] = bd;
        best_index[lid] = bi;
        workgroupBarrier();
        for (var stride = WG / 2u; stride > 0u; stride = stride / 2u) {
            if (lid < stride) {
                let od = best_dist[lid + stride];
                let oi = best_index[lid + stride];
                let md = best_dist[lid];
                if (od > md || (od == md && oi < best_index[lid])) {
                    best_dist[lid] = od;
                    best_index[lid] = oi;
                }
            }
            workgroupBarrier();
        }
        last = best_index[0];
        // Everyone must read the winner before lane 0 overwrites it next round.
        workgroupBarrier();
        if (lid == 0u) {
            picked[cloud * params.npoint + s] = last;
        }
    }
}
