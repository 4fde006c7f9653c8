//! The launcher of the PoseRefer pipeline, as a library: `poserefer launch`, `ctl`, `faults`
//! and `replay` are thin commands over it, and a test can drive it with a program of its own
//! in place of the stages ([`Program`]).
//!
//! - [`file`]: launch files, read and validated (a bad one is refused, with what is wrong,
//!   before anything starts);
//! - [`launch`]: the launch itself: its plan (each stage's host and arguments), the check of
//!   every stage's settings before any starts ([`preflight`]), the processes, the status line,
//!   `ctl`'s commands, the external stages it waits for;
//! - [`supervise`]: the supervisor's decisions (restart, back-off, hold, give up, refuse a
//!   configuration, end the run; an external stage's presence) as a pure state machine;
//! - [`router`]: each host's Zenoh router and its access control; [`clocks`]: how far the
//!   other hosts' clocks are, from their stages' heartbeats;
//! - [`ctl`]: the commands `poserefer ctl` sends;
//! - [`faults`], [`replay`]: the orchestrations that launch a pipeline as a child (fault
//!   injection, a recording fed back in place of the replays);
//! - [`pinning`], [`program`], [`inputs`]: where a process runs, what program runs it, what the
//!   commands that launch a pipeline share; [`netns`]: two "hosts" on one machine, for
//!   `faults` across hosts and the tests.

pub mod clocks;
pub mod ctl;
pub mod faults;
pub mod file;
pub mod inputs;
pub mod launch;
pub mod netns;
pub mod pinning;
pub mod preflight;
pub mod program;
pub mod replay;
pub mod router;
mod state;
pub mod supervise;

pub use file::{FileError, LaunchFile, Problem};
pub use program::Program;
