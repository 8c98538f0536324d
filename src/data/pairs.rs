//! The paper's object-pair types and their per-point function labels (Sec. III-E).
//!
//! The first object of a pair is the activated one. The 24 types (4 grasp, 3 pour,
//! 4 pound, 3 support, 10 no function) with 500 training scenes each give the paper's
//! 12,000 training clouds (2,000 grasp, 1,500 pour, 2,000 pound, 1,500 support,
//! 5,000 no function).

use serde::{Deserialize, Serialize};

use super::{Category, Function, Part};
use crate::vocab::ObjectRole;
use crate::vocab::NUM_CLASSES;

use Category::{Bottle, Bowl, Case, Cup, Drawer, Food, Hammer, Plate};

/// Function classes that pair types add after the five built-in ones, each
/// following the rules of a built-in function (`vocab::Vocabulary::like`). Class ids
/// are 5 + the index in [`AddedClass::ALL`], so that they do not depend on which of
/// them a dataset uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AddedClass {
    /// Putting an object into an open drawer (Sec. IV-E): like support, the
    /// container is activated and the contained object moves.
    Contain,
}

impl AddedClass {
    pub const ALL: [AddedClass; 1] = [AddedClass::Contain];

    pub fn name(self) -> &'static str {
        match self {
            AddedClass::Contain => "contain",
        }
    }

    /// The built-in function whose rules it follows.
    pub fn like(self) -> Function {
        match self {
            AddedClass::Contain => Function::Support,
        }
    }

    /// Its class id: after the built-in classes, in [`AddedClass::ALL`] order.
    pub fn class_id(self) -> u8 {
        let index = AddedClass::ALL.iter().position(|c| *c == self).unwrap_or(0);
        (NUM_CLASSES + index) as u8
    }
}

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
    /// The object shown in its open state (a drawer pulled out), if any
    /// ([`CONTAIN_PAIR_TYPES`]); left out of the JSON when `None`. Without it a
    /// drawer is closed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub open: Option<ObjectRole>,
    /// The class the function points carry when it is not `function` itself: a class
    /// added after the built-in ones, which follows `function`'s rules (which object
    /// moves, which part anchors each state). Left out of the JSON when `None`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<AddedClass>,
}

const fn pair(function: Function, activated: Category, associated: Category) -> PairType {
    PairType {
        function,
        activated,
        associated: Some(associated),
        upside_down: None,
        open: None,
        class: None,
    }
}

const fn single(activated: Category) -> PairType {
    PairType {
        function: Function::Grasp,
        activated,
        associated: None,
        upside_down: None,
        open: None,
        class: None,
    }
}

