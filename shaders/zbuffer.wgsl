// Z-buffer partial views: V depth images of W x H pixels in one buffer
// [V, H, W] u32, each pixel the bit pattern of the smallest positive camera-z
// (metres) written to it; 0xFFFFFFFF (EMPTY) where nothing was drawn. Positive
// f32 order like their bit patterns, so atomicMin on the bits keeps the nearest.
//
// Pixel convention (OpenCV): pixel (px, py) has its centre at (u, v) = (px, py);
// a point at (u, v) falls in pixel (floor(u + 0.5), floor(v + 0.5)).
//
// Entry points:
// - zb_clear:      fills each view's rectangle `rects[view]` (x0, y0, w, h) of a
//                  depth or id buffer with EMPTY. Only the rectangle is ever
//                  written or read: for meshes it bounds the triangles' jobs, so
//                  the (slow on lavapipe) clear touches the object's pixels only;
//                  pixels outside it read as EMPTY.
// - zb_raster:     one invocation per raster job = one triangle restricted to a
//                  tile of at most TILE x TILE pixels. Triangle setup (near-plane
//                  and guard-band clipping, fixed-point snapping, plane of 1/z)
//                  happens on the host (ops::zbuffer::setup_jobs), so the GPU and
//                  the CPU twin rasterize identical integer triangles. Coverage:
//                  all three integer edge functions >= 0 at the pixel centre
//                  (inclusive rule: pixels on shared edges are drawn by both
//                  triangles, harmless for a depth buffer, and no gaps).
//                  Depth: z = 1 / (c0 + a * dx + b * dy) with dx, dy < TILE the
//                  pixel offset in the tile; a and b carry at most 20 significant
//                  bits, so a * dx and b * dy are exact and fused or unfused
//                  multiply-adds round identically.
// - zb_resolve:    the same jobs again: where a job's depth equals the buffer's,
//                  atomicMin of its plane index into the id buffer (ties: the
//                  smallest index), so each pixel knows its front triangle.
// - zb_splat:      one invocation per (view, point): the point's camera-z plus
//                  twice the disc radius in metres (2 r z / fx) into every pixel
//                  whose centre lies within r = max(splat_m * fx / z, 1) pixels
//                  (at most MAX_SPLAT_PX) of its projection.
// - zb_visibility: one invocation per (view, 32 points): bit i of the output word
//                  is set when point 32 * word + i projects into the image in
//                  front of the near plane and its camera-z is <= buffer + tolerance
//                  (or the pixel is EMPTY: nothing covers its centre).
//                  Splats compare with the pixel's depth; meshes (zb_visibility_mesh)
//                  with the front-triangle planes of the 4 pixel centres around the
//                  point evaluated at its exact projection (u, v) (see mesh_visible),
//                  so grazing surfaces, whose depth varies a lot across one pixel,
//                  keep their points, and points just inside a silhouette are judged
//                  against the surface in front of them.
//
// lavapipe runs the lanes of a workgroup as SIMD loops and every storage access
// as a per-lane loop: jobs are 64-byte records read as 4 vec4 loads, points are
// vec4s, and the visibility pass writes one word per 32 points.

struct Params {
    width: u32,
    height: u32,
    views: u32,
    count: u32,          // jobs (raster), points (splat, visibility), vec4 words (clear)
    near: f32,
    tolerance: f32,
    splat_m: f32,
    words: u32,          // visibility: output words per view, ceil(points / 32)
}

// Camera of one view: rows of the object -> camera transform (xyz rotation, w
// translation) and the intrinsics (fx, fy, cx, cy).
struct Camera {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    intr: vec4<f32>,
}

// One triangle on one tile. e0: edge functions at the tile origin's pixel
// centre; ex, ey: their increments per pixel step in x and y (all in squared
// sub-pixel units). e0.w: tile origin x | y << 16; ex.w: tile size w | h << 4
// (<= TILE) | view << 8; ey.w: index of the triangle's plane in `planes`;
// plane: (c0, a, b) of 1/z at the tile origin.
struct Job {
    e0: vec4<i32>,       // w: origin
    ex: vec4<i32>,       // w: size and view
    ey: vec4<i32>,       // w: plane index
    plane: vec4<f32>,    // w: unused
}

const EMPTY: u32 = 0xFFFFFFFFu;
const MAX_SPLAT_PX: f32 = 8.0;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> cameras: array<Camera>;
@group(0) @binding(2) var<storage, read> jobs: array<Job>;
@group(0) @binding(3) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> depth: array<atomic<u32>>;
@group(0) @binding(5) var<storage, read_write> mask: array<u32>;
// zb_clear and zb_visibility: the depth buffer without atomics.
@group(0) @binding(6) var<storage, read_write> fill: array<u32>;
@group(0) @binding(7) var<storage, read> depth_plain: array<u32>;
// Front-triangle plane index per pixel (EMPTY: none), written and read.
@group(0) @binding(8) var<storage, read_write> ids: array<atomic<u32>>;
@group(0) @binding(9) var<storage, read> ids_plain: array<u32>;
// 1/z = a u + b v + c of each (view, triangle) plane: (a, b, c, unused).
@group(0) @binding(10) var<storage, read> planes: array<vec4<f32>>;
// Per view: the rectangle (x0, y0, w, h) of the buffers that is cleared and used.
@group(0) @binding(11) var<storage, read> rects: array<vec4<u32>>;

