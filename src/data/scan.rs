//! Real partial scans: PLY/PCD point clouds that enter as-is, without
//! occlusion processing, zero-centred (centroid of the points moved to the origin).
//!
//! Part labels, in order of precedence:
//! 1. an integer `label` or `part` property holding [`Part`] ids (0..=7, see
//!    [`Part::from_id`]); any other value is an error naming the point;
//! 2. colour marks, as in the paper's public data: a point with blue == 255 and red,
//!    green < 255 is the category's function part ([`function_part`]); every other
//!    point gets the category's remaining part ([`rest_part`]). Marks count only when
//!    at least one point is marked; a coloured scan without any mark is unmarked (3.);
//! 3. unmarked: every point is [`Part::Body`]. This is a normal, silent outcome: an
//!    unlabelled scan still serves as a grasp/no-function object.
//!
//! | category            | marked (function) part | other points |
//! |---------------------|------------------------|--------------|
//! | bottle, cup, bowl   | Mouth                  | Body         |
//! | hammer              | Head                   | Handle       |
//! | plate               | SupportSurface         | Other        |
//! | food                | Body                   | Body         |
//!
//! Non-finite points are dropped by the reader ([`crate::io::cloud`]).

use std::path::Path;

use super::{Category, LabelledCloud, Part};
use crate::io::cloud::{read_cloud, PointCloud};
use crate::{Error, Result};

/// The part a blue-marked scan point stands for.
pub fn function_part(category: Category) -> Part {
    match category {
        Category::Bottle | Category::Cup | Category::Bowl => Part::Mouth,
        Category::Hammer => Part::Head,
        Category::Plate => Part::SupportSurface,
        Category::Drawer => Part::DrawerInterior,
        Category::Food | Category::Case => Part::Body,
    }
}

/// The part of the unmarked points of a colour-marked scan.
pub fn rest_part(category: Category) -> Part {
    match category {
        Category::Hammer => Part::Handle,
        Category::Plate => Part::Other,
        Category::Bottle
        | Category::Cup
        | Category::Bowl
        | Category::Food
        | Category::Drawer
        | Category::Case => Part::Body,
    }
}

/// The paper's function mark: pure-ish blue (blue 255, red and green below 255).
pub fn is_function_mark(rgb: [u8; 3]) -> bool {
    rgb[2] == 255 && rgb[0] < 255 && rgb[1] < 255
}

/// Loads a scan as a labelled cloud (see the module docs for the label rules).
pub fn load_scan(path: &Path, category: Category) -> Result<LabelledCloud> {
    let cloud = read_cloud(path)?;
    scan_from_cloud(&cloud, category)
        .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
}

