//! One file per subcommand: its clap arguments and its `run`.

pub mod download;
pub mod plan;
pub mod run;
pub mod score;
pub mod upload;
