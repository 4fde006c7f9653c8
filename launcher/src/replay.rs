//! `poserefer replay FILE.mcap [FILE.1.mcap ...] [--speed S] [--launch FILE ...]`: a recording
//! fed back into the stages in place of the two replays, as `ros2 bag play` does.
//!
//! This process is pose-replay and speech-replay at once: two endpoints under those stage
//! names (so readiness, access control and fusion's view of its writers are as in a live run),
//! each in a thread of its own that sends its topics from the file: the scene, frames and
//! their end marks; the cues, their end marks and the ground truth. Messages go in the order
//! the recorder got them, paced by its clock (log time) `S` times as fast; `--speed 0` sends
//! as fast as the stages take them, and fusion then decides by event time and end marks, so a
//! recorded run replays to the same decisions.
//!
//! A run recorded across a recorder's respawn is two files (`NAME.mcap`, cut at its last
//! whole chunk, then `NAME.1.mcap`, which begins with the history its inputs kept): given
//! both, in order, the replay sends each recorded message once, known by its topic, writer
//! and sequence, so the files together replay as the run.
//!
//! A recording can end before its replays' end marks: an `--until-done` run in real time
//! stops once every reference is decided, while the replays still wait out their recordings'
//! last seconds. What the files leave open, the replay closes as the replay stages would have:
//! each recording that has items but no mark gets one (its items counted), and the stream its
//! end, so that the stages and `--until-done` know that everything came.
//!
//! End marks are held until every item their writer had sent before them has gone out again
//! (a mark may overtake its last items on the wire, and so in the file), and carry this
//! process's sequences, as a mark must for its readers to know they have everything.
//!
//! Before anything starts, the files are checked (`check_recordings`): a file that is not
//! MCAP, a replayed topic of another schema or encoding, or files with nothing for one of the
//! two replays are refused with the file and the topic, so a bad recording never leaves a
//! launched pipeline waiting.
//!
//! With `--launch FILE` it also starts the rest of the pipeline (a launch file without the
//! replays, such as `launch/replay.toml`) and ends with it: `--until-done` stops it once every
//! reference has its decision.

use std::collections::{HashMap, HashSet};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use poserefer_messages as msg;
use poserefer_recorder::file::WIRE_ENCODING;
use poserefer_recorder::read::{Recorded, channel_counts, scan};
use poserefer_runtime::stage::{
    BusArgs, Endpoints, Metrics, Out, id_text, name as stage, sleep_until,
};
use poserefer_runtime::{Message, Topic, shutdown, topics};

use crate::program::Program;

/// `poserefer replay`'s flags.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording (`poserefer launch --record FILE` or the recorder stage made it), or the
    /// files of one run in the order they were written (a respawned recorder's `NAME.1.mcap`
    /// after `NAME.mcap`): a message a later file repeats is sent once.
    #[arg(required = true, value_name = "FILE")]
    pub files: Vec<PathBuf>,
    /// 1 = as recorded, 2 = twice as fast, 0 = as fast as the stages take it.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Wait this long (seconds) for the stages that read the replays to be up.
    #[arg(long, default_value_t = 60.0)]
    pub wait_for_readers_s: f64,
    /// Also launch the rest of the pipeline from this file (one without the replays:
    /// `launch/replay.toml`), with the flags below, and end when it ends.
    #[arg(long)]
    pub launch: Option<PathBuf>,
    /// With --launch: the model bundle.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// With --launch: the configuration to run.
    #[arg(long)]
    pub config: Option<String>,
    /// With --launch: where the scorer writes every decision.
    #[arg(long)]
    pub decisions_out: Option<PathBuf>,
    /// With --launch: stop once every reference has its decision.
    #[arg(long)]
    pub until_done: bool,
    /// With --launch: each stage's log in DIR/<stage>.log.
    #[arg(long)]
    pub log_dir: Option<PathBuf>,
    /// With --launch: a stage's setting, STAGE.KEY=VALUE (repeatable).
    #[arg(long = "set", value_name = "STAGE.KEY=VALUE")]
    pub set: Vec<String>,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// The topics a replay stage sends, and the data topic each end-mark topic closes.
struct Role {
    stage: &'static str,
    /// (end-mark topic, the data topic it closes)
    marks: &'static [(&'static str, &'static str)],
}

