// Farthest point sampling with one subgroup per cloud: the workgroup is
// exactly one subgroup, so the per-step argmax is two subgroup reductions and
// needs no barrier. These are the variants for software adapters (lavapipe:
// subgroup = 8 SIMD lanes), where barriers are expensive. Same semantics as
// fps.wgsl. Needs the SUBGROUP feature.

struct Params {
    batch: u32,
    n: u32,
    npoint: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> xyz: array<f32>;            // [B, N, 3]
@group(0) @binding(2) var<storage, read_write> min_dist: array<f32>; // [B, N] scratch (global variant)
@group(0) @binding(3) var<storage, read_write> picked: array<u32>;   // [B, npoint]

// Must equal the adapter's (fixed) subgroup size; set by the host.
override SG: u32 = 8u;
// Points per lane held in registers by `fps_subgroup_private`: N <= LANE_POINTS * SG.
const LANE_POINTS: u32 = 512u;

fn point(i: u32) -> vec3<f32> {
    return vec3<f32>(xyz[3u * i], xyz[3u * i + 1u], xyz[3u * i + 2u]);
}

// Lane `lid` owns points lid, lid + SG, ...; the cloud and the running
// minimum live in per-lane arrays. Indexed by the loop counter (uniform across
// lanes), these become contiguous vector loads on lavapipe instead of gathers.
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
    for (var k = 0u; k < count; k++) {
        let p = point(base + lid + k * SG);
        px[k] = p.x;
        py[k] = p.y;
        pz[k] = p.z;
        dist[k] = 1e10;
    }
    if (lid == 0u) {
        picked[cloud * params.npoint] = 0u;
    }
    var c = point(base);
    for (var s = 1u; s < params.npoint; s++) {
        var bd = -1.0;
        var bk = 0u;
        for (var k = 0u; k < count; k++) {
            let dx = px[k] - c.x;
            let dy = py[k] - c.y;
            let dz = pz[k] - c.z;
            let m = min(dist[k], dx * dx + dy * dy + dz * dz);
            dist[k] = m;
            // Strict '>' keeps this lane's lowest index on ties.
            if (m > bd) {
                bd = m;
                bk = k;
            }
        }
        let top = subgroupMax(bd);
        let last = subgroupMin(select(0xffffffffu, lid + bk * SG, bd == top));
        if (lid == 0u) {
            picked[cloud * params.npoint + s] = last;
        }
        c = point(base + last);
    }
}

// Any N: the running minimum lives in the global scratch buffer.
@compute @workgroup_size(SG)
fn fps_subgroup(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let cloud = wid.x;
    let n = params.n;
    let base = cloud * n;
    for (var i = lid; i < n; i += SG) {
        min_dist[base + i] = 1e10;
    }
    if (lid == 0u) {
        picked[cloud * params.npoint] = 0u;
    }
    var c = point(base);
    for (var s = 1u; s < params.npoint; s++) {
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
