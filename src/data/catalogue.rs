//! Procedural object catalogue at real-world sizes.
//!
//! Object frame: metres, +z up (objects stand upright, containers open towards +z),
//! origin at the area-weighted surface centroid (`surface::surface_centroid`).

use glam::DVec3;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::rules::{BOTTLE_MOUTH_BAND, CONTAINER_MOUTH_BAND};
use super::surface::surface_centroid;
use super::validate::{is_watertight, validate_mesh};
use super::{Category, Mesh, Part};
use crate::{Error, Result};

/// Instances per category; the default is the paper's 146 (Sec. III-E) and no
/// drawers or cases (the few-shot task's, Sec. IV-E).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CatalogueCounts {
    pub bottle: usize,
    pub bowl: usize,
    pub cup: usize,
    pub plate: usize,
    pub hammer: usize,
    pub food: usize,
    /// Left out of the stored config when 0, so configs written before the few-shot
    /// categories keep their metadata.
    #[serde(skip_serializing_if = "is_zero")]
    pub drawer: usize,
    #[serde(skip_serializing_if = "is_zero")]
    pub case: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Default for CatalogueCounts {
    fn default() -> Self {
        CatalogueCounts {
            bottle: 30,
            bowl: 30,
            cup: 30,
            plate: 15,
            hammer: 8,
            food: 33,
            drawer: 0,
            case: 0,
        }
    }
}

impl CatalogueCounts {
    pub fn get(&self, category: Category) -> usize {
        match category {
            Category::Bottle => self.bottle,
            Category::Bowl => self.bowl,
            Category::Cup => self.cup,
            Category::Plate => self.plate,
            Category::Hammer => self.hammer,
            Category::Food => self.food,
            Category::Drawer => self.drawer,
            Category::Case => self.case,
        }
    }

    pub fn total(&self) -> usize {
        Category::ALL.iter().map(|c| self.get(*c)).sum()
    }
}

/// Parts a robot grasps on each category (the grasp function's labels):
///
/// - bottle: `Body` (the cylindrical middle, below the shoulder);
/// - cup: `Handle` when the cup has one, else `Body` (the outer wall); return order is
///   preference order, so a cup without handle triangles falls back to `Body`;
/// - hammer: `Handle`;
/// - food: `Body` (the whole item);
/// - drawer: `Handle` (on the drawer front); case: `Body` (the whole case);
/// - bowl and plate are not grasped in the paper's pairs: empty.
pub fn grasp_parts(category: Category) -> &'static [Part] {
    match category {
        Category::Bottle => &[Part::Body],
        Category::Cup => &[Part::Handle, Part::Body],
        Category::Hammer | Category::Drawer => &[Part::Handle],
        Category::Food | Category::Case => &[Part::Body],
        Category::Bowl | Category::Plate => &[],
    }
}

/// Parts that carry each category's own function (pour, pound, support, contain):
/// bottle, cup and bowl `Mouth` (pour), hammer `Head` (pound), plate `SupportSurface`
/// (support), drawer `DrawerInterior` (contain, on an open drawer), food and case
/// `Body` (the whole item is pounded, supported or contained).
pub fn function_parts(category: Category) -> &'static [Part] {
    match category {
        Category::Bottle | Category::Cup | Category::Bowl => &[Part::Mouth],
        Category::Hammer => &[Part::Head],
        Category::Plate => &[Part::SupportSurface],
        Category::Drawer => &[Part::DrawerInterior],
        Category::Food | Category::Case => &[Part::Body],
    }
}

/// Food kinds, in the order instances cycle through them (`food_000` is a lemon).
pub const FOOD_KINDS: [&str; 6] = ["lemon", "orange", "peach", "pear", "potato", "tomato"];

/// The food kind of food instance `index`.
pub fn food_kind(index: usize) -> &'static str {
    FOOD_KINDS[index % FOOD_KINDS.len()]
}

/// Whether cup instance `index` has a handle (three of every four cups do).
pub fn cup_has_handle(index: usize) -> bool {
    index % 4 != 3
}

/// Drawer handle variants, in the order instances cycle through them
/// (`drawer_000` has a bar).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum HandleKind {
    /// A U-shaped bar standing off the drawer front.
    Bar,
    /// One round knob in the middle of the drawer front.
    Knob,
    /// A finger pocket recessed into the drawer front below its top edge.
    Recessed,
}

impl HandleKind {
    pub const ALL: [HandleKind; 3] = [HandleKind::Bar, HandleKind::Knob, HandleKind::Recessed];

    pub fn name(self) -> &'static str {
        match self {
            HandleKind::Bar => "bar",
            HandleKind::Knob => "knob",
            HandleKind::Recessed => "recessed",
        }
    }
}

/// The handle of drawer instance `index`: the variants in turn, so any three
/// consecutive drawers show all of them.
pub fn drawer_handle(index: usize) -> HandleKind {
    HandleKind::ALL[index % HandleKind::ALL.len()]
}

/// Case kinds, in the order instances cycle through them (`case_000` is an eyeglass
/// case).
pub const CASE_KINDS: [&str; 2] = ["eyeglass", "banana"];

/// The case kind of case instance `index`.
pub fn case_kind(index: usize) -> &'static str {
    CASE_KINDS[index % CASE_KINDS.len()]
}

/// Name suffix of a drawer instance's open state.
pub const OPEN_SUFFIX: &str = "_open";

/// Instance `index` of `category`, named e.g. `bottle_007`; deterministic for the seed.
/// A drawer is closed ([`open_instance`] pulls it out).
///
/// Every instance is a watertight, outward-oriented triangle mesh (separate closed
/// components for cup handles, hammer parts and the panels of a drawer cabinet) with
/// one `Part` per triangle, in metres, +z up, origin at the area-weighted surface
/// centroid.
pub fn instance(category: Category, index: usize, seed: u64) -> Result<Mesh> {
    build_instance(category, index, seed, false)
}

/// Drawer instance `index` with its drawer open, named e.g. `drawer_002_open`: the
/// same cabinet, drawer and handle as [`instance`] (the same draws), the drawer pulled
/// out by [`drawer_opening`]. Other categories have no open state (an error).
pub fn open_instance(category: Category, index: usize, seed: u64) -> Result<Mesh> {
    if category != Category::Drawer {
        return Err(Error::Invalid(format!(
            "a {category} has no open state; only drawers open"
        )));
    }
    build_instance(category, index, seed, true)
}

