//! Z-buffer rasterization and point visibility for partial views
//! (shaders/zbuffer.wgsl; the semantics are spelled out there).
//!
//! Depth buffers are `[V, H, W]` u32: the bit pattern of the nearest positive
//! camera-z (metres) per pixel, [`EMPTY`] where nothing was drawn. Pixel
//! centres sit at integer image coordinates (OpenCV).
//!
//! Triangle setup runs on the host ([`setup_jobs`]): per view, each triangle is
//! moved into the camera frame (f64), clipped against the near plane and a
//! guard band around the image, snapped to a fixed-point grid of
//! [`subpixel_steps`] per pixel and split into jobs of at most [`TILE`] x [`TILE`]
//! pixels. The GPU kernel and the CPU twin rasterize the same jobs with integer
//! edge functions, so coverage is identical by construction and depths are
//! bit-identical wherever the division `1 / inv_z` rounds the same (it does on
//! lavapipe; see the tests).

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, Binding, DType, Gpu, Stream, Tensor};

/// Depth of a pixel that no triangle or splat covers.
pub const EMPTY: u32 = u32::MAX;
/// Jobs cover at most TILE x TILE pixels: bounded work per invocation.
pub const TILE: u32 = 8;
/// Guard band around the image (pixels) kept by the 2D clip.
const GUARD_PX: f64 = 16.0;
/// `MAX_SPLAT_PX` of the shader.
pub const MAX_SPLAT_PX: f32 = 8.0;
const WG: u32 = shaders::ZBUFFER_WG;

/// One view's camera: rows of the object -> camera transform (rotation | translation)
/// and the intrinsics `(fx, fy, cx, cy)`; `p_cam = R * p_obj + t`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct Camera {
    pub rows: [[f32; 4]; 3],
    pub intrinsics: [f32; 4],
}

impl Camera {
    /// `p` in the camera frame, term by term in the shader's order.
    pub fn to_camera(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.rows;
        let row = |k: usize| r[k][0] * p[0] + r[k][1] * p[1] + r[k][2] * p[2] + r[k][3];
        [row(0), row(1), row(2)]
    }

    fn to_camera_f64(self, p: [f32; 3]) -> [f64; 3] {
        let r = &self.rows;
        let row = |k: usize| {
            r[k][0] as f64 * p[0] as f64
                + r[k][1] as f64 * p[1] as f64
                + r[k][2] as f64 * p[2] as f64
                + r[k][3] as f64
        };
        [row(0), row(1), row(2)]
    }
}

/// One triangle restricted to one tile (the shader's `Job`, 64 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct RasterJob {
    /// Edge functions at the tile origin; `[3]` = origin x | y << 16.
    pub e0: [i32; 4],
    /// Edge increments per pixel in x; `[3]` = tile width | height << 4 | view << 8.
    pub ex: [i32; 4],
    /// Edge increments per pixel in y; `[3]` = index of the triangle's plane.
    pub ey: [i32; 4],
    /// 1/z at the tile origin, and its increments per pixel in x and y.
    pub plane: [f32; 4],
}

impl RasterJob {
    /// Tile width, height and view.
    pub fn tile(&self) -> (u32, u32, usize) {
        let packed = self.ex[3] as u32;
        (packed & 0xF, (packed >> 4) & 0xF, (packed >> 8) as usize)
    }
}

/// Raster jobs, and the 1/z plane `(a, b, c, 0)` (1/z = a u + b v + c) of every
/// (view, triangle) that has jobs; jobs point to their plane.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RasterSetup {
    pub jobs: Vec<RasterJob>,
    pub planes: Vec<[f32; 4]>,
    /// Per view, the pixel rectangle `(x0, y0, w, h)` that bounds its jobs
    /// (all zero for a view without jobs): the part of the buffers that is used.
    pub rects: Vec<[u32; 4]>,
}

/// Rectangles covering the whole image, one per view (point splatting).
pub fn full_rects(views: usize, raster: Raster) -> Vec<[u32; 4]> {
    vec![[0, 0, raster.width, raster.height]; views]
}

/// Image size and the near plane shared by every view of a batch.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Raster {
    pub width: u32,
    pub height: u32,
    pub near: f32,
}

/// Fixed-point steps per pixel for an image: the most (up to 16) that keep every
/// edge function of a guard-band-clipped triangle within i32 (|coordinate| < 2^14).
/// `None` for images too large to rasterize exactly.
pub fn subpixel_steps(width: u32, height: u32) -> Option<i64> {
    let span = width.max(height) as f64 + 2.0 * GUARD_PX + 2.0;
    [16i64, 8, 4, 2, 1]
        .into_iter()
        .find(|&s| span * s as f64 <= (1 << 14) as f64)
}

