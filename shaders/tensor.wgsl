// Channel-block copy between channel-major tensors [B, C, N]:
// dst[b, dst_off + c, :] = src[b, src_off + c, :] for c < count.
// Per batch both blocks are contiguous runs of count * N elements; x (with
// y spill) runs along that run, z over the batch, so no division is needed.

struct Params {
    n: u32,         // elements per channel
    run: u32,       // count * n
    src_c: u32,
    src_off: u32,
    dst_c: u32,
    dst_off: u32,
    _p0: u32,
    _p1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

// Moves 32-bit words, so it serves f32 and u32 tensors alike (bit-exact).
@compute @workgroup_size(WG)
fn copy_channels(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = linear_id(wid, nwg, lid, WG);
    if (i >= params.run) {
        return;
    }
    let b = wid.z;
    dst[(b * params.dst_c + params.dst_off) * params.n + i] = src[(b * params.src_c + params.src_off) * params.n + i];
}
