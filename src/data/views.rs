//! Partial views from virtual cameras.
//!
//! Cameras look at the object origin. Poses are camera -> object frame, OpenCV
//! convention (z forward, x right, y down).
//!
//! Camera sampling ([`sample_cameras`]): per view, in this order, azimuth `a`,
//! elevation `e` and distance `d` are drawn uniformly from the config ranges
//! (`Pcg64Mcg` seeded with `seed`); the camera sits at
//! `d * (cos e cos a, cos e sin a, sin e)` and looks at the origin: its z axis is
//! the unit vector towards the origin, x = normalize(z x (+z_object)) (image
//! right), y = z x x (image down), so the object's +z points up in the image.
//! The rotation columns are the camera axes in the object frame, hence
//! `p_object = R p_camera + position`.
//!
//! Visibility ([`partial_views`]): the mesh triangles are rasterized into one
//! depth image per view by a compute shader (raster::zbuffer); a point is visible
//! when it projects into the image in front of the near plane and its camera-z
//! is at most the depth buffer's plus `depth_tolerance_m`, or when no triangle
//! covers its pixel centre (a silhouette pixel). Point-only inputs splat the
//! points into the depth buffer instead ([`partial_views_of_points`]). The
//! CPU twin [`cpu::ray_cast_visibility`] decides visibility by ray casting.

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::{LabelledCloud, Mesh};
use crate::gpu::{Gpu, Stream};
use crate::raster::zbuffer::{self, Camera, Raster};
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
    /// Near plane (metres): geometry closer to the camera is clipped away.
    pub near_m: f32,
    /// Point-only inputs: radius of each point's depth splat (metres; at least 1 pixel).
    pub splat_radius_m: f32,
    /// Depth images are rasterized at this many times the camera resolution per
    /// axis (1 = none): surfaces seen at grazing angles then still cover pixel
    /// centres near their points. Output intrinsics stay the camera's.
    pub supersampling: u32,
    /// `partial` (the paper's data): what the cameras see; `full`: the whole surface
    /// sample as the object's one view, the fully visible clouds of the paper's
    /// Table I baseline. Left out of the stored config when partial.
    #[serde(skip_serializing_if = "Visibility::is_partial")]
    pub visibility: Visibility,
}

/// Which points of an instance's surface sample its views hold.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Visibility {
    /// The points visible from each sampled camera ([`partial_views`]).
    #[default]
    Partial,
    /// Every point of the surface sample, both sides of every wall included: one
    /// view, no cameras (the camera settings are unused).
    Full,
}