const POSE: Role = Role {
    stage: stage::POSE_REPLAY,
    marks: &[("pose-end", "pose-frames")],
};
const SPEECH: Role = Role {
    stage: stage::SPEECH_REPLAY,
    marks: &[("cues-end", "cues")],
};

impl Role {
    /// The topics this replay sends, each with the schema (wire type) this build sends on it.
    fn topics(&self) -> Vec<(&'static str, &'static str)> {
        fn of<M: Message>(t: Topic<M>) -> (&'static str, &'static str) {
            (t.name(), M::TYPE_NAME)
        }
        if self.stage == stage::POSE_REPLAY {
            vec![
                of(topics::SCENE),
                of(topics::POSE_FRAMES),
                of(topics::POSE_END),
            ]
        } else {
            vec![
                of(topics::CUES),
                of(topics::GROUND_TRUTH),
                of(topics::CUES_END),
            ]
        }
    }
}

/// Refuses, before anything starts, what this build cannot replay: a file that is not MCAP, a
/// replayed topic in another encoding or schema (another version's recording), and files
/// that hold no message of one of the replays (nothing would feed its stages, and the
/// pipeline would wait for ever). A finished file is judged by its summary; one without (its
/// recorder was killed) is read through.
fn check_recordings(files: &[PathBuf]) -> anyhow::Result<()> {
    let roles = [POSE, SPEECH];
    let expected: HashMap<&str, &str> = roles.iter().flat_map(Role::topics).collect();
    let mut counts: HashMap<&str, u64> = HashMap::new();
    let t0 = Instant::now();
    for file in files {
        // `messages` of `topic`, in `encoding` with `schema`: counted, or what is wrong.
        let mut judge = |topic: &str, schema: &str, encoding: &str, messages: u64| {
            let Some((&topic, &want)) = expected.get_key_value(topic) else {
                return Ok(());
            };
            if messages == 0 {
                return Ok(());
            }
            if encoding != WIRE_ENCODING {
                bail!(
                    "{}: topic {topic:?} has message encoding {encoding:?}, not {WIRE_ENCODING:?}",
                    file.display()
                );
            }
            if schema != want {
                bail!(
                    "{}: topic {topic:?} has schema {schema:?}, this build replays {want:?}",
                    file.display()
                );
            }
            *counts.entry(topic).or_default() += messages;
            Ok(())
        };
        let context = || format!("replay {}", file.display());
        if let Some(channels) = channel_counts(file).with_context(context)? {
            for c in &channels {
                judge(&c.topic, &c.schema, &c.encoding, c.messages)?;
            }
            continue;
        }
        let mut wrong = None;
        scan(file, |r: &Recorded<'_>| {
            match judge(r.topic, r.schema, r.encoding, 1) {
                Ok(()) => ControlFlow::Continue(()),
                Err(e) => {
                    wrong = Some(e);
                    ControlFlow::Break(())
                }
            }
        })
        .with_context(context)?;
        if let Some(e) = wrong {
            return Err(e);
        }
    }
    for role in &roles {
        let names: Vec<&str> = role.topics().iter().map(|t| t.0).collect();
        if names.iter().all(|t| !counts.contains_key(t)) {
            let files: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
            bail!(
                "{}: no message of {} ({}) in the recording",
                files.join(", "),
                role.stage,
                names.join(", ")
            );
        }
    }
    tracing::info!(
        files = files.len(),
        replayed_messages = counts.values().sum::<u64>(),
        took_s = t0.elapsed().as_secs_f64(),
        "the recording is one this build replays"
    );
    Ok(())
}

/// A publisher that sends recorded bytes of one wire type.
trait Resend {
    fn topic(&self) -> &'static str;
    /// Decodes `data` as the message to send next; returns its recorded (source, sequence).
    fn load(&mut self, data: &[u8]) -> anyhow::Result<(u32, u64)>;
    /// The loaded message's recording and event time, for a topic that end marks close.
    fn loaded_recording(&self) -> Option<(String, u64)>;
    /// Sends the message [`Resend::load`] decoded last.
    fn send_loaded(&mut self) -> anyhow::Result<()>;
    fn next_sequence(&self) -> u64;
}

