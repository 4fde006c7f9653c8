//! The generator's parameters, read from `configs/synth.toml` and `configs/objects.toml`.
//! Each value's reason is written beside it in those files.

use serde::{Deserialize, Serialize};

/// The shipped generator configuration.
pub const DEFAULT_SYNTH_TOML: &str = include_str!("../../configs/synth.toml");
/// The shipped object catalogue.
pub const DEFAULT_OBJECTS_TOML: &str = include_str!("../../configs/objects.toml");

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthConfig {
    pub dataset: DatasetParams,
    pub rooms: Vec<RoomParams>,
    pub room: RoomLayoutParams,
    pub speaker: SpeakerParams,
    pub gesture: GestureParams,
    pub gaze: GazeParams,
    pub language: LanguageParams,
    pub discourse: DiscourseParams,
    /// The object catalogue (from the objects file).
    #[serde(default)]
    pub object: Vec<ObjectKind>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetParams {
    pub records: usize,
    pub sessions: usize,
    pub takes_per_room: usize,
    pub fps: f64,
    pub gap_s: [f64; 2],
    pub lead_in_s: f64,
    pub tail_s: f64,
    pub invalid: InvalidParams,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InvalidParams {
    pub no_valid_target: f64,
    pub no_text: f64,
    pub window_outside: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomParams {
    pub room_id: String,
    pub objects: usize,
    pub size_m: [f64; 2],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomLayoutParams {
    pub floor_share: f64,
    pub wall_share: f64,
    pub wall_height_m: f64,
    pub clearance_m: f64,
    pub messy_id_share: f64,
    pub modifier_label_share: f64,
    pub colours: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeakerParams {
    pub pelvis_height_m: f64,
    pub upper_arm_m: f64,
    pub forearm_m: f64,
    pub listener_distance_m: [f64; 2],
    pub stations: usize,
    pub walk_speed_m_s: f64,
    pub move_probability: f64,
    pub sway_m: f64,
    pub sway_hz: f64,
    pub facing_noise_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GestureParams {
    pub point_exact: f64,
    pub point_part: f64,
    pub point_pronominal: f64,
    pub both_arms: f64,
    pub same_side_arm: f64,
    pub casual_share: f64,
    pub reduced_share: f64,
    pub reduced_extent: [f64; 2],
    pub beat_share: f64,
    pub hold_onset_mean_s: f64,
    pub hold_onset_sd_s: f64,
    pub preparation_s: [f64; 2],
    pub hold_s: [f64; 2],
    pub retraction_s: [f64; 2],
    pub bias_pitch_mean_deg: f64,
    pub bias_pitch_sd_deg: f64,
    pub bias_yaw_sd_deg: f64,
    pub error_base_deg: f64,
    pub error_per_m_deg: f64,
    pub error_per_neighbour_deg: f64,
    pub neighbour_radius_m: f64,
    pub casual_error_factor: f64,
    pub tremor_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GazeParams {
    pub on_target_pointing: f64,
    pub on_target_other: f64,
    pub lead_s: [f64; 2],
    pub error_deg: f64,
    pub max_head_yaw_deg: f64,
    pub torso_follow: f64,
    pub pelvis_follow: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LanguageParams {
    pub exact: f64,
    pub part: f64,
    pub pronominal: f64,
    pub words_per_minute: f64,
    pub disfluency: f64,
    pub other_mention: f64,
    pub synonym: f64,
    pub modifier: f64,
    pub one_anaphora: f64,
    pub hedge: f64,
    pub extra_clauses_mean: f64,
    pub predicate_exact: f64,
    pub predicate_other: f64,
    /// Carrier frames by predicate class (`{}` the phrase, `{s}` a small thing).
    pub predicates: std::collections::BTreeMap<String, Vec<String>>,
}

/// Which objects people talk about, and how a conversation stays on one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscourseParams {
    pub salience_exponent: f64,
    pub segment_refs_mean: f64,
    pub on_topic_named: f64,
    pub on_topic_pronominal: f64,
    pub other_is_topic: f64,
}

/// Where an object kind goes in a room.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Placement {
    Floor,
    Centre,
    Wall,
    Surface,
    Seat,
    Tv,
    /// Hung from the ceiling (a light fixture).
    Ceiling,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectKind {
    pub labels: Vec<String>,
    #[serde(default)]
    pub messy_id: Option<String>,
    pub place: Placement,
    pub size: [f64; 3],
    #[serde(default)]
    pub top: Vec<f64>,
    #[serde(default)]
    pub seat: bool,
    /// Predicate classes beyond what the placement implies (`switch`, `open`).
    #[serde(default)]
    pub affords: Vec<String>,
    pub nouns: Vec<String>,
    pub plural: String,
    pub max: usize,
    #[serde(default = "one")]
    pub weight: f64,
    #[serde(default)]
    pub required: bool,
}

fn one() -> f64 {
    1.0
}

#[derive(Debug, Deserialize)]
struct ObjectsFile {
    object: Vec<ObjectKind>,
}

/// A configuration error: which file and what.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct ConfigError {
    pub file: String,
    pub message: String,
}

impl SynthConfig {
    /// Parses a generator file and an object catalogue, and checks their values.
    pub fn from_toml(synth: &str, objects: &str) -> Result<Self, ConfigError> {
        let err = |file: &str, message: String| ConfigError {
            file: file.into(),
            message,
        };
        let mut cfg: SynthConfig =
            toml::from_str(synth).map_err(|e| err("synth config", e.to_string()))?;
        let objects: ObjectsFile =
            toml::from_str(objects).map_err(|e| err("object catalogue", e.to_string()))?;
        cfg.object = objects.object;
        cfg.validate().map_err(|m| err("synth config", m))?;
        Ok(cfg)
    }

    /// The shipped configuration.
    pub fn shipped() -> Result<Self, ConfigError> {
        Self::from_toml(DEFAULT_SYNTH_TOML, DEFAULT_OBJECTS_TOML)
    }

    fn validate(&self) -> Result<(), String> {
        let prob = |name: &str, p: f64| {
            if (0.0..=1.0).contains(&p) {
                Ok(())
            } else {
                Err(format!("{name} = {p} is not a probability"))
            }
        };
        let g = &self.gesture;
        for (n, p) in [
            ("gesture.point_exact", g.point_exact),
            ("gesture.point_part", g.point_part),
            ("gesture.point_pronominal", g.point_pronominal),
            ("gesture.both_arms", g.both_arms),
            ("gesture.casual_share", g.casual_share),
            ("gesture.beat_share", g.beat_share),
            ("gaze.on_target_pointing", self.gaze.on_target_pointing),
            ("gaze.on_target_other", self.gaze.on_target_other),
            ("language.disfluency", self.language.disfluency),
            ("language.other_mention", self.language.other_mention),
            ("language.one_anaphora", self.language.one_anaphora),
            ("language.hedge", self.language.hedge),
            ("language.predicate_exact", self.language.predicate_exact),
            ("language.predicate_other", self.language.predicate_other),
            ("gesture.reduced_share", g.reduced_share),
            ("discourse.on_topic_named", self.discourse.on_topic_named),
            (
                "discourse.on_topic_pronominal",
                self.discourse.on_topic_pronominal,
            ),
            ("discourse.other_is_topic", self.discourse.other_is_topic),
            ("language.synonym", self.language.synonym),
            ("language.modifier", self.language.modifier),
            ("gesture.same_side_arm", g.same_side_arm),
            ("speaker.move_probability", self.speaker.move_probability),
            ("room.messy_id_share", self.room.messy_id_share),
            ("room.modifier_label_share", self.room.modifier_label_share),
            ("room.floor_share", self.room.floor_share),
            ("room.wall_share", self.room.wall_share),
            (
                "dataset.invalid.no_valid_target",
                self.dataset.invalid.no_valid_target,
            ),
            ("dataset.invalid.no_text", self.dataset.invalid.no_text),
            (
                "dataset.invalid.window_outside",
                self.dataset.invalid.window_outside,
            ),
        ] {
            prob(n, p)?;
        }
        if g.casual_share + g.reduced_share > 1.0 {
            return Err("gesture.casual_share + reduced_share add up to more than 1".into());
        }
        let [lo, hi] = g.reduced_extent;
        if !(0.0 < lo && lo <= hi && hi <= 1.0) {
            return Err(format!(
                "gesture.reduced_extent {:?} must be a range within (0, 1]",
                g.reduced_extent
            ));
        }
        let d = &self.discourse;
        if d.segment_refs_mean.is_nan()
            || d.segment_refs_mean < 1.0
            || !d.salience_exponent.is_finite()
        {
            return Err(
                "discourse.segment_refs_mean must be at least 1 and salience_exponent finite"
                    .into(),
            );
        }
        for (class, frames) in &self.language.predicates {
            if let Some(f) = frames.iter().find(|f| f.matches("{}").count() != 1) {
                return Err(format!(
                    "language.predicates.{class}: {f:?} must hold the phrase's {{}} once"
                ));
            }
        }
        if self.room.colours.is_empty() {
            return Err("room.colours is empty".into());
        }
        let inv = &self.dataset.invalid;
        if inv.no_valid_target + inv.no_text + inv.window_outside > 1.0 {
            return Err("dataset.invalid shares add up to more than 1".into());
        }
        let l = &self.language;
        if ((l.exact + l.part + l.pronominal) - 1.0).abs() > 1e-9 {
            return Err("language.exact + part + pronominal must be 1".into());
        }
        if self.rooms.is_empty() || self.dataset.sessions == 0 || self.dataset.takes_per_room == 0 {
            return Err("need at least one room, session and take".into());
        }
        if self.dataset.fps.is_nan() || self.dataset.fps <= 0.0 {
            return Err("dataset.fps must be positive".into());
        }
        for r in &self.rooms {
            // The largest catalogue object (a 2 m sofa) must fit with room to stand.
            if !(r.size_m[0] >= 3.0 && r.size_m[1] >= 3.0)
                || r.size_m.iter().any(|v| !v.is_finite())
            {
                return Err(format!(
                    "room {}: size_m {:?} must be at least 3 m a side",
                    r.room_id, r.size_m
                ));
            }
            if r.objects == 0 {
                return Err(format!("room {}: needs at least one object", r.room_id));
            }
        }
        if self.speaker.walk_speed_m_s.is_nan() || self.speaker.walk_speed_m_s <= 0.0 {
            return Err("speaker.walk_speed_m_s must be positive".into());
        }
        if self.language.words_per_minute.is_nan() || self.language.words_per_minute <= 0.0 {
            return Err("language.words_per_minute must be positive".into());
        }
        if self.object.is_empty() {
            return Err("the object catalogue is empty".into());
        }
        for o in &self.object {
            if o.labels.is_empty() || o.nouns.is_empty() || o.max == 0 {
                return Err(format!(
                    "object {:?}: needs labels, nouns and max >= 1",
                    o.labels
                ));
            }
            for a in &o.affords {
                if !self.language.predicates.contains_key(a) {
                    return Err(format!(
                        "object {:?}: affords {a:?}, which language.predicates does not list",
                        o.labels
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use poserefer_method::vocab::Vocabulary;

    #[test]
    fn shipped_config_parses() {
        let cfg = SynthConfig::shipped().unwrap();
        assert_eq!(cfg.rooms.len(), 5);
        assert!(cfg.rooms.iter().all(|r| (42..=61).contains(&r.objects)));
    }

    #[test]
    fn catalogue_normalises_to_sixty_seven_categories() {
        let cfg = SynthConfig::shipped().unwrap();
        let vocab = Vocabulary::default();
        let mut cats = std::collections::BTreeSet::new();
        for o in &cfg.object {
            let first = vocab.normalize(&o.labels[0]);
            for l in &o.labels {
                assert_eq!(
                    vocab.normalize(l),
                    first,
                    "labels of one kind share a category"
                );
            }
            assert!(!vocab.is_structure(&first));
            cats.insert(first);
        }
        // The 50 of the iTHOR living rooms and the 17 of the real rooms that those lack.
        assert_eq!(cats.len(), 67, "{cats:?}");
        for real in [
            "blanket",
            "bookcase",
            "ceiling light",
            "chandelier",
            "desktop computer",
            "door",
            "drawers",
            "fireplace",
            "kettle",
            "lamp",
            "teddy bear",
            "tennis racquet",
            "wall cabinet",
            "dog statue",
            "hand statue",
            "fertility statue",
            "gold statue",
        ] {
            assert!(cats.contains(real), "{real} is not in the catalogue");
        }
    }

    #[test]
    fn tiny_room_is_rejected_not_a_panic() {
        let text = DEFAULT_SYNTH_TOML.replace("size_m = [6.6, 7.4]", "size_m = [0.8, 7.4]");
        let e = SynthConfig::from_toml(&text, DEFAULT_OBJECTS_TOML).unwrap_err();
        assert!(e.to_string().contains("FloorPlan209"), "{e}");
    }

    #[test]
    fn bad_probability_is_rejected() {
        let text = DEFAULT_SYNTH_TOML.replace("casual_share = 0.30", "casual_share = 1.30");
        let e = SynthConfig::from_toml(&text, DEFAULT_OBJECTS_TOML).unwrap_err();
        assert!(e.to_string().contains("gesture.casual_share"), "{e}");
    }
}
