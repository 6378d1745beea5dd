//! The class vocabulary (`classes.json`, committed beside the size table):
//! stable integer ids for the object classes of tokens and detections, the
//! same whatever episodes a run reads.

use std::collections::HashMap;
use std::sync::OnceLock;

use serde::Deserialize;

/// The committed vocabulary file.
pub const CLASSES_JSON: &str = include_str!("classes.json");

/// Class names and their ids: position in the list plus one; 0 is a class
/// not in the list.
#[derive(Debug, Deserialize)]
pub struct Vocabulary {
    /// Version of the list (later versions only append).
    pub version: u32,
    /// The names, sorted; `classes[i]` has id `i + 1`.
    pub classes: Vec<String>,
    #[serde(skip)]
    ids: HashMap<String, i16>,
}

impl Vocabulary {
    /// The id of a class, 0 when it is not in the vocabulary.
    pub fn id(&self, class: &str) -> i16 {
        self.ids.get(class).copied().unwrap_or(0)
    }
}

/// The committed vocabulary.
pub fn vocabulary() -> &'static Vocabulary {
    static V: OnceLock<Vocabulary> = OnceLock::new();
    V.get_or_init(|| {
        let mut v: Vocabulary =
            serde_json::from_str(CLASSES_JSON).expect("src/scene/classes.json is a vocabulary");
        v.ids = v
            .classes
            .iter()
            .enumerate()
            .map(|(i, c)| (c.clone(), i as i16 + 1))
            .collect();
        v
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_follow_the_sorted_list_and_unknown_is_zero() {
        let v = vocabulary();
        let mut sorted = v.classes.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted, v.classes);
        assert!(v.classes.len() < i16::MAX as usize);
        assert_eq!(v.id(&v.classes[0]), 1);
        assert_eq!(
            v.id("Pan"),
            v.classes.iter().position(|c| c == "Pan").unwrap() as i16 + 1
        );
        assert_eq!(v.id("NoSuchThing"), 0);
    }

    #[test]
    fn every_size_table_class_has_an_id() {
        let t = crate::scene::sizes::SizeTable::embedded();
        for c in t.classes.keys() {
            assert_ne!(vocabulary().id(c), 0, "{c}");
        }
    }
}
