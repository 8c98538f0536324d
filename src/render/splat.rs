//! Point splatting into an RGBA8 image on the GPU (shaders/splat_render.wgsl),
//! with a CPU twin that produces the identical image.
//!
//! The host projects every point once (f32) into an integer splat: pixel centre,
//! depth bits, object id and a depth-shaded colour. The GPU then does the
//! `O(N r^2)` work with integer arithmetic only: a depth `atomicMin` over a disc
//! of `radius` pixels per point, a second `atomicMin` on the index of the points
//! whose depth equals the buffer (nearest point wins, ties to the smallest index),
//! and a shading pass that outlines the activated object. Because the GPU never
//! does float arithmetic, GPU and CPU images agree exactly on every adapter.
//!
//! Bad input: points with a non-finite coordinate, at or behind the near plane,
//! or whose disc lies wholly outside the image are skipped (counted in
//! [`SplatStats`]); mismatched lengths, a zero or oversized image, a radius
//! above [`MAX_SPLAT_RADIUS`] or a non-finite camera are errors.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;

use super::{check_image_size, Camera, RgbaImage, BACKGROUND, OUTLINE};
use crate::error::{Error, Result};
use crate::gpu::{grid_1d, shaders, DType, Gpu, Stream};

/// Largest splat disc radius in pixels.
pub const MAX_SPLAT_RADIUS: u32 = 16;
/// The object id that gets the outline.
pub const ACTIVATED_OBJECT: u32 = 1;
/// Winner value of an empty pixel.
const NONE: u32 = u32::MAX;
const WG: u32 = shaders::SPLAT_RENDER_WG;

/// A point cloud to render: one colour and one object id per point.
#[derive(Clone, Copy, Debug)]
pub struct Cloud<'a> {
    pub xyz: &'a [[f32; 3]],
    pub colours: &'a [[u8; 3]],
    /// Object 1 ([`ACTIVATED_OBJECT`]) is outlined; other ids are plain.
    pub objects: &'a [u32],
}

/// A [`Cloud`] that owns its arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OwnedCloud {
    pub xyz: Vec<[f32; 3]>,
    pub colours: Vec<[u8; 3]>,
    pub objects: Vec<u32>,
}

impl OwnedCloud {
    pub fn as_cloud(&self) -> Cloud<'_> {
        Cloud {
            xyz: &self.xyz,
            colours: &self.colours,
            objects: &self.objects,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    pub width: u32,
    pub height: u32,
    /// Disc radius in pixels: a pixel at integer offset (dx, dy) from the point's
    /// pixel is covered when dx^2 + dy^2 <= radius^2 (0: one pixel).
    pub splat_radius: u32,
    pub background: [u8; 4],
    pub outline: [u8; 4],
    /// Darkening of the farthest point relative to the nearest (0: none, 1: black).
    pub depth_shading: f32,
}

impl RenderOptions {
    pub fn new(width: u32, height: u32, splat_radius: u32) -> Self {
        RenderOptions {
            width,
            height,
            splat_radius,
            background: BACKGROUND,
            outline: OUTLINE,
            depth_shading: 0.45,
        }
    }
}

/// What happened to the input points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SplatStats {
    pub drawn: usize,
    /// Non-finite, behind the near plane, or wholly outside the image.
    pub skipped: usize,
}

/// Splats as the shader reads them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Splats {
    /// `(x as i32 bits, y as i32 bits, depth f32 bits, object id)` per kept point, input order.
    pub splats: Vec<[u32; 4]>,
    /// Packed RGBA8 (little-endian: r in the low byte), depth-shaded.
    pub colours: Vec<u32>,
    pub stats: SplatStats,
}

impl Splats {
    /// `Err` unless there is one colour per splat (the shader indexes both by the same id).
    pub fn validate(&self) -> Result<()> {
        if self.colours.len() != self.splats.len() || self.splats.len() >= NONE as usize {
            return Err(Error::Invalid(format!(
                "render: {} splats but {} colours",
                self.splats.len(),
                self.colours.len()
            )));
        }
        Ok(())
    }
}

pub fn pack_rgba(c: [u8; 4]) -> u32 {
    u32::from_le_bytes(c)
}

