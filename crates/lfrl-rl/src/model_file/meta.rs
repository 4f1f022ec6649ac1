//! [`ModelMeta`]: everything in a model file besides the parameters, and its `__metadata__`
//! entries (strings, as safetensors has them), written and parsed in one place.

use std::collections::{BTreeMap, HashMap};

use serde::{Deserialize, Serialize};

use crate::obs::{ActionSpec, ObsSpec};
use crate::provenance::{LINEAGE_KEYS, Provenance};
use crate::tensors::check_finite;

use super::{FORMAT, FORMAT_VERSION, TRAIN_STATE_FORMAT};

/// Metadata keys written by [`ModelMeta`]'s own fields besides the lineage; [`ModelMeta::extra`]
/// may not use them.
const RESERVED_KEYS: [&str; 18] = [
    "format",
    "format_version",
    "obs_spec",
    "action_spec",
    "hidden",
    "arena",
    "env_steps",
    "seed",
    "extractor_hidden",
    "recurrent_units",
    "episodes",
    "reward_scale",
    "gamma",
    "requirement_step",
    "checkpoint_step",
    "stopped_at_step",
    "stopped_at_epoch",
    "state_arenas",
];

/// A key [`ModelMeta::extra`] may not use: a standard entry or a lineage entry.
pub(super) fn is_reserved(key: &str) -> bool {
    RESERVED_KEYS.contains(&key) || LINEAGE_KEYS.contains(&key)
}

/// Everything in a model file besides the parameters.
///
/// The training facts (`episodes` .. `stopped_at_epoch`) are optional: a file records those its
/// maker knew (a trained model its episodes, `reward_scale` and `gamma`; a fused one the
/// `reward_scale` and `gamma` its inputs agree on). Each is the metadata entry of its name, the
/// number as text (`0.01`, `57000`), so files written before they were typed load unchanged.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelMeta {
    /// File format version (this build writes and reads 1).
    pub format_version: u32,
    /// The inputs.
    pub obs: ObsSpec,
    /// The outputs.
    pub actions: ActionSpec,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Name of the arena the model was trained on.
    pub arena: String,
    /// Environment steps of training.
    pub env_steps: u64,
    /// Seed of the training run.
    pub seed: u64,
    /// Where the model came from (entries `kind`, `generation`, `fused_from`, ..; see
    /// [`crate::provenance`]).
    pub provenance: Provenance,
    /// Episodes finished in training (`episodes`).
    pub episodes: Option<u64>,
    /// The multiplier of the rewards in the TD target (`reward_scale`): Q-values are in units of
    /// reward * reward_scale, so models of different scales cannot be fused.
    pub reward_scale: Option<f32>,
    /// The discount factor of training (`gamma`).
    pub gamma: Option<f32>,
    /// The environment step at which the score requirement was first met (`requirement_step`).
    pub requirement_step: Option<u64>,
    /// The step of the checkpoint this model is (`checkpoint_step`, `lfrl train
    /// --checkpoint-every`).
    pub checkpoint_step: Option<u64>,
    /// The step at which a signal stopped training (`stopped_at_step`).
    pub stopped_at_step: Option<u64>,
    /// The epoch at which a signal stopped the distillation (`stopped_at_epoch`).
    pub stopped_at_epoch: Option<u64>,
    /// Where the observations of the `states` tensor came from (`state_arenas`, JSON): runs of
    /// consecutive states, in the tensor's order, each with its arena and count, the counts
    /// summing to the states. Empty (the default, and no entry is written): every state is
    /// of [`ModelMeta::arena`] (a private model's own; a shared model fused before the
    /// reservoir recorded arenas, or with `reservoir: by_arrival`).
    pub state_arenas: Vec<StateArena>,
    /// Entries this build does not know (made by another tool), kept for round trips: stored as
    /// metadata entries of their own.
    pub extra: BTreeMap<String, String>,
}

/// A run of consecutive observations of a model's `states` tensor that came from one arena
/// ([`ModelMeta::state_arenas`]).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateArena {
    /// The arena the robot visited them in (a model's `arena`).
    pub arena: String,
    /// How many consecutive states, at least 1.
    pub states: usize,
}

impl ModelMeta {
    /// The metadata of a model of these specs and hidden widths, this build's
    /// format version (1), recording nothing else (arena `""`, steps and seed 0, no lineage,
    /// no training facts); set the rest with struct update syntax.
    pub fn new(obs: ObsSpec, actions: ActionSpec, hidden: Vec<usize>) -> ModelMeta {
        ModelMeta {
            format_version: FORMAT_VERSION,
            obs,
            actions,
            hidden,
            arena: String::new(),
            env_steps: 0,
            seed: 0,
            provenance: Provenance::Unrecorded,
            episodes: None,
            reward_scale: None,
            gamma: None,
            requirement_step: None,
            checkpoint_step: None,
            stopped_at_step: None,
            stopped_at_epoch: None,
            state_arenas: Vec::new(),
            extra: BTreeMap::new(),
        }
    }

