//! Scene inputs for inference: segmented objects as point clouds in
//! the head camera's optical frame ([`CAMERA_FRAME`]: x right, y down, z forward, metres).
//!
//! Three sources:
//! - [`objects_from_clouds`]: one PLY/PCD file per segmented object;
//! - [`objects_from_instance_cloud`]: one cloud whose integer label property
//!   (`label`, `instance`, `part` or `class`, first present) holds instance ids; one
//!   object per positive id, in ascending id order. Label 0 and negative labels are
//!   background (table, unsegmented points) and are dropped;
//! - [`objects_from_rgbd`]: a 16-bit depth PNG in millimetres plus one mask PNG per
//!   object, unprojected with pinhole intrinsics (default: the HSR head camera).
//!
//! Points are taken as given: no transform is applied (a cloud file is assumed to be in
//! the camera frame already). Non-finite points are dropped and counted
//! ([`InputReport::dropped_points`]). Every object must keep at least
//! [`MIN_OBJECT_POINTS`] points, else the load fails naming the object and its count;
//! in an instance cloud, where stray fragments of a segmentation are common, such an
//! instance is skipped instead ([`InputReport::skipped_objects`]) as long as one
//! object remains.

use std::path::{Path, PathBuf};

use super::CAMERA_FRAME;
use crate::data::views::Intrinsics;
use crate::io::cloud::{read_cloud, PointCloud};
use crate::{Error, Result};

/// Fewest points an object may have: below this a centroid and a function part are
/// meaningless (a single point, a stray mask fragment).
pub const MIN_OBJECT_POINTS: usize = 10;

/// One segmented object.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectCloud {
    /// File name, `file:instance N`, or mask file name.
    pub name: String,
    /// Points in [`SceneObjects::frame`], metres, all finite.
    pub points: Vec<[f32; 3]>,
}

/// What loading a scene left out, for the caller to report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct InputReport {
    /// Points dropped because a coordinate was NaN or infinite (all objects).
    pub dropped_points: usize,
    /// Instances of an instance cloud skipped for having fewer than
    /// [`MIN_OBJECT_POINTS`] points, with their counts.
    pub skipped_objects: Vec<String>,
}

/// The objects of one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObjects {
    pub objects: Vec<ObjectCloud>,
    /// Frame of every point: [`CAMERA_FRAME`] as loaded.
    pub frame: &'static str,
}

/// Pinhole parameters overriding the default camera (`fx,fy,cx,cy`, pixels); the image
/// size is taken from the depth image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl std::str::FromStr for Pinhole {
    type Err = Error;
    /// Parses `fx,fy,cx,cy` (e.g. the real Xtion: `537.44,537.33,320.74,236.62`).
    fn from_str(s: &str) -> Result<Pinhole> {
        let bad = |why: String| {
            Error::Invalid(format!(
                "intrinsics {s:?}: {why}; expected fx,fy,cx,cy in pixels"
            ))
        };
        let [fx, fy, cx, cy] = comma_values(s).map_err(bad)?;
        let p = Pinhole { fx, fy, cx, cy };
        p.validate().map_err(bad)?;
        Ok(p)
    }
}

/// The `N` comma-separated numbers of a command-line value, or why not
/// ("not a number", "{count} values") for the caller's message.
pub fn comma_values<const N: usize>(text: &str) -> std::result::Result<[f32; N], String> {
    let v: Vec<f32> = text
        .split(',')
        .map(|t| t.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| "not a number".to_string())?;
    v.try_into()
        .map_err(|v: Vec<f32>| format!("{} values", v.len()))
}

impl Pinhole {
    fn validate(&self) -> std::result::Result<(), String> {
        if !(self.fx.is_finite() && self.fy.is_finite() && self.fx > 0.0 && self.fy > 0.0) {
            return Err(format!(
                "fx = {}, fy = {} must be finite and > 0",
                self.fx, self.fy
            ));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err(format!("cx = {}, cy = {} must be finite", self.cx, self.cy));
        }
        Ok(())
    }
}