struct Resender<M: Message> {
    topic: Topic<M>,
    out: Out<M>,
    loaded: Option<Box<M>>,
    /// The recording a message belongs to, on a topic that end marks close.
    recording_of: Option<fn(&M) -> &str>,
}

impl<M: Message> Resend for Resender<M> {
    fn topic(&self) -> &'static str {
        self.topic.name()
    }
    fn load(&mut self, data: &[u8]) -> anyhow::Result<(u32, u64)> {
        let m = msg::decode_box::<M>(data)?;
        let key = (m.header().source, m.header().sequence);
        self.loaded = Some(m);
        Ok(key)
    }
    fn loaded_recording(&self) -> Option<(String, u64)> {
        let (m, of) = (self.loaded.as_ref()?, self.recording_of?);
        Some((of(m).to_string(), m.header().event_time_ns))
    }
    fn send_loaded(&mut self) -> anyhow::Result<()> {
        if let Some(m) = self.loaded.take() {
            self.out.send(&m)?;
        }
        Ok(())
    }
    fn next_sequence(&self) -> u64 {
        self.out.next_sequence()
    }
}

fn resender<M: Message>(
    ends: &Endpoints,
    topic: Topic<M>,
    recording_of: Option<fn(&M) -> &str>,
) -> anyhow::Result<Box<dyn Resend>> {
    Ok(Box::new(Resender {
        topic,
        out: ends.publisher(topic)?,
        loaded: None,
        recording_of,
    }))
}

/// What one data topic's end marks have to close: its recordings in the order they came,
/// each with its items sent and the last one's event time, and which of them have a mark.
#[derive(Default)]
struct Closing {
    recordings: Vec<(String, u64, u64)>,
    closed: HashSet<String>,
    stream_closed: bool,
}

impl Closing {
    fn item(&mut self, recording: String, event_ns: u64) {
        match self.recordings.iter_mut().find(|r| r.0 == recording) {
            Some(r) => {
                r.1 += 1;
                r.2 = r.2.max(event_ns);
            }
            None => self.recordings.push((recording, 1, event_ns)),
        }
    }

    fn mark(&mut self, recording: &str) {
        if recording == topics::END_OF_STREAM {
            self.stream_closed = true;
        } else {
            self.closed.insert(recording.to_string());
        }
    }
}

/// An end mark waiting for the items its writer sent before it.
struct Held {
    mark: Box<msg::EndOfRecording>,
    data_topic: &'static str,
}

/// One replay's thread: sends its topics of the files, paced from when its readers are up;
/// its summary.
fn replay_role(
    role: &Role,
    files: &[PathBuf],
    bus: &BusArgs,
    speed: f64,
    wait: Duration,
) -> anyhow::Result<serde_json::Value> {
    let mut r = RoleReplay::open(role, bus, speed, wait)?;
    for file in files {
        r.replay_file(file)?;
        if shutdown::requested() {
            break;
        }
    }
    r.finish()
}

/// An end-mark topic's publisher, with the data topic its marks close.
struct MarkOut {
    data_topic: &'static str,
    out: Out<msg::EndOfRecording>,
}

