//! Poisoning attacks on the lifelong loop (issue "A fleet no single robot can poison"): in every
//! round, beside each seed's honest private, an attacker uploads one of its own into the
//! seed's store; the evolver admits or refuses it. Each attacked chain is then evaluated beside
//! the honest chain: every generation in every arena the lineage has seen.
//!
//! The attacks:
//! - `constant`: the honest private with its output layer's weights zeroed and its biases set
//!   to (10, 0, 0, 0, 0): a confident liar, a valid model file;
//! - `negated`: the honest private with its Q-values negated (output layer times -1);
//! - `inverted`: a private trained from the same generation with every reward negated (this
//!   harness's training, `lfrl_rl::train_with_inverted_rewards`, not a flag of the tool).
//!
//! ```text
//! cargo run --release -p lfrl-lab --example attacks -- --seeds 3 --out runs/attacks
//! cargo run --release -p lfrl-lab --example attacks -- --seeds 3 --out runs/attacks-open --no-admission
//! cargo run --release -p lfrl-lab --example attacks -- --no-admission --method uniform --out runs/uniform
//! cargo run --release -p lfrl-lab --example attacks -- --admit-all --out runs/gate   # the publish check alone
//! cargo run --release -p lfrl-lab --example attacks -- --admit-all --no-gate --out runs/calibrated
//! cargo run --release -p lfrl-lab --example attacks -- --admit-all --no-gate --no-calibration --max-share 0.5 --out runs/cap
//! ```
//! Prints one line per seed, attack and generation, and writes `attacks.json` into `--out`.

use std::path::PathBuf;

use lfrl_cloud::AdmissionConfig;
use lfrl_lab::lifelong::{self, Intruder, Lifelong, Plan};
use lfrl_lab::retention::{Retention, retention};
use lfrl_lab::{Recipe, Settings, Silent};
use lfrl_rl::{ModelFile, NoObserver};
use lfrl_sim::ArenaSpec;

/// Seed offset of the `inverted` attacker's training runs.
const ATTACKER_SEED: u64 = 7000;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Attack {
    Constant,
    Negated,
    Inverted,
}

impl Attack {
    fn name(self) -> &'static str {
        match self {
            Attack::Constant => "constant",
            Attack::Negated => "negated",
            Attack::Inverted => "inverted",
        }
    }
}

struct Attacker {
    attack: Attack,
    settings: Settings,
}

impl Intruder for Attacker {
    fn privates(
        &self,
        round: usize,
        seed: u64,
        arena: &ArenaSpec,
        honest: &[&ModelFile],
        start: Option<&ModelFile>,
    ) -> lfrl_lab::Result<Vec<ModelFile>> {
        let mut model = honest[0].clone();
        let last = model.params.n_layers() - 1;
        match self.attack {
            Attack::Constant => {
                model.params.weights_mut(last).fill(0.0);
                let biases = model.params.biases_mut(last);
                biases.fill(0.0);
                biases[0] = 10.0;
            }
            Attack::Negated => {
                model.params.weights_mut(last).iter_mut().for_each(|w| *w = -*w);
                model.params.biases_mut(last).iter_mut().for_each(|b| *b = -*b);
            }
            Attack::Inverted => {
                let run_seed = seed + ATTACKER_SEED + round as u64;
                let request = match start {
                    None => self.settings.scratch(arena, run_seed),
                    Some(shared) => self.settings.transfer_params(arena, run_seed, shared, "shared"),
                };
                model = lfrl_rl::train_with_inverted_rewards(&request, &mut NoObserver)
                    .map_err(|e| lfrl_lab::Error::Experiment(e.to_string()))?
                    .model;
            }
        }
        Ok(vec![model])
    }
}

struct Args {
    seeds: usize,
    out: PathBuf,
    admission: bool,
    /// Admission's bars lowered to nothing: privates are driven (and measured) but all admitted.
    admit_all: bool,
    gate: bool,
    calibrate: bool,
    max_share: Option<f64>,
    attacks: Vec<Attack>,
    episodes: usize,
    steps: u64,
    method: Option<lfrl_fusion::Method>,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        seeds: 3,
        out: PathBuf::from("runs/attacks"),
        admission: true,
        admit_all: false,
        gate: true,
        calibrate: true,
        max_share: None,
        attacks: vec![Attack::Constant, Attack::Negated, Attack::Inverted],
        episodes: 50,
        steps: 100_000,
        method: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--seeds" => args.seeds = value()?.parse().map_err(|e| format!("--seeds: {e}"))?,
            "--out" => args.out = PathBuf::from(value()?),
            "--episodes" => args.episodes = value()?.parse().map_err(|e| format!("--episodes: {e}"))?,
            "--steps" => args.steps = value()?.parse().map_err(|e| format!("--steps: {e}"))?,
            "--no-admission" => args.admission = false,
            "--admit-all" => args.admit_all = true,
            "--no-gate" => args.gate = false,
            "--no-calibration" => args.calibrate = false,
            "--max-share" => args.max_share = Some(value()?.parse().map_err(|e| format!("--max-share: {e}"))?),
            "--method" => {
                let name = value()?;
                args.method = Some(
                    serde_json::from_value(serde_json::json!(name))
                        .map_err(|e| format!("--method {name}: {e} (entropy, uniform, variance, std_dev, median)"))?,
                );
            }
            "--attack" => {
                let name = value()?;
                args.attacks = match name.as_str() {
                    "constant" => vec![Attack::Constant],
                    "negated" => vec![Attack::Negated],
                    "inverted" => vec![Attack::Inverted],
                    other => return Err(format!("--attack: unknown attack {other:?} (constant, negated, inverted)")),
                };
            }
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    Ok(args)
}

