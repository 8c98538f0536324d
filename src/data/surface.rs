//! Uniform-by-area surface sampling of labelled meshes (seeded).

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::{LabelledCloud, Mesh};
use crate::{Error, Result};

/// Area of every triangle (m^2), in triangle order.
pub fn triangle_areas(mesh: &Mesh) -> Vec<f64> {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| glam::DVec3::from(mesh.positions[i as usize].map(f64::from)));
            0.5 * (b - a).cross(c - a).length()
        })
        .collect()
}

/// Area-weighted centroid of the surface; the frame origin of catalogue objects.
pub fn surface_centroid(mesh: &Mesh) -> Result<[f32; 3]> {
    let areas = triangle_areas(mesh);
    let total: f64 = areas.iter().sum();
    if total.is_nan() || total <= 0.0 || !total.is_finite() {
        return Err(Error::Invalid(format!(
            "mesh '{}': total surface area is {total}, cannot take a centroid",
            mesh.name
        )));
    }
    let mut c = glam::DVec3::ZERO;
    for (t, a) in mesh.triangles.iter().zip(&areas) {
        let [p, q, r] = t.map(|i| glam::DVec3::from(mesh.positions[i as usize].map(f64::from)));
        c += (p + q + r) * (*a / 3.0);
    }
    let c = c / total;
    Ok([c.x as f32, c.y as f32, c.z as f32])
}

/// Draws `n` points uniformly by area; each carries its triangle's part label.
///
/// Deterministic for `(mesh, n, seed)`. Triangles are picked by binary search on the
/// cumulative area (f64, so 100k-triangle meshes keep small triangles), the point by
/// the square-root barycentric rule.
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> Result<LabelledCloud> {
    crate::limits::check("surface points", n, crate::limits::SURFACE_POINTS)?;
    if mesh.triangles.is_empty() {
        return Err(Error::Invalid(format!(
            "mesh '{}' has no triangles",
            mesh.name
        )));
    }
    if mesh.triangle_parts.len() != mesh.triangles.len() {
        return Err(Error::Invalid(format!(
            "mesh '{}': {} part labels for {} triangles",
            mesh.name,
            mesh.triangle_parts.len(),
            mesh.triangles.len()
        )));
    }
    if let Some((t, tri)) = mesh.first_out_of_range_triangle() {
        return Err(Error::Invalid(format!(
            "mesh '{}': triangle {t} references vertex {:?} but there are {} vertices",
            mesh.name,
            tri,
            mesh.positions.len()
        )));
    }
    let areas = triangle_areas(mesh);
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut total = 0.0f64;
    for (t, a) in areas.iter().enumerate() {
        if !a.is_finite() {
            return Err(Error::Invalid(format!(
                "mesh '{}': triangle {t} has a non-finite vertex",
                mesh.name
            )));
        }
        total += a;
        cumulative.push(total);
    }
    if total.is_nan() || total <= 0.0 {
        return Err(Error::Invalid(format!(
            "mesh '{}': every triangle is degenerate (zero area)",
            mesh.name
        )));
    }
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut cloud = LabelledCloud {
        points: Vec::with_capacity(n),
        parts: Vec::with_capacity(n),
    };
    for _ in 0..n {
        let target = rng.random::<f64>() * total;
        // First triangle whose cumulative area exceeds the target; zero-area triangles
        // share their predecessor's cumulative value and are never chosen.
        let t = cumulative
            .partition_point(|&c| c <= target)
            .min(cumulative.len() - 1);
        let [a, b, c] = mesh.triangles[t].map(|i| glam::Vec3::from(mesh.positions[i as usize]));
        let r1 = rng.random::<f32>().sqrt();
        let r2 = rng.random::<f32>();
        let p = a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2);
        cloud.points.push(p.to_array());
        cloud.parts.push(mesh.triangle_parts[t]);
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{Category, Part};

    /// Two triangles of area 1 and 3, different parts: the split must follow area.
    #[test]
    fn samples_follow_area_and_labels() {
        let mesh = Mesh {
            name: "two".into(),
            category: Category::Plate,
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 2.0, 0.0],
                [10.0, 0.0, 0.0],
                [13.0, 0.0, 0.0],
                [10.0, 2.0, 0.0],
            ],
            triangles: vec![[0, 1, 2], [3, 4, 5]],
            triangle_parts: vec![Part::Other, Part::SupportSurface],
        };
        let cloud = sample_surface(&mesh, 40_000, 7).unwrap();
        let support = cloud
            .parts
            .iter()
            .filter(|p| **p == Part::SupportSurface)
            .count();
        let share = support as f64 / 40_000.0;
        assert!((share - 0.75).abs() < 0.01, "share {share}");
        for (p, part) in cloud.points.iter().zip(&cloud.parts) {
            // Inside its own triangle's bounding box.
            let x0 = if *part == Part::Other { 0.0 } else { 10.0 };
            assert!(
                p[0] >= x0 - 1e-5 && p[0] <= x0 + 3.0 + 1e-5 && p[1] >= -1e-5 && p[1] <= 2.0 + 1e-5
            );
        }
        assert_eq!(cloud, sample_surface(&mesh, 40_000, 7).unwrap());
        assert_ne!(cloud, sample_surface(&mesh, 40_000, 8).unwrap());
        let c = surface_centroid(&mesh).unwrap();
        // (1 * 1/3 + 3 * 11) / 4 = 8.333
        assert!((c[0] - 8.333_333).abs() < 1e-4, "{c:?}");
    }

    #[test]
    fn bad_meshes_are_errors() {
        let mut mesh = Mesh {
            name: "bad".into(),
            category: Category::Food,
            positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
            triangles: vec![[0, 1, 2]],
            triangle_parts: vec![Part::Body],
        };
        assert!(sample_surface(&mesh, 10, 0)
            .unwrap_err()
            .to_string()
            .contains("degenerate"));
        mesh.triangles = vec![[0, 1, 5]];
        assert!(sample_surface(&mesh, 10, 0)
            .unwrap_err()
            .to_string()
            .contains("vertex"));
        mesh.triangles.clear();
        mesh.triangle_parts.clear();
        assert!(sample_surface(&mesh, 10, 0).is_err());
    }
}
