//! `bench.md`: the tables a person reads, made from `bench.json` and nothing else, so the
//! report and the figures it shows cannot disagree (`poserefer bench --markdown-of
//! bench.json` makes it again from a published file; the tests compare the two).

use std::fmt::Write as _;

use serde_json::Value;

/// A section of `bench.json` was missing a field the report shows, or had it of another type.
#[derive(Debug, thiserror::Error)]
#[error("bench.json: {at}: {what}")]
pub struct ReportError {
    at: String,
    what: &'static str,
}

fn field<'a>(v: &'a Value, at: &str, key: &str) -> Result<&'a Value, ReportError> {
    v.get(key).ok_or_else(|| ReportError {
        at: format!("{at}.{key}"),
        what: "missing",
    })
}

fn num(v: &Value, at: &str, key: &str) -> Result<f64, ReportError> {
    field(v, at, key)?.as_f64().ok_or_else(|| ReportError {
        at: format!("{at}.{key}"),
        what: "not a number",
    })
}

fn text<'a>(v: &'a Value, at: &str, key: &str) -> Result<&'a str, ReportError> {
    field(v, at, key)?.as_str().ok_or_else(|| ReportError {
        at: format!("{at}.{key}"),
        what: "not a string",
    })
}

fn rows<'a>(v: &'a Value, at: &str, key: &str) -> Result<&'a [Value], ReportError> {
    field(v, at, key)?
        .as_array()
        .map(Vec::as_slice)
        .ok_or_else(|| ReportError {
            at: format!("{at}.{key}"),
            what: "not a list",
        })
}

/// A row's label: the transport, and its configuration where it has one.
fn label(row: &Value) -> String {
    let t = row.get("transport").and_then(Value::as_str).unwrap_or("?");
    match row.get("config").and_then(Value::as_str) {
        Some(c) => format!("{t} ({c})"),
        None => t.to_string(),
    }
}