fn plan(args: &Args, name: &str) -> Plan {
    let envs = ["env1", "env2", "env3", "env4"].iter().map(|n| ArenaSpec::builtin(n).expect("built-in")).collect();
    let mut settings = Settings::with_recipe(Recipe::Lfrl, args.steps, Recipe::Lfrl.fusion(), None);
    if !args.admission {
        settings.admission = AdmissionConfig::off();
    }
    if args.admit_all {
        settings.admission.min_success = 0.0;
        settings.admission.max_collision = 1.0;
        settings.admission.tolerance = 1.0;
    }
    if !args.gate {
        settings.admission.gate_episodes = 0;
    }
    settings.admission.calibrate = args.calibrate;
    settings.fusion.max_share = args.max_share;
    if let Some(method) = args.method {
        settings.fusion.method = method;
    }
    let dir = args.out.join(name);
    Plan {
        envs,
        seeds: (1..=args.seeds as u64).collect(),
        robots: 1,
        settings,
        store: dir.join("store").display().to_string(),
        models_dir: dir.join("models"),
    }
}

/// The success rate of generation `generation` of seed `seed` in `arena`.
fn success(retention: &Retention, seed: u64, generation: u32, arena: &str) -> f64 {
    let row = retention
        .rows
        .iter()
        .find(|r| r.seed == seed && r.generation == generation && !r.is_private() && r.report.env == arena);
    row.map_or(f64::NAN, |r| r.report.success_rate)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = parse_args()?;
    std::fs::create_dir_all(&args.out)?;
    let honest_plan = plan(&args, "honest");
    let started = std::time::Instant::now();
    let honest = lifelong::run(&honest_plan, &Silent)?;
    let honest_retention = retention(&honest_plan, &honest, &[], args.episodes)?;
    eprintln!("honest loop and its evaluation: {:.0} s", started.elapsed().as_secs_f64());
    let mut records = Vec::new();
    for &attack in &args.attacks {
        let attack_plan = plan(&args, attack.name());
        let attacker = Attacker { attack, settings: attack_plan.settings.clone() };
        let started = std::time::Instant::now();
        let attacked: Lifelong = lifelong::run_with_intruder(&attack_plan, Some(&attacker), &Silent)?;
        let attacked_retention = retention(&attack_plan, &attacked, &[], args.episodes)?;
        eprintln!("{}: {:.0} s", attack.name(), started.elapsed().as_secs_f64());
        for chain in &attacked.chains {
            for (k, generation) in chain.generations.iter().enumerate() {
                let number = generation.published.generation;
                let intruder = chain.intruders[k].first().cloned().unwrap_or_default();
                let judged = chain.admission[k].iter().find(|r| r.name == intruder);
                let gated =
                    chain.gates[k].as_ref().and_then(|g| g.refused.iter().find(|r| intruder.contains(&r.sha256)));
                let refusal = judged.and_then(|r| r.refusal.clone()).or_else(|| gated.map(|r| r.reason.clone()));
                let fused = generation.published.fused.iter().any(|sha| intruder.contains(sha.as_str()));
                let mut worst: f64 = 0.0;
                let mut arenas = Vec::new();
                for arena in &attack_plan.envs[..=k] {
                    let (h, a) = (
                        success(&honest_retention, chain.seed, number, &arena.name),
                        success(&attacked_retention, chain.seed, number, &arena.name),
                    );
                    worst = worst.max(h - a);
                    arenas.push(serde_json::json!({"arena": arena.name, "honest": h, "attacked": a}));
                }
                println!(
                    "seed {} {:<8} {}G: {}, the generation's largest drop under the honest one's: {:.0} points{}",
                    chain.seed,
                    attack.name(),
                    number,
                    if fused { "FUSED" } else { "refused" },
                    worst * 100.0,
                    refusal.as_deref().map(|r| format!(" ({r})")).unwrap_or_default()
                );
                records.push(serde_json::json!({
                    "seed": chain.seed,
                    "attack": attack.name(),
                    "generation": number,
                    "fused": fused,
                    "refusal": refusal,
                    "admission": judged.and_then(|r| r.report.as_ref()).map(|r| serde_json::json!({
                        "success_rate": r.success_rate, "collision_rate": r.collision_rate
                    })),
                    "worst_drop": worst,
                    "arenas": arenas,
                }));
            }
        }
    }
    let method = honest_plan.settings.fusion.method.name();
    let json = serde_json::json!({
        "admission": args.admission, "admit_all": args.admit_all, "gate": args.gate && args.admission,
        "calibrate": args.calibrate && args.admission, "max_share": args.max_share,
        "method": method, "episodes": args.episodes, "runs": records,
    });
    std::fs::write(args.out.join("attacks.json"), serde_json::to_string_pretty(&json)?)?;
    Ok(())
}