impl Visibility {
    pub fn is_partial(&self) -> bool {
        *self == Visibility::Partial
    }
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
            near_m: 0.05,
            splat_radius_m: 0.003,
            supersampling: 3,
            visibility: Visibility::Partial,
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

impl ViewConfig {
    /// `Err` naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(Error::Invalid(format!("view config: {what}")));
        let range = |name: &str, r: [f32; 2]| -> Result<()> {
            if !(r[0].is_finite() && r[1].is_finite()) || r[0] > r[1] {
                return bad(format!(
                    "{name} = [{}, {}] must be finite with min <= max",
                    r[0], r[1]
                ));
            }
            Ok(())
        };
        let positive = |name: &str, v: f32| -> Result<()> {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} = {v} must be finite and > 0"));
            }
            Ok(())
        };
        if self.views == 0 {
            return bad("views = 0: need at least one view".into());
        }
        crate::limits::check("views", self.views, crate::limits::VIEWS)?;
        range("azimuth_deg", self.azimuth_deg)?;
        range("elevation_deg", self.elevation_deg)?;
        range("distance_m", self.distance_m)?;
        if self.elevation_deg[0] <= -90.0 || self.elevation_deg[1] >= 90.0 {
            return bad(format!(
                "elevation_deg = {:?} must lie strictly between -90 and 90 (the image up direction is undefined at the poles)",
                self.elevation_deg
            ));
        }
        positive("near_m", self.near_m)?;
        if self.distance_m[0] <= self.near_m {
            return bad(format!(
                "distance_m = {:?} must stay beyond the near plane near_m = {}",
                self.distance_m, self.near_m
            ));
        }
        positive("depth_tolerance_m", self.depth_tolerance_m)?;
        positive("splat_radius_m", self.splat_radius_m)?;
        if !(1..=4).contains(&self.supersampling) {
            return bad(format!(
                "supersampling = {} must be 1 to 4",
                self.supersampling
            ));
        }
        let k = &self.intrinsics;
        if k.width == 0 || k.height == 0 {
            return bad(format!(
                "intrinsics: image {} x {} is empty",
                k.width, k.height
            ));
        }
        // Bounded first: `width * supersampling` below must not overflow.
        for (key, side) in [
            ("intrinsics.width", k.width),
            ("intrinsics.height", k.height),
        ] {
            crate::limits::check(key, side as usize, crate::limits::IMAGE_SIDE as usize)?;
        }
        let s = self.supersampling;
        if zbuffer::subpixel_steps(k.width * s, k.height * s).is_none() {
            return bad(format!(
                "intrinsics: image {} x {} is too large",
                k.width, k.height
            ));
        }
        for (name, v) in [("fx", k.fx), ("fy", k.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("intrinsics: {name} = {v} must be finite and > 0"));
            }
        }
        for (name, v) in [("cx", k.cx), ("cy", k.cy)] {
            if !v.is_finite() {
                return bad(format!("intrinsics: {name} = {v} must be finite"));
            }
        }
        let pixels = self.views as u64 * (k.width * s) as u64 * (k.height * s) as u64;
        if pixels > u32::MAX as u64 / 4 {
            return bad(format!(
                "{} views of {} x {} pixels do not fit one depth buffer",
                self.views, k.width, k.height
            ));
        }
        Ok(())
    }

    /// The intrinsics of the depth images: the camera's, `supersampling` times
    /// finer. Pixel centres stay at integer coordinates: u' = s u + (s - 1) / 2.
    pub fn raster_intrinsics(&self) -> Intrinsics {
        let k = self.intrinsics;
        let s = self.supersampling.max(1);
        let half = (s - 1) as f32 / 2.0;
        Intrinsics {
            width: k.width * s,
            height: k.height * s,
            fx: k.fx * s as f32,
            fy: k.fy * s as f32,
            cx: k.cx * s as f32 + half,
            cy: k.cy * s as f32 + half,
        }
    }

    /// Image size and near plane of the depth images.
    pub fn raster(&self) -> Raster {
        let k = self.raster_intrinsics();
        Raster {
            width: k.width,
            height: k.height,
            near: self.near_m,
        }
    }
}

impl CameraPose {
    /// A camera at `position` (object frame) looking at the object origin, image up ~ +z.
    pub fn looking_at_origin(position: [f64; 3]) -> CameraPose {
        let p = glam::DVec3::from(position);
        let z = (-p).normalize();
        let mut x = z.cross(glam::DVec3::Z);
        if x.length() < 1e-9 {
            x = z.cross(glam::DVec3::Y); // straight above or below: any right vector
        }
        let x = x.normalize();
        let y = z.cross(x);
        let q = glam::DQuat::from_mat3(&glam::DMat3::from_cols(x, y, z)).normalize();
        CameraPose {
            position: [p.x as f32, p.y as f32, p.z as f32],
            rotation: [q.x as f32, q.y as f32, q.z as f32, q.w as f32],
        }
    }

    /// Rotation camera -> object (columns: camera x, y, z in the object frame), f64.
    fn rotation_f64(&self) -> glam::DMat3 {
        let [x, y, z, w] = self.rotation.map(f64::from);
        glam::DMat3::from_quat(glam::DQuat::from_xyzw(x, y, z, w).normalize())
    }

