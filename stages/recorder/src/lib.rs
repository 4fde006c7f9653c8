//! recorder: every topic of a running pipeline into an MCAP file (rosbag2's format, which
//! Foxglove opens), and the live view (issue 17).
//!
//! It is a stage like the others, placed in a launch file (`name = "recorder"`) or added by
//! `poserefer launch --record FILE`; it reads every edge of the graph ([`GRAPH`]) wherever its
//! writer runs (iceoryx2 here, Zenoh from another host), plus health and metrics.
//!
//! - **Wire channels**, one per topic (`pose-frames`, `cues`, ... as the pipeline names
//!   them): the message's own bytes, message encoding [`file::WIRE_ENCODING`], the schema the
//!   type's layout ([`layout::Layout`]). `poserefer replay` feeds them back in.
//! - **Foxglove channels** ([`foxglove::CHANNELS`]): the room, the speaker (every
//!   `skeleton_every`-th frame) and each decision in Foxglove's well-known JSON schemas, so its
//!   3D and Log panels open the file as it is. The live view sends the same messages.
//!
//! Like a rosbag recorder it loses nothing it was sent: its topics are reliable, so a slow
//! recorder holds the pipeline back rather than drop (the cost is measured in
//! `docs/PERFORMANCE.md`). Chunks end every `flush_ms`, so a killed recorder loses at most the
//! last one; respawned, it starts a new file beside the old (`run.1.mcap`), which begins with
//! the recent past its inputs' histories hold.
//!
//! [`GRAPH`]: poserefer_runtime::stage::GRAPH

pub mod file;
pub mod foxglove;
pub mod layout;
pub mod live;
pub mod read;
pub mod viewer;

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_runtime::inbox::{Inbox, Queue};
use poserefer_runtime::settings::Flags;
use poserefer_runtime::stage::{CommonArgs, Endpoints, Metrics, name as stage};
use poserefer_runtime::{Message, Topic, shutdown, topics};

use crate::file::McapFile;
use crate::layout::Layout;
use crate::live::{LiveView, View};

pub const SHIPPED: &str = include_str!("../../../configs/stages/recorder.toml");

/// The stage's flags (`poserefer stage recorder --help`).
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The MCAP file to write (a respawned recorder writes `NAME.1.mcap` beside it).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Serve the live view (Foxglove WebSocket) on HOST:PORT.
    #[arg(long)]
    pub live: Option<String>,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub out: String,
    pub live: String,
    pub chunk_bytes: u64,
    pub flush_ms: f64,
    pub foxglove: bool,
    pub skeleton_every: u64,
    pub drain_ms: f64,
    pub wait_for_viewer_s: f64,
}

impl Settings {
    fn check(&self) -> anyhow::Result<()> {
        if self.out.is_empty() && self.live.is_empty() {
            anyhow::bail!(
                "recorder: neither `out` (a file) nor `live` (an address): nothing to do"
            );
        }
        if !(self.flush_ms.is_finite() && self.flush_ms > 0.0) {
            anyhow::bail!(
                "recorder: flush_ms = {}: must be a positive number",
                self.flush_ms
            );
        }
        if !(self.drain_ms.is_finite() && self.drain_ms >= 0.0) {
            anyhow::bail!("recorder: drain_ms = {}: must be 0 or more", self.drain_ms);
        }
        if !(self.wait_for_viewer_s.is_finite() && self.wait_for_viewer_s >= 0.0) {
            anyhow::bail!(
                "recorder: wait_for_viewer_s = {}: must be 0 or more",
                self.wait_for_viewer_s
            );
        }
        if self.skeleton_every == 0 {
            anyhow::bail!("recorder: skeleton_every = 0: must be 1 or more");
        }
        Ok(())
    }
}

/// Where what is read goes: the file and the live view, with the Foxglove renditions.
struct Sinks {
    file: Option<McapFile>,
    live: Option<LiveView>,
    foxglove: bool,
    /// The Foxglove channels' ids in the file, in [`foxglove::CHANNELS`] order.
    fox_ids: Vec<u16>,
    skeleton_every: u64,
    /// The last scene of each recording (a decision is drawn in its room).
    scenes: HashMap<String, Box<msg::SceneGraph>>,
}

impl Sinks {
    /// Whether a Foxglove rendition has anywhere to go: the file (unless `foxglove = false`)
    /// or a viewer of the live view, which gets it either way.
    fn wants_foxglove(&self) -> bool {
        (self.foxglove && self.file.is_some())
            || self.live.as_ref().is_some_and(|l| l.clients() > 0)
    }

