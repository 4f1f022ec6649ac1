//! The fusion flags (Algorithm 2's settings) of `fuse`, `cloud evolve|run`, `lifelong` and
//! `reproduce`: one group, [`FusionFlags`], over an optional `--fusion-config` file.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use lfrl_fusion::{FusionConfig, LrSchedule, Method, Normalization, RolloutShares, Sampling, Shares, StudentInit};

use super::Flags;

/// Algorithm 2's settings as flags. Every flag left out keeps the `--fusion-config` file's
/// value, or the default ([`FusionConfig::default`]; `help_states_the_defaults` holds the help
/// texts to it).
#[derive(clap::Args, Clone, Debug)]
pub struct FusionFlags {
    /// Generated samples K per fusion [default: 50000, the paper's].
    #[arg(long, value_name = "K")]
    pub samples: Option<usize>,
    /// How labels weigh the models: entropy (the paper's formula (1)), uniform, fedavg
    /// (parameter averaging), variance or std (spread of the scores), median (each action's
    /// median score) [default: entropy].
    #[arg(long, value_enum)]
    pub method: Option<Method>,
    /// The largest share of a sample's weight any input may take, in (0, 1]: the excess goes to
    /// the others in proportion to their weights, so a confident liar cannot take all (with
    /// entropy, uniform, variance, std) [default: no cap].
    #[arg(long, value_name = "F")]
    pub max_share: Option<f64>,
    /// Samples: uniform (the paper's independent draws), scenes (scans ray-cast in random
    /// rooms), visited (the states the inputs carry: observations robots kept with `train
    /// --keep-states`, a shared model's reservoir) or mixed (visited plus uniform samples); in
    /// `lifelong` and `reproduce`, visited and mixed make each run keep 10000 of its replay
    /// buffer's observations; auto: mixed when any input carries states, else uniform
    /// [default: auto with --recipe lfrl, uniform with --recipe paper].
    #[arg(long, value_enum)]
    pub sampling: Option<Sampling>,
    /// With --sampling mixed: the share of visited states among the samples, in (0, 1]
    /// [default: 0.5].
    #[arg(long, value_name = "F")]
    pub visited_fraction: Option<f32>,
    /// With --sampling visited or mixed: the most states the new shared model carries forward
    /// (a seeded reservoir of the visited states it was fused on) [default: 20000].
    #[arg(long, value_name = "N")]
    pub max_states: Option<usize>,
    /// How Q-values become the distribution of formula (1): shift (subtract the smallest score
    /// when it is negative, so non-negative scores give the paper's p = s / sum s), min-shift
    /// (always subtract it: a better fit, a worse prior) or softmax [default: shift].
    #[arg(long, value_enum)]
    pub normalize: Option<Normalization>,
    /// Softmax temperature, in Q-value units (with --normalize softmax; default 1).
    #[arg(long, value_name = "T")]
    pub temperature: Option<f32>,
    /// Hidden layer sizes of the new model (default: the shared model's, else the first private's).
    #[arg(long, value_name = "H1,H2,..", value_parser = super::parse_hidden)]
    pub hidden: Option<super::LayerSizes>,
    /// Where the new model's training starts: random, teacher (the parameters of the input
    /// with the largest mean weight, if it has the new model's layer sizes; else random: a
    /// better fit, a worse prior), first-teacher (teacher for a first generation, which
    /// has no shared input; random after) or lineage (first-teacher's first generation, then
    /// the shared model being extended) [default: first-teacher with --recipe lfrl, random
    /// with --recipe paper].
    #[arg(long, value_enum)]
    pub init: Option<StudentInit>,
    /// Weight of the policy-distillation (KL) term beside the MSE; 0 trains on the paper's MSE
    /// alone. A better fit of the greedy actions: a better memory of each arena and better
    /// priors for the test arenas (docs/results.md) [default: 30 with --recipe lfrl, 0 with
    /// --recipe paper].
    #[arg(long, value_name = "W")]
    pub kl_weight: Option<f32>,
    /// Temperature of the policy-distillation term, in Q-value units [default: 0.1].
    #[arg(long, value_name = "T")]
    pub kl_temperature: Option<f32>,
    /// Adam learning rate (at the first epoch with --cosine) [default: 0.004 with --recipe lfrl
    /// (after a 2-epoch warm-up), 0.001 with --recipe paper].
    #[arg(long, value_name = "LR")]
    pub learning_rate: Option<f32>,
    /// Most training epochs (the length of the schedule with --cosine) [default: 55 with --recipe
    /// lfrl, 500 with --recipe paper].
    #[arg(long, value_name = "N")]
    pub epochs: Option<usize>,
    /// Samples per Adam step [default: 64].
    #[arg(long, value_name = "N")]
    pub batch_size: Option<usize>,
    /// Stop after this many epochs without a better held-out MSE (0: never) [default: 0 with
    /// --recipe lfrl, 40 with --recipe paper].
    #[arg(long, value_name = "N")]
    pub patience: Option<usize>,
    /// Training rows each epoch steps through, a fresh random choice every epoch, so the
    /// rollouts' rows add no steps; 0: every row [default: 40000 with --recipe lfrl, 0 with
    /// --recipe paper].
    #[arg(long, value_name = "N")]
    pub epoch_rows: Option<usize>,
    /// Keep the mean of the last N epochs' students (weight averaging, SWA; after the last
    /// round of --rollout-steps among them) instead of the epoch with the best held-out fit;
    /// 0: off [default: 14 with --recipe lfrl, 0 with --recipe paper].
    #[arg(long, value_name = "N")]
    pub average_epochs: Option<usize>,
    /// Let the learning rate fall to 0 on a cosine over --epochs (on with --recipe lfrl).
    #[arg(long)]
    pub cosine: bool,
    /// On-policy distillation: in each round the new model drives this many steps in every
    /// built-in arena its inputs come from, and trains on the states it visits there, labelled
    /// by that arena's privates (or the shared model, for older arenas), for the epochs that
    /// remain; 0: none [default: 5000 with --recipe lfrl, 0 with --recipe paper].
    #[arg(long, value_name = "N")]
    pub rollout_steps: Option<usize>,
    /// Rounds of --rollout-steps, spread evenly over --epochs, each driving the model of the
    /// moment [default: 3 with --recipe lfrl, 1 with --recipe paper].
    #[arg(long, value_name = "N")]
    pub rollout_rounds: Option<usize>,
    /// How a round shares its steps among the arenas: equal (--rollout-steps each) or
    /// failures (from the second round, the same total by the new model's collisions in the
    /// round before: a quarter of --rollout-steps each, the rest to where it crashed)
    /// [default: equal].
    #[arg(long, value_enum, value_name = "HOW")]
    pub rollout_shares: Option<RolloutShares>,
    /// A JSON file with any other fusion settings: fields of the `fusion_config` entry that
    /// `lfrl inspect` shows in a shared model, e.g. a file holding {"kl_weight": 3} (see
    /// examples/fusion-best-fit.json); the flags win. In `lifelong` and `reproduce` its `seed`
    /// is added to each run's seed.
    #[arg(long, value_name = "FILE.json")]
    pub fusion_config: Option<PathBuf>,
    #[arg(long, value_name = "RECIPE", default_value = "lfrl", value_parser = super::recipe::parse_recipe, help = super::recipe::RECIPE_HELP)]
    recipe: lfrl_lab::Recipe,
}

