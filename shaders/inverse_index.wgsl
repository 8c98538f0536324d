// Inverse index (CSR per batch) of idx [B, E] over M targets, and the gather
// that uses it for deterministic backward passes (no float atomics).
//
// Two builds, identical results:
// - build_serial: one invocation per batch counts, scans and fills in entry
//   order (software adapters: every storage access is a loop over the SIMD
//   lanes there, and this needs the fewest; 30x faster than the atomic build).
// - count (atomicAdd) -> scan_workgroup -> fill (atomicAdd cursors) ->
//   sort_buckets ascending, so the result does not depend on the order the
//   atomics happened in (hardware adapters).
// Indices >= M are ignored; every read of offsets/entries is clamped, so
// inconsistent tensors cannot reach outside their buffers.

struct Params {
    batch: u32,
    e: u32,          // entries per batch
    m: u32,          // targets
    q: u32,          // gather_sum: columns of grad per batch
    ctot: u32,       // gather_sum: channels of grad
    c_off: u32,      // gather_sum: first channel read
    channels: u32,   // gather_sum: channels written
    blocks: u32,     // gather_sum: ceil(channels / CB)
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> idx: array<u32>;                 // [B, E]
@group(0) @binding(2) var<storage, read_write> counts: array<atomic<u32>>; // [B, M]
@group(0) @binding(3) var<storage, read_write> offsets: array<u32>;        // [B, M + 1]
@group(0) @binding(4) var<storage, read_write> entries: array<u32>;        // [B, E]
// gather_sum
@group(0) @binding(5) var<storage, read> offsets_in: array<u32>;
@group(0) @binding(6) var<storage, read> entries_in: array<u32>;
@group(0) @binding(7) var<storage, read> grad: array<f32>;                 // [B, Ctot, Q]
@group(0) @binding(8) var<storage, read> weights: array<f32>;              // [B, E]
@group(0) @binding(9) var<storage, read_write> out: array<f32>;            // [B, channels, M]
// build_serial: the counts buffer without atomics.
@group(0) @binding(10) var<storage, read_write> cursor: array<u32>;         // [B, M], zeroed

// Threads per batch of the workgroup scan.
const SCAN_WG: u32 = 256u;
// Bucket size up to which insertion sort beats heapsort.
const SMALL_BUCKET: u32 = 32u;

override EPC: u32 = 1u;        // gather_sum: entries per grad column (e / EPC)
override WEIGHTED: bool = false;
// gather_sum of a compacted stage's flat grad [1, Ctot, Q] (src/ops/compact.rs):
// entry e of batch b reads flat column colmap[b * E + e], none where that is
// NONE (a dropped copy, whose gradient is zero).
override MAPPED: bool = false;
@group(0) @binding(11) var<storage, read> colmap: array<u32>;             // [B, E], MAPPED only
const CB: u32 = 8u;            // gather_sum: channels per invocation

@compute @workgroup_size(WG)
fn count(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.batch * params.e) {
        return;
    }
    let t = idx[id];
    if (t < params.m) {
        atomicAdd(&counts[(id / params.e) * params.m + t], 1u);
    }
}

// One invocation per batch; a workgroup of SERIAL_WG (8) is one SIMD vector of
// batches on lavapipe, so batches spread over its threads.
@compute @workgroup_size(SERIAL_WG)
fn build_serial(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let b = linear_id(wid, nwg, lid, SERIAL_WG);
    if (b >= params.batch) {
        return;
    }
    let m = params.m;
    let e = params.e;
    let cb = b * m;
    let ob = b * (m + 1u);
    let eb = b * e;
    for (var i = 0u; i < e; i++) {
        let t = idx[eb + i];
        if (t < m) {
            cursor[cb + t] += 1u;
        }
    }
    var sum = 0u;
    for (var t = 0u; t < m; t++) {
        let c = cursor[cb + t];
        offsets[ob + t] = sum;
        cursor[cb + t] = sum;
        sum += c;
    }
    offsets[ob + m] = sum;
    // Entry order: every bucket comes out ascending.
    for (var i = 0u; i < e; i++) {
        let t = idx[eb + i];
        if (t < m) {
            let p = cursor[cb + t];
            cursor[cb + t] = p + 1u;
            if (p < e) {
                entries[eb + p] = i;
            }
        }
    }
}

var<workgroup> partial: array<u32, SCAN_WG>;

// One workgroup per batch (hardware adapters): each thread scans a
// contiguous chunk, the chunk totals are scanned in workgroup memory.
@compute @workgroup_size(SCAN_WG)
fn scan_workgroup(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = wid.x;
    let m = params.m;
    let chunk = (m + SCAN_WG - 1u) / SCAN_WG;
    let lo = min(lid * chunk, m);
    let hi = min(lo + chunk, m);
    var sum = 0u;
    for (var t = lo; t < hi; t++) {
        sum += atomicLoad(&counts[b * m + t]);
    }
    partial[lid] = sum;
    workgroupBarrier();
    // Hillis-Steele inclusive scan of the chunk totals.
    for (var stride = 1u; stride < SCAN_WG; stride *= 2u) {
        var v = partial[lid];
        if (lid >= stride) {
            v += partial[lid - stride];
        }
        workgroupBarrier();
        partial[lid] = v;
        workgroupBarrier();
    }
    var run = partial[lid] - sum;
    for (var t = lo; t < hi; t++) {
        let c = atomicLoad(&counts[b * m + t]);
        offsets[b * (m + 1u) + t] = run;
        atomicStore(&counts[b * m + t], run);
        run += c;
    }
    if (lid == SCAN_WG - 1u) {
        offsets[b * (m + 1u) + m] = partial[lid];
    }
}

