//! The scene graphs a stage has seen, by recording: cues name their recording, and the scene
//! of a recording arrives (latched and reliable, before its first frame) on a topic of its
//! own.
//!
//! Many recordings share a room, and their scenes are the same objects: a stage keeps each
//! distinct scene once and, for every recording it has seen, which one it is. So however many
//! recordings of a few rooms come at once (a text-only replay at full speed sends every
//! motionless recording's scene before the first cue is scored), none is forgotten before its
//! cues are scored: the per-recording index is a few dozen bytes an entry, bounded by
//! [`MAX_RECORDINGS`], and the graphs by [`MAX_SCENES`].

use std::collections::{BTreeMap, VecDeque};

use poserefer_messages::SceneGraph;

/// How many distinct scene graphs (rooms, or a room whose objects changed) are kept.
pub const MAX_SCENES: usize = 64;
/// How many recordings' scenes are remembered (an index entry each), the oldest forgotten
/// first: days of live sessions, or every recording of a large dataset many times over.
pub const MAX_RECORDINGS: usize = 1 << 16;

/// The scenes seen, by recording.
#[derive(Debug, Default)]
pub struct Scenes {
    /// Distinct graphs, each under a key of its own; the least recently stored first.
    graphs: VecDeque<(u64, Box<SceneGraph>)>,
    /// Recording id -> the key of its graph.
    by_recording: BTreeMap<String, u64>,
    /// Recordings in the order they were stored, for the bound.
    order: VecDeque<String>,
    next_key: u64,
}

/// Whether two graphs hold the same room with the same objects (their recordings may differ).
fn same_scene(a: &SceneGraph, b: &SceneGraph) -> bool {
    a.scene_id == b.scene_id && a.objects() == b.objects()
}

impl Scenes {
    /// Keeps a scene for its recording (a newer one for the same recording replaces it).
    pub fn insert(&mut self, g: Box<SceneGraph>) {
        let recording = g.recording_id.as_str().to_string();
        let key = match self.graphs.iter().position(|(_, s)| same_scene(s, &g)) {
            Some(i) => {
                // Used again: now the most recent, and the copy that names this recording.
                let (k, _) = self.graphs.remove(i).unwrap_or((0, g.clone()));
                self.graphs.push_back((k, g));
                k
            }
            None => {
                let k = self.next_key;
                self.next_key += 1;
                self.graphs.push_back((k, g));
                while self.graphs.len() > MAX_SCENES {
                    if let Some((gone, _)) = self.graphs.pop_front() {
                        self.by_recording.retain(|_, k| *k != gone);
                    }
                }
                k
            }
        };
        if self.by_recording.insert(recording.clone(), key).is_none() {
            self.order.push_back(recording);
        }
        while self.by_recording.len() > MAX_RECORDINGS {
            match self.order.pop_front() {
                Some(old) => {
                    self.by_recording.remove(&old);
                }
                None => break,
            }
        }
        // Entries of recordings forgotten with an evicted graph leave `order` lazily.
        if self.order.len() > 2 * MAX_RECORDINGS {
            let known = &self.by_recording;
            self.order.retain(|r| known.contains_key(r));
        }
    }

    /// The scene of `recording`, if seen. Its `recording_id` may name another recording of
    /// the same room: callers take the room and the objects from it.
    pub fn get(&self, recording: &str) -> Option<&SceneGraph> {
        let key = self.by_recording.get(recording)?;
        self.graphs
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, g)| &**g)
    }

    /// Whether a scene of a recording after `recording` (replays go in the order of the ids)
    /// was seen: then the scene of `recording` will not come any more.
    pub fn passed(&self, recording: &str) -> bool {
        use std::ops::Bound::{Excluded, Unbounded};
        self.by_recording
            .range::<str, _>((Excluded(recording), Unbounded))
            .next()
            .is_some()
    }

    /// How many recordings' scenes are known.
    pub fn recordings(&self) -> usize {
        self.by_recording.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use poserefer_messages::{SceneObject, Text};

    fn scene(room: &str, recording: &str, objects: &[&str]) -> Box<SceneGraph> {
        let mut g = poserefer_messages::zeroed_box::<SceneGraph>();
        g.scene_id = Text::new(room).unwrap();
        g.recording_id = Text::new(recording).unwrap();
        for (i, id) in objects.iter().enumerate() {
            let mut o: SceneObject = poserefer_messages::zerocopy::FromZeros::new_zeroed();
            o.id = Text::new(id).unwrap();
            o.category = Text::new("chair").unwrap();
            o.size = [1.0, 1.0, 1.0];
            g.objects[i] = o;
        }
        g.object_count = objects.len() as u32;
        g
    }

    #[test]
    fn every_recording_of_a_few_rooms_keeps_its_scene_however_many_come() {
        let mut s = Scenes::default();
        // Far more recordings than the old bound of 32, over five rooms, all before any cue.
        for k in 0..500 {
            let room = format!("FloorPlan20{}", k % 5);
            s.insert(scene(
                &room,
                &format!("rec_{k:04}"),
                &["Chair_1", "Chair_2"],
            ));
        }
        assert_eq!(s.recordings(), 500);
        for k in 0..500 {
            let g = s.get(&format!("rec_{k:04}")).expect("its scene is kept");
            assert_eq!(g.scene_id.as_str(), format!("FloorPlan20{}", k % 5));
            assert_eq!(g.objects().len(), 2);
        }
        // Five rooms, five graphs.
        assert_eq!(s.graphs.len(), 5);
        assert!(s.passed("rec_0001"));
        assert!(!s.passed("rec_0499"));
        assert!(s.get("rec_9999").is_none());
    }

    #[test]
    fn a_room_whose_objects_changed_is_a_scene_of_its_own() {
        let mut s = Scenes::default();
        s.insert(scene("FloorPlan209", "a", &["Chair_1"]));
        s.insert(scene("FloorPlan209", "b", &["Chair_1", "Lamp_2"]));
        assert_eq!(s.get("a").map(|g| g.objects().len()), Some(1));
        assert_eq!(s.get("b").map(|g| g.objects().len()), Some(2));
        // The same recording again, with other objects: the newer one.
        s.insert(scene("FloorPlan209", "a", &["Chair_1", "Lamp_2"]));
        assert_eq!(s.get("a").map(|g| g.objects().len()), Some(2));
    }

    #[test]
    fn the_bounds_hold() {
        let mut s = Scenes::default();
        for k in 0..(MAX_SCENES + 10) {
            s.insert(scene(&format!("room{k}"), &format!("r{k:05}"), &["x"]));
        }
        assert_eq!(s.graphs.len(), MAX_SCENES);
        // The oldest rooms' recordings are forgotten with their graphs.
        assert!(s.get("r00000").is_none());
        assert!(s.get(&format!("r{:05}", MAX_SCENES + 9)).is_some());
        assert_eq!(s.recordings(), MAX_SCENES);
    }
}