    /// Row-major 4 x 4 camera -> object transform: `p_object = M [p_camera; 1]`.
    pub fn matrix(&self) -> [[f32; 4]; 4] {
        let r = self.rotation_f64();
        let mut m = [[0.0f32; 4]; 4];
        for (i, row) in m.iter_mut().take(3).enumerate() {
            for (j, v) in row.iter_mut().take(3).enumerate() {
                *v = r.col(j)[i] as f32;
            }
            row[3] = self.position[i];
        }
        m[3][3] = 1.0;
        m
    }

    /// The object -> camera transform and intrinsics the z-buffer kernels use.
    pub fn zbuffer_camera(&self, k: &Intrinsics) -> Camera {
        let r = self.rotation_f64();
        let t = glam::DVec3::from(self.position.map(f64::from));
        let mut rows = [[0.0f32; 4]; 3];
        for (i, row) in rows.iter_mut().enumerate() {
            let axis = r.col(i); // camera axis i in the object frame = row i of R^T
            *row = [
                axis.x as f32,
                axis.y as f32,
                axis.z as f32,
                (-axis.dot(t)) as f32,
            ];
        }
        Camera {
            rows,
            intrinsics: [k.fx, k.fy, k.cx, k.cy],
        }
    }
}

/// `config.views` seeded cameras (see the module docs for the distribution).
pub fn sample_cameras(config: &ViewConfig, seed: u64) -> Result<Vec<CameraPose>> {
    config.validate()?;
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut draw = |r: [f32; 2]| -> f64 {
        let t: f64 = rng.random();
        r[0] as f64 + (r[1] as f64 - r[0] as f64) * t
    };
    Ok((0..config.views)
        .map(|_| {
            let a = draw(config.azimuth_deg).to_radians();
            let e = draw(config.elevation_deg).to_radians();
            let d = draw(config.distance_m);
            CameraPose::looking_at_origin([
                d * e.cos() * a.cos(),
                d * e.cos() * a.sin(),
                d * e.sin(),
            ])
        })
        .collect())
}

/// `Err` naming the mesh and the first bad element.
pub fn check_mesh(mesh: &Mesh) -> Result<()> {
    if mesh.triangles.is_empty() {
        return Err(Error::Invalid(format!(
            "mesh '{}' has no triangles",
            mesh.name
        )));
    }
    if let Some((i, p)) = mesh.first_non_finite_vertex() {
        return Err(Error::Invalid(format!(
            "mesh '{}': vertex {i} = {p:?} is not finite",
            mesh.name
        )));
    }
    if let Some((t, tri)) = mesh.first_out_of_range_triangle() {
        return Err(Error::Invalid(format!(
            "mesh '{}': triangle {t} references vertex {tri:?} but there are {} vertices",
            mesh.name,
            mesh.positions.len()
        )));
    }
    Ok(())
}

fn check_cloud(what: &str, cloud: &LabelledCloud) -> Result<()> {
    if cloud.is_empty() {
        return Err(Error::Invalid(format!("{what}: the point cloud is empty")));
    }
    if cloud.parts.len() != cloud.points.len() {
        return Err(Error::Invalid(format!(
            "{what}: {} part labels for {} points",
            cloud.parts.len(),
            cloud.points.len()
        )));
    }
    if cloud.points.len() > u32::MAX as usize / 2 {
        return Err(Error::Invalid(format!(
            "{what}: too many points ({})",
            cloud.points.len()
        )));
    }
    if let Some((i, p)) = cloud
        .points
        .iter()
        .enumerate()
        .find(|(_, p)| p.iter().any(|c| !c.is_finite()))
    {
        return Err(Error::Invalid(format!(
            "{what}: point {i} = {p:?} is not finite"
        )));
    }
    Ok(())
}

