//! `lfrl inspect`

use std::path::{Path, PathBuf};

use anyhow::Result;
use lfrl_rl::ModelFile;
use lfrl_rl::network::{MlpParams, TensorSpec};

use crate::args::Json;

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print a JSON object instead of text (a shared model's lineage also parsed, under `fusion`: generation, fused_from, config, fit)")))]
pub struct Args {
    /// Model file to show.
    model: PathBuf,
    #[command(flatten)]
    json: Json,
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// A model file read and checked, and how to show it.
struct Job {
    /// The file as given.
    file: PathBuf,
    model: ModelFile,
    json: bool,
}

/// `lfrl inspect`'s flags as a [`Job`]: the model file read and checked.
fn job(args: &Args) -> Result<Job> {
    Ok(Job { file: args.model.clone(), model: ModelFile::load(&args.model)?, json: args.json.json })
}

impl Job {
    fn run(self) -> Result<()> {
        let model = &self.model;
        let p = &model.params;
        // `[weight, bias]` name and shape of every layer, the extractor's after the network's.
        let layer_specs: Vec<[TensorSpec; 2]> =
            model.networks().flat_map(|(prefix, p)| MlpParams::tensor_specs(p.sizes(), prefix)).collect();
        let layers: Vec<serde_json::Value> = layer_specs
            .iter()
            .map(
                |[weight, bias]| serde_json::json!({ "weight": weight.name, "shape": weight.shape, "bias": bias.name }),
            )
            .collect();
        let n_params: usize = p.n_parameters()
            + model.extractor.as_ref().map_or(0, MlpParams::n_parameters)
            + model.recurrent.as_ref().map_or(0, lfrl_rl::network::GruParams::n_parameters);
        if self.json {
            print_json(&self.file, model, n_params, layers)
        } else {
            print_text(&self.file, model, n_params, &layer_specs);
            Ok(())
        }
    }
}

/// `lfrl inspect --json`.
fn print_json(file: &Path, model: &ModelFile, n_params: usize, layers: Vec<serde_json::Value>) -> Result<()> {
    let m = &model.meta;
    // A shared model's lineage, parsed; `extra` keeps every entry as stored (strings).
    let fusion = m.provenance.shared().map(|shared| {
        serde_json::json!({
            "generation": shared.generation,
            "fused_from": shared.inputs,
            "config": serde_json::from_str::<serde_json::Value>(&shared.fusion_config).ok(),
            "fit": shared.fit,
        })
    });
    let entries = recorded_entries(m);
    let value = serde_json::json!({
        "file": file.display().to_string(),
        "format_version": m.format_version,
        "arena": m.arena,
        "env_steps": m.env_steps,
        "seed": m.seed,
        "hidden": m.hidden,
        "extractor_hidden": model.extractor.as_ref().map(|e| e.hidden().to_vec()),
        "recurrent_units": model.recurrent.as_ref().map(|g| g.units()),
        "n_parameters": n_params,
        "obs_spec": f32_numbers(serde_json::to_value(&m.obs)?),
        "action_spec": f32_numbers(serde_json::to_value(&m.actions)?),
        "layers": layers,
        "states": model.n_states(),
        "state_labels": !model.state_labels.is_empty(),
        "extra": entries.into_iter().map(|(k, v)| (k, entry_value(v))).collect::<serde_json::Map<_, _>>(),
        "fusion": fusion,
    });
    println!("{}", serde_json::to_string_pretty(&value)?);
    Ok(())
}

/// `lfrl inspect` without `--json`.
fn print_text(file: &Path, model: &ModelFile, n_params: usize, layer_specs: &[[TensorSpec; 2]]) {
    let m = &model.meta;
    println!("file          {}", file.display());
    println!("format        lfrl-q-network v{}", m.format_version);
    println!("arena         {}", m.arena);
    println!("env steps     {}", m.env_steps);
    println!("seed          {}", m.seed);
    let history =
        if m.obs.history > 1 { format!("; a history of {}, newest first", m.obs.history) } else { String::new() };
    println!(
        "inputs        {} ({}; laser {} beams, {} m{history})",
        m.obs.n_inputs, m.obs.layout, m.obs.beams, m.obs.range_max
    );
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
    if let Some(gru) = &model.recurrent {
        println!(
            "recurrent     a GRU of {} units on the {} inputs (recurrent.weight_ih, .weight_hh, .bias_ih, .bias_hh), \
             its state appended to them; zero at every episode start",
            gru.units(),
            gru.n_inputs()
        );
    }
    println!("parameters    {n_params}");
    for [weight, bias] in layer_specs {
        let shape = |spec: &TensorSpec| spec.shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ");
        println!("  {} [{}]  {} [{}]", weight.name, shape(weight), bias.name, shape(bias));
    }
    if !model.states.is_empty() {
        println!("states        {} observations [{}, {}]", model.n_states(), model.n_states(), m.obs.n_inputs);
    }
    if !model.state_labels.is_empty() {
        println!("state_labels  a kept label of each state [{}, {}]", model.n_states(), model.n_actions());
    }
    // Metadata entries line up with each other (and with the lines above when their keys fit).
    let entries = recorded_entries(m);
    let width = entries.keys().map(String::len).max().unwrap_or(0).max(13);
    for (k, v) in &entries {
        println!("{k:<width$} {v}");
    }
}

/// `value` with every number that is an f32 (the specs' values are) printed as the shortest
/// decimal that reads back to that f32: `0.15`, not `0.15000000596046448`.
fn f32_numbers(value: serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match value {
        Value::Number(n) => match n.as_f64() {
            Some(f) if !n.is_i64() && !n.is_u64() && f64::from(f as f32) == f => {
                let shortest: f64 = (f as f32).to_string().parse().expect("an f32 prints as a number");
                serde_json::Number::from_f64(shortest).map_or(Value::Number(n), Value::Number)
            }
            _ => Value::Number(n),
        },
        Value::Array(items) => Value::Array(items.into_iter().map(f32_numbers).collect()),
        Value::Object(map) => Value::Object(map.into_iter().map(|(k, v)| (k, f32_numbers(v))).collect()),
        other => other,
    }
}

/// A metadata entry (stored as a string) as JSON: a number if it is one and reads back to the
/// same text (`"186"` -> 186, `"0.99"` -> 0.99; a long run of digits stays a string), else the
/// string.
fn entry_value(text: String) -> serde_json::Value {
    if let Ok(serde_json::Value::Number(number)) = serde_json::from_str::<serde_json::Value>(&text) {
        let printed = number.to_string();
        if printed == text {
            return serde_json::Value::Number(number);
        }
    }
    serde_json::Value::String(text)
}

/// The lineage and the other metadata entries, as the file stores them.
fn recorded_entries(meta: &lfrl_rl::ModelMeta) -> std::collections::BTreeMap<String, String> {
    meta.recorded_entries()
}
