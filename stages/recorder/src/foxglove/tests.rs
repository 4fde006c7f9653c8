use super::*;
use poserefer_messages::example;

/// Whether `v` is what the JSON Schema `schema` allows, for the parts of JSON Schema that
/// Foxglove's schemas use: object properties (required, none unknown), arrays of items, the
/// scalar types, and `oneOf` of constants (the enums). `Err` names the path that is wrong.
fn conforms(v: &Value, schema: &Value, path: &str) -> Result<(), String> {
    if let Some(options) = schema.get("oneOf").and_then(Value::as_array) {
        return if options.iter().any(|o| o.get("const") == Some(v)) {
            Ok(())
        } else {
            Err(format!("{path}: {v} is none of the schema's constants"))
        };
    }
    match schema.get("type").and_then(Value::as_str) {
        Some("object") => {
            let obj = v.as_object().ok_or(format!("{path}: not an object"))?;
            let props = schema
                .get("properties")
                .and_then(Value::as_object)
                .ok_or(format!("{path}: schema has no properties"))?;
            for req in schema
                .get("required")
                .and_then(Value::as_array)
                .into_iter()
                .flatten()
            {
                let k = req.as_str().unwrap_or_default();
                if !obj.contains_key(k) {
                    return Err(format!("{path}: required {k:?} missing"));
                }
            }
            for (k, x) in obj {
                let s = props
                    .get(k)
                    .ok_or(format!("{path}: {k:?} is not in the schema"))?;
                conforms(x, s, &format!("{path}.{k}"))?;
            }
            Ok(())
        }
        Some("array") => {
            let items = v.as_array().ok_or(format!("{path}: not an array"))?;
            let s = schema
                .get("items")
                .ok_or(format!("{path}: schema has no items"))?;
            for (i, x) in items.iter().enumerate() {
                conforms(x, s, &format!("{path}[{i}]"))?;
            }
            Ok(())
        }
        Some("integer") => v
            .as_u64()
            .map(|_| ())
            .or(v.as_i64().map(|_| ()))
            .ok_or(format!("{path}: {v} is not an integer")),
        Some("number") => v
            .as_f64()
            .map(|_| ())
            .ok_or(format!("{path}: {v} is not a number")),
        Some("string") => v
            .as_str()
            .map(|_| ())
            .ok_or(format!("{path}: not a string")),
        Some("boolean") => v
            .as_bool()
            .map(|_| ())
            .ok_or(format!("{path}: not a boolean")),
        other => Err(format!("{path}: schema type {other:?} not handled")),
    }
}

fn schema(text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("vendored schema: {e}"))
}