/// Ascending indices of the set bits of each view's mask row; `Err` for a view
/// that sees nothing.
fn compact(
    what: &str,
    masks: &[u32],
    points: usize,
    poses: &[CameraPose],
    config: &ViewConfig,
) -> Result<Vec<PartialView>> {
    let words = points.div_ceil(32);
    poses
        .iter()
        .enumerate()
        .map(|(v, pose)| {
            let row = &masks[v * words..(v + 1) * words];
            let mut visible = Vec::new();
            for (w, &bits) in row.iter().enumerate() {
                let mut b = bits;
                while b != 0 {
                    visible.push(w as u32 * 32 + b.trailing_zeros());
                    b &= b - 1;
                }
            }
            if visible.is_empty() {
                return Err(Error::Invalid(format!(
                    "{what}: view {v} (camera at {:?}) sees no point; is the camera inside the object or the object outside the image?",
                    pose.position
                )));
            }
            Ok(PartialView {
                camera: *pose,
                intrinsics: config.intrinsics,
                visible,
            })
        })
        .collect()
}

/// Whether `origin` lies inside the closed surface of `mesh`: three rays in
/// fixed generic directions all cross the surface an odd number of times (one
/// odd ray alone can be an open mesh or a ray through an edge).
pub fn is_inside(mesh: &Mesh, origin: [f32; 3]) -> bool {
    let o = glam::DVec3::from(origin.map(f64::from));
    let directions = [
        glam::DVec3::new(0.5731, 0.3127, 0.7574),
        glam::DVec3::new(-0.6211, 0.7011, -0.3502),
        glam::DVec3::new(0.2083, -0.8839, -0.4188),
    ];
    let vertex = |i: u32| glam::DVec3::from(mesh.positions[i as usize].map(f64::from));
    directions.iter().all(|&d| {
        let crossings = mesh
            .triangles
            .iter()
            .filter(|t| {
                // Moller-Trumbore, hits at t > 0 only.
                let (a, b, c) = (vertex(t[0]), vertex(t[1]), vertex(t[2]));
                let (e1, e2) = (b - a, c - a);
                let h = d.cross(e2);
                let det = e1.dot(h);
                if det.abs() < 1e-18 {
                    return false;
                }
                let s = o - a;
                let u = s.dot(h) / det;
                let q = s.cross(e1);
                let v = d.dot(q) / det;
                (0.0..=1.0).contains(&u) && v >= 0.0 && u + v <= 1.0 && e2.dot(q) / det > 0.0
            })
            .count();
        crossings % 2 == 1
    })
}

/// `config.views` seeded cameras; visibility by the GPU z-buffer of the mesh triangles.
///
/// Errors name the mesh and the view when a camera lies inside the (closed) mesh
/// or a view sees no point.
pub fn partial_views(
    gpu: &Gpu,
    mesh: &Mesh,
    cloud: &LabelledCloud,
    config: &ViewConfig,
    seed: u64,
) -> Result<Vec<PartialView>> {
    let what = format!("mesh '{}'", mesh.name);
    check_mesh(mesh)?;
    check_cloud(&what, cloud)?;
    let poses = sample_cameras(config, seed).map_err(|e| Error::Invalid(format!("{what}: {e}")))?;
    views_from(gpu, &what, mesh, cloud, config, &poses)
}

/// The clouds an object is seen as: with `visibility = "full"` its whole sample, once;
/// otherwise its partial views from the cameras `seed` draws, all of them or, with
/// `view`, that one alone (to see another state of the object, or a fresh scan of it,
/// from where that view was taken).
pub fn visible_clouds(
    gpu: &Gpu,
    mesh: &Mesh,
    cloud: &LabelledCloud,
    config: &ViewConfig,
    seed: u64,
    view: Option<usize>,
) -> Result<Vec<LabelledCloud>> {
    if config.visibility == Visibility::Full {
        return Ok(vec![cloud.clone()]);
    }
    let mut cameras = sample_cameras(config, seed)
        .map_err(|e| Error::Invalid(format!("mesh '{}': {e}", mesh.name)))?;
    if let Some(v) = view {
        let n = cameras.len();
        let camera = *cameras.get(v).ok_or_else(|| {
            Error::Invalid(format!(
                "mesh '{}': view {v} is beyond its {n} views",
                mesh.name
            ))
        })?;
        cameras = vec![camera];
    }
    Ok(partial_views_from(gpu, mesh, cloud, config, &cameras)?
        .iter()
        .map(|v| v.extract(cloud))
        .collect())
}