/// One replay as it sends: its publishers and what it has sent of the files.
struct RoleReplay<'r> {
    role: &'r Role,
    senders: Vec<Box<dyn Resend>>,
    marks: Vec<MarkOut>,
    metrics: Metrics,
    speed: f64,
    /// The recording's clock starts once the readers are up (they may take seconds: MiniLM).
    origin: Instant,
    /// The log time of the first message sent.
    first_log: Option<u64>,
    /// The highest recorded sequence sent again, per (data topic, recorded writer).
    sent_upto: HashMap<(&'static str, u32), u64>,
    /// End marks waiting for the items their writer sent before them.
    held: Vec<Held>,
    /// Each recorded message once: (topic, recorded writer, its sequence).
    seen: HashSet<(&'static str, u32, u64)>,
    sent: u64,
    repeated: u64,
    /// What each data topic's end marks have to close.
    closing: HashMap<&'static str, Closing>,
    closed_by_replay: u64,
    /// Per file: how much of it was read, and whether whole.
    scans: Vec<serde_json::Value>,
    // Last: the publishers above go before the node.
    _ends: Endpoints,
}

impl<'r> RoleReplay<'r> {
    /// The replay's endpoints (under its stage's name) and publishers; waits for its readers.
    fn open(role: &'r Role, bus: &BusArgs, speed: f64, wait: Duration) -> anyhow::Result<Self> {
        let ends = Endpoints::open(role.stage, bus)?;
        let senders: Vec<Box<dyn Resend>> = if role.stage == stage::POSE_REPLAY {
            vec![
                resender(&ends, topics::SCENE, None)?,
                resender(
                    &ends,
                    topics::POSE_FRAMES,
                    Some(|f| f.recording_id.as_str()),
                )?,
            ]
        } else {
            vec![
                resender(&ends, topics::CUES, Some(|c| c.recording_id.as_str()))?,
                resender(&ends, topics::GROUND_TRUTH, None)?,
            ]
        };
        let mut marks = Vec::new();
        for &(mark, data_topic) in role.marks {
            let t = if mark == "pose-end" {
                topics::POSE_END
            } else {
                topics::CUES_END
            };
            marks.push(MarkOut {
                data_topic,
                out: ends.publisher(t)?,
            });
        }
        let topic_names: Vec<&str> = role.topics().iter().map(|t| t.0).collect();
        ends.wait_for_readers(&topic_names, wait);
        let metrics = Metrics::new(role.stage, &ends);
        Ok(Self {
            role,
            senders,
            marks,
            metrics,
            speed,
            origin: Instant::now(),
            first_log: None,
            sent_upto: HashMap::new(),
            held: Vec::new(),
            seen: HashSet::new(),
            sent: 0,
            repeated: 0,
            closing: HashMap::new(),
            closed_by_replay: 0,
            scans: Vec::new(),
            _ends: ends,
        })
    }

    /// Sends this replay's messages of one file, in the file's order.
    fn replay_file(&mut self, file: &Path) -> anyhow::Result<()> {
        let mut failure = None;
        let scanned = scan(file, |r: &Recorded<'_>| {
            if shutdown::requested() {
                return ControlFlow::Break(());
            }
            match self.message(file, r) {
                Ok(()) => ControlFlow::Continue(()),
                Err(e) => {
                    failure = Some(e);
                    ControlFlow::Break(())
                }
            }
        })?;
        if let Some(e) = failure {
            return Err(e);
        }
        if let Some(t) = &scanned.tail {
            tracing::warn!(file = %file.display(), tail = %t, "the recording ends in a partial chunk (its recorder was stopped hard): replayed up to it");
        }
        self.scans.push(serde_json::json!({
            "file": file.display().to_string(),
            "messages": scanned.messages,
            "complete": scanned.complete,
        }));
        Ok(())
    }

    /// One recorded message: sent again if it is this replay's and not sent already (an end
    /// mark is held until its items are out), then the held marks that may go.
    fn message(&mut self, file: &Path, r: &Recorded<'_>) -> anyhow::Result<()> {
        let is_mark = self.role.marks.iter().find(|(m, _)| *m == r.topic);
        let sender = self.senders.iter().position(|s| s.topic() == r.topic);
        if is_mark.is_none() && sender.is_none() {
            return Ok(());
        }
        // Their encoding and schemas are this build's: `check_recordings` has read them.
        let context = || format!("{}: a message on {:?}", file.display(), r.topic);
        if let Some(&(mark_topic, data_topic)) = is_mark {
            let mark = msg::decode_box::<msg::EndOfRecording>(r.data).with_context(context)?;
            if !self
                .seen
                .insert((mark_topic, mark.header.source, mark.header.sequence))
            {
                self.repeated += 1;
                return Ok(());
            }
            if !self.pace(r.log_time) {
                return Ok(());
            }
            self.closing
                .entry(data_topic)
                .or_default()
                .mark(mark.recording_id.as_str());
            self.held.push(Held { mark, data_topic });
        } else if let Some(i) = sender {
            let (src, seq) = self.senders[i].load(r.data).with_context(context)?;
            let topic = self.senders[i].topic();
            if !self.seen.insert((topic, src, seq)) {
                self.repeated += 1;
                return Ok(());
            }
            if !self.pace(r.log_time) {
                return Ok(());
            }
            let s = &mut self.senders[i];
            if let Some((rec, event_ns)) = s.loaded_recording() {
                self.closing.entry(topic).or_default().item(rec, event_ns);
            }
            s.send_loaded()?;
            let e = self.sent_upto.entry((topic, src)).or_insert(0);
            *e = (*e).max(seq);
            self.sent += 1;
            self.metrics.messages_out += 1;
        }
        self.sent += self.release(false)?;
        Ok(())
    }

    /// Paced by the recorder's clock (`log_time`, `speed` times as fast); false when a stop
    /// was asked for meanwhile.
    fn pace(&mut self, log_time: u64) -> bool {
        let first = *self.first_log.get_or_insert(log_time);
        if self.speed > 0.0 {
            let at =
                Duration::from_secs_f64((log_time.saturating_sub(first)) as f64 / 1e9 / self.speed);
            sleep_until(self.origin + at, &mut self.metrics)
        } else {
            self.metrics.tick();
            true
        }
    }

    /// The next sequence of the data topic `data_topic` (what a mark closing it carries).
    fn next_sequence(&self, data_topic: &str) -> u64 {
        self.senders
            .iter()
            .find(|s| s.topic() == data_topic)
            .map_or(0, |s| s.next_sequence())
    }

    /// Sends the held end marks whose items have all gone out again (`all`: every one); how
    /// many.
    fn release(&mut self, all: bool) -> anyhow::Result<u64> {
        let mut n = 0;
        let mut keep = Vec::new();
        for h in std::mem::take(&mut self.held) {
            let need = h.mark.next_sequence;
            let have = self
                .sent_upto
                .get(&(h.data_topic, h.mark.header.source))
                .copied();
            if all || poserefer_runtime::marks::all_in(have, need) {
                let mut m = *h.mark;
                m.next_sequence = self.next_sequence(h.data_topic);
                if let Some(o) = self.marks.iter_mut().find(|o| o.data_topic == h.data_topic) {
                    o.out.send(&m)?;
                    n += 1;
                }
            } else {
                keep.push(h);
            }
        }
        self.held = keep;
        Ok(n)
    }

    /// What the files leave open, closed as the replay stages would have: each recording
    /// that has items but no mark gets one (its items counted), and the stream its end.
    fn close_what_is_open(&mut self) -> anyhow::Result<()> {
        for i in 0..self.marks.len() {
            let data_topic = self.marks[i].data_topic;
            let Some(c) = self.closing.get(data_topic) else {
                continue;
            };
            let next = self.next_sequence(data_topic);
            let out = &mut self.marks[i].out;
            for (rec, n, end_ns) in c.recordings.iter().filter(|r| !c.closed.contains(&r.0)) {
                out.send_with(|m| {
                    m.header.event_time_ns = *end_ns;
                    m.recording_id = id_text(rec);
                    m.frame_count = *n;
                    m.next_sequence = next;
                })?;
                self.closed_by_replay += 1;
            }
            if !c.stream_closed {
                let total: u64 = c.recordings.iter().map(|r| r.1).sum();
                out.send_with(|m| {
                    m.recording_id = id_text(topics::END_OF_STREAM);
                    m.frame_count = total;
                    m.next_sequence = next;
                })?;
                self.closed_by_replay += 1;
            }
        }
        if self.closed_by_replay > 0 {
            tracing::info!(
                stage = self.role.stage,
                marks = self.closed_by_replay,
                "the recording ends before its end marks: closed by the replay"
            );
        }
        Ok(())
    }

    /// After the last file: the marks still held (a recording whose last items the recorder
    /// never got), what the files left open; then it stays up until asked to stop, as the
    /// replays do, so that the readers do not see their writer go. Its summary.
    fn finish(mut self) -> anyhow::Result<serde_json::Value> {
        self.sent += self.release(true)?;
        if !shutdown::requested() {
            self.close_what_is_open()?;
        }
        self.metrics.linger_then_finish(true);
        Ok(serde_json::json!({
            "stage": self.role.stage,
            "sent": self.sent,
            "repeated": self.repeated,
            "marks_added": self.closed_by_replay,
            "files": self.scans,
        }))
    }
}

