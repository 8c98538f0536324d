//! `mechknow generate` configuration (TOML). Every field has the paper's default, so an
//! empty file is the paper dataset; unknown keys and wrong types are errors that name
//! the key and the file. `[[objects]]` entries add real meshes and scans
//! (`data::objects`); their relative paths are taken from the config file's directory.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::catalogue::CatalogueCounts;
use super::objects::{self, ObjectEntry};
use super::pairs::{AddedClass, PairType};
use super::resample::Padding;
use super::shard::Split;
use super::views::ViewConfig;
use super::Category;
use crate::{Error, Result};

/// Scene counts per pair type, per split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SplitCounts {
    pub train: usize,
    pub val: usize,
    pub test: usize,
}

impl Default for SplitCounts {
    /// The paper's 500 training and 50 validation scenes per pair type; the paper has no
    /// synthetic test split, ours is as large as validation.
    fn default() -> Self {
        SplitCounts {
            train: 500,
            val: 50,
            test: 50,
        }
    }
}

impl SplitCounts {
    pub fn get(&self, split: Split) -> usize {
        match split {
            Split::Train => self.train,
            Split::Val => self.val,
            Split::Test => self.test,
        }
    }
}

/// Instances per category held out of training for the validation and test splits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeldOut {
    pub val: usize,
    pub test: usize,
}

impl Default for HeldOut {
    /// Three per category for validation (the paper); two for test (hammers have only 8).
    fn default() -> Self {
        HeldOut { val: 3, test: 2 }
    }
}

/// Per-object augmentation of a scene (paper Sec. III-E).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Augmentation {
    /// Uniform scale factor range about the object origin.
    pub scale: [f32; 2],
    /// Uniform translation range, metres, drawn independently per axis (x, y, z).
    pub translation_m: [f32; 2],
    /// Two objects whose (visible-point) centroids are closer than this are re-placed.
    pub min_centroid_distance_m: f32,
    /// Draws before giving up (placements per scene, and scenes with an empty anchor).
    pub max_attempts: usize,
    /// Uniform yaw range about the vertical axis through each object's origin, degrees
    /// (`[0, 0]`: not rotated, the paper's data).
    pub yaw_deg: [f32; 2],
    /// Where pour's middle and goal states come from (docs/state-labels.md).
    pub pour_approach: PourApproach,
    /// Standard deviation of Gaussian sensor noise added to every point per axis, metres.
    pub jitter_m: f32,
    /// Holes per object view: each drops the points within a random radius of a random
    /// view point, as missing depth pixels do.
    pub holes: usize,
    /// Radius range of the holes, metres.
    pub hole_radius_m: [f32; 2],
    /// Adds the pair types with a bottle, cup or bowl standing upside down
    /// (`pairs::UPSIDE_DOWN_PAIR_TYPES`): would-be pours labelled no function, and
    /// grasps of inverted bottles and cups. Off (the paper's data) it is left out of
    /// the stored config, so existing configs keep their metadata and scenes.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub upside_down: bool,
    /// Adds the ordered container pairs the paper's table leaves out
    /// (`pairs::REVERSED_PAIR_TYPES`): the reversed pours and two containers of one
    /// category, labelled no function, so inference's every-order scoring has seen
    /// them. Left out of the stored config when off.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub reversed_pairs: bool,
    /// Adds the reversed container orders with one object upside down
    /// (`pairs::REVERSED_UPSIDE_DOWN_PAIR_TYPES`, e.g. an upside-down bowl first),
    /// labelled no function. Needs `upside_down` and `reversed_pairs`. Left out of the
    /// stored config when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reversed_upside_down: bool,
    /// Crops each open drawer's view as the contain chain crops its scan
    /// (`data::drawer::open_drawer_box` from the closed twin seen from the same camera,
    /// the true handle, the outward axis and the opening, in the placed scene), so
    /// the contain scenes show the drawer the network gets after the crop. Left out
    /// of the stored config when off.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub crop_open_drawer: bool,
}

