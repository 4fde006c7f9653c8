//! `poserefer data session DIR --recording ID`: one recording of a dataset as the live sources
//! of a lab would send it, one JSON object a line, so that a Python source
//! (`examples/live_source.py`) can stand in for a mocap bridge and a streaming recogniser with
//! exactly what the replays send (and `eval` scores):
//!
//! - `{"scene": SceneGraph}` first (the room's candidates, in the project's frame);
//! - `{"frame": PoseFrame}` for every frame, in order;
//! - `{"cue": ReferenceCue, "truth": GroundTruth}` for every reference the validity filter
//!   keeps, in the order of their phrases' ends.
//!
//! Each message is its JSON view (`messages::json`), built by the replays' own functions
//! (`pose_replay::scene_graph` and `fill_frame`, `speech_replay::fill_cue`). Event times are the recording's
//! (seconds from its start); a live source puts its own clock's there.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use poserefer_method::dataset::{Dataset, MotionNeed, Selection};
use poserefer_runtime::messages as msg;
use poserefer_runtime::messages::json::ToJson;
use poserefer_runtime::stage::id_text;
use serde_json::json;

#[derive(Debug, clap::Args)]
pub struct SessionArgs {
    /// The dataset directory (with its metadata.json).
    pub dir: PathBuf,
    /// The recording to write (a recording id of the dataset).
    #[arg(long)]
    pub recording: String,
    /// Where to write the JSON lines (default: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: &SessionArgs) -> anyhow::Result<()> {
    let data = Dataset::load(&args.dir)
        .with_context(|| format!("reading the dataset at {}", args.dir.display()))?;
    let rec = data.recording(&args.recording).with_context(|| {
        format!(
            "{}: no recording {:?} (its recordings are named like {:?})",
            args.dir.display(),
            args.recording,
            data.recordings
                .first()
                .map_or("", |r| r.recording_id.as_str())
        )
    })?;
    let motion = rec.motion.as_ref().with_context(|| {
        format!(
            "recording {}: no motion file, so no live session to stream",
            rec.recording_id
        )
    })?;
    let filtered = data.filter_for(MotionNeed::Required);
    let selection = Selection {
        start_recording: rec.recording_id.clone(),
        recordings: 1,
        motion: MotionNeed::Required,
        ..Selection::default()
    };
    let plan = data.replay_plan(&filtered.references, &selection)?;
    let mut out: Box<dyn Write> = match &args.out {
        Some(p) => Box::new(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => Box::new(std::io::BufWriter::new(std::io::stdout().lock())),
    };
    let recording_id = id_text(&rec.recording_id);
    let scene = poserefer_pose_replay::scene_graph(&data, rec)?;
    writeln!(out, "{}", json!({ "scene": scene.to_json() }))?;
    let mut f = msg::zeroed_box::<msg::PoseFrame>();
    for t in 0..motion.frames {
        poserefer_pose_replay::fill_frame(&mut f, motion, t, recording_id);
        writeln!(out, "{}", json!({ "frame": f.to_json() }))?;
    }
    let mut truth = msg::zeroed_box::<msg::GroundTruth>();
    for (_, refs) in &plan {
        for r in refs {
            let record = &data.records[r.record];
            let event_ns = (record.timing.phrase_end.max(0.0) * 1e9) as u64;
            let reference_id = id_text(&record.reference_id);
            let mut cue = msg::zeroed_box::<msg::ReferenceCue>();
            poserefer_speech_replay::fill_cue(
                &mut cue,
                &data,
                r,
                event_ns,
                reference_id,
                recording_id,
            );
            truth.header.event_time_ns = event_ns;
            truth.reference_id = reference_id;
            truth.recording_id = recording_id;
            truth.target_object_id = id_text(&data.rooms[r.room].objects[r.target].id);
            writeln!(
                out,
                "{}",
                json!({ "cue": cue.to_json(), "truth": truth.to_json() })
            )?;
        }
    }
    out.flush()?;
    Ok(())
}
