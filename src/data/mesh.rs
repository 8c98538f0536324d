//! Triangle meshes with per-triangle part labels, and labelled point clouds.
//!
//! Units are metres. A part label says which piece of the object a triangle (or
//! a sampled point) belongs to; the function labels of a scene are derived from
//! parts by `Part::role` rules, never stored on the mesh.

use serde::{Deserialize, Serialize};

/// Object categories of the paper's dataset (Sec. III-E).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Category {
    Bottle,
    Bowl,
    Cup,
    Plate,
    Hammer,
    Food,
}

impl Category {
    pub const ALL: [Category; 6] = [
        Category::Bottle,
        Category::Bowl,
        Category::Cup,
        Category::Plate,
        Category::Hammer,
        Category::Food,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Category::Bottle => "bottle",
            Category::Bowl => "bowl",
            Category::Cup => "cup",
            Category::Plate => "plate",
            Category::Hammer => "hammer",
            Category::Food => "food",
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
                crate::Error::Invalid(format!(
                    "unknown category '{s}' (expected one of: bottle, bowl, cup, plate, hammer, food)"
                ))
            })
    }
}

impl std::fmt::Display for Category {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

pub use crate::infer::Function;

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
}

impl Part {
    pub const ALL: [Part; 8] = [
        Part::Body,
        Part::Shoulder,
        Part::Neck,
        Part::Mouth,
        Part::Handle,
        Part::Head,
        Part::SupportSurface,
        Part::Other,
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
