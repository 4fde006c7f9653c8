//! The stand-in MM-Conv dataset generator (`poserefer synth`).
//!
//! It writes the published layout (scene JSON per room in Unity coordinates, `.npy` motion,
//! annotation records) plus word timings, a hold frame for every reference, the challenge's
//! sample table for the pointing clips, and the gesture truth. Every parameter comes from
//! `configs/synth.toml` and `configs/objects.toml`, where each says why it has its value.
//! Deterministic: the same seed and configuration give the same bytes (each recording draws
//! from its own generator seeded from the dataset seed, so recordings can be made in parallel).

pub mod config;
pub mod language;
pub mod rooms;
pub mod speaker;

use std::collections::BTreeMap;
use std::path::Path;

use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

pub use config::SynthConfig;

use poserefer_method::dataset::annotations::write_poserefer;
use poserefer_method::dataset::samples::{SampleRow, write_sample_table};
use poserefer_method::dataset::truth::{Arms, GestureKind, GestureTruth, PointStyle, write_truth};
use poserefer_method::dataset::{
    AnnotationFormat, AnnotationSource, Metadata, Motion, Record, RefType, RoomEntry, SceneFrame,
    Timing, Word,
};
use poserefer_method::geometry::{Vec3, angle_between, project_to_unity};
use poserefer_method::hold::hold_frame_rule;
use poserefer_method::skeleton::{JointLayout, joint};
use rooms::GenRoom;
use speaker::{ArmPlan, EventPlan, GazePlan, GesturePlan, PathPoint, RecordingPlan, Side};

/// The generator's version, written into the metadata: a number to bump when the output's
/// meaning changes, and the hash of the generator's sources (so any change of its code makes
/// `poserefer run` regenerate a stand-in it made before, rather than reuse it).
pub const GENERATOR_VERSION: &str = concat!("1+", env!("POSEREFER_STANDIN_SOURCE_HASH"));

