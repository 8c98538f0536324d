//! Every WGSL file parses and validates with naga.
use mechknow::gpu::shaders::{ALL, PRELUDES};

fn validate(name: &str, source: &str) -> naga::Module {
    let module = naga::front::wgsl::parse_str(source)
        .unwrap_or_else(|e| panic!("{name}.wgsl: {}", e.emit_to_string(source)));
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .unwrap_or_else(|e| panic!("{name}.wgsl: {}", e.emit_to_string(source)));
    module
}

#[test]
fn every_shader_validates_with_naga() {
    assert!(ALL.len() >= 2);
    for (name, source) in PRELUDES {
        validate(name, source);
        assert!(
            ALL.iter().any(|s| s.source.starts_with(source)),
            "prelude {name} is used by no shader"
        );
    }
    for shader in ALL {
        let module = validate(shader.name, shader.source);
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
                ALL.iter().any(|s| s.name == stem) || PRELUDES.iter().any(|p| p.0 == stem),
                "{stem}.wgsl is not in gpu::shaders::ALL"
            );
        }
    }
}
