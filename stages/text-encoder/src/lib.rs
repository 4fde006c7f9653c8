//! text-encoder: the text pathway as a process.
//!
//! Each cue's utterance goes through the frozen all-MiniLM-L6-v2 (behind the project's
//! embedding cache, the one training and `poserefer eval` use), then the text pathway of each
//! configuration served scores the candidates of the cue's recording (its scene graph).
//! Nothing here waits on the pose stream: a cue is scored as soon as its recording's scene is
//! known. A cue whose scene will not come (this stage joined after it) is skipped; fusion then
//! decides it from the pose pathway.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_method::model::TextEmbedder;
use poserefer_method::model::bundle::Manifest;
use poserefer_method::model::embed::MiniLmEmbedder;
use poserefer_method::model::serve::{self, Part, Reference, ServedPart};
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::marks::all_in;
use poserefer_runtime::scenes::Scenes;
use poserefer_runtime::settings::Flags;
use poserefer_runtime::stage::{CommonArgs, Endpoints, Metrics, id_text, name as stage, short};
use poserefer_runtime::{shutdown, topics};

pub const SHIPPED: &str = include_str!("../../../configs/stages/text-encoder.toml");

/// The stage's flags (`poserefer stage text-encoder --help`).
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// The configuration(s) whose text pathway to run.
    #[arg(long)]
    pub config: Option<String>,
    #[arg(long)]
    pub fold: Option<String>,
    #[arg(long)]
    pub model_dir: Option<PathBuf>,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub bundle: PathBuf,
    pub config: String,
    pub fold: String,
    pub model_dir: String,
    pub scene_wait_s: f64,
}

impl Args {
    fn flags(&self) -> Vec<(String, toml::Value)> {
        Flags::default()
            .text("bundle", self.bundle.as_ref().map(|d| d.display()))
            .text("config", self.config.as_ref())
            .text("fold", self.fold.as_ref())
            .text("model_dir", self.model_dir.as_ref().map(|d| d.display()))
            .into_vec()
    }
}

/// The bundle's manifest and the text part of each configuration `config` selects, for every
/// fold (at least one, at most what a TextScores carries).
pub fn load_text_parts(
    bundle: &std::path::Path,
    config: &str,
) -> anyhow::Result<(Manifest, Vec<ServedPart>)> {
    serve::load_parts(bundle, config, Part::Text, 1..=msg::MAX_CONFIGS)
        .with_context(|| format!("serving the bundle at {}", bundle.display()))
}

/// Where an utterance's embedding comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Embed {
    /// The project's embedding cache, computed on a miss (what the stage does).
    Cached,
    /// MiniLM itself every time (what a new utterance costs).
    Uncached,
}

/// One cue through the text pathway: each configuration's raw scores of the scene's
/// candidates.
#[derive(Debug, Clone)]
pub struct TextRows {
    pub rows: Vec<(String, Vec<f32>)>,
    pub objects: usize,
}

impl TextRows {
    /// The TextScores message of these rows, for reference `cue` under `bundle`.
    pub fn fill(&self, p: &mut msg::TextScores, cue: &msg::ReferenceCue, bundle: &str) {
        p.header.event_time_ns = cue.header.event_time_ns;
        p.reference_id = cue.reference_id;
        p.bundle_id.set_truncated(bundle);
        p.object_count = self.objects as u32;
        p.config_count = self.rows.len() as u32;
        for (c, (name, sc)) in self.rows.iter().enumerate() {
            p.configs[c] = short(name);
            p.scores[c][..self.objects].copy_from_slice(sc);
        }
    }
}

