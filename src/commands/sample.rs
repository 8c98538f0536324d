//! `mechknow sample --fps N INPUT OUTPUT`: GPU farthest point sampling of a PLY cloud.

use std::path::Path;

use crate::error::{Error, Result};
use crate::gpu::{Gpu, Stream};
use crate::io::ply::{self, Format};
use crate::ops::fps;

pub struct SampleReport {
    pub input_points: usize,
    pub kept: usize,
    pub format: Format,
    pub seconds: f64,
}

/// The PLY format named in the header, so the output keeps it.
fn header_format(bytes: &[u8]) -> Format {
    let head = &bytes[..bytes.len().min(512)];
    let text = String::from_utf8_lossy(head);
    let declared = |kind: &str| {
        text.lines()
            .any(|l| l.trim_start().starts_with(&format!("format {kind}")))
    };
    if declared("ascii") {
        Format::Ascii
    } else if declared("binary_big_endian") {
        Format::BinaryBigEndian
    } else {
        Format::BinaryLittleEndian
    }
}

/// Keeps `npoint` points of `input` chosen by FPS (index 0 first) and writes
/// them with all their other vertex properties to `output`, atomically.
pub fn sample_file(
    gpu: &Gpu,
    input: &Path,
    output: &Path,
    npoint: usize,
    format: Option<Format>,
) -> Result<SampleReport> {
    let started = std::time::Instant::now();
    crate::io::atomic::check_output_file(output)?;
    let bytes = std::fs::read(input).map_err(|source| Error::Io {
        path: input.to_path_buf(),
        source,
    })?;
    let in_path = |e: ply::PlyError| Error::Invalid(format!("{}: {e}", input.display()));
    let cloud = ply::read_ply(&bytes).map_err(in_path)?;
    let xyz = cloud.xyz_f32().map_err(in_path)?;
    let n = cloud.len();
    if n == 0 {
        return Err(Error::Invalid(format!(
            "{}: the cloud has no points",
            input.display()
        )));
    }
    if npoint == 0 || npoint > n {
        return Err(Error::Invalid(format!(
            "--fps {npoint}: must be between 1 and the cloud's {n} points ({})",
            input.display()
        )));
    }
    let points = gpu.upload_f32("sample.xyz", &xyz, &[1, n, 3])?;
    let mut stream = Stream::new(gpu);
    let picked = fps::farthest_point_sampling(&mut stream, &points, npoint)?;
    stream.submit()?;
    let rows = gpu.read_u32(&picked)?;
    let kept = cloud.select_rows(&rows).map_err(in_path)?;
    let format = format.unwrap_or_else(|| header_format(&bytes));
    ply::write_ply_file(&kept, format, output)
        .map_err(|e| Error::Invalid(format!("{}: {e}", output.display())))?;
    Ok(SampleReport {
        input_points: n,
        kept: rows.len(),
        format,
        seconds: started.elapsed().as_secs_f64(),
    })
}
