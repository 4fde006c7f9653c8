//! Every iceoryx2 service name, iceoryx2 node name and Zenoh key expression of the project,
//! built here and nowhere else.
//!
//! All live under `poserefer/<namespace>/`: iceoryx2 names are global on a host and a Zenoh
//! key space is shared by every connected peer, so two pipelines (or two parallel tests) with
//! different namespaces never see each other's traffic.
//!
//! | what | name |
//! |---|---|
//! | iceoryx2 publish-subscribe service of a topic | `poserefer/<ns>/<topic>` |
//! | iceoryx2 event service that wakes the topic's subscribers | `poserefer/<ns>/<topic>/wake` |
//! | iceoryx2 event service on which subscribers answer a new publisher | `poserefer/<ns>/<topic>/attached` |
//! | iceoryx2 event service a late joiner rings for the latched sample | `poserefer/<ns>/<topic>/latch` |
//! | iceoryx2 node of a stage | `poserefer/<ns>/<stage>` |
//! | Zenoh key of a topic | `poserefer/<ns>/<topic>` |
//! | Zenoh liveliness token of a stage | `poserefer/<ns>/alive/<stage>` |
//!
//! Access control ([`crate::acl`]) names each topic's key and each stage's token exactly; no
//! rule covers the whole key space. [`crate::foreign`] writes these patterns out (with the
//! topics of [`topics::ALL`]) for the Python package.

use std::marker::PhantomData;
use std::sync::atomic::{AtomicU32, Ordering};

use poserefer_messages as msg;

/// The root of every name.
pub const ROOT: &str = "poserefer";

/// A name is not a valid namespace, topic or stage name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} {name:?}: use 1..=32 characters of a-z, 0-9, '-' and '_'")]
pub struct NameError {
    pub what: &'static str,
    pub name: String,
}

fn check(what: &'static str, name: &str) -> Result<(), NameError> {
    let ok = !name.is_empty()
        && name.len() <= 32
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(NameError {
            what,
            name: name.to_owned(),
        })
    }
}

/// A pipeline's namespace: one per pipeline instance (and one per test).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Namespace(String);

impl Namespace {
    /// A namespace from a configured name.
    pub fn new(name: &str) -> Result<Self, NameError> {
        check("namespace", name)?;
        Ok(Self(name.to_owned()))
    }

