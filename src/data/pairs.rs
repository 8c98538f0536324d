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
}

const fn pair(function: Function, activated: Category, associated: Category) -> PairType {
    PairType {
        function,
        activated,
        associated: Some(associated),
    }
}

const fn single(activated: Category) -> PairType {
    PairType {
        function: Function::Grasp,
        activated,
        associated: None,
    }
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

impl PairType {
    /// `pair_type` id (index in [`PAIR_TYPES`]).
    pub fn id(&self) -> u8 {
        PAIR_TYPES.iter().position(|p| p == self).unwrap_or(255) as u8
    }

    pub fn from_id(id: u8) -> Option<PairType> {
        PAIR_TYPES.get(id as usize).copied()
    }

    /// e.g. `pour(bottle,cup)`, `grasp(food)`.
    pub fn name(&self) -> String {
        match self.associated {
            Some(b) => format!("{}({},{})", self.function.name(), self.activated, b),
            None => format!("{}({})", self.function.name(), self.activated),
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
        assert_eq!(PairType::from_id(24), None);
    }
}
