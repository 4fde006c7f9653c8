//! What the two replays (`pose-replay`, `speech-replay`) share, declared once: their common
//! flags ([`ReplayArgs`]) and their common settings ([`ReplaySettings`], the keys both
//! `configs/stages/pose-replay.toml` and `configs/stages/speech-replay.toml` have). A replay
//! adds its own (speech-replay: `start_reference`) with [`ReplayArgs::settings_with`].
//!
//! A crate of its own rather than a module of the runtime: the settings name the dataset's
//! [`MotionNeed`], which the runtime (transport, no method) does not know.

use std::path::PathBuf;

use poserefer_method::dataset::MotionNeed;
use poserefer_runtime::settings::{Flags, SettingsError};
use poserefer_runtime::stage::CommonArgs;
use serde::de::DeserializeOwned;

/// The flags of both replays (`poserefer stage pose-replay --help`).
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The dataset directory.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// 1 = real time, 0 = as fast as the readers take it.
    #[arg(long)]
    pub speed: Option<f64>,
    /// Start at this recording.
    #[arg(long)]
    pub start_recording: Option<String>,
    /// Keep the replay's position here, and resume from it when started again.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
}

/// The settings of both replays (each key is explained in the shipped files).
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplaySettings {
    pub data: PathBuf,
    pub speed: f64,
    pub start_recording: String,
    pub recordings: usize,
    /// `required`: only recordings with motion. `optional`: also those without (a text-only
    /// pipeline).
    pub motion: MotionNeed,
    /// Times through the selection (0: until stopped).
    pub passes: usize,
    pub linger: bool,
    pub wait_for_readers_s: f64,
    pub state_dir: String,
}

impl ReplayArgs {
    /// The shared flags as setting overrides (a replay adds its own to them).
    pub fn flags(&self) -> Flags {
        Flags::default()
            .text("data", self.data.as_ref().map(|d| d.display()))
            .float("speed", self.speed)
            .text("start_recording", self.start_recording.as_ref())
            .text("state_dir", self.state_dir.as_ref().map(|d| d.display()))
    }

    /// The replay's resolved settings (shipped, `--settings`, `flags`, `--set`), or `None`
    /// after printing them for `--print-settings`.
    pub fn settings(
        &self,
        stage: &str,
        shipped: &str,
        flags: Flags,
    ) -> Result<Option<ReplaySettings>, SettingsError> {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct NoneOfItsOwn {}
        Ok(self
            .settings_with::<NoneOfItsOwn>(stage, shipped, flags, &[])?
            .map(|(s, _)| s))
    }

    /// [`Self::settings`] for a replay with settings of its own besides the shared ones: `O`,
    /// read from the keys `own`.
    pub fn settings_with<O: DeserializeOwned>(
        &self,
        stage: &str,
        shipped: &str,
        flags: Flags,
        own: &[&str],
    ) -> Result<Option<(ReplaySettings, O)>, SettingsError> {
        let Some(table) = self
            .common
            .settings::<toml::Table>(stage, shipped, flags.into_vec())?
        else {
            return Ok(None);
        };
        split(stage, table, own).map(Some)
    }
}

/// A replay's resolved settings table as the shared settings and its own (the keys `own`);
/// a key that is neither is refused, naming it.
pub fn split<O: DeserializeOwned>(
    stage: &str,
    mut table: toml::Table,
    own: &[&str],
) -> Result<(ReplaySettings, O), SettingsError> {
    let mut mine = toml::Table::new();
    for k in own {
        if let Some(v) = table.remove(*k) {
            mine.insert((*k).to_string(), v);
        }
    }
    let invalid = |e: toml::de::Error| SettingsError::Invalid {
        stage: stage.into(),
        what: "settings".into(),
        message: e.to_string(),
    };
    let shared = toml::Value::Table(table).try_into().map_err(invalid)?;
    let mine = toml::Value::Table(mine).try_into().map_err(invalid)?;
    Ok((shared, mine))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use clap::Parser;

    const POSE: &str = include_str!("../../../configs/stages/pose-replay.toml");
    const SPEECH: &str = include_str!("../../../configs/stages/speech-replay.toml");

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Own {
        start_reference: String,
    }

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        replay: ReplayArgs,
    }

    fn args(flags: &[&str]) -> ReplayArgs {
        Cli::parse_from(std::iter::once("replay").chain(flags.iter().copied())).replay
    }

    #[test]
    fn flags_and_sets_resolve_over_each_shipped_file() {
        let a = args(&["--speed", "0", "--data", "d", "--set", "recordings=3"]);
        let s = a.settings("pose-replay", POSE, a.flags()).unwrap().unwrap();
        assert_eq!(
            (s.speed, s.data, s.recordings, s.motion),
            (0.0, PathBuf::from("d"), 3, MotionNeed::Required)
        );
        let a = args(&["--set", "start_reference=r-1", "--set", "motion=optional"]);
        let (s, own): (ReplaySettings, Own) = a
            .settings_with("speech-replay", SPEECH, a.flags(), &["start_reference"])
            .unwrap()
            .unwrap();
        assert_eq!(
            (s.motion, own.start_reference.as_str()),
            (MotionNeed::Optional, "r-1")
        );
    }

    #[test]
    fn a_key_the_replay_does_not_have_is_refused_by_name() {
        // speech-replay's own key is not pose-replay's.
        let a = args(&["--set", "start_reference=r-1"]);
        let e = a
            .settings("pose-replay", POSE, a.flags())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("pose-replay") && e.contains("start_reference"),
            "{e}"
        );
        // A key of neither, in a table (as a `--settings` file adds it).
        let mut t: toml::Table = toml::from_str(SPEECH).unwrap();
        t.insert("no_such_key".into(), toml::Value::Integer(1));
        let e = split::<Own>("speech-replay", t, &["start_reference"])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("speech-replay") && e.contains("no_such_key"),
            "{e}"
        );
    }
}
