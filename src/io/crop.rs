//! Box crops of point clouds: the points inside an oriented box (a centre, side
//! lengths and a yaw about the vertical axis), as a robot crops the opened drawer out
//! of a scan by a 3D bounding box (paper Sec. IV-E).

use glam::{Quat, Vec3};

use super::cloud::PointCloud;
use crate::{Error, Result};

/// A box in the cloud's frame: `size` along its own axes, which are the cloud's x,
/// y, z turned by `yaw_deg` (counter-clockwise seen from +z) about the vertical
/// through `centre`. Points on a face count as inside.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropBox {
    pub centre: [f32; 3],
    pub size: [f32; 3],
    pub yaw_deg: f32,
}

impl CropBox {
    /// Parses `cx,cy,cz,sx,sy,sz[,yaw_deg]` (metres, degrees) and validates it.
    pub fn parse(text: &str) -> Result<CropBox> {
        let bad = |why: String| {
            Error::Invalid(format!(
                "--box '{text}': {why}; expected cx,cy,cz,sx,sy,sz[,yaw_deg], e.g. 0.1,0,0.4,0.3,0.4,0.2,90"
            ))
        };
        let values = text
            .split(',')
            .map(|v| {
                v.trim()
                    .parse::<f32>()
                    .map_err(|_| bad(format!("'{}' is not a number", v.trim())))
            })
            .collect::<Result<Vec<f32>>>()?;
        if values.len() != 6 && values.len() != 7 {
            return Err(bad(format!("{} values", values.len())));
        }
        let b = CropBox {
            centre: [values[0], values[1], values[2]],
            size: [values[3], values[4], values[5]],
            yaw_deg: values.get(6).copied().unwrap_or(0.0),
        };
        b.validate().map_err(|e| bad(e.to_string()))?;
        Ok(b)
    }

    /// A box that can hold points: finite, every side above zero.
    pub fn validate(&self) -> Result<()> {
        if !self
            .centre
            .iter()
            .chain(&self.size)
            .chain([&self.yaw_deg])
            .all(|v| v.is_finite())
        {
            return Err(Error::Invalid(format!(
                "box centre {:?}, size {:?}, yaw {} is not finite (all must be numbers)",
                self.centre, self.size, self.yaw_deg
            )));
        }
        if let Some(axis) = (0..3).find(|&a| self.size[a] <= 0.0) {
            let what = if self.size[axis] == 0.0 {
                "empty"
            } else {
                "inverted"
            };
            return Err(Error::Invalid(format!(
                "box side {} = {} is {what}: sides must be above 0",
                ["x", "y", "z"][axis],
                self.size[axis]
            )));
        }
        Ok(())
    }

    /// Whether `p` lies inside (or on) the box.
    pub fn contains(&self, p: [f32; 3]) -> bool {
        let local = Quat::from_rotation_z(-self.yaw_deg.to_radians())
            * (Vec3::from(p) - Vec3::from(self.centre));
        let half = Vec3::from(self.size) * 0.5;
        local.abs().cmple(half).all()
    }
}

/// The indices of the points of `xyz` inside `b`, in order.
pub fn inside_rows(xyz: &[[f32; 3]], b: &CropBox) -> Vec<u32> {
    xyz.iter()
        .enumerate()
        .filter(|(_, p)| b.contains(**p))
        .map(|(i, _)| i as u32)
        .collect()
}

