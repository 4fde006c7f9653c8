#![allow(clippy::unwrap_used)]
//! What the stand-in's language, discourse and gestures must be (issue 14), checked on the
//! shipped generator's whole output: partitives without the noun and only of kinds a room
//! holds twice, pronominals inside a segment with a topic and often a predicate of the
//! target's kind, other objects named beside the target that are not wrong by construction,
//! long-tailed targets where large things dominate, and reduced (graded) pointing.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;
use std::sync::OnceLock;

use poserefer_standin::SynthConfig;
use serde_json::Value;

struct Generated {
    records: Vec<Value>,
    truth: HashMap<String, Value>,
    /// Per room: object id -> raw label.
    scenes: HashMap<String, BTreeMap<String, String>>,
    cfg: SynthConfig,
}

fn generated() -> &'static Generated {
    static G: OnceLock<Generated> = OnceLock::new();
    G.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = SynthConfig::shipped().unwrap();
        poserefer_standin::generate(&cfg, 0, dir.path()).unwrap();
        let lines = |p: &Path| -> Vec<Value> {
            std::fs::read_to_string(p)
                .unwrap()
                .lines()
                .map(|l| serde_json::from_str(l).unwrap())
                .collect()
        };
        let records = lines(&dir.path().join("annotations/references.jsonl"));
        let truth = lines(&dir.path().join("truth/gestures.jsonl"))
            .into_iter()
            .map(|t| (t["reference_id"].as_str().unwrap().to_string(), t))
            .collect();
        let mut scenes = HashMap::new();
        for e in std::fs::read_dir(dir.path().join("scenes")).unwrap() {
            let p = e.unwrap().path();
            let v: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
            let objects = v
                .as_object()
                .unwrap()
                .iter()
                .map(|(id, o)| (id.clone(), o["category"].as_str().unwrap().to_string()))
                .collect();
            scenes.insert(
                p.file_stem().unwrap().to_string_lossy().into_owned(),
                objects,
            );
        }
        Generated {
            records,
            truth,
            scenes,
            cfg,
        }
    })
}

impl Generated {
    fn room_of(r: &Value) -> String {
        let id = r["recording_id"].as_str().unwrap();
        format!("FloorPlan{}", id.split('_').nth(3).unwrap())
    }

    /// The catalogue entry of a record's target, if it has a valid one.
    fn kind_of(&self, r: &Value) -> Option<usize> {
        let label = self
            .scenes
            .get(&Self::room_of(r))?
            .get(r["object_id"].as_str()?)?;
        self.cfg
            .object
            .iter()
            .position(|k| k.labels.iter().any(|l| l == label))
    }

    fn valid(&self) -> impl Iterator<Item = (&Value, usize)> {
        self.records.iter().filter_map(|r| {
            let k = self.kind_of(r)?;
            (!r["utterance"].as_str().unwrap().is_empty()).then_some((r, k))
        })
    }

    fn of_type<'a>(&'a self, t: &'a str) -> impl Iterator<Item = (&'a Value, usize)> + 'a {
        self.valid().filter(move |(r, _)| r["ref_type"] == t)
    }
}

fn words(s: &str) -> Vec<String> {
    s.split_whitespace().map(str::to_lowercase).collect()
}

/// Whether `text` holds `noun` (one or more words) as whole words.
fn says(text: &str, noun: &str) -> bool {
    let (t, n) = (words(text), words(noun));
    t.windows(n.len()).any(|w| w == n.as_slice())
}

#[test]
fn partitives_name_no_category_and_only_kinds_the_room_holds_twice() {
    let g = generated();
    let mut n = 0;
    for (r, k) in g.of_type("part") {
        n += 1;
        let phrase = r["phrase"].as_str().unwrap();
        for kind in &g.cfg.object {
            for noun in kind.nouns.iter().chain([&kind.plural]) {
                assert!(!says(phrase, noun), "partitive names {noun:?}: {r}");
            }
        }
        let room = &g.scenes[&Generated::room_of(r)];
        let same = room
            .values()
            .filter(|l| g.cfg.object[k].labels.contains(l))
            .count();
        assert!(
            same >= 2,
            "a partitive of the only {:?}: {r}",
            g.cfg.object[k].labels
        );
    }
    assert!(n > 300, "only {n} partitives");
}

#[test]
fn pronominals_carry_predicates_of_their_targets_kind_often() {
    let g = generated();
    let frames = &g.cfg.language.predicates;
    // The verb of each class: the frame without its slots, as said.
    let said_frame = |utterance: &str, class: &str| {
        frames[class].iter().any(|f| {
            let lead: Vec<&str> = f.split("{}").next().unwrap().split_whitespace().collect();
            let lead: Vec<&str> = lead
                .into_iter()
                .take_while(|w| !w.contains("{s}"))
                .collect();
            !lead.is_empty() && says(utterance, &lead.join(" "))
        })
    };
    let (mut n, mut fitting) = (0, 0);
    let mut seat_said_of_non_seat = 0;
    for (r, k) in g.of_type("pronominal") {
        n += 1;
        let u = r["utterance"].as_str().unwrap();
        let classes = poserefer_standin::language::predicate_classes(&g.cfg.object[k]);
        if classes.iter().any(|c| said_frame(u, c)) {
            fitting += 1;
        }
        if !classes.contains(&"seat") && said_frame(u, "seat") {
            seat_said_of_non_seat += 1;
        }
    }
    let share = fitting as f64 / n as f64;
    assert!(
        (0.3..0.7).contains(&share),
        "pronominals with a fitting predicate: {share:.2} of {n}"
    );
    assert_eq!(
        seat_said_of_non_seat, 0,
        "\"sit on\" said of what is not a seat"
    );
}

