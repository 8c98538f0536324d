// The dropout mask, prepended to dropout.wgsl and to the MLP kernels (which
// apply it as they store a layer's output): element i of a call is kept iff
// pcg(i ^ key) >= threshold, key = pcg(seed) hashed on the host, threshold =
// floor(rate * 2^32). ops::dropout::cpu reproduces it bit for bit.

// PCG-RXS-M-XS hash (Jarzynski & Olano 2020, "Hash Functions for GPU Rendering").
fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

fn pcg4(v: vec4<u32>) -> vec4<u32> {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> vec4<u32>(28u)) + 4u)) ^ state) * 277803737u;
    return (word >> vec4<u32>(22u)) ^ word;
}

fn dropout_keep(i: u32, key: u32, threshold: u32) -> bool {
    return pcg(i ^ key) >= threshold;
}

fn dropout_keep4(i: vec4<u32>, key: u32, threshold: u32) -> vec4<bool> {
    return pcg4(i ^ vec4<u32>(key)) >= vec4<u32>(threshold);
}
