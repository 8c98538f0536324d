// Farthest point sampling with one subgroup per cloud: the workgroup is
// exactly one subgroup, so the per-step argmax is two subgroup reductions and
// needs no barrier. These are the variants for software adapters (lavapipe:
// subgroup = 8 SIMD lanes), where barriers are expensive. Same semantics as
// fps.wgsl. Needs the SUBGROUP feature.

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
@group(0) @binding(2) var<storage, read_write> min_dist: array<f32>; // [B, N] scratch (global variant)
@group(0) @binding(3) var<storage, read_write> picked: array<u32>;   // [B, npoint]

// Must equal the adapter's (fixed) subgroup size; set by the host.
override SG: u32 = 8u;
// Points per lane held in registers by `fps_subgroup_private`: N <= LANE_POINTS * SG.
// It runs all steps in one dispatch (s_begin = 1, s_end = npoint).
const LANE_POINTS: u32 = 512u;

fn point(i: u32) -> vec3<f32> {
    return vec3<f32>(xyz[3u * i], xyz[3u * i + 1u], xyz[3u * i + 2u]);
}

// Lane `lid` owns points lid, lid + SG, ...; the cloud and the running
// minimum live in per-lane arrays. Indexed by the loop counter (uniform across
// lanes), these become contiguous vector loads on lavapipe instead of gathers.
// The point loop does four points per iteration: lavapipe ends an
// invocation's loops after 65535 iterations in all (src/ops/fps.rs), and
// 2400 -> 512 at one point per iteration would need ~154k. Slots past a
// lane's points hold distance -1, which never wins (strict '>' from -1).
@compute @workgroup_size(SG)
fn fps_subgroup_private(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let cloud = wid.x;
    let n = params.n;
    let base = cloud * n;
    var px: array<f32, LANE_POINTS>;
    var py: array<f32, LANE_POINTS>;
    var pz: array<f32, LANE_POINTS>;
    var dist: array<f32, LANE_POINTS>;
    let count = (n + SG - 1u - lid) / SG;
    // The same for every lane: quads of lane 0's points.
    let quads = ((n + SG - 1u) / SG + 3u) / 4u;
    for (var k = 0u; k < 4u * quads; k++) {
        if (k < count) {
            let p = point(base + lid + k * SG);
            px[k] = p.x;
            py[k] = p.y;
            pz[k] = p.z;
            dist[k] = 1e10;
        } else {
            px[k] = 0.0;
            py[k] = 0.0;
            pz[k] = 0.0;
            dist[k] = -1.0;
        }
    }
    if (lid == 0u) {
        picked[cloud * params.npoint] = 0u;
    }
    var c = point(base);
    for (var s = 1u; s < params.npoint; s++) {
        var best = Best(-1.0, 0u, 0.0);
        for (var q = 0u; q < quads; q++) {
            let k = 4u * q;
            best = visit(best, k, min(dist[k], sq(px[k], py[k], pz[k], c)));
            dist[k] = best.last;
            best = visit(best, k + 1u, min(dist[k + 1u], sq(px[k + 1u], py[k + 1u], pz[k + 1u], c)));
            dist[k + 1u] = best.last;
            best = visit(best, k + 2u, min(dist[k + 2u], sq(px[k + 2u], py[k + 2u], pz[k + 2u], c)));
            dist[k + 2u] = best.last;
            best = visit(best, k + 3u, min(dist[k + 3u], sq(px[k + 3u], py[k + 3u], pz[k + 3u], c)));
            dist[k + 3u] = best.last;
        }
        let top = subgroupMax(best.d);
        let last = subgroupMin(select(0xffffffffu, lid + best.k * SG, best.d == top));
        if (lid == 0u) {
            picked[cloud * params.npoint + s] = last;
        }
        c = point(base + last);
    }
}

// The running best of a lane (strict '>' keeps its lowest index on ties),
// and the distance just visited (to store back).
struct Best {
    d: f32,
    k: u32,
    last: f32,
}

fn sq(x: f32, y: f32, z: f32, c: vec3<f32>) -> f32 {
    let dx = x - c.x;
    let dy = y - c.y;
    let dz = z - c.z;
    return dx * dx + dy * dy + dz * dz;
}

fn visit(b: Best, k: u32, m: f32) -> Best {
    if (m > b.d) {
        return Best(m, k, m);
    }
    return Best(b.d, b.k, m);
}

// Any N: the running minimum lives in the global scratch buffer, so the
// steps can be split over dispatches.
@compute @workgroup_size(SG)
fn fps_subgroup(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let cloud = wid.x;
    let n = params.n;
    let base = cloud * n;
    let first = params.s_begin == 1u;
    if (first) {
        for (var i = lid; i < n; i += SG) {
            min_dist[base + i] = 1e10;
        }
        if (lid == 0u) {
            picked[cloud * params.npoint] = 0u;
        }
    }
    var c = point(base + select(picked[cloud * params.npoint + params.s_begin - 1u], 0u, first));
    for (var s = params.s_begin; s < params.s_end; s++) {
        var bd = -1.0;
        var bi = 0u;
        for (var i = lid; i < n; i += SG) {
            let d3 = point(base + i) - c;
            let d = d3.x * d3.x + d3.y * d3.y + d3.z * d3.z;
            let m = min(min_dist[base + i], d);
            min_dist[base + i] = m;
            if (m > bd) {
                bd = m;
                bi = i;
            }
        }
        let top = subgroupMax(bd);
        let last = subgroupMin(select(0xffffffffu, bi, bd == top));
        if (lid == 0u) {
            picked[cloud * params.npoint + s] = last;
        }
        c = point(base + last);
    }
}
