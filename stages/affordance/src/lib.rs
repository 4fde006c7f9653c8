//! affordance: the pose pathway as a process.
//!
//! It joins two streams by event time: the frames of a recording (pose-replay) and the cues of
//! the same recording (speech-replay). The join is [`join::Join`], a state machine with no
//! bus: a cue is scored once every frame its features read has come, and only if none of them
//! is missing, so what it computes is what the offline evaluator computes, whatever the two
//! replays' relative speed. Recordings are taken one at a time in the replays' order; the
//! next one's frames wait in the transport (holding pose-replay back) until every cue of this
//! one is handled, so memory is bounded by one recording's frames and `max_pending_cues` cues.
//!
//! A stage that joins in the middle of a recording (respawned: the topics' history brings the
//! recent frames and cues) scores every cue whose frames it has; fusion decides the others
//! from the text pathway.

pub mod join;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_method::affordance;
use poserefer_method::dataset::Motion;
use poserefer_method::geometry::Vec3;
use poserefer_method::hold::hold_frame_rule;
use poserefer_method::model::bundle::Manifest;
use poserefer_method::model::serve::{self, Part, Reference, ServedPart};
use poserefer_method::skeleton::JointLayout;
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::scenes::Scenes;
use poserefer_runtime::settings::Flags;
use poserefer_runtime::stage::{
    CommonArgs, Endpoints, Metrics, Out, id_text, name as stage, short,
};
use poserefer_runtime::{shutdown, topics};

pub const SHIPPED: &str = include_str!("../../../configs/stages/affordance.toml");

/// The stage's flags (`poserefer stage affordance --help`).
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Configurations to serve (`*` or a comma-separated list).
    #[arg(long)]
    pub config: Option<String>,
    #[arg(long)]
    pub fold: Option<String>,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub bundle: PathBuf,
    pub config: String,
    pub fold: String,
    pub max_pending_cues: usize,
    pub fill_gaps: bool,
    pub live: bool,
    pub window_s: f64,
    pub max_cue_lead_s: f64,
}

impl Args {
    fn flags(&self) -> Vec<(String, toml::Value)> {
        Flags::default()
            .text("bundle", self.bundle.as_ref().map(|d| d.display()))
            .text("config", self.config.as_ref())
            .text("fold", self.fold.as_ref())
            .into_vec()
    }
}

struct Stage {
    manifest: Manifest,
    served: Vec<ServedPart>,
    fold: Option<String>,
    scores: Out<msg::PoseScores>,
    scores_end: Out<msg::EndOfRecording>,
    metrics: Metrics,
    scenes: Scenes,
}

/// One reference through the pose pathway: each candidate's affordance features and each
/// configuration's raw scores. What the stage computes per cue, in one function, so that
/// `poserefer bench --stages` times exactly this alone.
#[derive(Debug, Clone)]
pub struct PoseRows {
    pub features: Vec<[f32; 6]>,
    /// Each configuration served, with its raw scores of the candidates.
    pub rows: Vec<(String, Vec<f32>)>,
    /// The event time of the last frame the reference's windows read.
    pub event_ns: u64,
}

/// Scores one cue on its recording's frames and scene. The inner error is a reference that
/// cannot be scored (a category the bundle does not take); the outer one a model that failed.
pub fn score_reference(
    manifest: &Manifest,
    served: &[ServedPart],
    fold: Option<&str>,
    scene: &msg::SceneGraph,
    motion: &Motion,
    layout: JointLayout,
    cue: &msg::ReferenceCue,
) -> anyhow::Result<Result<PoseRows, serve::ServeError>> {
    let rid = cue.reference_id.as_str();
    let objects = scene.objects();
    let names: Vec<&str> = objects.iter().map(|o| o.category.as_str()).collect();
    let cats = match serve::category_indices(manifest, &names) {
        Ok(c) => c,
        Err(e) => return Ok(Err(e)),
    };
    let centres: Vec<Vec3> = objects
        .iter()
        .map(|o| Vec3::new(o.centre[0], o.centre[1], o.centre[2]))
        .collect();
    let hold = match cue.hold() {
        Some(h) => h as usize,
        None => hold_frame_rule(motion, cue.phrase_start_s, cue.phrase_end_s),
    };
    let features = affordance::features(
        motion,
        layout,
        hold,
        cue.phrase_start_s,
        cue.phrase_end_s,
        &centres,
    );
    let flat: Vec<f32> = features.concat();
    let room = scene.scene_id.as_str();
    let mut rows = Vec::with_capacity(served.len());
    for part in served {
        let s = part
            .score(
                Reference {
                    room,
                    categories: &cats,
                },
                fold,
                &flat,
                &[],
                &[],
            )
            .with_context(|| format!("{}: scoring {rid}", part.config.name))?;
        rows.push((part.config.name.clone(), s));
    }
    let needed = affordance::needed_frames(
        motion.fps,
        cue.hold().map(|h| h as usize),
        cue.phrase_start_s,
        cue.phrase_end_s,
    );
    let last = (*needed.end()).min(motion.frames.saturating_sub(1));
    let event_ns = (last as f64 / motion.fps.max(1e-9) * 1e9) as u64;
    Ok(Ok(PoseRows {
        features,
        rows,
        event_ns,
    }))
}

