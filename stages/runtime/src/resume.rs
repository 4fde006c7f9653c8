//! Where a replay is, kept so that a respawned replay resumes there instead of starting over:
//! a position (a recording of the replay order, and the next item of it) in a small file of
//! the pipeline's state directory, mapped into memory. Saving is one 8-byte store into the
//! mapping (no system call per frame), which the kernel keeps when the process is killed: only
//! a crash of the machine loses it. A replay saves after each send, so a kill between the
//! send and the save sends that one item again, which readers count as a repeat.

use std::fs::OpenOptions;
use std::path::{Path, PathBuf};

use memmap2::MmapMut;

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

    /// Recordings up to 2^16 - 1, items up to 2^48 - 1, in one word (so one store saves it).
    fn pack(self) -> Option<u64> {
        (self.recording < 0xFFFF && self.item < (1 << 48))
            .then(|| ((self.recording + 1) << 48) | self.item)
    }

    fn unpack(v: u64) -> Option<Self> {
        let rec = v >> 48;
        (rec > 0).then(|| Position {
            recording: rec - 1,
            item: v & ((1 << 48) - 1),
        })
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

/// The file's first 8 bytes hold the packed position (0: none saved), little-endian.
const SIZE: u64 = 8;

impl Checkpoint {
    /// No state directory: nothing is kept, a respawned replay starts over.
    pub fn none() -> Self {
        Self { map: None }
    }

    /// Opens (or creates) `<dir>/<stage>.position` and returns the position saved there, if
    /// any.
    pub fn open(dir: &Path, stage: &str) -> Result<(Self, Option<Position>), ResumeError> {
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
        let mut word = [0u8; 8];
        word.copy_from_slice(&map[..8]);
        let saved = Position::unpack(u64::from_le_bytes(word));
        Ok((Self { map: Some(map) }, saved))
    }

    /// Saves `pos` (one aligned 8-byte store; nothing with no state directory).
    pub fn save(&mut self, pos: Position) -> Result<(), ResumeError> {
        let Some(map) = &mut self.map else {
            return Ok(());
        };
        let v = pos.pack().ok_or(ResumeError::TooFar(pos))?;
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
            saved,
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
            Checkpoint::open(dir.path(), "x").unwrap().1,
            Some(Position::START)
        );
    }

    const CHILD_DIR: &str = "POSEREFER_RESUME_TEST_DIR";

    /// As a child of the next test: saves a position, then dies at once (`abort`: no
    /// destructor, no flush, as a SIGKILL). On its own: the same save, read back.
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
            Checkpoint::open(&dir, "p").unwrap().1.map(|p| p.item),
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
            Checkpoint::open(dir.path(), "p").unwrap().1,
            Some(Position {
                recording: 4,
                item: 77
            })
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