/// Thousands separated by commas, for counts and rates.
fn grouped(x: f64) -> String {
    let s = format!("{:.0}", x.max(0.0));
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// The report of one `bench.json`: a table per section it holds.
pub fn markdown(doc: &Value) -> Result<String, ReportError> {
    let mut md = String::from("# Benchmark report\n");
    if doc.get("transport").is_some() {
        let placement = text(doc, "$", "placement")?;
        // Writing to a String cannot fail.
        let _ = writeln!(md, "\nProcesses: {placement}.");
        transport(doc, &mut md)?;
    }
    if let Some(paced) = doc.get("paced") {
        paced_section(paced, &mut md)?;
    }
    if let Some(st) = doc.get("stages") {
        stages_section(doc, st, &mut md)?;
    }
    if let Some(p) = doc.get("pipeline") {
        pipeline_section(p, &mut md)?;
    }
    if let Some(o) = doc.get("observers") {
        observers_section(o, &mut md)?;
    }
    // Named, not embedded: the report is also published inside other documents, where a
    // relative image would not resolve.
    let plots = crate::plots::planned(doc);
    if !plots.is_empty() {
        md.push_str(
            "\n## Plots\n\nBeside this report (SVG, drawn from the same `bench.json`):\n\n",
        );
        for (file, what) in plots {
            let _ = writeln!(md, "- `{file}`: {what}");
        }
    }
    Ok(md)
}

/// The order stages are reported in: the data's path through the pipeline.
pub const STAGE_ORDER: [&str; 5] = [
    "pose-replay",
    "speech-replay",
    "affordance",
    "text-encoder",
    "fusion",
];

fn stages_section(doc: &Value, st: &Value, md: &mut String) -> Result<(), ReportError> {
    let inputs = field(doc, "$", "stages_inputs")?;
    let _ = writeln!(
        md,
        "\n## Each stage alone\n\n\
         On recorded inputs ({} references of {} recordings of `{}`), no other stage running. \
         Per second: items back to back (the replays: messages over their own wall time).\n\n\
         | stage | items | p50 | p99 | max | per second | what is timed |\n\
         |---|---:|---:|---:|---:|---:|---|",
        grouped(num(inputs, "stages_inputs", "references")?),
        num(inputs, "stages_inputs", "recordings")?,
        text(inputs, "stages_inputs", "data")?,
    );
    let mut row = |name: &str, r: &Value, at: &str| -> Result<(), ReportError> {
        let _ = writeln!(
            md,
            "| {name} | {} | {:.1} us | {:.1} us | {:.0} us | {} | {} |",
            grouped(num(r, at, "items")?),
            num(r, at, "p50_us")?,
            num(r, at, "p99_us")?,
            num(r, at, "max_us")?,
            grouped(num(r, at, "per_s")?),
            text(r, at, "what")?,
        );
        Ok(())
    };
    for name in STAGE_ORDER {
        let at = format!("stages.{name}");
        let r = field(st, "stages", name)?;
        row(name, r, &at)?;
        if let Some(u) = r.get("uncached") {
            row(&format!("{name} (uncached)"), u, &format!("{at}.uncached"))?;
        }
    }
    Ok(())
}

fn transport(doc: &Value, md: &mut String) -> Result<(), ReportError> {
    let trips = num(doc, "$", "round_trips_per_size")?;
    let stream = num(doc, "$", "stream_messages")?;
    let _ = writeln!(
        md,
        "\n## Transport\n\nOne-way latency (half a round trip; {} round trips per size) and a \
         stream of {} messages.\n\n\
         | transport | payload | p50 one-way | p99 one-way | stream msg/s |\n\
         |---|---:|---:|---:|---:|",
        grouped(trips),
        grouped(stream)
    );
    for (i, r) in rows(doc, "$", "transport")?.iter().enumerate() {
        let at = format!("transport[{i}]");
        let _ = writeln!(
            md,
            "| {} | {} B | {:.1} us | {:.1} us | {} |",
            label(r),
            num(r, &at, "payload_bytes")?,
            num(r, &at, "p50_us")?,
            num(r, &at, "p99_us")?,
            grouped(num(r, &at, "msgs_per_s")?)
        );
    }
    if let Some(ratios) = doc.get("zenoh_vs_tcp").and_then(Value::as_array) {
        let _ = writeln!(
            md,
            "\nZenoh's p50 over raw TCP's, measured side by side:\n\n\
             | payload | lowlatency (shipped) | lowlatency + callback | default |\n\
             |---:|---:|---:|---:|"
        );
        let show = |v: Option<&Value>| {
            v.and_then(Value::as_f64)
                .map_or("not carried".to_string(), |x| format!("{x:.2}x"))
        };
        for (i, r) in ratios.iter().enumerate() {
            let _ = writeln!(
                md,
                "| {} B | {} | {} | {} |",
                num(r, &format!("zenoh_vs_tcp[{i}]"), "payload_bytes")?,
                show(r.get("lowlatency")),
                show(r.get("lowlatency_callback")),
                show(r.get("default")),
            );
        }
    }
    Ok(())
}

fn paced_section(p: &Value, md: &mut String) -> Result<(), ReportError> {
    let what = text(p, "paced", "what")?;
    let mut what = what.chars();
    let first = what.next().map(|c| c.to_uppercase().to_string());
    let _ = writeln!(
        md,
        "\n## Paced hops\n\n{}{}.",
        first.unwrap_or_default(),
        what.as_str()
    );
    if let Some(t) = p.get("targets") {
        let _ = writeln!(
            md,
            "Target for iceoryx2: p50 at most {} us, p99 at most {} us.",
            num(t, "paced.targets", "iceoryx2_p50_us")?,
            num(t, "paced.targets", "iceoryx2_p99_us")?
        );
    }
    let _ = writeln!(
        md,
        "\n| transport | the receiver, while it waits | messages | p50 | p99 | max | receiver CPU |\n\
         |---|---|---:|---:|---:|---:|---:|"
    );
    for (i, r) in rows(p, "paced", "rows")?.iter().enumerate() {
        let at = format!("paced.rows[{i}]");
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.1} us | {:.1} us | {:.0} us | {:.1}% |",
            label(r),
            text(r, &at, "receiver_waits")?,
            grouped(num(r, &at, "messages")?),
            num(r, &at, "p50_us")?,
            num(r, &at, "p99_us")?,
            num(r, &at, "max_us")?,
            num(r, &at, "receiver_cpu_fraction")? * 100.0
        );
    }
    Ok(())
}

