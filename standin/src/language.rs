//! Spoken language: referring expressions of the three types inside spontaneous utterances.
//!
//! What each type carries follows the paper's definitions: an exact reference names the
//! category ("the couch", "the brown one" aside); a partitive ("one of those") and a pronominal
//! ("that one") do not. What the rest of the utterance carries is what conversation carries: a
//! predicate that fits the target's kind ("sit on that one"), other objects of the room named
//! beside it (which may be of the target's own kind), hedges, fillers and restarts. Word
//! timings come at a conversational speaking rate.

use rand::Rng;
use rand::seq::IndexedRandom;
use rand_chacha::ChaCha8Rng;

use super::config::{LanguageParams, ObjectKind, Placement};
use poserefer_method::dataset::{RefType, Word};

/// An utterance with its referring phrase.
#[derive(Debug, Clone)]
pub struct Utterance {
    pub words: Vec<String>,
    /// Indices of the referring phrase's words.
    pub phrase: std::ops::Range<usize>,
    /// Whether the carrier is a predicate of the target's kind (for the generator's tests).
    pub predicate: bool,
}

impl Utterance {
    pub fn text(&self) -> String {
        self.words.join(" ")
    }

    pub fn phrase_text(&self) -> String {
        self.words[self.phrase.clone()].join(" ")
    }

    /// Inserts `tokens` before word `at`, keeping the phrase's range on its words.
    fn insert(&mut self, at: usize, tokens: &[&str]) {
        let n = tokens.len();
        self.words
            .splice(at..at, tokens.iter().map(|t| (*t).to_string()));
        if at <= self.phrase.start {
            self.phrase = self.phrase.start + n..self.phrase.end + n;
        } else if at < self.phrase.end {
            self.phrase = self.phrase.start..self.phrase.end + n;
        }
    }
}

/// An object as the speaker may name it.
#[derive(Debug, Clone, Copy)]
pub struct Named<'a> {
    pub kind: &'a ObjectKind,
    /// The raw label (`RedVase`, `SmallWoodenBox`): its colour or material may be said.
    pub label: &'a str,
    /// The colour the speaker sees (not in the scene file, as in the published data).
    pub colour: &'a str,
}

/// Fillers of spontaneous English.
pub const FILLERS: &[&str] = &["eh", "um", "uh", "you know", "like", "well"];
const PRONOUNS: &[&str] = &["that one", "this one", "it", "that", "this", "that thing"];
const DETERMINERS: &[&str] = &["the", "the", "that", "this", "a", "my"];
/// Partitives without the noun, as the paper's carry no category information.
const PARTITIVES: &[&str] = &[
    "one of those",
    "one of these",
    "one of them",
    "one of those over there",
    "one of these here",
    "one of the ones over there",
];
const HEDGES: &[&str] = &[
    "I think", "maybe", "actually", "kind of", "I guess", "I mean",
];
/// Words whose first letters a speaker cuts off before restarting ("eve- but").
const RESTART_WORDS: &[&str] = &["even", "what", "when", "so", "if", "but", "we", "maybe"];

/// Carriers without a predicate of the target's kind: `{}` is the referring phrase.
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
    "how about {}",
    "it's {} right there",
];
/// Another object named beside the target: spatial relations, so the other object is right
/// about where the target is, never a wrong answer by construction. `{d}` is its phrase.
const RELATIONS: &[&str] = &[
    "next to {d}",
    "by {d}",
    "near {d}",
    "with {d}",
    "beside {d}",
];
/// Clauses of conversation around the reference, naming nothing in the room.
const CLAUSES: &[&str] = &[
    "I don't know",
    "it would be a better choice",
    "I think that would be nice",
    "if you want",
    "you know what I mean",
    "it's not really my style",
    "it fits very well",
    "because it's ruining the whole atmosphere",
    "we could change that",
    "that's what I was thinking",
    "it's been there for years",
    "right",
];
/// Small things a speaker may put on a surface: they need not be in the room.
const SMALL_THINGS: &[&str] = &[
    "the cup",
    "my keys",
    "the book",
    "the plant",
    "the remote",
    "the vase",
    "the lamp",
];

fn label_modifier(label: &str) -> Option<&'static str> {
    [
        ("Red", "red"),
        ("Blue", "blue"),
        ("Black", "black"),
        ("White", "white"),
        ("Green", "green"),
        ("Gold", "gold"),
        ("Wooden", "wooden"),
        ("Leather", "leather"),
        ("Glass", "glass"),
    ]
    .into_iter()
    .find(|(k, _)| label.contains(k))
    .map(|(_, v)| v)
}

/// The predicate classes an object kind takes: from what it is (a seat, a surface, a small
/// thing, a wall hanging, large furniture) and what its catalogue entry says it affords
/// (`affords`: switch, open).
pub fn predicate_classes(kind: &ObjectKind) -> Vec<&str> {
    let mut out: Vec<&str> = Vec::new();
    if kind.seat {
        out.push("seat");
    }
    if !kind.top.is_empty() {
        out.push("surface");
    }
    match kind.place {
        Placement::Surface | Placement::Seat | Placement::Tv => out.push("small"),
        Placement::Wall => out.push("wall"),
        Placement::Floor | Placement::Centre if !kind.seat && kind.top.is_empty() => {
            out.push("furniture")
        }
        _ => {}
    }
    out.extend(kind.affords.iter().map(String::as_str));
    out
}

