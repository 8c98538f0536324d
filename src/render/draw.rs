//! Host-side overlays on a rendered image: 3D segments, polylines and pose axis
//! markers (projected with the render camera, clipped at the near plane and the
//! image, drawn on top of the points without a depth test so they stay visible),
//! 2D lines and tiny 3x5 bitmap digits.

use glam::{Quat, Vec3};
use image::Rgba;

use super::{Camera, RgbaImage};
use crate::error::{Error, Result};

pub const AXIS_X: [u8; 4] = [230, 30, 30, 255];
pub const AXIS_Y: [u8; 4] = [30, 190, 30, 255];
pub const AXIS_Z: [u8; 4] = [30, 60, 240, 255];

/// Sets the `thickness x thickness` block whose top-left corner is `(x, y)`, clipped to the image.
pub fn stamp(image: &mut RgbaImage, x: i64, y: i64, thickness: u32, colour: [u8; 4]) {
    let t = thickness.max(1) as i64;
    let (w, h) = (image.width() as i64, image.height() as i64);
    for yy in y.max(0)..(y + t).min(h) {
        for xx in x.max(0)..(x + t).min(w) {
            image.put_pixel(xx as u32, yy as u32, Rgba(colour));
        }
    }
}

/// Liang-Barsky clip of the segment a-b to `[lo, hi]` on both axes; `None` if outside.
fn clip_2d(
    a: (f64, f64),
    b: (f64, f64),
    lo: f64,
    hi: (f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - lo),
        (dx, hi.0 - a.0),
        (-dy, a.1 - lo),
        (dy, hi.1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return None;
            }
        }
    }
    Some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
    ))
}

/// A line between continuous pixel coordinates: one stamp per pixel step
/// (DDA), each stamp centred on the line. Clipping runs in f64, so ends far
/// outside the image (up to ~1e9 px) still give the right visible part;
/// non-finite ends draw nothing.
pub fn line_2d(
    image: &mut RgbaImage,
    a: (f32, f32),
    b: (f32, f32),
    thickness: u32,
    colour: [u8; 4],
) {
    if !(a.0.is_finite() && a.1.is_finite() && b.0.is_finite() && b.1.is_finite()) {
        return;
    }
    let margin = thickness as f64 + 1.0;
    let hi = (
        image.width() as f64 + margin,
        image.height() as f64 + margin,
    );
    let (a, b) = ((a.0 as f64, a.1 as f64), (b.0 as f64, b.1 as f64));
    let Some((a, b)) = clip_2d(a, b, -margin, hi) else {
        return;
    };
    let steps = (b.0 - a.0)
        .abs()
        .max((b.1 - a.1).abs())
        .ceil()
        .clamp(1.0, 1e5) as usize;
    let half = (thickness.max(1) as f64 - 1.0) * 0.5;
    // Multiply before dividing and floor with a small bias, so a line between
    // integer coordinates hits every integer in between exactly (no gaps).
    const BIAS: f64 = 1e-6;
    let n = steps as f64;
    for s in 0..=steps {
        let x = a.0 + (s as f64 * (b.0 - a.0)) / n - half;
        let y = a.1 + (s as f64 * (b.1 - a.1)) / n - half;
        stamp(
            image,
            (x + BIAS).floor() as i64,
            (y + BIAS).floor() as i64,
            thickness,
            colour,
        );
    }
}

/// A world-space segment, clipped at the camera's near plane.
pub fn segment_3d(
    image: &mut RgbaImage,
    camera: &Camera,
    a: Vec3,
    b: Vec3,
    thickness: u32,
    colour: [u8; 4],
) {
    let (mut ca, mut cb) = (camera.to_camera(a), camera.to_camera(b));
    if !ca.is_finite() || !cb.is_finite() {
        return;
    }
    let near = camera.near;
    if ca.z <= near && cb.z <= near {
        return;
    }
    // Move the end behind the near plane onto it.
    if ca.z <= near {
        ca = cb + (ca - cb) * ((cb.z - near) / (cb.z - ca.z));
    } else if cb.z <= near {
        cb = ca + (cb - ca) * ((ca.z - near) / (ca.z - cb.z));
    }
    line_2d(
        image,
        camera.project_camera(ca),
        camera.project_camera(cb),
        thickness,
        colour,
    );
}

/// A world-space polyline; non-finite vertices break it.
pub fn polyline_3d(
    image: &mut RgbaImage,
    camera: &Camera,
    points: &[[f32; 3]],
    thickness: u32,
    colour: [u8; 4],
) {
    for pair in points.windows(2) {
        segment_3d(
            image,
            camera,
            pair[0].into(),
            pair[1].into(),
            thickness,
            colour,
        );
    }
}

/// The unit rotation of a pose `[x, y, z, qx, qy, qz, qw]`; `Err` for a
/// non-finite pose or a quaternion of (near) zero length.
pub fn pose_rotation(pose: &[f32; 7]) -> Result<(Vec3, Quat)> {
    let q = Quat::from_xyzw(pose[3], pose[4], pose[5], pose[6]);
    let len = q.length();
    if !pose.iter().all(|v| v.is_finite()) || len < 1e-6 {
        return Err(Error::Invalid(format!(
            "pose {pose:?}: needs finite values and a non-zero quaternion (x, y, z, qx, qy, qz, qw)"
        )));
    }
    Ok((Vec3::new(pose[0], pose[1], pose[2]), q / len))
}

/// Axis marker of a pose `[x, y, z, qx, qy, qz, qw]`: its x, y and z axes as
/// red, green and blue segments of `length` metres from the position.
pub fn axes(
    image: &mut RgbaImage,
    camera: &Camera,
    pose: &[f32; 7],
    length: f32,
    thickness: u32,
) -> Result<()> {
    let (origin, rotation) = pose_rotation(pose)?;
    for (axis, colour) in [(Vec3::X, AXIS_X), (Vec3::Y, AXIS_Y), (Vec3::Z, AXIS_Z)] {
        segment_3d(
            image,
            camera,
            origin,
            origin + rotation * axis * length,
            thickness,
            colour,
        );
    }
    Ok(())
}

/// 3x5 glyphs, one row of three bits per entry, top row first (bit 2 = left column).
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        '+' => [0b000, 0b010, 0b111, 0b010, 0b000],
        'e' => [0b111, 0b101, 0b111, 0b100, 0b111],
        ' ' => [0; 5],
        _ => return None,
    })
}

/// Width in pixels of `text` drawn by [`digits`] at `scale`.
pub fn text_width(text: &str, scale: u32) -> u32 {
    (text.chars().count() as u32 * 4).saturating_sub(1) * scale
}

/// Draws `text` (digits, `.`, `-`, `+`, `e`, space; anything else as a blank)
/// with its top-left corner at `(x, y)`, each font pixel `scale x scale`.
pub fn digits(image: &mut RgbaImage, x: i64, y: i64, text: &str, scale: u32, colour: [u8; 4]) {
    let s = scale.max(1) as i64;
    for (k, c) in text.chars().enumerate() {
        let Some(rows) = glyph(c) else { continue };
        let gx = x + k as i64 * 4 * s;
        for (row, bits) in rows.iter().enumerate() {
            for col in 0..3 {
                if bits & (0b100 >> col) != 0 {
                    stamp(image, gx + col * s, y + row as i64 * s, scale, colour);
                }
            }
        }
    }
}