fn pipeline_section(p: &Value, md: &mut String) -> Result<(), ReportError> {
    let fast = field(p, "pipeline", "speed0")?;
    let live = field(p, "pipeline", "speed1")?;
    let at0 = "pipeline.speed0";
    let at1 = "pipeline.speed1";
    let _ = writeln!(
        md,
        "\n## The pipeline as processes\n\n\
         `{}` on `{}`, every stage a process of its own.\n\n\
         | run | recordings | decisions | wall | real time | decisions/s |\n\
         |---|---:|---:|---:|---:|---:|\n\
         | `--speed 0` | {} | {} | {:.1} s | {:.0}x ({:.0} s recorded) | {} |",
        text(p, "pipeline", "config")?,
        text(p, "pipeline", "data")?,
        num(fast, at0, "recordings")?,
        grouped(num(fast, at0, "decisions")?),
        num(fast, at0, "wall_s")?,
        num(fast, at0, "times_real_time")?,
        num(fast, at0, "recorded_s")?,
        grouped(num(fast, at0, "decisions_per_s")?),
    );
    if let Some(stages) = fast.get("stages").and_then(Value::as_object)
        && !stages.is_empty()
    {
        let _ = writeln!(
            md,
            "\nWhere the time goes at `--speed 0`: each stage's own figures (work per item, \
             items out per second, the share of its wall time it was busy).\n\n\
             | stage | items | p50 per item | p99 per item | out/s | busy |\n\
             |---|---:|---:|---:|---:|---:|"
        );
        // In the data's path; a stage that timed no work (the scorer) has nothing to show.
        let timed = STAGE_ORDER
            .iter()
            .filter_map(|&name| Some((name, stages.get(name)?)))
            .filter(|(_, st)| st.get("work_items").and_then(Value::as_f64) > Some(0.0));
        for (name, st) in timed {
            let at = format!("pipeline.speed0.stages.{name}");
            let _ = writeln!(
                md,
                "| {name} | {} | {:.1} us | {:.1} us | {} | {:.0}% |",
                grouped(num(st, &at, "work_items")?),
                num(st, &at, "latency_p50_us")?,
                num(st, &at, "latency_p99_us")?,
                grouped(num(st, &at, "out_per_s")?),
                num(st, &at, "busy_fraction")? * 100.0
            );
        }
    }
    let _ = writeln!(
        md,
        "\nIn real time (`--speed 1`, {} recording watched for {:.0} s per run): decision \
         latency after the last frame each reference needs. Under load: a busy loop on one CPU \
         that the bench starts itself.\n\n\
         | run | decisions | p50 | p99 | max | p99 target |\n\
         |---|---:|---:|---:|---:|---:|",
        num(live, at1, "recordings")?,
        num(live, at1, "window_s")?,
    );
    let targets = field(p, "pipeline", "targets_ms")?;
    let mut row = |run: &Value, at: &str, target: f64| -> Result<(), ReportError> {
        let _ = writeln!(
            md,
            "| {} | {} | {:.2} ms | {:.2} ms | {:.2} ms | {:.0} ms |",
            text(run, at, "placement")?,
            num(run, at, "decisions")?,
            num(run, at, "p50_ms")?,
            num(run, at, "p99_ms")?,
            num(run, at, "max_ms")?,
            target
        );
        Ok(())
    };
    row(live, at1, num(targets, "pipeline.targets_ms", "p99_quiet")?)?;
    let loaded = field(p, "pipeline", "speed1_under_load")?;
    let under = num(targets, "pipeline.targets_ms", "p99_under_load")?;
    for key in ["placed", "unplaced"] {
        if let Some(run) = loaded.get(key) {
            row(run, &format!("pipeline.speed1_under_load.{key}"), under)?;
        }
    }
    if let Some(why) = loaded.get("not_measured").and_then(Value::as_str) {
        let _ = writeln!(md, "\nUnder load: not measured: {why}.");
    }
    Ok(())
}