/// View `view` alone of [`visible_clouds`].
pub fn visible_cloud(
    gpu: &Gpu,
    mesh: &Mesh,
    cloud: &LabelledCloud,
    config: &ViewConfig,
    seed: u64,
    view: usize,
) -> Result<LabelledCloud> {
    let mut clouds = visible_clouds(gpu, mesh, cloud, config, seed, Some(view))?;
    Ok(clouds.remove(0))
}

/// [`partial_views`] from given cameras (in the mesh frame): e.g. one camera of an
/// instance's views, to see another state of the same object from where that view was
/// taken.
pub fn partial_views_from(
    gpu: &Gpu,
    mesh: &Mesh,
    cloud: &LabelledCloud,
    config: &ViewConfig,
    poses: &[CameraPose],
) -> Result<Vec<PartialView>> {
    let what = format!("mesh '{}'", mesh.name);
    check_mesh(mesh)?;
    check_cloud(&what, cloud)?;
    config
        .validate()
        .map_err(|e| Error::Invalid(format!("{what}: {e}")))?;
    views_from(gpu, &what, mesh, cloud, config, poses)
}

/// The z-buffer views of checked inputs.
fn views_from(
    gpu: &Gpu,
    what: &str,
    mesh: &Mesh,
    cloud: &LabelledCloud,
    config: &ViewConfig,
    poses: &[CameraPose],
) -> Result<Vec<PartialView>> {
    if let Some((v, pose)) = poses
        .iter()
        .enumerate()
        .find(|(_, p)| is_inside(mesh, p.position))
    {
        return Err(Error::Invalid(format!(
            "{what}: the camera of view {v} at {:?} is inside the object (distance_m {:?} is too small for it)",
            pose.position, config.distance_m
        )));
    }
    let masks = zbuffer_masks(gpu, mesh, &cloud.points, poses, config)?;
    compact(what, &masks, cloud.len(), poses, config)
}

/// The GPU visibility masks `[V, ceil(N / 32)]` of `points` for mesh cameras `poses`.
pub fn zbuffer_masks(
    gpu: &Gpu,
    mesh: &Mesh,
    points: &[[f32; 3]],
    poses: &[CameraPose],
    config: &ViewConfig,
) -> Result<Vec<u32>> {
    check_mesh(mesh)?;
    config.validate()?;
    let raster = config.raster();
    let k = config.raster_intrinsics();
    let cameras: Vec<Camera> = poses.iter().map(|p| p.zbuffer_camera(&k)).collect();
    let setup = zbuffer::setup_jobs(&mesh.positions, &mesh.triangles, &cameras, raster)?;
    let cams = zbuffer::upload_cameras(gpu, &cameras)?;
    let jobs = zbuffer::upload_jobs(gpu, &setup.jobs)?;
    let planes = zbuffer::upload_planes(gpu, &setup.planes)?;
    let pts = zbuffer::upload_points(gpu, points)?;
    let rects = zbuffer::upload_rects(gpu, &setup.rects)?;
    let mut stream = Stream::new(gpu);
    let n_jobs = setup.jobs.len();
    let depth = zbuffer::rasterize(&mut stream, &cams, &jobs, n_jobs, &rects, raster)?;
    let ids = zbuffer::resolve(&mut stream, &jobs, n_jobs, &depth, &rects, raster)?;
    let mask = zbuffer::visibility_mesh(
        &mut stream,
        &cams,
        &pts,
        &ids,
        &planes,
        &rects,
        config.depth_tolerance_m,
        raster,
    )?;
    stream.submit()?;
    gpu.read_u32(&mask)
}

