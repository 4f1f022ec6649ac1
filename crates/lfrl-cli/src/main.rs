//! `lfrl`: lifelong federated reinforcement learning for robot navigation.
//!
//! Only this crate knows argv, stdout, stderr and exit codes.

// The flags' doc comments are their `--help` text, written for a terminal: `[sim]` names a TOML
// table and `runs/<time>` a path, not links or HTML.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

use std::process::ExitCode;

use clap::error::ErrorKind;
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

mod args;
mod checkpoints;
mod cmd;
mod csv_rows;
mod experiment;
mod inputs;
mod interrupt;
mod live;
mod mcap_log;
mod metrics_log;
mod observer;
mod output;
mod plot;
mod progress;
mod run_dir;
mod store_input;
mod tensorboard;
mod training;

/// Lifelong federated reinforcement learning for robot navigation (Liu, Wang & Liu, 2019).
///
/// Robots learn navigation with DQN in simulated TurtleBot3 arenas and produce private
/// Q-networks, stored as safetensors files; the cloud fuses them into shared models (1G, 2G, ..)
/// that new robots transfer, as initial parameters or as a frozen feature extractor.
#[derive(Parser)]
#[command(name = "lfrl", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the built-in arenas (or print one as TOML, or draw one as PNG or SVG).
    Arenas(cmd::arenas::Args),
    /// Train private Q-networks with DQN, one per arena, in parallel.
    Train(cmd::train::Args),
    /// Evaluate a model greedily: success rate, SPL and score.
    Eval(cmd::eval::Args),
    /// Show a model file's metadata and layers.
    Inspect(cmd::inspect::Args),
    /// Fuse private models (and the current shared model) into the next shared model (Algorithm 2).
    Fuse(cmd::fuse::Args),
    /// Step one episode and print one JSON object per step.
    Rollout(cmd::rollout::Args),
    /// Train from a shared model: as initial parameters or as a frozen feature extractor.
    Transfer(cmd::transfer::Args),
    /// The paper's Fig. 6: the lifelong loop env1 -> 1G -> env2 -> 2G .. vs training from scratch (curves.png).
    #[command(after_help = format!("{}\n\n{}", experiment::INTERRUPT_HELP, experiment::SHARD_HELP))]
    Lifelong(cmd::lifelong::Args),
    /// Draw train runs' learning curves side by side, or an experiment folder's picture again, as PNG or SVG.
    Plot(cmd::plot::Args),
    /// Upload private models to a model store.
    Upload(cmd::upload::Args),
    /// Download a shared model (a generation) from a model store.
    Download(cmd::download::Args),
    /// The cloud: evolve the shared model in a store (once, or as Algorithm 1's loop), show its status.
    Cloud(cmd::cloud::Args),
    /// A robot's identity: `keygen` makes the ed25519 key pair that signs its uploads.
    Robot(cmd::robot::Args),
    /// Reproduce the paper's experiments: `table1` (Table 1) and `transfer` (Fig. 8).
    #[command(after_help = experiment::INTERRUPT_HELP)]
    Reproduce(cmd::reproduce::Args),
    /// Measure simulator and training speed on one core.
    Bench(cmd::bench::Args),
}

/// The command line: [`Cli`] with what its derive cannot say.
fn command() -> clap::Command {
    negative_numbers(Cli::command()).mut_subcommand("train", cmd::train::resume_conflicts)
}

/// `--exploration-fraction -1` reaches the flag's own check ("must be in (0, 1]") instead of
/// clap's "unexpected argument '-1'", for every flag of every subcommand.
fn negative_numbers(command: clap::Command) -> clap::Command {
    command.allow_negative_numbers(true).mut_subcommands(negative_numbers)
}