/// The direction pour's middle and goal states approach the associated mouth from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PourApproach {
    /// Along scene x only, from the activated object's side (the paper's data).
    #[default]
    XSides,
    /// Along the horizontal direction from the activated mouth to the associated mouth,
    /// whatever its azimuth.
    Facing,
}

impl Default for Augmentation {
    fn default() -> Self {
        Augmentation {
            scale: [0.8, 1.2],
            translation_m: [-1.0, 1.0],
            min_centroid_distance_m: 0.2,
            max_attempts: 1000,
            yaw_deg: [0.0, 0.0],
            pour_approach: PourApproach::XSides,
            jitter_m: 0.0,
            holes: 0,
            hole_radius_m: [0.01, 0.03],
            upside_down: false,
            reversed_pairs: false,
            reversed_upside_down: false,
            crop_open_drawer: false,
        }
    }
}

/// Everything `mechknow generate` needs; defaults are the paper's dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GenerateConfig {
    pub seed: u64,
    pub catalogue: CatalogueCounts,
    /// Surface samples per instance before partial views (paper: 100,000).
    pub samples_per_instance: usize,
    pub views: ViewConfig,
    /// Points per scene after resampling (paper: 2,400).
    pub points_per_scene: usize,
    pub padding: Padding,
    pub scenes_per_pair: SplitCounts,
    pub held_out: HeldOut,
    /// Scenes per shard file.
    pub shard_size: usize,
    pub augmentation: Augmentation,
    /// The pair types scene `i` cycles through, by name (`"grasp(drawer)"`,
    /// `"contain(drawer_open,case)"`, any of `pairs::ALL_PAIR_TYPES`), in this
    /// order. Empty (the default, then left out of the stored config): the paper's 24
    /// and those `augmentation.upside_down` and `reversed_pairs` add.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub pair_types: Vec<String>,
    /// Real objects from files, each in the split it names next to the catalogue's
    /// instances. Left out of the JSON when empty, so that configs without files
    /// store the same metadata as before the list existed.
    #[serde(
        deserialize_with = "objects::deserialize_entries",
        skip_serializing_if = "Vec::is_empty"
    )]
    pub objects: Vec<ObjectEntry>,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        GenerateConfig {
            seed: 0,
            catalogue: CatalogueCounts::default(),
            samples_per_instance: 100_000,
            views: ViewConfig::default(),
            points_per_scene: 2400,
            padding: Padding::Repeat,
            scenes_per_pair: SplitCounts::default(),
            held_out: HeldOut::default(),
            shard_size: 1000,
            augmentation: Augmentation::default(),
            pair_types: Vec::new(),
            objects: Vec::new(),
        }
    }
}

impl GenerateConfig {
    /// Parses and validates TOML; `origin` names the source in errors. Relative
    /// `[[objects]]` paths are taken from the current directory
    /// ([`GenerateConfig::from_toml_in`] takes another).
    pub fn from_toml(text: &str, origin: &str) -> Result<GenerateConfig> {
        Self::from_toml_in(text, origin, Path::new(""))
    }

    /// [`GenerateConfig::from_toml`] with relative `[[objects]]` paths taken from
    /// `base` (itself relative to the current directory when relative). No file is
    /// read: `data::objects::load_objects` does that.
    pub fn from_toml_in(text: &str, origin: &str, base: &Path) -> Result<GenerateConfig> {
        let mut config: GenerateConfig =
            toml::from_str(text).map_err(|e| Error::config(origin, e.to_string()))?;
        objects::resolve_paths(&mut config.objects, base)
            .map_err(|e| Error::config(origin, e.to_string()))?;
        config
            .validate()
            .map_err(|e| Error::config(origin, e.to_string()))?;
        Ok(config)
    }

