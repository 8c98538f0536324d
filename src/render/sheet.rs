//! Contact sheets of labelled scenes: one tile per scene (points coloured by
//! function label, activated object outlined, state poses as axis markers, an
//! optional path), tiles in a grid, and a legend strip of the function colours
//! labelled with their class ids (0 no function, 1 grasp, 2 pour, 3 pound, 4 support,
//! then any classes a vocabulary adds; the names go into the PNG's `legend` text,
//! see [`legend_text`]).

use glam::Vec3;
use image::Rgba;

use super::draw;
use super::splat::{self, Cloud, OwnedCloud, RenderOptions};
use super::{check_image_size, class_colour, Camera, RgbaImage, ViewDirection};
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::vocab::{Vocabulary, NUM_CLASSES};

/// One scene to draw.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneView {
    /// `[x, y, z, activated]`; `activated >= 0.5` marks the activated object.
    pub points: Vec<[f32; 4]>,
    /// Function class id per point (see [`crate::vocab::Function`] and [`Vocabulary`]).
    pub labels: Vec<u8>,
    /// Start, middle and goal poses `[x, y, z, qx, qy, qz, qw]`, drawn as axis markers.
    pub states: Option<[[f32; 7]; 3]>,
    /// A path (e.g. the planned trajectory), drawn as a polyline.
    pub path: Option<Vec<[f32; 3]>>,
    /// Number printed in the tile's corner (e.g. the scene index).
    pub number: Option<usize>,
}

/// Grey between tiles.
const GAP_COLOUR: [u8; 4] = [200, 200, 200, 255];
/// Colour of `SceneView::path`.
pub const PATH_COLOUR: [u8; 4] = [190, 0, 190, 255];
const TEXT_COLOUR: [u8; 4] = [40, 40, 40, 255];
const GAP: u32 = 2;
const LEGEND_HEIGHT: u32 = 16;
/// Largest tile side.
pub const MAX_TILE: u32 = 2048;

/// The point colours and object ids of a scene, validated.
fn scene_cloud(index: usize, scene: &SceneView, classes: usize) -> Result<OwnedCloud> {
    if scene.labels.len() != scene.points.len() {
        return Err(Error::Invalid(format!(
            "scene {index}: {} points but {} labels",
            scene.points.len(),
            scene.labels.len()
        )));
    }
    let mut colours = Vec::with_capacity(scene.points.len());
    for (i, &label) in scene.labels.iter().enumerate() {
        if usize::from(label) >= classes {
            return Err(Error::Invalid(format!(
                "scene {index}, point {i}: label {label} is not a function class id (0..={})",
                classes - 1
            )));
        }
        colours.push(class_colour(label));
    }
    let xyz = scene.points.iter().map(|p| [p[0], p[1], p[2]]).collect();
    let objects = scene
        .points
        .iter()
        .map(|p| u32::from(p[3] >= 0.5))
        .collect();
    Ok(OwnedCloud {
        xyz,
        colours,
        objects,
    })
}

/// Renders one scene into a `tile x tile` image with `render` (GPU or CPU splatting).
pub fn render_scene(
    index: usize,
    scene: &SceneView,
    tile: u32,
    render: &mut dyn FnMut(&Cloud, &Camera, &RenderOptions) -> Result<RgbaImage>,
) -> Result<RgbaImage> {
    render_scene_of(index, scene, tile, NUM_CLASSES, render)
}

/// [`render_scene`] with labels of `classes` classes (a vocabulary's, e.g. six with
/// an added `contain`).
pub fn render_scene_of(
    index: usize,
    scene: &SceneView,
    tile: u32,
    classes: usize,
    render: &mut dyn FnMut(&Cloud, &Camera, &RenderOptions) -> Result<RgbaImage>,
) -> Result<RgbaImage> {
    check_image_size(tile, tile)?;
    let owned = scene_cloud(index, scene, classes)?;
    let xyz = &owned.xyz;
    let camera = Camera::frame(xyz.iter().copied(), &ViewDirection::default(), tile, tile)?;
    let opts = RenderOptions::new(tile, tile, (tile / 100).clamp(1, 4));
    let mut image = render(&owned.as_cloud(), &camera, &opts)?;
    let finite: Vec<Vec3> = xyz
        .iter()
        .map(|p| Vec3::from(*p))
        .filter(|p| p.is_finite())
        .collect();
    let centroid = finite.iter().copied().sum::<Vec3>() / finite.len().max(1) as f32;
    let radius = finite
        .iter()
        .map(|p| p.distance(centroid))
        .fold(0.0f32, f32::max);
    let thickness = (tile / 128).max(1);
    if let Some(path) = &scene.path {
        draw::polyline_3d(&mut image, &camera, path, thickness, PATH_COLOUR);
    }
    if let Some(states) = &scene.states {
        let length = (0.15 * radius).max(0.02);
        for (k, pose) in states.iter().enumerate() {
            draw::axes(&mut image, &camera, pose, length, thickness)
                .map_err(|e| Error::Invalid(format!("scene {index}, state {k}: {e}")))?;
        }
    }
    if let Some(number) = scene.number {
        let scale = (tile / 96).max(1);
        draw::digits(
            &mut image,
            2 * scale as i64,
            2 * scale as i64,
            &number.to_string(),
            scale,
            TEXT_COLOUR,
        );
    }
    Ok(image)
}