/// Where a scene comes from (the `infer` CLI's input options).
#[derive(Debug, Clone, PartialEq)]
pub enum SceneInput {
    /// `--cloud a.ply --cloud b.pcd`.
    Clouds(Vec<PathBuf>),
    /// One cloud with an instance label property.
    InstanceCloud(PathBuf),
    /// `--depth D.png --mask M.png... [--intrinsics fx,fy,cx,cy]`.
    Rgbd {
        depth: PathBuf,
        masks: Vec<PathBuf>,
        intrinsics: Option<Pinhole>,
    },
}

/// Loads a scene from any [`SceneInput`].
pub fn load_scene(input: &SceneInput) -> Result<SceneObjects> {
    load_scene_with_report(input).map(|(objects, _)| objects)
}

/// [`load_scene`], with what was dropped or skipped.
pub fn load_scene_with_report(input: &SceneInput) -> Result<(SceneObjects, InputReport)> {
    let mut report = InputReport::default();
    let objects = match input {
        SceneInput::Clouds(paths) => clouds(paths, &mut report)?,
        SceneInput::InstanceCloud(path) => instance_cloud(path, &mut report)?,
        SceneInput::Rgbd {
            depth,
            masks,
            intrinsics,
        } => objects_from_rgbd(depth, masks, *intrinsics)?,
    };
    Ok((objects, report))
}

fn check_count(name: &str, points: &[[f32; 3]]) -> Result<()> {
    if points.len() < MIN_OBJECT_POINTS {
        return Err(Error::Invalid(format!(
            "object '{name}' has {} finite point{}; at least {MIN_OBJECT_POINTS} are needed",
            points.len(),
            if points.len() == 1 { "" } else { "s" }
        )));
    }
    Ok(())
}

/// Errors for a cloud file that holds no usable point at all.
fn check_not_empty(path: &Path, cloud: &PointCloud) -> Result<()> {
    if cloud.is_empty() {
        return Err(Error::Invalid(if cloud.skipped_non_finite > 0 {
            format!(
                "{}: all {} points have non-finite (NaN/inf) coordinates",
                path.display(),
                cloud.skipped_non_finite
            )
        } else {
            format!("{}: the cloud has no points", path.display())
        }));
    }
    Ok(())
}

fn display_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

/// One object per file, named by file name (by the path as given when two files share
/// a name), in the order given.
pub fn objects_from_clouds(paths: &[PathBuf]) -> Result<SceneObjects> {
    clouds(paths, &mut InputReport::default())
}

fn clouds(paths: &[PathBuf], report: &mut InputReport) -> Result<SceneObjects> {
    if paths.is_empty() {
        return Err(Error::Invalid("no object cloud given".into()));
    }
    let names: Vec<String> = paths.iter().map(|p| display_name(p)).collect();
    let mut objects = Vec::with_capacity(paths.len());
    for (k, path) in paths.iter().enumerate() {
        let cloud = read_cloud(path)?;
        check_not_empty(path, &cloud)?;
        report.dropped_points += cloud.skipped_non_finite;
        let name = if names.iter().filter(|n| **n == names[k]).count() > 1 {
            path.display().to_string()
        } else {
            names[k].clone()
        };
        check_count(&name, &cloud.xyz)?;
        objects.push(ObjectCloud {
            name,
            points: cloud.xyz,
        });
    }
    Ok(SceneObjects {
        objects,
        frame: CAMERA_FRAME,
    })
}

/// Splits a cloud by its label property (module docs: ids <= 0 are background).
pub fn objects_from_instance_cloud(path: &Path) -> Result<SceneObjects> {
    instance_cloud(path, &mut InputReport::default())
}

