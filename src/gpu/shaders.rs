//! Every WGSL file of the crate, loaded at compile time. A test validates each with naga.

/// A WGSL source file.
pub struct Shader {
    pub name: &'static str,
    pub source: &'static str,
    /// Uses subgroup builtins and needs the SUBGROUP feature.
    pub needs_subgroups: bool,
}

macro_rules! shaders {
    ($($ident:ident = $file:literal $(, $sub:ident)?;)*) => {
        $(pub const $ident: Shader = Shader {
            name: $file,
            source: include_str!(concat!("../../shaders/", $file, ".wgsl")),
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
    GROUPED_LINEAR = "grouped_linear";
    INVERSE_INDEX = "inverse_index";
    TENSOR = "tensor";
    MLP = "mlp", subgroups;
    MLP_TILED = "mlp_tiled";
    MLP_BACKWARD = "mlp_backward";
    POOL = "pool";
    POOLED_LINEAR = "pooled_linear";
    INTERPOLATE = "interpolate";
    DROPOUT = "dropout";
    LOSS = "loss";
    ADAM = "adam";
    NN = "nn";
    SPLAT_RENDER = "splat_render";
    ZBUFFER = "zbuffer";
}
