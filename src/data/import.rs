//! Mesh importers (OBJ, STL ascii/binary, OFF, PLY) (owner: catalogue work, issue 3).

use std::path::Path;

use super::{Category, Mesh};
use crate::{Error, Result};

/// Loads a mesh, multiplies coordinates by `scale` (file units -> metres), moves the
/// origin to the surface centroid and labels parts (file labels, else category rules).
pub fn load_mesh(path: &Path, category: Category, scale: f32) -> Result<Mesh> {
    let _ = (category, scale);
    Err(Error::Invalid(format!(
        "{}: mesh import is not built yet",
        path.display()
    )))
}