    /// A namespace no other process on the host uses: `<prefix>-<pid>-<counter>-<nanos>`
    /// (for tests and benchmarks). The prefix is cut to keep the name within 32 characters.
    pub fn unique(prefix: &str) -> Self {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let p: String = prefix
            .chars()
            .filter(|c| c.is_ascii_lowercase() || c.is_ascii_digit())
            .take(8)
            .collect();
        Self(format!("{p}-{}-{n}-{nanos:x}", std::process::id()))
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The iceoryx2 publish-subscribe service of `topic`.
    pub fn iox_service(&self, topic: &str) -> String {
        format!("{ROOT}/{}/{topic}", self.0)
    }

    /// The iceoryx2 event service that wakes `topic`'s subscribers.
    pub fn iox_wake(&self, topic: &str) -> String {
        format!("{ROOT}/{}/{topic}/wake", self.0)
    }

    /// The iceoryx2 event service on which `topic`'s subscribers tell a new publisher that
    /// they have attached to it.
    pub fn iox_attached(&self, topic: &str) -> String {
        format!("{ROOT}/{}/{topic}/attached", self.0)
    }

    /// The iceoryx2 event service a late subscriber of a latched `topic` rings.
    pub fn iox_latch(&self, topic: &str) -> String {
        format!("{ROOT}/{}/{topic}/latch", self.0)
    }

    /// The iceoryx2 node name of `stage`.
    pub fn iox_node(&self, stage: &str) -> String {
        format!("{ROOT}/{}/{stage}", self.0)
    }

    /// The prefix of every node name in this namespace.
    pub fn iox_node_prefix(&self) -> String {
        format!("{ROOT}/{}/", self.0)
    }

    /// The Zenoh key of `topic`.
    pub fn zenoh_key(&self, topic: &str) -> String {
        format!("{ROOT}/{}/{topic}", self.0)
    }

    /// The Zenoh liveliness token of `stage`.
    pub fn zenoh_alive(&self, stage: &str) -> String {
        format!("{ROOT}/{}/alive/{stage}", self.0)
    }

    /// All liveliness tokens of the namespace.
    pub fn zenoh_alive_all(&self) -> String {
        format!("{ROOT}/{}/alive/*", self.0)
    }

    /// The prefix of liveliness keys, to recover a stage name from a token's key.
    pub fn zenoh_alive_prefix(&self) -> String {
        format!("{ROOT}/{}/alive/", self.0)
    }
}

/// A stage name (`pose-replay`, `fusion`, ...).
pub fn check_stage(name: &str) -> Result<(), NameError> {
    check("stage", name)
}

/// A named, typed edge of the pipeline. `latched`: a late subscriber gets the last sample.
#[derive(Debug)]
pub struct Topic<M> {
    name: &'static str,
    latched: bool,
    lossy: bool,
    history: usize,
    _m: PhantomData<fn() -> M>,
}

impl<M> Clone for Topic<M> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<M> Copy for Topic<M> {}

impl<M> Topic<M> {
    /// A topic; the name must pass the same rule as namespaces (checked when a port is made).
    /// A reliable topic: a full subscriber queue holds the publisher back (no message is
    /// dropped), which is what gives replay at `--speed 0` its back-pressure.
    pub const fn new(name: &'static str) -> Self {
        Self {
            name,
            latched: false,
            lossy: false,
            history: 0,
            _m: PhantomData,
        }
    }

    /// The same topic, with its publishers keeping their last `n` messages for subscribers
    /// that come later: a respawned stage gets the recent past of its inputs (iceoryx2's
    /// publish-subscribe history on a host, Zenoh's advanced publisher cache between hosts,
    /// which also mends what a link that was down lost).
    pub const fn with_history(mut self, n: usize) -> Self {
        self.history = n;
        self
    }

    /// A latched topic (the scene graph): a late joiner gets the last message. It is
    /// reliable, as the data topics are: a scene that a reader has not taken yet holds its
    /// writer back instead of being overwritten, so every recording's scene reaches every
    /// reader before that recording's cues are scored, however many come at once (a
    /// text-only replay at full speed sends every motionless recording's scene together).
    pub const fn latched(name: &'static str) -> Self {
        Self {
            name,
            latched: true,
            lossy: false,
            history: 1,
            _m: PhantomData,
        }
    }

    /// A lossy topic (health, metrics): a full queue loses its oldest message instead of
    /// holding the publisher back, so a stalled reader never slows a stage down.
    pub const fn lossy(name: &'static str) -> Self {
        Self {
            name,
            latched: false,
            lossy: true,
            history: 0,
            _m: PhantomData,
        }
    }

    pub fn name(&self) -> &'static str {
        self.name
    }

    pub fn is_latched(&self) -> bool {
        self.latched
    }

    /// How many of its last messages a publisher keeps for subscribers that come later (a
    /// latched topic: 1).
    pub fn history(&self) -> usize {
        self.history
    }

    /// Whether a full queue drops the oldest message (the lossy topics: health, metrics).
    pub fn is_lossy(&self) -> bool {
        self.lossy
    }

    /// The same topic with another type parameter: for [`crate::erased`], which names the
    /// type again on the other side.
    pub(crate) const fn retype<T>(self) -> Topic<T> {
        Topic {
            name: self.name,
            latched: self.latched,
            lossy: self.lossy,
            history: self.history,
            _m: PhantomData,
        }
    }

    pub(crate) fn check(&self) -> Result<(), NameError> {
        check("topic", self.name)
    }
}

