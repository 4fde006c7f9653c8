//! Spoken language: referring expressions of the three types in spontaneous utterances, with
//! synonyms, modifiers, distractor nouns, fillers and restarts, and word timings at a
//! conversational speaking rate.

use rand::Rng;
use rand::seq::IndexedRandom;
use rand_chacha::ChaCha8Rng;

use super::config::{LanguageParams, ObjectKind};
use poserefer_method::dataset::{RefType, Word};

/// An utterance with its referring phrase.
#[derive(Debug, Clone)]
pub struct Utterance {
    pub words: Vec<String>,
    /// Indices of the referring phrase's words.
    pub phrase: std::ops::Range<usize>,
}

impl Utterance {
    pub fn text(&self) -> String {
        self.words.join(" ")
    }

    pub fn phrase_text(&self) -> String {
        self.words[self.phrase.clone()].join(" ")
    }
}

const FILLERS: &[&str] = &["eh", "um", "uh", "you know", "like", "well"];
const PRONOUNS: &[&str] = &["that one", "this one", "it", "that", "this", "that thing"];
const DETERMINERS: &[&str] = &["the", "that", "this"];

/// Carrier sentences: `{}` is the referring phrase, `{d}` a distractor noun phrase.
const CARRIERS: &[&str] = &[
    "I really like {}",
    "{} is from my grandmother",
    "and {} we got last summer",
    "look at {} over there",
    "have you seen {}",
    "so {} is where we keep things",
    "I think {} would look better somewhere else",
    "maybe we could move {} a bit",
    "what do you think about {}",
    "{} was a present actually",
];
const DISTRACTOR_CARRIERS: &[&str] = &[
    "put {d} on {}",
    "we could put {d} next to {}",
    "I moved {d} away from {}",
    "{} is nicer than {d} I think",
];

fn colour_of(label: &str) -> Option<&'static str> {
    ["Red", "Blue", "Black", "White", "Green"]
        .into_iter()
        .find(|c| label.starts_with(c))
        .map(|c| match c {
            "Red" => "red",
            "Blue" => "blue",
            "Black" => "black",
            "White" => "white",
            _ => "green",
        })
}

/// Makes one utterance referring to an object of `kind` (raw label `label`); `other` is a
/// different kind in the room, for distractor nouns.
pub fn utterance(
    p: &LanguageParams,
    ref_type: RefType,
    kind: &ObjectKind,
    label: &str,
    other: &ObjectKind,
    rng: &mut ChaCha8Rng,
) -> Utterance {
    let noun = if rng.random_bool(p.synonym) {
        kind.nouns.choose(rng).cloned().unwrap_or_default()
    } else {
        kind.nouns[0].clone()
    };
    let phrase = match ref_type {
        RefType::Exact => {
            let det = DETERMINERS.choose(rng).copied().unwrap_or("the");
            match colour_of(label) {
                Some(c) if rng.random_bool(p.modifier.max(0.5)) => format!("{det} {c} {noun}"),
                _ if rng.random_bool(p.modifier) => format!("{det} big {noun}"),
                _ => format!("{det} {noun}"),
            }
        }
        RefType::Part => {
            let det = ["those", "the", "these"]
                .choose(rng)
                .copied()
                .unwrap_or("the");
            format!("one of {det} {}", kind.plural)
        }
        RefType::Pronominal => PRONOUNS
            .choose(rng)
            .copied()
            .unwrap_or("that one")
            .to_string(),
    };
    let distractor = format!("the {}", other.nouns[0]);
    let carrier = if rng.random_bool(p.distractor) {
        DISTRACTOR_CARRIERS
            .choose(rng)
            .copied()
            .unwrap_or("put {d} on {}")
    } else {
        CARRIERS.choose(rng).copied().unwrap_or("look at {}")
    };
    let mut words: Vec<String> = Vec::new();
    let mut range = 0..0;
    for (i, part) in carrier.split("{}").enumerate() {
        if i > 0 {
            let start = words.len();
            words.extend(phrase.split(' ').map(str::to_string));
            range = start..words.len();
        }
        let part = part.replace("{d}", &distractor);
        words.extend(part.split_whitespace().map(str::to_string));
    }
    if rng.random_bool(p.disfluency) {
        // A filler before the phrase, or a restart of its first word ("th- the lamp").
        if rng.random_bool(0.5) {
            let filler = FILLERS.choose(rng).copied().unwrap_or("eh");
            let f: Vec<String> = filler.split(' ').map(str::to_string).collect();
            let n = f.len();
            words.splice(range.start..range.start, f);
            range = range.start + n..range.end + n;
        } else {
            let first = &words[range.start];
            let cut: String = first.chars().take(2.min(first.chars().count())).collect();
            words.insert(range.start, format!("{cut}-"));
            range = range.start + 1..range.end + 1;
        }
    }
    if rng.random_bool(0.3) {
        let opener = ["so", "and", "but", "yeah"]
            .choose(rng)
            .copied()
            .unwrap_or("so");
        words.insert(0, opener.to_string());
        range = range.start + 1..range.end + 1;
    }
    Utterance {
        words,
        phrase: range,
    }
}

/// Word timings from `start` seconds at `wpm` words per minute: each word's duration grows
/// with its length around the mean, with a short pause after fillers and restarts.
pub fn timings(u: &Utterance, start: f64, wpm: f64, rng: &mut ChaCha8Rng) -> Vec<Word> {
    let mean = 60.0 / wpm;
    let avg_len = 4.5;
    let mut t = start;
    u.words
        .iter()
        .map(|w| {
            let len = w.chars().count() as f64;
            let dur = mean * (0.45 + 0.55 * len / avg_len) * rng.random_range(0.85..1.15);
            let word = Word {
                word: w.clone(),
                start: t,
                end: t + dur * 0.88,
            };
            t += dur;
            if w.ends_with('-') || FILLERS.contains(&w.as_str()) {
                t += rng.random_range(0.1..0.3);
            }
            word
        })
        .collect()
}
