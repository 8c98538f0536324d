//! Offscreen rendering: GPU point splatting with a CPU twin (`splat`), host-side
//! overlays (axis markers, polylines, tiny digits: `draw`), contact sheets of
//! labelled scenes (`sheet`), training-curve plots (`plot`), and atomic PNG writes.
//!
//! Conventions: cameras are OpenCV pinhole cameras (x right, y down, z forward),
//! pixel `(x, y)` covers `[x, x + 1) x [y, y + 1)`, images are RGBA8, row-major, top row first.

pub mod draw;
pub mod plot;
pub mod sheet;
pub mod splat;

use std::path::Path;

use glam::{Mat3, Vec3};
pub use image::RgbaImage;

use crate::error::{Error, Result};
use crate::vocab::Function;

pub use sheet::{contact_sheet, contact_sheet_named, legend_text, scene_image, SceneView};
pub use splat::{render, Cloud, RenderOptions};

/// Largest image side we render (keeps `width * height` and pixel indices far inside u32).
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// A pinhole camera: intrinsics in pixels and the world-to-camera rigid transform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// World-to-camera rotation (rows are the camera axes in world coordinates).
    pub rotation: Mat3,
    /// World-to-camera translation: `p_cam = rotation * p_world + translation`.
    pub translation: Vec3,
    /// Points at depth `<= near` (metres) are not drawn.
    pub near: f32,
}

impl Camera {
    /// A camera at `eye` looking at `target`, `up` pointing up in the image, with
    /// vertical field of view `fov_y_deg` for a `width x height` image.
    pub fn look_at(
        eye: Vec3,
        target: Vec3,
        up: Vec3,
        fov_y_deg: f32,
        width: u32,
        height: u32,
    ) -> Result<Camera> {
        check_image_size(width, height)?;
        let forward = (target - eye).normalize_or_zero();
        if !eye.is_finite() || !target.is_finite() || forward == Vec3::ZERO {
            return Err(Error::Invalid(format!(
                "camera: eye {eye} and target {target} must be finite and distinct"
            )));
        }
        if !(1.0..=170.0).contains(&fov_y_deg) {
            return Err(Error::Invalid(format!(
                "camera: vertical field of view {fov_y_deg} deg is outside 1..=170"
            )));
        }
        let right = forward.cross(up).normalize_or_zero();
        if right == Vec3::ZERO || !right.is_finite() {
            return Err(Error::Invalid(format!(
                "camera: up {up} is parallel to the viewing direction {forward}"
            )));
        }
        // OpenCV: y points down in the image.
        let down = forward.cross(right);
        let rotation = Mat3::from_cols(right, down, forward).transpose();
        let fy = 0.5 * height as f32 / (0.5 * fov_y_deg.to_radians()).tan();
        Ok(Camera {
            fx: fy,
            fy,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            rotation,
            translation: -(rotation * eye),
            near: 1e-4,
        })
    }