/// `x` rounded to 20 significant bits, so that `x * d` is exact for `d < 16`.
fn round_to_20_bits(x: f32) -> f32 {
    if !x.is_finite() || x == 0.0 {
        return x;
    }
    let bits = x.to_bits();
    // Round half up on the magnitude at bit 3 of the 23-bit mantissa.
    f32::from_bits((bits + 0x8) & !0xF)
}

/// Sutherland-Hodgman clip of a polygon against `f(p) >= 0` (f affine).
fn clip<const N: usize>(poly: &[[f64; N]], f: impl Fn(&[f64; N]) -> f64) -> Vec<[f64; N]> {
    let mut out = Vec::with_capacity(poly.len() + 2);
    for (i, a) in poly.iter().enumerate() {
        let b = &poly[(i + 1) % poly.len()];
        let (fa, fb) = (f(a), f(b));
        if fa >= 0.0 {
            out.push(*a);
        }
        if (fa >= 0.0) != (fb >= 0.0) {
            let t = fa / (fa - fb);
            let mut p = *a;
            for k in 0..N {
                p[k] = a[k] + t * (b[k] - a[k]);
            }
            out.push(p);
        }
    }
    out
}

/// Raster jobs of every triangle in every view (see the module docs).
///
/// `positions` and `triangles` must be valid (finite, indices in range): callers
/// validate meshes first. Triangles edge-on to a camera are skipped.
pub fn setup_jobs(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    cameras: &[Camera],
    raster: Raster,
) -> Result<RasterSetup> {
    const OP: &str = "zbuffer::setup_jobs";
    let sub = subpixel_steps(raster.width, raster.height).ok_or_else(|| {
        shape_error(
            OP,
            format!(
                "image {} x {} is too large (at most 16,000 pixels a side)",
                raster.width, raster.height
            ),
        )
    })?;
    let (w, h) = (raster.width as f64, raster.height as f64);
    let near = raster.near as f64;
    let mut jobs = Vec::new();
    let mut planes = Vec::new();
    for (view, cam) in cameras.iter().enumerate() {
        let [fx, fy, cx, cy] = cam.intrinsics.map(f64::from);
        for tri in triangles {
            let v = tri.map(|i| cam.to_camera_f64(positions[i as usize]));
            if v.iter().all(|p| p[2] < near) {
                continue;
            }
            // Plane of the triangle n.p = d; 1/z is affine in (u, v) on it.
            let e1 = [v[1][0] - v[0][0], v[1][1] - v[0][1], v[1][2] - v[0][2]];
            let e2 = [v[2][0] - v[0][0], v[2][1] - v[0][1], v[2][2] - v[0][2]];
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            let d = n[0] * v[0][0] + n[1] * v[0][1] + n[2] * v[0][2];
            let n_len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if n_len == 0.0 || d.abs() <= 1e-12 * n_len {
                continue; // degenerate, or a plane through the camera centre (edge-on)
            }
            let a = n[0] / (fx * d);
            let b = n[1] / (fy * d);
            let c = (n[2] - n[0] * cx / fx - n[1] * cy / fy) / d;

            let poly = clip(&v, |p| p[2] - near);
            let screen: Vec<[f64; 2]> = poly
                .iter()
                .map(|p| [fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy])
                .collect();
            let (lo_u, hi_u) = (-0.5 - GUARD_PX, w - 0.5 + GUARD_PX);
            let (lo_v, hi_v) = (-0.5 - GUARD_PX, h - 0.5 + GUARD_PX);
            let mut s = screen;
            s = clip(&s, |p| p[0] - lo_u);
            s = clip(&s, |p| hi_u - p[0]);
            s = clip(&s, |p| p[1] - lo_v);
            s = clip(&s, |p| hi_v - p[1]);
            if s.len() < 3 {
                continue;
            }
            let snapped: Vec<[i64; 2]> = s
                .iter()
                .map(|p| {
                    [
                        (p[0] * sub as f64).round() as i64,
                        (p[1] * sub as f64).round() as i64,
                    ]
                })
                .collect();
            let before = jobs.len();
            let plane_index = planes.len() as u32;
            for k in 1..snapped.len() - 1 {
                push_triangle_jobs(
                    &mut jobs,
                    [snapped[0], snapped[k], snapped[k + 1]],
                    [a, b, c],
                    [view as u32, plane_index],
                    sub,
                    raster,
                );
            }
            if jobs.len() > before {
                planes.push([a as f32, b as f32, c as f32, 0.0]);
            }
        }
    }
    let mut bounds = vec![[u32::MAX, u32::MAX, 0, 0]; cameras.len()];
    for job in &jobs {
        let (tw, th, view) = job.tile();
        let (ox, oy) = (job.e0[3] as u32 & 0xFFFF, job.e0[3] as u32 >> 16);
        let b = &mut bounds[view];
        *b = [
            b[0].min(ox),
            b[1].min(oy),
            b[2].max(ox + tw),
            b[3].max(oy + th),
        ];
    }
    let rects = bounds
        .iter()
        .map(|b| {
            if b[0] == u32::MAX {
                [0; 4]
            } else {
                [b[0], b[1], b[2] - b[0], b[3] - b[1]]
            }
        })
        .collect();
    Ok(RasterSetup {
        jobs,
        planes,
        rects,
    })
}

