//! The output flags: `--json`, `--quiet`, a model file's `--out`, and `--mcap` with its
//! `--force`. A command that says more about its output than the shared help text does so
//! with `#[command(mut_arg("json", ..))]`, keeping the flag itself declared here once.

use std::path::PathBuf;

/// `--json`: the result as JSON on stdout instead of text.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct Json {
    /// Print the result as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `--quiet` / `-q`: no progress bars on stderr.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct Quiet {
    /// No progress bars.
    #[arg(long, short)]
    pub quiet: bool,
}

/// `--out FILE.st` and its `--force`: the model file a command writes (`fuse`, `download`).
#[derive(clap::Args, Clone, Debug)]
pub struct ModelOut {
    /// Output model file; its folder must exist, and an existing file is kept unless --force.
    #[arg(long, value_name = "FILE.st")]
    pub out: PathBuf,
    /// Replace an existing --out file.
    #[arg(long)]
    pub force: bool,
}

/// `--mcap FILE.mcap` and its `--force` (`eval`, `rollout`).
#[derive(clap::Args, Clone, Debug)]
pub struct McapOut {
    /// Also record the episode in this MCAP file (Foxglove: /tf, /scan, /arena, /arena/static,
    /// /robot/path, /log, /q, /reward, /episode).
    #[arg(long, value_name = "FILE.mcap")]
    pub mcap: Option<PathBuf>,
    /// Replace an existing --mcap file.
    #[arg(long, requires = "mcap")]
    pub force: bool,
}