/// What the stage computes per cue, in one function so that `poserefer bench --stages` times
/// exactly this alone: the candidates' categories (embedding those the bundle never saw), the
/// utterance's embedding, then each configuration's text pathway. The inner error is a cue
/// that cannot be scored; the outer one a model that failed.
pub fn score_cue(
    served: &mut [ServedPart],
    categories: &mut serve::StageCategories,
    embedder: &MiniLmEmbedder,
    fold: Option<&str>,
    scene: &msg::SceneGraph,
    cue: &msg::ReferenceCue,
    embed: Embed,
) -> anyhow::Result<Result<TextRows, serve::ServeError>> {
    let rid = cue.reference_id.as_str();
    let objects = scene.objects();
    let names: Vec<&str> = objects.iter().map(|o| o.category.as_str()).collect();
    let cats = match categories.indices(&names, served, embedder) {
        Ok(c) => c,
        Err(e) => return Ok(Err(e)),
    };
    let one = |text: &str| -> anyhow::Result<Vec<f32>> {
        let text = [text];
        let v = match embed {
            Embed::Cached => embedder.embed(&text),
            Embed::Uncached => embedder
                .model
                .embed_batch(&text)
                .map(|e| e.into_iter().map(|e| e.vector).collect())
                .map_err(|e| e.to_string()),
        }
        .map_err(|e| anyhow::anyhow!("embedding {rid}: {e}"))?;
        Ok(v.into_iter().next().unwrap_or_default())
    };
    let u = one(cue.utterance.as_str())?;
    // The referring phrase, for anchored pathways only (each embedded alone, as offline):
    // empty when none reads it or the cue has none, and the part then anchors on the utterance.
    let phrase = cue.phrase.as_str().trim();
    let p = if !phrase.is_empty() && served.iter().any(|part| part.reads_phrase()) {
        one(phrase)?
    } else {
        Vec::new()
    };
    let room = scene.scene_id.as_str();
    let mut rows = Vec::with_capacity(served.len());
    for part in served.iter() {
        let sc = part
            .score(
                Reference {
                    room,
                    categories: &cats,
                },
                fold,
                &[],
                &u,
                &p,
            )
            .with_context(|| format!("{}: scoring {rid}", part.config.name))?;
        rows.push((part.config.name.clone(), sc));
    }
    Ok(Ok(TextRows {
        rows,
        objects: objects.len(),
    }))
}

/// How many cues that can be scored now (their recording's scene is here) are taken in from
/// the subscriber at most: the rest waits there, so a slow encoder paces the replays.
pub const READY_CUES: usize = 64;

/// How many cues wait at most, those whose recording's scene has not come yet included (about
/// 4.5 KB each). Those do not count against [`READY_CUES`]: a cue can come before its scene
/// (the speech replay ahead of the pose replay in a batch run), and cues waiting for a scene
/// must not keep out the cues of recordings whose scene is here. A batch run restarted from an
/// earlier recording sends the later scene again only once the earlier cues are decided.
pub const MAX_WAITING_CUES: usize = 4096;

