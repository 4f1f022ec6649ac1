//! `lfrl rollout`

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, bail};
use lfrl_rl::GreedyPolicy;
use lfrl_sim::{Env, N_ACTIONS};
use serde_json::{Value, json};

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("policy").args(["actions", "model"])))]
pub struct Args {
    /// Arena: a built-in name or a TOML file.
    #[arg(long)]
    env: String,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Actions to play, comma-separated (0..4; 0 turns left fastest, 2 goes straight).
    #[arg(long, value_delimiter = ',', value_name = "A,A,..")]
    actions: Option<Vec<usize>>,
    /// Play this model greedily and print its Q-values.
    #[arg(long, value_name = "MODEL.st")]
    model: Option<PathBuf>,
    /// At most this many steps.
    #[arg(long, value_name = "N")]
    steps: Option<u64>,
    /// A run's config.toml: its [sim] settings (laser range, noise, ..) are the simulator's, as
    /// in training; --laser-noise overrides its noise.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Gaussian laser noise standard deviation in metres.
    #[arg(long, value_name = "SIGMA")]
    laser_noise: Option<f32>,
}

pub fn run(args: Args) -> Result<()> {
    if args.actions.is_none() && args.model.is_none() {
        bail!("rollout needs a policy: give --actions A,A,.. (e.g. --actions 2,2,1) or --model MODEL.st");
    }
    let sim = super::sim_with_flags(super::sim_config(args.config.as_deref())?, args.laser_noise, None)?;
    if let Some(actions) = &args.actions
        && let Some(bad) = actions.iter().find(|&&a| a >= N_ACTIONS)
    {
        bail!("action {bad} is out of range: actions are 0..{}", N_ACTIONS - 1);
    }
    let arena = super::load_arena(&args.env)?;
    let mut policy = match &args.model {
        Some(path) => Some(GreedyPolicy::new(&super::load_model(path, &sim)?)),
        None => None,
    };
    let mut env = Env::new(arena, sim)?;
    env.reset(Some(args.seed));
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let pose = env.pose();
    let mut line = json!({
        "t": 0, "pose": floats(&[pose.x, pose.y, pose.yaw]), "goal": floats(&env.goal()), "obs": floats(env.observation()),
    });
    if let Some(policy) = policy.as_mut() {
        line["q"] = floats(policy.q_values(env.observation()));
    }
    writeln!(out, "{line}")?;
    let max_steps = args.steps.unwrap_or(u64::MAX);
    let mut t = 0u64;
    while t < max_steps {
        let action = match (&args.actions, policy.as_mut()) {
            (Some(actions), _) => match actions.get(t as usize) {
                Some(&a) => a,
                None => break,
            },
            (None, Some(policy)) => policy.act(env.observation()),
            (None, None) => unreachable!("run() refuses a rollout without --actions or --model"),
        };
        let step = env.step(action);
        t += 1;
        let pose = env.pose();
        let mut line = json!({
            "t": t, "pose": floats(&[pose.x, pose.y, pose.yaw]), "goal": floats(&env.goal()), "obs": floats(env.observation()),
            "action": action, "reward": float(step.reward), "terminated": step.terminated, "truncated": step.truncated,
        });
        if step.goal_reached {
            line["goal_reached"] = json!(true);
        }
        if let Some(policy) = policy.as_mut() {
            line["q"] = floats(policy.q_values(env.observation()));
        }
        writeln!(out, "{line}")?;
        if step.terminated || step.truncated {
            break;
        }
    }
    out.flush()?;
    Ok(())
}

/// An f32 as the shortest decimal that reads back to it (0.6, not 0.6000000238418579).
fn float(value: f32) -> Value {
    let shortest: f64 = value.to_string().parse().expect("f32 display parses as f64");
    serde_json::Number::from_f64(shortest).map_or(Value::Null, Value::Number)
}

fn floats(values: &[f32]) -> Value {
    Value::Array(values.iter().map(|&v| float(v)).collect())
}
