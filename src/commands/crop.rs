//! `mechknow crop --cloud F --box cx,cy,cz,sx,sy,sz[,yaw_deg] --out F`: the points of a
//! PLY or PCD cloud inside a box (`io::crop`), with their colours and labels.

use std::path::Path;

use crate::error::{Error, Result};
use crate::io::cloud::{read_cloud, PointCloud};
use crate::io::crop::{crop_box, CropBox};
use crate::io::pcd::{write_pcd_file, PcdData};
use crate::io::ply::{self, Format, PropertyType};

#[derive(Debug)]
pub struct CropReport {
    pub input_points: usize,
    pub kept: usize,
}

/// Crops `input` to `b` and writes the kept points to `output` (atomically): binary
/// PCD when it ends in `.pcd`, else binary little-endian PLY (x, y, z as f32,
/// `red green blue` as u8 and the label as i32 under its own name when the input
/// has them). Nothing is written when the box is bad or holds no point.
pub fn crop_file(input: &Path, output: &Path, b: &CropBox) -> Result<CropReport> {
    crate::io::atomic::check_output_file(output)?;
    let cloud = read_cloud(input)?;
    let kept =
        crop_box(&cloud, b).map_err(|e| Error::Invalid(format!("{}: {e}", input.display())))?;
    let pcd = output
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("pcd"));
    let failed = |e: String| Error::Invalid(format!("{}: {e}", output.display()));
    if pcd {
        write_pcd_file(&kept, PcdData::Binary, output).map_err(|e| failed(e.to_string()))?;
    } else {
        let table = ply_table(&kept).map_err(|e| failed(e.to_string()))?;
        ply::write_ply_file(&table, Format::BinaryLittleEndian, output)
            .map_err(|e| failed(e.to_string()))?;
    }
    Ok(CropReport {
        input_points: cloud.len(),
        kept: kept.len(),
    })
}

/// The PLY vertex table of a cloud: positions, colours and the label it has.
fn ply_table(cloud: &PointCloud) -> std::result::Result<ply::PointCloud, ply::PlyError> {
    let xyz: Vec<f32> = cloud.xyz.iter().flatten().copied().collect();
    let mut table = ply::PointCloud::from_xyz(&xyz);
    if let Some(rgb) = &cloud.rgb {
        for (k, name) in ["red", "green", "blue"].into_iter().enumerate() {
            let values = rgb.iter().map(|c| f64::from(c[k])).collect();
            table.push_property(name, PropertyType::U8, values)?;
        }
    }
    if let Some(label) = &cloud.label {
        let name = cloud.label_name.as_deref().unwrap_or("label");
        table.push_property(
            name,
            PropertyType::I32,
            label.iter().map(|&l| l as f64).collect(),
        )?;
    }
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_ply(dir: &Path) -> std::path::PathBuf {
        let mut xyz = Vec::new();
        for i in 0..10 {
            xyz.extend([0.1 * i as f32, 0.0, 0.0]);
        }
        let mut table = ply::PointCloud::from_xyz(&xyz);
        table
            .push_property("label", PropertyType::I32, (0..10).map(f64::from).collect())
            .unwrap();
        let path = dir.join("grid.ply");
        ply::write_ply_file(&table, Format::Ascii, &path).unwrap();
        path
    }

    #[test]
    fn crops_files_and_writes_nothing_on_errors() {
        let dir = tempfile::tempdir().unwrap();
        let input = grid_ply(dir.path());
        let b = CropBox::parse("0.4,0,0,0.25,0.1,0.1").unwrap();
        for name in ["kept.ply", "kept.pcd"] {
            let out = dir.path().join(name);
            let r = crop_file(&input, &out, &b).unwrap();
            assert_eq!((r.input_points, r.kept), (10, 3), "{name}");
            let back = read_cloud(&out).unwrap();
            assert_eq!(back.label, Some(vec![3, 4, 5]), "{name}");
        }
        let out = dir.path().join("none.ply");
        let far = CropBox::parse("0,5,0,0.1,0.1,0.1").unwrap();
        let e = crop_file(&input, &out, &far).unwrap_err().to_string();
        assert!(e.contains("no point"), "{e}");
        assert!(!out.exists(), "an empty crop writes no file");
        let missing = dir.path().join("missing.ply");
        let e = crop_file(&missing, &out, &b).unwrap_err().to_string();
        assert!(e.contains("missing.ply"), "{e}");
        std::fs::write(dir.path().join("junk.ply"), b"not a cloud").unwrap();
        let e = crop_file(&dir.path().join("junk.ply"), &out, &b)
            .unwrap_err()
            .to_string();
        assert!(e.contains("junk.ply"), "{e}");
        assert!(!out.exists());
    }
}
