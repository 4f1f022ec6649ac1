//! What a training run starts from and how the flags change its DQN config: `--init` and
//! `--features` as a [`Start`], `--hidden`, `--start-e` and `--exploration-fraction`.

use std::path::Path;

use anyhow::{Result, bail};
use lfrl_rl::network::MlpParams;
use lfrl_rl::{DqnConfig, PrivateOrigin, Provenance, Start};
use lfrl_sim::SimConfig;

use crate::args::Flags;

/// What the runs start from, from `--init` and `--features`. An `--init` model that carries
/// its own extractor keeps it (continued training of a feature-extractor model) unless
/// `--features` replaces it. `empty_is_scratch`: `URL@latest` of a store without a
/// generation yet is left out (with a warning) instead of refused.
pub fn resolve_start(
    init: Option<&Path>,
    features: Option<&Path>,
    sim: &SimConfig,
    empty_is_scratch: bool,
) -> Result<Start> {
    let load = |path: &Path| crate::store_input::load_model_input(path, sim, empty_is_scratch);
    let features = match features {
        Some(path) => load(path)?.map(|model| (path, model)),
        None => None,
    };
    let extractor = match features {
        Some((path, (model, name))) => {
            if model.extractor.is_some() {
                bail!(
                    "--features {}: this model has a feature extractor of its own; use a plain network such as a fused shared model",
                    path.display()
                );
            }
            Some((model.params, name))
        }
        None => None,
    };
    let init = match init {
        Some(path) => load(path)?.map(|model| (path, model)),
        None => None,
    };
    let Some((path, (mut model, init_name))) = init else {
        return Ok(match extractor {
            Some((extractor, name)) => Start::Features { extractor, name },
            None => Start::Scratch,
        });
    };
    let had_extractor = model.extractor.is_some();
    if let Some((extractor, name)) = extractor {
        model.extractor = Some(extractor);
        // The extractor's name, for the trained model's `features` entry.
        match &mut model.meta.provenance {
            Provenance::Private(private) => private.features = Some(name),
            other => *other = Provenance::Private(PrivateOrigin { features: Some(name), ..PrivateOrigin::default() }),
        }
    }
    let n_inputs = model.meta.obs.n_inputs
        + model.extractor.as_ref().map_or(0, MlpParams::n_outputs)
        + model.recurrent.as_ref().map_or(0, |gru| gru.units());
    if model.params.n_inputs() != n_inputs {
        let what = if had_extractor { "has a feature extractor" } else { "is a plain network" };
        let (want, hint) = if model.extractor.is_some() {
            (
                "with --features",
                "; with --features, --init takes a model trained with --features (leave --init out to start a new network on the extractor)",
            )
        } else {
            ("without --features", "")
        };
        bail!(
            "--init {}: the model {what} ({} inputs), but training {want} needs {n_inputs} inputs{hint}",
            path.display(),
            model.params.n_inputs()
        );
    }
    Ok(Start::Params { model: Box::new(model), name: init_name })
}

/// Set the hidden sizes: `--hidden`, else the `--init` model's, else the config's. An `--init`
/// model must have the sizes training asks for.
pub fn apply_hidden(dqn: &mut DqnConfig, hidden: Option<&[usize]>, start: &Start, flags: &mut Flags) -> Result<()> {
    let init = start.initial_params();
    flags.set(hidden.is_some(), "hidden", "--hidden");
    if let Some(hidden) = hidden {
        dqn.hidden = hidden.to_vec();
    } else if let Some(init) = init {
        dqn.hidden = init.hidden().to_vec();
    }
    if let Some(init) = init
        && init.hidden() != dqn.hidden.as_slice()
    {
        bail!(
            "--init model has hidden layers {:?}, training asks for {:?} (leave out --hidden to use the model's)",
            init.hidden(),
            dqn.hidden
        );
    }
    Ok(())
}

/// Override the exploration schedule's start rate and decay fraction (the values are checked
/// with the rest of the config).
pub fn apply_exploration(
    dqn: &mut DqnConfig,
    start: Option<f32>,
    fraction: Option<f32>,
    flags: &mut Flags,
) -> Result<()> {
    flags.set(start.is_some(), "start_e", "--start-e");
    flags.set(fraction.is_some(), "exploration_fraction", "--exploration-fraction");
    match &mut dqn.epsilon {
        lfrl_rl::EpsilonSchedule::Linear { start_e, end_e, exploration_fraction } => {
            if let Some(e) = start {
                *start_e = e;
                *end_e = end_e.min(e);
            }
            if let Some(f) = fraction {
                *exploration_fraction = f;
            }
        }
        lfrl_rl::EpsilonSchedule::PerEpisode { start_e, end_e, .. } => {
            if fraction.is_some() {
                bail!("--exploration-fraction needs the linear schedule; the config has the per-episode one");
            }
            if let Some(e) = start {
                // As for the linear schedule: the floor never lifts exploration above the start.
                *start_e = e;
                *end_e = end_e.min(e);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use lfrl_rl::{DqnConfig, EpsilonSchedule};

    use super::apply_exploration;
    use crate::args::Flags;

    #[test]
    fn a_lower_start_lowers_the_floor_in_both_schedules() {
        let mut dqn = DqnConfig::default();
        let flags = &mut Flags::default();
        apply_exploration(&mut dqn, Some(0.01), None, flags).unwrap();
        assert!(matches!(dqn.epsilon, EpsilonSchedule::Linear { start_e: 0.01, end_e: 0.01, .. }), "{:?}", dqn.epsilon);
        let mut dqn = DqnConfig {
            epsilon: EpsilonSchedule::PerEpisode { start_e: 1.0, decay: 0.99, end_e: 0.05 },
            ..DqnConfig::default()
        };
        apply_exploration(&mut dqn, Some(0.01), None, flags).unwrap();
        assert_eq!(dqn.epsilon, EpsilonSchedule::PerEpisode { start_e: 0.01, decay: 0.99, end_e: 0.01 });
        dqn.validate().unwrap();
        let err = apply_exploration(&mut dqn, None, Some(0.5), flags).unwrap_err();
        assert!(err.to_string().contains("linear schedule"));
    }

    #[test]
    fn config_errors_name_the_flag_that_set_the_field() {
        let mut dqn = DqnConfig::default();
        let mut flags = Flags::default();
        apply_exploration(&mut dqn, Some(2.0), None, &mut flags).unwrap();
        let err = flags.rl(dqn.validate().unwrap_err());
        assert_eq!(err.to_string(), "--start-e must be in [0, 1], got 2");
        // A field no flag set keeps the library's message.
        let dqn = DqnConfig { gamma: 2.0, ..DqnConfig::default() };
        let err = flags.rl(dqn.validate().unwrap_err());
        assert_eq!(err.to_string(), "invalid config: gamma must be in [0, 1], got 2");
    }
}
