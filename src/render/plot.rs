//! Line plots of training curves, drawn on the CPU: axes, tick marks with
//! bitmap-digit labels, one colour per series (in [`SERIES_COLOURS`] order, also
//! shown as swatches in the top-right corner), automatic ranges over the finite
//! values. Non-finite points break a line; a series without finite points draws nothing.

use image::Rgba;

use super::draw;
use super::{check_image_size, RgbaImage};
use crate::error::Result;

pub use super::save_png_atomic;

/// Series colours, in order (cycled past the end).
pub const SERIES_COLOURS: [[u8; 4]; 6] = [
    [31, 119, 180, 255],
    [255, 127, 14, 255],
    [44, 160, 44, 255],
    [214, 39, 40, 255],
    [148, 103, 189, 255],
    [140, 86, 75, 255],
];
const BACKGROUND: [u8; 4] = [255, 255, 255, 255];
const AXIS: [u8; 4] = [60, 60, 60, 255];
const GRID: [u8; 4] = [232, 232, 232, 255];

/// A named series of `(x, y)` points.
pub type Series = (String, Vec<(f64, f64)>);

/// Margins around the plot area (left room for tick labels).
const LEFT: u32 = 44;
const RIGHT: u32 = 8;
const TOP: u32 = 14;
const BOTTOM: u32 = 18;

/// The plot area of a `width x height` plot: `(left, top, width, height)` in pixels.
/// A value `y` in range `[lo, hi]` lands on row `top + round((hi - y) / (hi - lo) * (height - 1))`,
/// `x` on column `left + round((x - lo) / (hi - lo) * (width - 1))`.
pub fn plot_area(width: u32, height: u32) -> (u32, u32, u32, u32) {
    let w = width.saturating_sub(LEFT + RIGHT).max(1);
    let h = height.saturating_sub(TOP + BOTTOM).max(1);
    (LEFT.min(width - 1), TOP.min(height - 1), w, h)
}

/// `(lo, hi)` over the finite values, widened when empty or flat.
pub fn auto_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        (0.0, 1.0)
    } else if lo == hi {
        let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - pad, hi + pad)
    } else {
        (lo, hi)
    }
}

/// About five round tick values (1, 2 or 5 times a power of ten) inside `[lo, hi]`.
fn ticks(lo: f64, hi: f64) -> (Vec<f64>, f64) {
    let raw = (hi - lo) / 5.0;
    let power = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * power)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * power);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (
        (first..=last).take(50).map(|k| k as f64 * step).collect(),
        step,
    )
}

fn tick_label(v: f64, step: f64) -> String {
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    if v != 0.0 && (v.abs() >= 1e5 || decimals > 4) {
        format!("{v:.0e}")
    } else {
        format!("{v:.decimals$}")
    }
}

