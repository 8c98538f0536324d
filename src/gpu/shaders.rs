//! Every WGSL file of the crate, loaded at compile time. A test validates each with naga.

/// A WGSL source file.
pub struct Shader {
    pub name: &'static str,
    pub source: &'static str,
    /// Uses subgroup builtins and needs the SUBGROUP feature.
    pub needs_subgroups: bool,
}

// `NAME = "file" (+ "prelude")*`: the preludes' sources come first (WGSL has
// no includes).
macro_rules! shaders {
    ($($ident:ident = $file:literal $(+ $pre:literal)* $(, $sub:ident)?;)*) => {
        $(pub const $ident: Shader = Shader {
            name: $file,
            source: concat!(
                $(include_str!(concat!("../../shaders/", $pre, ".wgsl")), "\n",)*
                include_str!(concat!("../../shaders/", $file, ".wgsl"))
            ),
            needs_subgroups: shaders!(@sub $($sub)?),
        };)*
        /// All shaders, for validation.
        pub const ALL: &[&Shader] = &[$(&$ident),*];
    };
    (@sub subgroups) => { true };
    (@sub) => { false };
}

shaders! {
    FPS = "fps";
    FPS_SUBGROUP = "fps_subgroup", subgroups;
    BALL_QUERY = "ball_query";
    GROUP = "group";
    COMPACT = "compact";
    GROUPED_LINEAR = "grouped_linear";
    INVERSE_INDEX = "inverse_index";
    TENSOR = "tensor";
    MLP = "mlp" + "dropout_mask", subgroups;
    MLP_TILED = "mlp_tiled" + "dropout_mask";
    MLP_BACKWARD = "mlp_backward";
    POOL = "pool";
    POOLED_LINEAR = "pooled_linear";
    INTERPOLATE = "interpolate";
    DROPOUT = "dropout" + "dropout_mask";
    LOSS = "loss";
    ADAM = "adam";
    NN = "nn";
    SPLAT_RENDER = "splat_render";
    ZBUFFER = "zbuffer";
    FMA_CEILING = "fma_ceiling";
}

/// WGSL files of functions only, prepended to the shaders that use them
/// (`"file" + "prelude"` above): (name, source). Validated on their own too.
pub const PRELUDES: &[(&str, &str)] = &[(
    "dropout_mask",
    include_str!("../../shaders/dropout_mask.wgsl"),
)];
