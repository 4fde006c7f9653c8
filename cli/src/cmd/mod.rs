//! One module per subcommand.

pub mod data;
pub mod embed;
pub mod run;
pub mod synth;