    /// Frames `points` for a `width x height` image: looks at their centroid from
    /// `elevation_deg` above the horizontal plane (the plane normal to `up`) and
    /// `azimuth_deg` around `up` (0: looking along `forward`), at the distance where
    /// the bounding sphere about the centroid fits the narrower field of view.
    /// Non-finite points are ignored; with no finite point the camera looks at the origin.
    pub fn frame(
        points: impl IntoIterator<Item = [f32; 3]>,
        view: &ViewDirection,
        width: u32,
        height: u32,
    ) -> Result<Camera> {
        check_image_size(width, height)?;
        let finite: Vec<Vec3> = points
            .into_iter()
            .map(Vec3::from)
            .filter(|p| p.is_finite())
            .collect();
        let centroid = if finite.is_empty() {
            glam::DVec3::ZERO
        } else {
            finite.iter().map(|p| p.as_dvec3()).sum::<glam::DVec3>() / finite.len() as f64
        }
        .as_vec3();
        let radius = finite
            .iter()
            .map(|p| p.distance(centroid))
            .fold(0.0f32, f32::max)
            .max(1e-3);
        let up = view.up.normalize_or_zero();
        let forward = (view.forward - up * view.forward.dot(up)).normalize_or_zero();
        if up == Vec3::ZERO || forward == Vec3::ZERO {
            return Err(Error::Invalid(format!(
                "camera framing: up {} and forward {} must be non-zero and not parallel",
                view.up, view.forward
            )));
        }
        let right = forward.cross(up);
        let (el, az) = (
            view.elevation_deg.to_radians(),
            view.azimuth_deg.to_radians(),
        );
        let horizontal = forward * az.cos() + right * az.sin();
        let direction = horizontal * el.cos() - up * el.sin();
        const FOV_Y_DEG: f32 = 40.0;
        let half_y = (0.5 * FOV_Y_DEG).to_radians();
        let half_x = (half_y.tan() * width as f32 / height as f32).atan();
        let half = half_x.min(half_y);
        // 5% margin so splat discs at the sphere's rim stay inside.
        let distance = 1.05 * radius / half.sin();
        // Looking straight down the up axis: use `forward` as the image up instead.
        let image_up = if direction.cross(up).length() < 1e-4 {
            forward
        } else {
            up
        };
        let mut camera = Camera::look_at(
            centroid - direction * distance,
            centroid,
            image_up,
            FOV_Y_DEG,
            width,
            height,
        )?;
        camera.near = (distance - 2.0 * radius).max(distance * 1e-3);
        Ok(camera)
    }

    /// World point to camera coordinates.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// Camera coordinates to continuous pixel coordinates (no near check).
    pub fn project_camera(&self, c: Vec3) -> (f32, f32) {
        (self.fx * c.x / c.z + self.cx, self.fy * c.y / c.z + self.cy)
    }

    /// World point to `(u, v, depth)`; `None` at or behind the near plane or non-finite.
    pub fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        let c = self.to_camera(p);
        if !c.is_finite() || c.z <= self.near {
            return None;
        }
        let (u, v) = self.project_camera(c);
        (u.is_finite() && v.is_finite()).then_some((u, v, c.z))
    }

    pub(crate) fn validate(&self) -> Result<()> {
        let scalars = [self.fx, self.fy, self.cx, self.cy, self.near];
        if scalars.iter().any(|v| !v.is_finite())
            || !self.rotation.is_finite()
            || !self.translation.is_finite()
            || self.fx <= 0.0
            || self.fy <= 0.0
            || self.near <= 0.0
        {
            return Err(Error::Invalid(format!(
                "camera: intrinsics fx {} fy {} cx {} cy {}, near {} and the pose must be finite, focal lengths and near positive",
                self.fx, self.fy, self.cx, self.cy, self.near
            )));
        }
        Ok(())
    }
}

/// A viewing direction for `Camera::frame`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewDirection {
    /// World "up" (for the mechknow camera frame, OpenCV: `-y`).
    pub up: Vec3,
    /// Horizontal direction the camera faces at azimuth 0 (projected onto the plane normal to `up`).
    pub forward: Vec3,
    pub elevation_deg: f32,
    pub azimuth_deg: f32,
}

impl Default for ViewDirection {
    /// 45 deg above the scene, facing the scene the way the head camera does
    /// (data are in the head camera's OpenCV frame: up is `-y`, forward `+z`).
    fn default() -> Self {
        ViewDirection {
            up: Vec3::NEG_Y,
            forward: Vec3::Z,
            elevation_deg: 45.0,
            azimuth_deg: 0.0,
        }
    }
}

/// `Err` unless `1..=MAX_IMAGE_SIDE` on both sides.
pub fn check_image_size(width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 || width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(Error::Invalid(format!(
            "image size {width} x {height}: both sides must be in 1..={MAX_IMAGE_SIDE}"
        )));
    }
    Ok(())
}