fn build_instance(category: Category, index: usize, seed: u64, open: bool) -> Result<Mesh> {
    let mut rng = Pcg64Mcg::seed_from_u64(instance_seed(category, index, seed));
    let mut b = Builder::default();
    match category {
        Category::Bottle => bottle(&mut b, &mut rng),
        Category::Cup => cup(&mut b, &mut rng, cup_has_handle(index)),
        Category::Bowl => bowl(&mut b, &mut rng),
        Category::Plate => plate(&mut b, &mut rng),
        Category::Hammer => hammer(&mut b, &mut rng, index),
        Category::Food => food(&mut b, &mut rng, food_kind(index)),
        Category::Drawer => {
            let d = DrawerShape::draw(&mut rng, drawer_handle(index));
            drawer(&mut b, &d, if open { d.opening } else { 0.0 });
        }
        Category::Case => case(&mut b, &mut rng, case_kind(index)),
    }
    let suffix = if open { OPEN_SUFFIX } else { "" };
    b.finish(format!("{}_{index:03}{suffix}", category.name()), category)
}

/// How far (metres) drawer instance `index` is pulled out in its open state: drawn
/// per instance, 55-85% of the drawer box's depth, so that the exposed part of the box
/// holds a case laid along the drawer's width.
pub fn drawer_opening(index: usize, seed: u64) -> f64 {
    let mut rng = Pcg64Mcg::seed_from_u64(instance_seed(Category::Drawer, index, seed));
    DrawerShape::draw(&mut rng, drawer_handle(index)).opening
}

/// All instances, category by category in `Category::ALL` order, index order within.
pub fn catalogue(counts: &CatalogueCounts, seed: u64) -> Result<Vec<Mesh>> {
    let mut out = Vec::with_capacity(counts.total());
    for category in Category::ALL {
        for index in 0..counts.get(category) {
            out.push(instance(category, index, seed)?);
        }
    }
    Ok(out)
}

