//! `mechknow export-scene`: the objects of one dataset scene as per-object PLY
//! clouds in the head camera frame, ready for `mechknow infer --cloud ...`.
//!
//! Scenes live in a gravity-aligned frame; the export treats it as
//! `base_footprint` and moves the points into `head_rgbd_sensor_link` with the
//! given camera pose (default: the HSR neutral head), so that `mechknow infer`
//! with the same camera pose sees exactly the training geometry.

use std::path::{Path, PathBuf};

use glam::Vec3;
use serde::Serialize;

use crate::data::shard::{load_split, SceneSet, Split};
use crate::infer::Pose;
use crate::io::ply::{write_ply_file, Format, PointCloud};
use crate::{Error, Result};

#[derive(Clone, Debug, Serialize)]
pub struct ExportedScene {
    pub split: Split,
    pub index: usize,
    pub instances: String,
    /// Ground-truth function (class name).
    pub function: String,
    /// Ground-truth states in base_footprint (x, y, z, qx, qy, qz, qw).
    pub states: Vec<[f32; 7]>,
    /// Written clouds: the activated object first.
    pub clouds: Vec<PathBuf>,
}

/// Writes scene `index` of `set` as `scene<index>_activated.ply` and, for pairs,
/// `scene<index>_associated.ply`, plus `scene<index>.json` with the ground truth.
pub fn export_scene(
    set: &SceneSet,
    split: Split,
    index: usize,
    camera_in_base: &Pose,
    out_dir: &Path,
) -> Result<ExportedScene> {
    if index >= set.len() {
        return Err(Error::Invalid(format!(
            "scene {index} does not exist: the {} split has {} scenes",
            split.name(),
            set.len()
        )));
    }
    std::fs::create_dir_all(out_dir).map_err(|source| Error::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let n = set.num_points;
    let base_to_camera = camera_in_base.inverse();
    let mut objects: [Vec<f32>; 2] = [Vec::new(), Vec::new()];
    for p in set.points[index * n * 4..(index + 1) * n * 4].chunks_exact(4) {
        // Zero padding (paper parity) is not geometry.
        if p == [0.0, 0.0, 0.0, 0.0] {
            continue;
        }
        let c = base_to_camera.transform_point(Vec3::new(p[0], p[1], p[2]));
        objects[usize::from(p[3] < 0.5)].extend(c.to_array());
    }
    let mut clouds = Vec::new();
    for (objects, role) in objects.iter().zip(["activated", "associated"]) {
        if objects.is_empty() {
            continue;
        }
        let path = out_dir.join(format!("scene{index}_{role}.ply"));
        write_ply_file(
            &PointCloud::from_xyz(objects),
            Format::BinaryLittleEndian,
            &path,
        )?;
        clouds.push(path);
    }
    let function = crate::data::Function::from_class_id(set.function[index])
        .map(|f| f.name().to_string())
        .unwrap_or_default();
    let exported = ExportedScene {
        split,
        index,
        instances: set.instances.get(index).cloned().unwrap_or_default(),
        function,
        states: set.states[index * 21..(index + 1) * 21]
            .chunks_exact(7)
            .map(|s| std::array::from_fn(|k| s[k]))
            .collect(),
        clouds,
    };
    let json = serde_json::to_string_pretty(&exported)
        .map_err(|e| Error::Invalid(format!("scene JSON: {e}")))?;
    crate::io::atomic::write_bytes(&out_dir.join(format!("scene{index}.json")), json.as_bytes())?;
    Ok(exported)
}

/// Loads `split` of the dataset in `data` and exports one scene.
pub fn export_from_dataset(
    data: &Path,
    split: Split,
    index: usize,
    camera_in_base: &Pose,
    out_dir: &Path,
) -> Result<ExportedScene> {
    crate::io::atomic::check_output_dir(out_dir)?;
    let set = load_split(data, split)?;
    export_scene(&set, split, index, camera_in_base, out_dir)
}