/// Tiles `scenes` in rows of `columns`, each `tile_size` square, with a legend strip below.
pub fn contact_sheet_with(
    scenes: &[SceneView],
    columns: usize,
    tile_size: u32,
    render: &mut dyn FnMut(&Cloud, &Camera, &RenderOptions) -> Result<RgbaImage>,
) -> Result<RgbaImage> {
    contact_sheet_of(scenes, columns, tile_size, &Vocabulary::default(), render)
}

/// [`contact_sheet_with`] for the classes of `vocabulary` (labels and legend).
pub fn contact_sheet_of(
    scenes: &[SceneView],
    columns: usize,
    tile_size: u32,
    vocabulary: &Vocabulary,
    render: &mut dyn FnMut(&Cloud, &Camera, &RenderOptions) -> Result<RgbaImage>,
) -> Result<RgbaImage> {
    if scenes.is_empty() {
        return Err(Error::Invalid("contact sheet: no scenes".into()));
    }
    if columns == 0 || tile_size == 0 || tile_size > MAX_TILE {
        return Err(Error::Invalid(format!(
            "contact sheet: {columns} columns of {tile_size} px tiles (need >= 1 column, tiles 1..={MAX_TILE} px)"
        )));
    }
    let columns = columns.min(scenes.len());
    let rows = scenes.len().div_ceil(columns);
    let width = columns as u64 * (tile_size + GAP) as u64 + GAP as u64;
    let height = rows as u64 * (tile_size + GAP) as u64 + GAP as u64 + LEGEND_HEIGHT as u64;
    if width > super::MAX_IMAGE_SIDE as u64 || height > super::MAX_IMAGE_SIDE as u64 {
        return Err(Error::Invalid(format!(
            "contact sheet: {width} x {height} px exceeds {} px per side; use fewer scenes or smaller tiles",
            super::MAX_IMAGE_SIDE
        )));
    }
    let mut sheet = RgbaImage::from_pixel(width as u32, height as u32, Rgba(GAP_COLOUR));
    for (k, scene) in scenes.iter().enumerate() {
        let tile = render_scene_of(k, scene, tile_size, vocabulary.classes(), render)?;
        let x = GAP + (k % columns) as u32 * (tile_size + GAP);
        let y = GAP + (k / columns) as u32 * (tile_size + GAP);
        image::imageops::replace(&mut sheet, &tile, x as i64, y as i64);
    }
    draw_legend(
        &mut sheet,
        height as u32 - LEGEND_HEIGHT,
        vocabulary.classes(),
    );
    Ok(sheet)
}

/// The legend's names for the PNG's `legend` text: `0 no_function, 1 grasp, ...`.
pub fn legend_text(vocabulary: &Vocabulary) -> String {
    vocabulary
        .functions
        .iter()
        .enumerate()
        .map(|(id, name)| format!("{id} {name}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Swatches of the class colours, each followed by its class id.
fn draw_legend(sheet: &mut RgbaImage, top: u32, classes: usize) {
    let y = top as i64 + 3;
    let classes = classes.min(256);
    // The paper's five keep their places; more classes squeeze into the sheet's width.
    let step = if classes <= NUM_CLASSES {
        28
    } else {
        ((sheet.width() as i64 - 4) / classes as i64).clamp(12, 28)
    };
    for id in 0..classes {
        let x = 4 + id as i64 * step;
        let [r, g, b] = class_colour(id as u8);
        draw::stamp(sheet, x, y, 10, [r, g, b, 255]);
        draw::digits(sheet, x + 13, y, &id.to_string(), 2, TEXT_COLOUR);
    }
}

/// One scene as a `size x size` image on the GPU (e.g. the inference result
/// with its planned path), without the sheet's gaps and legend.
pub fn scene_image(gpu: &Gpu, scene: &SceneView, size: u32) -> Result<RgbaImage> {
    render_scene(0, scene, size, &mut |c, cam, o| {
        splat::render(gpu, c, cam, o)
    })
}

/// A contact sheet rendered on the GPU.
pub fn contact_sheet(
    gpu: &Gpu,
    scenes: &[SceneView],
    columns: usize,
    tile_size: u32,
) -> Result<RgbaImage> {
    contact_sheet_named(gpu, scenes, columns, tile_size, &Vocabulary::default())
}

/// A contact sheet of `vocabulary`'s classes rendered on the GPU.
pub fn contact_sheet_named(
    gpu: &Gpu,
    scenes: &[SceneView],
    columns: usize,
    tile_size: u32,
    vocabulary: &Vocabulary,
) -> Result<RgbaImage> {
    contact_sheet_of(scenes, columns, tile_size, vocabulary, &mut |c, cam, o| {
        splat::render(gpu, c, cam, o)
    })
}

pub mod cpu {
    use super::*;

    /// CPU twin of [`super::scene_image`].
    pub fn scene_image(scene: &SceneView, size: u32) -> Result<RgbaImage> {
        render_scene(0, scene, size, &mut splat::cpu::render)
    }

    /// CPU twin of [`super::contact_sheet`].
    pub fn contact_sheet(
        scenes: &[SceneView],
        columns: usize,
        tile_size: u32,
    ) -> Result<RgbaImage> {
        contact_sheet_with(scenes, columns, tile_size, &mut splat::cpu::render)
    }

    /// CPU twin of [`super::contact_sheet_named`].
    pub fn contact_sheet_named(
        scenes: &[SceneView],
        columns: usize,
        tile_size: u32,
        vocabulary: &Vocabulary,
    ) -> Result<RgbaImage> {
        contact_sheet_of(
            scenes,
            columns,
            tile_size,
            vocabulary,
            &mut splat::cpu::render,
        )
    }
}