impl PoseRows {
    /// The PoseScores message of these rows, for reference `cue` under `bundle`.
    pub fn fill(&self, p: &mut msg::PoseScores, cue: &msg::ReferenceCue, bundle: &str) {
        p.header.event_time_ns = self.event_ns;
        p.reference_id = cue.reference_id;
        p.bundle_id.set_truncated(bundle);
        p.object_count = self.features.len() as u32;
        p.config_count = self.rows.len() as u32;
        for (o, f) in self.features.iter().enumerate() {
            p.features[o] = *f;
        }
        let n = self.features.len();
        for (c, (name, s)) in self.rows.iter().enumerate() {
            p.configs[c] = short(name);
            p.scores[c][..n].copy_from_slice(s);
        }
    }
}

impl Stage {
    /// Scores one cue on the recording's frames and publishes its PoseScores (or says why it
    /// cannot); whether it did.
    fn score(
        &mut self,
        recording: &str,
        motion: &Motion,
        layout: JointLayout,
        cue: &msg::ReferenceCue,
    ) -> anyhow::Result<bool> {
        let started = Instant::now();
        let rid = cue.reference_id.as_str();
        let Some(scene) = self.scenes.get(recording) else {
            tracing::warn!(
                reference = rid,
                recording,
                "not scored: the recording's scene graph never came"
            );
            return Ok(false);
        };
        let scored = match score_reference(
            &self.manifest,
            &self.served,
            self.fold.as_deref(),
            scene,
            motion,
            layout,
            cue,
        )? {
            Ok(s) => s,
            Err(e) => {
                tracing::error!(
                    reference = rid,
                    scene = scene.scene_id.as_str(),
                    "not scored: {e}"
                );
                return Ok(false);
            }
        };
        let bundle = id_text(&self.manifest.bundle_id);
        self.scores
            .send_with(|p| scored.fill(p, cue, bundle.as_str()))?;
        self.metrics.messages_out += 1;
        self.metrics.record(started.elapsed());
        Ok(true)
    }

    /// A recording's (or the stream's) end mark: every score before it has been sent.
    fn send_end(&mut self, recording: &str, count: u64) -> anyhow::Result<()> {
        let next = self.scores.next_sequence();
        self.scores_end.send_with(|e| {
            e.recording_id = id_text(recording);
            e.frame_count = count;
            e.next_sequence = next;
        })?;
        Ok(())
    }
}

