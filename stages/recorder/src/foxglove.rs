//! The pipeline as Foxglove draws it: JSON messages of Foxglove's well-known schemas
//! (`foxglove.SceneUpdate`, `foxglove.Log`), so that Foxglove's 3D and Log panels open a
//! recording, or the live view, as it is.
//!
//! The schemas are the JSON Schema files of `@foxglove/schemas` 2.1.0 (MIT), vendored in
//! `schemas/foxglove/`; every message built here is checked against them in the tests.
//!
//! Foxglove's world is z-up; the pipeline's (SMPL-X's) is y-up. Every point goes through
//! [`zup`], a rotation (x, y, z) -> (x, -z, y), so the scene stands upright in the 3D panel.

use poserefer_messages as msg;
use serde_json::{Value, json};

/// `foxglove.SceneUpdate`'s JSON Schema.
pub const SCENE_UPDATE_SCHEMA: &str = include_str!("../schemas/foxglove/SceneUpdate.json");
/// `foxglove.Log`'s JSON Schema.
pub const LOG_SCHEMA: &str = include_str!("../schemas/foxglove/Log.json");

/// The Foxglove channels: topic, schema name, JSON Schema.
pub const SCENE: (&str, &str, &str) = (
    "/foxglove/scene",
    "foxglove.SceneUpdate",
    SCENE_UPDATE_SCHEMA,
);
pub const SKELETON: (&str, &str, &str) = (
    "/foxglove/skeleton",
    "foxglove.SceneUpdate",
    SCENE_UPDATE_SCHEMA,
);
pub const DECISION: (&str, &str, &str) = (
    "/foxglove/decision",
    "foxglove.SceneUpdate",
    SCENE_UPDATE_SCHEMA,
);
pub const DECISIONS_LOG: (&str, &str, &str) = ("/foxglove/decisions", "foxglove.Log", LOG_SCHEMA);
pub const CHANNELS: [(&str, &str, &str); 4] = [SCENE, SKELETON, DECISION, DECISIONS_LOG];

/// The frame every entity is drawn in.
pub const FRAME: &str = "world";
/// How far the arm and head rays are drawn, metres (as `poserefer show`).
const RAY_M: f32 = 4.0;
/// Parent of each SMPL joint (the body's 22; hands and face are not drawn).
const PARENTS: [usize; 22] = [
    0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
];
const ELBOW_L: usize = 18;
const ELBOW_R: usize = 19;
const WRIST_L: usize = 20;
const WRIST_R: usize = 21;
const HEAD: usize = 15;
const EYE_L: usize = 23;
const EYE_R: usize = 24;

/// y-up (the pipeline) to z-up (Foxglove): a rotation by 90 degrees about x.
pub fn zup(p: [f32; 3]) -> [f64; 3] {
    [f64::from(p[0]), -f64::from(p[2]), f64::from(p[1])]
}

fn point(p: [f32; 3]) -> Value {
    let [x, y, z] = zup(p);
    json!({"x": x, "y": y, "z": z})
}

fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn colour(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

fn pose_at(p: [f32; 3]) -> Value {
    json!({"position": point(p), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

/// An entity with nothing in it; `lifetime_ns` 0 is forever (until replaced by its id).
fn entity(ts: u64, id: &str, lifetime_ns: u64, metadata: &[(&str, String)]) -> Value {
    json!({
        "timestamp": time(ts),
        "frame_id": FRAME,
        "id": id,
        "lifetime": time(lifetime_ns),
        "frame_locked": false,
        "metadata": metadata.iter().map(|(k, v)| json!({"key": k, "value": v})).collect::<Vec<_>>(),
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
        "lines": [], "triangles": [], "texts": [], "models": [],
    })
}

fn update(entities: Vec<Value>) -> Value {
    json!({"deletions": [], "entities": entities})
}

fn text(at: [f32; 3], s: &str, c: Value) -> Value {
    json!({"pose": pose_at(at), "billboard": true, "font_size": 12.0,
           "scale_invariant": true, "color": c, "text": s})
}

#[cfg(test)]
fn line_list(points: Vec<Value>, c: Value, thickness: f64) -> Value {
    // type 2: LINE_LIST, each pair of points one segment.
    json!({"type": 2, "pose": pose_at([0.0; 3]), "thickness": thickness,
           "scale_invariant": false, "points": points, "color": c, "colors": [], "indices": []})
}

/// The room: one cube per object with its category as a label, all grey (a decision
/// colours its choice on [`DECISION`]). One entity per object, so a panel can hide any.
pub fn scene_update(s: &msg::SceneGraph, ts: u64) -> Value {
    let n = (s.object_count as usize).min(s.objects.len());
    let entities: Vec<Value> = s.objects[..n]
        .iter()
        .map(|o| {
            let mut e = entity(
                ts,
                &format!("object/{}", o.id.as_str()),
                0,
                &[
                    ("category", o.category.as_str().to_owned()),
                    ("scene", s.scene_id.as_str().to_owned()),
                    ("recording", s.recording_id.as_str().to_owned()),
                ],
            );
            let [sx, sy, sz] = o.size;
            e["cubes"] = json!([{
                "pose": pose_at(o.centre),
                // The size is an extent, so only its axes swap (no sign).
                "size": {"x": f64::from(sx), "y": f64::from(sz), "z": f64::from(sy)},
                "color": colour(0.6, 0.6, 0.6, 0.35),
            }]);
            let top = [
                o.centre[0],
                o.centre[1] + o.size[1] / 2.0 + 0.05,
                o.centre[2],
            ];
            e["texts"] = json!([text(top, o.category.as_str(), colour(1.0, 1.0, 1.0, 1.0))]);
            e
        })
        .collect();
    // A new room replaces the last one whole: first delete every entity of this channel.
    json!({"deletions": [{"timestamp": time(ts), "type": 1, "id": ""}], "entities": entities})
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn along(o: [f32; 3], d: [f32; 3], len: f32) -> Option<[f32; 3]> {
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    (n > 1e-6).then(|| {
        [
            o[0] + d[0] / n * len,
            o[1] + d[1] / n * len,
            o[2] + d[2] / n * len,
        ]
    })
}

/// The speaker at one frame as a JSON value: the body's bones, and the two arm rays (elbow to
/// wrist, drawn on from the wrist) and the head's (head to eye midpoint; no tilt, a drawing,
/// not the method's ray), for `lifetime_ns` (0: until the next). The recorder writes the same
/// as text ([`skeleton_json`]); this is the tests' reference for it.
#[cfg(test)]
pub fn skeleton_update(f: &msg::PoseFrame, ts: u64, lifetime_ns: u64) -> Value {
    let n = (f.joint_count as usize).min(f.joints.len());
    let j = |i: usize| f.joints[i];
    let mut e = entity(
        ts,
        "speaker",
        lifetime_ns,
        &[
            ("recording", f.recording_id.as_str().to_owned()),
            ("frame", f.frame_index.to_string()),
        ],
    );
    let bones: Vec<Value> = (1..n.min(PARENTS.len()))
        .flat_map(|i| [point(j(PARENTS[i])), point(j(i))])
        .collect();
    let mut lines = vec![line_list(bones, colour(0.1, 0.1, 0.1, 1.0), 0.03)];
    for (a, b, [r, g, bl, al]) in rays(f, n) {
        lines.push(line_list(
            vec![point(a), point(b)],
            colour(r, g, bl, al),
            0.015,
        ));
    }
    e["lines"] = Value::Array(lines);
    update(vec![e])
}

/// The speaker at one frame (see `skeleton_update`, the tests' reference), written straight
/// into JSON text without building a `Value`: the recorder draws the speaker ten times a
/// second of recording, which at `--speed 0` was the bulk of its work.
pub fn skeleton_json(f: &msg::PoseFrame, ts: u64, lifetime_ns: u64) -> String {
    use std::fmt::Write;
    let n = (f.joint_count as usize).min(f.joints.len());
    let j = |i: usize| f.joints[i];
    let mut s = String::with_capacity(4096);
    let t = |s: &mut String, ns: u64| {
        let _ = write!(
            s,
            "{{\"sec\":{},\"nsec\":{}}}",
            ns / 1_000_000_000,
            ns % 1_000_000_000
        );
    };
    let p = |s: &mut String, q: [f32; 3]| {
        let [x, y, z] = zup(q);
        let _ = write!(s, "{{\"x\":{x:?},\"y\":{y:?},\"z\":{z:?}}}");
    };
    let line = |s: &mut String, pts: &[[f32; 3]], c: [f64; 4], thickness: f64| {
        let _ = write!(
            s,
            "{{\"type\":2,\"pose\":{{\"position\":{{\"x\":0.0,\"y\":-0.0,\"z\":0.0}},\
             \"orientation\":{{\"x\":0.0,\"y\":0.0,\"z\":0.0,\"w\":1.0}}}},\
             \"thickness\":{thickness:?},\"scale_invariant\":false,\"points\":["
        );
        for (i, q) in pts.iter().enumerate() {
            if i > 0 {
                s.push(',');
            }
            p(s, *q);
        }
        let _ = write!(
            s,
            "],\"color\":{{\"r\":{:?},\"g\":{:?},\"b\":{:?},\"a\":{:?}}},\"colors\":[],\"indices\":[]}}",
            c[0], c[1], c[2], c[3]
        );
    };
    s.push_str("{\"deletions\":[],\"entities\":[{\"timestamp\":");
    t(&mut s, ts);
    let _ = write!(
        s,
        ",\"frame_id\":\"{FRAME}\",\"id\":\"speaker\",\"lifetime\":"
    );
    t(&mut s, lifetime_ns);
    s.push_str(",\"frame_locked\":false,\"metadata\":[{\"key\":\"recording\",\"value\":");
    s.push_str(&Value::from(f.recording_id.as_str()).to_string());
    let _ = write!(
        s,
        "}},{{\"key\":\"frame\",\"value\":\"{}\"}}],\"arrows\":[],\"cubes\":[],\"spheres\":[],\
         \"cylinders\":[],\"lines\":[",
        f.frame_index
    );
    let bones: Vec<[f32; 3]> = (1..n.min(PARENTS.len()))
        .flat_map(|i| [j(PARENTS[i]), j(i)])
        .collect();
    line(&mut s, &bones, [0.1, 0.1, 0.1, 1.0], 0.03);
    for (a, b, c) in rays(f, n) {
        s.push(',');
        line(&mut s, &[a, b], c, 0.015);
    }
    s.push_str("],\"triangles\":[],\"texts\":[],\"models\":[]}]}");
    s
}

/// The two arm rays and the head's (when the frame has eyes), with their colours.
fn rays(f: &msg::PoseFrame, n: usize) -> Vec<([f32; 3], [f32; 3], [f64; 4])> {
    let j = |i: usize| f.joints[i];
    let mut rays = Vec::new();
    for (elbow, wrist, c) in [
        (ELBOW_L, WRIST_L, [0.12, 0.47, 0.71, 1.0]),
        (ELBOW_R, WRIST_R, [1.0, 0.5, 0.05, 1.0]),
    ] {
        if wrist < n
            && let Some(end) = along(j(wrist), sub(j(wrist), j(elbow)), RAY_M)
        {
            rays.push((j(wrist), end, c));
        }
    }
    if n > EYE_R {
        let (l, r) = (j(EYE_L), j(EYE_R));
        let mid = [
            (l[0] + r[0]) / 2.0,
            (l[1] + r[1]) / 2.0,
            (l[2] + r[2]) / 2.0,
        ];
        if let Some(end) = along(mid, sub(mid, j(HEAD)), RAY_M) {
            rays.push((mid, end, [0.58, 0.4, 0.74, 1.0]));
        }
    }
    rays
}

/// A decision on the 3D panel: its top choice's box in green, the next four in fading blue,
/// each labelled with its rank, for `lifetime_ns`.
pub fn decision_update(
    d: &msg::Decision,
    scene: Option<&msg::SceneGraph>,
    ts: u64,
    lifetime_ns: u64,
) -> Value {
    let mut e = entity(
        ts,
        "decision",
        lifetime_ns,
        &[
            ("reference", d.reference_id.as_str().to_owned()),
            ("mode", msg::mode_name(d.mode).to_owned()),
        ],
    );
    let n = (d.ranked_count as usize).min(d.ranked_ids.len()).min(5);
    let mut cubes = Vec::new();
    let mut texts = Vec::new();
    if let Some(s) = scene {
        let objects = &s.objects[..(s.object_count as usize).min(s.objects.len())];
        for (rank, id) in d.ranked_ids[..n].iter().enumerate() {
            let Some(o) = objects.iter().find(|o| o.id.as_str() == id.as_str()) else {
                continue;
            };
            let c = if rank == 0 {
                colour(0.17, 0.63, 0.17, 0.8)
            } else {
                colour(0.2, 0.4, 0.9, 0.6 - 0.1 * rank as f64)
            };
            let [sx, sy, sz] = o.size;
            cubes.push(json!({
                "pose": pose_at(o.centre),
                "size": {"x": f64::from(sx) + 0.04, "y": f64::from(sz) + 0.04, "z": f64::from(sy) + 0.04},
                "color": c,
            }));
            let top = [
                o.centre[0],
                o.centre[1] + o.size[1] / 2.0 + 0.25,
                o.centre[2],
            ];
            texts.push(text(
                top,
                &format!("#{} {}", rank + 1, o.category.as_str()),
                colour(1.0, 1.0, 0.4, 1.0),
            ));
        }
    }
    e["cubes"] = Value::Array(cubes);
    e["texts"] = Value::Array(texts);
    update(vec![e])
}

/// A decision as a line of the Log panel: the reference, its mode, the top choices and their
/// fused scores. Level 2 (INFO); a decision that ranks nothing is a WARNING (3).
pub fn decision_log(d: &msg::Decision, ts: u64) -> Value {
    let n = (d.ranked_count as usize).min(d.ranked_ids.len());
    let top: Vec<String> = d.ranked_ids[..n.min(5)]
        .iter()
        .zip(&d.ranked_scores)
        .map(|(id, s)| format!("{} ({s:.2})", id.as_str()))
        .collect();
    let message = if n == 0 {
        format!(
            "{}: no decision ({})",
            d.reference_id.as_str(),
            msg::reason::text(d.reason)
        )
    } else {
        format!(
            "{} [{}, {}]: {}",
            d.reference_id.as_str(),
            d.config.as_str(),
            msg::mode_name(d.mode),
            top.join(", ")
        )
    };
    json!({
        "timestamp": time(ts),
        "level": if n == 0 { 3 } else { 2 },
        "message": message,
        "name": "fusion",
        "file": d.recording_id.as_str(),
        "line": 0,
    })
}

#[cfg(test)]
mod tests;