    fn foxglove(&mut self, view: View, json: &serde_json::Value, ts: u64) -> anyhow::Result<()> {
        self.foxglove_text(view, json.to_string().as_bytes(), ts)
    }

    fn foxglove_text(&mut self, view: View, bytes: &[u8], ts: u64) -> anyhow::Result<()> {
        if let (Some(f), Some(&id)) = (&mut self.file, self.fox_ids.get(view as usize))
            && self.foxglove
        {
            f.write(id, ts, ts, bytes)?;
        }
        if let Some(l) = &mut self.live {
            l.send(view, bytes, ts);
        }
        Ok(())
    }
}

/// A wire type the recorder records, and draws if Foxglove has a picture of it.
trait Recordable: Message + Layout {
    fn draw(&self, _sinks: &mut Sinks, _ts: u64) -> anyhow::Result<()> {
        Ok(())
    }
}

impl Recordable for msg::SceneGraph {
    fn draw(&self, sinks: &mut Sinks, ts: u64) -> anyhow::Result<()> {
        sinks
            .scenes
            .insert(self.recording_id.as_str().to_owned(), Box::new(*self));
        if sinks.foxglove || sinks.live.is_some() {
            sinks.foxglove(View::Scene, &foxglove::scene_update(self, ts), ts)?;
        }
        Ok(())
    }
}

impl Recordable for msg::PoseFrame {
    fn draw(&self, sinks: &mut Sinks, ts: u64) -> anyhow::Result<()> {
        if self.frame_index.is_multiple_of(sinks.skeleton_every) && sinks.wants_foxglove() {
            let json = foxglove::skeleton_json(self, ts, 0);
            sinks.foxglove_text(View::Skeleton, json.as_bytes(), ts)?;
        }
        Ok(())
    }
}

impl Recordable for msg::Decision {
    fn draw(&self, sinks: &mut Sinks, ts: u64) -> anyhow::Result<()> {
        if !sinks.wants_foxglove() {
            return Ok(());
        }
        let scene = sinks.scenes.get(self.recording_id.as_str()).map(|b| &**b);
        let update = foxglove::decision_update(self, scene, ts, 0);
        sinks.foxglove(View::Decision, &update, ts)?;
        sinks.foxglove(View::DecisionsLog, &foxglove::decision_log(self, ts), ts)
    }
}

macro_rules! plain {
    ($($t:ident),*) => { $( impl Recordable for msg::$t {} )* };
}
plain!(
    ReferenceCue,
    GroundTruth,
    PoseScores,
    TextScores,
    EndOfRecording,
    StageHealth,
    StageMetrics
);

/// One topic being recorded.
struct Tap<M> {
    queue: Queue<M>,
    channel: Option<u16>,
    /// The pipeline's data (not health or metrics, which go on while anything runs, the
    /// recorder's own included).
    data: bool,
}

trait Drain {
    /// Records up to `max` waiting messages; how many, and how many of them were data.
    fn drain(&mut self, sinks: &mut Sinks, max: usize) -> anyhow::Result<(usize, usize)>;
    fn decode_errors(&self) -> u64;
}

impl<M: Recordable> Drain for Tap<M> {
    fn drain(&mut self, sinks: &mut Sinks, max: usize) -> anyhow::Result<(usize, usize)> {
        let mut n = 0;
        while n < max {
            let Some(m) = self.queue.pop() else { break };
            // Nanoseconds since the Unix epoch: MCAP's log time, and Foxglove's timestamps.
            let ts = poserefer_runtime::stage::wall_clock_ns();
            if let (Some(f), Some(id)) = (&mut sinks.file, self.channel) {
                f.write(id, ts, m.header().event_time_ns, msg::encode(&*m))?;
            }
            m.draw(sinks, ts)?;
            n += 1;
        }
        Ok((n, if self.data { n } else { 0 }))
    }

    fn decode_errors(&self) -> u64 {
        self.queue.decode_errors()
    }
}

fn tap<M: Recordable + Send>(
    ends: &Endpoints,
    inbox: &mut Inbox,
    file: &mut Option<McapFile>,
    topic: Topic<M>,
    capacity: usize,
    every_transport: bool,
) -> anyhow::Result<Vec<Box<dyn Drain>>> {
    let channel = match file {
        Some(f) => Some(f.add_wire::<M>(topic.name())?),
        None => None,
    };
    let queues = if every_transport {
        ends.subscribe_all(inbox, topic, capacity)?
    } else {
        vec![ends.subscribe(inbox, topic, capacity)?]
    };
    let data = topic.name() != topics::HEALTH.name() && topic.name() != topics::METRICS.name();
    Ok(queues
        .into_iter()
        .map(|queue| {
            Box::new(Tap {
                queue,
                channel,
                data,
            }) as Box<dyn Drain>
        })
        .collect())
}