#[test]
fn segments_have_a_topic_that_persists_and_pronominals_prefer_it() {
    let g = generated();
    let mut topics: BTreeMap<(String, String), BTreeSet<String>> = BTreeMap::new();
    for r in &g.records {
        topics
            .entry((
                r["recording_id"].as_str().unwrap().to_string(),
                r["segment_id"].as_str().unwrap().to_string(),
            ))
            .or_default()
            .insert(r["topic"].as_str().unwrap().to_string());
    }
    assert!(topics.values().all(|t| t.len() == 1), "one topic a segment");
    let mean_len = g.records.len() as f64 / topics.len() as f64;
    assert!((2.5..6.0).contains(&mean_len), "segment length {mean_len}");
    let on_topic = |t: &str| {
        let all: Vec<_> = g.of_type(t).collect();
        all.iter()
            .filter(|(r, _)| r["topic"] == r["object_id"])
            .count() as f64
            / all.len() as f64
    };
    let (pron, exact) = (on_topic("pronominal"), on_topic("exact"));
    assert!(
        pron > exact + 0.1 && pron < 0.95 && exact > 0.2,
        "on topic: pronominal {pron:.2}, exact {exact:.2}"
    );
}

#[test]
fn other_objects_named_beside_the_target_are_sometimes_of_its_kind() {
    let g = generated();
    let (mut with_other, mut same_kind) = (0, 0);
    for (r, k) in g.valid() {
        let u = r["utterance"].as_str().unwrap();
        let Some(rel) = [
            "next to the",
            "by the",
            "near the",
            "with the",
            "beside the",
        ]
        .iter()
        .find_map(|rel| u.split(rel).nth(1)) else {
            continue;
        };
        with_other += 1;
        if g.cfg.object[k]
            .nouns
            .iter()
            .any(|n| words(rel).join(" ").starts_with(&words(n).join(" ")))
        {
            same_kind += 1;
        }
    }
    assert!(
        with_other > 500,
        "only {with_other} utterances name another object"
    );
    assert!(
        same_kind > 0,
        "the other object is never of the target's kind"
    );
}

#[test]
fn targets_are_long_tailed_and_large_things_dominate() {
    let g = generated();
    let mut by_kind: BTreeMap<usize, usize> = BTreeMap::new();
    for (_, k) in g.of_type("exact") {
        *by_kind.entry(k).or_default() += 1;
    }
    let total: usize = by_kind.values().sum();
    let mut ranked: Vec<(usize, usize)> = by_kind.into_iter().collect();
    ranked.sort_by_key(|r| std::cmp::Reverse(r.1));
    let face = |k: usize| {
        let s = g.cfg.object[k].size;
        (s[0] * s[1]).max(s[0] * s[2]).max(s[1] * s[2])
    };
    for &(k, n) in &ranked[..5] {
        assert!(
            face(k) > 0.4,
            "a small thing among the five most referred to: {:?} ({n})",
            g.cfg.object[k].labels
        );
    }
    let top5: usize = ranked[..5].iter().map(|r| r.1).sum();
    let rare = ranked.iter().filter(|r| r.1 <= 3).count();
    assert!(
        top5 as f64 / total as f64 > 0.2 && rare >= 5,
        "top five {top5} of {total}, {rare} categories with three or fewer"
    );
}

#[test]
fn some_pointing_is_reduced_with_a_graded_extent() {
    let g = generated();
    let styles: Vec<&str> = g
        .truth
        .values()
        .filter(|t| t["kind"] == "point")
        .map(|t| t["style"].as_str().unwrap())
        .collect();
    let reduced = styles.iter().filter(|s| **s == "reduced").count() as f64;
    let share = reduced / styles.len() as f64;
    assert!(
        (share - g.cfg.gesture.reduced_share).abs() < 0.04,
        "reduced share {share:.2}"
    );
    let [lo, hi] = g.cfg.gesture.reduced_extent;
    let mut extents: Vec<f64> = g
        .truth
        .values()
        .filter(|t| t["style"] == "reduced")
        .map(|t| t["extent"].as_f64().unwrap())
        .collect();
    extents.sort_by(f64::total_cmp);
    let (first, last) = (extents[0], extents[extents.len() - 1]);
    assert!(
        first >= lo && last <= hi && first < lo + 0.05 && last > hi - 0.05,
        "extents {first}..{last}, configured {lo}..{hi}"
    );
    let median = extents[extents.len() / 2];
    assert!(
        (median - (lo + hi) / 2.0).abs() < 0.05,
        "median extent {median}"
    );
    assert!(
        g.truth
            .values()
            .filter(|t| t["kind"] == "point" && t["style"] != "reduced")
            .all(|t| t["extent"] == 1.0),
        "a full point has extent 1"
    );
}
