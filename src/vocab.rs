//! The vocabulary of a dataset and of the networks trained on it: function class
//! names in label order and object category names, with the built-in functions
//! whose geometric rules (which object moves, which part anchors each state) every
//! class follows.
//!
//! The default is the paper's: five functions (`no_function`, `grasp`, `pour`,
//! `pound`, `support`) and six categories. A new task adds classes after the
//! existing ones (e.g. `contain`, Sec. IV-E), each naming the built-in function it
//! behaves like (`like = { contain = "support" }`: the container is activated, the
//! contained object is the one that moves). `mechknow generate` writes the
//! vocabulary into `dataset.json`, `gpu-train` into checkpoint metadata; readers fall
//! back to the default for files written before it was recorded.
//!
//! This module sits below `data`, `infer`, `train` and `render`, so it imports
//! nothing from them.

use std::collections::BTreeMap;
use std::sync::Once;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Number of built-in function classes (the paper's function head).
pub const NUM_CLASSES: usize = 5;

/// The built-in function classes, in the order of the paper's function head
/// (class ids 0..=4). Vocabulary classes beyond these follow one of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Function {
    NoFunction = 0,
    Grasp = 1,
    Pour = 2,
    Pound = 3,
    Support = 4,
}

impl Function {
    /// All classes in class-id order.
    pub const ALL: [Function; NUM_CLASSES] = [
        Function::NoFunction,
        Function::Grasp,
        Function::Pour,
        Function::Pound,
        Function::Support,
    ];

    /// The class for a network class id, `None` outside `0..=4`.
    pub fn from_class_id(id: u8) -> Option<Function> {
        Self::ALL.get(usize::from(id)).copied()
    }

    /// The network class id (0..=4).
    pub fn class_id(self) -> u8 {
        self as u8
    }

    /// Lower-case name as used in files and tables (`no_function`, `grasp`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Function::NoFunction => "no_function",
            Function::Grasp => "grasp",
            Function::Pour => "pour",
            Function::Pound => "pound",
            Function::Support => "support",
        }
    }

    /// The built-in function of this name.
    pub fn from_name(name: &str) -> Option<Function> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }
}

/// Which of the two input objects a state or a motion refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectRole {
    /// Points with `activated >= 0.5` (e.g. the bottle pouring, the hammer, the plate).
    Activated,
    /// Points with `activated < 0.5` (e.g. the cup poured into, the apple, the cup placed).
    Associated,
}

/// The paper's object categories, in category-id order (the first six of
/// `data::Category::ALL`, which appends the few-shot task's drawer and case).
pub const DEFAULT_CATEGORIES: [&str; 6] = ["bottle", "bowl", "cup", "plate", "hammer", "food"];

/// Function classes and object categories of a dataset or a network.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vocabulary {
    /// Function class names in label order: class id = index. The first is the
    /// "no function" class.
    pub functions: Vec<String>,
    /// Object category names in category-id order.
    pub categories: Vec<String>,
    /// For every function that is not built in: the built-in function whose rules
    /// it follows (anchors of its states, the moving object, the trajectory).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub like: BTreeMap<String, Function>,
}

impl Default for Vocabulary {
    fn default() -> Self {
        Vocabulary {
            functions: Function::ALL.iter().map(|f| f.name().to_string()).collect(),
            categories: DEFAULT_CATEGORIES.iter().map(|c| c.to_string()).collect(),
            like: BTreeMap::new(),
        }
    }
}

impl Vocabulary {
    /// Number of function classes (the width of the network's logits).
    pub fn classes(&self) -> usize {
        self.functions.len()
    }

    pub fn is_default(&self) -> bool {
        *self == Vocabulary::default()
    }

    /// The name of class `id` (`class<id>` outside the vocabulary, so that a
    /// report never fails on a bad id; the loaders reject such ids).
    pub fn name(&self, id: usize) -> String {
        self.functions
            .get(id)
            .cloned()
            .unwrap_or_else(|| format!("class{id}"))
    }

    /// The built-in function whose rules class `id` follows.
    pub fn rule(&self, id: usize) -> Option<Function> {
        let name = self.functions.get(id)?;
        Function::from_name(name).or_else(|| self.like.get(name).copied())
    }

    /// The class id of a built-in function in this vocabulary.
    pub fn class_of(&self, function: Function) -> Option<u8> {
        self.functions
            .iter()
            .position(|n| n == function.name())
            .and_then(|i| u8::try_from(i).ok())
    }