/// The points of `cloud` inside `b`, with their colours and labels. Errors: a box
/// that fails [`CropBox::validate`], or one with no point of the cloud inside.
pub fn crop_box(cloud: &PointCloud, b: &CropBox) -> Result<PointCloud> {
    b.validate()?;
    let rows = inside_rows(&cloud.xyz, b);
    if rows.is_empty() {
        let (lo, hi) = cloud.xyz.iter().fold(
            ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
            |(lo, hi), p| {
                (
                    std::array::from_fn(|a| lo[a].min(p[a])),
                    std::array::from_fn(|a| hi[a].max(p[a])),
                )
            },
        );
        return Err(Error::Invalid(format!(
            "no point of the cloud's {} lies in the box (centre {:?}, size {:?}, yaw {} deg); the cloud spans {lo:?} to {hi:?}",
            cloud.len(),
            b.centre,
            b.size,
            b.yaw_deg
        )));
    }
    Ok(PointCloud {
        xyz: rows.iter().map(|&r| cloud.xyz[r as usize]).collect(),
        rgb: cloud
            .rgb
            .as_ref()
            .map(|c| rows.iter().map(|&r| c[r as usize]).collect()),
        label: cloud
            .label
            .as_ref()
            .map(|l| rows.iter().map(|&r| l[r as usize]).collect()),
        label_name: cloud.label_name.clone(),
        skipped_non_finite: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yawed_box_keeps_the_points_its_axes_cover() {
        // 0.4 long along its own x, turned 90 degrees: it covers y, not x.
        let b = CropBox {
            centre: [0.0, 0.0, 0.0],
            size: [0.4, 0.1, 0.1],
            yaw_deg: 90.0,
        };
        assert!(b.contains([0.0, 0.15, 0.0]));
        assert!(!b.contains([0.15, 0.0, 0.0]));
        assert!(b.contains([0.0, 0.0, 0.05]), "a face point is inside");
    }

    fn cloud() -> PointCloud {
        // A 3 x 3 x 1 grid at 0.1 m spacing, labelled by index.
        let xyz: Vec<[f32; 3]> = (0..9)
            .map(|i| [0.1 * (i % 3) as f32, 0.1 * (i / 3) as f32, 0.0])
            .collect();
        PointCloud {
            label: Some((0..9).collect()),
            label_name: Some("label".into()),
            rgb: Some((0..9).map(|i| [i as u8, 0, 0]).collect()),
            xyz,
            skipped_non_finite: 0,
        }
    }

    #[test]
    fn crop_keeps_the_points_inside_with_their_labels() {
        let c = cloud();
        // Around the grid's first column (x = 0).
        let b = CropBox::parse("0,0.1,0,0.05,0.3,0.1").unwrap();
        let kept = crop_box(&c, &b).unwrap();
        assert_eq!(kept.label, Some(vec![0, 3, 6]));
        assert_eq!(kept.rgb.unwrap()[1], [3, 0, 0]);
        assert_eq!(kept.xyz[2], [0.0, 0.2, 0.0]);
        // The same box turned 90 degrees covers the first row instead: a box with
        // the wrong yaw keeps other points, which the labels show.
        let turned = CropBox::parse("0.1,0,0,0.05,0.3,0.1,90").unwrap();
        let row = crop_box(&c, &turned).unwrap();
        assert_eq!(row.label, Some(vec![0, 1, 2]));
        assert_ne!(row.label, kept.label);
    }

    #[test]
    fn bad_boxes_and_empty_crops_are_errors() {
        for (text, want) in [
            ("0,0,0,0,1,1", "empty"),
            ("0,0,0,1,-1,1", "inverted"),
            ("0,0,0,1,1,nan", "not finite"),
            ("0,0,0,1,1,inf", "not finite"),
            ("0,0,0,1,1", "5 values"),
            ("0,0,0,1,1,x", "'x' is not a number"),
        ] {
            let e = CropBox::parse(text).unwrap_err().to_string();
            assert!(e.contains(want), "{text}: {e}");
        }
        let far = CropBox::parse("5,5,5,0.1,0.1,0.1").unwrap();
        let e = crop_box(&cloud(), &far).unwrap_err().to_string();
        assert!(e.contains("no point of the cloud's 9"), "{e}");
        let inverted = CropBox {
            size: [0.1, 0.1, -0.1],
            ..far
        };
        assert!(crop_box(&cloud(), &inverted).is_err());
    }
}