@compute @workgroup_size(WG)
fn zb_clear(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let rect = rects[wid.y];
    let area = rect.z * rect.w;
    let base = wid.y * params.width * params.height;
    // Grid-stride over the rectangle: nwg.x is capped on the host.
    for (var i = wid.x * WG + lid; i < area; i += nwg.x * WG) {
        fill[base + (rect.y + i / rect.z) * params.width + rect.x + i % rect.z] = EMPTY;
    }
}

// Pixel p of a view is inside its cleared rectangle.
fn in_rect(rect: vec4<u32>, p: vec2<u32>) -> bool {
    return p.x >= rect.x && p.y >= rect.y && p.x - rect.x < rect.z && p.y - rect.y < rect.w;
}

@compute @workgroup_size(WG)
fn zb_raster(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let j = linear_id(wid, nwg, lid, WG);
    if (j >= params.count) {
        return;
    }
    let job = jobs[j];
    let ox = u32(job.e0.w) & 0xFFFFu;
    let oy = u32(job.e0.w) >> 16u;
    let w = u32(job.ex.w) & 0xFu;
    let h = (u32(job.ex.w) >> 4u) & 0xFu;
    let base = (u32(job.ex.w) >> 8u) * params.width * params.height;
    let e0 = job.e0.xyz;
    let ex = job.ex.xyz;
    let ey = job.ey.xyz;
    for (var dy = 0u; dy < h; dy++) {
        let row = e0 + ey * i32(dy);
        let inv_row = job.plane.x + job.plane.z * f32(dy);
        let pixel_row = base + (oy + dy) * params.width + ox;
        for (var dx = 0u; dx < w; dx++) {
            let e = row + ex * i32(dx);
            let inv_z = inv_row + job.plane.y * f32(dx);
            if (all(e >= vec3<i32>(0)) && inv_z > 0.0) {
                atomicMin(&depth[pixel_row + dx], bitcast<u32>(1.0 / inv_z));
            }
        }
    }
}

@compute @workgroup_size(WG)
fn zb_resolve(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let j = linear_id(wid, nwg, lid, WG);
    if (j >= params.count) {
        return;
    }
    let job = jobs[j];
    let ox = u32(job.e0.w) & 0xFFFFu;
    let oy = u32(job.e0.w) >> 16u;
    let w = u32(job.ex.w) & 0xFu;
    let h = (u32(job.ex.w) >> 4u) & 0xFu;
    let base = (u32(job.ex.w) >> 8u) * params.width * params.height;
    let id = u32(job.ey.w);
    let e0 = job.e0.xyz;
    let ex = job.ex.xyz;
    let ey = job.ey.xyz;
    for (var dy = 0u; dy < h; dy++) {
        let row = e0 + ey * i32(dy);
        let inv_row = job.plane.x + job.plane.z * f32(dy);
        let pixel_row = base + (oy + dy) * params.width + ox;
        for (var dx = 0u; dx < w; dx++) {
            let e = row + ex * i32(dx);
            let inv_z = inv_row + job.plane.y * f32(dx);
            if (all(e >= vec3<i32>(0)) && inv_z > 0.0
                && bitcast<u32>(1.0 / inv_z) == depth_plain[pixel_row + dx]) {
                atomicMin(&ids[pixel_row + dx], id);
            }
        }
    }
}

// Camera-space position of object-frame point p, written out term by term in
// the order the CPU twin uses.
fn to_camera(c: Camera, p: vec3<f32>) -> vec3<f32> {
    let x = c.r0.x * p.x + c.r0.y * p.y + c.r0.z * p.z + c.r0.w;
    let y = c.r1.x * p.x + c.r1.y * p.y + c.r1.z * p.z + c.r1.w;
    let z = c.r2.x * p.x + c.r2.y * p.y + c.r2.z * p.z + c.r2.w;
    return vec3<f32>(x, y, z);
}

// Pixel coordinates of a camera-frame point (pinhole, no distortion).
fn image_uv(c: Camera, q: vec3<f32>) -> vec2<f32> {
    return vec2<f32>(c.intr.x * (q.x / q.z) + c.intr.z, c.intr.y * (q.y / q.z) + c.intr.w);
}