/// Makes one utterance referring to an object; `other`, when given, is another object of the
/// room named beside it (its kind may be the target's own).
pub fn utterance(
    p: &LanguageParams,
    ref_type: RefType,
    target: Named<'_>,
    other: Option<Named<'_>>,
    rng: &mut ChaCha8Rng,
) -> Utterance {
    let noun_of = |n: &Named<'_>, rng: &mut ChaCha8Rng| {
        if rng.random_bool(p.synonym) {
            n.kind.nouns.choose(rng).cloned().unwrap_or_default()
        } else {
            n.kind.nouns[0].clone()
        }
    };
    let phrase = match ref_type {
        RefType::Exact => {
            let det = DETERMINERS.choose(rng).copied().unwrap_or("the");
            let det = if det == "a" { "the" } else { det };
            let modifier = label_modifier(target.label).unwrap_or(target.colour);
            if rng.random_bool(p.one_anaphora) {
                // "maybe the brown one": exact by the annotation, but no category said.
                format!("{det} {modifier} one")
            } else if rng.random_bool(p.modifier) {
                format!("{det} {modifier} {}", noun_of(&target, rng))
            } else {
                format!("{det} {}", noun_of(&target, rng))
            }
        }
        RefType::Part => PARTITIVES
            .choose(rng)
            .copied()
            .unwrap_or("one of those")
            .to_string(),
        RefType::Pronominal => PRONOUNS
            .choose(rng)
            .copied()
            .unwrap_or("that one")
            .to_string(),
    };
    let p_predicate = match ref_type {
        RefType::Exact => p.predicate_exact,
        RefType::Part | RefType::Pronominal => p.predicate_other,
    };
    let classes = predicate_classes(target.kind);
    let frames: Vec<&String> = classes
        .iter()
        .filter_map(|c| p.predicates.get(*c))
        .flatten()
        .collect();
    let (carrier, predicate) = match frames.choose(rng) {
        Some(f) if rng.random_bool(p_predicate) => ((*f).clone(), true),
        _ => (
            CARRIERS
                .choose(rng)
                .copied()
                .unwrap_or("look at {}")
                .to_string(),
            false,
        ),
    };
    let small = SMALL_THINGS.choose(rng).copied().unwrap_or("the cup");
    let carrier = carrier.replace("{s}", small);

    let mut u = Utterance {
        words: Vec::new(),
        phrase: 0..0,
        predicate,
    };
    for (i, part) in carrier.split("{}").enumerate() {
        if i > 0 {
            let start = u.words.len();
            u.words.extend(phrase.split(' ').map(str::to_string));
            u.phrase = start..u.words.len();
        }
        u.words.extend(part.split_whitespace().map(str::to_string));
    }
    if let Some(o) = other {
        let rel = RELATIONS.choose(rng).copied().unwrap_or("next to {d}");
        let d = format!("the {}", noun_of(&o, rng));
        let rel = rel.replace("{d}", &d);
        let tokens: Vec<&str> = rel.split(' ').collect();
        // Right after the referring phrase: "that one by the sofa".
        u.insert(u.phrase.end, &tokens);
    }
    // More clauses of the conversation, before or after.
    let extra = geometric(p.extra_clauses_mean, rng);
    for _ in 0..extra {
        let c = CLAUSES.choose(rng).copied().unwrap_or("right");
        let mut tokens: Vec<&str> = c.split(' ').collect();
        if rng.random_bool(0.5) {
            tokens.insert(
                0,
                ["and", "but", "so"].choose(rng).copied().unwrap_or("and"),
            );
            let end = u.words.len();
            u.insert(end, &tokens);
        } else {
            u.insert(0, &tokens);
        }
    }
    if rng.random_bool(p.hedge) {
        let h = HEDGES.choose(rng).copied().unwrap_or("maybe");
        let tokens: Vec<&str> = h.split(' ').collect();
        u.insert(0, &tokens);
    }
    if rng.random_bool(p.disfluency) {
        disfluency(&mut u, rng);
    }
    if rng.random_bool(0.3) {
        let opener = ["so", "and", "but", "yeah"]
            .choose(rng)
            .copied()
            .unwrap_or("so");
        u.insert(0, &[opener]);
    }
    u
}

/// One disfluency: a filler before the phrase, a cut-off restart of its first word ("th- the
/// lamp"), a repeated word ("the the"), or an abandoned start ("eve- but if ...").
fn disfluency(u: &mut Utterance, rng: &mut ChaCha8Rng) {
    let cut = |w: &str| -> String {
        let c: String = w.chars().take(2.min(w.chars().count())).collect();
        format!("{c}-")
    };
    match rng.random_range(0..4) {
        0 => {
            let filler = FILLERS.choose(rng).copied().unwrap_or("eh");
            let f: Vec<&str> = filler.split(' ').collect();
            u.insert(u.phrase.start, &f);
        }
        1 => {
            let c = cut(&u.words[u.phrase.start]);
            u.insert(u.phrase.start, &[&c]);
        }
        2 => {
            let w = u.words[u.phrase.start].clone();
            u.insert(u.phrase.start, &[&w]);
        }
        _ => {
            let w = RESTART_WORDS.choose(rng).copied().unwrap_or("so");
            let c = cut(w);
            u.insert(0, &[&c]);
        }
    }
}

/// A count with mean `mean` (geometric on 0, 1, 2, ...).
fn geometric(mean: f64, rng: &mut ChaCha8Rng) -> usize {
    if mean <= 0.0 {
        return 0;
    }
    let stop = 1.0 / (1.0 + mean);
    let mut n = 0;
    while n < 8 && !rng.random_bool(stop) {
        n += 1;
    }
    n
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