/// Mixes (category, index, seed) so neighbouring instances get unrelated streams.
fn instance_seed(category: Category, index: usize, seed: u64) -> u64 {
    let mut z = seed
        ^ (category.id() as u64 + 1).wrapping_mul(0xA076_1D64_78BD_642F)
        ^ (index as u64 + 1).wrapping_mul(0xE703_7ED1_A0B4_28DB);
    // splitmix64 finaliser
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn uniform(rng: &mut Pcg64Mcg, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// Collects closed components into one mesh.
#[derive(Default)]
struct Builder {
    positions: Vec<DVec3>,
    triangles: Vec<[u32; 3]>,
    parts: Vec<Part>,
}

impl Builder {
    /// Adds one closed component; its winding is flipped if it encloses negative
    /// volume, so every component ends up with outward normals.
    fn component(&mut self, c: Component) {
        let volume: f64 = c
            .triangles
            .iter()
            .map(|t| {
                let [a, b, d] = t.map(|i| c.positions[i as usize]);
                a.dot(b.cross(d))
            })
            .sum();
        let base = self.positions.len() as u32;
        self.positions.extend(c.positions);
        for t in c.triangles {
            let t = if volume < 0.0 { [t[0], t[2], t[1]] } else { t };
            self.triangles.push(t.map(|i| i + base));
        }
        self.parts.extend(c.parts);
    }

    fn finish(self, name: String, category: Category) -> Result<Mesh> {
        let mut mesh = Mesh {
            name,
            category,
            positions: self
                .positions
                .iter()
                .map(|p| p.as_vec3().to_array())
                .collect(),
            triangles: self.triangles,
            triangle_parts: self.parts,
        };
        let c = surface_centroid(&mesh)?;
        // Centre in f64 from the original positions to avoid a second rounding.
        let c = DVec3::from(c.map(f64::from));
        for (out, p) in mesh.positions.iter_mut().zip(&self.positions) {
            *out = (*p - c).as_vec3().to_array();
        }
        validate_mesh(&mesh)?;
        if !is_watertight(&mesh) {
            return Err(Error::Invalid(format!(
                "catalogue mesh '{}' is not watertight (generator bug)",
                mesh.name
            )));
        }
        Ok(mesh)
    }
}

/// One closed piece: vertices, triangles and a part per triangle.
#[derive(Default)]
struct Component {
    positions: Vec<DVec3>,
    triangles: Vec<[u32; 3]>,
    parts: Vec<Part>,
}

impl Component {
    fn map(mut self, f: impl Fn(DVec3) -> DVec3) -> Component {
        for p in &mut self.positions {
            *p = f(*p);
        }
        self
    }
}

/// A closed profile in the (r, z) half-plane from a point on the axis to another,
/// traversed with the outside of the solid on the right; one part per segment.
struct Profile {
    points: Vec<(f64, f64)>,
    parts: Vec<Part>,
}

impl Profile {
    fn new(r: f64, z: f64) -> Profile {
        Profile {
            points: vec![(r, z)],
            parts: Vec::new(),
        }
    }

    fn last(&self) -> (f64, f64) {
        *self.points.last().unwrap()
    }

    /// Straight segment, split into pieces no longer than `step`.
    fn line_to(&mut self, r: f64, z: f64, part: Part, step: f64) -> &mut Self {
        let (r0, z0) = self.last();
        let pieces = ((r - r0).hypot(z - z0) / step).ceil().max(1.0) as usize;
        for k in 1..=pieces {
            let s = k as f64 / pieces as f64;
            self.points.push((r0 + (r - r0) * s, z0 + (z - z0) * s));
            self.parts.push(part);
        }
        self
    }

    /// Curve through `f(s)` for s in (0, 1], `pieces` segments; f(0) must be `last()`.
    fn curve(&mut self, pieces: usize, part: Part, f: impl Fn(f64) -> (f64, f64)) -> &mut Self {
        for k in 1..=pieces {
            self.points.push(f(k as f64 / pieces as f64));
            self.parts.push(part);
        }
        self
    }

    /// Surface of revolution about +z with `segments` around; the first and last
    /// points must lie on the axis (r = 0) and become single pole vertices.
    fn revolve(&self, segments: usize) -> Component {
        let n = segments as u32;
        let mut c = Component::default();
        let mut ring_start = Vec::with_capacity(self.points.len());
        for (i, &(r, z)) in self.points.iter().enumerate() {
            ring_start.push(c.positions.len() as u32);
            let pole = i == 0 || i + 1 == self.points.len();
            if pole {
                c.positions.push(DVec3::new(0.0, 0.0, z));
            } else {
                for j in 0..segments {
                    let a = std::f64::consts::TAU * j as f64 / segments as f64;
                    c.positions.push(DVec3::new(r * a.cos(), r * a.sin(), z));
                }
            }
        }
        let last = self.points.len() - 1;
        let at = |i: usize, j: u32| -> u32 {
            if i == 0 || i == last {
                ring_start[i]
            } else {
                ring_start[i] + j % n
            }
        };
        for (i, &part) in self.parts.iter().enumerate() {
            for j in 0..n {
                let (a, b, cc, d) = (at(i, j), at(i, j + 1), at(i + 1, j + 1), at(i + 1, j));
                // Quad a-b-c-d; with the outside on the profile's right this winding
                // points the normals outward. Pole rows collapse to one triangle.
                if i != 0 {
                    c.triangles.push([a, b, d]);
                    c.parts.push(part);
                }
                if i + 1 != last {
                    c.triangles.push([b, cc, d]);
                    c.parts.push(part);
                }
            }
        }
        c
    }
}

/// A tube of radius `radius` along `path` (in the xz plane), capped at both ends.
fn tube(path: &[DVec3], radius: f64, around: usize, part: Part) -> Component {
    let mut c = Component::default();
    let m = around as u32;
    let binormal = DVec3::Y;
    for (k, &p) in path.iter().enumerate() {
        let prev = path[k.saturating_sub(1)];
        let next = path[(k + 1).min(path.len() - 1)];
        let tangent = (next - prev).normalize();
        let normal = binormal.cross(tangent).normalize();
        for a in 0..around {
            let angle = std::f64::consts::TAU * a as f64 / around as f64;
            c.positions
                .push(p + radius * (angle.cos() * normal + angle.sin() * binormal));
        }
    }
    let rings = path.len() as u32;
    let at = |k: u32, a: u32| k * m + a % m;
    for k in 0..rings - 1 {
        for a in 0..m {
            let (p, q, r, s) = (at(k, a), at(k, a + 1), at(k + 1, a + 1), at(k + 1, a));
            c.triangles.push([p, q, s]);
            c.triangles.push([q, r, s]);
        }
    }
    let start = c.positions.len() as u32;
    c.positions.push(path[0]);
    let end = start + 1;
    c.positions.push(path[path.len() - 1]);
    for a in 0..m {
        c.triangles.push([start, at(0, a + 1), at(0, a)]);
        c.triangles
            .push([end, at(rings - 1, a), at(rings - 1, a + 1)]);
    }
    c.parts = vec![part; c.triangles.len()];
    c
}

/// A hexahedron from its 8 corners (index bits: x = 1, y = 2, z = 4 of a unit cube),
/// each face split into `split` x `split` quads.
fn hexahedron(corners: [DVec3; 8], split: usize, part: Part) -> Component {
    hexahedron_faces(corners, split, [part; 6])
}

/// [`hexahedron`] with a part per face, in the order -x, +x, -y, +y, -z, +z (of the
/// unit cube the corners map).
fn hexahedron_faces(corners: [DVec3; 8], split: usize, parts: [Part; 6]) -> Component {
    let trilinear = |u: f64, v: f64, w: f64| {
        let mut p = DVec3::ZERO;
        for (i, corner) in corners.iter().enumerate() {
            let fx = if i & 1 != 0 { u } else { 1.0 - u };
            let fy = if i & 2 != 0 { v } else { 1.0 - v };
            let fz = if i & 4 != 0 { w } else { 1.0 - w };
            p += *corner * (fx * fy * fz);
        }
        p
    };
    // Vertices are shared through a grid key so faces meet along closed edges.
    let s = split as i64;
    let mut index: std::collections::HashMap<(i64, i64, i64), u32> = Default::default();
    let mut c = Component::default();
    let mut face_parts = Vec::new();
    let mut vertex = |c: &mut Component, key: (i64, i64, i64)| -> u32 {
        *index.entry(key).or_insert_with(|| {
            c.positions.push(trilinear(
                key.0 as f64 / s as f64,
                key.1 as f64 / s as f64,
                key.2 as f64 / s as f64,
            ));
            c.positions.len() as u32 - 1
        })
    };
    // Each face: fixed axis and side, and two in-plane axes ordered so that
    // (u x v) points outward for side 1; side 0 swaps them.
    for axis in 0..3 {
        for side in [0, s] {
            let (ua, va) = ((axis + 1) % 3, (axis + 2) % 3);
            for i in 0..s {
                for j in 0..s {
                    let key = |di: i64, dj: i64| {
                        let mut k = [0i64; 3];
                        k[axis] = side;
                        k[ua] = i + di;
                        k[va] = j + dj;
                        (k[0], k[1], k[2])
                    };
                    let q = [key(0, 0), key(1, 0), key(1, 1), key(0, 1)].map(|k| vertex(&mut c, k));
                    if side == s {
                        c.triangles.push([q[0], q[1], q[2]]);
                        c.triangles.push([q[0], q[2], q[3]]);
                    } else {
                        c.triangles.push([q[0], q[2], q[1]]);
                        c.triangles.push([q[0], q[3], q[2]]);
                    }
                    let part = parts[2 * axis + usize::from(side == s)];
                    face_parts.extend([part, part]);
                }
            }
        }
    }
    c.parts = face_parts;
    c
}

/// Axis-aligned box [lo, hi] as a hexahedron.
fn cuboid(lo: DVec3, hi: DVec3, split: usize, part: Part) -> Component {
    cuboid_faces(lo, hi, split, [part; 6])
}

/// [`cuboid`] with a part per face (-x, +x, -y, +y, -z, +z).
fn cuboid_faces(lo: DVec3, hi: DVec3, split: usize, parts: [Part; 6]) -> Component {
    let corners = std::array::from_fn(|i| {
        DVec3::new(
            if i & 1 != 0 { hi.x } else { lo.x },
            if i & 2 != 0 { hi.y } else { lo.y },
            if i & 4 != 0 { hi.z } else { lo.z },
        )
    });
    hexahedron_faces(corners, split, parts)
}

/// Closed bottle of revolution: bottom, body, shoulder, neck and a short open neck
/// hole (wall thickness at the lip) whose top `BOTTLE_MOUTH_BAND` of the height plus
/// the rim is the mouth.
fn bottle(b: &mut Builder, rng: &mut Pcg64Mcg) {
    let height = uniform(rng, 0.18, 0.30);
    let body_r = uniform(rng, 0.028, 0.045);
    let neck_r = uniform(rng, 0.011, 0.016);
    let neck_len = uniform(rng, 0.03, 0.055);
    let shoulder_h = uniform(rng, 0.03, 0.06);
    let wall = uniform(rng, 0.002, 0.0035);
    let waist = if rng.random_bool(0.4) {
        uniform(rng, 0.03, 0.1)
    } else {
        0.0
    };
    let bevel = 0.004;
    let body_h = height - neck_len - shoulder_h;
    let mouth = BOTTLE_MOUTH_BAND * height;
    let hole = (mouth + uniform(rng, 0.004, 0.012)).min(neck_len - 0.003);
    let body_radius = |z: f64| body_r * (1.0 - waist * (std::f64::consts::PI * z / body_h).sin());
    let step = 0.005;
    let mut p = Profile::new(0.0, 0.0);
    p.line_to(body_r - bevel, 0.0, Part::Other, step).line_to(
        body_radius(bevel),
        bevel,
        Part::Body,
        step,
    );
    let pieces = ((body_h - bevel) / step).ceil() as usize;
    p.curve(pieces, Part::Body, |s| {
        let z = bevel + (body_h - bevel) * s;
        (body_radius(z), z)
    });
    let top_r = body_radius(body_h);
    p.curve(16, Part::Shoulder, |s| {
        let r = neck_r + (top_r - neck_r) * 0.5 * (1.0 + (std::f64::consts::PI * s).cos());
        (r, body_h + shoulder_h * s)
    });
    p.line_to(neck_r, height, Part::Neck, step)
        .line_to(neck_r - wall, height, Part::Mouth, step)
        .line_to(neck_r - wall, height - mouth, Part::Mouth, 0.003)
        .line_to(neck_r - wall, height - hole, Part::Neck, 0.003)
        .line_to(0.0, height - hole, Part::Neck, step);
    b.component(p.revolve(56));
}

/// Outer wall radius of a cup at height z: linear from `bottom` to `top`.
fn lerp(a: f64, b: f64, s: f64) -> f64 {
    a + (b - a) * s
}

/// Open cup with wall thickness; optional C-shaped handle as a second closed component
/// whose ends are buried in the wall.
fn cup(b: &mut Builder, rng: &mut Pcg64Mcg, handle: bool) {
    let height = uniform(rng, 0.08, 0.12);
    let top_r = uniform(rng, 0.033, 0.045);
    let bottom_r = top_r * uniform(rng, 0.75, 1.0);
    let wall = uniform(rng, 0.003, 0.005);
    let floor = uniform(rng, 0.005, 0.008);
    let bevel = 0.003;
    let radius = |z: f64| lerp(bottom_r, top_r, z / height);
    let mouth_z = height * (1.0 - CONTAINER_MOUTH_BAND);
    let step = 0.004;
    let mut p = Profile::new(0.0, 0.0);
    p.line_to(radius(0.0) - bevel, 0.0, Part::Other, step)
        .line_to(radius(bevel), bevel, Part::Body, step)
        .line_to(top_r, height, Part::Body, step)
        .line_to(top_r - wall, height, Part::Mouth, step)
        .line_to(radius(mouth_z) - wall, mouth_z, Part::Mouth, 0.003)
        .line_to(
            radius(floor + bevel) - wall,
            floor + bevel,
            Part::Other,
            step,
        )
        .line_to(radius(floor) - wall - bevel, floor, Part::Other, step)
        .line_to(0.0, floor, Part::Other, step);
    b.component(p.revolve(56));
    if handle {
        let z_low = height * uniform(rng, 0.2, 0.3);
        let z_high = height * uniform(rng, 0.65, 0.75);
        let reach = uniform(rng, 0.02, 0.03);
        let thickness = uniform(rng, 0.004, 0.006);
        // Horizontal at both ends (buried half a wall deep), vertical at the far side.
        let path: Vec<DVec3> = (0..=40)
            .map(|k| {
                let u = k as f64 / 40.0;
                let z = z_low + (z_high - z_low) * 0.5 * (1.0 - (std::f64::consts::PI * u).cos());
                let x = radius(z) - 0.5 * wall + reach * (std::f64::consts::PI * u).sin();
                DVec3::new(x, 0.0, z)
            })
            .collect();
        b.component(tube(&path, thickness, 16, Part::Handle));
    }
}

/// Open bowl: elliptic outer and inner walls, flat foot; rim plus the inner wall
/// within the top `CONTAINER_MOUTH_BAND` of the height is the mouth.
fn bowl(b: &mut Builder, rng: &mut Pcg64Mcg) {
    use std::f64::consts::FRAC_PI_2;
    let top_r = 0.5 * uniform(rng, 0.12, 0.20);
    let depth = top_r * uniform(rng, 0.7, 1.0);
    let wall = uniform(rng, 0.003, 0.005);
    let foot_r = top_r * uniform(rng, 0.35, 0.5);
    // Outer wall: ellipse centred on the axis at the rim height, cut flat at the foot.
    let theta0 = (foot_r / top_r).asin();
    let cut = depth * (1.0 - theta0.cos());
    let height = depth - cut;
    let floor = uniform(rng, 0.005, 0.008);
    let (inner_a, inner_b) = (top_r - wall, height - floor);
    let mouth_z = height * (1.0 - CONTAINER_MOUTH_BAND);
    let theta_mouth = ((height - mouth_z) / inner_b).acos();
    let mut p = Profile::new(0.0, 0.0);
    p.line_to(foot_r, 0.0, Part::Other, 0.006);
    p.curve(28, Part::Body, |s| {
        let t = theta0 + (FRAC_PI_2 - theta0) * s;
        (top_r * t.sin(), depth * (1.0 - t.cos()) - cut)
    });
    p.line_to(inner_a, height, Part::Mouth, 0.004);
    p.curve(6, Part::Mouth, |s| {
        let t = FRAC_PI_2 + (theta_mouth - FRAC_PI_2) * s;
        (inner_a * t.sin(), height - inner_b * t.cos())
    });
    p.curve(24, Part::Other, |s| {
        let t = theta_mouth * (1.0 - s);
        (inner_a * t.sin(), height - inner_b * t.cos())
    });
    // The last point is on the axis; `curve` ends exactly at t = 0.
    let last = p.points.len() - 1;
    p.points[last].0 = 0.0;
    b.component(p.revolve(64));
}

/// Rimmed plate: recessed underside with a foot ring, sloped well, flat rim; the flat
/// upper inner disc is the support surface, everything else `Other`.
fn plate(b: &mut Builder, rng: &mut Pcg64Mcg) {
    let radius = 0.5 * uniform(rng, 0.18, 0.28);
    let inner_r = radius * uniform(rng, 0.55, 0.7);
    let rim_w = radius * uniform(rng, 0.05, 0.09);
    let slope = uniform(rng, 24.0f64, 38.0).to_radians();
    let thickness = uniform(rng, 0.004, 0.006);
    let foot_h = uniform(rng, 0.003, 0.005);
    let foot_r = radius * uniform(rng, 0.38, 0.48);
    let foot_w = 0.004;
    let run = radius - rim_w - inner_r;
    let rise = run * slope.tan();
    let top = foot_h + thickness + rise;
    let step = 0.006;
    let mut p = Profile::new(0.0, foot_h);
    p.line_to(foot_r, foot_h, Part::Other, step)
        .line_to(foot_r, 0.0, Part::Other, step)
        .line_to(foot_r + foot_w, 0.0, Part::Other, step)
        .line_to(inner_r, foot_h, Part::Other, step)
        .line_to(radius - rim_w, top - thickness, Part::Other, step)
        .line_to(radius, top - thickness, Part::Other, step)
        .line_to(radius, top, Part::Other, step)
        .line_to(radius - rim_w, top, Part::Other, step)
        .line_to(inner_r, foot_h + thickness, Part::Other, step)
        .line_to(0.0, foot_h + thickness, Part::SupportSurface, step);
    b.component(p.revolve(64));
}

/// Hammer lying along +x: handle from x = 0, head at the +x end spanning y (striking
/// face towards +y); head cylinder or box, some with a claw towards -y. Instance
/// `index` picks the shape: head kind `index % 4`, box handle when `(index / 4)` is odd.
fn hammer(b: &mut Builder, rng: &mut Pcg64Mcg, index: usize) {
    let length = uniform(rng, 0.25, 0.35);
    let head_span = uniform(rng, 0.09, 0.13);
    let cylinder_head = index % 2 == 1;
    let claw = index % 4 >= 2;
    let box_handle = (index / 4) % 2 == 1;
    let (head_x0, head_half_z);
    if cylinder_head {
        let r = uniform(rng, 0.012, 0.017);
        head_x0 = length - 2.0 * r;
        head_half_z = r;
        let centre_x = length - r;
        let mut p = Profile::new(0.0, -0.5 * head_span);
        p.line_to(r, -0.5 * head_span, Part::Head, 0.005)
            .line_to(r, 0.5 * head_span, Part::Head, 0.006)
            .line_to(0.0, 0.5 * head_span, Part::Head, 0.005);
        // Revolution axis z -> y (cyclic permutation, orientation kept).
        b.component(p.revolve(32).map(|q| DVec3::new(q.y + centre_x, q.z, q.x)));
    } else {
        let width = uniform(rng, 0.025, 0.038);
        head_half_z = 0.5 * uniform(rng, 0.022, 0.032);
        head_x0 = length - width;
        b.component(cuboid(
            DVec3::new(head_x0, -0.5 * head_span, -head_half_z),
            DVec3::new(length, 0.5 * head_span, head_half_z),
            8,
            Part::Head,
        ));
    }
    if claw {
        let claw_len = uniform(rng, 0.03, 0.045);
        let drop = uniform(rng, 0.008, 0.018);
        let (x0, x1) = (head_x0 + 0.003, length - 0.003);
        let inner_y = -0.5 * head_span + 0.004;
        let outer_y = -0.5 * head_span - claw_len;
        let zs = 0.8 * head_half_z;
        let tip_h = 0.003;
        let shrink = 0.25 * (x1 - x0);
        let corners = std::array::from_fn(|i| {
            let far = i & 2 == 0; // y bit clear = the far (outer) end, which is smaller
            let xi = if i & 1 != 0 { x1 } else { x0 };
            let zi = if i & 4 != 0 { 1.0 } else { -1.0 };
            if far {
                DVec3::new(
                    xi + if i & 1 != 0 { -shrink } else { shrink },
                    outer_y,
                    -drop + zi * tip_h,
                )
            } else {
                DVec3::new(xi, inner_y, zi * zs)
            }
        });
        b.component(hexahedron(corners, 3, Part::Head));
    }
    let handle_r = uniform(rng, 0.011, 0.016).min(if cylinder_head {
        0.8 * head_half_z
    } else {
        head_half_z - 0.002
    });
    // Buried 1 mm in the head, more for a round head so no gap shows at the sides;
    // little hidden geometry, since hidden triangles still carry the `Handle` label.
    let bury = if cylinder_head {
        head_half_z - (head_half_z.powi(2) - handle_r.powi(2)).sqrt() + 0.001
    } else {
        0.001
    };
    let handle_end = head_x0 + bury;
    if box_handle {
        let half_y = handle_r * 0.8;
        let half_z = handle_r;
        b.component(cuboid(
            DVec3::new(0.0, -half_y, -half_z),
            DVec3::new(handle_end, half_y, half_z),
            12,
            Part::Handle,
        ));
    } else {
        let grip = uniform(rng, 0.0, 0.12);
        let r_at = |x: f64| handle_r * (1.0 + grip * (std::f64::consts::PI * x / handle_end).sin());
        let mut p = Profile::new(0.0, 0.0);
        p.line_to(0.9 * r_at(0.0), 0.0, Part::Handle, 0.005);
        p.line_to(r_at(0.004), 0.004, Part::Handle, 0.005);
        let pieces = ((handle_end - 0.004) / 0.006).ceil() as usize;
        p.curve(pieces, Part::Handle, |s| {
            let x = 0.004 + (handle_end - 0.004) * s;
            (r_at(x), x)
        });
        p.line_to(0.0, handle_end, Part::Handle, 0.005);
        // Revolution axis z -> x.
        b.component(p.revolve(24).map(|q| DVec3::new(q.z, q.x, q.y)));
    }
}

/// Food: a subdivided icosahedron deformed radially (star-shaped, so it stays a
/// simple closed surface) per kind, then scaled to a kind-specific largest size.
fn food(b: &mut Builder, rng: &mut Pcg64Mcg, kind: &str) {
    let mut c = icosphere(4);
    // Low-frequency random bumps; `amp` is the relative radius change.
    let bumps: Vec<(DVec3, f64, f64, f64)> = (0..8)
        .map(|_| {
            let dir = DVec3::new(
                uniform(rng, -1.0, 1.0),
                uniform(rng, -1.0, 1.0),
                uniform(rng, -1.0, 1.0),
            )
            .normalize_or(DVec3::X);
            (
                dir,
                uniform(rng, 1.0, 3.0),
                uniform(rng, 0.0, 6.3),
                uniform(rng, 0.5, 1.0),
            )
        })
        .collect();
    let noise = |d: DVec3| -> f64 {
        bumps
            .iter()
            .map(|(w, f, phase, a)| a * (f * d.dot(*w) + phase).cos())
            .sum::<f64>()
            / bumps.len() as f64
    };
    let (size_lo, size_hi) = match kind {
        "lemon" => (0.07, 0.095),
        "orange" => (0.07, 0.095),
        "peach" => (0.06, 0.08),
        "pear" => (0.08, 0.10),
        "potato" => (0.07, 0.10),
        _ => (0.05, 0.075), // tomato
    };
    let lobes = rng.random_range(4..7) as f64;
    let lobe_phase = uniform(rng, 0.0, 6.3);
    let crease =
        DVec3::new(uniform(rng, -1.0, 1.0), uniform(rng, -1.0, 1.0), 0.0).normalize_or(DVec3::X);
    let (stretch, flatten) = match kind {
        "lemon" => (uniform(rng, 1.3, 1.5), uniform(rng, 0.95, 1.0)),
        "pear" => (uniform(rng, 1.35, 1.6), 1.0),
        "potato" => (uniform(rng, 1.3, 1.7), uniform(rng, 0.7, 0.85)),
        "tomato" => (1.0, uniform(rng, 0.7, 0.82)),
        "orange" => (1.0, uniform(rng, 0.92, 1.0)),
        _ => (1.0, uniform(rng, 0.9, 1.0)), // peach
    };
    let tip = uniform(rng, 0.12, 0.2);
    let neck = uniform(rng, 0.35, 0.5);
    let amp = match kind {
        "potato" => uniform(rng, 0.08, 0.14),
        "orange" | "lemon" => uniform(rng, 0.01, 0.03),
        _ => uniform(rng, 0.02, 0.04),
    };
    for p in &mut c.positions {
        let d = p.normalize();
        let mut r = 1.0 + amp * noise(d);
        let mut q;
        match kind {
            "lemon" => {
                // Pointed ends along x.
                r *= 1.0 + tip * d.x.abs().powi(12);
                q = d * r;
                q.x *= stretch;
            }
            "pear" => {
                q = d * r;
                q.z *= stretch;
                // Narrow upper part: xy shrinks smoothly above the bulb (a bijection
                // of each horizontal plane, so no self-intersection).
                let s = ((q.z + 0.1) / (stretch + 0.1)).clamp(0.0, 1.0);
                let shrink = 1.0 - neck * s * s * (3.0 - 2.0 * s);
                q.x *= shrink;
                q.y *= shrink;
            }
            "potato" => {
                q = d * r;
                q.x *= stretch;
            }
            "tomato" => {
                let phi = d.y.atan2(d.x);
                r *= 1.0 + 0.05 * (lobes * phi + lobe_phase).cos() * (1.0 - d.z * d.z);
                // Dimple at the stem.
                r *= 1.0 - 0.1 * (-(1.0 - d.z) / 0.08).exp();
                q = d * r;
            }
            "peach" => {
                // A shallow groove along one meridian plane, upper half.
                let g = d.dot(crease);
                r *= 1.0 - 0.05 * (-(g * g) / 0.006).exp() * d.z.max(0.0).sqrt();
                q = d * r;
            }
            _ => q = d * r,
        }
        q.z *= flatten;
        *p = q;
    }
    // Scale so the largest side has the drawn real size.
    let (lo, hi) = c.positions.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    let scale = uniform(rng, size_lo, size_hi) / (hi - lo).max_element();
    let c = c.map(|p| p * scale);
    b.component(c);
}

/// Unit icosphere with `levels` midpoint subdivisions (20 * 4^levels triangles).
fn icosphere(levels: usize) -> Component {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut positions: Vec<DVec3> = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| DVec3::new(x, y, z).normalize())
    .collect();
    let mut triangles: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut midpoints: std::collections::HashMap<(u32, u32), u32> = Default::default();
        let mut mid = |a: u32, b: u32, positions: &mut Vec<DVec3>| -> u32 {
            *midpoints.entry((a.min(b), a.max(b))).or_insert_with(|| {
                positions.push(((positions[a as usize] + positions[b as usize]) * 0.5).normalize());
                positions.len() as u32 - 1
            })
        };
        let mut next = Vec::with_capacity(triangles.len() * 4);
        for [a, b, c] in triangles {
            let ab = mid(a, b, &mut positions);
            let bc = mid(b, c, &mut positions);
            let ca = mid(c, a, &mut positions);
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        triangles = next;
    }
    let parts = vec![Part::Body; triangles.len()];
    Component {
        positions,
        triangles,
        parts,
    }
}

/// Faces of a cuboid: -x, +x, -y, +y, -z, +z ([`cuboid_faces`]).
const NEG_X: usize = 0;
const POS_X: usize = 1;
const NEG_Y: usize = 2;
const POS_Y: usize = 3;
const NEG_Z: usize = 4;
const POS_Z: usize = 5;

/// `part` on every face but those in `faces`, which get `other`.
fn faces_with(part: Part, faces: &[usize], other: Part) -> [Part; 6] {
    let mut out = [part; 6];
    for &f in faces {
        out[f] = other;
    }
    out
}

/// The drawn sizes of a drawer cabinet (metres; front towards +y, floor at z = 0).
struct DrawerShape {
    width: f64,
    depth: f64,
    height: f64,
    /// Cabinet panel thickness.
    panel: f64,
    /// Drawer front thickness.
    front: f64,
    /// Drawer box wall and floor thickness.
    wall: f64,
    /// Drawer box wall height as a share of the front's height.
    box_share: f64,
    /// How far the open state pulls the drawer out.
    opening: f64,
    handle: HandleKind,
    /// Handle sizes: bar length, stand-off and radius; knob radius and reach; pocket
    /// width, height and depth (each variant reads its own).
    handle_size: [f64; 3],
}

/// Gap between the drawer front and the cabinet opening.
const DRAWER_GAP: f64 = 0.003;
/// Clearance behind the drawer box when closed.
const DRAWER_BACK_CLEARANCE: f64 = 0.01;

impl DrawerShape {
    /// Every instance draws the same values in the same order, whatever its handle,
    /// so the closed and open meshes of one instance share them.
    fn draw(rng: &mut Pcg64Mcg, handle: HandleKind) -> DrawerShape {
        let width = uniform(rng, 0.36, 0.52);
        let depth = uniform(rng, 0.36, 0.46);
        let height = uniform(rng, 0.16, 0.24);
        let panel = uniform(rng, 0.012, 0.018);
        let front = uniform(rng, 0.016, 0.022);
        let wall = uniform(rng, 0.008, 0.012);
        let box_share = uniform(rng, 0.7, 0.85);
        let box_depth = depth - front - panel - DRAWER_BACK_CLEARANCE;
        let opening = box_depth * uniform(rng, 0.55, 0.85);
        let handle_size = [
            uniform(rng, 0.0, 1.0),
            uniform(rng, 0.0, 1.0),
            uniform(rng, 0.0, 1.0),
        ];
        let lerp3 = |lo: [f64; 3], hi: [f64; 3]| {
            std::array::from_fn(|i| lo[i] + (hi[i] - lo[i]) * handle_size[i])
        };
        let handle_size = match handle {
            HandleKind::Bar => lerp3([0.10, 0.03, 0.006], [0.18, 0.04, 0.009]),
            HandleKind::Knob => lerp3([0.016, 0.025, 0.0], [0.024, 0.035, 0.0]),
            HandleKind::Recessed => lerp3([0.10, 0.03, 0.008], [0.14, 0.04, 0.011]),
        };
        DrawerShape {
            width,
            depth,
            height,
            panel,
            front,
            wall,
            box_share,
            opening,
            handle,
            handle_size,
        }
    }
}

/// A cabinet of five panels (`Body`) with one inset drawer pulled out by `opening`
/// metres: a front with its handle, and a box (floor, side walls, back wall). The
/// inner faces of the box and the inner face of the front are `DrawerInterior` where
/// they lie in front of the cabinet (the part an open drawer exposes, which holds what
/// is put in), `Other` behind it; so a closed drawer has no `DrawerInterior`. The
/// floor and side walls are split at the cabinet front for that. Every piece is a
/// closed cuboid (the pieces touch, as a cup handle is buried in its wall).
fn drawer(b: &mut Builder, d: &DrawerShape, opening: f64) {
    let v = DVec3::new;
    let (w, dp, h, t) = (d.width, d.depth, d.height, d.panel);
    let body = Part::Body;
    // Carcass: bottom, top, sides, back; open at y = depth.
    b.component(cuboid(v(0.0, 0.0, 0.0), v(w, dp, t), 4, body));
    b.component(cuboid(v(0.0, 0.0, h - t), v(w, dp, h), 4, body));
    b.component(cuboid(v(0.0, 0.0, t), v(t, dp, h - t), 4, body));
    b.component(cuboid(v(w - t, 0.0, t), v(w, dp, h - t), 4, body));
    b.component(cuboid(v(t, 0.0, t), v(w - t, t, h - t), 4, body));
    // The drawer, in its own placement along +y.
    let (x0, x1) = (t + DRAWER_GAP, w - t - DRAWER_GAP);
    let (z0, z1) = (t + DRAWER_GAP, h - t - DRAWER_GAP);
    let front_back = dp - d.front + opening;
    let front_face = dp + opening;
    let box_back = t + DRAWER_BACK_CLEARANCE + opening;
    let box_top = z0 + d.box_share * (z1 - z0);
    let inner = |y: f64| {
        if y > dp {
            Part::DrawerInterior
        } else {
            Part::Other
        }
    };
    // Floor and side walls: one piece behind the cabinet front, one in front of it.
    let mut cuts = vec![box_back];
    if front_back > dp {
        cuts.push(dp);
    }
    cuts.push(front_back);
    for pair in cuts.windows(2) {
        let (ya, yb) = (pair[0], pair[1]);
        let interior = inner(0.5 * (ya + yb));
        b.component(cuboid_faces(
            v(x0, ya, z0),
            v(x1, yb, z0 + d.wall),
            4,
            faces_with(body, &[POS_Z], interior),
        ));
        b.component(cuboid_faces(
            v(x0, ya, z0 + d.wall),
            v(x0 + d.wall, yb, box_top),
            3,
            faces_with(body, &[POS_X], interior),
        ));
        b.component(cuboid_faces(
            v(x1 - d.wall, ya, z0 + d.wall),
            v(x1, yb, box_top),
            3,
            faces_with(body, &[NEG_X], interior),
        ));
    }
    b.component(cuboid_faces(
        v(x0 + d.wall, box_back, z0 + d.wall),
        v(x1 - d.wall, box_back + d.wall, box_top),
        3,
        faces_with(body, &[POS_Y], inner(box_back + d.wall)),
    ));
    let front_inner = inner(front_back);
    let floor_top = z0 + d.wall;
    let xc = 0.5 * (x0 + x1);
    let zc = 0.5 * (z0 + z1);
    match d.handle {
        HandleKind::Bar | HandleKind::Knob => {
            // The front's inner face below the floor's top is hidden by the floor, so
            // the exposed interior starts at the floor's top (the contain rule stands
            // the case on the interior's lowest point).
            b.component(cuboid_faces(
                v(x0, front_back, z0),
                v(x1, front_face, floor_top),
                4,
                faces_with(body, &[NEG_Y], Part::Other),
            ));
            b.component(cuboid_faces(
                v(x0, front_back, floor_top),
                v(x1, front_face, z1),
                4,
                faces_with(body, &[NEG_Y], front_inner),
            ));
            // Handles are made in a local frame (u across, along the front; v
            // outward from it) and placed on the front's centre; the builder fixes
            // the winding of the mirrored frame.
            let place = |q: DVec3| v(xc + q.x, front_face + q.z, zc + q.y);
            if d.handle == HandleKind::Bar {
                let [length, reach, radius] = d.handle_size;
                b.component(tube(&bar_path(length, reach), radius, 12, Part::Handle).map(place));
            } else {
                let [radius, reach, _] = d.handle_size;
                b.component(knob(radius, reach).revolve(24).map(place));
            }
        }
        HandleKind::Recessed => {
            let [pw, ph, pd] = d.handle_size;
            let (qx0, qx1) = (xc - 0.5 * pw, xc + 0.5 * pw);
            let qz1 = z1 - 0.015;
            let qz0 = qz1 - ph;
            let handle = Part::Handle;
            let front = |lo: DVec3, hi: DVec3, pocket: &[usize]| {
                let mut faces = faces_with(body, &[NEG_Y], front_inner);
                for &f in pocket {
                    faces[f] = handle;
                }
                cuboid_faces(lo, hi, 3, faces)
            };
            // Four blocks around the pocket and the pocket's back plate; the faces
            // towards the pocket are the handle (the top one is where fingers pull).
            b.component(cuboid_faces(
                v(x0, front_back, z0),
                v(x1, front_face, floor_top),
                3,
                faces_with(body, &[NEG_Y], Part::Other),
            ));
            for (lo, hi, pocket) in [
                (v(x0, front_back, floor_top), v(x1, front_face, qz0), POS_Z),
                (v(x0, front_back, qz1), v(x1, front_face, z1), NEG_Z),
                (v(x0, front_back, qz0), v(qx0, front_face, qz1), POS_X),
                (v(qx1, front_back, qz0), v(x1, front_face, qz1), NEG_X),
                (v(qx0, front_back, qz0), v(qx1, front_face - pd, qz1), POS_Y),
            ] {
                b.component(front(lo, hi, &[pocket]));
            }
        }
    }
}

/// A bar handle's centre line in the local (u, 0, v) plane: two posts buried 3 mm in
/// the front, out to `reach`, and the grip between them, with rounded corners.
fn bar_path(length: f64, reach: f64) -> Vec<DVec3> {
    use std::f64::consts::FRAC_PI_2;
    let half = 0.5 * length;
    let bend = 0.3 * reach;
    let mut path = vec![DVec3::new(-half, 0.0, -0.003)];
    path.push(DVec3::new(-half, 0.0, reach - bend));
    for k in 1..=6 {
        let a = FRAC_PI_2 * k as f64 / 6.0;
        path.push(DVec3::new(
            -half + bend * (1.0 - a.cos()),
            0.0,
            reach - bend + bend * a.sin(),
        ));
    }
    let grip = 8;
    for k in 1..grip {
        let s = k as f64 / grip as f64;
        path.push(DVec3::new(
            -half + bend + (length - 2.0 * bend) * s,
            0.0,
            reach,
        ));
    }
    for k in 0..=6 {
        let a = FRAC_PI_2 * k as f64 / 6.0;
        path.push(DVec3::new(
            half - bend + bend * a.sin(),
            0.0,
            reach - bend + bend * a.cos(),
        ));
    }
    path.push(DVec3::new(half, 0.0, -0.003));
    path
}

/// A knob's profile about its axis (local v = the profile's z): a stem buried 3 mm in
/// the front, then a rounded cap of `radius` reaching `reach` out.
fn knob(radius: f64, reach: f64) -> Profile {
    use std::f64::consts::FRAC_PI_2;
    let stem = 0.4 * radius;
    let cap = 0.45 * reach;
    let neck = reach - cap;
    let mut p = Profile::new(0.0, -0.003);
    p.line_to(stem, -0.003, Part::Handle, 0.004)
        .line_to(stem, neck, Part::Handle, 0.004)
        .line_to(radius, neck + 0.3 * cap, Part::Handle, 0.004);
    p.curve(10, Part::Handle, |s| {
        let a = FRAC_PI_2 * s;
        (radius * a.cos(), neck + 0.3 * cap + 0.7 * cap * a.sin())
    });
    let last = p.points.len() - 1;
    p.points[last].0 = 0.0;
    p
}

/// An elongated case lying along x, all `Body`: a superellipsoid (rounded ends and
/// edges, flat-ish sides) from a subdivided icosahedron, star-shaped so it stays a
/// simple closed surface. Eyeglass cases are straight, banana cases longer, taller and
/// bent upwards at the ends.
fn case(b: &mut Builder, rng: &mut Pcg64Mcg, kind: &str) {
    let (length, width, height, exponent, bend) = if kind == "eyeglass" {
        (
            uniform(rng, 0.145, 0.175),
            uniform(rng, 0.05, 0.065),
            uniform(rng, 0.032, 0.045),
            uniform(rng, 3.0, 4.0),
            0.0,
        )
    } else {
        (
            uniform(rng, 0.19, 0.22),
            uniform(rng, 0.055, 0.07),
            uniform(rng, 0.045, 0.06),
            uniform(rng, 2.5, 3.2),
            uniform(rng, 0.8, 1.4),
        )
    };
    let half = DVec3::new(0.5 * length, 0.5 * width, 0.5 * height);
    let c = icosphere(4).map(|d| {
        let a = d.abs() / half;
        let r =
            (a.x.powf(exponent) + a.y.powf(exponent) + a.z.powf(exponent)).powf(-1.0 / exponent);
        let mut q = d * r;
        // Bending lifts the ends by `bend * x^2`: a shear of each vertical line,
        // which keeps the surface simple.
        q.z += bend * q.x * q.x;
        q
    });
    b.component(c);
}
