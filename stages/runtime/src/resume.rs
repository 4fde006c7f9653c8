//! Where a replay is, kept so that a respawned replay resumes there instead of starting over:
//! a position (a recording of the replay order, and the next item of it) in a small file of
//! the pipeline's state directory, mapped into memory. Saving is one 8-byte store into the
//! mapping (no system call per frame), which the kernel keeps when the process is killed: only
//! a crash of the machine loses it. A replay saves after each send, so a kill between the
//! send and the save sends that one item again, which readers count as a repeat.
//!
//! Beside the position it keeps the recording's schedule origin (the wall-clock time its
//! item 0 was due): a respawned replay keeps the original schedule, sending what fell due
//! while it was down at once and the rest on time, so after a fault the two replays are in
//! step again instead of one trailing the other by the outage for the rest of the recording.
//!
//! A batch run (speed 0) restarts differently: a fault there restarts every stage but the
//! scorer (the launcher's batch restart), and the replays go back to the first recording
//! that fusion has not decided whole ([`RecordingsDone`], [`Walk::rewind_to_undone`]), so
//! every restarted stage sees that recording from its first item and no decision depends on
//! what a killed process held in its queues.

use std::collections::HashSet;
use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use memmap2::MmapMut;

use crate::stage::{Metrics, sleep_until};

/// A place in a replay: the recording's index in the replay order and the next item (frame or
/// reference) of it to send. `item == len` means that recording's items are all sent and its
/// end mark is next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Position {
    pub recording: u64,
    pub item: u64,
}

impl Position {
    pub const START: Position = Position {
        recording: 0,
        item: 0,
    };

    /// Recordings up to 2^24 - 2 (a looped replay counts on through its passes), items up to
    /// 2^40 - 1 (a frame a millisecond for 34 years), in one word (so one store saves it).
    fn pack(self) -> Option<u64> {
        (self.recording < 0xFF_FFFF && self.item < (1 << 40))
            .then(|| ((self.recording + 1) << 40) | self.item)
    }

    fn unpack(v: u64) -> Option<Self> {
        let rec = v >> 40;
        (rec > 0).then(|| Position {
            recording: rec - 1,
            item: v & ((1 << 40) - 1),
        })
    }
}

/// A replay's walk over the replay order: `n` recordings, `passes` times (0: until stopped);
/// position `k` is recording `k % n` of pass `k / n`. Both replays walk it the same way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Walk {
    pub n: usize,
    pub passes: usize,
}

/// One recording of a [`Walk`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Step {
    /// The position's recording index (what [`Checkpoint::save`] keeps).
    pub k: usize,
    pub pass: usize,
    /// The recording's index in the replay order.
    pub index: usize,
    /// The first item to send (the resumed recording's saved item, else 0).
    pub first: usize,
    /// The recording the replay resumed in (its predecessor's schedule origin applies).
    pub resumed: bool,
}

impl Walk {
    /// The position after the last recording (the end of the stream).
    pub fn end(self) -> usize {
        match (self.n, self.passes) {
            (0, _) => 0,
            (_, 0) => usize::MAX,
            (n, p) => p.saturating_mul(n),
        }
    }

    /// The recordings from `from` on.
    pub fn from(self, from: Position) -> impl Iterator<Item = Step> {
        let start = from.recording as usize;
        let n = self.n.max(1);
        (start..self.end()).map(move |k| Step {
            k,
            pass: k / n,
            index: k % n,
            first: if k == start { from.item as usize } else { 0 },
            resumed: k == start,
        })
    }
}

impl Walk {
    /// Where a replay of a batch run resumes after a restart: the first recording up to
    /// `from`'s that fusion has not decided whole (`done` holds recording ids as `id(index,
    /// pass)` names them), from its first item; `from` itself when all of them are done.
    pub fn rewind_to_undone(
        self,
        from: Position,
        done: &HashSet<String>,
        id: impl Fn(usize, usize) -> String,
    ) -> Position {
        for step in self.from(Position::START) {
            if step.k as u64 > from.recording {
                break;
            }
            if !done.contains(&id(step.index, step.pass)) {
                return Position {
                    recording: step.k as u64,
                    item: 0,
                };
            }
        }
        from
    }
}

