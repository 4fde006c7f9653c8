//! The scene graphs a stage has seen, by recording: cues name their recording, and the scene
//! of a recording arrives (latched, before its first frame) on a topic of its own.

use std::collections::VecDeque;

use poserefer_messages::SceneGraph;

/// The last few recordings' scenes (bounded: the replays are at most a recording or two apart).
#[derive(Debug, Default)]
pub struct Scenes {
    by_recording: VecDeque<Box<SceneGraph>>,
}

/// How many recordings' scenes are kept.
pub const KEEP: usize = 32;

impl Scenes {
    /// Keeps a scene (a newer one for the same recording replaces it).
    pub fn insert(&mut self, g: Box<SceneGraph>) {
        self.by_recording
            .retain(|s| s.recording_id != g.recording_id);
        self.by_recording.push_back(g);
        while self.by_recording.len() > KEEP {
            self.by_recording.pop_front();
        }
    }

    /// The scene of `recording`, if seen.
    pub fn get(&self, recording: &str) -> Option<&SceneGraph> {
        self.by_recording
            .iter()
            .rev()
            .find(|s| s.recording_id.as_str() == recording)
            .map(|b| &**b)
    }

    /// Whether a scene of a recording after `recording` (replays go in the order of the ids)
    /// was seen: then the scene of `recording` will not come any more.
    pub fn passed(&self, recording: &str) -> bool {
        self.by_recording
            .iter()
            .any(|s| s.recording_id.as_str() > recording)
    }
}
