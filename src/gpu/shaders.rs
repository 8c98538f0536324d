//! Every WGSL file of the crate, loaded at compile time. A test validates each with naga.
//!
//! WGSL has no includes, so each shader's source is assembled here, in this order:
//! 1. `shaders/common.wgsl` (helpers every shader may call, e.g. `linear_id`);
//! 2. one `const NAME: u32 = N;` line per workgroup size the shader registers
//!    below: the Rust constant its launch code divides by is the same value, so
//!    the two cannot drift apart;
//! 3. its preludes (`"file" + "prelude"`);
//! 4. the file itself.
//!
//! Parts are joined by one newline. [`Shader::locate`] maps an offset in the
//! assembled source back to a file and line, for error messages.

/// A WGSL shader: its file, the parts it is assembled from and its needs.
pub struct Shader {
    /// The file's stem under `shaders/`.
    pub name: &'static str,
    /// The assembled source that naga and wgpu compile.
    pub source: &'static str,
    /// `(part, text)` in assembly order; `source` is their texts joined by "\n".
    pub parts: &'static [(&'static str, &'static str)],
    /// `(WGSL name, value)` of the workgroup sizes declared to the shader.
    pub workgroup_sizes: &'static [(&'static str, u32)],
    /// Uses subgroup builtins and needs the SUBGROUP feature.
    pub needs_subgroups: bool,
}

/// Name of the generated part that declares a shader's workgroup sizes.
pub const WORKGROUP_SIZES_PART: &str = "(workgroup sizes from gpu::shaders)";

impl Shader {
    /// `(part, 1-based line, 1-based column)` of byte `offset` of [`Shader::source`].
    pub fn locate(&self, offset: usize) -> Option<(&'static str, usize, usize)> {
        let mut start = 0;
        for &(part, text) in self.parts {
            // The joining newline counts as the end of its part's last line.
            if offset <= start + text.len() {
                let before = &text[..offset - start];
                let line = before.matches('\n').count() + 1;
                let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                return Some((part, line, column));
            }
            start += text.len() + 1;
        }
        None
    }

    /// The line ranges of the assembled source, for compiler messages that
    /// count lines from its start: "common.wgsl 1-14, ..., mlp.wgsl 31-".
    pub fn layout(&self) -> String {
        let mut first = 1;
        let mut out = Vec::new();
        for (i, &(part, text)) in self.parts.iter().enumerate() {
            let lines = text.matches('\n').count() + 1;
            let file = if part == WORKGROUP_SIZES_PART {
                part.to_string()
            } else {
                format!("{part}.wgsl")
            };
            if i + 1 == self.parts.len() {
                out.push(format!("{file} {first}-"));
            } else {
                out.push(format!("{file} {first}-{}", first + lines - 1));
            }
            first += lines;
        }
        format!("assembled source lines: {}", out.join(", "))
    }
}

// `NAME = "file" (+ "prelude")* [, subgroups] [{ WGSL_NAME: RUST_CONST = N, .. }]`.
// Each `RUST_CONST` becomes a `pub const` here and a WGSL `const` in the shader.
macro_rules! shaders {
    ($($ident:ident = $file:literal $(+ $pre:literal)* $(, $sub:ident)?
       $({ $($wgsl:ident: $rust:ident = $size:literal),* $(,)? })?;)*) => {
        $($($(
            #[doc = concat!(
                "`", stringify!($wgsl), "` of ", $file,
                ".wgsl: a workgroup size, in invocations along one axis."
            )]
            pub const $rust: u32 = $size;
        )*)?)*
        $(#[doc = concat!("The kernels of shaders/", $file, ".wgsl.")]
        pub const $ident: Shader = Shader {
            name: $file,
            source: concat!(
                include_str!("../../shaders/common.wgsl"), "\n",
                $($("const ", stringify!($wgsl), ": u32 = ", $size, "u;\n",)*)? "\n",
                $(include_str!(concat!("../../shaders/", $pre, ".wgsl")), "\n",)*
                include_str!(concat!("../../shaders/", $file, ".wgsl"))
            ),
            parts: &[
                ("common", include_str!("../../shaders/common.wgsl")),
                (WORKGROUP_SIZES_PART, concat!(
                    $($("const ", stringify!($wgsl), ": u32 = ", $size, "u;\n",)*)? ""
                )),
                $(($pre, include_str!(concat!("../../shaders/", $pre, ".wgsl"))),)*
                ($file, include_str!(concat!("../../shaders/", $file, ".wgsl"))),
            ],
            workgroup_sizes: &[$($((stringify!($wgsl), $size)),*)?],
            needs_subgroups: shaders!(@sub $($sub)?),
        };)*
        /// All shaders, for validation.
        pub const ALL: &[&Shader] = &[$(&$ident),*];
    };
    (@sub subgroups) => { true };
    (@sub) => { false };
}

