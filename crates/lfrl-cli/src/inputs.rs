//! What the commands read: arenas (built-in names or TOML files), model files checked against
//! the simulator, TOML files with one-line errors.

use std::path::Path;

use anyhow::{Context, Result};
use lfrl_rl::ModelFile;
use lfrl_sim::{ArenaSpec, SimConfig};

/// Largest `--config` TOML or `--fusion-config` JSON file read: 1 MiB.
pub const MAX_TEXT_FILE_BYTES: u64 = 1 << 20;

/// A built-in arena name or a TOML file (the error names the file, line and field).
///
/// An arena file that reuses a built-in arena's name (`lfrl arenas --show env2 > my.toml`, then
/// edited) is named after the file's stem instead, with a warning: its models would otherwise be
/// called env2 and drawn in env2's panel against env2's requirement.
pub fn load_arena(name_or_path: &str) -> Result<ArenaSpec> {
    let mut arena = ArenaSpec::load(name_or_path)?;
    if ArenaSpec::builtin(name_or_path).is_none() && ArenaSpec::builtin(&arena.name).is_some() {
        let stem = std::path::Path::new(name_or_path).file_stem().map(|s| s.to_string_lossy().into_owned());
        let renamed = match stem {
            Some(stem) if ArenaSpec::builtin(&stem).is_none() && !stem.is_empty() => stem,
            _ => format!("{}-custom", arena.name),
        };
        eprintln!(
            "warning: {name_or_path} reuses the built-in arena name {}; it is called {renamed} here (its models, \
             logs and plots), and its score_requirement is the built-in's unless you measured your own",
            arena.name
        );
        arena.name = renamed;
    }
    Ok(arena)
}

/// Load a model and check it fits the simulator.
pub fn load_model(path: &Path, sim: &SimConfig) -> Result<ModelFile> {
    let model = ModelFile::load(path)?;
    // A history model's driver keeps its history; a training run checks the length itself.
    let obs = lfrl_rl::with_history(lfrl_rl::obs_spec(sim), model.meta.obs.history);
    // Of the simulator settings, only the laser range reaches the observation spec.
    let hint = if model.meta.obs.range_max != obs.range_max {
        " (the simulator settings give another laser range than it was trained with: pass its run's config.toml \
         with --config)"
    } else if model.meta.obs.is_waypoints() && !sim.waypoints {
        " (pass --waypoints)"
    } else if !model.meta.obs.is_waypoints() && sim.waypoints {
        " (leave out --waypoints)"
    } else {
        ""
    };
    model
        .check_compatible(&obs, &lfrl_rl::action_spec())
        .with_context(|| format!("cannot use model {}{hint}", path.display()))?;
    Ok(model)
}

/// A model file's `kind` metadata entry: `shared` for a fused model, `private` for a trained one.
pub fn kind(model: &ModelFile) -> Option<&str> {
    model.meta.provenance.kind()
}

/// `1 seed`, `3 seeds`.
pub fn count(n: usize, noun: &str) -> String {
    if n == 1 { format!("1 {noun}") } else { format!("{n} {noun}s") }
}

/// A TOML file deserialized into `T`; errors are one line naming the file, line, column and key,
/// e.g. `config file c.toml, line 3, column 1: unknown field `learnin_rate`, expected one of ..`.
pub fn read_toml<T: serde::de::DeserializeOwned>(kind: &str, path: &Path) -> Result<T> {
    let text = lfrl_sim::read_capped_to_string(path, MAX_TEXT_FILE_BYTES, &format!("a {kind} file"))
        .with_context(|| format!("cannot read {kind} file {}", path.display()))?;
    toml::from_str(&text).map_err(|error| {
        let (line, column, mut message) = lfrl_sim::describe_toml_error(&text, &error);
        if let Some(field) = message.strip_prefix("unknown field `").and_then(|rest| rest.split('`').next())
            && optimizer_fields().iter().any(|known| known == field)
        {
            message = format!("{message}; `{field}` is an optimizer setting: it goes in the [dqn.optimizer] table");
        }
        anyhow::anyhow!("{kind} file {}, line {line}, column {column}: {message}", path.display())
    })
}

/// The keys of `[dqn.optimizer]`, for the hint when one is given in `[dqn]`.
fn optimizer_fields() -> Vec<String> {
    match serde_json::to_value(lfrl_rl::network::OptimizerConfig::default()) {
        Ok(serde_json::Value::Object(fields)) => fields.keys().cloned().collect(),
        _ => Vec::new(),
    }
}