fn instance_cloud(path: &Path, report: &mut InputReport) -> Result<SceneObjects> {
    let cloud = read_cloud(path)?;
    check_not_empty(path, &cloud)?;
    report.dropped_points += cloud.skipped_non_finite;
    let labels = cloud.label.as_ref().ok_or_else(|| {
        Error::Invalid(format!(
            "{}: no instance label property (one of label, instance, part, class)",
            path.display()
        ))
    })?;
    let mut by_id: std::collections::BTreeMap<i64, Vec<[f32; 3]>> = Default::default();
    for (p, &l) in cloud.xyz.iter().zip(labels) {
        if l > 0 {
            by_id.entry(l).or_default().push(*p);
        }
    }
    if by_id.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: every point has {} <= 0 (background); no object to split",
            path.display(),
            cloud.label_name.as_deref().unwrap_or("label")
        )));
    }
    let stem = display_name(path);
    let mut objects = Vec::with_capacity(by_id.len());
    let mut small = Vec::new();
    for (id, points) in by_id {
        let name = format!("{stem}:instance {id}");
        if points.len() < MIN_OBJECT_POINTS {
            small.push((name, points));
        } else {
            objects.push(ObjectCloud { name, points });
        }
    }
    if objects.is_empty() {
        // Nothing usable: the error names the first fragment.
        let (name, points) = &small[0];
        check_count(name, points)?;
    }
    report
        .skipped_objects
        .extend(small.iter().map(|(name, points)| {
            format!(
                "{name} ({} point{}, fewer than {MIN_OBJECT_POINTS})",
                points.len(),
                if points.len() == 1 { "" } else { "s" }
            )
        }));
    Ok(SceneObjects {
        objects,
        frame: CAMERA_FRAME,
    })
}

fn open_image(path: &Path) -> Result<image::DynamicImage> {
    let reader = image::ImageReader::open(path)
        .map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?
        .with_guessed_format()
        .map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
    reader.decode().map_err(|e| match e {
        image::ImageError::IoError(source) => Error::Io {
            path: path.to_path_buf(),
            source,
        },
        other => Error::Invalid(format!("{}: cannot decode image: {other}", path.display())),
    })
}

/// A depth image in millimetres (0 = no measurement).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    /// Row-major, `width * height` values.
    pub millimetres: Vec<u16>,
}

/// Reads a 16-bit single-channel PNG; any other pixel format is an error.
pub fn read_depth_png(path: &Path) -> Result<DepthImage> {
    match open_image(path)? {
        image::DynamicImage::ImageLuma16(img) => Ok(DepthImage {
            width: img.width(),
            height: img.height(),
            millimetres: img.into_raw(),
        }),
        other => Err(Error::Invalid(format!(
            "{}: depth must be a 16-bit single-channel (Luma16) PNG in millimetres, found {:?}{}",
            path.display(),
            other.color(),
            if other.color() == image::ColorType::L8 {
                " (8-bit depth loses range; save the raw 16-bit depth)"
            } else {
                ""
            }
        ))),
    }
}

/// A boolean mask: nonzero in any colour channel (alpha ignored) = object.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub inside: Vec<bool>,
}

/// Reads an 8- or 16-bit mask PNG (grey, grey+alpha, RGB or RGBA).
pub fn read_mask_png(path: &Path) -> Result<Mask> {
    use image::DynamicImage as D;
    fn any<P: image::Pixel>(
        img: &image::ImageBuffer<P, Vec<P::Subpixel>>,
        colour: usize,
    ) -> Vec<bool>
    where
        P::Subpixel: PartialEq + Default,
    {
        img.pixels()
            .map(|p| {
                p.channels()[..colour]
                    .iter()
                    .any(|c| *c != P::Subpixel::default())
            })
            .collect()
    }
    let img = open_image(path)?;
    let (width, height) = (img.width(), img.height());
    let inside = match &img {
        D::ImageLuma8(i) => any(i, 1),
        D::ImageLumaA8(i) => any(i, 1),
        D::ImageRgb8(i) => any(i, 3),
        D::ImageRgba8(i) => any(i, 3),
        D::ImageLuma16(i) => any(i, 1),
        D::ImageLumaA16(i) => any(i, 1),
        D::ImageRgb16(i) => any(i, 3),
        D::ImageRgba16(i) => any(i, 3),
        other => {
            return Err(Error::Invalid(format!(
                "{}: a mask must be an 8- or 16-bit integer PNG, found {:?}",
                path.display(),
                other.color()
            )))
        }
    };
    Ok(Mask {
        width,
        height,
        inside,
    })
}