/// `pair` with the object of `role` open and its function points labelled `class`.
const fn opened_as(mut pair: PairType, role: ObjectRole, class: AddedClass) -> PairType {
    pair.open = Some(role);
    pair.class = Some(class);
    pair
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

/// Pair types the paper's table leaves out but inference meets, generated only with
/// `augmentation.reversed_pairs` (ids 32 to 37, after [`UPSIDE_DOWN_PAIR_TYPES`]).
///
/// Inference scores every ordered pair of the objects it sees, so a bottle and a cup
/// are also scored as (cup, bottle), and two cups as (cup, cup). The paper's pours
/// only go from the smaller into the larger container, so the reversed pours and
/// two containers of one category are no function (every point). The reversed
/// pounds and supports are already in [`PAIR_TYPES`] ("other objects, hammer",
/// "other objects, plate").
pub const REVERSED_PAIR_TYPES: [PairType; 6] = [
    pair(Function::NoFunction, Cup, Bottle),
    pair(Function::NoFunction, Bowl, Bottle),
    pair(Function::NoFunction, Bowl, Cup),
    pair(Function::NoFunction, Bottle, Bottle),
    pair(Function::NoFunction, Cup, Cup),
    pair(Function::NoFunction, Bowl, Bowl),
];

/// The few-shot task of Sec. IV-E (ids 38 to 40, after [`REVERSED_PAIR_TYPES`]),
/// generated only when a config lists them in `pair_types`: grasping a closed
/// drawer's handle, grasping a case, and putting the case into the open drawer
/// (`contain`, which follows support's rules: the open drawer is the activated
/// object, its exposed interior and the whole case carry the label, the case moves).
pub const CONTAIN_PAIR_TYPES: [PairType; 3] = [
    single(Drawer),
    single(Case),
    opened_as(
        pair(Function::Support, Drawer, Case),
        ObjectRole::Activated,
        AddedClass::Contain,
    ),
];

/// The reversed container orders with one object upside down (ids 41 to 46, after
/// [`CONTAIN_PAIR_TYPES`]), generated only with `augmentation.reversed_upside_down`
/// (which needs `upside_down` and `reversed_pairs`): every order of two containers
/// with one inverted that [`UPSIDE_DOWN_PAIR_TYPES`] leaves out. Inference meets them
/// whenever an upside-down container stands beside another object, and a model that
/// never saw an upside-down bowl first answers that order arbitrarily (pound or
/// support on an upside-down bowl); every point no function. They are the reversed
/// pours of [`REVERSED_PAIR_TYPES`] with either object inverted.
pub const REVERSED_UPSIDE_DOWN_PAIR_TYPES: [PairType; 6] = inverted_each(&[
    REVERSED_PAIR_TYPES[0],
    REVERSED_PAIR_TYPES[1],
    REVERSED_PAIR_TYPES[2],
]);

/// Each of `pairs` with its activated object upside down, then each with its
/// associated one (const, for the table above).
const fn inverted_each<const N: usize, const M: usize>(pairs: &[PairType; N]) -> [PairType; M] {
    assert!(2 * N == M);
    let mut out = [pairs[0]; M];
    let mut i = 0;
    while i < N {
        out[i] = inverted(pairs[i], ObjectRole::Activated);
        out[N + i] = inverted(pairs[i], ObjectRole::Associated);
        i += 1;
    }
    out
}

/// Number of pair types with an id.
pub const NUM_PAIR_TYPES: usize = PAIR_TYPES.len()
    + UPSIDE_DOWN_PAIR_TYPES.len()
    + REVERSED_PAIR_TYPES.len()
    + CONTAIN_PAIR_TYPES.len()
    + REVERSED_UPSIDE_DOWN_PAIR_TYPES.len();

/// `first` followed by `second` (const, for the tables below).
const fn concat<const A: usize, const B: usize, const N: usize>(
    first: &[PairType; A],
    second: &[PairType; B],
) -> [PairType; N] {
    assert!(A + B == N);
    let mut out = [first[0]; N];
    let mut i = 0;
    while i < A {
        out[i] = first[i];
        i += 1;
    }
    while i < N {
        out[i] = second[i - A];
        i += 1;
    }
    out
}

const WITH_UPSIDE_DOWN: [PairType; 32] = concat(&PAIR_TYPES, &UPSIDE_DOWN_PAIR_TYPES);

/// The 38 pair types of the two augmentation options, both on.
const WITH_BOTH: [PairType; 38] = concat(&WITH_UPSIDE_DOWN, &REVERSED_PAIR_TYPES);

const WITH_CONTAIN: [PairType; 41] = concat(&WITH_BOTH, &CONTAIN_PAIR_TYPES);

/// [`PAIR_TYPES`], [`UPSIDE_DOWN_PAIR_TYPES`], [`REVERSED_PAIR_TYPES`],
/// [`CONTAIN_PAIR_TYPES`], then [`REVERSED_UPSIDE_DOWN_PAIR_TYPES`]: the index is the id.
pub const ALL_PAIR_TYPES: [PairType; NUM_PAIR_TYPES] =
    concat(&WITH_CONTAIN, &REVERSED_UPSIDE_DOWN_PAIR_TYPES);

/// The 44 pair types of the three augmentation options, all on.
const WITH_ALL: [PairType; 44] = concat(&WITH_BOTH, &REVERSED_UPSIDE_DOWN_PAIR_TYPES);

/// The paper's types and the reversed ones, without the upside-down ones.
const WITH_REVERSED: [PairType; 30] = concat(&PAIR_TYPES, &REVERSED_PAIR_TYPES);

/// The pair types a dataset cycles through: the paper's 24, then the upside-down
/// ones when `upside_down`, then the reversed ones when `reversed`.
pub fn pair_types(upside_down: bool, reversed: bool) -> &'static [PairType] {
    match (upside_down, reversed) {
        (false, false) => &PAIR_TYPES,
        (true, false) => &WITH_UPSIDE_DOWN,
        (false, true) => &WITH_REVERSED,
        (true, true) => &WITH_BOTH,
    }
}