/// A topic's settings without its type parameter: for tables of every topic (the pipeline's
/// description for foreign clients, [`crate::foreign`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicInfo {
    pub name: &'static str,
    /// The versioned type name of its messages (`poserefer/PoseFrame/v1`).
    pub type_name: &'static str,
    /// Their kind in the header.
    pub kind: u16,
    /// Their size in bytes.
    pub size: usize,
    pub latched: bool,
    pub lossy: bool,
    pub history: usize,
}

impl<M: msg::Wire> Topic<M> {
    /// The topic's settings and message type, as plain data.
    pub const fn info(&self) -> TopicInfo {
        TopicInfo {
            name: self.name,
            type_name: M::TYPE_NAME,
            kind: M::KIND,
            size: core::mem::size_of::<M>(),
            latched: self.latched,
            lossy: self.lossy,
            history: self.history,
        }
    }
}

/// The pipeline's topics.
pub mod topics {
    use super::*;
    // Histories: what a respawned stage needs of its inputs' recent past. Frames: 1024 (34 s
    // at 30 fps, 1.7 s of wall time at speed 20), more than a restart takes (the launcher's
    // 0.1 s back-off and 0.1-0.3 s to start) plus the 1-3 s a reference's windows reach
    // back. Cues, scores, truth and decisions: 256 (minutes of references at any real-time
    // speed; at full speed a restart may outlast them). Marks: 64.
    pub const POSE_FRAMES: Topic<msg::PoseFrame> = Topic::new("pose-frames").with_history(1024);
    /// Latched, with the last 8 recordings' scenes: a respawned stage may still have cues of a
    /// recording before the one pose-replay is on (the replays do not keep step).
    pub const SCENE: Topic<msg::SceneGraph> = Topic::latched("scene").with_history(8);
    pub const CUES: Topic<msg::ReferenceCue> = Topic::new("cues").with_history(256);
    pub const GROUND_TRUTH: Topic<msg::GroundTruth> = Topic::new("ground-truth").with_history(256);
    pub const POSE_SCORES: Topic<msg::PoseScores> = Topic::new("pose-scores").with_history(256);
    pub const TEXT_SCORES: Topic<msg::TextScores> = Topic::new("text-scores").with_history(256);
    pub const DECISIONS: Topic<msg::Decision> = Topic::new("decisions").with_history(256);
    pub const END_OF_RECORDING: Topic<msg::EndOfRecording> = Topic::new("end-of-recording");
    /// pose-replay: no frame of the recording follows (`frame_count` frames were sent).
    pub const POSE_END: Topic<msg::EndOfRecording> = Topic::new("pose-end").with_history(64);
    /// speech-replay: no cue of the recording follows (`frame_count` counts the cues sent);
    /// the recording id [`END_OF_STREAM`] ends the replay.
    pub const CUES_END: Topic<msg::EndOfRecording> = Topic::new("cues-end").with_history(64);
    /// affordance: every cue of the recording that it saw has its pose scores.
    pub const POSE_SCORES_END: Topic<msg::EndOfRecording> =
        Topic::new("pose-scores-end").with_history(64);
    /// text-encoder: every cue of the recording that it saw has its text scores.
    pub const TEXT_SCORES_END: Topic<msg::EndOfRecording> =
        Topic::new("text-scores-end").with_history(64);
    /// fusion: every cue of the recording has its decision.
    pub const DECISIONS_END: Topic<msg::EndOfRecording> =
        Topic::new("decisions-end").with_history(64);
    pub const HEALTH: Topic<msg::StageHealth> = Topic::lossy("health");
    pub const METRICS: Topic<msg::StageMetrics> = Topic::lossy("metrics");
    /// `poserefer ctl` to the launcher, and its answers.
    pub const CONTROL: Topic<msg::Control> = Topic::new("control");
    pub const CONTROL_REPLY: Topic<msg::ControlReply> = Topic::lossy("control-reply");

