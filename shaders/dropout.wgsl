// Inverted dropout with a counter-based mask (dropout_mask.wgsl, prepended):
// element i of a call with `seed` is kept iff pcg(i ^ pcg(seed)) >= threshold,
// threshold = floor(rate * 2^32); kept elements are scaled by 1 / (1 - rate).
// The backward pass is the same kernel on the gradient: the mask is regenerated,
// never stored. The CPU twin (ops::dropout::cpu) reproduces it bit for bit.

struct Params {
    len: u32,
    seed_key: u32,  // pcg(seed), hashed once on the host
    threshold: u32,
    scale: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
// The same tensors as vec4 (len % 4 == 0): 4x fewer storage accesses.
@group(0) @binding(3) var<storage, read> x4: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> y4: array<vec4<f32>>;

@compute @workgroup_size(WG)
fn dropout(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.len) {
        return;
    }
    let keep = dropout_keep(i, params.seed_key, params.threshold);
    y[i] = select(0.0, x[i] * params.scale, keep);
}

@compute @workgroup_size(WG)
fn dropout_vec4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i4 = linear_id(wid, nwg, lid, WG);
    if (i4 >= params.len / 4u) {
        return;
    }
    let i = vec4<u32>(4u * i4) + vec4<u32>(0u, 1u, 2u, 3u);
    let keep = dropout_keep4(i, params.seed_key, params.threshold);
    y4[i4] = select(vec4<f32>(0.0), x4[i4] * params.scale, keep);
}