    /// The entries beside the specs, as the file stores them: the lineage, the training facts
    /// recorded and the extra entries (what `lfrl inspect` lists).
    pub fn recorded_entries(&self) -> BTreeMap<String, String> {
        let mut entries = self.provenance.entries();
        entries.extend(self.fact_entries().into_iter().map(|(k, v)| (k.to_string(), v)));
        entries.extend(self.extra.iter().map(|(k, v)| (k.clone(), v.clone())));
        entries
    }

    /// The training facts as metadata entries (those recorded).
    fn fact_entries(&self) -> Vec<(&'static str, String)> {
        let counts = [
            ("episodes", self.episodes),
            ("requirement_step", self.requirement_step),
            ("checkpoint_step", self.checkpoint_step),
            ("stopped_at_step", self.stopped_at_step),
            ("stopped_at_epoch", self.stopped_at_epoch),
        ];
        let floats = [("reward_scale", self.reward_scale), ("gamma", self.gamma)];
        let counts = counts.into_iter().filter_map(|(key, value)| Some((key, value?.to_string())));
        let mut entries: Vec<(&'static str, String)> =
            counts.chain(floats.into_iter().filter_map(|(key, value)| Some((key, value?.to_string())))).collect();
        if !self.state_arenas.is_empty() {
            entries.push(("state_arenas", serde_json::to_string(&self.state_arenas).expect("state_arenas serialize")));
        }
        entries
    }

    /// The `__metadata__` entries of a file of this metadata (`extractor_hidden`: the embedded
    /// extractor's hidden widths, if there is one; `recurrent_units`: the recurrent layer's).
    pub(super) fn entries(
        &self,
        extractor_hidden: Option<&[usize]>,
        recurrent_units: Option<usize>,
    ) -> Result<BTreeMap<String, String>, String> {
        let mut metadata = BTreeMap::new();
        metadata.insert("format".to_string(), FORMAT.to_string());
        metadata.insert("format_version".to_string(), self.format_version.to_string());
        metadata.insert("obs_spec".to_string(), serde_json::to_string(&self.obs).map_err(|e| e.to_string())?);
        metadata.insert("action_spec".to_string(), serde_json::to_string(&self.actions).map_err(|e| e.to_string())?);
        metadata.insert("hidden".to_string(), crate::network::hidden_string(&self.hidden));
        metadata.insert("arena".to_string(), self.arena.clone());
        metadata.insert("env_steps".to_string(), self.env_steps.to_string());
        metadata.insert("seed".to_string(), self.seed.to_string());
        if let Some(hidden) = extractor_hidden {
            metadata.insert("extractor_hidden".to_string(), crate::network::hidden_string(hidden));
        }
        if let Some(units) = recurrent_units {
            metadata.insert("recurrent_units".to_string(), units.to_string());
        }
        metadata.extend(self.recorded_entries());
        Ok(metadata)
    }

    /// Why the metadata cannot be written, if it cannot: an `input_scale` of the wrong length, a
    /// non-finite number, an extra entry that would overwrite a standard one.
    pub(super) fn check_encodable(&self) -> Result<(), String> {
        if self.obs.input_scale.len() != self.obs.n_inputs {
            return Err(format!(
                "input_scale has {} values, obs_spec has {} inputs",
                self.obs.input_scale.len(),
                self.obs.n_inputs
            ));
        }
        check_meta_finite(self)?;
        if let Some(key) = self.extra.keys().find(|k| is_reserved(k)) {
            return Err(format!("extra metadata entry {key:?} would overwrite a standard entry"));
        }
        Ok(())
    }
}

/// The metadata of a model file, checked; `tensor_names` (sorted) for the error of a file
/// that is not an lfrl model.
pub(super) fn decode_meta(metadata: &HashMap<String, String>, tensor_names: &[&str]) -> Result<ModelMeta, String> {
    let found = || {
        let mut keys: Vec<&String> = metadata.keys().collect();
        keys.sort_unstable();
        format!("found metadata keys {keys:?} and tensors {tensor_names:?}")
    };
    match metadata.get("format") {
        Some(format) if format == FORMAT => {}
        Some(format) if format == TRAIN_STATE_FORMAT => {
            return Err("this is a training state, not a model: `lfrl train --resume RUN_DIR` continues it, and \
                        the run's models are its --out and RUN_DIR/checkpoints/<run>-<step>.st"
                .to_string());
        }
        Some(format) => {
            return Err(format!("not an lfrl model: format is {format:?}, expected {FORMAT:?} ({})", found()));
        }
        None => return Err(format!("not an lfrl model: no `format` metadata entry ({})", found())),
    }
    let entry = |key: &str| metadata.get(key).ok_or_else(|| format!("metadata has no `{key}` entry"));
    let version = entry("format_version")?;
    let format_version: u32 = version.parse().map_err(|_| format!("format_version {version:?} is not a number"))?;
    if format_version != FORMAT_VERSION {
        return Err(format!("format_version {format_version} is not supported (this build reads {FORMAT_VERSION})"));
    }
    let obs: ObsSpec = serde_json::from_str(entry("obs_spec")?).map_err(|e| format!("obs_spec is not valid: {e}"))?;
    let actions: ActionSpec =
        serde_json::from_str(entry("action_spec")?).map_err(|e| format!("action_spec is not valid: {e}"))?;
    let hidden_text = entry("hidden")?;
    let hidden = parse_hidden_entry("hidden", hidden_text)?;
    let number = |key: &str| -> Result<u64, String> {
        let text = entry(key)?;
        text.parse().map_err(|_| format!("{key} {text:?} is not a number"))
    };
    let env_steps = number("env_steps")?;
    let seed = number("seed")?;
    let arena = entry("arena")?.clone();
    if obs.n_inputs == 0 {
        return Err("obs_spec has 0 inputs".to_string());
    }
    if obs.input_scale.len() != obs.n_inputs {
        return Err(format!("input_scale has {} values, obs_spec has {} inputs", obs.input_scale.len(), obs.n_inputs));
    }
    if !(1..=crate::config::MAX_HISTORY).contains(&obs.history) || !obs.n_inputs.is_multiple_of(obs.history) {
        return Err(format!(
            "obs_spec has a history of {} observations over {} inputs: not 1..={} observations of equal size",
            obs.history,
            obs.n_inputs,
            crate::config::MAX_HISTORY
        ));
    }
    if actions.angular_velocities.is_empty() {
        return Err("action_spec has no actions".to_string());
    }
    let provenance = Provenance::from_entries(metadata)?;
    let count = |key: &str| metadata.contains_key(key).then(|| number(key)).transpose();
    let float = |key: &str| -> Result<Option<f32>, String> {
        let Some(text) = metadata.get(key) else { return Ok(None) };
        match text.parse::<f32>() {
            Ok(value) if value.is_finite() => Ok(Some(value)),
            _ => Err(format!("{key} {text:?} is not a finite number")),
        }
    };
    let meta = ModelMeta {
        arena,
        env_steps,
        seed,
        provenance,
        episodes: count("episodes")?,
        reward_scale: float("reward_scale")?,
        gamma: float("gamma")?,
        requirement_step: count("requirement_step")?,
        checkpoint_step: count("checkpoint_step")?,
        stopped_at_step: count("stopped_at_step")?,
        stopped_at_epoch: count("stopped_at_epoch")?,
        state_arenas: decode_state_arenas(metadata.get("state_arenas"))?,
        extra: metadata.iter().filter(|(k, _)| !is_reserved(k)).map(|(k, v)| (k.clone(), v.clone())).collect(),
        format_version,
        ..ModelMeta::new(obs, actions, hidden)
    };
    check_meta_finite(&meta)?;
    Ok(meta)
}

/// The runs of a `state_arenas` entry (none without one), each of at least one state.
fn decode_state_arenas(text: Option<&String>) -> Result<Vec<StateArena>, String> {
    let Some(text) = text else { return Ok(Vec::new()) };
    let runs: Vec<StateArena> = serde_json::from_str(text)
        .map_err(|e| format!("state_arenas is not a list of {{\"arena\": name, \"states\": count}}: {e}"))?;
    if runs.is_empty() || runs.iter().any(|r| r.states == 0) {
        return Err(format!("state_arenas {text:?} has an empty run (each needs at least 1 state)"));
    }
    Ok(runs)
}

/// The hidden widths of a `hidden` or `extractor_hidden` entry: `64,64`, or `` for none.
pub(super) fn parse_hidden_entry(key: &str, text: &str) -> Result<Vec<usize>, String> {
    if text.trim().is_empty() {
        return Ok(Vec::new());
    }
    crate::network::parse_hidden(text)
        .map_err(|_| format!("{key} {text:?} is not a list of positive sizes like \"64,64\""))
}

/// Refuse a non-finite number in the metadata (`obs_spec.input_scale` of `1e300` reads as an
/// infinity in f32, and the policy would then output constants).
fn check_meta_finite(meta: &ModelMeta) -> Result<(), String> {
    let fields = [
        ("obs_spec.range_max", std::slice::from_ref(&meta.obs.range_max)),
        ("obs_spec.input_scale", meta.obs.input_scale.as_slice()),
        ("action_spec.linear_velocity", std::slice::from_ref(&meta.actions.linear_velocity)),
        ("action_spec.angular_velocities", meta.actions.angular_velocities.as_slice()),
    ];
    fields.into_iter().try_for_each(|(name, values)| check_finite(name, values))?;
    for (name, value) in [("reward_scale", meta.reward_scale), ("gamma", meta.gamma)] {
        check_finite(name, value.as_slice())?;
    }
    Ok(())
}