/// Partial views of a point-only input (a scan or a cloud without a mesh): the
/// points themselves are splatted into the depth buffer (discs of
/// `config.splat_radius_m`, at least one pixel), then the same visibility pass runs.
pub fn partial_views_of_points(
    gpu: &Gpu,
    cloud: &LabelledCloud,
    config: &ViewConfig,
    seed: u64,
) -> Result<Vec<PartialView>> {
    let what = "point cloud";
    check_cloud(what, cloud)?;
    let poses = sample_cameras(config, seed)?;
    let raster = config.raster();
    let k = config.raster_intrinsics();
    let cameras: Vec<Camera> = poses.iter().map(|p| p.zbuffer_camera(&k)).collect();
    let cams = zbuffer::upload_cameras(gpu, &cameras)?;
    let pts = zbuffer::upload_points(gpu, &cloud.points)?;
    let mut stream = Stream::new(gpu);
    let rects = zbuffer::upload_rects(gpu, &zbuffer::full_rects(cameras.len(), raster))?;
    let depth = zbuffer::splat(
        &mut stream,
        &cams,
        &pts,
        config.splat_radius_m,
        &rects,
        raster,
    )?;
    let mask = zbuffer::visibility(
        &mut stream,
        &cams,
        &pts,
        &depth,
        &rects,
        config.depth_tolerance_m,
        raster,
    )?;
    stream.submit()?;
    let masks = gpu.read_u32(&mask)?;
    compact(what, &masks, cloud.len(), &poses, config)
}

pub mod cpu {
    //! CPU twin of the z-buffer visibility: ray casting against the mesh (parry3d).

    use parry3d::math::Vector;
    use parry3d::query::{Ray, RayCast};
    use parry3d::shape::TriMesh;

    use super::{CameraPose, ViewConfig};
    use crate::data::Mesh;
    use crate::raster::zbuffer::cpu::project;
    use crate::{Error, Result};

    /// Per view, the ascending indices of the points that project into the image
    /// (same projection as the GPU) and that the ray from the camera centre
    /// reaches: no triangle hit closer than `distance - depth_tolerance_m`.
    pub fn ray_cast_visibility(
        mesh: &Mesh,
        points: &[[f32; 3]],
        poses: &[CameraPose],
        config: &ViewConfig,
    ) -> Result<Vec<Vec<u32>>> {
        super::check_mesh(mesh)?;
        let vertices: Vec<Vector> = mesh.positions.iter().map(|p| Vector::from(*p)).collect();
        let trimesh = TriMesh::new(vertices, mesh.triangles.clone())
            .map_err(|e| Error::Invalid(format!("mesh '{}': {e:?}", mesh.name)))?;
        let raster = config.raster();
        Ok(poses
            .iter()
            .map(|pose| {
                let cam = pose.zbuffer_camera(&config.raster_intrinsics());
                let origin = Vector::from(pose.position);
                points
                    .iter()
                    .enumerate()
                    .filter(|(_, &p)| project(&cam, cam.to_camera(p), raster).is_some())
                    .filter(|(_, &p)| {
                        let to = Vector::from(p) - origin;
                        let dist = to.length();
                        let ray = Ray::new(origin, to / dist);
                        let reach = dist - config.depth_tolerance_m;
                        reach <= 0.0 || trimesh.cast_local_ray(&ray, reach, false).is_none()
                    })
                    .map(|(i, _)| i as u32)
                    .collect()
            })
            .collect())
    }
}

pub mod fixtures {
    //! Small watertight meshes for tests and benchmarks (the catalogue lives in
    //! `data::catalogue`).

    use std::collections::HashSet;