/// Point colour of a function class: no function grey, grasp green, pour blue,
/// pound red, support orange.
pub fn function_colour(function: Function) -> [u8; 3] {
    match function {
        Function::NoFunction => [150, 150, 150],
        Function::Grasp => [40, 170, 60],
        Function::Pour => [40, 100, 230],
        Function::Pound => [220, 40, 40],
        Function::Support => [245, 150, 20],
    }
}

/// Point colour of class `id` of a vocabulary: the built-in functions' colours for
/// ids 0..=4, then yellow (the paper's "contain", Fig. 9), purple, teal, brown and
/// pink for added classes, repeating.
pub fn class_colour(id: u8) -> [u8; 3] {
    const ADDED: [[u8; 3]; 5] = [
        [235, 205, 30],
        [150, 60, 200],
        [20, 175, 175],
        [125, 80, 40],
        [240, 120, 185],
    ];
    match Function::from_class_id(id) {
        Some(f) => function_colour(f),
        None => ADDED[(usize::from(id) - crate::vocab::NUM_CLASSES) % ADDED.len()],
    }
}

/// Default background and outline colours.
pub const BACKGROUND: [u8; 4] = [255, 255, 255, 255];
pub const OUTLINE: [u8; 4] = [25, 25, 25, 255];

/// Writes `image` as PNG to `path` atomically: a temporary file in the same
/// directory, flushed and synced, then renamed over `path`.
pub fn save_png_atomic(image: &RgbaImage, path: &Path) -> Result<()> {
    crate::io::atomic::write_bytes(path, &encode_png(image, path)?)
}

/// `image` encoded as PNG bytes; `path` names the file in errors.
fn encode_png(image: &RgbaImage, path: &Path) -> Result<Vec<u8>> {
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        image.as_raw(),
        image.width(),
        image.height(),
        image::ExtendedColorType::Rgba8,
    )
    .map_err(|e| Error::Invalid(format!("{}: PNG encoding failed: {e}", path.display())))?;
    Ok(png)
}

/// [`save_png_atomic`] with `tEXt` chunks (keyword, Latin-1 text), e.g. the legend's
/// class names, which image viewers and `png_text` read back.
pub fn save_png_with_text(image: &RgbaImage, path: &Path, text: &[(&str, String)]) -> Result<()> {
    let mut png = encode_png(image, path)?;
    // Signature (8 bytes) and IHDR (4 + 4 + 13 + 4): text chunks go right after it.
    let at = 8 + 25;
    let mut chunks = Vec::new();
    for (key, value) in text {
        let mut data = key.as_bytes().to_vec();
        data.push(0);
        data.extend(value.chars().map(|c| u8::try_from(c).unwrap_or(b'?')));
        chunks.extend((data.len() as u32).to_be_bytes());
        let start = chunks.len();
        chunks.extend(b"tEXt");
        chunks.extend(&data);
        let crc = crc32(&chunks[start..]);
        chunks.extend(crc.to_be_bytes());
    }
    png.splice(at..at, chunks);
    crate::io::atomic::write_bytes(path, &png)
}

/// The `tEXt` chunks of a PNG file's bytes, in order (empty when there are none or
/// the bytes are not a PNG).
pub fn png_text(bytes: &[u8]) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut at = 8;
    while let Some(head) = bytes.get(at..at + 8) {
        let len = u32::from_be_bytes([head[0], head[1], head[2], head[3]]) as usize;
        let Some(data) = bytes.get(at + 8..at + 8 + len) else {
            break;
        };
        if &head[4..8] == b"tEXt" {
            if let Some(nul) = data.iter().position(|&b| b == 0) {
                let latin1 = |b: &[u8]| b.iter().map(|&c| char::from(c)).collect::<String>();
                out.push((latin1(&data[..nul]), latin1(&data[nul + 1..])));
            }
        }
        at += 12 + len;
    }
    out
}

/// CRC-32 (ISO 3309, as PNG chunks use it), bit by bit: the chunks are short.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}