    /// Reads a config file; relative `[[objects]]` paths are taken from its directory.
    pub fn load(path: &Path) -> Result<GenerateConfig> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new(""));
        Self::from_toml_in(&text, &path.display().to_string(), base)
    }

    /// Checks ranges and that every split has the instances it needs.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(m));
        if self.samples_per_instance == 0 {
            return bad("samples_per_instance must be at least 1".into());
        }
        if self.points_per_scene == 0 {
            return bad("points_per_scene must be at least 1".into());
        }
        if self.shard_size == 0 {
            return bad("shard_size must be at least 1".into());
        }
        if self.views.views == 0 {
            return bad("views.views must be at least 1".into());
        }
        self.check_limits()?;
        let a = &self.augmentation;
        let [s0, s1] = a.scale;
        if !(s0.is_finite() && s1.is_finite() && s0 > 0.0 && s0 <= s1) {
            return bad(format!(
                "augmentation.scale must be 0 < lo <= hi, got {:?}",
                a.scale
            ));
        }
        let [t0, t1] = a.translation_m;
        if !(t0.is_finite() && t1.is_finite() && t0 <= t1) {
            return bad(format!(
                "augmentation.translation_m must be finite with lo <= hi, got {:?}",
                a.translation_m
            ));
        }
        if !(a.min_centroid_distance_m.is_finite() && a.min_centroid_distance_m >= 0.0) {
            return bad(format!(
                "augmentation.min_centroid_distance_m must be >= 0, got {}",
                a.min_centroid_distance_m
            ));
        }
        if a.max_attempts == 0 {
            return bad("augmentation.max_attempts must be at least 1".into());
        }
        let [y0, y1] = a.yaw_deg;
        if !(y0.is_finite() && y1.is_finite() && y0 <= y1 && y1 - y0 <= 360.0) {
            return bad(format!(
                "augmentation.yaw_deg must be finite with lo <= hi and hi - lo <= 360, got {:?}",
                a.yaw_deg
            ));
        }
        if !(a.jitter_m.is_finite() && (0.0..=0.05).contains(&a.jitter_m)) {
            return bad(format!(
                "augmentation.jitter_m must be in [0, 0.05] m, got {}",
                a.jitter_m
            ));
        }
        let [h0, h1] = a.hole_radius_m;
        if !(h0.is_finite() && h1.is_finite() && 0.0 < h0 && h0 <= h1 && h1 <= 0.2) {
            return bad(format!(
                "augmentation.hole_radius_m must be 0 < lo <= hi <= 0.2 m, got {:?}",
                a.hole_radius_m
            ));
        }
        if a.holes > 16 {
            return bad(format!(
                "augmentation.holes = {} is more than 16 per object view",
                a.holes
            ));
        }
        objects::validate_entries(&self.objects)?;
        self.check_pair_types()?;
        let types = self.pair_types();
        for category in Category::ALL {
            let used = types
                .iter()
                .any(|p| p.activated == category || p.associated == Some(category));
            if used {
                self.check_instances(category)?;
            }
        }
        if types.iter().any(|p| p.upside_down.is_some()) {
            self.check_upside_down()?;
        }
        if types.iter().any(|p| p.open.is_some()) {
            self.check_open()?;
        }
        Ok(())
    }

    /// `pair_types` names known pair types, each once, and is not combined with the
    /// options that choose a table.
    fn check_pair_types(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(m));
        let a = &self.augmentation;
        if a.reversed_upside_down && !(a.upside_down && a.reversed_pairs) {
            return bad(
                "augmentation.reversed_upside_down adds the reversed orders of the upside-down pairs: it needs augmentation.upside_down = true and augmentation.reversed_pairs = true".into(),
            );
        }
        if self.pair_types.is_empty() {
            return Ok(());
        }
        if a.upside_down || a.reversed_pairs || a.reversed_upside_down {
            return bad(
                "pair_types lists the pair types itself: drop augmentation.upside_down, reversed_pairs and reversed_upside_down, and list the types they add by name instead".into(),
            );
        }
        for (i, name) in self.pair_types.iter().enumerate() {
            if PairType::from_name(name).is_none() {
                let known: Vec<String> = super::pairs::ALL_PAIR_TYPES
                    .iter()
                    .map(PairType::name)
                    .collect();
                return bad(format!(
                    "pair_types[{i}] = \"{name}\" is no pair type; known: {}",
                    known.join(", ")
                ));
            }
            if self.pair_types[..i].contains(name) {
                return bad(format!("pair_types lists \"{name}\" twice"));
            }
        }
        Ok(())
    }

    /// A pair type with an open drawer draws from the open state of catalogue
    /// drawers (files have none), so every split with scenes needs a catalogue drawer.
    fn check_open(&self) -> Result<()> {
        let have = self.catalogue.drawer;
        for split in Split::ALL {
            if self.scenes_per_pair.get(split) == 0 {
                continue;
            }
            let catalogue = match split {
                Split::Val => self.held_out.val,
                Split::Test => self.held_out.test,
                Split::Train => have.saturating_sub(self.held_out.val + self.held_out.test),
            }
            .min(have);
            if catalogue == 0 {
                return Err(Error::Invalid(format!(
                    "an open drawer's pair type needs a catalogue drawer in the {} split (only the catalogue makes the open state): catalogue.drawer = {have}, held_out val {} test {}",
                    split.name(),
                    self.held_out.val,
                    self.held_out.test
                )));
            }
        }
        Ok(())
    }

    /// Whether `[[objects]]` entry `entry` can be turned upside down: a mesh file
    /// (`.obj`, `.stl`, `.off`), whose views are rendered again; a scan is a single
    /// fixed view, and `.ply` may be either.
    pub fn can_turn_upside_down(entry: &ObjectEntry) -> bool {
        entry.kind() == Ok(objects::FileKind::Mesh)
    }

    /// With `augmentation.upside_down`, every split with scenes has a bottle, cup and
    /// bowl that can be turned upside down (a catalogue instance or a mesh file).
    fn check_upside_down(&self) -> Result<()> {
        for category in super::pairs::UPSIDE_DOWN_CATEGORIES {
            if self.catalogue.get(category) > 0 {
                continue;
            }
            for split in Split::ALL {
                let meshes = self
                    .objects
                    .iter()
                    .filter(|e| e.category == category && e.split == split)
                    .filter(|e| Self::can_turn_upside_down(e))
                    .count();
                if self.scenes_per_pair.get(split) > 0 && meshes == 0 {
                    return Err(Error::Invalid(format!(
                        "augmentation.upside_down needs a {category} that can be turned upside down in the {} split: catalogue.{category} = 0 and no [[objects]] mesh entry (.obj, .stl, .off) has category = \"{category}\", split = \"{}\"",
                        split.name(),
                        split.name()
                    )));
                }
            }
        }
        Ok(())
    }

    /// Every size that reaches an allocation against `crate::limits`, before any work.
    fn check_limits(&self) -> Result<()> {
        use crate::limits::{self, check};
        check(
            "samples_per_instance",
            self.samples_per_instance,
            limits::SURFACE_POINTS,
        )?;
        check(
            "points_per_scene",
            self.points_per_scene,
            limits::POINTS_PER_SCENE,
        )?;
        check("shard_size", self.shard_size, limits::SHARD_SIZE)?;
        // Both factors are bounded above, so the product cannot overflow.
        check(
            "shard_size * points_per_scene",
            self.shard_size * self.points_per_scene,
            limits::SHARD_POINTS,
        )?;
        check("views.views", self.views.views, limits::VIEWS)?;
        for split in Split::ALL {
            check(
                &format!("scenes_per_pair.{}", split.name()),
                self.scenes_per_pair.get(split),
                limits::SCENES_PER_PAIR,
            )?;
        }
        check(
            "held_out.val",
            self.held_out.val,
            limits::CATALOGUE_INSTANCES,
        )?;
        check(
            "held_out.test",
            self.held_out.test,
            limits::CATALOGUE_INSTANCES,
        )?;
        for category in Category::ALL {
            check(
                &format!("catalogue.{category}"),
                self.catalogue.get(category),
                limits::CATALOGUE_INSTANCES,
            )?;
        }
        for (key, side) in [
            ("views.intrinsics.width", self.views.intrinsics.width),
            ("views.intrinsics.height", self.views.intrinsics.height),
        ] {
            check(key, side as usize, limits::IMAGE_SIDE as usize)?;
        }
        self.views.validate()
    }

    /// `[[objects]]` entries of `category` in `split`.
    pub fn file_objects(&self, category: Category, split: Split) -> usize {
        self.objects
            .iter()
            .filter(|e| e.category == category && e.split == split)
            .count()
    }

    /// Every split with scenes has a `category` instance. Catalogue instances are held
    /// out as `held_out` says whenever the catalogue has any of the category; a
    /// category without catalogue instances comes from files alone.
    fn check_instances(&self, category: Category) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(m));
        let have = self.catalogue.get(category);
        let files = |split: Split| self.file_objects(category, split);
        if have == 0 {
            if let Some(split) = Split::ALL
                .into_iter()
                .find(|&s| self.scenes_per_pair.get(s) > 0 && files(s) == 0)
            {
                return bad(format!(
                    "no {category} instance for the {} split: catalogue.{category} = 0 and no [[objects]] entry has category = \"{category}\", split = \"{}\" (scenes_per_pair.{} = {}); add one, or catalogue instances",
                    split.name(),
                    split.name(),
                    split.name(),
                    self.scenes_per_pair.get(split)
                ));
            }
            return Ok(());
        }
        // Held-out instances are reserved even for a split with no scenes.
        let mut need = self.held_out.val.saturating_add(self.held_out.test);
        for (split, held) in [
            (Split::Val, self.held_out.val),
            (Split::Test, self.held_out.test),
        ] {
            if self.scenes_per_pair.get(split) > 0 && held == 0 && files(split) == 0 {
                return bad(format!(
                    "held_out.{} is 0 but scenes_per_pair.{} is {}: the split would have no {category} instance (hold some out, or add an [[objects]] entry with category = \"{category}\", split = \"{}\")",
                    split.name(),
                    split.name(),
                    self.scenes_per_pair.get(split),
                    split.name()
                ));
            }
        }
        if self.scenes_per_pair.train > 0 && files(Split::Train) == 0 {
            need += 1;
        }
        if have < need {
            return bad(format!(
                "catalogue.{category} = {have} instances, but the splits need {need} (held_out val {} + test {} + at least 1 for training unless [[objects]] give the train split a {category})",
                self.held_out.val, self.held_out.test
            ));
        }
        Ok(())
    }

    /// The pair types scene `i` cycles through (`i % len`): the `pair_types` list
    /// (names that name no pair type are left out; `validate` refuses them), else the
    /// table of the augmentation options.
    pub fn pair_types(&self) -> Vec<PairType> {
        if self.pair_types.is_empty() {
            if self.augmentation.reversed_upside_down {
                return super::pairs::pair_types_with_reversed_upside_down().to_vec();
            }
            return super::pairs::pair_types(
                self.augmentation.upside_down,
                self.augmentation.reversed_pairs,
            )
            .to_vec();
        }
        self.pair_types
            .iter()
            .filter_map(|n| PairType::from_name(n))
            .collect()
    }

    /// The vocabulary of the dataset: the default, with the classes the pair types
    /// add (all of [`AddedClass::ALL`] up to the last one used, so ids stay fixed)
    /// and all categories once a pair type uses one beyond the paper's six.
    pub fn vocabulary(&self) -> crate::vocab::Vocabulary {
        let types = self.pair_types();
        let mut v = crate::vocab::Vocabulary::default();
        let used = AddedClass::ALL
            .iter()
            .rposition(|c| types.iter().any(|p| p.class == Some(*c)));
        if let Some(last) = used {
            for c in &AddedClass::ALL[..=last] {
                v.functions.push(c.name().to_string());
                v.like.insert(c.name().to_string(), c.like());
            }
        }
        let beyond = |c: Category| usize::from(c.id()) >= v.categories.len();
        if types
            .iter()
            .any(|p| beyond(p.activated) || p.associated.is_some_and(beyond))
        {
            v.categories = Category::ALL.iter().map(|c| c.name().to_string()).collect();
        }
        v
    }

    /// Scenes in `split` (all pair types).
    pub fn scenes_in(&self, split: Split) -> usize {
        self.scenes_per_pair.get(split) * self.pair_types().len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configs_without_the_few_shot_keys_store_the_same_json() {
        let json = serde_json::to_string(&GenerateConfig::default()).unwrap();
        for key in ["drawer", "case", "pair_types"] {
            assert!(!json.contains(key), "{key} in {json}");
        }
        let d = GenerateConfig::default();
        assert_eq!(d.pair_types().len(), 24);
        assert!(d.vocabulary().is_default());
    }

    #[test]
    fn the_contain_config_lists_its_types_and_vocabulary() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/configs/data-contain.toml");
        let c = GenerateConfig::load(&path).unwrap();
        let names: Vec<String> = c.pair_types().iter().map(PairType::name).collect();
        assert_eq!(
            names,
            ["grasp(drawer)", "grasp(case)", "contain(drawer_open,case)"]
        );
        assert_eq!(c.scenes_in(Split::Train), 3 * 350);
        let v = c.vocabulary();
        v.validate().unwrap();
        assert_eq!(v.name(5), "contain");
        assert_eq!(v.rule(5), Some(crate::vocab::Function::Support));
        assert_eq!(v.categories.len(), 8);
        v.check_extends(&crate::vocab::Vocabulary::default(), "test")
            .unwrap();
    }

    #[test]
    fn reversed_upside_down_needs_both_options_and_adds_six_types() {
        let load =
            |aug: &str| GenerateConfig::from_toml(&format!("[augmentation]\n{aug}\n"), "t.toml");
        let all =
            load("upside_down = true\nreversed_pairs = true\nreversed_upside_down = true").unwrap();
        assert_eq!(all.pair_types().len(), 44);
        assert!(serde_json::to_string(&all)
            .unwrap()
            .contains("reversed_upside_down"));
        let both = load("upside_down = true\nreversed_pairs = true").unwrap();
        assert_eq!(both.pair_types().len(), 38);
        assert!(!serde_json::to_string(&both)
            .unwrap()
            .contains("reversed_upside_down"));
        for aug in [
            "reversed_upside_down = true",
            "upside_down = true\nreversed_upside_down = true",
            "reversed_pairs = true\nreversed_upside_down = true",
        ] {
            let e = load(aug).unwrap_err().to_string();
            assert!(
                e.contains("reversed_upside_down") && e.contains("upside_down = true"),
                "{aug}: {e}"
            );
        }
    }

    #[test]
    fn bad_pair_type_lists_are_refused() {
        let base = "[catalogue]\ndrawer = 3\ncase = 3\n[held_out]\nval = 1\ntest = 1\n";
        let load = |extra: &str| {
            GenerateConfig::from_toml(&format!("{extra}\n{base}"), "t.toml")
                .map(|_| ())
                .map_err(|e| e.to_string())
        };
        load("pair_types = [\"grasp(drawer)\", \"contain(drawer_open,case)\"]").unwrap();
        let e = load("pair_types = [\"contain(case,drawer)\"]").unwrap_err();
        assert!(
            e.contains("pair_types[0] = \"contain(case,drawer)\" is no pair type"),
            "{e}"
        );
        let e = load("pair_types = [\"grasp(case)\", \"grasp(case)\"]").unwrap_err();
        assert!(e.contains("twice"), "{e}");
        let e =
            load("pair_types = [\"grasp(case)\"]\n[augmentation]\nupside_down = true").unwrap_err();
        assert!(e.contains("drop augmentation.upside_down"), "{e}");
        // Only the catalogue makes open drawers.
        let e = GenerateConfig::from_toml(
            "pair_types = [\"contain(drawer_open,case)\"]\n[catalogue]\ncase = 3\n[held_out]\nval = 1\ntest = 1",
            "t.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("catalogue.drawer = 0"), "{e}");
        // A category the pair types use needs instances; the paper's defaults need none.
        let e = GenerateConfig::from_toml("pair_types = [\"grasp(case)\"]", "t.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("no case instance"), "{e}");
    }
}