/// Fusion's log of the recordings it has decided every reference of (`fusion-done.txt` in the
/// state directory, one recording id per line, as the replays name them): what a batch run's
/// replays need not send again after a restart.
#[derive(Debug)]
pub struct RecordingsDone {
    file: Option<std::fs::File>,
    path: PathBuf,
}

/// Fusion's log of the references it decided, in the state directory: a respawned fusion
/// decides none of them again.
pub const FUSION_DECIDED_FILE: &str = "fusion-decided.txt";

impl RecordingsDone {
    pub const FILE: &str = "fusion-done.txt";

    /// The recordings done so far in `state_dir` (`""`: none kept, nothing done).
    pub fn read(state_dir: &str) -> Result<HashSet<String>, ResumeError> {
        if state_dir.is_empty() {
            return Ok(HashSet::new());
        }
        let path = Path::new(state_dir).join(Self::FILE);
        match std::fs::read_to_string(&path) {
            Ok(t) => Ok(t
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .map(String::from)
                .collect()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(HashSet::new()),
            Err(source) => Err(ResumeError::Io { path, source }),
        }
    }

    /// Opens the log in `state_dir` for appending (`""`: a log that keeps nothing).
    pub fn open(state_dir: &str) -> Result<Self, ResumeError> {
        let path = Path::new(state_dir).join(Self::FILE);
        if state_dir.is_empty() {
            return Ok(Self { file: None, path });
        }
        let io = |source| ResumeError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(state_dir).map_err(io)?;
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io)?;
        Ok(Self {
            file: Some(file),
            path,
        })
    }

    /// Notes recording `id` done (one write per line: a kill leaves whole lines).
    pub fn append(&mut self, id: &str) -> Result<(), ResumeError> {
        if let Some(f) = &mut self.file {
            f.write_all(format!("{id}\n").as_bytes())
                .map_err(|source| ResumeError::Io {
                    path: self.path.clone(),
                    source,
                })?;
        }
        Ok(())
    }
}

/// Errors of the position file.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("position {0:?} is beyond what the position file holds")]
    TooFar(Position),
}

/// A replay's position file (`<state dir>/<stage>.position`), or nothing without a state
/// directory.
#[derive(Debug)]
pub struct Checkpoint {
    map: Option<MmapMut>,
}

/// The file's first 8 bytes hold the packed position (0: none saved), the next 8 the schedule
/// origin in nanoseconds since the Unix epoch (0: none), the next 8 the recording (index + 1)
/// whose origin it is, all little-endian, and the last 8 [`FORMAT`].
const SIZE: u64 = 32;

/// This layout's tag: a file without it (another version's) holds no position this one reads.
const FORMAT: [u8; 8] = *b"PRPOS\0\0\x02";

/// What a predecessor left.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Saved {
    pub position: Position,
    /// When item 0 of the position's recording was due, if the predecessor paced it.
    pub origin: Option<SystemTime>,
}

impl Saved {
    /// The instant item 0 of the recording was due, as this process's clock sees it, if the
    /// predecessor left an origin and it is not in the future (a clock step backwards).
    pub fn origin_instant(&self) -> Option<Instant> {
        let behind = SystemTime::now().duration_since(self.origin?).ok()?;
        Instant::now().checked_sub(behind)
    }
}

/// The pacing of one recording of a replay: the item at `secs` seconds into the recording is
/// due at `t0 + secs / speed` (at speed 0 everything is due at once). Both replays pace by it,
/// so that after a fault they are in step again.
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    t0: Instant,
    speed: f64,
}

impl Schedule {
    /// Recording `k`'s schedule: its predecessor's `origin` when it resumes a paced recording
    /// (what fell due meanwhile goes at once), else the one on which `sent_up_to_s` seconds
    /// of it are due now. The origin is kept in `checkpoint` for a successor.
    pub fn start(
        k: usize,
        origin: Option<Instant>,
        sent_up_to_s: f64,
        speed: f64,
        checkpoint: &mut Checkpoint,
    ) -> Self {
        let now = Instant::now();
        let t0 = origin.unwrap_or_else(|| {
            if speed > 0.0 {
                now.checked_sub(Duration::from_secs_f64(sent_up_to_s.max(0.0) / speed))
                    .unwrap_or(now)
            } else {
                now
            }
        });
        if speed > 0.0 {
            checkpoint.save_origin(k as u64, t0);
        }
        Self { t0, speed }
    }