@compute @workgroup_size(WG)
fn fill(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.batch * params.e) {
        return;
    }
    let t = idx[id];
    if (t < params.m) {
        let b = id / params.e;
        let pos = atomicAdd(&counts[b * params.m + t], 1u);
        // Always true when idx did not change since count; guards the write anyway.
        if (pos < min(offsets[b * (params.m + 1u) + t + 1u], params.e)) {
            entries[b * params.e + pos] = id - b * params.e;
        }
    }
}

fn swap(i: u32, j: u32) {
    let v = entries[i];
    entries[i] = entries[j];
    entries[j] = v;
}

// Max-heap sift-down of the heap at entries[base .. base + end].
fn sift_down(base: u32, start: u32, end: u32) {
    var root = start;
    loop {
        var child = 2u * root + 1u;
        if (child >= end) {
            break;
        }
        if (child + 1u < end && entries[base + child] < entries[base + child + 1u]) {
            child += 1u;
        }
        if (entries[base + root] < entries[base + child]) {
            swap(base + root, base + child);
            root = child;
        } else {
            break;
        }
    }
}

// One invocation per bucket: insertion sort for small buckets, heapsort
// (O(k log k), in place) for big ones such as a single coarse point that
// every fine point refers to.
@compute @workgroup_size(WG)
fn sort_buckets(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    let m = params.m;
    if (id >= params.batch * m) {
        return;
    }
    let b = id / m;
    let t = id - b * m;
    let e = params.e;
    let lo = min(offsets[b * (m + 1u) + t], e);
    let hi = clamp(offsets[b * (m + 1u) + t + 1u], lo, e);
    let base = b * e + lo;
    let k = hi - lo;
    if (k <= SMALL_BUCKET) {
        for (var i = 1u; i < k; i++) {
            let v = entries[base + i];
            var j = i;
            while (j > 0u && entries[base + j - 1u] > v) {
                entries[base + j] = entries[base + j - 1u];
                j--;
            }
            entries[base + j] = v;
        }
    } else {
        for (var s = k / 2u; s > 0u; s--) {
            sift_down(base, s - 1u, k);
        }
        for (var end = k - 1u; end > 0u; end--) {
            swap(base, base + end);
            sift_down(base, 0u, end);
        }
    }
}

// out[b, c, m] = sum over the bucket of m, ascending, of w(e) * grad[b, c_off + c, e / EPC].
// One invocation per (batch, block of CB = 8 channels, target); lanes run along
// the targets, so the writes are contiguous. Eight channels share each entry
// (and weight) load.
@compute @workgroup_size(WG)
fn gather_sum(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = linear_id(wid, nwg, lid, WG);
    let m = params.m;
    if (id >= params.batch * params.blocks * m) {
        return;
    }
    let t = id % m;
    let rest = id / m;
    let blk = rest % params.blocks;
    let b = rest / params.blocks;
    let e = params.e;
    let q = params.q;
    let lo = min(offsets_in[b * (m + 1u) + t], e);
    let hi = clamp(offsets_in[b * (m + 1u) + t + 1u], lo, e);
    let c0 = blk * CB;
    let last = params.channels - 1u;
    // Row starts of the CB channels; past the last channel they repeat it (never written).
    let row = select(b, 0u, MAPPED) * params.ctot + params.c_off;
    let ra = (vec4<u32>(row) + min(vec4<u32>(c0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(last))) * q;
    let rb = (vec4<u32>(row) + min(vec4<u32>(c0) + vec4<u32>(4u, 5u, 6u, 7u), vec4<u32>(last))) * q;
    var acc_a = vec4<f32>(0.0);
    var acc_b = vec4<f32>(0.0);
    for (var p = lo; p < hi; p++) {
        let en = min(entries_in[b * e + p], e - 1u);
        var col = en / EPC;
        if (MAPPED) {
            let f = colmap[b * e + en];
            if (f == 0xffffffffu) {
                continue;
            }
            col = min(f, q - 1u);
        }
        let ga = vec4<f32>(grad[ra.x + col], grad[ra.y + col], grad[ra.z + col], grad[ra.w + col]);
        let gb = vec4<f32>(grad[rb.x + col], grad[rb.y + col], grad[rb.z + col], grad[rb.w + col]);
        if (WEIGHTED) {
            let w = weights[b * e + en];
            acc_a += w * ga;
            acc_b += w * gb;
        } else {
            acc_a += ga;
            acc_b += gb;
        }
    }
    let o = (b * params.channels + c0) * m + t;
    for (var i = 0u; i < CB; i++) {
        if (c0 + i <= last) {
            out[o + i * m] = select(acc_b[i % 4u], acc_a[i % 4u], i < 4u);
        }
    }
}
