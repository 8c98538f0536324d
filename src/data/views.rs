//! Partial views from virtual cameras (owner: views work, issue 3).
//!
//! Cameras look at the object origin. Poses are camera -> object frame, OpenCV
//! convention (z forward, x right, y down).

use serde::{Deserialize, Serialize};

use super::{LabelledCloud, Mesh};
use crate::gpu::Gpu;
use crate::{Error, Result};

/// Pinhole intrinsics in pixels; default: the HSR head camera (640 x 480, fx = fy = 554.38).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl Default for Intrinsics {
    fn default() -> Self {
        Intrinsics {
            width: 640,
            height: 480,
            fx: 554.38,
            fy: 554.38,
            cx: 320.5,
            cy: 240.5,
        }
    }
}

/// Camera pose in the object frame: `p_object = R * p_camera + position`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraPose {
    /// Camera origin in the object frame (metres).
    pub position: [f32; 3],
    /// Rotation camera -> object as a unit quaternion (x, y, z, w).
    pub rotation: [f32; 4],
}

/// Where the virtual cameras are placed, and how visibility is decided.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewConfig {
    /// Views per instance.
    pub views: usize,
    /// Azimuth range around +z, degrees.
    pub azimuth_deg: [f32; 2],
    /// Elevation range above the object's xy plane, degrees.
    pub elevation_deg: [f32; 2],
    /// Camera distance from the object origin, metres.
    pub distance_m: [f32; 2],
    /// A point is visible when its depth is within this of the z-buffer depth (metres).
    pub depth_tolerance_m: f32,
    pub intrinsics: Intrinsics,
}

impl Default for ViewConfig {
    fn default() -> Self {
        ViewConfig {
            views: 10,
            azimuth_deg: [0.0, 360.0],
            elevation_deg: [10.0, 60.0],
            distance_m: [0.6, 1.2],
            depth_tolerance_m: 0.004,
            intrinsics: Intrinsics::default(),
        }
    }
}

/// One partial view: the camera and the indices of the visible cloud points.
#[derive(Clone, Debug, PartialEq)]
pub struct PartialView {
    pub camera: CameraPose,
    pub intrinsics: Intrinsics,
    /// Indices into the sampled cloud, ascending.
    pub visible: Vec<u32>,
}

impl PartialView {
    /// The visible points with their part labels.
    pub fn extract(&self, cloud: &LabelledCloud) -> LabelledCloud {
        LabelledCloud {
            points: self
                .visible
                .iter()
                .map(|&i| cloud.points[i as usize])
                .collect(),
            parts: self
                .visible
                .iter()
                .map(|&i| cloud.parts[i as usize])
                .collect(),
        }
    }
}

/// `config.views` seeded cameras; visibility by the GPU z-buffer of the mesh triangles.
pub fn partial_views(
    gpu: &Gpu,
    mesh: &Mesh,
    cloud: &LabelledCloud,
    config: &ViewConfig,
    seed: u64,
) -> Result<Vec<PartialView>> {
    let _ = (gpu, cloud, config, seed);
    Err(Error::Invalid(format!(
        "mesh '{}': GPU partial views are not built yet",
        mesh.name
    )))
}