/// Jobs of one snapped screen triangle: every TILE x TILE piece of its clamped
/// pixel bounding box that the triangle may touch.
fn push_triangle_jobs(
    jobs: &mut Vec<RasterJob>,
    mut p: [[i64; 2]; 3],
    plane: [f64; 3],
    [view, plane_index]: [u32; 2],
    sub: i64,
    raster: Raster,
) {
    let area2 =
        (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[1][1] - p[0][1]) * (p[2][0] - p[0][0]);
    if area2 == 0 {
        return;
    }
    if area2 < 0 {
        p.swap(1, 2);
    }
    // Edge i -> j: E(P) = (Xj - Xi)(Py - Yi) - (Yj - Yi)(Px - Xi) >= 0 inside.
    let edges = [(0, 1), (1, 2), (2, 0)];
    let edge_at = |k: usize, px: i64, py: i64| {
        let (i, j) = edges[k];
        (p[j][0] - p[i][0]) * (py - p[i][1]) - (p[j][1] - p[i][1]) * (px - p[i][0])
    };
    let ex: [i64; 3] = std::array::from_fn(|k| -(p[edges[k].1][1] - p[edges[k].0][1]) * sub);
    let ey: [i64; 3] = std::array::from_fn(|k| (p[edges[k].1][0] - p[edges[k].0][0]) * sub);
    let min_x = p.iter().map(|q| q[0]).min().unwrap_or(0);
    let max_x = p.iter().map(|q| q[0]).max().unwrap_or(0);
    let min_y = p.iter().map(|q| q[1]).min().unwrap_or(0);
    let max_y = p.iter().map(|q| q[1]).max().unwrap_or(0);
    // Pixel centres px * sub inside [min, max], clamped to the image.
    let x0 = min_x.div_euclid(sub) + i64::from(min_x.rem_euclid(sub) != 0);
    let y0 = min_y.div_euclid(sub) + i64::from(min_y.rem_euclid(sub) != 0);
    let x1 = max_x.div_euclid(sub).min(raster.width as i64 - 1);
    let y1 = max_y.div_euclid(sub).min(raster.height as i64 - 1);
    let (x0, y0) = (x0.max(0), y0.max(0));
    if x0 > x1 || y0 > y1 {
        return;
    }
    let [a, b, c] = plane;
    let (a32, b32) = (round_to_20_bits(a as f32), round_to_20_bits(b as f32));
    let tile = TILE as i64;
    let mut ty = y0;
    while ty <= y1 {
        let th = (y1 - ty + 1).min(tile);
        let mut tx = x0;
        while tx <= x1 {
            let tw = (x1 - tx + 1).min(tile);
            let e0: [i64; 3] = std::array::from_fn(|k| edge_at(k, tx * sub, ty * sub));
            // E is affine: its maximum over the tile is at a corner.
            let reachable =
                (0..3).all(|k| e0[k] + (ex[k] * (tw - 1)).max(0) + (ey[k] * (th - 1)).max(0) >= 0);
            if reachable {
                let inv_z0 = a * tx as f64 + b * ty as f64 + c;
                jobs.push(RasterJob {
                    e0: [
                        e0[0] as i32,
                        e0[1] as i32,
                        e0[2] as i32,
                        (tx | (ty << 16)) as i32,
                    ],
                    ex: [
                        ex[0] as i32,
                        ex[1] as i32,
                        ex[2] as i32,
                        (tw | (th << 4) | ((view as i64) << 8)) as i32,
                    ],
                    ey: [ey[0] as i32, ey[1] as i32, ey[2] as i32, plane_index as i32],
                    plane: [inv_z0 as f32, a32, b32, 0.0],
                });
            }
            tx += tile;
        }
        ty += tile;
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    width: u32,
    height: u32,
    views: u32,
    count: u32,
    near: f32,
    tolerance: f32,
    splat_m: f32,
    words: u32,
}

fn check_cameras(op: &'static str, cameras: &Tensor) -> Result<usize> {
    let [v, sixteen] = cameras.dims::<2>(op, DType::F32)?;
    if sixteen != 16 || v == 0 {
        return Err(shape_error(
            op,
            format!("cameras must be [V >= 1, 16], got {:?}", cameras.shape),
        ));
    }
    Ok(v)
}

fn check_points(op: &'static str, points: &Tensor) -> Result<usize> {
    let [n, four] = points.dims::<2>(op, DType::F32)?;
    if four != 4 || n == 0 || n > u32::MAX as usize / 2 {
        return Err(shape_error(
            op,
            format!(
                "points must be [N >= 1, 4] (xyz, unused), got {:?}",
                points.shape
            ),
        ));
    }
    Ok(n)
}

/// A `[V, H, W]` buffer whose rectangles `rects` (`[V, 4]` u32) hold [`EMPTY`];
/// the rest is unspecified and never read by the kernels.
pub fn cleared(stream: &mut Stream, name: &str, rects: &Tensor, raster: Raster) -> Result<Tensor> {
    const OP: &str = "zbuffer::clear";
    let [views, four] = rects.dims::<2>(OP, DType::U32)?;
    if four != 4 || views == 0 {
        return Err(shape_error(
            OP,
            format!("rects must be [V >= 1, 4], got {:?}", rects.shape),
        ));
    }
    let gpu = stream.gpu();
    let (w, h) = (raster.width as usize, raster.height as usize);
    let buffer = gpu.output(name, &[views, h, w], DType::U32)?;
    // Enough groups for the largest rectangle, capped (the kernel strides).
    let groups = (w * h).div_ceil(WG as usize).clamp(1, 1024) as u32;
    launch(
        stream,
        OP,
        "zb_clear",
        &params(views, 0, raster),
        &[(6, &buffer), (11, rects)],
        [groups, views as u32, 1],
    )?;
    Ok(buffer)
}

/// Uploads per-view rectangles as `[V, 4]` u32.
pub fn upload_rects(gpu: &Gpu, rects: &[[u32; 4]]) -> Result<Tensor> {
    gpu.upload_u32(
        "zbuffer.rects",
        bytemuck::cast_slice(rects),
        &[rects.len(), 4],
    )
}

/// `Params` for `views` images and `count` jobs or points; the pass-specific
/// fields zero.
fn params(views: usize, count: usize, raster: Raster) -> Params {
    Params {
        width: raster.width,
        height: raster.height,
        views: views as u32,
        count: count as u32,
        near: raster.near,
        tolerance: 0.0,
        splat_m: 0.0,
        words: 0,
    }
}

/// Records one dispatch of the z-buffer shader's `entry` (every pass shares its
/// module and its `Params` layout).
fn launch(
    stream: &mut Stream,
    op: &'static str,
    entry: &str,
    params: &Params,
    buffers: &[Binding<'_>],
    groups: [u32; 3],
) -> Result<()> {
    let pipeline = stream.gpu().pipeline(&shaders::ZBUFFER, entry, &[])?;
    stream.dispatch(op, pipeline, bytemuck::bytes_of(params), buffers, groups)
}

/// Records the front-triangle pass: `[V, H, W]` plane indices (smallest among
/// equal depths; [`EMPTY`] where nothing was drawn) for `depth` from [`rasterize`].
pub fn resolve(
    stream: &mut Stream,
    jobs: &Tensor,
    job_count: usize,
    depth: &Tensor,
    rects: &Tensor,
    raster: Raster,
) -> Result<Tensor> {
    const OP: &str = "zbuffer::resolve";
    let [v, h, w] = depth.dims::<3>(OP, DType::U32)?;
    if (w, h) != (raster.width as usize, raster.height as usize) {
        return Err(shape_error(
            OP,
            format!(
                "depth {:?} is not {} x {}",
                depth.shape, raster.width, raster.height
            ),
        ));
    }
    let ids = cleared_views(stream, OP, "zbuffer.ids", v, rects, raster)?;
    let buffers = [(7, depth), (8, &ids)];
    launch_jobs(
        stream,
        OP,
        "zb_resolve",
        v,
        (jobs, job_count),
        raster,
        &buffers,
    )?;
    Ok(ids)
}

/// Records `entry` with one invocation per raster job (nothing when there are
/// none), the jobs at binding 2 besides `buffers`.
fn launch_jobs(
    stream: &mut Stream,
    op: &'static str,
    entry: &str,
    views: usize,
    (jobs, job_count): (&Tensor, usize),
    raster: Raster,
    buffers: &[Binding<'_>],
) -> Result<()> {
    if job_count == 0 {
        return Ok(());
    }
    jobs.expect(op, &[job_count, 16], DType::U32)?;
    let mut bindings = vec![(2, jobs)];
    bindings.extend_from_slice(buffers);
    let params = params(views, job_count, raster);
    launch(
        stream,
        op,
        entry,
        &params,
        &bindings,
        grid_1d(job_count, WG),
    )
}

/// [`cleared`] after checking that `rects` is `[views, 4]`.
fn cleared_views(
    stream: &mut Stream,
    op: &'static str,
    name: &str,
    views: usize,
    rects: &Tensor,
    raster: Raster,
) -> Result<Tensor> {
    rects.expect(op, &[views, 4], DType::U32)?;
    cleared(stream, name, rects, raster)
}

/// Records the rasterization of `jobs` (from [`setup_jobs`], uploaded as `[J, 16]` u32)
/// into a fresh depth buffer, cleared inside `rects` (`[V, 4]`, from the setup).
pub fn rasterize(
    stream: &mut Stream,
    cameras: &Tensor,
    jobs: &Tensor,
    job_count: usize,
    rects: &Tensor,
    raster: Raster,
) -> Result<Tensor> {
    const OP: &str = "zbuffer::rasterize";
    let v = check_cameras(OP, cameras)?;
    let depth = cleared_views(stream, OP, "zbuffer.depth", v, rects, raster)?;
    let buffers = [(4, &depth)];
    launch_jobs(
        stream,
        OP,
        "zb_raster",
        v,
        (jobs, job_count),
        raster,
        &buffers,
    )?;
    Ok(depth)
}

/// Records point splatting of `points` `[N, 4]` into a fresh depth buffer
/// (`rects`: whole images, [`full_rects`]).
pub fn splat(
    stream: &mut Stream,
    cameras: &Tensor,
    points: &Tensor,
    splat_m: f32,
    rects: &Tensor,
    raster: Raster,
) -> Result<Tensor> {
    const OP: &str = "zbuffer::splat";
    let v = check_cameras(OP, cameras)?;
    let n = check_points(OP, points)?;
    let depth = cleared_views(stream, OP, "zbuffer.depth", v, rects, raster)?;
    launch(
        stream,
        OP,
        "zb_splat",
        &Params {
            splat_m,
            ..params(v, n, raster)
        },
        &[(1, cameras), (3, points), (4, &depth)],
        grid_1d(n * v, WG),
    )?;
    Ok(depth)
}

/// Records the visibility test of `points` `[N, 4]` against a splatted `depth`
/// `[V, H, W]`: returns `[V, ceil(N / 32)]` u32 bit masks (bit i of word w: point 32 w + i).
pub fn visibility(
    stream: &mut Stream,
    cameras: &Tensor,
    points: &Tensor,
    depth: &Tensor,
    rects: &Tensor,
    tolerance: f32,
    raster: Raster,
) -> Result<Tensor> {
    visibility_pass(
        stream,
        cameras,
        points,
        &[(7, depth), (11, rects)],
        "zb_visibility",
        tolerance,
        raster,
    )
}

/// Records the mesh visibility test: like [`visibility`], with the depth of each
/// pixel's front-triangle plane (`ids` from [`resolve`], `planes` `[T, 4]`) at the
/// point's exact projection.
#[allow(clippy::too_many_arguments)] // the kernel's bindings, spelled out at each call
pub fn visibility_mesh(
    stream: &mut Stream,
    cameras: &Tensor,
    points: &Tensor,
    ids: &Tensor,
    planes: &Tensor,
    rects: &Tensor,
    tolerance: f32,
    raster: Raster,
) -> Result<Tensor> {
    let [_, four] = planes.dims::<2>("zbuffer::visibility_mesh", DType::F32)?;
    if four != 4 {
        return Err(shape_error(
            "zbuffer::visibility_mesh",
            format!("planes must be [T, 4], got {:?}", planes.shape),
        ));
    }
    visibility_pass(
        stream,
        cameras,
        points,
        &[(9, ids), (10, planes), (11, rects)],
        "zb_visibility_mesh",
        tolerance,
        raster,
    )
}

fn visibility_pass(
    stream: &mut Stream,
    cameras: &Tensor,
    points: &Tensor,
    buffers: &[(u32, &Tensor)],
    entry: &'static str,
    tolerance: f32,
    raster: Raster,
) -> Result<Tensor> {
    const OP: &str = "zbuffer::visibility";
    let v = check_cameras(OP, cameras)?;
    let n = check_points(OP, points)?;
    buffers[0].1.expect(
        OP,
        &[v, raster.height as usize, raster.width as usize],
        DType::U32,
    )?;
    buffers[buffers.len() - 1]
        .1
        .expect(OP, &[v, 4], DType::U32)?;
    let words = n.div_ceil(32);
    let mask = stream
        .gpu()
        .output("zbuffer.mask", &[v, words], DType::U32)?;
    let params = Params {
        tolerance,
        words: words as u32,
        ..params(v, n, raster)
    };
    let mut bindings = vec![(1, cameras), (3, points), (5, &mask)];
    bindings.extend_from_slice(buffers);
    launch(
        stream,
        OP,
        entry,
        &params,
        &bindings,
        [words.div_ceil(WG as usize) as u32, v as u32, 1],
    )?;
    Ok(mask)
}

/// Uploads planes as `[T, 4]` f32 (a 1-element dummy when there are none).
pub fn upload_planes(gpu: &Gpu, planes: &[[f32; 4]]) -> Result<Tensor> {
    upload_rows(gpu, "zbuffer.planes", planes, 4, DType::F32)
}

/// Uploads cameras as `[V, 16]` f32.
pub fn upload_cameras(gpu: &Gpu, cameras: &[Camera]) -> Result<Tensor> {
    gpu.upload_f32(
        "zbuffer.cameras",
        bytemuck::cast_slice(cameras),
        &[cameras.len(), 16],
    )
}

/// Uploads jobs as `[J, 16]` u32 (a 1-element dummy when there are none).
pub fn upload_jobs(gpu: &Gpu, jobs: &[RasterJob]) -> Result<Tensor> {
    upload_rows(gpu, "zbuffer.jobs", jobs, 16, DType::U32)
}

/// Uploads `rows` as `[R, width]` of `dtype`, or a zero `[1, width]` when
/// there are none (a binding cannot be empty).
fn upload_rows<T: Pod>(
    gpu: &Gpu,
    name: &str,
    rows: &[T],
    width: usize,
    dtype: DType,
) -> Result<Tensor> {
    if rows.is_empty() {
        return gpu.zeros(name, &[1, width], dtype);
    }
    let shape = [rows.len(), width];
    match dtype {
        DType::F32 => gpu.upload_f32(name, bytemuck::cast_slice(rows), &shape),
        DType::U32 => gpu.upload_u32(name, bytemuck::cast_slice(rows), &shape),
    }
}

/// Uploads points as `[N, 4]` f32 (w = 0).
pub fn upload_points(gpu: &Gpu, points: &[[f32; 3]]) -> Result<Tensor> {
    let data: Vec<f32> = points
        .iter()
        .flat_map(|p| [p[0], p[1], p[2], 0.0])
        .collect();
    gpu.upload_f32("zbuffer.points", &data, &[points.len(), 4])
}

pub mod cpu {
    //! CPU twins of the z-buffer kernels: identical coverage and arithmetic.

    use super::{Camera, Raster, RasterJob, EMPTY, MAX_SPLAT_PX};

    fn atomic_min(slot: &mut u32, bits: u32) {
        *slot = (*slot).min(bits);
    }

    /// Calls `visit(pixel, depth_bits)` for every pixel of `job`'s tile that the
    /// triangle covers in front of the camera, in the shaders' traversal order.
    fn covered_pixels(job: &RasterJob, raster: Raster, mut visit: impl FnMut(usize, u32)) {
        let (w, h) = (raster.width as usize, raster.height as usize);
        let ox = (job.e0[3] as u32 & 0xFFFF) as usize;
        let oy = (job.e0[3] as u32 >> 16) as usize;
        let (tw, th, view) = job.tile();
        let base = view * w * h;
        for dy in 0..th {
            let inv_row = job.plane[0] + job.plane[2] * dy as f32;
            let row = base + (oy + dy as usize) * w + ox;
            for dx in 0..tw {
                let covered =
                    (0..3).all(|k| job.e0[k] + job.ey[k] * dy as i32 + job.ex[k] * dx as i32 >= 0);
                let inv_z = inv_row + job.plane[1] * dx as f32;
                if covered && inv_z > 0.0 {
                    visit(row + dx as usize, (1.0 / inv_z).to_bits());
                }
            }
        }
    }

    /// Twin of `zb_raster` (after `zb_clear`): `[V, H, W]` depth bits.
    pub fn rasterize(jobs: &[RasterJob], views: usize, raster: Raster) -> Vec<u32> {
        let (w, h) = (raster.width as usize, raster.height as usize);
        let mut depth = vec![EMPTY; views * w * h];
        for job in jobs {
            covered_pixels(job, raster, |pixel, bits| {
                atomic_min(&mut depth[pixel], bits)
            });
        }
        depth
    }

    /// Twin of `zb_resolve`: `[V, H, W]` front-triangle plane indices.
    pub fn resolve(jobs: &[RasterJob], depth: &[u32], raster: Raster) -> Vec<u32> {
        let mut ids = vec![EMPTY; depth.len()];
        for job in jobs {
            covered_pixels(job, raster, |pixel, bits| {
                if bits == depth[pixel] {
                    atomic_min(&mut ids[pixel], job.ey[3] as u32);
                }
            });
        }
        ids
    }

    /// Twin of `zb_visibility_mesh`.
    pub fn visibility_mesh(
        cameras: &[Camera],
        points: &[[f32; 3]],
        ids: &[u32],
        planes: &[[f32; 4]],
        tolerance: f32,
        raster: Raster,
    ) -> Vec<u32> {
        let (w, h) = (raster.width as usize, raster.height as usize);
        bit_masks(cameras, points, |view, cam, q| {
            if project(cam, q, raster).is_none() {
                return false;
            }
            let [fx, fy, cx, cy] = cam.intrinsics;
            let (u, v) = (fx * (q[0] / q[2]) + cx, fy * (q[1] / q[2]) + cy);
            let (lo_u, lo_v) = (u.floor(), v.floor());
            let (mut any_valid, mut visible) = (false, false);
            for k in 0..4u32 {
                let (pu, pv) = (lo_u + (k & 1) as f32, lo_v + (k >> 1) as f32);
                if !(pu >= 0.0 && pv >= 0.0 && pu < w as f32 && pv < h as f32) {
                    continue;
                }
                let id = ids[view * w * h + pv as usize * w + pu as usize];
                if id == EMPTY {
                    continue;
                }
                let pl = planes[id as usize];
                let inv_z = pl[0] * u + pl[1] * v + pl[2];
                if inv_z > 0.0 {
                    any_valid = true;
                    visible = visible || q[2] <= 1.0 / inv_z + tolerance;
                }
            }
            visible || !any_valid
        })
    }

    /// `[V, ceil(N / 32)]` bit masks (bit i of word w: point 32 w + i), set
    /// where `visible(view, camera, q)` holds for the point `q` in the camera frame.
    fn bit_masks(
        cameras: &[Camera],
        points: &[[f32; 3]],
        mut visible: impl FnMut(usize, &Camera, [f32; 3]) -> bool,
    ) -> Vec<u32> {
        let words = points.len().div_ceil(32);
        let mut mask = vec![0u32; cameras.len() * words];
        for (view, cam) in cameras.iter().enumerate() {
            for (i, &p) in points.iter().enumerate() {
                if visible(view, cam, cam.to_camera(p)) {
                    mask[view * words + i / 32] |= 1 << (i % 32);
                }
            }
        }
        mask
    }

    /// Pixel of `p` (camera frame) in the image, with the shader's rounding;
    /// `None` behind the near plane or outside the image.
    pub fn project(cam: &Camera, q: [f32; 3], raster: Raster) -> Option<(usize, usize)> {
        let [fx, fy, cx, cy] = cam.intrinsics;
        let u = fx * (q[0] / q[2]) + cx;
        let v = fy * (q[1] / q[2]) + cy;
        let (pu, pv) = ((u + 0.5).floor(), (v + 0.5).floor());
        let inside = q[2] >= raster.near
            && pu >= 0.0
            && pv >= 0.0
            && pu < raster.width as f32
            && pv < raster.height as f32;
        inside.then_some((pu as usize, pv as usize))
    }

    /// Twin of `zb_splat` (after `zb_clear`).
    pub fn splat(
        cameras: &[Camera],
        points: &[[f32; 3]],
        splat_m: f32,
        raster: Raster,
    ) -> Vec<u32> {
        let (w, h) = (raster.width as usize, raster.height as usize);
        let mut depth = vec![EMPTY; cameras.len() * w * h];
        for (view, cam) in cameras.iter().enumerate() {
            let [fx, fy, cx, cy] = cam.intrinsics;
            for &p in points {
                let q = cam.to_camera(p);
                if q[2].is_nan() || q[2] < raster.near {
                    continue;
                }
                let u = fx * (q[0] / q[2]) + cx;
                let v = fy * (q[1] / q[2]) + cy;
                let r = (splat_m * fx / q[2]).clamp(1.0, MAX_SPLAT_PX);
                let lo = [(u - r).ceil().max(0.0), (v - r).ceil().max(0.0)];
                let hi = [
                    (u + r).floor().min(w as f32 - 1.0),
                    (v + r).floor().min(h as f32 - 1.0),
                ];
                if lo[0] > hi[0] || lo[1] > hi[1] {
                    continue;
                }
                let base = view * w * h;
                let pushed = q[2] + 2.0 * (r * q[2] / fx);
                for py in lo[1] as usize..=hi[1] as usize {
                    let dv = py as f32 - v;
                    for px in lo[0] as usize..=hi[0] as usize {
                        let du = px as f32 - u;
                        if du * du + dv * dv <= r * r {
                            atomic_min(&mut depth[base + py * w + px], pushed.to_bits());
                        }
                    }
                }
            }
        }
        depth
    }

    /// Twin of `zb_visibility` (splats): `[V, ceil(N / 32)]` bit masks.
    pub fn visibility(
        cameras: &[Camera],
        points: &[[f32; 3]],
        depth: &[u32],
        tolerance: f32,
        raster: Raster,
    ) -> Vec<u32> {
        let (w, h) = (raster.width as usize, raster.height as usize);
        bit_masks(cameras, points, |view, cam, q| {
            project(cam, q, raster).is_some_and(|(pu, pv)| {
                let d = depth[view * w * h + pv * w + pu];
                d == EMPTY || q[2] <= f32::from_bits(d) + tolerance
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn twenty_bit_rounding_makes_small_products_exact() {
        for x in [1.2345678f32, -3.3e-5, 7.77e3, f32::MIN_POSITIVE * 3.0] {
            let r = round_to_20_bits(x);
            assert!(((r - x) / x).abs() < 1e-5, "{x} -> {r}");
            for d in 1..16 {
                let exact = r as f64 * d as f64;
                assert_eq!((r * d as f32) as f64, exact, "{r} * {d}");
            }
        }
    }

    #[test]
    fn subpixel_steps_shrink_for_large_images() {
        assert_eq!(subpixel_steps(640, 480), Some(16));
        assert_eq!(subpixel_steps(1920, 1080), Some(8));
        assert_eq!(subpixel_steps(20000, 10), None);
    }

    /// A square of two triangles seen head-on covers exactly the pixels whose
    /// centres are inside it (inclusive edges), at the right depth.
    #[test]
    fn square_covers_the_pixels_inside_it() {
        let cam = Camera {
            rows: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
            ],
            intrinsics: [10.0, 10.0, 8.0, 8.0],
        };
        let z = 2.0f32;
        // u = 10 x / 2 + 8: x in [-0.6, 0.6] -> u in [5, 11]
        let positions = [
            [-0.6, -0.6, z],
            [0.6, -0.6, z],
            [0.6, 0.6, z],
            [-0.6, 0.6, z],
        ];
        let triangles = [[0, 1, 2], [0, 2, 3]];
        let raster = Raster {
            width: 16,
            height: 16,
            near: 0.05,
        };
        let setup = setup_jobs(&positions, &triangles, &[cam], raster).unwrap();
        assert_eq!(setup.planes.len(), 2);
        let depth = cpu::rasterize(&setup.jobs, 1, raster);
        for py in 0..16 {
            for px in 0..16 {
                let inside = (5..=11).contains(&px) && (5..=11).contains(&py);
                let d = depth[py * 16 + px];
                if inside {
                    assert_eq!(f32::from_bits(d), z, "pixel ({px}, {py})");
                } else {
                    assert_eq!(d, EMPTY, "pixel ({px}, {py})");
                }
            }
        }
    }
}