    /// Checks the vocabulary on its own: names non-empty, unique and plain
    /// (`[a-z0-9_]`), every class with a rule, class 0 (and only it) "no function".
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(format!("vocabulary: {m}")));
        if self.functions.len() < 2 {
            return bad(format!(
                "needs at least 2 function classes (no function and one function), got {}",
                self.functions.len()
            ));
        }
        if self.functions.len() > 256 {
            return bad(format!(
                "{} function classes, labels are u8 (at most 256)",
                self.functions.len()
            ));
        }
        for (what, names) in [
            ("function", &self.functions),
            ("category", &self.categories),
        ] {
            for (i, n) in names.iter().enumerate() {
                if n.is_empty()
                    || !n
                        .chars()
                        .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
                {
                    return bad(format!(
                        "{what} {i} is named '{n}'; names are lower-case letters, digits and '_'"
                    ));
                }
                if names[..i].contains(n) {
                    return bad(format!("{what} '{n}' appears twice"));
                }
            }
        }
        if self.categories.len() > 255 {
            return bad(format!(
                "{} categories, ids are u8 below 255 (255 is 'none')",
                self.categories.len()
            ));
        }
        for (name, f) in &self.like {
            if Function::from_name(name).is_some() {
                return bad(format!(
                    "like.{name}: '{name}' is a built-in function and follows its own rules"
                ));
            }
            if !self.functions.contains(name) {
                return bad(format!(
                    "like.{name} = \"{}\" names no function of the vocabulary",
                    f.name()
                ));
            }
        }
        for id in 0..self.functions.len() {
            if let Some(f) = Function::from_name(&self.functions[id]) {
                if usize::from(f.class_id()) != id {
                    return bad(format!(
                        "'{}' is class {id} but a built-in function keeps its class id {}",
                        f.name(),
                        f.class_id()
                    ));
                }
            }
            let Some(rule) = self.rule(id) else {
                return bad(format!(
                    "function '{}' is not built in: say which built-in function it behaves like, e.g. like = {{ {} = \"support\" }}",
                    self.functions[id], self.functions[id]
                ));
            };
            if (id == 0) != (rule == Function::NoFunction) {
                return bad(if id == 0 {
                    format!(
                        "class 0 is '{}' but must be the \"no function\" class",
                        self.functions[0]
                    )
                } else {
                    format!(
                        "class {id} '{}' behaves like no_function; only class 0 may",
                        self.functions[id]
                    )
                });
            }
        }
        Ok(())
    }

    /// Checks that `self` keeps every class of `old` at its id with its rule (it may
    /// add classes after them); `what` names the two in the error.
    pub fn check_extends(&self, old: &Vocabulary, what: &str) -> Result<()> {
        for (id, name) in old.functions.iter().enumerate() {
            match self.functions.get(id) {
                Some(n) if n == name => {}
                Some(n) => {
                    return Err(Error::Invalid(format!(
                        "{what}: class {id} is '{n}' but was '{name}' (classes may only be added after the existing ones: [{}])",
                        old.functions.join(", ")
                    )))
                }
                None => {
                    return Err(Error::Invalid(format!(
                        "{what}: class {id} '{name}' is dropped (the vocabulary has {} classes, the old one {}: [{}])",
                        self.functions.len(),
                        old.functions.len(),
                        old.functions.join(", ")
                    )))
                }
            }
            if self.rule(id) != old.rule(id) {
                return Err(Error::Invalid(format!(
                    "{what}: class {id} '{name}' behaves like {:?} but did like {:?}",
                    self.rule(id).map(Function::name),
                    old.rule(id).map(Function::name)
                )));
            }
        }
        Ok(())
    }

    /// Parses a vocabulary from JSON (`dataset.json`'s `vocabulary`, checkpoint
    /// metadata) and validates it; `origin` names the source in errors.
    pub fn from_json(text: &str, origin: &str) -> Result<Vocabulary> {
        let v: Vocabulary = serde_json::from_str(text)
            .map_err(|e| Error::Invalid(format!("{origin}: not a vocabulary ({e})")))?;
        v.validate()
            .map_err(|e| Error::Invalid(format!("{origin}: {e}")))?;
        Ok(v)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// The vocabulary `found` in a file, or the default with one warning per process
/// (files written before the vocabulary was recorded).
pub fn or_default(found: Option<Vocabulary>, what: &str) -> Vocabulary {
    static WARNED: Once = Once::new();
    found.unwrap_or_else(|| {
        WARNED.call_once(|| {
            eprintln!(
                "warning: {what} records no vocabulary (written by an older mechknow): using the default classes [{}]",
                Vocabulary::default().functions.join(", ")
            )
        });
        Vocabulary::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_contain() -> Vocabulary {
        let mut v = Vocabulary::default();
        v.functions.push("contain".into());
        v.like.insert("contain".into(), Function::Support);
        v
    }

    #[test]
    fn default_is_the_paper_and_extensions_are_checked() {
        let d = Vocabulary::default();
        d.validate().unwrap();
        assert_eq!(d.classes(), 5);
        assert_eq!(d.rule(3), Some(Function::Pound));
        let c = with_contain();
        c.validate().unwrap();
        assert_eq!(
            (c.name(5), c.rule(5)),
            ("contain".into(), Some(Function::Support))
        );
        c.check_extends(&d, "test").unwrap();
        let e = d.check_extends(&c, "test").unwrap_err().to_string();
        assert!(e.contains("'contain' is dropped"), "{e}");
        let mut swapped = c.clone();
        swapped.functions.swap(2, 3);
        let e = swapped.check_extends(&d, "test").unwrap_err().to_string();
        assert!(e.contains("class 2 is 'pound' but was 'pour'"), "{e}");
        let back = Vocabulary::from_json(&c.to_json(), "t").unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn bad_vocabularies_name_the_problem() {
        let mut v = with_contain();
        v.like.clear();
        let e = v.validate().unwrap_err().to_string();
        assert!(e.contains("'contain' is not built in"), "{e}");
        let mut v = with_contain();
        v.functions.push("grasp".into());
        assert!(v.validate().unwrap_err().to_string().contains("twice"));
        let mut v = Vocabulary::default();
        v.functions.swap(0, 1);
        assert!(v.validate().unwrap_err().to_string().contains("class 0"));
        let mut v = Vocabulary::default();
        v.functions[2] = "Pour!".into();
        assert!(v.validate().unwrap_err().to_string().contains("'Pour!'"));
    }
}
