// Offscreen point splatting (src/render/splat.rs).
//
// The host projects the points (f32, once) and hands over integer splats:
// pixel centre (i32 bits), depth (f32 bits of a positive depth, so u32 order is
// depth order), object id, and a shaded RGBA8 colour. Everything here is integer
// arithmetic, so every adapter produces the same image as the CPU twin.
//
// 1. splat_depth:   atomicMin of the depth over a disc of `radius` pixels per point.
// 2. splat_winner:  points whose depth equals the buffer atomicMin their index:
//                   the nearest point wins, ties go to the smallest index.
// 3. shade:         winner colour, background where none, and an outline where a
//                   pixel of object 1 has a 4-neighbour of another object or background.

struct Params {
    width: u32,
    height: u32,
    count: u32,      // splats
    radius: u32,     // disc radius in pixels (0: one pixel)
    background: u32, // packed RGBA8
    outline: u32,    // packed RGBA8
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> splats: array<vec4<u32>>;        // [N] (x, y, depth, object)
@group(0) @binding(2) var<storage, read> colours: array<u32>;             // [N] packed RGBA8
@group(0) @binding(3) var<storage, read_write> depth: array<atomic<u32>>; // [H * W], u32::MAX = empty
@group(0) @binding(4) var<storage, read_write> winner: array<atomic<u32>>; // [H * W], u32::MAX = none
@group(0) @binding(5) var<storage, read_write> image: array<u32>;         // [H * W] packed RGBA8
@group(0) @binding(6) var<storage, read> winner_in: array<u32>;           // the winner buffer, read-only

const NONE: u32 = 0xffffffffu;
const ACTIVATED: u32 = 1u;

@compute @workgroup_size(WG)
fn splat_depth(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.count) {
        return;
    }
    let s = splats[i];
    let cx = bitcast<i32>(s.x);
    let cy = bitcast<i32>(s.y);
    let r = i32(params.radius);
    let w = i32(params.width);
    let h = i32(params.height);
    for (var dy = -r; dy <= r; dy++) {
        let y = cy + dy;
        if (y < 0 || y >= h) {
            continue;
        }
        for (var dx = -r; dx <= r; dx++) {
            let x = cx + dx;
            if (x < 0 || x >= w || dx * dx + dy * dy > r * r) {
                continue;
            }
            atomicMin(&depth[u32(y) * params.width + u32(x)], s.z);
        }
    }
}

@compute @workgroup_size(WG)
fn splat_winner(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.count) {
        return;
    }
    let s = splats[i];
    let cx = bitcast<i32>(s.x);
    let cy = bitcast<i32>(s.y);
    let r = i32(params.radius);
    let w = i32(params.width);
    let h = i32(params.height);
    for (var dy = -r; dy <= r; dy++) {
        let y = cy + dy;
        if (y < 0 || y >= h) {
            continue;
        }
        for (var dx = -r; dx <= r; dx++) {
            let x = cx + dx;
            if (x < 0 || x >= w || dx * dx + dy * dy > r * r) {
                continue;
            }
            let p = u32(y) * params.width + u32(x);
            if (atomicLoad(&depth[p]) == s.z) {
                atomicMin(&winner[p], i);
            }
        }
    }
}

// Object id of the point covering pixel p, NONE for background.
fn object_at(p: u32) -> u32 {
    let k = winner_in[p];
    if (k == NONE) {
        return NONE;
    }
    return splats[k].w;
}

@compute @workgroup_size(WG)
fn shade(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let p = linear_id(wid, nwg, lid, WG);
    let w = params.width;
    if (p >= w * params.height) {
        return;
    }
    let k = winner_in[p];
    if (k == NONE) {
        image[p] = params.background;
        return;
    }
    var edge = false;
    if (splats[k].w == ACTIVATED) {
        // Neighbours outside the image do not count: the frame is not an edge.
        let x = p % w;
        let y = p / w;
        if (x > 0u && object_at(p - 1u) != ACTIVATED) {
            edge = true;
        }
        if (x + 1u < w && object_at(p + 1u) != ACTIVATED) {
            edge = true;
        }
        if (y > 0u && object_at(p - w) != ACTIVATED) {
            edge = true;
        }
        if (y + 1u < params.height && object_at(p + w) != ACTIVATED) {
            edge = true;
        }
    }
    image[p] = select(colours[k], params.outline, edge);
}