fn main() -> ExitCode {
    // `lfrl fuse --json | head` should end quietly when the pipe closes, as Unix tools do,
    // instead of panicking on the failed write.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let parsed = command().try_get_matches().and_then(|m| Cli::from_arg_matches(&m));
    let cli = match parsed {
        Ok(cli) => cli,
        Err(err) if !err.use_stderr() || err.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            err.exit() // --help, --version, or `lfrl` alone: the help text, as clap prints it
        }
        Err(err) => {
            eprintln!("error: {}", one_line(&err));
            return ExitCode::FAILURE;
        }
    };
    let result = match cli.command {
        Command::Arenas(args) => cmd::arenas::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Inspect(args) => cmd::inspect::run(args),
        Command::Fuse(args) => cmd::fuse::run(args),
        Command::Rollout(args) => cmd::rollout::run(args),
        Command::Transfer(args) => cmd::transfer::run(args),
        Command::Lifelong(args) => cmd::lifelong::run(args),
        Command::Reproduce(args) => cmd::reproduce::run(args),
        Command::Plot(args) => cmd::plot::run(args),
        Command::Upload(args) => cmd::upload::run(args),
        Command::Download(args) => cmd::download::run(args),
        Command::Cloud(args) => cmd::cloud::run(args),
        Command::Robot(args) => cmd::robot::run(args),
        Command::Bench(args) => cmd::bench::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) if err.downcast_ref::<interrupt::Interrupted>().is_some() => {
            eprintln!("{err:#}");
            ExitCode::from(interrupt::EXIT_CODE)
        }
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// A clap usage error as one line, like every other error: the message with its tips, without
/// the usage block and the `--help` hint.
fn one_line(err: &clap::Error) -> String {
    let text = err.render().to_string();
    let mut parts = Vec::new();
    for paragraph in text.split("\n\n") {
        let paragraph = paragraph.trim();
        if paragraph.starts_with("Usage:") || paragraph.starts_with("For more information") || paragraph.is_empty() {
            continue;
        }
        let words: Vec<&str> = paragraph.split_whitespace().collect();
        parts.push(words.join(" "));
    }
    let line = parts.join("; ");
    line.strip_prefix("error: ").unwrap_or(&line).to_string()
}

#[cfg(test)]
mod tests {
    use clap::error::ErrorKind;

    use super::command;

    fn parse(args: &[&str]) -> Result<clap::ArgMatches, clap::Error> {
        command().try_get_matches_from([&["lfrl"], args].concat())
    }

    /// clap's own checks of the flag groups (a flag declared twice, a conflict with a flag
    /// that is not there), which a release build skips.
    #[test]
    fn the_flag_groups_fit_together() {
        command().debug_assert();
    }

    #[test]
    fn resume_refuses_the_flags_of_a_new_run_by_their_groups() {
        let refused = [
            ["--steps", "5"],
            ["--env", "env1"],
            ["--laser-noise", "0.1"],
            ["--init", "a.st"],
            ["--keep-states", "10"],
            ["--eval-episodes", "3"],
            ["--robot", "r"],
        ];
        for flag in refused {
            let err = parse(&[&["train", "--resume", "d"], &flag[..]].concat()).unwrap_err();
            assert_eq!(err.kind(), ErrorKind::ArgumentConflict, "{flag:?}: {err}");
            let text = err.to_string();
            assert!(text.contains(&format!("'--resume <RUN_DIR>' cannot be used with '{}", flag[0])), "{text}");
        }
        let err = parse(&["train", "--resume", "d", "--force"]).unwrap_err();
        assert!(err.to_string().contains("cannot be used with '--force'"), "{err}");
        let allowed = ["--threads", "2", "--quiet", "--json", "--checkpoint-every", "5", "--live"];
        parse(&[&["train", "--resume", "d"], &allowed[..]].concat()).unwrap();
        let err = parse(&["train", "--steps", "5"]).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::MissingRequiredArgument, "{err}");
        let err = parse(&["transfer", "--from", "x.st"]).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::MissingRequiredArgument, "transfer needs --env: {err}");
        parse(&["transfer", "--from", "x.st", "--env", "env1", "--json", "-q", "--threads", "1"]).unwrap();
    }
}