/// Camera-frame points (OpenCV: x right, y down, z forward) of the masked pixels with
/// nonzero depth: pixel (u, v) at column u, row v (pixel centres at integer
/// coordinates, as in OpenCV), z = depth / 1000, x = (u - cx) z / fx, y = (v - cy) z / fy.
/// `depth.millimetres` and `mask` must both have `width * height` entries.
pub fn unproject(depth: &DepthImage, mask: &[bool], pinhole: &Pinhole) -> Vec<[f32; 3]> {
    let w = depth.width as usize;
    let mut out = Vec::new();
    for (i, (&d, &m)) in depth.millimetres.iter().zip(mask).enumerate() {
        if !m || d == 0 {
            continue;
        }
        let (u, v) = ((i % w) as f32, (i / w) as f32);
        let z = f32::from(d) / 1000.0;
        out.push([
            (u - pinhole.cx) * z / pinhole.fx,
            (v - pinhole.cy) * z / pinhole.fy,
            z,
        ]);
    }
    out
}

/// One object per mask, named by the mask's file name. Without `intrinsics` the HSR
/// head camera ([`Intrinsics::default`]) is used and the depth image must be its size.
pub fn objects_from_rgbd(
    depth_path: &Path,
    masks: &[PathBuf],
    intrinsics: Option<Pinhole>,
) -> Result<SceneObjects> {
    if masks.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no object mask given",
            depth_path.display()
        )));
    }
    let depth = read_depth_png(depth_path)?;
    let pinhole = match intrinsics {
        Some(p) => {
            p.validate()
                .map_err(|e| Error::Invalid(format!("intrinsics: {e}")))?;
            p
        }
        None => {
            let d = Intrinsics::default();
            if (d.width, d.height) != (depth.width, depth.height) {
                return Err(Error::Invalid(format!(
                    "{}: depth is {}x{} but the default HSR camera is {}x{}; pass intrinsics fx,fy,cx,cy for this image",
                    depth_path.display(),
                    depth.width,
                    depth.height,
                    d.width,
                    d.height
                )));
            }
            Pinhole {
                fx: d.fx,
                fy: d.fy,
                cx: d.cx,
                cy: d.cy,
            }
        }
    };
    let mut objects = Vec::with_capacity(masks.len());
    for mask_path in masks {
        let mask = read_mask_png(mask_path)?;
        if (mask.width, mask.height) != (depth.width, depth.height) {
            return Err(Error::Invalid(format!(
                "{}: mask is {}x{} but depth {} is {}x{}",
                mask_path.display(),
                mask.width,
                mask.height,
                depth_path.display(),
                depth.width,
                depth.height
            )));
        }
        let selected = mask.inside.iter().filter(|&&m| m).count();
        if selected == 0 {
            return Err(Error::Invalid(format!(
                "{}: the mask selects no pixel",
                mask_path.display()
            )));
        }
        let points = unproject(&depth, &mask.inside, &pinhole);
        if points.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: none of the mask's {selected} pixels has a valid (nonzero) depth in {}",
                mask_path.display(),
                depth_path.display()
            )));
        }
        let name = display_name(mask_path);
        check_count(&name, &points)?;
        objects.push(ObjectCloud { name, points });
    }
    Ok(SceneObjects {
        objects,
        frame: CAMERA_FRAME,
    })
}