/// `poserefer launch FILE` with the replay's flags, as a child that goes when this process
/// does, however it ends (a replay killed by a timeout leaves no pipeline behind).
fn launch_child(a: &Args, file: &Path, program: &Program) -> anyhow::Result<std::process::Child> {
    let mut c = program.subcommand("launch");
    c.arg(file)
        .args(["--pipeline", &a.bus.pipeline])
        .args(["--speed", &a.speed.to_string()]);
    if let Some(h) = &a.bus.host {
        c.args(["--host", h]);
    }
    if let Some(b) = &a.bundle {
        c.arg("--bundle").arg(b);
    }
    if let Some(cfg) = &a.config {
        c.args(["--config", cfg]);
    }
    if let Some(d) = &a.decisions_out {
        c.arg("--decisions-out").arg(d);
    }
    if let Some(d) = &a.log_dir {
        c.arg("--log-dir").arg(d);
    }
    if a.until_done {
        c.arg("--until-done");
    }
    for kv in &a.set {
        c.args(["--set", kv]);
    }
    // SAFETY: prctl only sets the child's parent-death signal; no allocation, no lock.
    unsafe {
        use std::os::unix::process::CommandExt;
        c.pre_exec(|| {
            nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
                .map_err(std::io::Error::from)
        });
    }
    c.spawn().context("starting the launcher")
}