/// Every topic the recorder reads: the graph's edges, health (from every host) and metrics
/// (this host's).
fn taps(
    ends: &Endpoints,
    inbox: &mut Inbox,
    file: &mut Option<McapFile>,
) -> anyhow::Result<Vec<Box<dyn Drain>>> {
    let mut all = Vec::new();
    all.extend(tap(ends, inbox, file, topics::SCENE, 16, false)?);
    all.extend(tap(ends, inbox, file, topics::POSE_FRAMES, 1024, false)?);
    all.extend(tap(ends, inbox, file, topics::POSE_END, 64, false)?);
    all.extend(tap(ends, inbox, file, topics::CUES, 256, false)?);
    all.extend(tap(ends, inbox, file, topics::CUES_END, 64, false)?);
    all.extend(tap(ends, inbox, file, topics::GROUND_TRUTH, 256, false)?);
    all.extend(tap(ends, inbox, file, topics::POSE_SCORES, 256, false)?);
    all.extend(tap(ends, inbox, file, topics::POSE_SCORES_END, 64, false)?);
    all.extend(tap(ends, inbox, file, topics::TEXT_SCORES, 256, false)?);
    all.extend(tap(ends, inbox, file, topics::TEXT_SCORES_END, 64, false)?);
    all.extend(tap(ends, inbox, file, topics::DECISIONS, 256, false)?);
    all.extend(tap(ends, inbox, file, topics::DECISIONS_END, 64, false)?);
    all.extend(tap(ends, inbox, file, topics::HEALTH, 256, true)?);
    all.extend(tap(ends, inbox, file, topics::METRICS, 64, false)?);
    Ok(all)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let flags = Flags::default()
        .text("out", args.out.as_ref().map(|p| p.display()))
        .text("live", args.live.as_ref())
        .into_vec();
    let Some(s) = args
        .common
        .settings::<Settings>(stage::RECORDER, SHIPPED, flags)?
    else {
        return Ok(());
    };
    s.check()?;
    let ends = Endpoints::open(stage::RECORDER, &args.common.bus)?;
    let meta: BTreeMap<String, String> = [
        ("pipeline", ends.ns.as_str().to_owned()),
        ("host", args.common.bus.host_name()),
        ("recorder", env!("CARGO_PKG_VERSION").to_owned()),
        ("schema_version", msg::SCHEMA_VERSION.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    let mut file = if s.out.is_empty() {
        None
    } else {
        Some(McapFile::create(
            &PathBuf::from(&s.out),
            s.chunk_bytes,
            &meta,
        )?)
    };
    let mut fox_ids = Vec::new();
    if let Some(f) = &mut file
        && s.foxglove
    {
        for (topic, name, schema) in foxglove::CHANNELS {
            fox_ids.push(f.add_json(topic, name, schema)?);
        }
    }
    let live = if s.live.is_empty() {
        None
    } else {
        let l = LiveView::start(&s.live)?;
        // The port, for a viewer (and the tests) to find when it was chosen (port 0).
        eprintln!(
            "recorder: live view on ws://{}:{}",
            s.live.rsplit_once(':').map_or("", |(h, _)| h),
            l.port()
        );
        if s.wait_for_viewer_s > 0.0 {
            // Not "running" until then, so the replays (which wait for their readers) hold the
            // run back until a viewer watches.
            let limit = Duration::from_secs_f64(s.wait_for_viewer_s);
            if !l.wait_for_viewer(limit) {
                tracing::warn!(?limit, "no viewer came; going on without one");
            }
        }
        Some(l)
    };
    // Subscribed only now: a recorder that waits for a viewer must not hold the pipeline back
    // by queues it does not drain yet.
    let mut inbox = Inbox::new();
    let mut taps = taps(&ends, &mut inbox, &mut file)?;
    // The channels and schemas in a chunk of their own, ended at once: every later chunk is
    // readable whatever happens to this process.
    if let Some(f) = &mut file {
        f.flush()?;
        tracing::info!(path = %f.path().display(), "recording");
    }
    let mut sinks = Sinks {
        file,
        live,
        foxglove: s.foxglove,
        fox_ids,
        skeleton_every: s.skeleton_every,
        scenes: HashMap::new(),
    };
    let mut metrics = Metrics::new(stage::RECORDER, &ends);
    let flush_every = Duration::from_secs_f64(s.flush_ms / 1000.0);
    let mut last_flush = Instant::now();
    let mut recorded = 0u64;
    // One pass over every topic: (messages, data messages) recorded.
    let mut step = |taps: &mut Vec<Box<dyn Drain>>,
                    sinks: &mut Sinks,
                    metrics: &mut Metrics|
     -> anyhow::Result<(usize, usize)> {
        let t0 = Instant::now();
        let (mut n, mut data) = (0, 0);
        for t in taps.iter_mut() {
            let (a, b) = t.drain(sinks, 256)?;
            n += a;
            data += b;
        }
        if n > 0 {
            metrics.messages_in += n as u64;
            metrics.record(t0.elapsed());
        }
        if last_flush.elapsed() >= flush_every {
            last_flush = Instant::now();
            if let Some(f) = &mut sinks.file
                && f.written > f.flushed
            {
                f.flush()?;
            }
        }
        metrics.decode_errors = taps.iter().map(|t| t.decode_errors()).sum();
        metrics.tick();
        Ok((n, data))
    };
    while !shutdown::requested() {
        let (n, _) = step(&mut taps, &mut sinks, &mut metrics)?;
        recorded += n as u64;
        if n == 0 {
            inbox.wait(Metrics::HEARTBEAT);
        }
    }
    // Stopped: what is already on its way (the last decisions, the end marks) is still taken,
    // until no data came for `drain_ms` (health and metrics never stop while anything runs),
    // and for ten times that at most.
    let quiet = Duration::from_secs_f64(s.drain_ms / 1000.0);
    let (stopped, mut last) = (Instant::now(), Instant::now());
    while last.elapsed() < quiet && stopped.elapsed() < quiet * 10 {
        let (n, data) = step(&mut taps, &mut sinks, &mut metrics)?;
        recorded += n as u64;
        if data > 0 {
            last = Instant::now();
        } else {
            inbox.wait(Duration::from_millis(20));
        }
    }
    let (messages, path) = match sinks.file.take() {
        Some(f) => {
            let n = f.written;
            let p = f.finish().context("finishing the recording")?;
            (n, Some(p))
        }
        None => (0, None),
    };
    let sent = sinks.live.as_ref().map_or(0, |l| l.sent);
    if let Some(l) = sinks.live.take() {
        l.stop();
    }
    println!(
        "{}",
        serde_json::json!({"recorder": {
            "recorded": recorded,
            "file_messages": messages,
            "file": path.map(|p| p.display().to_string()),
            "live_sent": sent,
        }})
    );
    metrics.finish();
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use poserefer_messages::example;

    /// Messages on `topic` that a viewer gets within `within`.
    fn receive(v: &mut viewer::Viewer, topic: &str, within: Duration) -> Vec<serde_json::Value> {
        let (start, mut got) = (Instant::now(), Vec::new());
        while start.elapsed() < within && got.is_empty() {
            if let Some(m) = v.next(Duration::from_millis(100)).unwrap()
                && m.topic == topic
            {
                got.push(m.json);
            }
        }
        got
    }

    #[test]
    fn a_viewer_is_sent_the_rendition_without_a_file_and_a_late_one_the_room() {
        let live = LiveView::start("127.0.0.1:0").unwrap();
        let port = live.port();
        let mut sinks = Sinks {
            file: None,
            live: Some(live),
            // No rendition for a file: a viewer still gets one.
            foxglove: false,
            fox_ids: Vec::new(),
            skeleton_every: 1,
            scenes: HashMap::new(),
        };
        assert!(!sinks.wants_foxglove(), "nobody watches yet");
        // The room comes before anyone watches ...
        example::scene_graph(1, 5).draw(&mut sinks, 1).unwrap();
        let mut v =
            viewer::Viewer::connect(&format!("ws://127.0.0.1:{port}"), Duration::from_secs(10))
                .unwrap();
        // ... and is sent again when the viewer subscribes.
        let rooms = receive(&mut v, foxglove::SCENE.0, Duration::from_secs(10));
        assert_eq!(rooms.len(), 1, "the late viewer was not sent the room");
        assert_eq!(rooms[0]["entities"].as_array().map(Vec::len), Some(5));
        assert!(sinks.wants_foxglove(), "a viewer watches");
        let mut frame = example::pose_frame(2);
        frame.frame_index = 0;
        frame.draw(&mut sinks, 2).unwrap();
        let speaker = receive(&mut v, foxglove::SKELETON.0, Duration::from_secs(10));
        assert_eq!(speaker.len(), 1);
        assert_eq!(speaker[0]["entities"][0]["id"], "speaker");
    }
}
