// Farthest point sampling with one subgroup per cloud: the workgroup is
// exactly one subgroup, so the per-step argmax is two subgroup reductions and
// needs no barrier. This is the variant for software adapters (lavapipe:
// subgroup = 8 SIMD lanes), where barriers are expensive. Same semantics as fps.wgsl.


struct Params {
    batch: u32,
    n: u32,
    npoint: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> xyz: array<f32>;            // [B, N, 3]
@group(0) @binding(2) var<storage, read_write> min_dist: array<f32>; // [B, N] scratch
@group(0) @binding(3) var<storage, read_write> picked: array<u32>;   // [B, npoint]

// Must equal the adapter's (fixed) subgroup size; set by the host.
override SG: u32 = 8u;

fn point(i: u32) -> vec3<f32> {
    return vec3<f32>(xyz[3u * i], xyz[3u * i + 1u], xyz[3u * i + 2u]);
}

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
