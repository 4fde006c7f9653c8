//! pose-replay: a dataset's motion as the pipeline's pose capture.
//!
//! For each recording, in the order of their ids: the room's scene graph (latched; it names
//! the recording), every frame as a `PoseFrame` (event time = frame / fps), then an
//! end-of-recording mark with the frame count. After the last recording, a mark with the
//! recording id `*`. At `speed` 1 frames leave at the recording's own rate; at 0 as fast as the
//! readers take them (the topic is reliable: a full reader queue holds this stage back).
//!
//! With a state directory (the launcher gives one per run) it saves its position after every
//! frame, and a respawned pose-replay resumes there: its readers get nothing twice (but for
//! the one frame a kill can catch between its send and its save, which they count as a
//! repeat), and in real time it keeps the recording's original schedule: the frames that fell
//! due while it was down go at once, the rest on time, in step with speech-replay again.

use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_method::dataset::{Dataset, Motion, Recording, id_in_pass};
use poserefer_replay_args::{ReplayArgs, ReplaySettings};
use poserefer_runtime::resume::{Checkpoint, Position, Resume, Schedule, Walk};
use poserefer_runtime::stage::{Endpoints, Metrics, Out, id_text, name as stage, short};
use poserefer_runtime::{shutdown, topics};

pub const SHIPPED: &str = include_str!("../../../configs/stages/pose-replay.toml");

/// The stage's flags (`poserefer stage pose-replay --help`): the replays' own, shared with
/// speech-replay.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub replay: ReplayArgs,
}

/// Its settings: the replays' (`configs/stages/pose-replay.toml`), none of its own.
pub type Settings = ReplaySettings;

/// The scene graph of a recording: the room's candidate objects, in the room's order.
pub fn scene_graph(data: &Dataset, rec: &Recording) -> anyhow::Result<Box<msg::SceneGraph>> {
    let room = data
        .room(&rec.room_id)
        .with_context(|| format!("recording {}: no room {}", rec.recording_id, rec.room_id))?;
    let mut g = msg::zeroed_box::<msg::SceneGraph>();
    g.scene_id = id_text(&room.room_id);
    g.recording_id = id_text(&rec.recording_id);
    let mut n = 0;
    for o in room.candidates() {
        if n == msg::MAX_OBJECTS {
            anyhow::bail!(
                "room {}: more than {} candidate objects",
                room.room_id,
                msg::MAX_OBJECTS
            );
        }
        let slot = &mut g.objects[n];
        slot.id = id_text(&o.id);
        slot.category = short(&o.category);
        slot.centre = o.center.map(|v| v as f32);
        slot.size = o.size.map(|v| v.max(0.0) as f32);
        n += 1;
    }
    g.object_count = n as u32;
    Ok(g)
}

/// The replay as it runs: its topics, its position file, its figures.
/// Frame `t` of motion `m` as pose-replay sends it (`poserefer data session` writes the same):
/// its event time the frame's time in the recording, every joint, full confidence.
pub fn fill_frame(f: &mut msg::PoseFrame, m: &Motion, t: usize, recording_id: msg::IdText) {
    let joints = m.joints.min(msg::MAX_JOINTS);
    let row = &m.data[t * m.joints * 3..(t + 1) * m.joints * 3];
    f.header.event_time_ns = (t as f64 / m.fps * 1e9) as u64;
    f.frame_index = t as u64;
    f.joint_count = joints as u32;
    f.frame_rate_mhz = (m.fps * 1000.0).round().clamp(1.0, 1e6) as u32;
    f.recording_id = recording_id;
    for (j, p) in f.joints[..joints].iter_mut().enumerate() {
        *p = [row[j * 3], row[j * 3 + 1], row[j * 3 + 2]];
    }
    f.confidence = 1.0;
}

struct Replay<'a> {
    data: &'a Dataset,
    /// 0: as fast as the readers take the frames.
    speed: f64,
    scene: Out<msg::SceneGraph>,
    frames: Out<msg::PoseFrame>,
    end: Out<msg::EndOfRecording>,
    checkpoint: Checkpoint,
    metrics: Metrics,
}

