//! The paper's object-pair types and their per-point function labels (Sec. III-E).
//!
//! The first object of a pair is the activated one. The 24 types (4 grasp, 3 pour,
//! 4 pound, 3 support, 10 no function) with 500 training scenes each give the paper's
//! 12,000 training clouds (2,000 grasp, 1,500 pour, 2,000 pound, 1,500 support,
//! 5,000 no function).

use serde::{Deserialize, Serialize};

use super::{Category, Function, Part};
use crate::infer::ObjectRole;

use Category::{Bottle, Bowl, Cup, Food, Hammer, Plate};

/// One pair type: the function and the categories of the activated and (optionally)
/// associated object.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PairType {
    pub function: Function,
    pub activated: Category,
    /// `None` for single-object grasp scenes.
    pub associated: Option<Category>,
    /// The object that stands upside down (mouth down), if any
    /// ([`UPSIDE_DOWN_PAIR_TYPES`]); left out of the JSON when `None`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upside_down: Option<ObjectRole>,
}

const fn pair(function: Function, activated: Category, associated: Category) -> PairType {
    PairType {
        function,
        activated,
        associated: Some(associated),
        upside_down: None,
    }
}

const fn single(activated: Category) -> PairType {
    PairType {
        function: Function::Grasp,
        activated,
        associated: None,
        upside_down: None,
    }
}

const fn inverted(mut pair: PairType, role: ObjectRole) -> PairType {
    pair.upside_down = Some(role);
    pair
}

/// All pair types; the index in this table is the `pair_type` id stored in shards.
pub const PAIR_TYPES: [PairType; 24] = [
    single(Bottle),
    single(Cup),
    single(Hammer),
    single(Food),
    pair(Function::Pour, Bottle, Cup),
    pair(Function::Pour, Bottle, Bowl),
    pair(Function::Pour, Cup, Bowl),
    pair(Function::Pound, Hammer, Cup),
    pair(Function::Pound, Hammer, Bottle),
    pair(Function::Pound, Hammer, Bowl),
    pair(Function::Pound, Hammer, Food),
    pair(Function::Support, Plate, Cup),
    pair(Function::Support, Plate, Bottle),
    pair(Function::Support, Plate, Food),
    // "(other objects, hammer)" and "(other objects, plate)".
    pair(Function::NoFunction, Bottle, Hammer),
    pair(Function::NoFunction, Bowl, Hammer),
    pair(Function::NoFunction, Cup, Hammer),
    pair(Function::NoFunction, Food, Hammer),
    pair(Function::NoFunction, Plate, Hammer),
    pair(Function::NoFunction, Bottle, Plate),
    pair(Function::NoFunction, Bowl, Plate),
    pair(Function::NoFunction, Cup, Plate),
    pair(Function::NoFunction, Hammer, Plate),
    pair(Function::NoFunction, Food, Plate),
];

/// Pair types with a container standing upside down (mouth down), generated only with
/// `augmentation.upside_down` (ids 24 to 31, after [`PAIR_TYPES`]).
///
/// A container whose mouth faces down can neither receive nor give a pour, so the
/// would-be pours with the associated or the activated container upside down are no
/// function (every point). The grasp scenes of an upside-down bottle or cup keep
/// grasp usable on inverted objects: the same graspable part and grasp state as
/// upright, from the inverted geometry.
pub const UPSIDE_DOWN_PAIR_TYPES: [PairType; 8] = [
    inverted(
        pair(Function::NoFunction, Bottle, Cup),
        ObjectRole::Associated,
    ),
    inverted(
        pair(Function::NoFunction, Bottle, Bowl),
        ObjectRole::Associated,
    ),
    inverted(
        pair(Function::NoFunction, Cup, Bowl),
        ObjectRole::Associated,
    ),
    inverted(
        pair(Function::NoFunction, Bottle, Cup),
        ObjectRole::Activated,
    ),
    inverted(
        pair(Function::NoFunction, Bottle, Bowl),
        ObjectRole::Activated,
    ),
    inverted(pair(Function::NoFunction, Cup, Bowl), ObjectRole::Activated),
    inverted(single(Bottle), ObjectRole::Activated),
    inverted(single(Cup), ObjectRole::Activated),
];

