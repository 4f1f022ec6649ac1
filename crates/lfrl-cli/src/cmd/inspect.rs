//! `lfrl inspect`

use std::path::PathBuf;

use anyhow::Result;
use lfrl_rl::ModelFile;
use lfrl_rl::network::MlpParams;

#[derive(clap::Args)]
pub struct Args {
    /// Model file to show.
    model: PathBuf,
    /// Print a JSON object instead of text (a shared model's lineage also parsed, under `fusion`:
    /// generation, fused_from, config, fit).
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let model = ModelFile::load(&args.model)?;
    let p = &model.params;
    let m = &model.meta;
    let layers_of = |p: &MlpParams, prefix: &str| -> Vec<serde_json::Value> {
        (0..p.n_layers())
            .map(|l| {
                serde_json::json!({
                    "weight": format!("{prefix}layers.{}.weight", 2 * l),
                    "shape": [p.sizes[l + 1], p.sizes[l]],
                    "bias": format!("{prefix}layers.{}.bias", 2 * l),
                })
            })
            .collect()
    };
    let mut layers = layers_of(p, "");
    if let Some(e) = &model.extractor {
        layers.extend(layers_of(e, "extractor."));
    }
    let n_params: usize = p.n_parameters() + model.extractor.as_ref().map_or(0, MlpParams::n_parameters);
    if args.json {
        // A shared model's lineage, parsed: `extra` keeps the entries as stored (strings).
        let parsed = |key: &str| m.extra.get(key).and_then(|text| serde_json::from_str::<serde_json::Value>(text).ok());
        let fusion = (super::kind(&model) == Some("shared")).then(|| {
            serde_json::json!({
                "generation": parsed("generation"),
                "fused_from": parsed("fused_from"),
                "config": parsed("fusion_config"),
                "fit": parsed("fusion_fit"),
            })
        });
        let value = serde_json::json!({
            "file": args.model.display().to_string(),
            "format_version": m.format_version,
            "arena": m.arena,
            "env_steps": m.env_steps,
            "seed": m.seed,
            "hidden": m.hidden,
            "extractor_hidden": model.extractor.as_ref().map(|e| e.hidden().to_vec()),
            "n_parameters": n_params,
            "obs_spec": m.obs,
            "action_spec": m.actions,
            "layers": layers,
            "extra": m.extra,
            "fusion": fusion,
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
    if let Some(e) = &model.extractor {
        println!(
            "extractor     frozen {:?} -> {:?} -> {}, outputs appended to the {} inputs",
            e.n_inputs(),
            e.hidden(),
            e.n_outputs(),
            m.obs.n_inputs
        );
    }
    println!("parameters    {n_params}");
    for (prefix, p) in std::iter::once(("", p)).chain(model.extractor.iter().map(|e| ("extractor.", e))) {
        for l in 0..p.n_layers() {
            println!(
                "  {prefix}layers.{}.weight [{}, {}]  {prefix}layers.{}.bias [{}]",
                2 * l,
                p.sizes[l + 1],
                p.sizes[l],
                2 * l,
                p.sizes[l + 1]
            );
        }
    }
    // Metadata entries line up with each other (and with the lines above when their keys fit).
    let width = m.extra.keys().map(String::len).max().unwrap_or(0).max(13);
    for (k, v) in &m.extra {
        println!("{k:<width$} {v}");
    }
    Ok(())
}
