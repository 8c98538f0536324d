// Elementwise kernels (src/nn/elementwise.rs): accumulation for the network's
// backward pass and micro-batch gradient sums, acc[i] = acc[i] + x[i] (one
// plain f32 add per element, exactly the CPU twin's), and the ReLU mask
// out[i] = x[i] if m[i] > 0 else 0 (x = dy, m = y).

struct Params {
    len: u32, // elements (add_assign) or vec4 quads (add_assign_vec4)
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> acc: array<f32>;
@group(0) @binding(2) var<storage, read> x: array<f32>;
@group(0) @binding(3) var<storage, read_write> acc4: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> x4: array<vec4<f32>>;
// relu_mask: out (slot 1 or 3) = x (slot 2 or 4) where m > 0.
@group(0) @binding(5) var<storage, read> m4: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> m: array<f32>;

@compute @workgroup_size(WG)
fn add_assign(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.len) {
        return;
    }
    acc[i] = acc[i] + x[i];
}

// Four elements per invocation: a quarter of the storage accesses (what costs on lavapipe).
@compute @workgroup_size(WG)
fn add_assign_vec4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.len) {
        return;
    }
    acc4[i] = acc4[i] + x4[i];
}

@compute @workgroup_size(WG)
fn relu_mask(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.len) {
        return;
    }
    acc[i] = select(0.0, x[i], m[i] > 0.0);
}

@compute @workgroup_size(WG)
fn relu_mask_vec4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.len) {
        return;
    }
    acc4[i] = select(vec4<f32>(0.0), x4[i], m4[i] > vec4<f32>(0.0));
}
