//! Every WGSL file parses and validates with naga.
use mechknow::gpu::shaders::ALL;

#[test]
fn every_shader_validates_with_naga() {
    assert!(ALL.len() >= 2);
    for shader in ALL {
        let module = naga::front::wgsl::parse_str(shader.source).unwrap_or_else(|e| {
            panic!("{}.wgsl: {}", shader.name, e.emit_to_string(shader.source))
        });
        let mut validator = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::all(),
        );
        validator.validate(&module).unwrap_or_else(|e| {
            panic!("{}.wgsl: {}", shader.name, e.emit_to_string(shader.source))
        });
        assert!(
            !module.entry_points.is_empty(),
            "{} has no entry point",
            shader.name
        );
    }
}

#[test]
fn every_shader_file_is_registered() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "wgsl") {
            let stem = path.file_stem().unwrap().to_str().unwrap().to_string();
            assert!(
                ALL.iter().any(|s| s.name == stem),
                "{stem}.wgsl is not in gpu::shaders::ALL"
            );
        }
    }
}