shaders! {
    FPS = "fps" { WG: FPS_WG = 256 };
    FPS_SUBGROUP = "fps_subgroup", subgroups;
    BALL_QUERY = "ball_query";
    GROUP = "group" { WG: GROUP_WG = 64 };
    COMPACT = "compact" { WG: COMPACT_WG = 64 };
    GROUPED_LINEAR = "grouped_linear" { WG: GROUPED_LINEAR_WG = 64 };
    INVERSE_INDEX = "inverse_index" {
        WG: INVERSE_INDEX_WG = 64,
        SERIAL_WG: INVERSE_INDEX_SERIAL_WG = 8,
    };
    TENSOR = "tensor" { WG: TENSOR_WG = 64 };
    MLP = "mlp" + "dropout_mask", subgroups {
        POOL_WG: MLP_POOL_WG = 64,
        DW_WG: MLP_DW_WG = 8,
    };
    MLP_TILED = "mlp_tiled" + "dropout_mask" { SIDE: MLP_TILED_SIDE = 16 };
    MLP_BACKWARD = "mlp_backward" { WG: MLP_BACKWARD_WG = 64 };
    POOL = "pool" { WG: POOL_WG = 64 };
    POOLED_LINEAR = "pooled_linear" { WG: POOLED_LINEAR_WG = 8 };
    INTERPOLATE = "interpolate" { WG: INTERPOLATE_WG = 64 };
    DROPOUT = "dropout" + "dropout_mask" { WG: DROPOUT_WG = 64 };
    LOSS = "loss" { WG: LOSS_WG = 64, REDUCE_WG: LOSS_REDUCE_WG = 256 };
    ADAM = "adam" { WG: ADAM_WG = 64 };
    NN = "nn" { WG: NN_WG = 64 };
    SPLAT_RENDER = "splat_render" { WG: SPLAT_RENDER_WG = 64 };
    ZBUFFER = "zbuffer" { WG: ZBUFFER_WG = 64 };
    FMA_CEILING = "fma_ceiling" { WG: FMA_CEILING_WG = 64 };
}

/// WGSL files of functions only, prepended to the shaders that use them
/// (`"file" + "prelude"` above), or to all (`common`): (name, source).
/// Validated on their own too.
pub const PRELUDES: &[(&str, &str)] = &[
    ("common", include_str!("../../shaders/common.wgsl")),
    (
        "dropout_mask",
        include_str!("../../shaders/dropout_mask.wgsl"),
    ),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_is_the_parts_joined_by_newlines() {
        for shader in ALL {
            let joined: Vec<&str> = shader.parts.iter().map(|p| p.1).collect();
            assert_eq!(shader.source, joined.join("\n"), "{}", shader.name);
        }
    }

    #[test]
    fn locate_maps_offsets_to_the_file_and_line() {
        let s = &DROPOUT;
        let body = s.source.rfind(s.parts.last().unwrap().1).unwrap();
        assert_eq!(s.locate(body), Some(("dropout", 1, 1)));
        assert_eq!(s.locate(0), Some(("common", 1, 1)));
        let decl = s.source.find("const WG: u32 = 64u;").unwrap();
        assert_eq!(s.locate(decl), Some((WORKGROUP_SIZES_PART, 1, 1)));
        let second_line = body + s.parts.last().unwrap().1.find('\n').unwrap() + 2;
        assert_eq!(s.locate(second_line), Some(("dropout", 2, 2)));
        assert_eq!(s.locate(s.source.len() + 1), None);
        assert!(s.layout().contains("dropout.wgsl"), "{}", s.layout());
    }
}
