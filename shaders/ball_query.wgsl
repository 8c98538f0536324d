// Ball query: for each centre, the first NSAMPLE points in index order with
// squared distance < r^2 (strict), the remaining slots padded with the first
// one found; an empty ball gets its nearest point (ties: lowest index).
//
// Two kernels, identical results:
// - ball_query: one centre per invocation with early exit (hardware GPUs).
// - ball_query_blocked: 32 centres per invocation (software adapters).
//   lavapipe runs every storage access as a loop over the SIMD lanes and
//   executes both sides of every branch, so each point load is shared by 32
//   centres, the in-ball test only sets bits, and the (rare) stores happen
//   once per 32 points. Measured 12x faster than ball_query on lavapipe.

struct Params {
    batch: u32,
    n: u32,
    s: u32,
    nsample: u32,
    r2: f32,
    n4: u32,        // ball_query_blocked: points per cloud in xyz4, N rounded up to 4
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> xyz: array<f32>;         // [B, N, 3]
@group(0) @binding(2) var<storage, read> centers: array<f32>;     // [B, S, 3]
@group(0) @binding(3) var<storage, read_write> idx: array<u32>;   // [B, S, nsample]
// ball_query_blocked: the points as [B, N4, 3] read as vec4s (4 points = 3 vec4s).
@group(0) @binding(4) var<storage, read> xyz4: array<vec4<f32>>;

override WG: u32 = 64u;

fn point(i: u32) -> vec3<f32> {
    return vec3<f32>(xyz[3u * i], xyz[3u * i + 1u], xyz[3u * i + 2u]);
}

// Written out (not dot()) so the CPU twin rounds identically.
fn dist2(p: vec3<f32>, c: vec3<f32>) -> f32 {
    let d = p - c;
    return d.x * d.x + d.y * d.y + d.z * d.z;
}

fn centre(i: u32) -> vec3<f32> {
    return vec3<f32>(centers[3u * i], centers[3u * i + 1u], centers[3u * i + 2u]);
}

// The nearest point of centre c (ties: lowest index), by a scan of all N.
fn nearest(base: u32, c: vec3<f32>) -> u32 {
    var best = dist2(point(base), c);
    var first = 0u;
    for (var j = 1u; j < params.n; j++) {
        let d = dist2(point(base + j), c);
        if (d < best) {
            best = d;
            first = j;
        }
    }
    return first;
}

// Pads slots count.. with `first`.
fn pad(out: u32, count: u32, first: u32) {
    for (var s = count; s < params.nsample; s++) {
        idx[out + s] = first;
    }
}

// Pads slots count.. with the first point found, or with the nearest point
// if the ball is empty (a second scan; rare, as centres are cloud points).
fn finish(out: u32, base: u32, c: vec3<f32>, count: u32, first_found: u32) {
    var first = first_found;
    if (count == 0u) {
        first = nearest(base, c);
    }
    pad(out, count, first);
}

@compute @workgroup_size(WG)
fn ball_query(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let local = linear_id(wid, nwg, lid, WG);
    if (local >= params.s) {
        return;
    }
    let id = wid.z * params.s + local;
    let base = wid.z * params.n;
    let c = centre(id);
    let out = id * params.nsample;
    var count = 0u;
    var first = 0u;
    for (var j = 0u; j < params.n; j++) {
        if (dist2(point(base + j), c) < params.r2) {
            if (count == 0u) {
                first = j;
            }
            idx[out + count] = j;
            count++;
            if (count == params.nsample) {
                break;
            }
        }
    }
    finish(out, base, c, count, first);
}

// Four centres, structure of arrays.
struct Quad {
    x: vec4<f32>,
    y: vec4<f32>,
    z: vec4<f32>,
}

// Centres i0.. of the batch whose last centre is `last`; past it, repeats it (never written).
fn make_quad(i0: u32, last: u32) -> Quad {
    let a = centre(min(i0, last));
    let b = centre(min(i0 + 1u, last));
    let c = centre(min(i0 + 2u, last));
    let d = centre(min(i0 + 3u, last));
    return Quad(vec4<f32>(a.x, b.x, c.x, d.x), vec4<f32>(a.y, b.y, c.y, d.y), vec4<f32>(a.z, b.z, c.z, d.z));
}

// Four consecutive points of `xyz4` from vec4 `v` (3 vec4s hold 4 points).
struct Points4 {
    p0: vec3<f32>,
    p1: vec3<f32>,
    p2: vec3<f32>,
    p3: vec3<f32>,
}

fn load_points4(v: u32) -> Points4 {
    let a = xyz4[v];
    let b = xyz4[v + 1u];
    let c = xyz4[v + 2u];
    return Points4(a.xyz, vec3<f32>(a.w, b.x, b.y), vec3<f32>(b.z, b.w, c.x), c.yzw);
}

// Bit `bit` set for the centres whose ball holds p.
fn hits(q: Quad, p: vec3<f32>, bit: u32) -> vec4<u32> {
    let dx = vec4<f32>(p.x) - q.x;
    let dy = vec4<f32>(p.y) - q.y;
    let dz = vec4<f32>(p.z) - q.z;
    let d2 = dx * dx + dy * dy + dz * dz;
    return select(vec4<u32>(0u), vec4<u32>(1u << bit), d2 < vec4<f32>(params.r2));
}

// Points bit .. bit + 3 against the four centres.
fn hits4(q: Quad, p: Points4, bit: u32) -> vec4<u32> {
    return hits(q, p.p0, bit) | hits(q, p.p1, bit + 1u) | hits(q, p.p2, bit + 2u) | hits(q, p.p3, bit + 3u);
}

// Per centre of a quad: slots filled, first point found.
struct Found {
    count: vec4<u32>,
    first: vec4<u32>,
}

// Centres past S start full, so they never take a point.
fn start(first: u32) -> Found {
    let valid = vec4<u32>(first) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(params.s);
    return Found(select(vec4<u32>(params.nsample), vec4<u32>(0u), valid), vec4<u32>(0u));
}

// Appends the points of `mask` (bit i = point j0 + i) in index order for the
// four centres whose slots start at idx[out].
fn drain(found: Found, mask: vec4<u32>, j0: u32, out: u32) -> Found {
    let k = params.nsample;
    var m = select(vec4<u32>(0u), mask, found.count < vec4<u32>(k));
    var f = found;
    while (any(m != vec4<u32>(0u))) {
        let has = m != vec4<u32>(0u);
        let j = firstTrailingBit(m) + vec4<u32>(j0);
        if (has.x) { idx[out + f.count.x] = j.x; }
        if (has.y) { idx[out + k + f.count.y] = j.y; }
        if (has.z) { idx[out + 2u * k + f.count.z] = j.z; }
        if (has.w) { idx[out + 3u * k + f.count.w] = j.w; }
        f.first = select(f.first, j, has & (f.count == vec4<u32>(0u)));
        f.count += select(vec4<u32>(0u), vec4<u32>(1u), has);
        // Drop the bit just taken; a full ball takes nothing more.
        m = select(m & (m - vec4<u32>(1u)), vec4<u32>(0u), f.count >= vec4<u32>(k));
    }
    return f;
}

fn full(f: Found) -> bool {
    return all(f.count >= vec4<u32>(params.nsample));
}

// Centre number `first` (within the batch) and the three after it; a centre
// with an empty ball takes its entry of `nearest`.
fn finish_quad(f: Found, b: u32, first: u32, nearest: vec4<u32>) {
    for (var i = 0u; i < 4u; i++) {
        if (first + i < params.s) {
            let out = (b * params.s + first + i) * params.nsample;
            pad(out, f.count[i], select(f.first[i], nearest[i], f.count[i] == 0u));
        }
    }
}

// Running nearest point of the four centres of a quad.
struct Best {
    d: vec4<f32>,
    i: vec4<u32>,
}

// Squared distances of p to the four centres (as `hits` and `dist2` round).
fn dist_quad(q: Quad, p: vec3<f32>) -> vec4<f32> {
    let dx = vec4<f32>(p.x) - q.x;
    let dy = vec4<f32>(p.y) - q.y;
    let dz = vec4<f32>(p.z) - q.z;
    return dx * dx + dy * dy + dz * dz;
}

// Point p, number j, against a quad's running nearest: strict '<' in index
// order keeps the lowest index on ties, as `nearest` does.
fn closer(q: Quad, best: Best, p: vec3<f32>, j: u32) -> Best {
    let d2 = dist_quad(q, p);
    let c = d2 < best.d;
    return Best(select(best.d, d2, c), select(best.i, vec4<u32>(j), c));
}

// Points j .. j + 3 (those below N) against a quad's running nearest;
// written out, as a loop here would count 4 iterations per point quad
// against lavapipe's budget (see the kernel).
fn closer4(q: Quad, best: Best, p: Points4, j: u32) -> Best {
    var r = closer(q, best, p.p0, j);
    if (j + 1u < params.n) {
        r = closer(q, r, p.p1, j + 1u);
    }
    if (j + 2u < params.n) {
        r = closer(q, r, p.p2, j + 2u);
    }
    if (j + 3u < params.n) {
        r = closer(q, r, p.p3, j + 3u);
    }
    return r;
}

// 32 centres (8 quads, written out: loops over arrays of quads measured 1.5x slower
// on lavapipe) against chunks of 32 points, one hit bit per (centre, point).
@compute @workgroup_size(WG)
fn ball_query_blocked(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let first = 32u * linear_id(wid, nwg, lid, WG);
    if (first >= params.s) {
        return;
    }
    let b = wid.z;
    let n = params.n;
    let k = params.nsample;
    let c0 = b * params.s;
    let last = c0 + params.s - 1u;
    let q0 = make_quad(c0 + first + 0u, last);
    let q1 = make_quad(c0 + first + 4u, last);
    let q2 = make_quad(c0 + first + 8u, last);
    let q3 = make_quad(c0 + first + 12u, last);
    let q4 = make_quad(c0 + first + 16u, last);
    let q5 = make_quad(c0 + first + 20u, last);
    let q6 = make_quad(c0 + first + 24u, last);
    let q7 = make_quad(c0 + first + 28u, last);
    var f0 = start(first + 0u);
    var f1 = start(first + 4u);
    var f2 = start(first + 8u);
    var f3 = start(first + 12u);
    var f4 = start(first + 16u);
    var f5 = start(first + 20u);
    var f6 = start(first + 24u);
    var f7 = start(first + 28u);
    // Output slots of each quad (clamped like the centres; unused past S).
    let o0 = min(c0 + first + 0u, last) * k;
    let o1 = min(c0 + first + 4u, last) * k;
    let o2 = min(c0 + first + 8u, last) * k;
    let o3 = min(c0 + first + 12u, last) * k;
    let o4 = min(c0 + first + 16u, last) * k;
    let o5 = min(c0 + first + 20u, last) * k;
    let o6 = min(c0 + first + 24u, last) * k;
    let o7 = min(c0 + first + 28u, last) * k;
    let v0 = (b * params.n4 / 4u) * 3u;
    for (var c = 0u; c < n; c += 32u) {
        var m0 = vec4<u32>(0u);
        var m1 = vec4<u32>(0u);
        var m2 = vec4<u32>(0u);
        var m3 = vec4<u32>(0u);
        var m4 = vec4<u32>(0u);
        var m5 = vec4<u32>(0u);
        var m6 = vec4<u32>(0u);
        var m7 = vec4<u32>(0u);
        let end = min(c + 32u, n);
        for (var j = c; j < end; j += 4u) {
            let p = load_points4(v0 + 3u * (j / 4u));
            let bit = j - c;
            m0 |= hits4(q0, p, bit);
            m1 |= hits4(q1, p, bit);
            m2 |= hits4(q2, p, bit);
            m3 |= hits4(q3, p, bit);
            m4 |= hits4(q4, p, bit);
            m5 |= hits4(q5, p, bit);
            m6 |= hits4(q6, p, bit);
            m7 |= hits4(q7, p, bit);
        }
        // Padding points past N (N not a multiple of 4) are not points.
        let keep = vec4<u32>(select(0xffffffffu, (1u << (end - c)) - 1u, end - c < 32u));
        f0 = drain(f0, m0 & keep, c, o0);
        f1 = drain(f1, m1 & keep, c, o1);
        f2 = drain(f2, m2 & keep, c, o2);
        f3 = drain(f3, m3 & keep, c, o3);
        f4 = drain(f4, m4 & keep, c, o4);
        f5 = drain(f5, m5 & keep, c, o5);
        f6 = drain(f6, m6 & keep, c, o6);
        f7 = drain(f7, m7 & keep, c, o7);
        let done = full(f0) && full(f1) && full(f2) && full(f3);
        if (done && full(f4) && full(f5) && full(f6) && full(f7)) {
            break;
        }
    }
    // Empty balls (rare: the network's centres are cloud points) take their
    // nearest point, found for all 32 centres in one scan that shares each
    // load of 4 points: N / 4 loop iterations. lavapipe ends all loops of an
    // invocation after 65535 iterations in total (README, "Operators"); a
    // scan per empty centre passed that from N ~ 2000 with 32 empty balls.
    var n0 = vec4<u32>(0u);
    var n1 = vec4<u32>(0u);
    var n2 = vec4<u32>(0u);
    var n3 = vec4<u32>(0u);
    var n4 = vec4<u32>(0u);
    var n5 = vec4<u32>(0u);
    var n6 = vec4<u32>(0u);
    var n7 = vec4<u32>(0u);
    let z = vec4<u32>(0u);
    let empty_lo = any(f0.count == z) || any(f1.count == z) || any(f2.count == z) || any(f3.count == z);
    if (empty_lo || any(f4.count == z) || any(f5.count == z) || any(f6.count == z) || any(f7.count == z)) {
        // Start from point 0, as `nearest` does.
        let p = xyz4[v0].xyz;
        var b0 = Best(dist_quad(q0, p), z);
        var b1 = Best(dist_quad(q1, p), z);
        var b2 = Best(dist_quad(q2, p), z);
        var b3 = Best(dist_quad(q3, p), z);
        var b4 = Best(dist_quad(q4, p), z);
        var b5 = Best(dist_quad(q5, p), z);
        var b6 = Best(dist_quad(q6, p), z);
        var b7 = Best(dist_quad(q7, p), z);
        for (var j = 0u; j < n; j += 4u) {
            let p = load_points4(v0 + 3u * (j / 4u));
            b0 = closer4(q0, b0, p, j);
            b1 = closer4(q1, b1, p, j);
            b2 = closer4(q2, b2, p, j);
            b3 = closer4(q3, b3, p, j);
            b4 = closer4(q4, b4, p, j);
            b5 = closer4(q5, b5, p, j);
            b6 = closer4(q6, b6, p, j);
            b7 = closer4(q7, b7, p, j);
        }
        n0 = b0.i;
        n1 = b1.i;
        n2 = b2.i;
        n3 = b3.i;
        n4 = b4.i;
        n5 = b5.i;
        n6 = b6.i;
        n7 = b7.i;
    }
    finish_quad(f0, b, first + 0u, n0);
    finish_quad(f1, b, first + 4u, n1);
    finish_quad(f2, b, first + 8u, n2);
    finish_quad(f3, b, first + 12u, n3);
    finish_quad(f4, b, first + 16u, n4);
    finish_quad(f5, b, first + 20u, n5);
    finish_quad(f6, b, first + 24u, n6);
    finish_quad(f7, b, first + 28u, n7);
}