/// A line plot of `series`; ranges cover every finite point of every series.
pub fn line_plot(series: &[Series], width: u32, height: u32) -> Result<RgbaImage> {
    check_image_size(width, height)?;
    let mut image = RgbaImage::from_pixel(width, height, Rgba(BACKGROUND));
    let (left, top, w, h) = plot_area(width, height);
    let points = || {
        series
            .iter()
            .flat_map(|(_, p)| p.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let (x_lo, x_hi) = auto_range(points().map(|p| p.0));
    let (y_lo, y_hi) = auto_range(points().map(|p| p.1));
    let to_px = |x: f64, y: f64| {
        (
            left as f64 + ((x - x_lo) / (x_hi - x_lo) * (w - 1) as f64).round(),
            top as f64 + ((y_hi - y) / (y_hi - y_lo) * (h - 1) as f64).round(),
        )
    };
    let (right, bottom) = ((left + w - 1) as f32, (top + h - 1) as f32);
    let (y_ticks, y_step) = ticks(y_lo, y_hi);
    for &v in &y_ticks {
        let (_, py) = to_px(x_lo, v);
        draw::line_2d(
            &mut image,
            (left as f32, py as f32),
            (right, py as f32),
            1,
            GRID,
        );
        draw::line_2d(
            &mut image,
            (left as f32 - 3.0, py as f32),
            (left as f32 - 1.0, py as f32),
            1,
            AXIS,
        );
        let label = tick_label(v, y_step);
        let lx = left as i64 - 5 - draw::text_width(&label, 1) as i64;
        draw::digits(&mut image, lx, py as i64 - 2, &label, 1, AXIS);
    }
    let (x_ticks, x_step) = ticks(x_lo, x_hi);
    for &v in &x_ticks {
        let (px, _) = to_px(v, y_lo);
        draw::line_2d(
            &mut image,
            (px as f32, bottom + 1.0),
            (px as f32, bottom + 3.0),
            1,
            AXIS,
        );
        let label = tick_label(v, x_step);
        let lx = px as i64 - draw::text_width(&label, 1) as i64 / 2;
        draw::digits(&mut image, lx, bottom as i64 + 6, &label, 1, AXIS);
    }
    // Axes just outside the plot area, so data on the range edges stays visible.
    draw::line_2d(
        &mut image,
        (left as f32 - 1.0, top as f32),
        (left as f32 - 1.0, bottom + 1.0),
        1,
        AXIS,
    );
    draw::line_2d(
        &mut image,
        (left as f32 - 1.0, bottom + 1.0),
        (right, bottom + 1.0),
        1,
        AXIS,
    );
    for (k, (_, data)) in series.iter().enumerate() {
        let colour = SERIES_COLOURS[k % SERIES_COLOURS.len()];
        let mut previous: Option<(f64, f64)> = None;
        for &(x, y) in data {
            if !(x.is_finite() && y.is_finite()) {
                previous = None;
                continue;
            }
            let p = to_px(x, y);
            match previous {
                Some(q) => draw::line_2d(
                    &mut image,
                    (q.0 as f32, q.1 as f32),
                    (p.0 as f32, p.1 as f32),
                    1,
                    colour,
                ),
                None => draw::stamp(&mut image, p.0 as i64, p.1 as i64, 1, colour),
            }
            previous = Some(p);
        }
        // Legend swatch, right to left in the top margin.
        let sx = width as i64 - RIGHT as i64 - 10 - (series.len() - 1 - k) as i64 * 14;
        draw::stamp(&mut image, sx, 3, 8, colour);
    }
    Ok(image)
}

/// Plots side by side: `panels` in rows of `columns`, each `width x height`.
pub fn panels(
    panels: &[Vec<Series>],
    columns: usize,
    width: u32,
    height: u32,
) -> Result<RgbaImage> {
    if panels.is_empty() || columns == 0 {
        return Err(crate::Error::Invalid(format!(
            "plot panels: {} panels in {columns} columns (need at least one of each)",
            panels.len()
        )));
    }
    let columns = columns.min(panels.len());
    let rows = panels.len().div_ceil(columns);
    let (total_w, total_h) = (columns as u64 * width as u64, rows as u64 * height as u64);
    check_image_size(
        total_w.min(u32::MAX as u64) as u32,
        total_h.min(u32::MAX as u64) as u32,
    )?;
    let mut sheet = RgbaImage::from_pixel(total_w as u32, total_h as u32, Rgba(BACKGROUND));
    for (k, series) in panels.iter().enumerate() {
        let plot = line_plot(series, width, height)?;
        let x = (k % columns) as i64 * width as i64;
        let y = (k / columns) as i64 * height as i64;
        image::imageops::replace(&mut sheet, &plot, x, y);
    }
    Ok(sheet)
}

/// One epoch of the training log; NaN where a value is missing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpochMetrics {
    pub epoch: f64,
    pub train_loss: f64,
    pub val_loss: f64,
    pub point_accuracy: f64,
    pub function_accuracy: f64,
    pub position_mae: f64,
}

/// The training-curve figure: 2 x 2 panels of `width x height` each —
/// loss (train in the first colour, val in the second), point accuracy,
/// function accuracy, position MAE — over the epoch.
pub fn training_curves(log: &[EpochMetrics], width: u32, height: u32) -> Result<RgbaImage> {
    let series = |name: &str, value: fn(&EpochMetrics) -> f64| -> Series {
        (
            name.to_string(),
            log.iter().map(|m| (m.epoch, value(m))).collect(),
        )
    };
    panels(
        &[
            vec![
                series("train loss", |m| m.train_loss),
                series("val loss", |m| m.val_loss),
            ],
            vec![series("point accuracy", |m| m.point_accuracy)],
            vec![series("function accuracy", |m| m.function_accuracy)],
            vec![series("position MAE", |m| m.position_mae)],
        ],
        2,
        width,
        height,
    )
}
