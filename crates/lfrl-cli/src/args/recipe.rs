//! `--recipe`: which bundle of transfer and fusion settings the defaults come from
//! ([`lfrl_lab::Recipe`]).

use std::path::Path;

use anyhow::Result;
use lfrl_lab::Recipe;
use lfrl_rl::{DqnConfig, Start};

/// `--recipe`'s help, the same in [`TrainingFlags`](super::TrainingFlags) and
/// [`FusionFlags`](super::FusionFlags).
pub const RECIPE_HELP: &str = "Where the defaults of the learner, transfer and fusion come from: lfrl (this \
    project's measured best: 3-step TD targets in every run; a transfer starts halfway between the model and a \
    fresh network (shrink and perturb), exploring from 0.1; fusion on the states robots visited when they carry them, every arena an equal share, in a quarter of the time, the first \
    generation started from its teacher) or paper (the paper's method as first built: one-step targets, exploration \
    from 0.1 after a transfer, fusion on uniform samples). Flags and --config / --fusion-config entries win over it; \
    docs/results.md compares them";

/// `--recipe paper|lfrl` of `train`, `transfer`, `fuse`, `cloud evolve|run`, `lifelong` and
/// `reproduce`: a field of [`TrainingFlags`](super::TrainingFlags) and
/// [`FusionFlags`](super::FusionFlags) (not a group of its own: `train --resume` refuses
/// `TrainingFlags`' flags one by one).
#[derive(Clone, Copy, Debug)]
pub struct RecipeFlag {
    /// The recipe given, or `lfrl`.
    pub recipe: Recipe,
}

/// Parse `--recipe`.
pub fn parse_recipe(text: &str) -> Result<Recipe, String> {
    text.parse().map_err(|e: lfrl_lab::UnknownRecipe| e.to_string())
}

impl RecipeFlag {
    /// The recipe's transfer settings in `dqn` for a run from a model's parameters: its
    /// exploration (unless `--config` sets `[dqn.epsilon]`) and `[dqn.transfer]` (unless
    /// `--config` has that table). The paper's recipe changes nothing: `train --init` explores
    /// as its config says, `transfer` as the paper (from 0.1).
    pub fn apply_to_transfer(&self, dqn: &mut DqnConfig, start: &Start, config: Option<&Path>) -> Result<()> {
        if self.recipe == Recipe::Paper || !matches!(start, Start::Params { .. }) {
            return Ok(());
        }
        // The `[dqn]` table the file gives; its keys keep their values.
        if !config_sets(config, "epsilon")? {
            dqn.epsilon = self.recipe.transfer_epsilon();
        }
        if !config_sets(config, "transfer")? {
            dqn.transfer = self.recipe.transfer();
        }
        Ok(())
    }
}

/// Whether the `--config` file's `[dqn]` table sets `key` (false without a file).
pub fn config_sets(config: Option<&Path>, key: &str) -> Result<bool> {
    let Some(path) = config else { return Ok(false) };
    let dqn = crate::inputs::read_toml::<toml::Table>("config", path)?.remove("dqn");
    Ok(dqn.and_then(|dqn| dqn.get(key).cloned()).is_some())
}