/// `--seed` of `fuse` and `cloud evolve|run` (the experiments seed their fusions from their
/// runs' seeds).
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct FusionSeed {
    /// Seed of the samples, the split and the new network [default: 0, or the --fusion-config
    /// file's].
    #[arg(long)]
    pub seed: Option<u64>,
}

impl FusionFlags {
    /// `--recipe`.
    pub fn recipe(&self) -> super::RecipeFlag {
        super::RecipeFlag { recipe: self.recipe }
    }

    /// The fusion config of the flags (over `--fusion-config`, else the defaults), checked;
    /// errors name the flags.
    pub fn config(&self) -> Result<FusionConfig> {
        Ok(self.resolve(None)?.0)
    }

    /// [`FusionFlags::config`] with `--seed` over the file's seed, and which flags set which
    /// fields (for the checks the fusion makes with the inputs).
    pub fn resolve(&self, seed: Option<FusionSeed>) -> Result<(FusionConfig, Flags)> {
        let base = self.recipe.fusion();
        let mut config = match &self.fusion_config {
            Some(path) => read_fusion_config(path, &base)?,
            None => base,
        };
        let seed = seed.and_then(|s| s.seed);
        let flags = self.apply(&mut config, seed)?;
        if let Err(error) = config.validate() {
            let of_a_flag =
                matches!(&error, lfrl_fusion::Error::InvalidConfig { field, .. } if flags.flag_of(field).is_some());
            return Err(match &self.fusion_config {
                Some(path) if !of_a_flag => {
                    anyhow::Error::new(error).context(format!("--fusion-config {}", path.display()))
                }
                _ => flags.fusion(error),
            });
        }
        Ok((config, flags))
    }

