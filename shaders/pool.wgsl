// Max pooling over the K neighbours of each group: x is [B, C, S*K] with the
// neighbours of group s in columns s*K .. s*K+K-1, so output o = (b*C+c)*S+s
// reads the K consecutive floats from o*K. Ties: first max (strict '>').
// Backward is a gather (each gradient element reads its own group's arg-max):
// deterministic, no scatter.
//
// Software adapters (lavapipe) run every storage access as a loop over the SIMD
// lanes, so one vec4 access costs about as much as one scalar access: the
// vec4 kernels do 4x fewer accesses and are the default when K % 4 == 0.

struct Params {
    outputs: u32, // B*C*S
    inputs: u32,  // B*C*S*K
    _pad0: u32,
    _pad1: u32,
}

struct Best {
    value: f32,
    arg: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;              // [B, C, S*K]
@group(0) @binding(2) var<storage, read_write> out: array<f32>;      // [B, C, S]
@group(0) @binding(3) var<storage, read_write> argmax: array<u32>;   // [B, C, S]
@group(0) @binding(4) var<storage, read> x4: array<vec4<f32>>;       // x as vec4 (K % 4 == 0)
@group(0) @binding(5) var<storage, read> grad_out: array<f32>;       // [B, C, S]
@group(0) @binding(6) var<storage, read> arg_in: array<u32>;         // [B, C, S]
@group(0) @binding(7) var<storage, read_write> grad_in: array<f32>;  // [B, C, S*K]
@group(0) @binding(8) var<storage, read_write> grad_in4: array<vec4<f32>>; // grad_in as vec4

// A pipeline constant: loops unroll and i / K becomes a multiply.
override K: u32 = 32u;

@compute @workgroup_size(WG)
fn max_pool(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let o = linear_id(wid, nwg, lid, WG);
    if (o >= params.outputs) {
        return;
    }
    let base = o * K;
    var best = x[base];
    var arg = 0u;
    for (var k = 1u; k < K; k++) {
        let v = x[base + k];
        if (v > best) {
            best = v;
            arg = k;
        }
    }
    out[o] = best;
    argmax[o] = arg;
}

// Group `o` from K / 4 vec4 loads; components in column order keep the first max.
fn pool_vec4(o: u32) -> Best {
    let q = K / 4u;
    let base = o * q;
    var b = Best(x4[base].x, 0u);
    for (var j = 0u; j < q; j++) {
        let v = x4[base + j];
        if (v.x > b.value) { b = Best(v.x, 4u * j); }
        if (v.y > b.value) { b = Best(v.y, 4u * j + 1u); }
        if (v.z > b.value) { b = Best(v.z, 4u * j + 2u); }
        if (v.w > b.value) { b = Best(v.w, 4u * j + 3u); }
    }
    return b;
}

@compute @workgroup_size(WG)
fn max_pool_vec4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let o = linear_id(wid, nwg, lid, WG);
    if (o >= params.outputs) {
        return;
    }
    let b = pool_vec4(o);
    out[o] = b.value;
    argmax[o] = b.arg;
}

// One invocation per input element.
@compute @workgroup_size(WG)
fn max_pool_backward(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.inputs) {
        return;
    }
    let o = i / K;
    grad_in[i] = select(0.0, grad_out[o], arg_in[o] == i - o * K);
}

// One invocation per group, writing its K gradient elements as K / 4 vec4 (K % 4 == 0).
@compute @workgroup_size(WG)
fn max_pool_backward_vec4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let o = linear_id(wid, nwg, lid, WG);
    if (o >= params.outputs) {
        return;
    }
    let g = grad_out[o];
    let a = arg_in[o];
    let q = K / 4u;
    for (var j = 0u; j < q; j++) {
        let k = vec4<u32>(4u * j, 4u * j + 1u, 4u * j + 2u, 4u * j + 3u);
        grad_in4[o * q + j] = select(vec4<f32>(0.0), vec4<f32>(g), k == vec4<u32>(a));
    }
}
