//! `lfrl bench`

use std::time::Instant;

use anyhow::{Result, bail};
use lfrl_rl::{Backend, DqnConfig, NoObserver, Start, TrainRequest, train};
use lfrl_sim::{ArenaSpec, Env, N_ACTIONS, SimConfig};
use serde_json::{Map, Value, json};

use crate::args::Json;

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print {\"sim\": {arena: steps/s}, \"train\": {arena: steps/s}} as JSON")))]
pub struct Args {
    /// Simulator steps per arena.
    #[arg(long, default_value_t = 400_000)]
    sim_steps: u64,
    /// DQN training steps (one update of batch 64 per step).
    #[arg(long, default_value_t = 30_000)]
    train_steps: u64,
    /// Arenas to train in for the training benchmark.
    #[arg(long, value_delimiter = ',', default_value = "env2")]
    train_env: Vec<String>,
    /// Also time the candle reference backend (on one candle thread), once, over a fifth of
    /// --train-steps (it is about five times slower). Needs a build with `--features candle`.
    #[arg(long)]
    candle: bool,
    /// Repeats of every measurement but the candle one; the median is reported.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// n-step TD targets of the training benchmark [default: the default learner's, the lfrl
    /// recipe's: 3]
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=500))]
    n_step: Option<u16>,
    #[command(flatten)]
    json: Json,
}

/// A fixed pseudo-random action sequence (xorshift64*), the same in every run.
struct Actions(u64);
impl Actions {
    fn next(&mut self) -> usize {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 33) as usize % N_ACTIONS
    }
}

fn sim_steps_per_s(arena: &ArenaSpec, steps: u64) -> Result<f64> {
    let mut env = Env::new(arena.clone(), SimConfig::default())?;
    env.reset(Some(0));
    let mut actions = Actions(0x9E37_79B9_7F4A_7C15);
    let started = Instant::now();
    for _ in 0..steps {
        let step = env.step(actions.next());
        if step.terminated || step.truncated {
            env.reset(None);
        }
    }
    Ok(steps as f64 / started.elapsed().as_secs_f64())
}

fn train_steps_per_s(arena: &ArenaSpec, steps: u64, n_step: usize, backend: Backend) -> Result<f64> {
    let dqn = DqnConfig {
        total_timesteps: steps,
        n_step,
        learning_starts: 64,
        train_frequency: 1,
        batch_size: 64,
        backend,
        metrics_interval: 0,
        ..DqnConfig::default()
    };
    let request = TrainRequest { arena: arena.clone(), sim: SimConfig::default(), dqn, seed: 0, start: Start::Scratch };
    let outcome = train(&request, &mut NoObserver)?;
    Ok(outcome.env_steps as f64 / outcome.wall_s)
}

/// The median of `repeats` measurements.
fn median(repeats: usize, mut measure: impl FnMut() -> Result<f64>) -> Result<f64> {
    let mut values = (0..repeats.max(1)).map(|_| measure()).collect::<Result<Vec<f64>>>()?;
    values.sort_by(f64::total_cmp);
    Ok(values[values.len() / 2])
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// The measurements to make, with every arena loaded.
struct Job {
    sim_steps: u64,
    train_steps: u64,
    n_step: usize,
    /// The training arenas as given, and loaded.
    train_arenas: Vec<(String, ArenaSpec)>,
    /// Also time the candle backend (this build has it).
    candle: bool,
    repeats: usize,
    json: bool,
}

/// `lfrl bench`'s flags as a [`Job`]: every arena is loaded before the first measurement.
fn job(args: &Args) -> Result<Job> {
    if args.candle && !Backend::Candle.is_available() {
        bail!(
            "--candle needs the cargo feature `candle`, and this lfrl was built without it \
             (rebuild with `cargo build --release --features candle`)"
        );
    }
    if args.sim_steps == 0 || args.train_steps == 0 || args.repeats == 0 {
        bail!(
            "--sim-steps, --train-steps and --repeats must be at least 1, got {}, {} and {}",
            args.sim_steps,
            args.train_steps,
            args.repeats
        );
    }
    let train_arenas = args
        .train_env
        .iter()
        .map(|name| Ok((name.clone(), crate::inputs::load_arena(name)?)))
        .collect::<Result<Vec<_>>>()?;
    Ok(Job {
        sim_steps: args.sim_steps,
        train_steps: args.train_steps,
        n_step: args.n_step.map_or_else(|| lfrl_lab::Recipe::default().n_step(), usize::from),
        train_arenas,
        candle: args.candle,
        repeats: args.repeats,
        json: args.json.json,
    })
}

impl Job {
    fn run(self) -> Result<()> {
        if self.candle && std::env::var_os("RAYON_NUM_THREADS").is_none() {
            // candle spreads even tiny matmuls over every core; the benchmark is per core.
            // SAFETY: no other thread exists yet.
            unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
        }
        let mut sim = Map::new();
        for name in ArenaSpec::builtin_names() {
            let arena = ArenaSpec::builtin(name).expect("built-in arena parses");
            let sps = median(self.repeats, || sim_steps_per_s(&arena, self.sim_steps))?;
            if !self.json {
                println!("sim    {name:<6} {sps:>12.0} env steps/s");
            }
            sim.insert(name.to_string(), json!(sps.round()));
        }
        let mut trained = Map::new();
        let mut candle = Map::new();
        for (name, arena) in &self.train_arenas {
            let sps = median(self.repeats, || train_steps_per_s(arena, self.train_steps, self.n_step, Backend::Fast))?;
            if !self.json {
                println!(
                    "train  {name:<6} {sps:>12.0} env steps/s (DQN, {}-step targets, 1 update of batch 64 per step, fast backend)",
                    self.n_step
                );
            }
            trained.insert(arena.name.clone(), json!(sps.round()));
            if self.candle {
                let sps = median(1, || {
                    train_steps_per_s(arena, (self.train_steps / 5).max(1), self.n_step, Backend::Candle)
                })?;
                if !self.json {
                    println!("train  {name:<6} {sps:>12.0} env steps/s (candle backend)");
                }
                candle.insert(arena.name.clone(), json!(sps.round()));
            }
        }
        if self.json {
            let mut value = json!({"sim": Value::Object(sim), "train": Value::Object(trained)});
            if self.candle {
                value["train_candle"] = Value::Object(candle);
            }
            println!("{}", serde_json::to_string_pretty(&value)?);
        } else {
            println!("(one core; every figure is whole loop time including resets)");
        }
        Ok(())
    }
}
