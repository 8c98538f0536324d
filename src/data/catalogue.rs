//! Procedural object catalogue at real-world sizes (owner: catalogue work, issue 3).
//!
//! Object frame: metres, +z up (objects stand upright, containers open towards +z),
//! origin at the area-weighted surface centroid (`surface::surface_centroid`).

use serde::{Deserialize, Serialize};

use super::{Category, Mesh};
use crate::{Error, Result};

/// Instances per category; the default is the paper's 146 (Sec. III-E).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CatalogueCounts {
    pub bottle: usize,
    pub bowl: usize,
    pub cup: usize,
    pub plate: usize,
    pub hammer: usize,
    pub food: usize,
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
        }
    }

    pub fn total(&self) -> usize {
        Category::ALL.iter().map(|c| self.get(*c)).sum()
    }
}

/// Instance `index` of `category`, named e.g. `bottle_007`; deterministic for the seed.
pub fn instance(category: Category, index: usize, seed: u64) -> Result<Mesh> {
    let _ = (index, seed);
    Err(Error::Invalid(format!(
        "procedural {category} instances are not built yet"
    )))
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