/// The bundle's manifest and the pose part of each configuration `config` selects (`*` or a
/// comma-separated list), for every fold.
pub fn load_pose_parts(
    bundle: &std::path::Path,
    config: &str,
) -> anyhow::Result<(Manifest, Vec<ServedPart>)> {
    serve::load_parts(bundle, config, Part::Pose, 0..=msg::MAX_CONFIGS)
        .with_context(|| format!("serving the bundle at {}", bundle.display()))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let Some(s) = args
        .common
        .settings::<Settings>(stage::AFFORDANCE, SHIPPED, args.flags())?
    else {
        return Ok(());
    };
    let (manifest, served) = load_pose_parts(&s.bundle, &s.config)?;
    let names: Vec<String> = served.iter().map(|p| p.config.name.clone()).collect();
    let ends = Endpoints::open(stage::AFFORDANCE, &args.common.bus)?;
    let mut inbox = Inbox::new();
    let mut scenes_in = ends.subscribe(&mut inbox, topics::SCENE, 16)?;
    let mut frames_in = ends.subscribe(&mut inbox, topics::POSE_FRAMES, 256)?;
    let mut pose_end_in = ends.subscribe(&mut inbox, topics::POSE_END, 16)?;
    let mut cues_in = ends.subscribe(&mut inbox, topics::CUES, 64)?;
    let mut cues_end_in = ends.subscribe(&mut inbox, topics::CUES_END, 16)?;
    let mut st = Stage {
        manifest,
        served,
        fold: (!s.fold.is_empty()).then(|| s.fold.clone()),
        scores: ends.publisher(topics::POSE_SCORES)?,
        scores_end: ends.publisher(topics::POSE_SCORES_END)?,
        metrics: Metrics::new(stage::AFFORDANCE, &ends),
        scenes: Scenes::default(),
    };
    if !(s.window_s > 0.0 && s.max_cue_lead_s > 0.0) {
        anyhow::bail!(
            "affordance: window_s ({}) and max_cue_lead_s ({}) must be above 0",
            s.window_s,
            s.max_cue_lead_s
        );
    }
    let mut join = join::Join::new(s.fill_gaps, s.max_pending_cues).with_window(join::Window {
        live: s.live,
        window_s: s.window_s,
        max_cue_lead_s: s.max_cue_lead_s,
    });
    tracing::info!(configs = ?names, bundle = %st.manifest.bundle_id, "serving the pose pathway");
    while !shutdown::requested() {
        let mut progressed = false;
        while let Some(g) = scenes_in.pop() {
            st.scenes.insert(g);
            progressed = true;
        }
        // Offer what the queues hold; what belongs to a later recording stays there.
        while let Some(f) = frames_in.peek() {
            if join.offer_frame(f) == join::Offer::Later {
                break;
            }
            frames_in.pop();
            progressed = true;
        }
        while let Some(e) = pose_end_in.peek() {
            if join.offer_pose_end(e) == join::Offer::Later {
                break;
            }
            pose_end_in.pop();
            progressed = true;
        }
        progressed |= join.offer_parked();
        while let Some(q) = cues_in.peek() {
            if join.offer_cue(q) == join::Offer::Later {
                break;
            }
            cues_in.pop();
            progressed = true;
        }
        while let Some(e) = cues_end_in.peek() {
            if join.offer_cue_end(e) == join::Offer::Later {
                break;
            }
            cues_end_in.pop();
            progressed = true;
        }
        loop {
            let scenes = &st.scenes;
            let Some(step) = join.next(|r| scenes.get(r).is_some() || scenes.passed(r)) else {
                break;
            };
            progressed = true;
            match step {
                join::Step::Score(q) => {
                    if let (Some(rec), Some((m, layout))) = (join.recording(), join.motion()) {
                        st.score(rec, m, layout, &q)?;
                    }
                }
                join::Step::Skip(q, why) => {
                    // Expected after a restart (cues of the history older than its frames):
                    // fusion decides them without this pathway.
                    tracing::info!(reference = q.reference_id.as_str(), "not scored: {why}");
                }
                join::Step::RecordingDone { recording, scored } => {
                    tracing::debug!(%recording, scored, "recording done");
                    st.send_end(&recording, scored)?;
                }
                join::Step::StreamDone => {
                    let n = st.metrics.messages_out;
                    st.send_end(topics::END_OF_STREAM, n)?;
                    tracing::info!("end of the stream: every cue handled");
                }
            }
        }
        st.metrics.decode_errors =
            frames_in.decode_errors() + cues_in.decode_errors() + scenes_in.decode_errors();
        st.metrics.messages_in = frames_in.received() + cues_in.received();
        st.metrics.repeated = join.counts.repeated;
        st.metrics.dropped = join.counts.dropped();
        st.metrics.tick();
        if !progressed {
            inbox.wait(Duration::from_millis(200).min(st.metrics.heartbeat_period()));
        }
    }
    if join.counts != join::Counts::default() {
        // `dropped` and `repeated` are sums: which kind it was is here, once, in the stage's log.
        tracing::info!(counts = ?join.counts, "what came and was not used, by kind");
    }
    st.metrics.finish();
    Ok(())
}
