//! Two generations of the lifelong loop with the library API: a robot learns env1, the cloud
//! fuses its model into 1G, a second robot learns env2 from 1G, and the cloud fuses both into 2G.
//!
//! `cargo run --release -p lfrl-fusion --example two_generations` (about 10 s); writes the 2G
//! model to `two_generations/shared-2G.st` (a folder of its own, made if missing; a file already
//! there is refused, never overwritten).

use lfrl_fusion::{FusionConfig, FusionInput, NoObserver, fuse};
use lfrl_rl::{DqnConfig, EpsilonSchedule, EvalConfig, Start, TrainRequest, evaluate, train};
use lfrl_sim::{ArenaSpec, SimConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::path::Path::new("two_generations").join("shared-2G.st");
    if out.exists() {
        return Err(format!("{} exists; move it away to run the example again", out.display()).into());
    }
    let sim = SimConfig::default();
    let dqn = DqnConfig { total_timesteps: 60_000, ..DqnConfig::default() };
    let config = FusionConfig { samples: 20_000, ..FusionConfig::default() };

    // Generation 1: one private model, distilled into the first shared model.
    let env1 = ArenaSpec::builtin("env1").expect("built-in");
    let private1 = train(&TrainRequest::new(env1, sim.clone(), dqn.clone(), 1), &mut lfrl_rl::NoObserver)?.model;
    let g1 = fuse(&[FusionInput::new("env1.st", private1)], None, &config, &mut NoObserver)?;
    println!("1G: R2 {:.3}, action agreement {:.2}", g1.report.fit.r2, g1.report.fit.action_agreement);

    // Generation 2: a robot in env2 starts from 1G (parameter transfer, less exploration).
    let env2 = ArenaSpec::builtin("env2").expect("built-in");
    let request = TrainRequest {
        start: Start::Params { model: Box::new(g1.model.clone()), name: "shared-1G.st".into() },
        dqn: DqnConfig { epsilon: EpsilonSchedule::parameter_transfer(), ..dqn },
        ..TrainRequest::new(env2.clone(), sim.clone(), DqnConfig::default(), 2)
    };
    let private2 = train(&request, &mut lfrl_rl::NoObserver)?.model;
    let shared = FusionInput::new("shared-1G.st", g1.model);
    let g2 = fuse(&[FusionInput::new("env2.st", private2)], Some(&shared), &config, &mut NoObserver)?;
    for input in &g2.report.inputs {
        println!("  {}: mean confidence {:.4}, mean weight {:.3}", input.file, input.mean_entropy, input.mean_weight);
    }
    println!("2G: R2 {:.3}, generation {}", g2.report.fit.r2, g2.report.generation);

    // The shared model drives in both arenas without further training.
    let eval = EvalConfig { episodes: 20, score_episodes: 5, seed: 0 };
    for arena in [ArenaSpec::builtin("env1").expect("built-in"), env2] {
        let report = evaluate(&g2.model, &arena, &sim, &eval)?;
        println!("2G in {}: success {:.2}, score {:.0}", arena.name, report.success_rate, report.mean_score);
    }
    std::fs::create_dir_all(out.parent().expect("a folder"))?;
    g2.model.save(&out)?;
    println!("wrote {}", out.display());
    Ok(())
}