/// `Err` for a zero or oversized image or a radius above [`MAX_SPLAT_RADIUS`].
pub fn check_options(opts: &RenderOptions) -> Result<()> {
    check_image_size(opts.width, opts.height)?;
    if opts.splat_radius > MAX_SPLAT_RADIUS {
        return Err(Error::Invalid(format!(
            "splat radius {} px exceeds {MAX_SPLAT_RADIUS} px",
            opts.splat_radius
        )));
    }
    Ok(())
}

/// Validates the input and projects the points into splats (shared by GPU and CPU).
pub fn prepare(cloud: &Cloud, camera: &Camera, opts: &RenderOptions) -> Result<Splats> {
    check_options(opts)?;
    camera.validate()?;
    if !(0.0..=1.0).contains(&opts.depth_shading) {
        return Err(Error::Invalid(format!(
            "depth shading {} must be in 0..=1",
            opts.depth_shading
        )));
    }
    let n = cloud.xyz.len();
    if cloud.colours.len() != n || cloud.objects.len() != n {
        return Err(Error::Invalid(format!(
            "render: {n} points but {} colours and {} object ids",
            cloud.colours.len(),
            cloud.objects.len()
        )));
    }
    if n > u32::MAX as usize - 1 {
        return Err(Error::Invalid(format!(
            "render: {n} points overflow u32 indices"
        )));
    }
    let r = opts.splat_radius as f32;
    let (w, h) = (opts.width as f32, opts.height as f32);
    let mut kept: Vec<(usize, i32, i32, f32)> = Vec::with_capacity(n);
    for (i, p) in cloud.xyz.iter().enumerate() {
        let Some((u, v, depth)) = camera.project(Vec3::from(*p)) else {
            continue;
        };
        let (x, y) = (u.floor(), v.floor());
        // The disc covers x - r ..= x + r: skip it when that misses every column (row).
        if x + r < 0.0 || y + r < 0.0 || x - r > w - 1.0 || y - r > h - 1.0 {
            continue;
        }
        kept.push((i, x as i32, y as i32, depth));
    }
    let (near, far) = kept.iter().fold((f32::MAX, f32::MIN), |(lo, hi), k| {
        (lo.min(k.3), hi.max(k.3))
    });
    let span = far - near;
    let mut out = Splats {
        splats: Vec::with_capacity(kept.len()),
        colours: Vec::with_capacity(kept.len()),
        stats: SplatStats {
            drawn: kept.len(),
            skipped: n - kept.len(),
        },
    };
    for (i, x, y, depth) in kept {
        let t = if span > 0.0 {
            (depth - near) / span
        } else {
            0.0
        };
        let shade = 1.0 - opts.depth_shading * t;
        let [r, g, b] = cloud.colours[i].map(|c| (c as f32 * shade).round() as u8);
        out.splats
            .push([x as u32, y as u32, depth.to_bits(), cloud.objects[i]]);
        out.colours.push(pack_rgba([r, g, b, 255]));
    }
    Ok(out)
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    width: u32,
    height: u32,
    count: u32,
    radius: u32,
    background: u32,
    outline: u32,
    _pad: [u32; 2],
}

/// Renders `cloud` seen by `camera` on the GPU.
pub fn render(
    gpu: &Gpu,
    cloud: &Cloud,
    camera: &Camera,
    opts: &RenderOptions,
) -> Result<RgbaImage> {
    let splats = prepare(cloud, camera, opts)?;
    render_splats(gpu, &splats, opts)
}