    /// Waits until the item at `secs` seconds is due, ticking the stage's metrics; false when
    /// the stage is asked to stop meanwhile.
    pub fn wait_for(&self, secs: f64, metrics: &mut Metrics) -> bool {
        if let Some(due) = self.due(secs)
            && !sleep_until(due, metrics)
        {
            return false;
        }
        !crate::shutdown::requested()
    }

    /// When the item at `secs` seconds is due (`None` at speed 0: at once).
    pub fn due(&self, secs: f64) -> Option<Instant> {
        (self.speed > 0.0).then(|| self.t0 + Duration::from_secs_f64(secs.max(0.0) / self.speed))
    }
}

/// Where a replay starts: its checkpoint (none without a state directory), and the position
/// and schedule origin its predecessor left (the start, and no origin, the first time).
#[derive(Debug)]
pub struct Resume {
    pub checkpoint: Checkpoint,
    pub from: Position,
    pub origin: Option<Instant>,
}

impl Resume {
    /// Opens `stage`'s position file in `state_dir` (`""`: none).
    pub fn open(state_dir: &str, stage: &str) -> Result<Self, ResumeError> {
        let (checkpoint, saved) = if state_dir.is_empty() {
            (Checkpoint::none(), None)
        } else {
            Checkpoint::open(Path::new(state_dir), stage)?
        };
        Ok(Self {
            checkpoint,
            origin: saved.as_ref().and_then(Saved::origin_instant),
            from: saved.map_or(Position::START, |f| f.position),
        })
    }

    /// In a batch run (`speed` 0), a replay restarted after a fault goes back to the first
    /// recording up to its position that fusion has not decided whole (fusion's log in
    /// `state_dir`; `id(index, pass)` names a recording of `walk` as the replays do). Nothing
    /// to do at another speed or on a first start. Whether it went back.
    pub fn rewind_for_batch(
        &mut self,
        state_dir: &str,
        speed: f64,
        walk: Walk,
        id: impl Fn(usize, usize) -> String,
    ) -> Result<bool, ResumeError> {
        if speed != 0.0 || self.from == Position::START {
            return Ok(false);
        }
        let back = walk.rewind_to_undone(self.from, &RecordingsDone::read(state_dir)?, id);
        if back == self.from {
            return Ok(false);
        }
        tracing::info!(
            recording = back.recording,
            was = self.from.recording,
            "batch run: going back to the first recording fusion has not decided whole"
        );
        self.from = back;
        Ok(true)
    }

    /// Whether a predecessor left a position to resume from.
    pub fn resumed(&self) -> bool {
        self.from != Position::START
    }
}

impl Checkpoint {
    /// No state directory: nothing is kept, a respawned replay starts over.
    pub fn none() -> Self {
        Self { map: None }
    }

    /// Opens (or creates) `<dir>/<stage>.position` and returns what was saved there, if
    /// anything.
    pub fn open(dir: &Path, stage: &str) -> Result<(Self, Option<Saved>), ResumeError> {
        let path = dir.join(format!("{stage}.position"));
        let io = |source| ResumeError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        if file.metadata().map_err(io)?.len() < SIZE {
            file.set_len(SIZE).map_err(io)?;
        }
        // SAFETY: the file is this pipeline run's own (its state directory, written by this
        // stage alone: one replay of each kind runs at a time, its predecessor is dead); no
        // other process truncates or writes it while it is mapped.
        let map = unsafe { MmapMut::map_mut(&file) }.map_err(io)?;
        let word = |at: usize| {
            let mut w = [0u8; 8];
            w.copy_from_slice(&map[at..at + 8]);
            u64::from_le_bytes(w)
        };
        let (ns, of) = (word(8), word(16));
        let ours = map[24..32] == FORMAT;
        if !ours && word(0) != 0 {
            tracing::warn!(path = %path.display(), "a position file of another version: starting over");
        }
        let saved = Position::unpack(if ours { word(0) } else { 0 }).map(|position| Saved {
            position,
            // Only the origin of the recording it is in (a kill between the end of one
            // recording and the start of the next leaves the last one's).
            origin: (ns != 0 && of == position.recording + 1)
                .then(|| UNIX_EPOCH.checked_add(Duration::from_nanos(ns)))
                .flatten(),
        });
        Ok((Self { map: Some(map) }, saved))
    }

