//! `mechknow preview DATA --out FILE.png`: a contact sheet of scenes of one split,
//! rendered offscreen on the GPU (points coloured by function label, activated
//! object outlined, the three state poses as axis markers joined by a path).

use std::path::{Path, PathBuf};

use rand::{RngExt, SeedableRng};

use crate::data::shard::{self, SceneSet, Split};
use crate::data::Function;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::render::{self, SceneView};

#[derive(Clone, Debug, PartialEq)]
pub struct PreviewOptions {
    /// Scenes to draw (at most the split's size).
    pub count: usize,
    /// `None`: evenly spaced scenes; `Some(seed)`: a seeded random sample.
    pub seed: Option<u64>,
    /// Tile side in pixels.
    pub tile: u32,
    /// Tiles per row; `None`: about square.
    pub columns: Option<usize>,
}

impl Default for PreviewOptions {
    fn default() -> Self {
        PreviewOptions {
            count: 16,
            seed: None,
            tile: 256,
            columns: None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct PreviewReport {
    /// Scene indices drawn, ascending.
    pub scenes: Vec<usize>,
    pub width: u32,
    pub height: u32,
    pub output: PathBuf,
}

/// Ascending scene indices: `count` evenly spaced over `0..total`, or a seeded
/// sample without replacement.
pub fn pick_scenes(total: usize, count: usize, seed: Option<u64>) -> Vec<usize> {
    let count = count.min(total);
    match seed {
        None => (0..count).map(|i| i * total / count).collect(),
        Some(seed) => {
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
            let mut all: Vec<usize> = (0..total).collect();
            // Partial Fisher-Yates: the first `count` entries are the sample.
            for i in 0..count {
                let j = rng.random_range(i..total);
                all.swap(i, j);
            }
            let mut picked = all[..count].to_vec();
            picked.sort_unstable();
            picked
        }
    }
}

/// The view of scene `index` of `set`: states as markers and the path through
/// their positions, except for no-function scenes (their states are zeros).
pub fn scene_view(set: &SceneSet, index: usize) -> Result<SceneView> {
    let n = set.num_points;
    let s = set.len();
    if index >= s
        || set.points.len() != s * n * 4
        || set.labels.len() != s * n
        || set.states.len() != s * 21
    {
        return Err(Error::Invalid(format!(
            "scene set: scene {index} of {s}, with {n} points per scene, does not match its arrays ({} point values, {} labels, {} state values)",
            set.points.len(),
            set.labels.len(),
            set.states.len()
        )));
    }
    let points = set.points[index * n * 4..(index + 1) * n * 4]
        .chunks_exact(4)
        .map(|p| [p[0], p[1], p[2], p[3]])
        .collect();
    let labels = set.labels[index * n..(index + 1) * n].to_vec();
    let raw = &set.states[index * 21..(index + 1) * 21];
    let mut states = [[0f32; 7]; 3];
    for (k, state) in states.iter_mut().enumerate() {
        state.copy_from_slice(&raw[k * 7..(k + 1) * 7]);
    }
    let has_motion =
        set.function[index] != Function::NoFunction.class_id() && raw.iter().any(|v| *v != 0.0);
    Ok(SceneView {
        points,
        labels,
        states: has_motion.then_some(states),
        path: has_motion.then(|| states.iter().map(|p| [p[0], p[1], p[2]]).collect()),
        number: Some(index),
    })
}

/// Renders the picked scenes of `set` and writes the sheet to `output` (PNG, atomically).
pub fn preview_set(
    gpu: &Gpu,
    set: &SceneSet,
    output: &Path,
    options: &PreviewOptions,
) -> Result<PreviewReport> {
    preview_set_named(
        gpu,
        set,
        &crate::vocab::Vocabulary::default(),
        output,
        options,
    )
}

/// [`preview_set`] for a dataset of `vocabulary` (class colours, legend names).
pub fn preview_set_named(
    gpu: &Gpu,
    set: &SceneSet,
    vocabulary: &crate::vocab::Vocabulary,
    output: &Path,
    options: &PreviewOptions,
) -> Result<PreviewReport> {
    if set.is_empty() {
        return Err(Error::Invalid("preview: the split has no scenes".into()));
    }
    if options.count == 0 {
        return Err(Error::Invalid("preview: --count must be at least 1".into()));
    }
    let scenes = pick_scenes(set.len(), options.count, options.seed);
    let views = scenes
        .iter()
        .map(|&i| scene_view(set, i))
        .collect::<Result<Vec<_>>>()?;
    let columns = options
        .columns
        .unwrap_or_else(|| (views.len() as f64).sqrt().ceil() as usize);
    let sheet = render::contact_sheet_named(gpu, &views, columns, options.tile, vocabulary)?;
    render::save_png_with_text(
        &sheet,
        output,
        &[("legend", render::legend_text(vocabulary))],
    )?;
    Ok(PreviewReport {
        scenes,
        width: sheet.width(),
        height: sheet.height(),
        output: output.to_path_buf(),
    })
}

/// `mechknow preview`: loads `split` of the shards under `data` and writes the sheet.
pub fn preview(
    gpu: &Gpu,
    data: &Path,
    split: Split,
    output: &Path,
    options: &PreviewOptions,
) -> Result<PreviewReport> {
    crate::io::atomic::check_output_file(output)?;
    let set = shard::load_split(data, split)?;
    let vocabulary = crate::vocab::or_default(
        shard::dataset_vocabulary(data)?,
        &data.display().to_string(),
    );
    preview_set_named(gpu, &set, &vocabulary, output, options)
}