/// The categories that stand upside down in [`UPSIDE_DOWN_PAIR_TYPES`].
pub const UPSIDE_DOWN_CATEGORIES: [Category; 3] = [Bottle, Cup, Bowl];

/// [`PAIR_TYPES`] followed by [`UPSIDE_DOWN_PAIR_TYPES`]: the index is the id.
pub const ALL_PAIR_TYPES: [PairType; 32] = {
    let mut out = [PAIR_TYPES[0]; 32];
    let mut i = 0;
    while i < PAIR_TYPES.len() {
        out[i] = PAIR_TYPES[i];
        i += 1;
    }
    while i < out.len() {
        out[i] = UPSIDE_DOWN_PAIR_TYPES[i - PAIR_TYPES.len()];
        i += 1;
    }
    out
};

/// The pair types a dataset cycles through: the paper's 24, then the upside-down
/// ones when `upside_down`.
pub fn pair_types(upside_down: bool) -> &'static [PairType] {
    if upside_down {
        &ALL_PAIR_TYPES
    } else {
        &PAIR_TYPES
    }
}

impl PairType {
    /// `pair_type` id (index in [`ALL_PAIR_TYPES`]).
    pub fn id(&self) -> u8 {
        ALL_PAIR_TYPES.iter().position(|p| p == self).unwrap_or(255) as u8
    }

    pub fn from_id(id: u8) -> Option<PairType> {
        ALL_PAIR_TYPES.get(id as usize).copied()
    }

    /// Whether the object of `role` stands upside down.
    pub fn is_upside_down(&self, role: ObjectRole) -> bool {
        self.upside_down == Some(role)
    }

    /// e.g. `pour(bottle,cup)`, `grasp(food)`, `no_function(bottle,cup_upside_down)`.
    pub fn name(&self) -> String {
        let tag = |role| {
            if self.is_upside_down(role) {
                "_upside_down"
            } else {
                ""
            }
        };
        let a = format!("{}{}", self.activated, tag(ObjectRole::Activated));
        match self.associated {
            Some(b) => format!(
                "{}({a},{b}{})",
                self.function.name(),
                tag(ObjectRole::Associated)
            ),
            None => format!("{}({a})", self.function.name()),
        }
    }

    /// The object whose states the trajectory describes (see docs/state-labels.md):
    /// the activated one for grasp, pour and pound, the associated one for support,
    /// none for no function.
    pub fn moving_object(&self) -> Option<ObjectRole> {
        match self.function {
            Function::NoFunction => None,
            Function::Support => Some(ObjectRole::Associated),
            _ => Some(ObjectRole::Activated),
        }
    }
}

/// The part of a single object that carries the grasp label.
///
/// Bottle: body; cup: the handle if the instance has one, else the body; hammer: the
/// handle; food: the whole object. Other categories are not grasp objects (`None`).
pub fn grasp_part(category: Category, has_handle: bool) -> Option<GraspPart> {
    match category {
        Bottle => Some(GraspPart::Only(Part::Body)),
        Cup if has_handle => Some(GraspPart::Only(Part::Handle)),
        Cup => Some(GraspPart::Only(Part::Body)),
        Hammer => Some(GraspPart::Only(Part::Handle)),
        Food => Some(GraspPart::Whole),
        Bowl | Plate => None,
    }
}

/// Which points of an object a rule selects.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GraspPart {
    Only(Part),
    Whole,
}

impl GraspPart {
    pub fn contains(self, part: Part) -> bool {
        match self {
            GraspPart::Only(p) => p == part,
            GraspPart::Whole => true,
        }
    }
}

