// Adam update, one invocation per parameter (PyTorch's formulation):
// m = b1 m + (1 - b1) g; v = b2 v + (1 - b2) g^2;
// p -= lr * (m / bc1) / (sqrt(v / bc2) + eps), bc = 1 - beta^step.

struct Params {
    len: u32,
    step: u32,
    _pad0: u32,
    _pad1: u32,
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    // Bias corrections 1 - beta^step, computed on the host in f64.
    correction1: f32,
    correction2: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> param: array<f32>;
@group(0) @binding(2) var<storage, read> grad: array<f32>;
@group(0) @binding(3) var<storage, read_write> moment1: array<f32>;
@group(0) @binding(4) var<storage, read_write> moment2: array<f32>;

@compute @workgroup_size(WG)
fn adam(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let id = linear_id(wid, nwg, lid, WG);
    if (id >= params.len) {
        return;
    }
    let g = grad[id];
    let m = params.beta1 * moment1[id] + (1.0 - params.beta1) * g;
    let v = params.beta2 * moment2[id] + (1.0 - params.beta2) * g * g;
    moment1[id] = m;
    moment2[id] = v;
    let m_hat = m / params.correction1;
    let v_hat = v / params.correction2;
    param[id] = param[id] - params.lr * m_hat / (sqrt(v_hat) + params.eps);
}
