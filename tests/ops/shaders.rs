//! Every WGSL file parses and validates with naga, as the loader assembles it,
//! and every entry point's workgroup size is the one its launch code uses.
use mechknow::gpu::shaders::{self, Shader, ALL, PRELUDES, WORKGROUP_SIZES_PART};

/// "file.wgsl:line:column" of a naga error, in the file it comes from.
fn place(shader: &Shader, location: Option<naga::SourceLocation>) -> String {
    match location.and_then(|l| shader.locate(l.offset as usize)) {
        Some((part, line, column)) if part == WORKGROUP_SIZES_PART => {
            format!("{part}:{line}:{column}")
        }
        Some((part, line, column)) => format!("{part}.wgsl:{line}:{column}"),
        None => format!("{}.wgsl", shader.name),
    }
}

fn validate(shader: &Shader) -> naga::Module {
    let source = shader.source;
    let fail = |at: String, report: String| -> ! {
        panic!(
            "{at}: {report}\n({}, as naga numbers them above)",
            shader.layout()
        )
    };
    let module = naga::front::wgsl::parse_str(source)
        .unwrap_or_else(|e| fail(place(shader, e.location(source)), e.emit_to_string(source)));
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .unwrap_or_else(|e| fail(place(shader, e.location(source)), e.emit_to_string(source)));
    module
}

/// A shader of one file, as a prelude is validated on its own.
fn alone(name: &'static str, source: &'static str) -> Shader {
    Shader {
        name,
        source,
        parts: Box::leak(Box::new([(name, source)])),
        workgroup_sizes: &[],
        needs_subgroups: false,
    }
}

#[test]
fn every_shader_validates_with_naga() {
    assert!(ALL.len() >= 2);
    for &(name, source) in PRELUDES {
        validate(&alone(name, source));
        assert!(
            ALL.iter().any(|s| s.parts.iter().any(|p| p.1 == source)),
            "prelude {name} is used by no shader"
        );
    }
    for shader in ALL {
        let module = validate(shader);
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
    let mut files = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "wgsl") {
            files += 1;
            let stem = path.file_stem().unwrap().to_str().unwrap().to_string();
            assert!(
                ALL.iter().any(|s| s.name == stem) || PRELUDES.iter().any(|p| p.0 == stem),
                "{stem}.wgsl is not in gpu::shaders::ALL"
            );
        }
    }
    assert_eq!(
        files,
        ALL.len() + PRELUDES.len(),
        "a file is registered twice"
    );
}

#[test]
fn every_shader_starts_with_the_common_file() {
    let common = PRELUDES.iter().find(|p| p.0 == "common").unwrap().1;
    for shader in ALL {
        assert!(shader.source.starts_with(common), "{}", shader.name);
        let file = shader.parts.last().unwrap().1;
        assert!(
            !file.contains("fn linear_id("),
            "{}.wgsl redefines linear_id of common.wgsl",
            shader.name
        );
    }
}

/// The arguments of the `@workgroup_size(..)` attribute of entry point `entry`
/// in the shader's own file.
fn size_attribute<'a>(file: &'a str, entry: &str) -> Vec<&'a str> {
    let at = file
        .find(&format!("fn {entry}("))
        .unwrap_or_else(|| panic!("no fn {entry}"));
    let attr = file[..at]
        .rfind("@workgroup_size(")
        .unwrap_or_else(|| panic!("no @workgroup_size before fn {entry}"));
    let args = &file[attr + "@workgroup_size(".len()..at];
    let args = &args[..args.find(')').unwrap()];
    args.split(',').map(str::trim).collect()
}

/// The constants the launch code divides by: (shader, WGSL name, value).
fn launch_sizes() -> Vec<(&'static str, &'static str, u32)> {
    vec![
        ("adam", "WG", shaders::ADAM_WG),
        ("compact", "WG", shaders::COMPACT_WG),
        ("dropout", "WG", shaders::DROPOUT_WG),
        ("fma_ceiling", "WG", shaders::FMA_CEILING_WG),
        ("fps", "WG", shaders::FPS_WG),
        ("group", "WG", shaders::GROUP_WG),
        ("grouped_linear", "WG", shaders::GROUPED_LINEAR_WG),
        ("interpolate", "WG", shaders::INTERPOLATE_WG),
        ("inverse_index", "WG", shaders::INVERSE_INDEX_WG),
        (
            "inverse_index",
            "SERIAL_WG",
            shaders::INVERSE_INDEX_SERIAL_WG,
        ),
        ("loss", "WG", shaders::LOSS_WG),
        ("loss", "REDUCE_WG", shaders::LOSS_REDUCE_WG),
        ("mlp", "POOL_WG", shaders::MLP_POOL_WG),
        ("mlp", "DW_WG", shaders::MLP_DW_WG),
        ("mlp_tiled", "SIDE", shaders::MLP_TILED_SIDE),
        ("mlp_backward", "WG", shaders::MLP_BACKWARD_WG),
        ("nn", "WG", shaders::NN_WG),
        ("pool", "WG", shaders::POOL_WG),
        ("pooled_linear", "WG", shaders::POOLED_LINEAR_WG),
        ("splat_render", "WG", shaders::SPLAT_RENDER_WG),
        ("tensor", "WG", shaders::TENSOR_WG),
        ("zbuffer", "WG", shaders::ZBUFFER_WG),
    ]
}

