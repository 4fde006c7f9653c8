//! The benchmarks of the PoseRefer pipeline, `poserefer bench` ([`sections::run`]): the
//! transports ([`transport`]) with their echo peer (`poserefer bus-peer`, [`peer::main`]) and
//! the drivers both ends share ([`drivers`]); each stage alone ([`stages`]); the pipeline as
//! processes ([`pipeline`]); what the observers cost it ([`observers`]).
//!
//! This crate is used by the `poserefer` program and the cross-process tests only; no stage
//! links it (it links the stages, whose per-item functions it times, and the launcher, which
//! starts the pipelines it measures; neither links it back). The peer runs as `poserefer
//! bus-peer ...`: the benchmark starts the program it is itself (`std::env::current_exe()`),
//! so nothing beyond the one `poserefer` binary is needed.

pub mod drivers;
pub mod flood;
pub mod intruder;
pub mod observers;
pub mod peer;
pub mod pipeline;
pub mod plots;
pub mod report;
pub mod sections;
pub mod stages;
pub mod transport;

pub use poserefer_runtime::BusError;

/// A command that starts the echo peer: this program, `bus-peer`. It is only right when the
/// running program is `poserefer` (the benchmark and the tests run it so).
pub fn peer_command(exe: &std::path::Path) -> std::process::Command {
    let mut c = std::process::Command::new(exe);
    c.arg("bus-peer");
    c
}
