//! [`Recipe`]: the named bundles of transfer and fusion settings. `paper` is the paper's method
//! as this project first built it, bit for bit; `lfrl` is the best this project measured
//! (docs/results.md, "Knowledge that carries").

use std::fmt;
use std::str::FromStr;

use lfrl_fusion::{FusionConfig, LrSchedule, Sampling, Shares, StudentInit};
use lfrl_rl::{DqnConfig, EpsilonSchedule, TransferConfig};
use serde::{Deserialize, Serialize};

/// How a robot takes over a shared model and how the cloud fuses: the defaults of `train
/// --init`, `transfer --mode params`, `fuse`, `cloud evolve|run`, `lifelong` and `reproduce`
/// (any flag or config entry still wins over them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Recipe {
    /// The paper's: one-step TD targets, parameter transfer with exploration from 0.1 decaying
    /// over the first 10% of the budget, nothing else; fusion on uniform samples (Algorithm 2
    /// as written).
    Paper,
    /// This project's: 3-step TD targets in every run ([`Recipe::n_step`]), the paper's
    /// transfer (none of `[dqn.transfer]` made the chain faster, [`Recipe::transfer`]) and the
    /// measured best fusion ([`Recipe::fusion`]); the experiments' robots keep states for it.
    #[default]
    Lfrl,
}

impl Recipe {
    /// Every recipe, in the order the results show them.
    pub const ALL: [Recipe; 2] = [Recipe::Paper, Recipe::Lfrl];

    /// `paper` or `lfrl`.
    pub fn name(self) -> &'static str {
        match self {
            Recipe::Paper => "paper",
            Recipe::Lfrl => "lfrl",
        }
    }

    /// The learner's n-step TD targets ([`DqnConfig::n_step`]) in every run, from scratch and
    /// after a transfer: one-step for the paper; three for this project, which makes the
    /// transfers faster and the office learnable (docs/results.md, "The ninth round").
    pub fn n_step(self) -> usize {
        match self {
            Recipe::Paper => 1,
            Recipe::Lfrl => 3,
        }
    }

    /// The exploration schedule of a run that starts from a model's parameters.
    pub fn transfer_epsilon(self) -> EpsilonSchedule {
        let _ = self;
        // Both explore from 0.1: with no random actions the robots of env2 never learn the
        // obstacles their prior does not know (docs/results.md, "Knowledge that carries").
        EpsilonSchedule::parameter_transfer()
    }

    /// How a parameter-transfer run trains, for the reports: `exploration from 0.1` (paper).
    pub fn describe_transfer(self) -> &'static str {
        match self {
            Recipe::Paper => "exploration from 0.1, the paper's recipe",
            Recipe::Lfrl => {
                "shrink and perturb at 0.5 (halfway to a fresh network), exploration from 0.1, the first generation fused from its teacher: the lfrl recipe"
            }
        }
    }

    /// The `[dqn.transfer]` settings of a run that starts from a model.
    pub fn transfer(self) -> TransferConfig {
        match self {
            Recipe::Paper => TransferConfig::default(),
            // Shrink and perturb at 0.5: the run starts halfway between the prior and a fresh
            // network. Over seeds 1-10 the only setting that made every arena of the chain
            // faster than generic (env3 most: 0.79-0.82x against 1.03-1.11x), and the 4G a
            // better test prior than every generic model; the settings before it each helped
            // some arenas and hurt others (docs/results.md, "The eleventh round").
            Recipe::Lfrl => TransferConfig { shrink_perturb: 0.5, ..TransferConfig::default() },
        }
    }

    /// `dqn` for a run that starts from a model's parameters: the recipe's exploration and
    /// `[dqn.transfer]`.
    pub fn transfer_dqn(self, dqn: &DqnConfig) -> DqnConfig {
        DqnConfig { epsilon: self.transfer_epsilon(), transfer: self.transfer(), ..dqn.clone() }
    }

    /// The fusion settings every flag and `--fusion-config` entry left out takes.
    pub fn fusion(self) -> FusionConfig {
        match self {
            Recipe::Paper => FusionConfig::default(),
            // The visited states when the inputs carry them, every arena an equal share of the
            // samples and of the reservoir ("Fusion that remembers"); 55 epochs at 4x the
            // learning rate, 2 of warm-up, then a cosine to 0: a quarter of the paper
            // schedule's time, priors as good ("Fast fusion"; both in docs/results.md). A first
            // generation starts from its teacher: one private distilled alone stays itself, a
            // better prior for env2 than a student fitted to it ("Knowledge that carries"). The
            // policy-distillation term beside the MSE keeps each arena's greedy actions: at
            // weight 3 over seeds 1-10 a better memory (env3) and better test priors (Table 1)
            // ("The third round"); with the learners' 3-step targets weight 30 keeps test3 and
            // makes the 4G a better test prior than generic4 again ("The ninth round"). Three
            // rounds of on-policy distillation: the student drives
            // 5,000 steps in each of its inputs' arenas and learns their labels where it goes,
            // which keeps env3 and the test arenas ("The fifth round"); each epoch takes 40,000
            // of the rows, so the rounds add no steps: a fusion costs under 30,000 training
            // steps' worth, and over seeds 1-10 the third round kept env3 in every 4G ("The
            // seventh round"). The model kept is the mean of the students of the 14 epochs after
            // the last round (weight averaging): over seeds 1-5 it keeps test3 and env3 where the
            // last student alone did not ("The twelfth round").
            Recipe::Lfrl => FusionConfig {
                init: StudentInit::FirstTeacher,
                kl_weight: 30.0,
                sampling: Sampling::Auto,
                reservoir: Shares::PerArena,
                visited_shares: Shares::PerArena,
                learning_rate: 4e-3,
                warmup_epochs: 2,
                lr_schedule: LrSchedule::Cosine,
                max_epochs: 55,
                patience: 0,
                rollout_steps: 5_000,
                rollout_rounds: 3,
                epoch_rows: 40_000,
                average_epochs: 14,
                ..FusionConfig::default()
            },
        }
    }

    /// Whether the experiments' robots keep [`DEFAULT_KEEP_STATES`](lfrl_rl::DEFAULT_KEEP_STATES)
    /// states with `fusion`: when its samples use states (or may: `auto`).
    pub fn keeps_states(self, fusion: &FusionConfig) -> bool {
        fusion.sampling.may_use_states()
    }
}

impl fmt::Display for Recipe {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A text that names no [`Recipe`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown recipe `{0}`: expected paper or lfrl")]
pub struct UnknownRecipe(pub String);

impl FromStr for Recipe {
    type Err = UnknownRecipe;

    fn from_str(text: &str) -> Result<Recipe, UnknownRecipe> {
        Recipe::ALL.into_iter().find(|r| r.name() == text).ok_or_else(|| UnknownRecipe(text.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_recipe_is_the_first_builds_defaults() {
        assert_eq!(Recipe::Paper.fusion(), FusionConfig::default());
        assert_eq!(Recipe::Paper.transfer(), TransferConfig::default());
        assert_eq!(Recipe::Paper.transfer_epsilon(), EpsilonSchedule::parameter_transfer());
        for recipe in Recipe::ALL {
            assert_eq!(recipe.name().parse::<Recipe>(), Ok(recipe));
            recipe.fusion().validate().unwrap();
            recipe.transfer_dqn(&DqnConfig::default()).validate().unwrap();
        }
        assert_eq!("Paper".parse::<Recipe>(), Err(UnknownRecipe("Paper".into())));
        assert_eq!(Recipe::default(), Recipe::Lfrl);
    }
}
