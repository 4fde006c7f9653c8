//! The category vocabulary: raw AI2-THOR labels and messy object ids to normalised categories.
//!
//! The rules are the paper's: lowercase, split compound labels, strip colour, material and size
//! modifiers (`RedVase` -> `vase`, `CoffeeTable` -> `coffee table`). Before them, what makes an
//! id an instance rather than a type is dropped (`_<hex>`, `_<n>`, ` (n)`, a count glued to a
//! word); after them, whole labels map onto one category (aliases, and plurals that name one
//! object). The word lists live in `configs/vocabulary.toml`; [`Vocabulary::default`] is that
//! file, compiled in.

use std::collections::{BTreeMap, BTreeSet};

use serde::Deserialize;

/// The vocabulary file shipped with the project.
pub const DEFAULT_VOCABULARY_TOML: &str = include_str!("../../configs/vocabulary.toml");

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct VocabularyFile {
    colours: Vec<String>,
    materials: Vec<String>,
    sizes: Vec<String>,
    #[serde(default)]
    assets: Vec<String>,
    #[serde(default)]
    aliases: BTreeMap<String, String>,
    #[serde(default)]
    plurals: BTreeMap<String, String>,
    structure: StructureSection,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StructureSection {
    categories: Vec<String>,
}

/// Normalisation rules for category labels.
#[derive(Debug, Clone)]
pub struct Vocabulary {
    modifiers: BTreeSet<String>,
    aliases: BTreeMap<String, String>,
    structure: BTreeSet<String>,
}

impl Default for Vocabulary {
    fn default() -> Self {
        // The shipped file is parsed by a unit test, so this cannot fail at run time.
        #[allow(clippy::expect_used)]
        Self::from_toml(DEFAULT_VOCABULARY_TOML).expect("configs/vocabulary.toml parses")
    }
}

impl Vocabulary {
    /// Parses a vocabulary file in the format of `configs/vocabulary.toml`.
    pub fn from_toml(text: &str) -> Result<Self, toml::de::Error> {
        let file: VocabularyFile = toml::from_str(text)?;
        let lower = |v: Vec<String>| {
            v.into_iter()
                .map(|s| s.to_lowercase())
                .collect::<BTreeSet<_>>()
        };
        let mut modifiers = lower(file.colours);
        modifiers.extend(lower(file.materials));
        modifiers.extend(lower(file.sizes));
        modifiers.extend(lower(file.assets));
        Ok(Self {
            modifiers,
            aliases: file
                .aliases
                .into_iter()
                .chain(file.plurals)
                .map(|(k, v)| (k.to_lowercase(), v.to_lowercase()))
                .collect(),
            structure: lower(file.structure.categories),
        })
    }

    /// The normalised category of a raw label (`"RedVase"`) or object id
    /// (`"Painting_0f25d3f4_2"`, `"TropicalPlantLarge (2)"`, `"Floor_Lamp_9"`).
    pub fn normalize(&self, raw: &str) -> String {
        let base = strip_instance_suffix(raw);
        let words = split_words(&base);
        let kept: Vec<&str> = words
            .iter()
            .map(String::as_str)
            .filter(|w| !self.modifiers.contains(*w))
            .collect();
        let joined = if kept.is_empty() {
            // A label made only of modifiers keeps its last word rather than becoming empty;
            // one with no word at all (`"_1"`, `"42"`) keeps its text, lowercased.
            words
                .last()
                .cloned()
                .unwrap_or_else(|| raw.trim().to_lowercase())
        } else {
            kept.join(" ")
        };
        self.aliases.get(&joined).cloned().unwrap_or(joined)
    }

    /// Whether a normalised category is room structure (wall, floor), not a candidate object.
    pub fn is_structure(&self, category: &str) -> bool {
        self.structure.contains(category)
    }
}

/// Drops what makes an id unique rather than typed: a trailing ` (n)` copy marker, and every
/// `_` part after the first that is a count (`_2`, `_204`) or a hash (`_75348c2c`). The other
/// parts are words of a multi-word name and are kept, joined by spaces (`Teddy_Bear_1` ->
/// `Teddy Bear`). Counts glued to a word are left to [`split_words`].
fn strip_instance_suffix(raw: &str) -> String {
    let mut s = raw.trim();
    if let Some(open) = s.rfind(" (") {
        let tail = &s[open + 2..];
        if tail.ends_with(')') && tail[..tail.len() - 1].chars().all(|c| c.is_ascii_digit()) {
            s = s[..open].trim_end();
        }
    }
    let mut parts = s.split('_').filter(|p| !p.is_empty());
    let Some(first) = parts.next() else {
        return s.to_string();
    };
    std::iter::once(first)
        .chain(parts.filter(|p| !is_instance_part(p)))
        .collect::<Vec<_>>()
        .join(" ")
}

/// A count (`204`) or a hash (`0f25d3f4`: lowercase hex, 6 or more with a digit, or 8 of them;
/// a capitalised or short word such as `Bed` is never taken for one).
fn is_instance_part(part: &str) -> bool {
    let digits = part.chars().filter(char::is_ascii_digit).count();
    if digits == part.len() {
        return true;
    }
    let hex = part
        .chars()
        .all(|c| c.is_ascii_digit() || ('a'..='f').contains(&c));
    hex && ((part.len() >= 6 && digits > 0) || part.len() == 8)
}

/// Splits a compound label into lowercase words at case changes, spaces, `-` and `_`. Digits
/// are counts, not words: they split and are dropped (`HousePlant1Large` -> `house`, `plant`,
/// `large`). An acronym stays one word (`TVStand` -> `tv`, `stand`).
fn split_words(label: &str) -> Vec<String> {
    let chars: Vec<char> = label.chars().collect();
    let mut words = Vec::new();
    let mut current = String::new();
    for (i, &c) in chars.iter().enumerate() {
        if !c.is_alphabetic() {
            if !current.is_empty() {
                words.push(std::mem::take(&mut current));
            }
            continue;
        }
        if !current.is_empty() && c.is_uppercase() {
            let prev = chars[i - 1];
            let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
            // A word starts at lower->Upper (`coffeeTable`), or at the last capital of an
            // acronym followed by lowercase (`TVStand`: the `S`).
            if prev.is_lowercase() || (prev.is_uppercase() && next_lower) {
                words.push(std::mem::take(&mut current));
            }
        }
        current.extend(c.to_lowercase());
    }
    if !current.is_empty() {
        words.push(current);
    }
    words
}

#[cfg(test)]
mod tests {
    use super::*;

    fn norm(raw: &str) -> String {
        Vocabulary::default().normalize(raw)
    }

    #[test]
    fn lowercases() {
        assert_eq!(norm("Sofa"), "sofa");
        assert_eq!(norm("sofa"), "sofa");
    }

    #[test]
    fn splits_compounds() {
        assert_eq!(norm("CoffeeTable"), "coffee table");
        assert_eq!(norm("FloorLamp"), "floor lamp");
        assert_eq!(norm("RemoteControl"), "remote control");
    }

    #[test]
    fn keeps_acronyms_whole() {
        assert_eq!(norm("TVStand"), "tv stand");
        assert_eq!(norm("TV"), "television");
    }

    #[test]
    fn strips_colour_material_and_size() {
        assert_eq!(norm("RedVase"), "vase");
        assert_eq!(norm("SmallWoodenBox"), "box");
        assert_eq!(norm("LargeGlassBowl"), "bowl");
        assert_eq!(norm("BlackLeatherArmChair"), "armchair");
    }

    #[test]
    fn all_modifier_label_keeps_last_word() {
        assert_eq!(norm("Large"), "large");
        assert_eq!(norm("RedLarge"), "large");
    }

    #[test]
    fn maps_messy_ids_of_the_published_scenes() {
        assert_eq!(norm("FloorLamp_75348c2c"), "floor lamp");
        assert_eq!(norm("Rug"), "rug");
        assert_eq!(norm("Wall"), "wall");
        assert_eq!(norm("floor"), "floor");
        assert_eq!(norm("Painting_0f25d3f4_2"), "painting");
        assert_eq!(norm("TropicalPlantLarge (2)"), "house plant");
        assert_eq!(norm("Chair_204_2"), "chair");
        assert_eq!(norm("Dresser_29dd319f"), "dresser");
    }

    #[test]
    fn applies_aliases_after_the_rules() {
        assert_eq!(norm("HousePlant"), "house plant");
        assert_eq!(norm("GarbageBin"), "garbage can");
        assert_eq!(norm("Cellphone"), "cell phone");
    }

    #[test]
    fn structure_is_not_a_candidate() {
        let v = Vocabulary::default();
        assert!(v.is_structure(&v.normalize("Wall")));
        assert!(v.is_structure(&v.normalize("floor")));
        assert!(!v.is_structure(&v.normalize("Rug")));
    }

    #[test]
    fn copy_marker_needs_digits() {
        assert_eq!(norm("Lamp (old)"), "lamp old");
    }

    /// The published ids of issue 13: each with the category it must normalise to.
    const REAL_IDS: [(&str, &str); 10] = [
        ("Floor_Lamp_9", "floor lamp"),
        ("Tennis_Racquet_4", "tennis racquet"),
        ("Teddy_Bear_1", "teddy bear"),
        ("Dog_Statue_1", "dog statue"),
        ("Hand_Statue_2", "hand statue"),
        ("Painting1", "painting"),
        ("Window2_debaf983", "window"),
        ("HousePlant1Large", "house plant"),
        ("garbageCan1", "garbage can"),
        ("Windows", "window"),
    ];

    #[test]
    fn every_real_id_of_the_issue_normalises_to_its_category() {
        let v = Vocabulary::default();
        for (id, want) in REAL_IDS {
            let got = v.normalize(id);
            assert_eq!(got, want, "{id}");
            assert!(!v.is_structure(&got), "{id} -> {got} taken for structure");
        }
    }

    #[test]
    fn other_ids_of_the_published_rooms() {
        assert_eq!(norm("CeilingLights"), "ceiling light");
        assert_eq!(norm("ArmChairMesh"), "armchair");
        assert_eq!(norm("WallPainting3"), "painting");
        assert_eq!(norm("Fertility_Statue_Shards_1"), "fertility statue");
        assert_eq!(norm("HousePlant_8110ba59"), "house plant");
        assert_eq!(norm("Desk_204_1"), "desk");
        assert_eq!(norm("Window_debaf983_2"), "window");
        let v = Vocabulary::default();
        assert!(v.is_structure(&v.normalize("room")));
    }

    #[test]
    fn plurals_that_are_names_stay() {
        assert_eq!(norm("Curtains"), "curtains");
        assert_eq!(norm("Drawers"), "drawers");
    }

    #[test]
    fn words_that_look_like_hex_are_not_hashes() {
        assert_eq!(norm("Sofa_Bed"), "sofa bed");
        assert_eq!(norm("Box_face"), "box face");
        assert_eq!(norm("Lamp_beaded"), "lamp beaded");
        assert_eq!(norm("Lamp_deadbeef"), "lamp", "8 hex digits are a hash");
    }

    #[test]
    fn an_id_without_words_keeps_its_text() {
        assert_eq!(norm("42"), "42");
        assert_eq!(norm("_1"), "_1");
        assert_eq!(norm(""), "");
    }

    #[test]
    fn shipped_vocabulary_parses() {
        assert!(Vocabulary::from_toml(DEFAULT_VOCABULARY_TOML).is_ok());
    }
}
