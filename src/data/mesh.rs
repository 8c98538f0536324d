//! Triangle meshes with per-triangle part labels, and labelled point clouds.
//!
//! Units are metres. A part label says which piece of the object a triangle (or
//! a sampled point) belongs to; the function labels of a scene are derived from
//! parts by `Part::role` rules, never stored on the mesh.

use serde::{Deserialize, Serialize};

/// Object categories: the paper's six (Sec. III-E), then the drawer and case of its
/// few-shot task (Sec. IV-E). Ids are positions in [`Category::ALL`]; new categories
/// are appended, never inserted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Category {
    Bottle,
    Bowl,
    Cup,
    Plate,
    Hammer,
    Food,
    /// A cabinet with one drawer (closed, or open by a drawn distance).
    Drawer,
    /// An elongated case with rounded ends (eyeglass or banana case).
    Case,
}

impl Category {
    pub const ALL: [Category; 8] = [
        Category::Bottle,
        Category::Bowl,
        Category::Cup,
        Category::Plate,
        Category::Hammer,
        Category::Food,
        Category::Drawer,
        Category::Case,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Category::Bottle => "bottle",
            Category::Bowl => "bowl",
            Category::Cup => "cup",
            Category::Plate => "plate",
            Category::Hammer => "hammer",
            Category::Food => "food",
            Category::Drawer => "drawer",
            Category::Case => "case",
        }
    }

    /// Stable small integer id (stored in shards).
    pub fn id(self) -> u8 {
        Category::ALL.iter().position(|c| *c == self).unwrap() as u8
    }

    pub fn from_id(id: u8) -> Option<Category> {
        Category::ALL.get(id as usize).copied()
    }
}

impl std::str::FromStr for Category {
    type Err = crate::Error;
    fn from_str(s: &str) -> crate::Result<Category> {
        Category::ALL
            .iter()
            .copied()
            .find(|c| c.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| {
                let names: Vec<&str> = Category::ALL.iter().map(|c| c.name()).collect();
                crate::Error::Invalid(format!(
                    "unknown category '{s}' (expected one of: {})",
                    names.join(", ")
                ))
            })
    }
}

impl std::fmt::Display for Category {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

pub use crate::vocab::Function;

/// Part labels of catalogue and imported meshes. Values are stored in files.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Part {
    /// Main body (bottle body, cup/bowl outer wall, whole fruit).
    Body = 0,
    /// Bottle shoulder between body and neck.
    Shoulder = 1,
    /// Bottle neck.
    Neck = 2,
    /// Opening of a container: the rim and the inner surface near it (pour).
    Mouth = 3,
    /// Grasp handle (cup handle, hammer handle).
    Handle = 4,
    /// Hammer head (pound).
    Head = 5,
    /// Upper support surface of a plate (support).
    SupportSurface = 6,
    /// Plate rim, container bottom and other parts without a function.
    Other = 7,
    /// Inner floor and walls of a drawer box where the open drawer exposes them
    /// (contain).
    DrawerInterior = 8,
}

impl Part {
    pub const ALL: [Part; 9] = [
        Part::Body,
        Part::Shoulder,
        Part::Neck,
        Part::Mouth,
        Part::Handle,
        Part::Head,
        Part::SupportSurface,
        Part::Other,
        Part::DrawerInterior,
    ];

    pub fn from_id(id: u8) -> Option<Part> {
        Part::ALL.get(id as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Part::Body => "body",
            Part::Shoulder => "shoulder",
            Part::Neck => "neck",
            Part::Mouth => "mouth",
            Part::Handle => "handle",
            Part::Head => "head",
            Part::SupportSurface => "support_surface",
            Part::Other => "other",
            Part::DrawerInterior => "drawer_interior",
        }
    }
}

/// A watertight (for catalogue instances) triangle mesh in metres.
#[derive(Clone, Debug, PartialEq)]
pub struct Mesh {
    /// Instance name, e.g. `bottle_007` or the imported file stem.
    pub name: String,
    pub category: Category,
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// One part label per triangle.
    pub triangle_parts: Vec<Part>,
}

impl Mesh {
    /// The first vertex with a non-finite coordinate, and its index.
    pub fn first_non_finite_vertex(&self) -> Option<(usize, [f32; 3])> {
        self.positions
            .iter()
            .enumerate()
            .find(|(_, p)| p.iter().any(|v| !v.is_finite()))
            .map(|(i, p)| (i, *p))
    }

    /// The first triangle that references a vertex past the last, and its index.
    pub fn first_out_of_range_triangle(&self) -> Option<(usize, [u32; 3])> {
        let n = self.positions.len();
        self.triangles
            .iter()
            .enumerate()
            .find(|(_, tri)| tri.iter().any(|&i| i as usize >= n))
            .map(|(t, tri)| (t, *tri))
    }
}

/// Points sampled from a mesh (or a scan), each with its part label.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LabelledCloud {
    pub points: Vec<[f32; 3]>,
    pub parts: Vec<Part>,
}

impl LabelledCloud {
    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}