/// Room for one more cue in `waiting`: when [`MAX_WAITING_CUES`] wait, the oldest of those
/// whose scene has not come is given up and returned (it would otherwise wait for ever, and
/// keep every later cue out).
pub fn make_room<C: std::ops::Deref<Target = msg::ReferenceCue>, T>(
    waiting: &mut VecDeque<(C, T)>,
    scenes: &Scenes,
) -> Option<C> {
    if waiting.len() < MAX_WAITING_CUES {
        return None;
    }
    let oldest_without_scene = waiting
        .iter()
        .position(|(c, _)| scenes.get(c.recording_id.as_str()).is_none())?;
    waiting.remove(oldest_without_scene).map(|(c, _)| c)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let Some(s) = args
        .common
        .settings::<Settings>(stage::TEXT_ENCODER, SHIPPED, args.flags())?
    else {
        return Ok(());
    };
    let (manifest, mut served) = load_text_parts(&s.bundle, &s.config)?;
    let names: Vec<String> = served.iter().map(|p| p.config.name.clone()).collect();
    // The bundle's categories, and those of real rooms it never saw, as they come.
    let mut categories = serve::StageCategories::new(&manifest);
    let model_dir = (!s.model_dir.is_empty()).then(|| PathBuf::from(&s.model_dir));
    let embedder = MiniLmEmbedder::provision(model_dir).context("provisioning all-MiniLM-L6-v2")?;
    if embedder.model_sha256() != manifest.minilm_sha256 && !manifest.minilm_sha256.is_empty() {
        tracing::warn!(
            model = embedder.model_sha256(),
            bundle = %manifest.minilm_sha256,
            "the MiniLM here differs from the one the bundle was trained with"
        );
    }
    let ends = Endpoints::open(stage::TEXT_ENCODER, &args.common.bus)?;
    let mut inbox = Inbox::new();
    let mut scenes_in = ends.subscribe(&mut inbox, topics::SCENE, 16)?;
    let mut cues_in = ends.subscribe(&mut inbox, topics::CUES, 64)?;
    let mut cues_end_in = ends.subscribe(&mut inbox, topics::CUES_END, 16)?;
    let mut scores = ends.publisher(topics::TEXT_SCORES)?;
    let mut scores_end = ends.publisher(topics::TEXT_SCORES_END)?;
    let mut metrics = Metrics::new(stage::TEXT_ENCODER, &ends);
    let mut scenes = Scenes::default();
    let fold = (!s.fold.is_empty()).then(|| s.fold.clone());
    let bundle = id_text(&manifest.bundle_id);
    // Cues in arrival order, each with when it came; the end marks are applied once every cue
    // before them is done.
    let mut waiting: VecDeque<(Box<msg::ReferenceCue>, Instant)> = VecDeque::new();
    let scene_wait = (s.scene_wait_s > 0.0).then(|| Duration::from_secs_f64(s.scene_wait_s));
    let mut scene_never_came = 0u64;
    let mut scored_in: std::collections::HashMap<String, u64> = Default::default();
    // The latest recording a cue came from and the latest cue's sequence: a recording's end
    // mark is passed on once every cue before it came.
    let mut latest: Option<String> = None;
    let mut cue_seq: Option<u64> = None;
    tracing::info!(configs = ?names, bundle = %manifest.bundle_id, "serving the text pathway");
    while !shutdown::requested() {
        let mut progressed = false;
        while let Some(g) = scenes_in.pop() {
            scenes.insert(g);
            progressed = true;
        }
        // Take cues in while fewer than READY_CUES of those waiting can be scored: the rest
        // stays in the subscriber's queue, so a slow encoder paces the replays.
        let mut ready = waiting
            .iter()
            .filter(|(c, _)| scenes.get(c.recording_id.as_str()).is_some())
            .count();
        while ready < READY_CUES {
            if let Some(gone) = make_room(&mut waiting, &scenes) {
                scene_never_came += 1;
                tracing::warn!(
                    reference = gone.reference_id.as_str(),
                    recording = gone.recording_id.as_str(),
                    total = scene_never_came,
                    waiting = MAX_WAITING_CUES,
                    "not scored: the oldest of the cues waiting for their recording's scene, given up so that others still come in"
                );
                progressed = true;
            }
            let Some(c) = cues_in.pop() else { break };
            if scenes.get(c.recording_id.as_str()).is_some() {
                ready += 1;
            }
            cue_seq = Some(c.header.sequence);
            let r = c.recording_id.as_str().to_string();
            if latest.as_deref().is_none_or(|l| r.as_str() > l) {
                latest = Some(r);
            }
            waiting.push_back((c, Instant::now()));
            progressed = true;
        }
        // Each recording's cues in order; a recording whose scene has not come waits, and the
        // others go on (a foreign source's cue for a recording it never described holds back
        // no one else's).
        let mut blocked: Vec<String> = Vec::new();
        let mut at = 0;
        while let Some((cue, came)) = waiting.get(at) {
            let rec = cue.recording_id.as_str().to_string();
            if blocked.contains(&rec) {
                at += 1;
                continue;
            }
            let Some(scene) = scenes.get(&rec) else {
                if scenes.passed(&rec) {
                    tracing::warn!(reference = cue.reference_id.as_str(), recording = %rec, "not scored: this stage never saw the recording's scene");
                    waiting.remove(at);
                    progressed = true;
                } else if scene_wait.is_some_and(|w| came.elapsed() > w) {
                    scene_never_came += 1;
                    tracing::warn!(reference = cue.reference_id.as_str(), recording = %rec, total = scene_never_came, "not scored: its recording's scene did not come within scene_wait_s");
                    waiting.remove(at);
                    progressed = true;
                } else {
                    blocked.push(rec);
                    at += 1;
                }
                continue;
            };
            let started = Instant::now();
            let scored = score_cue(
                &mut served,
                &mut categories,
                &embedder,
                fold.as_deref(),
                scene,
                cue,
                Embed::Cached,
            )?;
            match scored {
                Err(e) => {
                    tracing::error!(
                        reference = cue.reference_id.as_str(),
                        scene = scene.scene_id.as_str(),
                        "not scored: {e}"
                    )
                }
                Ok(rows) => {
                    scores.send_with(|p| rows.fill(p, cue, bundle.as_str()))?;
                    metrics.messages_out += 1;
                    *scored_in.entry(rec.clone()).or_default() += 1;
                }
            }
            metrics.record(started.elapsed());
            waiting.remove(at);
            progressed = true;
        }
        metrics.dropped = scene_never_came;
        // A recording's end mark is passed on once none of its cues waits any more.
        while let Some(e) = cues_end_in.peek() {
            let (r, next) = (e.recording_id.as_str().to_string(), e.next_sequence);
            if waiting
                .iter()
                .any(|(c, _)| c.recording_id.as_str() == r || r == topics::END_OF_STREAM)
            {
                break;
            }
            // Every cue before the mark has been taken (the mark can overtake them), or a
            // later recording's cue has (this stage joined late).
            let all_came =
                all_in(cue_seq, next) || latest.as_deref().is_some_and(|l| l > r.as_str());
            if !all_came {
                break;
            }
            cues_end_in.pop();
            let n = scored_in.remove(&r).unwrap_or(0);
            let next = scores.next_sequence();
            scores_end.send_with(|m| {
                m.recording_id = id_text(&r);
                m.frame_count = n;
                m.next_sequence = next;
            })?;
            progressed = true;
        }
        metrics.messages_in = cues_in.received();
        metrics.decode_errors = cues_in.decode_errors() + scenes_in.decode_errors();
        metrics.tick();
        if !progressed {
            inbox.wait(Metrics::HEARTBEAT);
        }
    }
    metrics.finish();
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use poserefer_messages::Text;

    fn cue(recording: &str, reference: usize) -> Box<msg::ReferenceCue> {
        let mut c = poserefer_messages::zeroed_box::<msg::ReferenceCue>();
        c.recording_id = Text::new(recording).unwrap();
        c.reference_id = Text::new(&format!("{recording}-{reference}")).unwrap();
        c
    }

    fn scene_of(recording: &str) -> Box<msg::SceneGraph> {
        let mut g = poserefer_messages::zeroed_box::<msg::SceneGraph>();
        g.scene_id = Text::new("FloorPlan209").unwrap();
        g.recording_id = Text::new(recording).unwrap();
        g
    }

    #[test]
    fn cues_waiting_for_a_scene_never_keep_out_those_whose_scene_is_here() {
        let mut scenes = Scenes::default();
        scenes.insert(scene_of("rec_1"));
        let mut waiting: VecDeque<(Box<msg::ReferenceCue>, ())> = VecDeque::new();
        // A later recording's cues came before its scene and fill every place.
        for k in 0..MAX_WAITING_CUES {
            assert!(
                make_room(&mut waiting, &scenes).is_none(),
                "room below the bound"
            );
            waiting.push_back((cue("rec_2", k), ()));
        }
        // The oldest of them is given up for a cue of a recording whose scene is here, ...
        let gone = make_room(&mut waiting, &scenes).unwrap();
        assert_eq!(gone.reference_id.as_str(), "rec_2-0");
        waiting.push_back((cue("rec_1", 0), ()));
        assert_eq!(waiting.len(), MAX_WAITING_CUES);
        // ... and never one whose scene is here.
        for (c, ()) in waiting.iter_mut().take(MAX_WAITING_CUES - 2) {
            *c = cue("rec_1", 1);
        }
        let gone = make_room(&mut waiting, &scenes);
        assert_eq!(gone.unwrap().reference_id.as_str(), "rec_2-4095");
        assert!(
            waiting
                .iter()
                .all(|(c, ())| c.recording_id.as_str() == "rec_1"),
            "only cues that can be scored are left"
        );
        // With every waiting cue scorable there is nothing to give up.
        waiting.push_back((cue("rec_1", 2), ()));
        assert_eq!(waiting.len(), MAX_WAITING_CUES);
        assert!(make_room(&mut waiting, &scenes).is_none());
    }
}
