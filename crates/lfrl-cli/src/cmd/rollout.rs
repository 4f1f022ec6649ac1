//! `lfrl rollout`

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, bail};
use lfrl_rl::GreedyPolicy;
use lfrl_sim::{Env, N_ACTIONS};
use serde_json::{Value, json};

use crate::args::{McapOut, SimFlags};
use crate::mcap_log::{Decision, McapLog, RunInfo};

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
    #[arg(long, value_name = "N", value_parser = crate::args::parse_steps)]
    steps: Option<u64>,
    /// A run's config.toml: its [sim] settings (laser range, noise, ..) are the simulator's, as
    /// in training; --laser-noise and --step-limit override them.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    #[command(flatten)]
    sim: SimFlags,
    #[command(flatten)]
    mcap: McapOut,
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// One episode to step, with its arena, simulator and policy checked.
struct Job {
    /// The arena's environment, not reset yet.
    env: Env,
    seed: u64,
    policy: Policy,
    /// At most this many steps.
    max_steps: u64,
    /// `--mcap`, started.
    mcap: Option<McapLog>,
}

/// What chooses the actions.
enum Policy {
    /// `--actions`, in range; the episode stops after the last.
    Actions(Vec<usize>),
    /// `--model`, played greedily; its Q-values are printed.
    Model(Box<GreedyPolicy>),
}

/// `lfrl rollout`'s flags as a [`Job`]: every input read and checked.
fn job(args: &Args) -> Result<Job> {
    if args.actions.is_none() && args.model.is_none() {
        bail!("rollout needs a policy: give --actions A,A,.. (e.g. --actions 2,2,1) or --model MODEL.st");
    }
    let sim = args.sim.checked(crate::run_dir::sim_config(args.config.as_deref())?)?;
    if let Some(actions) = &args.actions
        && let Some(bad) = actions.iter().find(|&&a| a >= N_ACTIONS)
    {
        bail!("action {bad} is out of range: actions are 0..{}", N_ACTIONS - 1);
    }
    let arena = crate::inputs::load_arena(&args.env)?;
    // clap's `policy` group allows one of the two.
    let model = match (&args.actions, &args.model) {
        (None, Some(path)) => Some(crate::inputs::load_model(path, &sim)?),
        _ => None,
    };
    let policy = match (&args.actions, &model) {
        (Some(actions), _) => Policy::Actions(actions.clone()),
        (None, Some(model)) => Policy::Model(Box::new(GreedyPolicy::new(model))),
        (None, None) => unreachable!("checked above"),
    };
    let mcap = match &args.mcap.mcap {
        Some(path) => {
            crate::mcap_log::check_target(path, args.mcap.force, &[])?;
            let (model_kind, generation) = match &model {
                Some(model) => {
                    (model.meta.provenance.kind().unwrap_or("unrecorded"), model.meta.provenance.generation())
                }
                None => ("none", None),
            };
            let info = RunInfo {
                command: "rollout",
                arena: &arena,
                seed: args.seed,
                model_kind,
                generation,
                sim_toml: toml::to_string(&sim)?,
            };
            Some(McapLog::new(path, &info)?)
        }
        None => None,
    };
    let env = Env::new(arena, sim)?;
    Ok(Job { env, seed: args.seed, policy, max_steps: args.steps.unwrap_or(u64::MAX), mcap })
}

impl Job {
    fn run(self) -> Result<()> {
        let Job { mut env, seed, mut policy, max_steps, mut mcap } = self;
        env.reset(Some(seed));
        if let Some(mcap) = &mut mcap {
            mcap.begin_episode(&env, Some(seed))?;
        }
        let stdout = std::io::stdout();
        let mut out = std::io::BufWriter::new(stdout.lock());
        let pose = env.pose();
        let mut line = json!({
            "t": 0, "pose": floats(&[pose.x, pose.y, pose.yaw]), "goal": floats(&env.goal()), "obs": floats(env.observation()),
        });
        // The Q-values shown with an observation are the ones the next action is chosen by: a
        // model of a history or a recurrent layer sees each observation once.
        let mut shown = None;
        if let Policy::Model(policy) = &mut policy {
            let q = *policy.q_values(env.observation());
            line["q"] = floats(&q);
            shown = Some(q);
        }
        writeln!(out, "{line}")?;
        let mut t = 0u64;
        while t < max_steps {
            let mut q_values = None;
            let action = match &mut policy {
                Policy::Actions(actions) => match actions.get(t as usize) {
                    Some(&a) => a,
                    None => break,
                },
                Policy::Model(policy) => {
                    let q = shown.take().unwrap_or_else(|| *policy.q_values(env.observation()));
                    q_values = Some(q);
                    lfrl_rl::network::greedy_action(&q)
                }
            };
            let step = env.step(action);
            if let Some(mcap) = &mut mcap {
                let decision =
                    Decision { q_values: q_values.as_ref().map(|q| &q[..]), epsilon: 0.0, greedy: q_values.is_some() };
                mcap.step(&env, action, &decision, &step)?;
            }
            t += 1;
            let pose = env.pose();
            let mut line = json!({
                "t": t, "pose": floats(&[pose.x, pose.y, pose.yaw]), "goal": floats(&env.goal()), "obs": floats(env.observation()),
                "action": action, "reward": float(step.reward), "terminated": step.terminated, "truncated": step.truncated,
            });
            if step.goal_reached {
                line["goal_reached"] = json!(true);
            }
            if let Policy::Model(policy) = &mut policy {
                let q = *policy.q_values(env.observation());
                line["q"] = floats(&q);
                shown = Some(q);
            }
            writeln!(out, "{line}")?;
            if step.terminated || step.truncated {
                break;
            }
        }
        out.flush()?;
        if let Some(mcap) = mcap {
            let path = mcap.path().to_path_buf();
            let size = mcap.finish()?;
            eprintln!("mcap {} ({})", path.display(), lfrl_rl::human_bytes(size));
        }
        Ok(())
    }
}

/// An f32 as the shortest decimal that reads back to it (0.6, not 0.6000000238418579).
fn float(value: f32) -> Value {
    let shortest: f64 = value.to_string().parse().expect("f32 display parses as f64");
    serde_json::Number::from_f64(shortest).map_or(Value::Null, Value::Number)
}

fn floats(values: &[f32]) -> Value {
    Value::Array(values.iter().map(|&v| float(v)).collect())
}
