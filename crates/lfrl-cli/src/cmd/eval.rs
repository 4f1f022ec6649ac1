//! `lfrl eval`

use std::path::PathBuf;

use anyhow::Result;
use lfrl_rl::{EvalConfig, evaluate_observed};

use crate::args::{Flags, Json, McapOut, SimFlags};
use crate::mcap_log::{EvalRecorder, McapLog, RunInfo};

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print a JSON object: env, episodes, success_rate, collision_rate, \
    timeout_rate, mean_steps_to_goal, spl, mean_score (and score_episodes, seed, model)")))]
#[command(mut_arg("mcap", |arg| arg.help("Also record every episode (navigation, then score) in this MCAP file \
    (Foxglove: /tf, /scan, /arena, /arena/static, /robot/path, /log, /q, /reward, /episode)")))]
pub struct Args {
    /// Model file to evaluate.
    model: PathBuf,
    /// Arena: a built-in name or a TOML file [default: the arena the model was trained in,
    /// when it is built in].
    #[arg(long)]
    env: Option<String>,
    /// Navigation episodes (each ends at the first goal); as many training-style episodes give the score.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the first episode (episode i uses seed + i).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    sim: SimFlags,
    /// A run's config.toml: its [sim] settings (laser range, noise, ..) are the simulator's, as
    /// in training; --laser-noise and --step-limit override them.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    #[command(flatten)]
    json: Json,
    #[command(flatten)]
    mcap: McapOut,
}

pub fn run(args: Args) -> Result<()> {
    let sim = args.sim.checked(crate::run_dir::sim_config(args.config.as_deref())?)?;
    let config = EvalConfig { episodes: args.episodes, score_episodes: args.episodes, seed: args.seed };
    let mut flags = Flags::default();
    flags.set(true, "episodes", "--episodes");
    flags.set(true, "score_episodes", "--episodes");
    flags.set(true, "seed", "--seed");
    config.validate().map_err(|e| flags.rl(e))?;
    let given = args.env.as_deref().map(crate::inputs::load_arena).transpose()?;
    if let Some(path) = &args.mcap.mcap {
        crate::mcap_log::check_target(path, args.mcap.force, &[])?;
    }
    let model = crate::inputs::load_model(&args.model, &sim)?;
    let arena = match given {
        Some(arena) => arena,
        None => match lfrl_sim::ArenaSpec::builtin(&model.meta.arena) {
            Some(arena) => arena,
            None => anyhow::bail!(
                "{} was trained in arena {:?}, which is not built in: give it with --env FILE.toml",
                args.model.display(),
                model.meta.arena
            ),
        },
    };
    let mut log = match &args.mcap.mcap {
        Some(path) => {
            let info = RunInfo {
                command: "eval",
                arena: &arena,
                seed: args.seed,
                model_kind: model.meta.provenance.kind().unwrap_or("unrecorded"),
                generation: model.meta.provenance.generation(),
                sim_toml: toml::to_string(&sim)?,
            };
            Some(McapLog::new(path, &info)?)
        }
        None => None,
    };
    let report = match &mut log {
        Some(log) => {
            let mut recorder = EvalRecorder::new(log, true);
            let report = evaluate_observed(&model, &arena, &sim, &config, &mut recorder)?;
            if let Some(error) = recorder.error {
                return Err(error);
            }
            report
        }
        None => evaluate_observed(&model, &arena, &sim, &config, &mut ())?,
    };
    if let Some(log) = log {
        let path = args.mcap.mcap.as_deref().expect("a recording has a path");
        let size = log.finish()?;
        eprintln!("mcap               {} ({})", path.display(), lfrl_rl::human_bytes(size));
    }
    if args.json.json {
        let mut value = serde_json::to_value(&report)?;
        value["model"] = serde_json::Value::String(args.model.display().to_string());
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    println!("model              {}", args.model.display());
    println!("arena              {}", report.env);
    println!("episodes           {} (seeds {}-{})", report.episodes, args.seed, args.seed + (args.episodes as u64 - 1));
    println!("success rate       {:.3}", report.success_rate);
    println!("collision rate     {:.3}", report.collision_rate);
    println!("timeout rate       {:.3}", report.timeout_rate);
    match report.mean_steps_to_goal {
        Some(s) => println!("mean steps to goal {s:.1}"),
        None => println!("mean steps to goal - (no success)"),
    }
    println!("SPL                {:.3}", report.spl);
    println!("mean score         {:.1} over {} training-style episodes", report.mean_score, report.score_episodes);
    if let Some(req) = arena.score_requirement {
        println!("score requirement  {req:.0}");
    }
    Ok(())
}