/// Errors of the generator.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{0}")]
    Config(#[from] config::ConfigError),
    #[error("{path}: {source}")]
    Csv { path: String, source: csv::Error },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// What the generator wrote.
#[derive(Debug, Clone)]
pub struct SynthSummary {
    pub rooms: usize,
    pub recordings: usize,
    pub records: usize,
    pub frames: usize,
}

/// A seed for one part of the dataset, derived from the dataset seed.
fn sub_seed(seed: u64, part: u64, index: u64) -> u64 {
    // SplitMix64 finaliser over the three: distinct parts get unrelated streams.
    let mut z =
        seed ^ part.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

fn normal(rng: &mut ChaCha8Rng, mean: f64, sd: f64) -> f64 {
    Normal::new(mean, sd.max(1e-12))
        .map(|n| n.sample(rng))
        .unwrap_or(mean)
}

fn uniform(rng: &mut ChaCha8Rng, range: [f64; 2]) -> f64 {
    if range[1] > range[0] {
        rng.random_range(range[0]..range[1])
    } else {
        range[0]
    }
}

/// One recording to generate.
#[derive(Debug, Clone)]
struct RecordingSpec {
    index: usize,
    recording_id: String,
    room: usize,
    records: usize,
}

/// What generating one recording produced.
struct RecordingOutput {
    records: Vec<Record>,
    truth: Vec<GestureTruth>,
    samples: Vec<SampleRow>,
    frames: usize,
}

/// Generates the dataset into `out` (created if missing).
pub fn generate(cfg: &SynthConfig, seed: u64, out: &Path) -> Result<SynthSummary, SynthError> {
    for sub in ["scenes", "motion", "annotations", "truth"] {
        std::fs::create_dir_all(out.join(sub)).map_err(io_err(&out.join(sub)))?;
    }
    let rooms: Vec<GenRoom> = (0..cfg.rooms.len())
        .map(|i| {
            rooms::generate_room(
                cfg,
                i,
                &mut ChaCha8Rng::seed_from_u64(sub_seed(seed, 1, i as u64)),
            )
        })
        .collect();
    for room in &rooms {
        write_scene(
            room,
            &out.join("scenes").join(format!("{}.json", room.room_id)),
        )?;
    }

    let specs = recording_specs(cfg);
    let outputs = specs
        .par_iter()
        .map(|spec| generate_recording(cfg, seed, spec, &rooms[spec.room], out))
        .collect::<Result<Vec<_>, SynthError>>()?;

    let mut records = Vec::new();
    let mut truth = Vec::new();
    let mut samples = Vec::new();
    let mut frames = 0;
    for o in outputs {
        records.extend(o.records);
        truth.extend(o.truth);
        samples.extend(o.samples);
        frames += o.frames;
    }
    let ann = out.join("annotations/references.jsonl");
    write_poserefer(&ann, &records).map_err(io_err(&ann))?;
    let truth_path = out.join("truth/gestures.jsonl");
    write_truth(&truth_path, &truth).map_err(io_err(&truth_path))?;
    let samples_path = out.join("samples.csv");
    write_sample_table(&samples_path, &samples).map_err(|source| SynthError::Csv {
        path: samples_path.display().to_string(),
        source,
    })?;

    let metadata = Metadata {
        dataset: "poserefer-standin".into(),
        description: "Stand-in for MM-Conv generated by `poserefer synth`: not real human data."
            .into(),
        fps: cfg.dataset.fps,
        joint_layout: JointLayout::SmplX55,
        scene_frame: SceneFrame::Unity,
        rooms: rooms
            .iter()
            .map(|r| RoomEntry {
                room_id: r.room_id.clone(),
                scene: format!("scenes/{}.json", r.room_id),
            })
            .collect(),
        motion_dir: "motion".into(),
        recording_rooms: BTreeMap::new(),
        annotations: vec![AnnotationSource {
            format: AnnotationFormat::Poserefer,
            path: "annotations/references.jsonl".into(),
        }],
        sample_table: Some("samples.csv".into()),
        gesture_truth: Some("truth/gestures.jsonl".into()),
        generator: Some(serde_json::json!({
            "name": "poserefer synth",
            "version": GENERATOR_VERSION,
            "seed": seed,
            "config": cfg,
        })),
    };
    let meta_path = out.join(poserefer_method::dataset::METADATA_FILE);
    let text = serde_json::to_string_pretty(&metadata).map_err(|e| SynthError::Io {
        path: meta_path.display().to_string(),
        source: e.into(),
    })?;
    std::fs::write(&meta_path, text + "\n").map_err(io_err(&meta_path))?;
    Ok(SynthSummary {
        rooms: rooms.len(),
        recordings: specs.len(),
        records: records.len(),
        frames,
    })
}

/// The recordings: every session visits every room for every take; the records are shared
/// out evenly, the first recordings taking one more when they do not divide.
fn recording_specs(cfg: &SynthConfig) -> Vec<RecordingSpec> {
    let d = &cfg.dataset;
    let n = d.sessions * cfg.rooms.len() * d.takes_per_room;
    let mut specs = Vec::with_capacity(n);
    for s in 0..d.sessions {
        for (r, room) in cfg.rooms.iter().enumerate() {
            for take in 0..d.takes_per_room {
                let index = specs.len();
                let number = room
                    .room_id
                    .trim_start_matches(|c: char| !c.is_ascii_digit());
                // MMDD: sessions on consecutive days in July, as MM-Conv's 07xx dates.
                let date = format!("07{:02}", 10 + s);
                specs.push(RecordingSpec {
                    index,
                    recording_id: format!("hsi_{}_{date}_{number}_{:03}", s + 1, take + 1),
                    room: r,
                    records: d.records / n + usize::from(index < d.records % n),
                });
            }
        }
    }
    specs
}

fn write_scene(room: &GenRoom, path: &Path) -> Result<(), SynthError> {
    let mut map = serde_json::Map::new();
    for o in &room.objects {
        let c = project_to_unity([
            f64::from(o.center.x),
            f64::from(o.center.y),
            f64::from(o.center.z),
        ]);
        map.insert(
            o.id.clone(),
            serde_json::json!({
                "bbox_center": c.map(round4),
                "bbox_size": [round4(f64::from(o.size.x)), round4(f64::from(o.size.y)), round4(f64::from(o.size.z))],
                "volume_total": round4(o.volume()),
                "category": o.label,
            }),
        );
    }
    let text = serde_json::to_string_pretty(&serde_json::Value::Object(map)).map_err(|e| {
        SynthError::Io {
            path: path.display().to_string(),
            source: e.into(),
        }
    })?;
    std::fs::write(path, text + "\n").map_err(io_err(path))
}

/// Standing spots, each with the listener's head position, spread over the free floor.
fn stations(cfg: &SynthConfig, room: &GenRoom, rng: &mut ChaCha8Rng) -> Vec<(Vec3, Vec3)> {
    let mut out: Vec<(Vec3, Vec3)> = Vec::new();
    for _ in 0..4000 {
        if out.len() == cfg.speaker.stations {
            break;
        }
        let x = rng.random_range(0.5..room.width - 0.5);
        let z = rng.random_range(0.5..room.depth - 0.5);
        if !room.is_free(x, z, 0.35) || out.iter().any(|(p, _)| (p.x - x).hypot(p.z - z) < 0.8) {
            continue;
        }
        let dist = uniform(rng, cfg.speaker.listener_distance_m) as f32;
        let a = rng.random_range(0.0..std::f32::consts::TAU);
        let (lx, lz) = (x + dist * a.sin(), z + dist * a.cos());
        if !room.is_free(lx, lz, 0.2) {
            continue;
        }
        out.push((Vec3::new(x, 0.0, z), Vec3::new(lx, 1.6, lz)));
    }
    if out.is_empty() {
        // A room too full to stand in: stand in the middle, listener a step in front.
        let c = Vec3::new(room.width / 2.0, 0.0, room.depth / 2.0);
        out.push((c, c + Vec3::new(0.0, 1.6, 1.5)));
    }
    out
}

/// A candidate drawn in proportion to salience from `among` (indices into the room's
/// objects), leaving out `except`.
fn salient(
    set: &Setting<'_>,
    among: &[usize],
    except: Option<usize>,
    rng: &mut ChaCha8Rng,
) -> usize {
    let weight = |i: usize| {
        if Some(i) == except {
            return 0.0;
        }
        set.candidates
            .iter()
            .position(|&c| c == i)
            .map_or(0.0, |k| set.salience[k])
    };
    among
        .choose_weighted(rng, |&i| weight(i))
        .copied()
        .unwrap_or(among.first().copied().unwrap_or(0))
}

/// How many references a segment of the conversation lasts (geometric, at least one).
fn segment_length(mean: f64, rng: &mut ChaCha8Rng) -> usize {
    let stop = (1.0 / mean.max(1.0)).min(1.0);
    let mut n = 1;
    while n < 64 && !rng.random_bool(stop) {
        n += 1;
    }
    n
}

/// The reference's type and target: the segment's topic with the type's probability, else a
/// salient candidate. A partitive is said only of a kind the room holds at least twice; in a
/// room with no such kind it becomes an exact reference.
fn pick_target(set: &Setting<'_>, topic: usize, rng: &mut ChaCha8Rng) -> (RefType, usize) {
    let d = &set.cfg.discourse;
    let mut ref_type = pick_ref_type(set.cfg, rng);
    if ref_type == RefType::Part && set.multiples.is_empty() {
        ref_type = RefType::Exact;
    }
    let p_topic = match ref_type {
        RefType::Pronominal => d.on_topic_pronominal,
        _ => d.on_topic_named,
    };
    let among = if ref_type == RefType::Part {
        &set.multiples
    } else {
        &set.candidates
    };
    let topic_fits = among.contains(&topic);
    let target = if topic_fits && rng.random_bool(p_topic) {
        topic
    } else {
        salient(set, among, None, rng)
    };
    (ref_type, target)
}

fn pick_ref_type(cfg: &SynthConfig, rng: &mut ChaCha8Rng) -> RefType {
    let u: f64 = rng.random();
    let l = &cfg.language;
    if u < l.exact {
        RefType::Exact
    } else if u < l.exact + l.part {
        RefType::Part
    } else {
        RefType::Pronominal
    }
}

/// Ray error sd (degrees) for a target at `distance` metres with `neighbours` other candidates
/// within the clutter radius.
fn error_sd_deg(cfg: &SynthConfig, distance: f32, neighbours: usize, casual: bool) -> f64 {
    let g = &cfg.gesture;
    let sd = g.error_base_deg
        + g.error_per_m_deg * f64::from(distance)
        + g.error_per_neighbour_deg * neighbours as f64;
    if casual {
        sd * g.casual_error_factor
    } else {
        sd
    }
}

/// What a recording's references have in common: the room, where the speaker can stand, what
/// can be referred to, and this speaker's constant aiming bias.
struct Setting<'a> {
    cfg: &'a SynthConfig,
    room: &'a GenRoom,
    spots: Vec<(Vec3, Vec3)>,
    candidates: Vec<usize>,
    /// Each candidate's salience (the weight of its being talked about), by candidate.
    salience: Vec<f64>,
    /// Candidates whose kind the room holds at least twice (what a partitive can be said of).
    multiples: Vec<usize>,
    bias_yaw: f32,
    bias_pitch: f32,
    facing_sd: f64,
}

/// Where the recording is: the speaker's spot, the walk so far, and the times.
struct Progress {
    station: usize,
    path: Vec<PathPoint>,
    /// When the next utterance may start.
    cursor: f64,
    /// When the last event ended.
    prev_end: f64,
    /// The conversation's segment: its number, topic object and references left in it.
    segment: usize,
    topic: usize,
    segment_left: usize,
}

/// A reference planned before the motion exists (its hold frame and sample row need it).
struct Pending {
    record: Record,
    truth: GestureTruth,
    target: usize,
    primary: Option<Side>,
    invalid_window: bool,
}

/// One recording: plan every reference (walks, targets, utterances, gestures, gaze, times and
/// annotation errors), synthesise the motion, then finish the records from it. The random
/// draws are made in one order from one seeded stream, so the same seed gives the same bytes.
fn generate_recording(
    cfg: &SynthConfig,
    seed: u64,
    spec: &RecordingSpec,
    room: &GenRoom,
    out: &Path,
) -> Result<RecordingOutput, SynthError> {
    let rng = &mut ChaCha8Rng::seed_from_u64(sub_seed(seed, 2, spec.index as u64));
    let set = setting(cfg, room, rng);
    let mut at = Progress {
        station: 0,
        path: vec![PathPoint {
            depart: 0.0,
            arrive: 0.0,
            position: set.spots[0].0,
            listener: set.spots[0].1,
            facing_noise: normal(rng, 0.0, set.facing_sd) as f32,
        }],
        cursor: cfg.dataset.lead_in_s,
        prev_end: 0.0,
        segment: 0,
        topic: 0,
        segment_left: 0,
    };
    let mut events = Vec::with_capacity(spec.records);
    let mut pending = Vec::with_capacity(spec.records);
    for n in 0..spec.records {
        if n > 0 {
            maybe_walk(&set, &mut at, rng);
        }
        let (ev, p) = plan_reference(&set, &mut at, rng, spec, n);
        events.push(ev);
        pending.push(p);
    }

    let duration = at.prev_end.max(at.cursor) + cfg.dataset.tail_s;
    let fps = cfg.dataset.fps;
    let frames = (duration * fps).ceil() as usize;
    let mut plan = RecordingPlan {
        fps,
        frames,
        path: at.path,
        events,
        sway_phase: [
            rng.random_range(0.0..std::f32::consts::TAU),
            rng.random_range(0.0..std::f32::consts::TAU),
            rng.random_range(0.0..std::f32::consts::TAU),
        ],
        tremor_phase: [
            rng.random_range(0.0..std::f32::consts::TAU),
            rng.random_range(0.0..std::f32::consts::TAU),
        ],
    };
    // Walks start after the event before them; keep the path sorted for the synthesiser.
    plan.path.sort_by(|a, b| a.depart.total_cmp(&b.depart));
    let motion = speaker::synthesize(&plan, cfg);
    let motion_path = out
        .join("motion")
        .join(format!("{}.npy", spec.recording_id));
    motion
        .write_npy(&motion_path)
        .map_err(io_err(&motion_path))?;

    let mut output = RecordingOutput {
        records: Vec::with_capacity(pending.len()),
        truth: Vec::with_capacity(pending.len()),
        samples: Vec::new(),
        frames,
    };
    for (p, ev) in pending.into_iter().zip(&plan.events) {
        finish_reference(room, &motion, duration, rng, p, ev, &mut output);
    }
    Ok(output)
}

fn setting<'a>(cfg: &'a SynthConfig, room: &'a GenRoom, rng: &mut ChaCha8Rng) -> Setting<'a> {
    let spots = stations(cfg, room, rng);
    let candidates: Vec<usize> = room
        .objects
        .iter()
        .enumerate()
        .filter(|(_, o)| o.kind.is_some())
        .map(|(i, _)| i)
        .collect();
    let salience = candidates
        .iter()
        .map(|&i| {
            room.objects[i]
                .largest_face()
                .sqrt()
                .powf(cfg.discourse.salience_exponent)
        })
        .collect();
    let multiples = candidates
        .iter()
        .copied()
        .filter(|&i| {
            candidates
                .iter()
                .filter(|&&j| room.objects[j].kind == room.objects[i].kind)
                .count()
                >= 2
        })
        .collect();
    let bias_pitch = normal(
        rng,
        cfg.gesture.bias_pitch_mean_deg,
        cfg.gesture.bias_pitch_sd_deg,
    )
    .to_radians() as f32;
    let bias_yaw = normal(rng, 0.0, cfg.gesture.bias_yaw_sd_deg).to_radians() as f32;
    Setting {
        cfg,
        room,
        spots,
        candidates,
        salience,
        multiples,
        bias_yaw,
        bias_pitch,
        facing_sd: cfg.speaker.facing_noise_deg.to_radians(),
    }
}

/// Sometimes walk to another spot during the gap before the next reference.
fn maybe_walk(set: &Setting<'_>, at: &mut Progress, rng: &mut ChaCha8Rng) {
    let (cfg, spots) = (set.cfg, &set.spots);
    if spots.len() > 1 && rng.random_bool(cfg.speaker.move_probability) {
        let next = (at.station + rng.random_range(1..spots.len())) % spots.len();
        let dist = (spots[next].0 - spots[at.station].0).norm() as f64;
        let depart = at.prev_end + 0.2;
        let arrive = depart + dist / cfg.speaker.walk_speed_m_s;
        at.path.push(PathPoint {
            depart,
            arrive,
            position: spots[next].0,
            listener: spots[next].1,
            facing_noise: normal(rng, 0.0, set.facing_sd) as f32,
        });
        at.station = next;
        at.cursor = at.cursor.max(arrive + 0.3);
    }
}

/// The gesture of one reference: whether and how the speaker points, with which arm(s) and
/// how far off.
struct Gesture {
    pointing: bool,
    beat: bool,
    style: PointStyle,
    arms: Vec<ArmPlan>,
}

fn plan_gesture(
    set: &Setting<'_>,
    here: &(Vec3, Vec3),
    target: usize,
    ref_type: RefType,
    rng: &mut ChaCha8Rng,
) -> Gesture {
    let (cfg, room) = (set.cfg, set.room);
    let obj = &room.objects[target];
    let p_point = match ref_type {
        RefType::Exact => cfg.gesture.point_exact,
        RefType::Part => cfg.gesture.point_part,
        RefType::Pronominal => cfg.gesture.point_pronominal,
    };
    let pointing = rng.random_bool(p_point);
    let beat = !pointing && rng.random_bool(cfg.gesture.beat_share);
    let u: f64 = rng.random();
    let style = if u < cfg.gesture.casual_share {
        PointStyle::Casual
    } else if u < cfg.gesture.casual_share + cfg.gesture.reduced_share {
        PointStyle::Reduced
    } else {
        PointStyle::Deliberate
    };
    let casual = style == PointStyle::Casual;
    let extent = if style == PointStyle::Reduced {
        uniform(rng, cfg.gesture.reduced_extent) as f32
    } else {
        1.0
    };
    // The target's side of the listener-facing body decides the likely arm.
    let facing = (here.1 - here.0).normalize();
    let to_target = obj.center - here.0;
    let target_on_left = facing.z * to_target.x - facing.x * to_target.z > 0.0;
    let (near_side, far_side) = if target_on_left {
        (Side::Left, Side::Right)
    } else {
        (Side::Right, Side::Left)
    };
    let both = pointing && rng.random_bool(cfg.gesture.both_arms);
    let one_side = if rng.random_bool(cfg.gesture.same_side_arm) {
        near_side
    } else {
        far_side
    };
    let distance = to_target.norm();
    let neighbours = set
        .candidates
        .iter()
        .filter(|&&i| {
            i != target
                && (room.objects[i].center - obj.center).norm()
                    < cfg.gesture.neighbour_radius_m as f32
        })
        .count();
    let sd = error_sd_deg(cfg, distance, neighbours, casual);
    let mut arm = |side| ArmPlan {
        side,
        style,
        extent,
        error_yaw: set.bias_yaw + normal(rng, 0.0, sd).to_radians() as f32,
        error_pitch: set.bias_pitch + normal(rng, 0.0, sd).to_radians() as f32,
    };
    let arms = if pointing {
        if both {
            vec![arm(Side::Right), arm(Side::Left)]
        } else {
            vec![arm(one_side)]
        }
    } else if beat {
        vec![arm(one_side)]
    } else {
        Vec::new()
    };
    Gesture {
        pointing,
        beat,
        style,
        arms,
    }
}

/// Reference `n`: its target, utterance, gesture, gaze and times (after the event before it),
/// its truth, and the annotation errors the validity filter must catch.
fn plan_reference(
    set: &Setting<'_>,
    at: &mut Progress,
    rng: &mut ChaCha8Rng,
    spec: &RecordingSpec,
    n: usize,
) -> (EventPlan, Pending) {
    let (cfg, room) = (set.cfg, set.room);
    let fps = cfg.dataset.fps;
    let here = &set.spots[at.station];
    if at.segment_left == 0 {
        at.segment += 1;
        at.topic = salient(set, &set.candidates, None, rng);
        at.segment_left = segment_length(cfg.discourse.segment_refs_mean, rng);
    }
    at.segment_left -= 1;
    let (ref_type, target) = pick_target(set, at.topic, rng);
    let obj = &room.objects[target];
    let named = |i: usize| {
        let o = &room.objects[i];
        language::Named {
            kind: &cfg.object[o.kind.unwrap_or(0)],
            label: &o.label,
            colour: &o.colour,
        }
    };
    let other = rng.random_bool(cfg.language.other_mention).then(|| {
        if at.topic != target && rng.random_bool(cfg.discourse.other_is_topic) {
            at.topic
        } else {
            salient(set, &set.candidates, Some(target), rng)
        }
    });
    let utt = language::utterance(
        &cfg.language,
        ref_type,
        named(target),
        other.map(named),
        rng,
    );
    let Gesture {
        pointing,
        beat,
        style,
        arms,
    } = plan_gesture(set, here, target, ref_type, rng);

    // Timing: the utterance starts at the cursor; the stroke holds around the phrase onset.
    let mut words = language::timings(&utt, at.cursor, cfg.language.words_per_minute, rng);
    let phrase_start = words[utt.phrase.start].start;
    let phrase_end = words[utt.phrase.end - 1].end;
    let hold_start = phrase_start
        + normal(
            rng,
            cfg.gesture.hold_onset_mean_s,
            cfg.gesture.hold_onset_sd_s,
        );
    let (prep, hold_start, hold_end, end) = if pointing {
        let prep = hold_start - uniform(rng, cfg.gesture.preparation_s);
        let hold_end = hold_start + uniform(rng, cfg.gesture.hold_s);
        (
            prep,
            hold_start,
            hold_end,
            hold_end + uniform(rng, cfg.gesture.retraction_s),
        )
    } else {
        // A beat spans the phrase; with no gesture the times are unused.
        (
            phrase_start - 0.35,
            phrase_start,
            phrase_end,
            phrase_end + 0.4,
        )
    };
    let gaze_p = if pointing {
        cfg.gaze.on_target_pointing
    } else {
        cfg.gaze.on_target_other
    };
    let gaze_on = rng.random_bool(gaze_p);
    let gaze_lead = normal(rng, cfg.gaze.lead_s[0], cfg.gaze.lead_s[1]);
    let gaze_sd = cfg.gaze.error_deg.to_radians();
    let gaze = gaze_on.then(|| GazePlan {
        on: hold_start.min(phrase_start) - gaze_lead.max(0.0),
        off: hold_end.max(phrase_end) + 0.2,
        error_yaw: normal(rng, 0.0, gaze_sd) as f32,
        error_pitch: normal(rng, 0.0, gaze_sd) as f32,
    });
    let mut ev = EventPlan {
        target: obj.center,
        gesture: GesturePlan {
            kind: if pointing {
                GestureKind::Point
            } else if beat {
                GestureKind::Beat
            } else {
                GestureKind::None
            },
            arms,
            prep,
            hold_start,
            hold_end,
            end,
        },
        gaze,
        start: 0.0,
        end: 0.0,
    };
    let shift = schedule(&mut ev, &mut words, at);
    at.cursor = ev.end + uniform(rng, cfg.dataset.gap_s);

    let reference_id = format!("{}_r{:03}", spec.recording_id, n);
    let truth = GestureTruth {
        reference_id: reference_id.clone(),
        kind: ev.gesture.kind,
        arms: match (pointing, ev.gesture.arms.as_slice()) {
            (true, [_, _]) => Some(Arms::Both),
            (true, [a]) => Some(if a.side == Side::Left {
                Arms::Left
            } else {
                Arms::Right
            }),
            _ => None,
        },
        style: pointing.then_some(style),
        stroke_start: pointing.then(|| (ev.gesture.prep * fps).round() as u64),
        hold_start: pointing.then(|| (ev.gesture.hold_start * fps).round() as u64),
        hold_end: pointing.then(|| (ev.gesture.hold_end * fps).round() as u64),
        stroke_end: pointing.then(|| (ev.gesture.end * fps).round() as u64),
        aim_error_deg: None,
        extent: pointing.then(|| round4(f64::from(ev.gesture.arms[0].extent))),
        gaze_on_target: gaze_on,
    };
    let primary = pointing.then(|| ev.gesture.arms[0].side);
    let timing = Timing {
        phrase_start: round4(phrase_start + shift),
        phrase_end: round4(phrase_end + shift),
    };
    let mut record = Record {
        reference_id,
        recording_id: spec.recording_id.clone(),
        segment_id: at.segment.to_string(),
        plurality: "single".into(),
        ref_type,
        phrase: utt.phrase_text(),
        utterance: utt.text(),
        object_id: Some(obj.id.clone()),
        topic: room.objects[at.topic].id.clone(),
        timing,
        hold_frame: None,
        words: Vec::new(),
    };
    let invalid_window = annotation_errors(cfg, &mut record, &mut words, rng);
    for w in &mut words {
        w.start = round4(w.start);
        w.end = round4(w.end);
    }
    record.words = words;
    (
        ev,
        Pending {
            record,
            truth,
            target,
            primary,
            invalid_window,
        },
    )
}

/// Moves the event (and its words) so that nothing of it starts before the previous one has
/// ended, and records its extent; returns the shift (seconds).
fn schedule(ev: &mut EventPlan, words: &mut [Word], at: &mut Progress) -> f64 {
    let earliest = ev
        .gesture
        .prep
        .min(ev.gaze.as_ref().map_or(f64::MAX, |g| g.on - 0.25))
        .min(at.cursor);
    let shift = (at.prev_end + 0.2 - earliest).max(0.0);
    for w in words.iter_mut() {
        w.start += shift;
        w.end += shift;
    }
    let g = &mut ev.gesture;
    g.prep += shift;
    g.hold_start += shift;
    g.hold_end += shift;
    g.end += shift;
    if let Some(gz) = &mut ev.gaze {
        gz.on += shift;
        gz.off += shift;
    }
    ev.start = earliest + shift;
    let utter_end = words.last().map_or(at.cursor, |w| w.end);
    ev.end = utter_end
        .max(ev.gesture.end)
        .max(ev.gaze.as_ref().map_or(0.0, |g| g.off + 0.25));
    at.prev_end = ev.end;
    shift
}

/// The annotation errors of the published data, at their configured rates: no valid target,
/// no text, or (returned true) a window that the finishing step moves past the recording.
fn annotation_errors(
    cfg: &SynthConfig,
    record: &mut Record,
    words: &mut Vec<Word>,
    rng: &mut ChaCha8Rng,
) -> bool {
    let u: f64 = rng.random();
    let inv = &cfg.dataset.invalid;
    if u < inv.no_valid_target {
        record.object_id = [None, Some("Wall".to_string()), Some("floor".to_string())]
            .choose(rng)
            .cloned()
            .flatten();
    } else if u < inv.no_valid_target + inv.no_text {
        record.utterance.clear();
        record.phrase.clear();
        words.clear();
    } else if u < inv.no_valid_target + inv.no_text + inv.window_outside {
        return true;
    }
    false
}

/// A planned reference, finished from the motion: its hold frame, the aim error of its
/// pointing and its row of the samples table, and the annotation error that moves its window.
fn finish_reference(
    room: &GenRoom,
    motion: &Motion,
    duration: f64,
    rng: &mut ChaCha8Rng,
    p: Pending,
    ev: &EventPlan,
    out: &mut RecordingOutput,
) {
    let frames = out.frames;
    let Pending {
        mut record,
        truth: mut t,
        target,
        primary,
        invalid_window,
    } = p;
    let true_start = record.timing.phrase_start;
    let true_end = record.timing.phrase_end;
    let hold = match (t.hold_start, t.hold_end) {
        (Some(a), Some(b)) => ((a + b) / 2).min(frames as u64 - 1) as usize,
        _ => hold_frame_rule(motion, true_start, true_end),
    };
    record.hold_frame = Some(hold as u64);
    if let Some(side) = primary {
        let (el, wr) = if side == Side::Left {
            (joint::ELBOW_L, joint::WRIST_L)
        } else {
            (joint::ELBOW_R, joint::WRIST_R)
        };
        let (e, w) = (motion.joint(hold, el), motion.joint(hold, wr));
        let err =
            angle_between(&(w - e), &(ev.target - w)).map(|a| round4(f64::from(a.to_degrees())));
        t.aim_error_deg = err;
        let obj = &room.objects[target];
        let pelvis = motion.joint(hold, joint::PELVIS);
        let rel = obj.center - pelvis;
        let start = t.stroke_start.unwrap_or(0).min(frames as u64 - 1);
        let end = t.stroke_end.unwrap_or(0).min(frames as u64 - 1).max(start);
        let world = project_to_unity([
            f64::from(obj.center.x),
            f64::from(obj.center.y),
            f64::from(obj.center.z),
        ]);
        out.samples.push(SampleRow {
            sample_id: record.reference_id.clone(),
            recording_id: record.recording_id.clone(),
            room_id: room.room_id.clone(),
            object_id: obj.id.clone(),
            hand: u8::from(side == Side::Right),
            peak_frame: hold as u64 - start.min(hold as u64),
            clip_length: end - start,
            target_pelvis_x: round4(f64::from(rel.x)),
            target_pelvis_y: round4(f64::from(rel.y)),
            target_pelvis_z: round4(f64::from(rel.z)),
            target_world_x: round4(world[0]),
            target_world_y: round4(world[1]),
            target_world_z: round4(world[2]),
            alignment_score: round4(err.map_or(0.0, |d| d.to_radians().cos())),
            alignment_angle_deg: err.unwrap_or(0.0),
            global_recording_start_frame: start,
            global_recording_end_frame: end,
        });
    }
    if invalid_window {
        // An alignment error: the window lands past the end of the recording.
        let past = duration + rng.random_range(0.5..30.0);
        let len = true_end - true_start;
        record.timing = Timing {
            phrase_start: round4(past),
            phrase_end: round4(past + len),
        };
    }
    out.records.push(record);
    out.truth.push(t);
}
