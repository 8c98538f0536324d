// Functions every shader of the crate can call. The loader (src/gpu/shaders.rs)
// prepends this file to every shader, followed by a `const NAME: u32 = N;` line
// for each workgroup size the shader registers there; so shaders neither
// redefine these functions nor declare their registered workgroup sizes.
// Compiler line numbers count from the start of the assembled source;
// `Shader::locate` and `Shader::layout` map them back to files.

// Linear invocation id of a launch laid out by `gpu::grid_1d` (which spills
// into y past 65535 workgroups) with `wg` invocations per workgroup.
fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, lid: u32, wg: u32) -> u32 {
    return (wid.y * nwg.x + wid.x) * wg + lid;
}
