// Losses of the two-branch network and a deterministic sum reduction.
// Losses write per-element terms; `reduce_sum` then sums them in a fixed
// order (no float atomics), so the loss is bit-identical run to run.

struct CeParams {
    batch: u32,
    classes: u32,
    n: u32,
    // Row of `class_weights` per sample: 0 (one row for all) or K.
    weight_stride: u32,
    // Gradient scale: loss weight / (B * N).
    grad_scale: f32,
}

@group(0) @binding(0) var<uniform> ce: CeParams;
@group(0) @binding(1) var<storage, read> logits: array<f32>;           // [B, K, N]
@group(0) @binding(2) var<storage, read> labels: array<u32>;           // [B, N]
@group(0) @binding(3) var<storage, read_write> point_loss: array<f32>; // [B, N]
@group(0) @binding(4) var<storage, read_write> grad_logits: array<f32>; // [B, K, N]
// Per-class factor of each point's term ([K], or [B, K] with weight_stride K;
// all ones for the paper's loss).
@group(0) @binding(11) var<storage, read> class_weights: array<f32>;

@compute @workgroup_size(WG)
fn softmax_cross_entropy(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= ce.batch * ce.n) {
        return;
    }
    let b = id / ce.n;
    let j = id % ce.n;
    let base = b * ce.classes * ce.n + j;
    // Labels are validated on the host; clamp so a bad one cannot read out of bounds.
    let label = min(labels[id], ce.classes - 1u);
    var top = logits[base];
    for (var k = 1u; k < ce.classes; k++) {
        top = max(top, logits[base + k * ce.n]);
    }
    var total = 0.0;
    for (var k = 0u; k < ce.classes; k++) {
        total += exp(logits[base + k * ce.n] - top);
    }
    let log_total = log(total);
    let w = class_weights[b * ce.weight_stride + label];
    point_loss[id] = w * (log_total + top - logits[base + label * ce.n]);
    let scale = ce.grad_scale * w;
    for (var k = 0u; k < ce.classes; k++) {
        let p = exp(logits[base + k * ce.n] - top - log_total);
        let onehot = select(0.0, 1.0, k == label);
        grad_logits[base + k * ce.n] = scale * (p - onehot);
    }
}

struct MseParams {
    len: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    // Gradient scale: loss weight * 2 / len.
    grad_scale: f32,
}

@group(0) @binding(0) var<uniform> mse_params: MseParams;
@group(0) @binding(5) var<storage, read> prediction: array<f32>;
@group(0) @binding(6) var<storage, read> target_values: array<f32>;
@group(0) @binding(7) var<storage, read_write> squared_error: array<f32>;
@group(0) @binding(8) var<storage, read_write> grad_prediction: array<f32>;

@compute @workgroup_size(WG)
fn mean_squared_error(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= mse_params.len) {
        return;
    }
    let d = prediction[id] - target_values[id];
    squared_error[id] = d * d;
    grad_prediction[id] = mse_params.grad_scale * d;
}

struct ReduceParams {
    len: u32,
    // Elements per workgroup (a multiple of REDUCE_WG).
    chunk: u32,
    _pad0: u32,
    _pad1: u32,
    // Applied to each partial sum (1 / count on the last pass gives a mean).
    scale: f32,
}

@group(0) @binding(0) var<uniform> reduce_params: ReduceParams;
@group(0) @binding(9) var<storage, read> reduce_in: array<f32>;
@group(0) @binding(10) var<storage, read_write> reduce_out: array<f32>;

var<workgroup> partial: array<f32, REDUCE_WG>;

// One partial sum per workgroup: each invocation sums a strided slice of the
// chunk serially, then a fixed-shape tree combines them.
@compute @workgroup_size(REDUCE_WG)
fn reduce_sum(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let start = wid.x * reduce_params.chunk;
    let end = min(start + reduce_params.chunk, reduce_params.len);
    var acc = 0.0;
    for (var i = start + lid; i < end; i += REDUCE_WG) {
        acc += reduce_in[i];
    }
    partial[lid] = acc;
    workgroupBarrier();
    for (var stride = REDUCE_WG / 2u; stride > 0u; stride = stride / 2u) {
        if (lid < stride) {
            partial[lid] += partial[lid + stride];
        }
        workgroupBarrier();
    }
    if (lid == 0u) {
        reduce_out[wid.x] = partial[0] * reduce_params.scale;
    }
}
