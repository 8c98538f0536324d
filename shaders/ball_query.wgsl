// Ball query: for each centre, the first NSAMPLE points in index order with
// squared distance < r^2 (strict), the remaining slots padded with the first
// one found; an empty ball gets its nearest point (ties: lowest index).
// One invocation per centre: the SIMD lanes scan the same point together, so
// point loads are uniform and the centre stays in registers.

struct Params {
    batch: u32,
    n: u32,
    s: u32,
    nsample: u32,
    r2: f32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> xyz: array<f32>;         // [B, N, 3]
@group(0) @binding(2) var<storage, read> centers: array<f32>;     // [B, S, 3]
@group(0) @binding(3) var<storage, read_write> idx: array<u32>;   // [B, S, nsample]

const WG: u32 = 64u;

fn point(i: u32) -> vec3<f32> {
    return vec3<f32>(xyz[3u * i], xyz[3u * i + 1u], xyz[3u * i + 2u]);
}

// Written out (not dot()) so the CPU twin can round identically.
fn dist2(p: vec3<f32>, c: vec3<f32>) -> f32 {
    let d = p - c;
    return d.x * d.x + d.y * d.y + d.z * d.z;
}

@compute @workgroup_size(WG)
fn ball_query(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = (wid.y * nwg.x + wid.x) * WG + lid;
    if (id >= params.batch * params.s) {
        return;
    }
    let n = params.n;
    let k = params.nsample;
    let base = (id / params.s) * n;
    let c = vec3<f32>(centers[3u * id], centers[3u * id + 1u], centers[3u * id + 2u]);
    let out = id * k;
    var count = 0u;
    var first = 0u;
    for (var j = 0u; j < n; j++) {
        if (dist2(point(base + j), c) < params.r2) {
            if (count == 0u) {
                first = j;
            }
            idx[out + count] = j;
            count++;
            if (count == k) {
                break;
            }
        }
    }
    if (count == 0u) {
        // Rare (the centre is normally a cloud point): a second scan for the nearest.
        var best = dist2(point(base), c);
        for (var j = 1u; j < n; j++) {
            let d = dist2(point(base + j), c);
            if (d < best) {
                best = d;
                first = j;
            }
        }
    }
    for (var s = count; s < k; s++) {
        idx[out + s] = first;
    }
}
