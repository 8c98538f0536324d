//! `mechknow views MESH --category C --out DIR`: partial views of a mesh as PLY
//! clouds with JSON sidecars (camera pose, intrinsics, image size).

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::data::views::{partial_views, Intrinsics, ViewConfig};
use crate::data::{LabelledCloud, Mesh};
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::io::ply::{self, Format, PointCloud, PropertyType};

/// The camera of a view, camera -> mesh frame (OpenCV: z forward, x right, y down).
#[derive(Debug, Clone, Serialize)]
pub struct SidecarCamera {
    /// Camera origin in the mesh frame (metres).
    pub position: [f32; 3],
    /// Rotation camera -> mesh, unit quaternion (x, y, z, w).
    pub quaternion_xyzw: [f32; 4],
    /// Row-major 4 x 4 transform: p_mesh = M [p_camera; 1].
    pub matrix: [[f32; 4]; 4],
}

/// The JSON written next to each view's PLY.
#[derive(Debug, Clone, Serialize)]
pub struct Sidecar {
    pub mesh: String,
    pub category: String,
    pub view: usize,
    pub seed: u64,
    /// Points in this view's PLY.
    pub points: usize,
    /// Points sampled from the mesh before the visibility test.
    pub sampled_points: usize,
    /// (width, height) in pixels.
    pub image_size: [u32; 2],
    pub intrinsics: Intrinsics,
    pub camera_to_mesh: SidecarCamera,
    pub convention: &'static str,
    pub depth_tolerance_m: f32,
    pub near_m: f32,
}

/// File-name-safe form of a mesh name.
fn file_stem(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() {
        "mesh".into()
    } else {
        s
    }
}

/// Writes `bytes` to `path` atomically (errors name `path`, not the temp file).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::io::atomic::write_bytes(path, bytes)
}

/// Renders `config.views` partial views of `mesh` (visibility of `cloud`'s points)
/// and writes `<mesh>_viewNN.ply` (binary; x, y, z float, part uchar) and
/// `<mesh>_viewNN.json` per view into `out_dir`. Returns the paths written, PLY
/// then JSON for each view in order.
pub fn write_views(
    gpu: &Gpu,
    mesh: &Mesh,
    cloud: &LabelledCloud,
    config: &ViewConfig,
    seed: u64,
    out_dir: &Path,
) -> Result<Vec<PathBuf>> {
    let views = partial_views(gpu, mesh, cloud, config, seed)?;
    std::fs::create_dir_all(out_dir).map_err(|source| Error::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let stem = file_stem(&mesh.name);
    let mut written = Vec::with_capacity(2 * views.len());
    for (v, view) in views.iter().enumerate() {
        let part = view.extract(cloud);
        let xyz: Vec<f32> = part.points.iter().flatten().copied().collect();
        let mut table = PointCloud::from_xyz(&xyz);
        table
            .push_property(
                "part",
                PropertyType::U8,
                part.parts.iter().map(|p| *p as u8 as f64).collect(),
            )
            .map_err(Error::Ply)?;
        table.comments.push(format!(
            "mechknow partial view {v} of mesh {} (part: mechknow Part id)",
            stem
        ));
        let ply_path = out_dir.join(format!("{stem}_view{v:02}.ply"));
        ply::write_ply_file(&table, Format::BinaryLittleEndian, &ply_path)
            .map_err(|e| Error::Invalid(format!("{}: {e}", ply_path.display())))?;
        let sidecar = Sidecar {
            mesh: mesh.name.clone(),
            category: mesh.category.to_string(),
            view: v,
            seed,
            points: view.visible.len(),
            sampled_points: cloud.len(),
            image_size: [view.intrinsics.width, view.intrinsics.height],
            intrinsics: view.intrinsics,
            camera_to_mesh: SidecarCamera {
                position: view.camera.position,
                quaternion_xyzw: view.camera.rotation,
                matrix: view.camera.matrix(),
            },
            convention: "OpenCV camera (z forward, x right, y down); p_mesh = R p_camera + position; pixel centres at integer (u, v), u = fx x / z + cx",
            depth_tolerance_m: config.depth_tolerance_m,
            near_m: config.near_m,
        };
        let json_path = out_dir.join(format!("{stem}_view{v:02}.json"));
        let text = serde_json::to_string_pretty(&sidecar)
            .map_err(|e| Error::Invalid(format!("{}: {e}", json_path.display())))?;
        write_atomic(&json_path, text.as_bytes())?;
        written.push(ply_path);
        written.push(json_path);
    }
    Ok(written)
}
