//! `curves.png` of a run directory, redrawn from `metrics.jsonl` after every epoch.

use std::path::Path;

use crate::render::plot::{training_curves, EpochMetrics};
use crate::{Error, Result};

/// Reads a run's JSON-lines log `path` and rewrites its curve figure `png` atomically.
pub fn write_curves(path: &Path, png: &Path) -> Result<()> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut log = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| Error::Invalid(format!("{}: line {}: {e}", path.display(), i + 1)))?;
        let num = |v: Option<&serde_json::Value>| v.and_then(|x| x.as_f64()).unwrap_or(f64::NAN);
        let val = v.get("val");
        log.push(EpochMetrics {
            epoch: num(v.get("epoch")),
            train_loss: num(v.get("train_loss")),
            val_loss: num(val.and_then(|m| m.get("loss"))),
            point_accuracy: num(val.and_then(|m| m.get("point_accuracy"))),
            function_accuracy: num(val.and_then(|m| m.get("function_accuracy"))),
            position_mae: num(val.and_then(|m| m.get("position_mae_cm"))),
        });
    }
    let image = training_curves(&log, 480, 300)?;
    crate::render::save_png_atomic(&image, png)
}