    /// The recording id of the end-of-recording mark that ends a whole replay.
    pub const END_OF_STREAM: &str = "*";

    /// Every topic above, in that order (a test checks that the graph's are all here).
    pub const ALL: &[TopicInfo] = &[
        POSE_FRAMES.info(),
        SCENE.info(),
        CUES.info(),
        GROUND_TRUTH.info(),
        POSE_SCORES.info(),
        TEXT_SCORES.info(),
        DECISIONS.info(),
        END_OF_RECORDING.info(),
        POSE_END.info(),
        CUES_END.info(),
        POSE_SCORES_END.info(),
        TEXT_SCORES_END.info(),
        DECISIONS_END.info(),
        HEALTH.info(),
        METRICS.info(),
        CONTROL.info(),
        CONTROL_REPLY.info(),
    ];

    /// Each end-mark topic with the data topic whose messages its marks count
    /// (`EndOfRecording::next_sequence` is the data topic's next header sequence).
    pub const MARKS: &[(&str, &str)] = &[
        (POSE_END.name, POSE_FRAMES.name),
        (CUES_END.name, CUES.name),
        (POSE_SCORES_END.name, POSE_SCORES.name),
        (TEXT_SCORES_END.name, TEXT_SCORES.name),
        (DECISIONS_END.name, DECISIONS.name),
    ];

    /// The data topic whose messages the marks on `mark` count.
    pub fn closes(mark: &str) -> Option<&'static str> {
        MARKS.iter().find(|(m, _)| *m == mark).map(|(_, d)| *d)
    }

    /// A topic's settings by its name.
    pub fn info(name: &str) -> Option<TopicInfo> {
        ALL.iter().find(|t| t.name == name).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn namespaces_are_checked_and_unique() {
        assert!(Namespace::new("lab-1").is_ok());
        for bad in ["", "Lab", "a/b", "a*", "a b", &"x".repeat(33)] {
            assert!(Namespace::new(bad).is_err(), "{bad:?}");
        }
        let a = Namespace::unique("Test!");
        let b = Namespace::unique("Test!");
        assert_ne!(a, b);
        assert!(Namespace::new(a.as_str()).is_ok(), "{a:?}");
    }

    #[test]
    fn every_topic_is_listed_once_and_the_graph_names_only_listed_topics() {
        let mut names: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
        names.sort_unstable();
        let n = names.len();
        names.dedup();
        assert_eq!(names.len(), n, "a topic is listed twice");
        for t in topics::ALL {
            assert!(check("topic", t.name).is_ok(), "{}", t.name);
        }
        for (t, _, _) in crate::stage::GRAPH {
            assert!(
                topics::info(t).is_some(),
                "{t} is in the graph but not in topics::ALL"
            );
        }
        for (mark, data) in topics::MARKS {
            let (m, d) = (topics::info(mark), topics::info(data));
            assert_eq!(
                m.map(|m| m.type_name),
                Some("poserefer/EndOfRecording/v2"),
                "{mark}"
            );
            assert!(d.is_some(), "{data}");
        }
        assert_eq!(topics::closes("cues-end"), Some("cues"));
        let scene = topics::info("scene").unwrap_or_else(|| panic!("no scene"));
        assert_eq!(
            (scene.type_name, scene.latched, scene.lossy, scene.history),
            ("poserefer/SceneGraph/v2", true, false, 8)
        );
    }

    #[test]
    fn names_live_under_the_namespace() {
        let ns = Namespace::new("p1").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(ns.iox_service("scene"), "poserefer/p1/scene");
        assert_eq!(ns.zenoh_key("scene"), "poserefer/p1/scene");
        assert_eq!(ns.zenoh_alive("fusion"), "poserefer/p1/alive/fusion");
        assert!(ns.iox_node("fusion").starts_with(&ns.iox_node_prefix()));
    }
}
