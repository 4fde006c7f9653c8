//! What the project's tests share, written once:
//!
//! - [`paths`]: the repository, the target directory, the built `poserefer` program, and a
//!   cache of the tests' own (under `target/`, never the user's `~/.cache/poserefer`);
//! - [`fixture_dir`]: where a suite's shared fixture goes, so that it does not outlive the run
//!   by more than one;
//! - [`process`]: child processes with hard timeouts that are always reaped;
//! - [`python`]: a venv with iceoryx2, eclipse-zenoh and the repository's Python package, for
//!   the interoperability tests and foreign peers;
//! - [`require`]: a test whose environment is missing fails and says what is missing. Such
//!   tests are also marked `#[ignore = "needs ..."]`, so a plain `cargo test` lists them as
//!   ignored with the reason, and the README's test command (`-- --include-ignored`) runs them.
//!
//! It depends on no crate of the project, so any of them can take it as a dev-dependency.

pub mod fixture_dir;
pub mod paths;
pub mod process;
pub mod python;

pub use fixture_dir::shared_fixture_dir;
pub use paths::{bin_dir, poserefer, repo, target_dir, test_cache};
pub use process::{
    Output, Reaped, Stoppable, alive, descendants, placement_of, run, spawn_ready, try_run,
};

use std::time::{Duration, Instant};

/// The value of a probe of the test's environment, or a failure that names what the test needs
/// and why it is not there. Never a silent skip: a test that cannot set up fails.
pub fn require<T>(needs: &str, probe: Result<T, String>) -> T {
    match probe {
        Ok(v) => v,
        Err(why) => panic!("this test needs {needs}, which is not available here: {why}"),
    }
}

/// A free TCP port on loopback (bound, read, released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("no free port on loopback: {e}"))
}

/// Waits until `f` holds, polling every 20 ms, up to `timeout`.
pub fn eventually(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    f()
}

/// A namespace for one test's pipeline: unique on this host.
pub fn unique_pipeline(prefix: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("{prefix}-{}-{nanos:x}", std::process::id())
}

/// The sha256 of every file under `dir`, by relative path and content, in sorted order.
pub fn tree_hash(dir: &std::path::Path) -> String {
    poserefer_build_support::hash_files(dir, poserefer_build_support::files_under(dir))
}

/// Writes a small generator configuration into `dir`: the shipped one with one session and one
/// take per room (5 recordings) and `records` references, rooms renamed `FloorPlan3xx` when
/// `rename_rooms` (a dataset whose rooms a bundle never saw). Returns its path.
pub fn small_synth_config(
    dir: &std::path::Path,
    name: &str,
    records: usize,
    rename_rooms: bool,
) -> std::path::PathBuf {
    let shipped = repo().join("configs/synth.toml");
    let mut text =
        std::fs::read_to_string(&shipped).unwrap_or_else(|e| panic!("{}: {e}", shipped.display()));
    for (from, to) in [
        ("records = 4200", format!("records = {records}")),
        ("sessions = 8", "sessions = 1".into()),
        ("takes_per_room = 2", "takes_per_room = 1".into()),
    ] {
        assert!(
            text.contains(from),
            "{}: no `{from}` to shorten",
            shipped.display()
        );
        text = text.replace(from, &to);
    }
    if rename_rooms {
        text = text.replace("FloorPlan2", "FloorPlan3");
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    path
}

/// What a launcher's log says of another host's clock (`launch: clock of host HOST: +0.12 ms
/// against this host's ...`): the last offset it gave, in ms, and whether it warned.
pub fn clock_of_host(launcher_log: &str, host: &str) -> Option<(f64, bool)> {
    let key = format!("clock of host {host}: ");
    launcher_log.lines().rev().find_map(|l| {
        let rest = &l[l.find(&key)? + key.len()..];
        let ms: f64 = rest.split_whitespace().next()?.parse().ok()?;
        Some((ms, rest.contains("WARNING")))
    })
}