/// [`pair_types`] with both options, then [`REVERSED_UPSIDE_DOWN_PAIR_TYPES`]: the 44
/// pair types of `augmentation.reversed_upside_down`.
pub fn pair_types_with_reversed_upside_down() -> &'static [PairType] {
    &WITH_ALL
}

impl PairType {
    /// `pair_type` id (index in [`ALL_PAIR_TYPES`]).
    pub fn id(&self) -> u8 {
        ALL_PAIR_TYPES.iter().position(|p| p == self).unwrap_or(255) as u8
    }

    pub fn from_id(id: u8) -> Option<PairType> {
        ALL_PAIR_TYPES.get(id as usize).copied()
    }

    /// The pair type of this [`PairType::name`].
    pub fn from_name(name: &str) -> Option<PairType> {
        ALL_PAIR_TYPES.iter().copied().find(|p| p.name() == name)
    }

    /// Whether the object of `role` is shown open.
    pub fn is_open(&self, role: ObjectRole) -> bool {
        self.open == Some(role)
    }

    /// The class id its function points and scenes carry: the added class, else the
    /// function's.
    pub fn class_id(&self) -> u8 {
        self.class
            .map_or(self.function.class_id(), AddedClass::class_id)
    }

    /// The name of that class (`contain`, `grasp`, ...).
    pub fn class_name(&self) -> &'static str {
        self.class.map_or(self.function.name(), AddedClass::name)
    }

    /// Whether the object of `role` stands upside down.
    pub fn is_upside_down(&self, role: ObjectRole) -> bool {
        self.upside_down == Some(role)
    }

    /// e.g. `pour(bottle,cup)`, `grasp(food)`, `no_function(bottle,cup_upside_down)`,
    /// `contain(drawer_open,case)`.
    pub fn name(&self) -> String {
        let tag = |role| {
            if self.is_upside_down(role) {
                "_upside_down"
            } else if self.is_open(role) {
                "_open"
            } else {
                ""
            }
        };
        let a = format!("{}{}", self.activated, tag(ObjectRole::Activated));
        match self.associated {
            Some(b) => format!(
                "{}({a},{b}{})",
                self.class_name(),
                tag(ObjectRole::Associated)
            ),
            None => format!("{}({a})", self.class_name()),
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
/// Bottle: body; cup: the handle if the instance has one, else the body; hammer and
/// drawer: the handle; food: the whole object; case: its body (all of it). Other
/// categories are not grasp objects (`None`).
pub fn grasp_part(category: Category, has_handle: bool) -> Option<GraspPart> {
    match category {
        Bottle | Case => Some(GraspPart::Only(Part::Body)),
        Cup if has_handle => Some(GraspPart::Only(Part::Handle)),
        Cup => Some(GraspPart::Only(Part::Body)),
        Hammer | Drawer => Some(GraspPart::Only(Part::Handle)),
        Food => Some(GraspPart::Whole),
        Bowl | Plate => None,
    }
}

/// The part of a single object whose points carry the grasp label: its
/// [`grasp_part`], except a handleless cup, labelled whole. The hand wraps such a cup
/// by its outer wall, but the inner wall is only a wall thickness (3-5 mm) away, closer
/// than the sensor jitter and the splat of a view let a partial cloud tell the two
/// apart: labelling the outer wall alone leaves the network a coin toss on every cup
/// point. The grasp state and the physical check keep the body ([`grasp_part`]).
pub fn grasp_label_part(category: Category, has_handle: bool) -> Option<GraspPart> {
    match (category, has_handle) {
        (Cup, false) => Some(GraspPart::Whole),
        _ => grasp_part(category, has_handle),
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
/// object. Grasp: the graspable part ([`grasp_label_part`]: a handleless cup whole). Contain: the open drawer's
/// `DrawerInterior` and the whole contained object. Everything else, and every point
/// of a no-function pair, is no function. For an added class this is the built-in
/// function it follows; [`point_class`] gives the class id a scene stores.
pub fn point_label(
    pair: &PairType,
    role: ObjectRole,
    category: Category,
    part: Part,
    has_handle: bool,
) -> Function {
    if is_labelled(pair, role, category, part, has_handle) {
        pair.function
    } else {
        Function::NoFunction
    }
}

/// The class id of one point ([`point_label`]'s rule): `pair.class_id()` on the
/// labelled points, 0 (no function) elsewhere.
pub fn point_class(
    pair: &PairType,
    role: ObjectRole,
    category: Category,
    part: Part,
    has_handle: bool,
) -> u8 {
    if is_labelled(pair, role, category, part, has_handle) {
        pair.class_id()
    } else {
        Function::NoFunction.class_id()
    }
}

fn is_labelled(
    pair: &PairType,
    role: ObjectRole,
    category: Category,
    part: Part,
    has_handle: bool,
) -> bool {
    if pair.class == Some(AddedClass::Contain) {
        return match role {
            ObjectRole::Activated => part == Part::DrawerInterior,
            ObjectRole::Associated => true,
        };
    }
    match (pair.function, role) {
        (Function::NoFunction, _) => false,
        (Function::Grasp, ObjectRole::Activated) => {
            grasp_label_part(category, has_handle).is_some_and(|g| g.contains(part))
        }
        (Function::Grasp, ObjectRole::Associated) => false,
        (Function::Pour, _) => part == Part::Mouth,
        (Function::Pound, ObjectRole::Activated) => part == Part::Head,
        (Function::Pound, ObjectRole::Associated) => true,
        (Function::Support, ObjectRole::Activated) => part == Part::SupportSurface,
        (Function::Support, ObjectRole::Associated) => true,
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
        assert_eq!(PairType::from_id(32), Some(REVERSED_PAIR_TYPES[0]));
        assert_eq!(PairType::from_id(NUM_PAIR_TYPES as u8), None);
    }

    #[test]
    fn reversed_types_cover_every_ordered_container_pair() {
        for upside_down in [false, true] {
            let types = pair_types(upside_down, true);
            assert_eq!(&types[..24], &PAIR_TYPES[..]);
            assert_eq!(&types[types.len() - 6..], &REVERSED_PAIR_TYPES[..]);
        }
        let upright = |p: &&PairType| p.upside_down.is_none() && p.associated.is_some();
        let ordered: Vec<(Category, Category)> = ALL_PAIR_TYPES
            .iter()
            .filter(upright)
            .map(|p| (p.activated, p.associated.unwrap()))
            .collect();
        let containers = [Bottle, Cup, Bowl];
        for a in containers {
            for b in containers {
                let n = ordered.iter().filter(|&&o| o == (a, b)).count();
                assert_eq!(n, 1, "({a},{b}) has exactly one pair type");
            }
        }
        for p in &REVERSED_PAIR_TYPES {
            assert_eq!(p.function, Function::NoFunction, "{}", p.name());
            let forward = pair(Function::Pour, p.associated.unwrap(), p.activated);
            assert!(
                p.activated == p.associated.unwrap() || PAIR_TYPES.contains(&forward),
                "{} reverses a pour",
                p.name()
            );
        }
        assert_eq!(REVERSED_PAIR_TYPES[4].name(), "no_function(cup,cup)");
    }

    #[test]
    fn upside_down_types_follow_the_paper_table() {
        assert_eq!(pair_types(false, false), &PAIR_TYPES[..]);
        assert_eq!(&pair_types(true, false)[..24], &PAIR_TYPES[..]);
        assert_eq!(pair_types(true, false).len(), 32);
        for (i, p) in ALL_PAIR_TYPES.iter().enumerate() {
            assert_eq!(p.id() as usize, i, "{}", p.name());
            assert_eq!(
                p.upside_down.is_some(),
                (24..32).contains(&i) || (41..47).contains(&i),
                "{}",
                p.name()
            );
        }
        let names: std::collections::HashSet<String> =
            ALL_PAIR_TYPES.iter().map(|p| p.name()).collect();
        assert_eq!(names.len(), NUM_PAIR_TYPES, "names are unique");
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

    #[test]
    fn a_handleless_cup_is_labelled_whole_and_grasped_by_its_body() {
        let cup = single(Cup);
        let label = |part, handle| point_label(&cup, ObjectRole::Activated, Cup, part, handle);
        for part in [Part::Body, Part::Mouth, Part::Other] {
            assert_eq!(label(part, false), Function::Grasp, "{part:?}");
        }
        assert_eq!(label(Part::Handle, true), Function::Grasp);
        for part in [Part::Body, Part::Mouth, Part::Other] {
            assert_eq!(label(part, true), Function::NoFunction, "{part:?}");
        }
        // The state rule and the physical check keep the body.
        assert_eq!(grasp_part(Cup, false), Some(GraspPart::Only(Part::Body)));
        assert_eq!(grasp_label_part(Bottle, false), grasp_part(Bottle, false));
        // In a pour the same cup's walls are no function.
        let pour = pair(Function::Pour, Cup, Bowl);
        assert_eq!(
            point_label(&pour, ObjectRole::Activated, Cup, Part::Body, false),
            Function::NoFunction
        );
    }

    #[test]
    fn reversed_upside_down_types_follow_contain_and_are_no_function() {
        assert_eq!(NUM_PAIR_TYPES, 47);
        let names: Vec<String> = REVERSED_UPSIDE_DOWN_PAIR_TYPES
            .iter()
            .map(|p| p.name())
            .collect();
        assert_eq!(
            names,
            [
                "no_function(cup_upside_down,bottle)",
                "no_function(bowl_upside_down,bottle)",
                "no_function(bowl_upside_down,cup)",
                "no_function(cup,bottle_upside_down)",
                "no_function(bowl,bottle_upside_down)",
                "no_function(bowl,cup_upside_down)",
            ]
        );
        for (k, p) in REVERSED_UPSIDE_DOWN_PAIR_TYPES.iter().enumerate() {
            assert_eq!(usize::from(p.id()), 41 + k, "{}", p.name());
            assert_eq!(PairType::from_name(&p.name()), Some(*p));
            for role in [ObjectRole::Activated, ObjectRole::Associated] {
                let category = if role == ObjectRole::Activated {
                    p.activated
                } else {
                    p.associated.unwrap()
                };
                assert_eq!(
                    point_label(p, role, category, Part::Mouth, false),
                    Function::NoFunction
                );
            }
        }
        // No order of two objects occurs twice across the tables.
        let all: Vec<String> = ALL_PAIR_TYPES.iter().map(|p| p.name()).collect();
        let mut unique = all.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), all.len());
        let with_all = pair_types_with_reversed_upside_down();
        assert_eq!(with_all.len(), 44);
        assert_eq!(&with_all[..38], pair_types(true, true));
        assert!(with_all[38..].iter().all(|p| p.id() >= 41));
    }

    #[test]
    fn contain_types_follow_the_others_and_label_like_support() {
        for (k, p) in CONTAIN_PAIR_TYPES.iter().enumerate() {
            assert_eq!(usize::from(p.id()), 38 + k, "{}", p.name());
            assert_eq!(PairType::from_name(&p.name()), Some(*p));
        }
        let names: Vec<String> = CONTAIN_PAIR_TYPES.iter().map(|p| p.name()).collect();
        assert_eq!(
            names,
            ["grasp(drawer)", "grasp(case)", "contain(drawer_open,case)"]
        );
        // The augmentation tables never reach them.
        for (u, r) in [(false, false), (true, false), (false, true), (true, true)] {
            assert!(pair_types(u, r).iter().all(|p| p.id() < 38), "{u} {r}");
        }
        let contain = CONTAIN_PAIR_TYPES[2];
        assert_eq!((contain.class_id(), contain.class_name()), (5, "contain"));
        assert_eq!(contain.moving_object(), Some(ObjectRole::Associated));
        assert!(contain.is_open(ObjectRole::Activated) && !contain.is_open(ObjectRole::Associated));
        use ObjectRole::{Activated as A, Associated as B};
        let class = |role, category, part| point_class(&contain, role, category, part, true);
        assert_eq!(class(A, Drawer, Part::DrawerInterior), 5);
        assert_eq!(class(A, Drawer, Part::Handle), 0);
        assert_eq!(class(A, Drawer, Part::Other), 0);
        assert_eq!(class(B, Case, Part::Body), 5);
        // The grasp types use the built-in class and the catalogue's grasp parts.
        let drawer = CONTAIN_PAIR_TYPES[0];
        assert_eq!(point_class(&drawer, A, Drawer, Part::Handle, true), 1);
        assert_eq!(point_class(&drawer, A, Drawer, Part::Body, true), 0);
        assert_eq!(
            point_class(&CONTAIN_PAIR_TYPES[1], A, Case, Part::Body, false),
            1
        );
        // JSON of the older types is unchanged by the fields; contain's records them.
        let json = serde_json::to_string(&PAIR_TYPES[11]).unwrap();
        assert!(!json.contains("open") && !json.contains("class"), "{json}");
        let json = serde_json::to_string(&contain).unwrap();
        assert!(json.contains("\"class\":\"contain\""), "{json}");
    }
}