/// Function label of one point of `role`'s object (of `category`, part `part`) in a
/// scene of `pair`. `has_handle` only matters for grasped cups.
///
/// Pour: the mouth parts of both objects. Pound: the hammer head and the whole
/// associated object. Support: the plate's support surface and the whole supported
/// object. Grasp: the graspable part ([`grasp_part`]). Everything else, and every
/// point of a no-function pair, is no function.
pub fn point_label(
    pair: &PairType,
    role: ObjectRole,
    category: Category,
    part: Part,
    has_handle: bool,
) -> Function {
    let labelled = match (pair.function, role) {
        (Function::NoFunction, _) => false,
        (Function::Grasp, ObjectRole::Activated) => {
            grasp_part(category, has_handle).is_some_and(|g| g.contains(part))
        }
        (Function::Grasp, ObjectRole::Associated) => false,
        (Function::Pour, _) => part == Part::Mouth,
        (Function::Pound, ObjectRole::Activated) => part == Part::Head,
        (Function::Pound, ObjectRole::Associated) => true,
        (Function::Support, ObjectRole::Activated) => part == Part::SupportSurface,
        (Function::Support, ObjectRole::Associated) => true,
    };
    if labelled {
        pair.function
    } else {
        Function::NoFunction
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_matches_the_paper_counts() {
        let count = |f: Function| PAIR_TYPES.iter().filter(|p| p.function == f).count();
        assert_eq!(count(Function::Grasp), 4);
        assert_eq!(count(Function::Pour), 3);
        assert_eq!(count(Function::Pound), 4);
        assert_eq!(count(Function::Support), 3);
        assert_eq!(count(Function::NoFunction), 10);
        for (i, p) in PAIR_TYPES.iter().enumerate() {
            assert_eq!(p.id() as usize, i, "{}", p.name());
            assert_eq!(PairType::from_id(i as u8), Some(*p));
            assert_eq!(p.associated.is_none(), p.function == Function::Grasp);
        }
        assert_eq!(PairType::from_id(24), Some(UPSIDE_DOWN_PAIR_TYPES[0]));
        assert_eq!(PairType::from_id(32), None);
    }

    #[test]
    fn upside_down_types_follow_the_paper_table() {
        assert_eq!(pair_types(false), &PAIR_TYPES[..]);
        assert_eq!(&pair_types(true)[..24], &PAIR_TYPES[..]);
        for (i, p) in ALL_PAIR_TYPES.iter().enumerate() {
            assert_eq!(p.id() as usize, i, "{}", p.name());
            assert_eq!(p.upside_down.is_some(), i >= 24, "{}", p.name());
        }
        let names: std::collections::HashSet<String> =
            ALL_PAIR_TYPES.iter().map(|p| p.name()).collect();
        assert_eq!(names.len(), 32, "names are unique");
        for p in &UPSIDE_DOWN_PAIR_TYPES {
            let upright = PairType {
                upside_down: None,
                ..*p
            };
            if p.function == Function::Grasp {
                assert!(PAIR_TYPES.contains(&upright), "{}", p.name());
            } else {
                assert_eq!(p.function, Function::NoFunction);
                let pour = PairType {
                    function: Function::Pour,
                    ..upright
                };
                assert!(
                    PAIR_TYPES.contains(&pour),
                    "{} is a would-be pour",
                    p.name()
                );
            }
        }
        assert_eq!(
            UPSIDE_DOWN_PAIR_TYPES[0].name(),
            "no_function(bottle,cup_upside_down)"
        );
        assert_eq!(UPSIDE_DOWN_PAIR_TYPES[7].name(), "grasp(cup_upside_down)");
        // JSON of the paper's types is unchanged by the field.
        let json = serde_json::to_string(&PAIR_TYPES[4]).unwrap();
        assert!(!json.contains("upside_down"), "{json}");
    }
}