/// Checks each entry point's reflected workgroup size against the launch
/// constants.
fn check_sizes(shader: &Shader, launch: &[(&str, &str, u32)]) -> Result<(), String> {
    let module = validate(shader);
    let file = shader.parts.last().unwrap().1;
    for ep in &module.entry_points {
        let args = size_attribute(file, &ep.name);
        let here = format!("{}.wgsl entry point {}", shader.name, ep.name);
        let overridden = args
            .iter()
            .all(|a| file.contains(&format!("override {a}: u32")));
        if overridden {
            // Set at pipeline creation from the launch code's constant.
            if ep.workgroup_size_overrides.is_none() {
                return Err(format!("{here}: override size not reflected"));
            }
            continue;
        }
        let mut expected = [1u32; 3];
        for (i, arg) in args.iter().enumerate() {
            expected[i] = launch
                .iter()
                .find(|l| l.0 == shader.name && l.1 == *arg)
                .map(|l| l.2)
                .or_else(|| file_constant(file, arg))
                .ok_or_else(|| {
                    format!(
                        "{here}: workgroup size {arg} is neither a size registered in \
                         gpu::shaders nor an override; register it there"
                    )
                })?;
        }
        if ep.workgroup_size != expected {
            return Err(format!(
                "{here}: workgroup size {:?}, launched as {expected:?}",
                ep.workgroup_size
            ));
        }
    }
    Ok(())
}

#[test]
fn workgroup_sizes_come_from_the_launch_constants() {
    let launch = launch_sizes();
    for &(name, size, value) in &launch {
        let shader = ALL.iter().find(|s| s.name == name).unwrap();
        assert!(
            shader.workgroup_sizes.contains(&(size, value)),
            "{name}.wgsl is not given {size} = {value}"
        );
    }
    for shader in ALL {
        check_sizes(shader, &launch).unwrap_or_else(|e| panic!("{e}"));
    }
}

/// `shader` with its file and workgroup-size part replaced.
fn altered(shader: &Shader, sizes: &'static str, file: String) -> Shader {
    let mut parts = shader.parts.to_vec();
    parts[1].1 = sizes;
    *parts.last_mut().unwrap() = (shader.name, Box::leak(file.into_boxed_str()));
    let source = parts.iter().map(|p| p.1).collect::<Vec<_>>().join("\n");
    Shader {
        name: shader.name,
        source: Box::leak(source.into_boxed_str()),
        parts: Box::leak(parts.into_boxed_slice()),
        workgroup_sizes: shader.workgroup_sizes,
        needs_subgroups: shader.needs_subgroups,
    }
}

#[test]
fn size_check_catches_drift() {
    let launch = launch_sizes();
    let t = &shaders::TENSOR;
    let file = t.parts.last().unwrap().1;
    assert_eq!(check_sizes(t, &launch), Ok(()));
    // The shader given another size than its launch code divides by.
    let other = altered(t, "const WG: u32 = 32u;\n", file.to_string());
    let e = check_sizes(&other, &launch).unwrap_err();
    assert!(e.contains("[32, 1, 1], launched as [64, 1, 1]"), "{e}");
    // A literal size, agreed on by convention only.
    let literal = file.replace("@workgroup_size(WG)", "@workgroup_size(64)");
    let e = check_sizes(&altered(t, t.parts[1].1, literal), &launch).unwrap_err();
    assert!(e.contains("neither a size registered"), "{e}");
}

/// The value of `const NAME: u32 = Nu;` in `file`: a size private to the
/// shader, which no launch computation depends on (e.g. a scan's width).
fn file_constant(file: &str, name: &str) -> Option<u32> {
    let decl = format!("const {name}: u32 = ");
    let at = file.find(&decl)? + decl.len();
    file[at..].split('u').next()?.parse().ok()
}

#[test]
fn errors_point_at_the_shader_file_and_line() {
    let shader = &shaders::GROUP;
    let file = shader.parts.last().unwrap().1;
    // Break the third line of group.wgsl in an assembled copy.
    let third = file.match_indices('\n').nth(1).unwrap().0 + 1;
    let broken_file = format!("{}@@@{}", &file[..third], &file[third..]);
    let broken = altered(shader, shader.parts[1].1, broken_file);
    let message = std::panic::catch_unwind(|| validate(&broken))
        .err()
        .and_then(|e| e.downcast::<String>().ok())
        .expect("a broken shader fails validation");
    assert!(message.starts_with("group.wgsl:3:"), "{message}");
    assert!(message.contains("assembled source lines"), "{message}");
}
