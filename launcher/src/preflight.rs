//! Before anything starts, every stage the launcher will start resolves its settings with the
//! arguments it will be started with (`poserefer stage NAME ... --print-settings`: the
//! shipped file, the launch file's `args`, the launch's flags and `--set`s, checked as the
//! stage checks them, without touching the bus). A stage that refuses them refuses the launch:
//! one line names the stage, the key and the reason, and nothing was started. Without it, a
//! refused setting was a crash loop: the stage exited, was restarted five times, and the
//! launch gave up.

use std::process::{Child, Stdio};

use crate::program::Program;

/// A stage's settings refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    pub stage: String,
    /// What the stage said (its error line, without the `error: STAGE: ` before it).
    pub reason: String,
}

/// Why the launch was refused before it started anything.
#[derive(Debug, thiserror::Error)]
pub enum PreflightError {
    #[error("{}; nothing was started", refusals.iter().map(|r| format!("{} refuses its settings: {}", r.stage, r.reason)).collect::<Vec<_>>().join("; "))]
    Refused { refusals: Vec<Refusal> },
    #[error("checking the settings of {stage}")]
    Run {
        stage: String,
        #[source]
        source: std::io::Error,
    },
}

/// One stage to check: its name and the arguments it will be started with.
#[derive(Debug, Clone, Copy)]
pub struct ToCheck<'a> {
    pub stage: &'a str,
    pub args: &'a [String],
}

/// Checks every stage's settings at once (each its own short process, all side by side).
pub fn check(program: &Program, stages: &[ToCheck<'_>]) -> Result<(), PreflightError> {
    let children: Vec<(&str, Child)> = stages
        .iter()
        .map(|s| {
            print_settings_command(program, s.stage, s.args, &[])
                .spawn()
                .map(|c| (s.stage, c))
                .map_err(|source| PreflightError::Run {
                    stage: s.stage.to_string(),
                    source,
                })
        })
        .collect::<Result<_, _>>()?;
    let mut refusals = Vec::new();
    for (stage, child) in children {
        let out = child
            .wait_with_output()
            .map_err(|source| PreflightError::Run {
                stage: stage.to_string(),
                source,
            })?;
        if !out.status.success() {
            refusals.push(Refusal {
                stage: stage.to_string(),
                reason: reason(stage, &String::from_utf8_lossy(&out.stderr), &out.status),
            });
        }
    }
    if refusals.is_empty() {
        Ok(())
    } else {
        Err(PreflightError::Refused { refusals })
    }
}

/// The stage's resolved settings (TOML) with `args` and the `--set`s `sets`, or what it said
/// when it refused them.
pub fn print_settings(
    program: &Program,
    stage: &str,
    args: &[String],
    sets: &[String],
) -> Result<String, String> {
    let out = print_settings_command(program, stage, args, sets)
        .output()
        .map_err(|e| format!("running {stage} --print-settings: {e}"))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
    }
}

fn print_settings_command(
    program: &Program,
    stage: &str,
    args: &[String],
    sets: &[String],
) -> std::process::Command {
    let mut cmd = program.stage(stage);
    cmd.args(args).arg("--print-settings");
    for kv in sets {
        cmd.arg("--set").arg(kv);
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd
}

/// The reason in a stage's stderr: its last `error: ` line (a stage prints one; clap's usage
/// errors start so too), without the stage's name before it; else its last line.
fn reason(stage: &str, stderr: &str, status: &std::process::ExitStatus) -> String {
    let lines: Vec<&str> = stderr
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let line = lines
        .iter()
        .rev()
        .find_map(|l| l.strip_prefix("error: "))
        .or_else(|| lines.last().copied());
    match line {
        Some(l) => l
            .strip_prefix(&format!("{stage}: "))
            .unwrap_or(l)
            .to_string(),
        None => format!("it exited with {status} and said nothing"),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::os::unix::process::ExitStatusExt;

    #[test]
    fn the_reason_is_the_stages_error_line_without_its_name() {
        let st = std::process::ExitStatus::from_raw(78 << 8);
        let stderr = "  WARN something first\nerror: fusion: setting \"report_period_s\": no such setting (settings: a, b)\n";
        assert_eq!(
            reason("fusion", stderr, &st),
            "setting \"report_period_s\": no such setting (settings: a, b)"
        );
        // clap's, for a flag the stage does not take (the launch file's `args`).
        let clap = "error: unexpected argument '--bogus' found\n\nUsage: poserefer stage fusion [OPTIONS]\n\nFor more information, try '--help'.\n";
        assert_eq!(
            reason("fusion", clap, &st),
            "unexpected argument '--bogus' found"
        );
        assert!(reason("fusion", "", &st).contains("said nothing"));
        let e = PreflightError::Refused {
            refusals: vec![
                Refusal {
                    stage: "fusion".into(),
                    reason: "setting \"x\": no such setting".into(),
                },
                Refusal {
                    stage: "scorer".into(),
                    reason: "setting \"y\": no such setting".into(),
                },
            ],
        }
        .to_string();
        assert_eq!(
            e,
            "fusion refuses its settings: setting \"x\": no such setting; scorer refuses its \
             settings: setting \"y\": no such setting; nothing was started"
        );
        assert_eq!(e.lines().count(), 1);
    }
}