impl Replay<'_> {
    /// A recording without motion (a text-only pipeline's): its scene graph, which the text
    /// pathway scores with, and its end mark, with no frames.
    fn without_motion(&mut self, k: usize, pass: usize, rec: &Recording) -> anyhow::Result<bool> {
        let recording_id = id_text(&id_in_pass(&rec.recording_id, pass));
        let mut g = scene_graph(self.data, rec)?;
        g.recording_id = recording_id;
        self.scene.send(&g)?;
        self.end_recording(k, recording_id, 0, 0)?;
        self.metrics.tick();
        Ok(true)
    }

    /// Recording `k`'s end mark (`frames` sent, the last at `end_ns`), and its position saved.
    fn end_recording(
        &mut self,
        k: usize,
        recording_id: msg::IdText,
        frames: u64,
        end_ns: u64,
    ) -> anyhow::Result<()> {
        let next = self.frames.next_sequence();
        self.end.send_with(|e| {
            e.header.event_time_ns = end_ns;
            e.recording_id = recording_id;
            e.frame_count = frames;
            e.next_sequence = next;
        })?;
        self.checkpoint.save_recording_done(k)?;
        Ok(())
    }

    /// Sends recording `rec` (the `k`-th of the replay order) from frame `first` on: its
    /// scene graph, its frames, its end mark, saving the position after each. Whether it got
    /// to the end (false: asked to stop).
    fn recording(
        &mut self,
        k: usize,
        pass: usize,
        rec: &Recording,
        first: usize,
        origin: Option<Instant>,
    ) -> anyhow::Result<bool> {
        let Some(m) = rec.motion.as_ref() else {
            return self.without_motion(k, pass, rec);
        };
        let recording_id = id_text(&id_in_pass(&rec.recording_id, pass));
        let mut g = scene_graph(self.data, rec)?;
        g.recording_id = recording_id;
        self.scene.send(&g)?;
        // Frame 0 was due at `origin` (a resumed recording: its predecessor's schedule), else
        // frame `first` is due now.
        let schedule = Schedule::start(
            k,
            origin,
            first as f64 / m.fps,
            self.speed,
            &mut self.checkpoint,
        );
        for t in first..m.frames {
            if !schedule.wait_for(t as f64 / m.fps, &mut self.metrics) {
                return Ok(false);
            }
            let started = Instant::now();
            self.frames
                .send_with(|f| fill_frame(f, m, t, recording_id))?;
            self.checkpoint.save(Position {
                recording: k as u64,
                item: t as u64 + 1,
            })?;
            self.metrics.messages_out += 1;
            self.metrics.record(started.elapsed());
            self.metrics.tick();
        }
        let frames_sent = m.frames as u64;
        let end_ns = (m.frames as f64 / m.fps * 1e9) as u64;
        self.end_recording(k, recording_id, frames_sent, end_ns)?;
        Ok(true)
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let a = &args.replay;
    let Some(s) = a.settings(stage::POSE_REPLAY, SHIPPED, a.flags())? else {
        return Ok(());
    };
    let data = Dataset::load(&s.data)
        .with_context(|| format!("reading the dataset at {}", s.data.display()))?;
    let order: Vec<&Recording> = data
        .replay_order_with(&s.start_recording, s.recordings, s.motion)?
        .into_iter()
        .map(|i| &data.recordings[i])
        .collect();
    let ends = Endpoints::open(stage::POSE_REPLAY, &a.common.bus)?;
    let scene = ends.publisher(topics::SCENE)?;
    let frames = ends.publisher(topics::POSE_FRAMES)?;
    let end = ends.publisher(topics::POSE_END)?;
    // (the settings are checked: finite, not negative)
    ends.wait_for_readers(
        &["pose-frames", "pose-end", "scene"],
        Duration::from_secs_f64(s.wait_for_readers_s),
    );
    let mut metrics = Metrics::new(stage::POSE_REPLAY, &ends);
    let walk = Walk {
        n: order.len(),
        passes: s.passes,
    };
    let mut resume = Resume::open(&s.state_dir, stage::POSE_REPLAY)?;
    // A batch run restarts whole after a fault: back to the first recording not decided whole.
    resume.rewind_for_batch(&s.state_dir, s.speed, walk, |i, pass| {
        order
            .get(i)
            .map_or_else(String::new, |r| id_in_pass(&r.recording_id, pass))
    })?;
    let Resume {
        checkpoint,
        from,
        origin,
    } = resume;
    if from != Position::START {
        tracing::info!(
            recording = from.recording,
            frame = from.item,
            on_schedule = origin.is_some(),
            "resuming where the previous pose-replay stopped"
        );
        metrics.event(&format!(
            "resumed at recording {} frame {}",
            from.recording, from.item
        ));
    }
    tracing::info!(
        recordings = order.len(),
        speed = s.speed,
        "replaying motion"
    );
    let mut r = Replay {
        data: &data,
        speed: s.speed,
        scene,
        frames,
        end,
        checkpoint,
        metrics,
    };
    let end = walk.end();
    let mut finished = true;
    for step in walk.from(from) {
        let Some(rec) = order.get(step.index) else {
            break;
        };
        let origin = origin.filter(|_| step.resumed);
        if !r.recording(step.k, step.pass, rec, step.first, origin)? {
            finished = false;
            break;
        }
    }
    if finished && !shutdown::requested() {
        let next = r.frames.next_sequence();
        r.end.send_with(|e| {
            e.recording_id = id_text(topics::END_OF_STREAM);
            e.next_sequence = next;
        })?;
        r.checkpoint.save(Position {
            recording: end as u64,
            item: 0,
        })?;
        tracing::info!("every recording sent");
    }
    r.metrics.linger_then_finish(s.linger);
    Ok(())
}