    /// Set the given flags' fields of `config`; which flags set which fields.
    fn apply(&self, config: &mut FusionConfig, seed: Option<u64>) -> Result<Flags> {
        let mut flags = Flags::default();
        flags.name("sampling", "--sampling");
        flags.name("method", "--method");
        flags.set(seed.is_some(), "seed", "--seed");
        flags.set(self.samples.is_some(), "samples", "--samples");
        flags.set(self.temperature.is_some(), "normalization.temperature", "--temperature");
        flags.set(self.hidden.is_some(), "hidden", "--hidden");
        flags.set(self.visited_fraction.is_some(), "visited_fraction", "--visited-fraction");
        flags.set(self.max_states.is_some(), "max_states", "--max-states");
        flags.set(self.max_share.is_some(), "max_share", "--max-share");
        flags.set(self.kl_weight.is_some(), "kl_weight", "--kl-weight");
        flags.set(self.kl_temperature.is_some(), "kl_temperature", "--kl-temperature");
        flags.set(self.epochs.is_some(), "max_epochs", "--epochs");
        flags.set(self.learning_rate.is_some(), "learning_rate", "--learning-rate");
        flags.set(self.batch_size.is_some(), "batch_size", "--batch-size");
        flags.set(self.patience.is_some(), "patience", "--patience");
        flags.set(self.epoch_rows.is_some(), "epoch_rows", "--epoch-rows");
        flags.set(self.average_epochs.is_some(), "average_epochs", "--average-epochs");
        flags.set(self.rollout_steps.is_some(), "rollout_steps", "--rollout-steps");
        flags.set(self.rollout_rounds.is_some(), "rollout_rounds", "--rollout-rounds");
        flags.set(self.rollout_shares.is_some(), "rollout_shares", "--rollout-shares");
        set(&mut config.samples, self.samples);
        set(&mut config.method, self.method);
        set(&mut config.sampling, self.sampling);
        if self.sampling.is_some_and(|s| !s.may_use_states()) && self.fusion_config.is_none() {
            // The recipe's per-arena shares are of states, which these samples have none of.
            config.reservoir = Shares::ByArrival;
            config.visited_shares = Shares::ByArrival;
        }
        set(&mut config.seed, seed);
        set(&mut config.init, self.init);
        set(&mut config.kl_weight, self.kl_weight);
        set(&mut config.kl_temperature, self.kl_temperature);
        set(&mut config.learning_rate, self.learning_rate);
        set(&mut config.max_epochs, self.epochs);
        set(&mut config.batch_size, self.batch_size);
        set(&mut config.patience, self.patience);
        set(&mut config.epoch_rows, self.epoch_rows);
        set(&mut config.average_epochs, self.average_epochs);
        if config.method == Method::Fedavg && self.rollout_steps.is_none() {
            // The recipe's rollouts need a distillation, which fedavg has none of.
            config.rollout_steps = 0;
        }
        set(&mut config.rollout_steps, self.rollout_steps);
        set(&mut config.rollout_rounds, self.rollout_rounds);
        set(&mut config.rollout_shares, self.rollout_shares);
        if self.hidden.is_some() {
            config.hidden = self.hidden.clone();
        }
        if self.visited_fraction.is_some() {
            config.visited_fraction = self.visited_fraction;
        }
        if self.max_states.is_some() {
            config.max_states = self.max_states;
        }
        if self.max_share.is_some() {
            config.max_share = self.max_share;
        }
        if self.cosine {
            config.lr_schedule = LrSchedule::Cosine;
        }
        if let Some(normalization) = self.normalize {
            config.normalization = normalization;
        }
        // `--temperature` is the softmax's: a flag rule, as the config has no temperature
        // without softmax.
        match (&mut config.normalization, self.temperature) {
            (Normalization::Softmax { temperature }, Some(t)) => *temperature = t,
            (_, Some(_)) => bail!("--temperature needs --normalize softmax"),
            (_, None) => {}
        }
        Ok(flags)
    }
}

/// `*field = value`, when given.
fn set<T>(field: &mut T, value: Option<T>) {
    if let Some(value) = value {
        *field = value;
    }
}