/// The GPU passes over already prepared splats.
pub fn render_splats(gpu: &Gpu, splats: &Splats, opts: &RenderOptions) -> Result<RgbaImage> {
    check_options(opts)?;
    splats.validate()?;
    let n = splats.splats.len();
    let pixels = opts.width as usize * opts.height as usize;
    // An empty cloud still binds one (never read) splat: bindings need 16 bytes.
    let mut flat: Vec<u32> = splats.splats.iter().flatten().copied().collect();
    let mut colours = splats.colours.clone();
    if n == 0 {
        flat = vec![0; 4];
        colours = vec![0];
    }
    let splat_t = gpu.upload_u32("render.splats", &flat, &[n.max(1), 4])?;
    let colour_t = gpu.upload_u32("render.colours", &colours, &[n.max(1)])?;
    let empty = vec![NONE; pixels];
    let depth = gpu.upload_u32("render.depth", &empty, &[pixels])?;
    let winner = gpu.upload_u32("render.winner", &empty, &[pixels])?;
    let image = gpu.output("render.image", &[pixels], DType::U32)?;
    let params = Params {
        width: opts.width,
        height: opts.height,
        count: n as u32,
        radius: opts.splat_radius,
        background: pack_rgba(opts.background),
        outline: pack_rgba(opts.outline),
        _pad: [0; 2],
    };
    let params = bytemuck::bytes_of(&params);
    let pipe = |entry: &str| gpu.pipeline(&shaders::SPLAT_RENDER, entry, &[]);
    let mut stream = Stream::new(gpu);
    if n > 0 {
        stream.dispatch(
            "render.splat_depth",
            pipe("splat_depth")?,
            params,
            &[(1, &splat_t), (3, &depth)],
            grid_1d(n, WG),
        )?;
        stream.dispatch(
            "render.splat_winner",
            pipe("splat_winner")?,
            params,
            &[(1, &splat_t), (3, &depth), (4, &winner)],
            grid_1d(n, WG),
        )?;
    }
    stream.dispatch(
        "render.shade",
        pipe("shade")?,
        params,
        &[(1, &splat_t), (2, &colour_t), (5, &image), (6, &winner)],
        grid_1d(pixels, WG),
    )?;
    stream.submit()?;
    let packed = gpu.read_u32(&image)?;
    let bytes: Vec<u8> = bytemuck::cast_slice(&packed).to_vec();
    RgbaImage::from_raw(opts.width, opts.height, bytes)
        .ok_or_else(|| Error::Device("render: image readback has the wrong size".into()))
}

pub mod cpu {
    use super::*;

    /// CPU twin of [`super::render`]: the identical image.
    pub fn render(cloud: &Cloud, camera: &Camera, opts: &RenderOptions) -> Result<RgbaImage> {
        let splats = prepare(cloud, camera, opts)?;
        render_splats(&splats, opts)
    }

    /// The winning splat index per pixel (`u32::MAX`: background): the smallest
    /// depth, ties to the smallest index, by a direct scan in index order.
    pub fn winners(splats: &Splats, opts: &RenderOptions) -> Vec<u32> {
        let (w, h) = (opts.width as i64, opts.height as i64);
        let r = opts.splat_radius as i64;
        let mut depth = vec![NONE; (w * h) as usize];
        let mut winner = vec![NONE; (w * h) as usize];
        for (i, s) in splats.splats.iter().enumerate() {
            let (cx, cy) = (s[0] as i32 as i64, s[1] as i32 as i64);
            for dy in -r..=r {
                for dx in -r..=r {
                    let (x, y) = (cx + dx, cy + dy);
                    if x < 0 || y < 0 || x >= w || y >= h || dx * dx + dy * dy > r * r {
                        continue;
                    }
                    let p = (y * w + x) as usize;
                    // Strictly nearer only: an equal depth keeps the earlier index.
                    if s[2] < depth[p] {
                        depth[p] = s[2];
                        winner[p] = i as u32;
                    }
                }
            }
        }
        winner
    }

    pub fn render_splats(splats: &Splats, opts: &RenderOptions) -> Result<RgbaImage> {
        check_options(opts)?;
        splats.validate()?;
        let winner = winners(splats, opts);
        let (w, h) = (opts.width as usize, opts.height as usize);
        let object = |p: usize| match winner[p] {
            NONE => NONE,
            k => splats.splats[k as usize][3],
        };
        let mut image =
            RgbaImage::from_pixel(opts.width, opts.height, image::Rgba(opts.background));
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                let k = winner[p];
                if k == NONE {
                    continue;
                }
                let activated = splats.splats[k as usize][3] == ACTIVATED_OBJECT;
                let differs = |q: usize| object(q) != ACTIVATED_OBJECT;
                let edge = activated
                    && ((x > 0 && differs(p - 1))
                        || (x + 1 < w && differs(p + 1))
                        || (y > 0 && differs(p - w))
                        || (y + 1 < h && differs(p + w)));
                let colour = if edge {
                    opts.outline
                } else {
                    splats.colours[k as usize].to_le_bytes()
                };
                image.put_pixel(x as u32, y as u32, image::Rgba(colour));
            }
        }
        Ok(image)
    }
}