#[test]
fn every_message_is_what_foxglove_s_schema_allows() {
    let scene = example::scene_graph(3, 7);
    let frame = example::pose_frame(4);
    let mut decision = example::decision(5);
    let su = schema(SCENE_UPDATE_SCHEMA);
    let log = schema(LOG_SCHEMA);
    conforms(&scene_update(&scene, 1_500_000_000), &su, "scene").unwrap_or_else(|e| panic!("{e}"));
    conforms(&skeleton_update(&frame, 7, 100_000_000), &su, "skeleton")
        .unwrap_or_else(|e| panic!("{e}"));
    conforms(
        &decision_update(&decision, Some(&scene), 9, 0),
        &su,
        "decision",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    conforms(&decision_log(&decision, 9), &log, "log").unwrap_or_else(|e| panic!("{e}"));
    decision.mode = msg::MODE_NONE;
    decision.ranked_count = 0;
    conforms(&decision_log(&decision, 9), &log, "log").unwrap_or_else(|e| panic!("{e}"));
    // The checker itself refuses what the schema does not allow.
    let mut bad = decision_log(&decision, 9);
    bad["level"] = json!(9);
    assert!(conforms(&bad, &log, "log").is_err());
    bad = decision_log(&decision, 9);
    bad["colour"] = json!("red");
    assert!(conforms(&bad, &log, "log").is_err());
    let mut bad = scene_update(&scene, 1);
    bad["entities"][0]
        .as_object_mut()
        .map(|o| o.remove("frame_id"));
    assert!(conforms(&bad, &su, "scene").is_err());
}

#[test]
fn the_room_is_one_labelled_box_per_object_upright() {
    let scene = example::scene_graph(3, 7);
    let u = scene_update(&scene, 2_000_000_001);
    let entities = u["entities"]
        .as_array()
        .unwrap_or_else(|| panic!("no entities"));
    assert_eq!(entities.len(), 7);
    let o = &scene.objects[2];
    let e = &entities[2];
    assert_eq!(e["id"], format!("object/{}", o.id.as_str()));
    assert_eq!(e["texts"][0]["text"], o.category.as_str());
    assert_eq!(e["timestamp"], json!({"sec": 2, "nsec": 1}));
    // y-up to z-up: the object's height (y) is Foxglove's z.
    let p = &e["cubes"][0]["pose"]["position"];
    assert_eq!(p["z"].as_f64(), Some(f64::from(o.centre[1])));
    assert_eq!(p["y"].as_f64(), Some(-f64::from(o.centre[2])));
    assert_eq!(
        e["cubes"][0]["size"]["z"].as_f64(),
        Some(f64::from(o.size[1]))
    );
}

#[test]
fn the_skeleton_has_its_bones_and_three_rays() {
    let frame = example::pose_frame(4);
    let u = skeleton_update(&frame, 0, 1);
    let lines = u["entities"][0]["lines"]
        .as_array()
        .unwrap_or_else(|| panic!("no lines"));
    let n = (frame.joint_count as usize).min(22);
    assert_eq!(
        lines[0]["points"].as_array().map(Vec::len),
        Some(2 * (n - 1))
    );
    // Left arm, right arm and, with eyes (55 joints), the head.
    let want = if frame.joint_count > 24 { 4 } else { 3 };
    assert_eq!(lines.len(), want, "{}", frame.joint_count);
    // A ray starts at its wrist and runs on along the forearm.
    let w = zup(frame.joints[WRIST_L]);
    let start = &lines[1]["points"][0];
    assert_eq!(start["x"].as_f64(), Some(w[0]));
    assert_eq!(start["z"].as_f64(), Some(w[2]));
}

#[test]
fn a_decision_colours_its_top_five_and_logs_its_choice() {
    let scene = example::scene_graph(3, 12);
    let mut d = example::decision(5);
    let n = 6usize;
    d.ranked_count = n as u32;
    for i in 0..n {
        d.ranked_ids[i] = scene.objects[i].id;
        d.ranked_indices[i] = i as u32;
        d.ranked_scores[i] = 1.0 - i as f32 * 0.1;
    }
    let u = decision_update(&d, Some(&scene), 0, 0);
    let e = &u["entities"][0];
    assert_eq!(e["cubes"].as_array().map(Vec::len), Some(5));
    assert_eq!(
        e["texts"][0]["text"],
        format!("#1 {}", scene.objects[0].category.as_str())
    );
    let log = decision_log(&d, 0);
    let m = log["message"].as_str().unwrap_or_default();
    assert!(m.starts_with(d.reference_id.as_str()), "{m}");
    assert!(m.contains(scene.objects[0].id.as_str()), "{m}");
    assert!(!m.contains(scene.objects[5].id.as_str()), "{m}");
    // Without the scene, nothing to colour, but the entity still says which reference.
    let u = decision_update(&d, None, 0, 0);
    assert_eq!(u["entities"][0]["cubes"].as_array().map(Vec::len), Some(0));
}

#[test]
fn the_speaker_written_as_text_is_the_speaker_built_as_json() {
    for seed in 0..6 {
        let mut f = example::pose_frame(seed);
        if seed % 2 == 1 {
            // The 22 joints of SMPL (no eyes: no head ray).
            f.joint_count = 22;
            for j in &mut f.joints[22..] {
                *j = [0.0; 3];
            }
        }
        let text = skeleton_json(&f, 1_234_567_890_123, 5);
        let parsed: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
        assert_eq!(
            parsed,
            skeleton_update(&f, 1_234_567_890_123, 5),
            "seed {seed}"
        );
        conforms(&parsed, &schema(SCENE_UPDATE_SCHEMA), "skeleton")
            .unwrap_or_else(|e| panic!("{e}"));
    }
}