@compute @workgroup_size(WG)
fn zb_splat(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.count * params.views) {
        return;
    }
    let view = i / params.count;
    let c = cameras[view];
    let q = to_camera(c, points[i % params.count].xyz);
    if (!(q.z >= params.near)) {
        return;
    }
    let u = c.intr.x * (q.x / q.z) + c.intr.z;
    let v = c.intr.y * (q.y / q.z) + c.intr.w;
    let r = clamp(params.splat_m * c.intr.x / q.z, 1.0, MAX_SPLAT_PX);
    let lo = max(ceil(vec2<f32>(u, v) - r), vec2<f32>(0.0));
    let hi = min(floor(vec2<f32>(u, v) + r),
                 vec2<f32>(f32(params.width) - 1.0, f32(params.height) - 1.0));
    if (lo.x > hi.x || lo.y > hi.y) {
        return;
    }
    // Visibility splatting: the disc is pushed back by twice its radius in metres,
    // so neighbours on a surface sloped up to ~75 degrees do not hide the point.
    let bits = bitcast<u32>(q.z + 2.0 * (r * q.z / c.intr.x));
    let base = view * params.width * params.height;
    let r2 = r * r;
    for (var py = u32(lo.y); py <= u32(hi.y); py++) {
        let dv = f32(py) - v;
        for (var px = u32(lo.x); px <= u32(hi.x); px++) {
            let du = f32(px) - u;
            if (du * du + dv * dv <= r2) {
                atomicMin(&depth[base + py * params.width + px], bits);
            }
        }
    }
}

@compute @workgroup_size(WG)
fn zb_visibility(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let word = wid.x * WG + lid;
    let view = wid.y;
    if (word >= params.words) {
        return;
    }
    let c = cameras[view];
    let base = view * params.width * params.height;
    let first = word * 32u;
    let n = min(32u, params.count - first);
    let size = vec2<f32>(f32(params.width), f32(params.height));
    var bits = 0u;
    for (var k = 0u; k < n; k++) {
        let q = to_camera(c, points[first + k].xyz);
        let uv = image_uv(c, q);
        let pix = floor(uv + 0.5);
        if (q.z >= params.near && all(pix >= vec2<f32>(0.0)) && all(pix < size)) {
            var d = EMPTY;
            if (in_rect(rects[view], vec2<u32>(pix))) {
                d = depth_plain[base + u32(pix.y) * params.width + u32(pix.x)];
            }
            if (d == EMPTY || q.z <= bitcast<f32>(d) + params.tolerance) {
                bits |= 1u << k;
            }
        }
    }
    mask[view * params.words + word] = bits;
}

// Mesh visibility of a point at (u, v) with camera-z `z`: the front-triangle
// planes of the 2 x 2 pixel centres around (u, v), evaluated at (u, v), are the
// candidate surfaces along the point's ray. Visible when no candidate is valid
// (EMPTY pixels, or a plane behind the camera at (u, v)) or when the point is
// within the tolerance of at least one candidate (its own surface is usually
// among them; on surfaces seen at more than ~85 degrees it may cover no pixel
// centre, which is why views rasterize supersampled).
fn mesh_visible(base: u32, rect: vec4<u32>, uv: vec2<f32>, z: f32) -> bool {
    let lo = floor(uv);
    var any_valid = false;
    var visible = false;
    for (var k = 0u; k < 4u; k++) {
        let p = lo + vec2<f32>(f32(k & 1u), f32(k >> 1u));
        if (all(p >= vec2<f32>(0.0)) && p.x < f32(params.width) && p.y < f32(params.height)
            && in_rect(rect, vec2<u32>(p))) {
            let id = ids_plain[base + u32(p.y) * params.width + u32(p.x)];
            if (id != EMPTY) {
                let pl = planes[id];
                let inv_z = pl.x * uv.x + pl.y * uv.y + pl.z;
                if (inv_z > 0.0) {
                    any_valid = true;
                    visible = visible || z <= 1.0 / inv_z + params.tolerance;
                }
            }
        }
    }
    return visible || !any_valid;
}

@compute @workgroup_size(WG)
fn zb_visibility_mesh(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let word = wid.x * WG + lid;
    let view = wid.y;
    if (word >= params.words) {
        return;
    }
    let c = cameras[view];
    let base = view * params.width * params.height;
    let first = word * 32u;
    let n = min(32u, params.count - first);
    let size = vec2<f32>(f32(params.width), f32(params.height));
    var bits = 0u;
    for (var k = 0u; k < n; k++) {
        let q = to_camera(c, points[first + k].xyz);
        let uv = image_uv(c, q);
        let pix = floor(uv + 0.5);
        if (q.z >= params.near && all(pix >= vec2<f32>(0.0)) && all(pix < size)
            && mesh_visible(base, rects[view], uv, q.z)) {
            bits |= 1u << k;
        }
    }
    mask[view * params.words + word] = bits;
}
