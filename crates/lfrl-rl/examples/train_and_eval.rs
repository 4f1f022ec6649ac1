//! Train a private model in `env1`, evaluate it greedily and save it: the library API end to end.
//!
//! ```text
//! cargo run --release -p lfrl-rl --example train_and_eval [SEED] [OUT.st]
//! ```
//!
//! SEED defaults to 1; OUT.st defaults to `env1.st` in the system's temporary folder.

use std::path::PathBuf;

use lfrl_rl::{DqnConfig, EvalConfig, MetricsReport, Start, TrainObserver, TrainRequest, evaluate, train};
use lfrl_sim::{ArenaSpec, SimConfig};

/// Prints one line per metrics report (every `metrics_interval` environment steps).
struct PrintProgress;

impl TrainObserver for PrintProgress {
    fn on_metrics(&mut self, m: &MetricsReport) {
        println!(
            "step {:>6}  episodes {:>4}  return(20) {:>8.1}  td_loss {:.4}  epsilon {:.3}  {:.0} steps/s",
            m.global_step, m.episodes, m.mean_return, m.td_loss, m.epsilon, m.sps
        );
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let seed: u64 = match args.next() {
        Some(text) => text.parse().map_err(|_| format!("SEED must be a non-negative integer, got {text:?}"))?,
        None => 1,
    };
    let out = args.next().map_or_else(|| std::env::temp_dir().join("env1.st"), PathBuf::from);

    // Train: the defaults are the CLI's; only the budget and the report interval change.
    let request = TrainRequest {
        arena: ArenaSpec::builtin("env1").expect("env1 is a built-in arena"),
        sim: SimConfig::default(),
        dqn: DqnConfig { total_timesteps: 40_000, metrics_interval: 10_000, ..DqnConfig::default() },
        seed,
        start: Start::Scratch,
    };
    let outcome = train(&request, &mut PrintProgress)?;
    println!("trained {} steps, {} episodes in {:.1} s", outcome.env_steps, outcome.episodes, outcome.wall_s);

    // Evaluate: 50 navigation episodes (each ends at the first goal) and 50 scored episodes.
    let config = EvalConfig { episodes: 50, score_episodes: 50, seed: 0 };
    let report = evaluate(&outcome.model, &request.arena, &request.sim, &config)?;
    println!(
        "success rate {:.2}  collision rate {:.2}  SPL {:.2}  mean score {:.1}",
        report.success_rate, report.collision_rate, report.spl, report.mean_score
    );

    // Save: safetensors with the metadata `lfrl inspect` shows.
    outcome.model.save(&out)?;
    println!("saved {}", out.display());
    Ok(())
}
