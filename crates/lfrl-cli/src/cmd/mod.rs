//! One module per subcommand, plus shared helpers.

pub mod arenas;
pub mod bench;
pub mod eval;
pub mod inspect;
pub mod rollout;
pub mod train;

use std::path::Path;

use anyhow::{Context, Result};
use lfrl_rl::ModelFile;
use lfrl_sim::{ArenaSpec, SimConfig};

/// Parse "64,64" into layer sizes.
pub fn parse_hidden(text: &str) -> Result<Vec<usize>, String> {
    text.split(',')
        .map(|s| match s.trim().parse::<usize>() {
            Ok(0) | Err(_) => Err(format!("hidden sizes are positive integers separated by commas, got {text:?}")),
            Ok(n) => Ok(n),
        })
        .collect()
}

/// A built-in arena name or a TOML file.
pub fn load_arena(name_or_path: &str) -> Result<ArenaSpec> {
    ArenaSpec::load(name_or_path).with_context(|| format!("cannot load arena {name_or_path:?}"))
}

/// Load a model and check it fits the simulator.
pub fn load_model(path: &Path, sim: &SimConfig) -> Result<ModelFile> {
    let model = ModelFile::load(path)?;
    model
        .check_compatible(&lfrl_rl::obs_spec(sim), &lfrl_rl::action_spec())
        .with_context(|| format!("cannot use model {}", path.display()))?;
    Ok(model)
}

/// Write `bytes` to `path` atomically: a temporary file in the same folder, then a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create folder {}", dir.display()))?;
    let tmp =
        dir.join(format!(".{}.tmp{}", path.file_name().and_then(|n| n.to_str()).unwrap_or("out"), std::process::id()));
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))?;
    Ok(())
}
