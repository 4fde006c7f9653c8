//! The transport benchmark of the PoseRefer pipeline: `poserefer bench`
//! ([`transport::run`]) and its echo peer (`poserefer bus-peer`, [`peer::main`]), with the
//! drivers both ends share ([`drivers`]).
//!
//! This crate is used by the `poserefer` program and the cross-process tests only; no stage
//! links it. The peer runs as `poserefer bus-peer ...`: the benchmark starts the program it is
//! itself (`std::env::current_exe()`), so nothing beyond the one `poserefer` binary is needed.

pub mod drivers;
pub mod flood;
pub mod intruder;
pub mod peer;
pub mod plots;
pub mod report;
pub mod transport;

pub use poserefer_runtime::BusError;

/// A command that starts the echo peer: this program, `bus-peer`. It is only right when the
/// running program is `poserefer` (the benchmark and the tests run it so).
pub fn peer_command(exe: &std::path::Path) -> std::process::Command {
    let mut c = std::process::Command::new(exe);
    c.arg("bus-peer");
    c
}
