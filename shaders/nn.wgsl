// Elementwise accumulation for the network's backward pass and micro-batch
// gradient sums: acc[i] = acc[i] + x[i]. One plain f32 add per element, so
// the result is exactly the CPU twin's (src/nn/elementwise.rs).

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

const WG: u32 = 64u;

@compute @workgroup_size(WG)
fn add_assign(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = (wid.y * nwg.x + wid.x) * WG + lid;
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
    let i = (wid.y * nwg.x + wid.x) * WG + lid;
    if (i >= params.len) {
        return;
    }
    acc4[i] = acc4[i] + x4[i];
}