    use crate::data::{Category, Mesh, Part};

    /// A UV sphere: `rings` latitude bands, `segments` longitudes, shared poles;
    /// `2 * segments * (rings - 1)` triangles, outward-facing.
    pub fn uv_sphere(name: &str, radius: f32, rings: u32, segments: u32) -> Mesh {
        let (rings, segments) = (rings.max(2), segments.max(3));
        let mut positions = vec![[0.0, 0.0, radius]];
        for r in 1..rings {
            let theta = std::f32::consts::PI * r as f32 / rings as f32;
            for s in 0..segments {
                let phi = 2.0 * std::f32::consts::PI * s as f32 / segments as f32;
                positions.push([
                    radius * theta.sin() * phi.cos(),
                    radius * theta.sin() * phi.sin(),
                    radius * theta.cos(),
                ]);
            }
        }
        positions.push([0.0, 0.0, -radius]);
        let south = positions.len() as u32 - 1;
        let ring = |r: u32, s: u32| 1 + (r - 1) * segments + s % segments;
        let mut triangles = Vec::new();
        for s in 0..segments {
            triangles.push([0, ring(1, s), ring(1, s + 1)]);
            triangles.push([south, ring(rings - 1, s + 1), ring(rings - 1, s)]);
        }
        for r in 1..rings - 1 {
            for s in 0..segments {
                let (a, b, c, d) = (
                    ring(r, s),
                    ring(r, s + 1),
                    ring(r + 1, s),
                    ring(r + 1, s + 1),
                );
                triangles.push([a, c, d]);
                triangles.push([a, d, b]);
            }
        }
        let triangle_parts = vec![Part::Body; triangles.len()];
        Mesh {
            name: name.to_string(),
            category: Category::Food,
            positions,
            triangles,
            triangle_parts,
        }
    }

    /// The boundary of a set of filled voxels (cell `(i, j, k)` spans
    /// `origin + size * [i, i + 1] x ...`): two outward triangles per exposed face.
    /// Watertight by construction (avoid voxels touching only along an edge).
    pub fn voxel_mesh(name: &str, voxels: &[[i32; 3]], size: f32, origin: [f32; 3]) -> Mesh {
        let filled: HashSet<[i32; 3]> = voxels.iter().copied().collect();
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        let mut index = std::collections::HashMap::new();
        let mut vertex = |c: [i32; 3], positions: &mut Vec<[f32; 3]>| -> u32 {
            *index.entry(c).or_insert_with(|| {
                positions.push([
                    origin[0] + size * c[0] as f32,
                    origin[1] + size * c[1] as f32,
                    origin[2] + size * c[2] as f32,
                ]);
                positions.len() as u32 - 1
            })
        };
        let mut sorted: Vec<[i32; 3]> = filled.iter().copied().collect();
        sorted.sort();
        for v in sorted {
            for axis in 0..3 {
                for dir in [-1i32, 1] {
                    let mut n = v;
                    n[axis] += dir;
                    if filled.contains(&n) {
                        continue;
                    }
                    // The face's 4 corners, counter-clockwise seen from outside.
                    let (u, w) = ((axis + 1) % 3, (axis + 2) % 3);
                    let mut base = v;
                    if dir > 0 {
                        base[axis] += 1;
                    }
                    let corner = |du: i32, dw: i32| {
                        let mut c = base;
                        c[u] += du;
                        c[w] += dw;
                        c
                    };
                    let mut quad = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)];
                    if dir < 0 {
                        quad.reverse();
                    }
                    let q = quad.map(|c| vertex(c, &mut positions));
                    triangles.push([q[0], q[1], q[2]]);
                    triangles.push([q[0], q[2], q[3]]);
                }
            }
        }
        let triangle_parts = vec![Part::Body; triangles.len()];
        Mesh {
            name: name.to_string(),
            category: Category::Cup,
            positions,
            triangles,
            triangle_parts,
        }
    }
}