/// [`load_scan`] on an already read cloud; errors do not name a file.
pub fn scan_from_cloud(
    cloud: &PointCloud,
    category: Category,
) -> std::result::Result<LabelledCloud, String> {
    if cloud.is_empty() {
        return Err(if cloud.skipped_non_finite > 0 {
            format!(
                "all {} points have non-finite coordinates",
                cloud.skipped_non_finite
            )
        } else {
            "the scan has no points".to_string()
        });
    }
    let n = cloud.len();
    let part_label = match (&cloud.label, cloud.label_name.as_deref()) {
        (Some(l), Some("label" | "part")) => Some(l),
        _ => None,
    };
    let parts: Vec<Part> = if let Some(labels) = part_label {
        labels
            .iter()
            .enumerate()
            .map(|(i, &l)| {
                u8::try_from(l).ok().and_then(Part::from_id).ok_or_else(|| {
                    format!(
                        "point {i}: {} = {l} is not a part id (0..=7: body, shoulder, neck, mouth, handle, head, support_surface, other)",
                        cloud.label_name.as_deref().unwrap_or("label")
                    )
                })
            })
            .collect::<std::result::Result<_, _>>()?
    } else if let Some(rgb) = cloud
        .rgb
        .as_ref()
        .filter(|c| c.iter().any(|&c| is_function_mark(c)))
    {
        let (marked, rest) = (function_part(category), rest_part(category));
        rgb.iter()
            .map(|&c| if is_function_mark(c) { marked } else { rest })
            .collect()
    } else {
        vec![Part::Body; n]
    };
    let mut sum = [0f64; 3];
    for p in &cloud.xyz {
        for k in 0..3 {
            sum[k] += f64::from(p[k]);
        }
    }
    let centroid = sum.map(|s| s / n as f64);
    let points = cloud
        .xyz
        .iter()
        .map(|p| [0, 1, 2].map(|k| (f64::from(p[k]) - centroid[k]) as f32))
        .collect();
    Ok(LabelledCloud { points, parts })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(xyz: Vec<[f32; 3]>) -> PointCloud {
        PointCloud {
            xyz,
            ..Default::default()
        }
    }

    #[test]
    fn colour_marks_map_to_category_parts_and_cloud_is_centred() {
        let mut c = cloud(vec![[1.0, 2.0, 3.0], [3.0, 2.0, 3.0], [2.0, 5.0, 0.0]]);
        c.rgb = Some(vec![[0, 0, 255], [255, 255, 255], [10, 200, 255]]);
        let s = scan_from_cloud(&c, Category::Hammer).unwrap();
        assert_eq!(s.parts, vec![Part::Head, Part::Handle, Part::Head]);
        let mean: Vec<f32> = (0..3)
            .map(|k| s.points.iter().map(|p| p[k]).sum::<f32>() / 3.0)
            .collect();
        assert!(mean.iter().all(|m| m.abs() < 1e-6), "{mean:?}");
        assert_eq!(s.points[0], [-1.0, -1.0, 1.0]);
        let s = scan_from_cloud(&c, Category::Cup).unwrap();
        assert_eq!(s.parts, vec![Part::Mouth, Part::Body, Part::Mouth]);
        let s = scan_from_cloud(&c, Category::Plate).unwrap();
        assert_eq!(
            s.parts,
            vec![Part::SupportSurface, Part::Other, Part::SupportSurface]
        );
    }

    #[test]
    fn unmarked_colour_and_no_colour_give_body() {
        let mut c = cloud(vec![[0.0; 3], [1.0; 3]]);
        assert_eq!(
            scan_from_cloud(&c, Category::Hammer).unwrap().parts,
            vec![Part::Body; 2]
        );
        c.rgb = Some(vec![[255, 255, 255], [0, 0, 254]]);
        assert_eq!(
            scan_from_cloud(&c, Category::Hammer).unwrap().parts,
            vec![Part::Body; 2]
        );
    }

    #[test]
    fn label_property_wins_and_is_checked() {
        let mut c = cloud(vec![[0.0; 3], [1.0; 3]]);
        c.rgb = Some(vec![[0, 0, 255], [0, 0, 255]]);
        c.label = Some(vec![4, 5]);
        c.label_name = Some("part".into());
        assert_eq!(
            scan_from_cloud(&c, Category::Bottle).unwrap().parts,
            vec![Part::Handle, Part::Head]
        );
        c.label = Some(vec![4, 9]);
        let e = scan_from_cloud(&c, Category::Bottle).unwrap_err();
        assert!(e.contains("point 1") && e.contains("= 9"), "{e}");
        // An instance label is not a part label: colour marks decide.
        c.label_name = Some("instance".into());
        assert_eq!(
            scan_from_cloud(&c, Category::Bottle).unwrap().parts,
            vec![Part::Mouth; 2]
        );
    }

    #[test]
    fn empty_and_all_nan_are_errors() {
        assert!(scan_from_cloud(&cloud(vec![]), Category::Cup)
            .unwrap_err()
            .contains("no points"));
        let mut c = cloud(vec![]);
        c.skipped_non_finite = 4;
        assert!(scan_from_cloud(&c, Category::Cup)
            .unwrap_err()
            .contains("all 4 points"));
    }
}
