//! `poserefer stage NAME ...`: one stage of the pipeline as this process.
//!
//! The launcher starts every stage so, as its own process (`poserefer stage fusion ...`), so
//! one program is all a host needs: what `cargo run -p poserefer-cli` builds runs the whole
//! pipeline. A stage can be started by hand the same way; `poserefer stage NAME --help` lists
//! its flags, and its settings are in `configs/stages/<NAME>.toml`.

use std::process::ExitCode;

use poserefer_runtime::settings::SettingsError;
use poserefer_runtime::stage::exit_code_of;

/// The stages, by the names the launch files and `ctl` use.
#[derive(Debug, clap::Subcommand)]
pub enum Stage {
    /// Replays a dataset's motion as PoseFrames (and each recording's scene graph).
    PoseReplay(poserefer_pose_replay::Args),
    /// Replays a dataset's references as ReferenceCues (and the ground truth, for scoring).
    SpeechReplay(poserefer_speech_replay::Args),
    /// Angular affordance and the pose pathway: PoseScores per reference.
    Affordance(poserefer_affordance::Args),
    /// MiniLM and the text pathway: TextScores per reference.
    TextEncoder(poserefer_text_encoder::Args),
    /// z-normalisation, the gate, and one Decision per reference.
    Fusion(poserefer_fusion::Args),
    /// Scores decisions against the ground truth; writes every decision.
    Scorer(poserefer_scorer::Args),
    /// Writes every topic to an MCAP file and serves the live view (Foxglove).
    Recorder(poserefer_recorder::Args),
}

/// Runs the stage; the caller prepared the process (`stage::prepare_process`). Settings the
/// stage refuses end it with `EXIT_CONFIG` (78), which the launcher never restarts.
pub fn run(stage: Stage) -> ExitCode {
    exit_code_of(|| {
        let ran = match stage {
            Stage::PoseReplay(a) => poserefer_pose_replay::run(a),
            Stage::SpeechReplay(a) => poserefer_speech_replay::run(a),
            Stage::Affordance(a) => poserefer_affordance::run(a),
            Stage::TextEncoder(a) => poserefer_text_encoder::run(a),
            Stage::Fusion(a) => poserefer_fusion::run(a),
            Stage::Scorer(a) => poserefer_scorer::run(a),
            Stage::Recorder(a) => poserefer_recorder::run(a),
        };
        ran.map_err(boxed)
    })
}

/// A stage's error as the runtime's runner takes it: a refusal of its settings stays one (so
/// the runner exits with `EXIT_CONFIG`), any other keeps its chain of causes.
fn boxed(e: anyhow::Error) -> Box<dyn std::error::Error + Send + Sync> {
    match e.downcast::<SettingsError>() {
        Ok(refused) => Box::new(refused),
        Err(e) => e.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Subcommand;

    /// Every stage the runtime knows has a subcommand of that name, and no other exists.
    #[test]
    fn the_subcommands_are_the_runtime_stage_names() {
        let cmd = Stage::augment_subcommands(clap::Command::new("stage"));
        let mut names: Vec<&str> = cmd.get_subcommands().map(|c| c.get_name()).collect();
        names.sort_unstable();
        let mut want = poserefer_runtime::stage::name::ALL.to_vec();
        want.sort_unstable();
        assert_eq!(names, want);
    }
}
