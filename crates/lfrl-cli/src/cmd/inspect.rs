//! `lfrl inspect`

use std::path::PathBuf;

use anyhow::Result;
use lfrl_rl::ModelFile;

#[derive(clap::Args)]
pub struct Args {
    /// Model file to show.
    model: PathBuf,
    /// Print a JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let model = ModelFile::load(&args.model)?;
    let p = &model.params;
    let m = &model.meta;
    let layers: Vec<_> = (0..p.n_layers())
        .map(|l| {
            serde_json::json!({
                "weight": format!("layers.{}.weight", 2 * l),
                "shape": [p.sizes[l + 1], p.sizes[l]],
                "bias": format!("layers.{}.bias", 2 * l),
            })
        })
        .collect();
    let n_params: usize = p.weights.iter().chain(&p.biases).map(Vec::len).sum();
    if args.json {
        let value = serde_json::json!({
            "file": args.model.display().to_string(),
            "format_version": m.format_version,
            "arena": m.arena,
            "env_steps": m.env_steps,
            "seed": m.seed,
            "hidden": m.hidden,
            "n_parameters": n_params,
            "obs_spec": m.obs,
            "action_spec": m.actions,
            "layers": layers,
            "extra": m.extra,
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    println!("file          {}", args.model.display());
    println!("format        lfrl-q-network v{}", m.format_version);
    println!("arena         {}", m.arena);
    println!("env steps     {}", m.env_steps);
    println!("seed          {}", m.seed);
    println!("inputs        {} ({}; laser {} beams, {} m)", m.obs.n_inputs, m.obs.layout, m.obs.beams, m.obs.range_max);
    println!(
        "actions       {} (v = {} m/s, omega = {:?} rad/s)",
        m.actions.angular_velocities.len(),
        m.actions.linear_velocity,
        m.actions.angular_velocities
    );
    println!("hidden        {:?}", m.hidden);
    println!("parameters    {n_params}");
    for l in 0..p.n_layers() {
        println!(
            "  layers.{}.weight [{}, {}]  layers.{}.bias [{}]",
            2 * l,
            p.sizes[l + 1],
            p.sizes[l],
            2 * l,
            p.sizes[l + 1]
        );
    }
    for (k, v) in &m.extra {
        println!("{k:<13} {v}");
    }
    Ok(())
}
