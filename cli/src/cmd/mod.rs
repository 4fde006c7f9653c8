//! One module per subcommand.

pub mod bench;
pub mod certs;
pub mod common;
pub mod ctl;
pub mod data;
pub mod embed;
pub mod eval;
pub mod faults;
pub mod launch;
pub mod observe;
pub mod realism;
pub mod replay;
pub mod reproduce;
pub mod run;
pub mod session;
pub mod show;
pub mod stage;
pub mod synth;
pub mod topic;
pub mod train;
pub mod vocab;