    /// Saves that recording `k` of the replay order is done, its end mark sent: the next
    /// process starts at the next recording's first item.
    pub fn save_recording_done(&mut self, k: usize) -> Result<(), ResumeError> {
        self.save(Position {
            recording: k as u64 + 1,
            item: 0,
        })
    }

    /// Saves when item 0 of recording `recording` (its index in the replay order) is due
    /// (`at`, this process's clock): once per recording, when it starts.
    pub fn save_origin(&mut self, recording: u64, at: Instant) {
        let Some(map) = &mut self.map else {
            return;
        };
        let ago = Instant::now().saturating_duration_since(at);
        let ns = SystemTime::now()
            .checked_sub(ago)
            .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos().min(u64::MAX as u128) as u64);
        for (at, v) in [(8, ns), (16, recording.saturating_add(1))] {
            if let Some(slot) = map
                .get_mut(at..at + 8)
                .and_then(|s| <&mut [u8; 8]>::try_from(s).ok())
            {
                *slot = v.to_le_bytes();
            }
        }
    }

    /// Saves `pos` (one aligned 8-byte store; nothing with no state directory).
    pub fn save(&mut self, pos: Position) -> Result<(), ResumeError> {
        let Some(map) = &mut self.map else {
            return Ok(());
        };
        let v = pos.pack().ok_or(ResumeError::TooFar(pos))?;
        if map[24..32] != FORMAT {
            map[24..32].copy_from_slice(&FORMAT);
        }
        if let Some(slot) = map
            .get_mut(..8)
            .and_then(|s| <&mut [u8; 8]>::try_from(s).ok())
        {
            *slot = v.to_le_bytes();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_batch_replay_rewinds_to_the_first_recording_fusion_has_not_decided_whole() {
        let walk = Walk { n: 3, passes: 2 };
        let id = |index: usize, pass: usize| format!("r{index}#{pass}");
        let done: HashSet<String> = ["r0#0", "r1#0", "r2#0", "r1#1"]
            .into_iter()
            .map(String::from)
            .collect();
        let at = |recording, item| Position { recording, item };
        // In recording 4 (r1 of pass 1, done) with r0 of pass 1 not done: back to its start.
        assert_eq!(walk.rewind_to_undone(at(4, 17), &done, id), at(3, 0));
        // In recording 3 itself, not done: its first item.
        assert_eq!(walk.rewind_to_undone(at(3, 9), &done, id), at(3, 0));
        // Everything up to the position done: the position stands.
        assert_eq!(walk.rewind_to_undone(at(2, 5), &done, id), at(2, 5));
        // Nothing done: the start.
        assert_eq!(
            walk.rewind_to_undone(at(5, 1), &HashSet::new(), id),
            Position::START
        );
        // The end of the stream (past the last recording) with all done: the end.
        let all: HashSet<String> = (0..2).flat_map(|p| (0..3).map(move |i| id(i, p))).collect();
        assert_eq!(walk.rewind_to_undone(at(6, 0), &all, id), at(6, 0));
    }

    #[test]
    fn only_a_restarted_batch_replay_goes_back_to_what_fusion_has_not_decided() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_str().unwrap();
        let walk = Walk { n: 4, passes: 1 };
        let id = |i: usize, _: usize| format!("r{i}");
        let mut log = RecordingsDone::open(d).unwrap();
        log.append("r0").unwrap();
        // A first start stays at the start.
        let mut first = Resume::open(d, "pose-replay").unwrap();
        assert!(!first.rewind_for_batch(d, 0.0, walk, id).unwrap());
        assert_eq!(first.from, Position::START);
        first
            .checkpoint
            .save(Position {
                recording: 2,
                item: 40,
            })
            .unwrap();
        drop(first);
        // In real time a restart resumes where it was.
        let mut paced = Resume::open(d, "pose-replay").unwrap();
        assert!(!paced.rewind_for_batch(d, 1.0, walk, id).unwrap());
        assert_eq!(paced.from.recording, 2);
        drop(paced);
        // In a batch run it goes back to r1, the first not decided whole.
        let mut batch = Resume::open(d, "pose-replay").unwrap();
        assert!(batch.rewind_for_batch(d, 0.0, walk, id).unwrap());
        assert_eq!(
            batch.from,
            Position {
                recording: 1,
                item: 0
            }
        );
    }

    #[test]
    fn the_recordings_done_log_keeps_whole_lines_across_processes() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_str().unwrap();
        assert!(RecordingsDone::read(d).unwrap().is_empty());
        let mut log = RecordingsDone::open(d).unwrap();
        log.append("rec-a").unwrap();
        drop(log);
        let mut log = RecordingsDone::open(d).unwrap();
        log.append("rec-b#1").unwrap();
        let done = RecordingsDone::read(d).unwrap();
        assert_eq!(done.len(), 2);
        assert!(done.contains("rec-a") && done.contains("rec-b#1"));
        // Without a state directory nothing is kept.
        RecordingsDone::open("").unwrap().append("x").unwrap();
        assert!(RecordingsDone::read("").unwrap().is_empty());
    }

    #[test]
    fn a_saved_position_is_there_for_the_next_process_and_none_at_first() {
        let dir = tempfile::tempdir().unwrap();
        let (mut c, saved) = Checkpoint::open(dir.path(), "pose-replay").unwrap();
        assert_eq!(saved, None);
        c.save(Position {
            recording: 3,
            item: 1234,
        })
        .unwrap();
        drop(c);
        let (_, saved) = Checkpoint::open(dir.path(), "pose-replay").unwrap();
        assert_eq!(
            saved.map(|s| s.position),
            Some(Position {
                recording: 3,
                item: 1234
            })
        );
        // Another stage's file is its own.
        let (_, other) = Checkpoint::open(dir.path(), "speech-replay").unwrap();
        assert_eq!(other, None);
        // The start is a position too (distinct from "none saved").
        let (mut c, _) = Checkpoint::open(dir.path(), "x").unwrap();
        c.save(Position::START).unwrap();
        assert_eq!(
            Checkpoint::open(dir.path(), "x")
                .unwrap()
                .1
                .map(|s| s.position),
            Some(Position::START)
        );
    }

    const CHILD_DIR: &str = "POSEREFER_RESUME_TEST_DIR";

    /// As a child of the next test: saves a position, then dies at once (`abort`: no
    /// destructor, no flush, as a SIGKILL). On its own: the same save, read back.
    #[test]
    fn a_resume_starts_at_the_start_without_a_state_dir_and_where_the_last_one_was_with_it() {
        let none = Resume::open("", "pose-replay").unwrap();
        assert!(!none.resumed() && none.origin.is_none());
        let dir = tempfile::tempdir().unwrap();
        let state = dir.path().to_str().unwrap();
        let mut first = Resume::open(state, "pose-replay").unwrap();
        assert!(!first.resumed());
        let at = Position {
            recording: 2,
            item: 7,
        };
        first.checkpoint.save(at).unwrap();
        first.checkpoint.save_origin(2, Instant::now());
        drop(first);
        let again = Resume::open(state, "pose-replay").unwrap();
        assert!(again.resumed());
        assert_eq!(again.from, at);
        assert!(again.origin.is_some(), "the schedule origin is kept");
    }

    #[test]
    fn a_schedule_keeps_its_predecessors_origin_or_makes_what_was_sent_due_now() {
        let dir = tempfile::tempdir().unwrap();
        let (mut c, _) = Checkpoint::open(dir.path(), "p").unwrap();
        let close = |a: Instant, b: Instant| {
            let d = if a > b { a - b } else { b - a };
            d < Duration::from_millis(20)
        };
        // No origin: 2 s of the recording were sent, at speed 10 they were due 0.2 s ago.
        let before = Instant::now();
        let s = Schedule::start(1, None, 2.0, 10.0, &mut c);
        assert!(close(s.due(2.0).unwrap(), before));
        assert!(close(
            s.due(3.0).unwrap(),
            before + Duration::from_millis(100)
        ));
        // Its origin is kept for a successor (readable with a position in recording 1),
        // which resumes on it.
        c.save(Position {
            recording: 1,
            item: 5,
        })
        .unwrap();
        drop(c);
        let (mut c, saved) = Checkpoint::open(dir.path(), "p").unwrap();
        let origin = saved.and_then(|x| x.origin_instant());
        assert!(origin.is_some(), "{saved:?}");
        let resumed = Schedule::start(1, origin, 99.0, 10.0, &mut c);
        assert!(close(resumed.due(2.0).unwrap(), s.due(2.0).unwrap()));
        // Speed 0: everything at once, no origin kept.
        assert_eq!(Schedule::start(2, None, 5.0, 0.0, &mut c).due(1.0), None);
    }

    #[test]
    fn child_saves_and_dies() {
        let own = tempfile::tempdir().unwrap();
        let dir =
            std::env::var_os(CHILD_DIR).map_or_else(|| own.path().to_path_buf(), PathBuf::from);
        let (mut c, _) = Checkpoint::open(&dir, "p").unwrap();
        c.save(Position {
            recording: 4,
            item: 77,
        })
        .unwrap();
        if std::env::var_os(CHILD_DIR).is_some() {
            std::process::abort();
        }
        drop(c);
        assert_eq!(
            Checkpoint::open(&dir, "p")
                .unwrap()
                .1
                .map(|s| s.position.item),
            Some(77)
        );
    }

    #[test]
    fn a_save_survives_a_killed_process() {
        let dir = tempfile::tempdir().unwrap();
        let st = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "resume::tests::child_saves_and_dies", "--quiet"])
            .env(CHILD_DIR, dir.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .unwrap();
        assert!(!st.success(), "the child was to die");
        assert_eq!(
            Checkpoint::open(dir.path(), "p")
                .unwrap()
                .1
                .map(|s| s.position),
            Some(Position {
                recording: 4,
                item: 77
            })
        );
    }

    #[test]
    fn the_schedule_origin_is_kept_and_read_back_on_this_clock() {
        let dir = tempfile::tempdir().unwrap();
        let (mut c, _) = Checkpoint::open(dir.path(), "p").unwrap();
        let due = Instant::now() - Duration::from_secs(3);
        c.save_origin(1, due);
        c.save(Position {
            recording: 1,
            item: 5,
        })
        .unwrap();
        drop(c);
        let saved = Checkpoint::open(dir.path(), "p").unwrap().1.unwrap();
        let back = saved.origin_instant().unwrap();
        let off = if back > due { back - due } else { due - back };
        // What is off is the time between the two clocks' readings on each side (a loaded
        // machine may preempt between them); a wrong conversion is seconds off.
        assert!(off < Duration::from_millis(500), "{off:?} off");
        // Killed after recording 1 ended, before 2 began: 1's origin is not 2's.
        let (mut c, _) = Checkpoint::open(dir.path(), "p").unwrap();
        c.save(Position {
            recording: 2,
            item: 0,
        })
        .unwrap();
        drop(c);
        assert_eq!(
            Checkpoint::open(dir.path(), "p").unwrap().1.unwrap().origin,
            None
        );
        // A file with a position and no origin (an older file, or an unpaced replay).
        let (mut c, _) = Checkpoint::open(dir.path(), "q").unwrap();
        c.save(Position::START).unwrap();
        drop(c);
        assert_eq!(
            Checkpoint::open(dir.path(), "q").unwrap().1.unwrap().origin,
            None
        );
    }

    #[test]
    fn a_walk_resumes_mid_recording_and_goes_on_through_its_passes() {
        let w = Walk { n: 3, passes: 2 };
        let steps: Vec<(usize, usize, usize, usize, bool)> = w
            .from(Position {
                recording: 1,
                item: 7,
            })
            .map(|s| (s.k, s.pass, s.index, s.first, s.resumed))
            .collect();
        assert_eq!(
            steps,
            [
                (1, 0, 1, 7, true),
                (2, 0, 2, 0, false),
                (3, 1, 0, 0, false),
                (4, 1, 1, 0, false),
                (5, 1, 2, 0, false)
            ]
        );
        assert_eq!(w.end(), 6);
        assert_eq!(Walk { n: 0, passes: 0 }.from(Position::START).count(), 0);
        assert_eq!(
            Walk { n: 2, passes: 0 }
                .from(Position::START)
                .take(5)
                .count(),
            5
        );
    }

    #[test]
    fn positions_out_of_range_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (mut c, _) = Checkpoint::open(dir.path(), "p").unwrap();
        assert!(
            c.save(Position {
                recording: 0,
                item: 1 << 50
            })
            .is_err()
        );
    }
}