/// Runs the replay: the files checked, the launch (with `--launch`) and the two replays
/// started, then, with a launch, the end of it followed. `program` is `poserefer` (the
/// launcher it starts).
pub fn run(a: Args, program: &Program) -> anyhow::Result<ExitCode> {
    if !(a.speed.is_finite() && a.speed >= 0.0) {
        bail!(
            "--speed {}: must be 0 (as fast as the stages take it) or more",
            a.speed
        );
    }
    if !(a.wait_for_readers_s.is_finite() && a.wait_for_readers_s >= 0.0) {
        bail!(
            "--wait-for-readers-s {}: must be 0 or more",
            a.wait_for_readers_s
        );
    }
    check_recordings(&a.files)?;
    shutdown::install().context("installing the signal handlers")?;
    let mut child = match &a.launch {
        Some(f) => Some(launch_child(&a, f, program)?),
        None => None,
    };
    let wait = Duration::from_secs_f64(a.wait_for_readers_s);
    let (speed, files) = (a.speed, a.files.clone());
    let handles: Vec<_> = [POSE, SPEECH]
        .into_iter()
        .map(|role| {
            let (bus, files) = (a.bus.clone(), files.clone());
            std::thread::Builder::new()
                .name(format!("replay-{}", role.stage))
                .spawn(move || replay_role(&role, &files, &bus, speed, wait))
        })
        .collect::<Result<_, _>>()
        .context("starting the replay threads")?;
    let mut code = ExitCode::SUCCESS;
    if let Some(ch) = &mut child {
        code = follow_launch(ch, &handles)?;
        shutdown::request();
    }
    for h in handles {
        match h.join() {
            Ok(Ok(summary)) => println!("{summary}"),
            Ok(Err(e)) => {
                eprintln!("error: {e:#}");
                code = ExitCode::FAILURE;
            }
            Err(_) => {
                eprintln!("error: a replay thread panicked");
                code = ExitCode::FAILURE;
            }
        }
    }
    if let Some(mut ch) = child.take()
        && ch.try_wait().ok().flatten().is_none()
    {
        let _ = ch.kill();
        let _ = ch.wait();
    }
    Ok(code)
}

/// Waits for the launch to end (the scorer done, or a failure), or for a replay to end first
/// (it failed: a good one stays up), or for a stop: the launch is stopped then. Its verdict.
fn follow_launch(
    ch: &mut std::process::Child,
    replays: &[std::thread::JoinHandle<anyhow::Result<serde_json::Value>>],
) -> anyhow::Result<ExitCode> {
    let stop = |ch: &mut std::process::Child| {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(ch.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
        let _ = ch.wait();
    };
    loop {
        if replays.iter().any(|h| h.is_finished()) {
            stop(ch);
            return Ok(ExitCode::FAILURE);
        }
        if let Some(st) = ch.try_wait().context("waiting for the launcher")? {
            if st.success() {
                return Ok(ExitCode::SUCCESS);
            }
            eprintln!("replay: the launch ended with {st}");
            return Ok(ExitCode::FAILURE);
        }
        if shutdown::requested() {
            stop(ch);
            return Ok(ExitCode::SUCCESS);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