/// A `--fusion-config` file: a JSON object of `FusionConfig` fields over `base` (the recipe's),
/// not yet validated.
pub fn read_fusion_config(path: &Path, base: &FusionConfig) -> Result<FusionConfig> {
    let text = lfrl_sim::read_capped_to_string(path, crate::inputs::MAX_TEXT_FILE_BYTES, "a fusion config file")
        .with_context(|| format!("cannot read --fusion-config {}", path.display()))?;
    // serde also takes a struct from a JSON array (`[]` would be all defaults).
    if !text.trim_start().starts_with('{') {
        bail!(
            "--fusion-config {} is not a fusion config: it must hold a JSON object such as {{\"kl_weight\": 3}}",
            path.display()
        );
    }
    let not_a_config = || format!("--fusion-config {} is not a fusion config", path.display());
    let given: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text).with_context(not_a_config)?;
    let serde_json::Value::Object(mut merged) = serde_json::to_value(base).context("the recipe's fusion config")?
    else {
        bail!("the recipe's fusion config is not a JSON object");
    };
    merged.extend(given);
    serde_json::from_value(serde_json::Value::Object(merged)).with_context(not_a_config)
}

#[cfg(test)]
mod tests {
    use clap::{Args, Command};
    use lfrl_fusion::{DEFAULT_MAX_STATES, DEFAULT_VISITED_FRACTION, FusionConfig, LrSchedule, Normalization};

    use lfrl_lab::Recipe;

    use super::FusionFlags;

    /// The flags have no clap defaults (a flag left out keeps the `--fusion-config` file's
    /// value, else the recipe's), so their help texts state the defaults: the recipes'.
    #[test]
    fn help_states_the_defaults() {
        let d = FusionConfig::default();
        let (paper, lfrl) = (Recipe::Paper.fusion(), Recipe::Lfrl.fusion());
        assert_eq!(paper, d);
        let command = FusionFlags::augment_args(Command::new("fuse"));
        let help = |id: &str| {
            let arg = command.get_arguments().find(|a| a.get_id() == id).expect("a fusion flag");
            arg.get_help().expect("a help text").to_string().replace('\n', " ")
        };
        let both =
            |lfrl: String, paper: String| format!("[default: {lfrl} with --recipe lfrl, {paper} with --recipe paper]");
        let cases = [
            ("samples", format!("[default: {}, the paper's]", d.samples)),
            ("method", format!("[default: {}]", d.method.name())),
            ("sampling", both(lfrl.sampling.name().into(), paper.sampling.name().into())),
            ("visited_fraction", format!("[default: {DEFAULT_VISITED_FRACTION}]")),
            ("max_states", format!("[default: {DEFAULT_MAX_STATES}]")),
            ("max_share", "[default: no cap]".to_string()),
            ("normalize", "[default: shift]".to_string()),
            ("init", both(lfrl.init.name().into(), paper.init.name().into())),
            ("kl_weight", both(lfrl.kl_weight.to_string(), paper.kl_weight.to_string())),
            ("kl_temperature", format!("[default: {}]", d.kl_temperature)),
            ("epochs", both(lfrl.max_epochs.to_string(), paper.max_epochs.to_string())),
            ("batch_size", format!("[default: {}]", d.batch_size)),
            ("patience", both(lfrl.patience.to_string(), paper.patience.to_string())),
            ("epoch_rows", both(lfrl.epoch_rows.to_string(), paper.epoch_rows.to_string())),
            ("average_epochs", both(lfrl.average_epochs.to_string(), paper.average_epochs.to_string())),
            ("rollout_steps", both(lfrl.rollout_steps.to_string(), paper.rollout_steps.to_string())),
            ("rollout_rounds", both(lfrl.rollout_rounds.to_string(), paper.rollout_rounds.to_string())),
            ("rollout_shares", "[default: equal]".to_string()),
        ];
        for (id, want) in cases {
            assert!(help(id).contains(&want), "--{id}: {want} missing from {:?}", help(id));
        }
        let rate = help("learning_rate");
        assert!(
            rate.contains(&format!(
                "[default: {} with --recipe lfrl (after a {}-epoch warm-up), {} with --recipe paper]",
                lfrl.learning_rate, lfrl.warmup_epochs, paper.learning_rate
            )),
            "{rate}"
        );
        assert_eq!(lfrl.lr_schedule, LrSchedule::Cosine);
        assert!(help("cosine").contains("on with --recipe lfrl"));
        for (a, b) in [(lfrl.samples, d.samples), (lfrl.batch_size, d.batch_size)] {
            assert_eq!(a, b, "a default the help states once is the same in both recipes");
        }
        assert_eq!(d.normalization, Normalization::Shift);
        assert_eq!(d.lr_schedule, LrSchedule::Constant);
        assert_eq!(d.seed, 0);
    }
}