/// What the recorder and the live view cost: every run, then each variant against the plain
/// pipeline of its round.
fn observers_section(o: &Value, md: &mut String) -> Result<(), ReportError> {
    let _ = writeln!(
        md,
        "\n## The recorder and the live view\n\n\
         Each variant in turn, {} round(s) in alternating order: one recording in real time for \
         {} s (decision latency after the last frame each reference needs, as above) and the \
         first {} recordings at `--speed 0` (wall time, start-up included). A live view has a \
         viewer attached that reads every channel.\n\n\
         | round | variant | speed 1 decisions | p50 | p99 | speed 0 wall | viewer messages | file |\n\
         |---:|---|---:|---:|---:|---:|---:|---:|",
        num(o, "observers", "rounds")?,
        num(o, "observers", "window_s")?,
        num(o, "observers", "recordings_at_speed0")?,
    );
    for (i, r) in rows(o, "observers", "runs")?.iter().enumerate() {
        let at = format!("observers.runs[{i}]");
        let s1 = field(r, &at, "speed1")?;
        let s0 = field(r, &at, "speed0")?;
        let viewer = r["speed1_viewer_messages"]
            .as_u64()
            .map_or("-".into(), |n| n.to_string());
        let file = s0["file_bytes"]
            .as_f64()
            .map_or("-".into(), |b| format!("{:.1} MB", b / 1e6));
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.2} ms | {:.2} ms | {:.2} s | {viewer} | {file} |",
            num(r, &at, "round")?,
            text(r, &at, "variant")?,
            num(s1, &at, "decisions")?,
            num(s1, &at, "p50_ms")?,
            num(s1, &at, "p99_ms")?,
            num(s0, &at, "wall_s")?,
        );
    }
    let _ = writeln!(
        md,
        "\nAgainst the plain pipeline of the same round (mean of the rounds' ratios):\n\n\
         | variant | p50 | p99 | speed 0 wall |\n|---|---:|---:|---:|"
    );
    let against = field(o, "observers", "against_none")?;
    for name in ["live", "recorder", "recorder+live"] {
        let v = field(against, "observers.against_none", name)?;
        let x = |k: &str| v[k].as_f64().map_or("-".into(), |r| format!("{r:.2}x"));
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {} |",
            x("p50_ratio"),
            x("p99_ratio"),
            x("speed0_wall_ratio")
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc() -> Value {
        serde_json::json!({
            "placement": "driver on core 0, echo on core 1",
            "round_trips_per_size": 2000,
            "stream_messages": 5000,
            "transport": [
                {"transport": "iceoryx2", "payload_bytes": 1024, "p50_us": 1.1, "p99_us": 3.33,
                 "msgs_per_s": 1000565.2, "samples": 2000},
                {"transport": "zenoh", "config": "lowlatency", "payload_bytes": 1024,
                 "p50_us": 48.0, "p99_us": 104.3, "msgs_per_s": 190821.0, "samples": 2000}
            ],
            "zenoh_vs_tcp": [{"payload_bytes": 1024, "lowlatency": 1.34,
                              "lowlatency_callback": null, "default": 1.4}],
            "paced": {"what": "one message every 2 ms",
                      "targets": {"iceoryx2_p50_us": 10.0, "iceoryx2_p99_us": 50.0},
                      "rows": [{"transport": "iceoryx2", "config": "spinning receiver",
                                "receiver_waits": "spins", "payload_bytes": 1024,
                                "period_us": 2000, "messages": 10000, "p50_us": 1.17,
                                "p99_us": 4.535, "max_us": 3989.5,
                                "receiver_cpu_fraction": 0.9996}]},
            "stages_inputs": {"data": "data/standin", "recordings": 4, "references": 201},
            "stages": {
                "pose-replay": {"p50_us": 1.0, "p99_us": 1.0, "max_us": 40.0, "per_s": 1361961.7,
                                "items": 36357, "what": "per frame"},
                "speech-replay": {"p50_us": 4.0, "p99_us": 20.0, "max_us": 50.0, "per_s": 158359.2,
                                  "items": 201, "what": "per cue"},
                "affordance": {"p50_us": 328.4, "p99_us": 554.5, "max_us": 900.0, "per_s": 2976.2,
                               "items": 201, "what": "per reference"},
                "text-encoder": {"p50_us": 24.1, "p99_us": 233.5, "max_us": 300.0, "per_s": 33182.5,
                                 "items": 201, "what": "cached",
                                 "uncached": {"p50_us": 4599.8, "p99_us": 6000.0, "max_us": 7000.0,
                                              "per_s": 210.0, "items": 201, "what": "uncached"}},
                "fusion": {"p50_us": 17.0, "p99_us": 47.0, "max_us": 60.0, "per_s": 53011.2,
                           "items": 201, "what": "per decision"}
            },
            "pipeline": {"data": "data/standin", "config": "PT_minilm",
                         "speed0": {"recordings": 80, "recorded_s": 23000.0, "wall_s": 9.8,
                                    "decisions": 3354, "times_real_time": 2346.9,
                                    "decisions_per_s": 342.2,
                                    "stages": {"fusion": {"work_items": 3354,
                                        "latency_p50_us": 12.5, "latency_p99_us": 80.0,
                                        "out_per_s": 340.0, "busy_fraction": 0.25,
                                        "wall_s": 9.9}}},
                         "speed1": {"recordings": 1, "window_s": 30.0, "decisions": 4,
                                    "p50_ms": 1.25, "p99_ms": 2.5, "max_ms": 2.5,
                                    "placement": "as launched, no competing load"},
                         "speed1_under_load": {"placed": {"recordings": 1, "window_s": 30.0,
                                    "decisions": 5, "p50_ms": 1.5, "p99_ms": 3.25, "max_ms": 3.25,
                                    "placement": "a busy loop on CPU 0; every stage and observe placed on CPU 1"}},
                         "targets_ms": {"p99_quiet": 5.0, "p99_under_load": 20.0}},
            "observers": {"rounds": 1, "window_s": 15.0, "recordings_at_speed0": 2,
                          "runs": [
                              {"round": 0, "variant": "none",
                               "speed0": {"wall_s": 1.48, "file_bytes": null},
                               "speed1": {"decisions": 2, "p50_ms": 0.76, "p99_ms": 0.9},
                               "speed1_viewer_messages": null},
                              {"round": 0, "variant": "recorder+live",
                               "speed0": {"wall_s": 2.69, "file_bytes": 24600000.0},
                               "speed1": {"decisions": 2, "p50_ms": 1.07, "p99_ms": 1.2},
                               "speed1_viewer_messages": 150}],
                          "against_none": {
                              "live": {"p50_ratio": null, "p99_ratio": null, "speed0_wall_ratio": null},
                              "recorder": {"p50_ratio": null, "p99_ratio": null, "speed0_wall_ratio": null},
                              "recorder+live": {"p50_ratio": 1.408, "p99_ratio": 1.333,
                                                "speed0_wall_ratio": 1.818}}}
        })
    }

    #[test]
    fn every_row_of_every_section_is_in_the_report() {
        let md = markdown(&doc()).unwrap();
        assert!(
            md.contains("| iceoryx2 | 1024 B | 1.1 us | 3.3 us | 1,000,565 |"),
            "{md}"
        );
        assert!(
            md.contains("| zenoh (lowlatency) | 1024 B | 48.0 us |"),
            "{md}"
        );
        assert!(
            md.contains("| 1024 B | 1.34x | not carried | 1.40x |"),
            "{md}"
        );
        assert!(
            md.contains(
                "| iceoryx2 (spinning receiver) | spins | 10,000 | 1.2 us | 4.5 us | 3990 us | 100.0% |"
            ),
            "{md}"
        );
        assert!(
            md.contains("| `--speed 0` | 80 | 3,354 | 9.8 s | 2347x (23000 s recorded) | 342 |"),
            "{md}"
        );
        assert!(
            md.contains(
                "| as launched, no competing load | 4 | 1.25 ms | 2.50 ms | 2.50 ms | 5 ms |"
            ),
            "{md}"
        );
        assert!(
            md.contains("| a busy loop on CPU 0; every stage and observe placed on CPU 1 | 5 | 1.50 ms | 3.25 ms | 3.25 ms | 20 ms |"),
            "{md}"
        );
        assert!(
            md.contains("| fusion | 3,354 | 12.5 us | 80.0 us | 340 | 25% |"),
            "{md}"
        );
        assert!(
            md.contains(
                "| pose-replay | 36,357 | 1.0 us | 1.0 us | 40 us | 1,361,962 | per frame |"
            ),
            "{md}"
        );
        assert!(
            md.contains("| text-encoder (uncached) | 201 | 4599.8 us | 6000.0 us | 7000 us | 210 | uncached |"),
            "{md}"
        );
        assert!(md.contains("201 references of 4 recordings"), "{md}");
        assert!(
            md.contains("| 0 | recorder+live | 2 | 1.07 ms | 1.20 ms | 2.69 s | 150 | 24.6 MB |"),
            "{md}"
        );
        assert!(
            md.contains("| 0 | none | 2 | 0.76 ms | 0.90 ms | 1.48 s | - | - |"),
            "{md}"
        );
        assert!(
            md.contains("| recorder+live | 1.41x | 1.33x | 1.82x |"),
            "{md}"
        );
        assert!(md.contains("| live | - | - | - |"), "{md}");
    }

    #[test]
    fn a_missing_figure_is_named_with_where_it_was() {
        let mut d = doc();
        d["paced"]["rows"][0]
            .as_object_mut()
            .unwrap()
            .remove("p99_us");
        let e = markdown(&d).unwrap_err().to_string();
        assert_eq!(e, "bench.json: paced.rows[0].p99_us: missing");
    }
}
