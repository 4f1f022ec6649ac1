//! Model files: one Q-network in safetensors, with what it was trained on in `__metadata__`.
//!
//! Tensors are named as PyTorch would name `nn.Sequential(Linear, ReLU, Linear, ReLU, Linear)`
//! stored under the attribute `layers` ([`MlpParams::tensor_specs`]): `layers.{2l}.weight`
//! `[out, in]` and `layers.{2l}.bias` `[out]`, f32 little-endian. `__metadata__` (string to string) holds `format` =
//! `lfrl-q-network`, `format_version` = `1`, `obs_spec` and `action_spec` (JSON of [`ObsSpec`] and
//! [`ActionSpec`]), `hidden` (e.g. `64,64`), `arena`, `env_steps`, `seed`, and every entry of
//! [`ModelMeta::extra`]. Loading checks all of it, so a model that loads can be used without
//! further checks (except [`ModelFile::check_compatible`] against the environment).
//!
//! A model trained with a frozen feature extractor (the paper's Fig. 5) also holds the extractor:
//! tensors `extractor.layers.{2l}.weight` / `.bias` of a network `n_inputs -> extractor_hidden..
//! -> n_actions`, and the metadata entry `extractor_hidden`. Its own network then takes
//! `n_inputs + n_actions` inputs: the scaled observation followed by the extractor's outputs.
//!
//! A model trained with a recurrent layer (`[dqn.recurrent]`) also holds it: a GRU cell,
//! tensors `recurrent.weight_ih` `[3 units, n_inputs]`, `recurrent.weight_hh` `[3 units,
//! units]`, `recurrent.bias_ih` and `recurrent.bias_hh` `[3 units]` (PyTorch's `nn.GRUCell`
//! stored under the attribute `recurrent`), and the metadata entry `recurrent_units`. Its
//! network then takes `n_inputs + units` inputs: the scaled observation followed by the
//! GRU's state after it, which starts from zero in every episode.
//!
//! A model may also hold the observations it was trained or distilled on: the tensor `states`
//! `[N, n_inputs]` of raw observations (as the environment gives them, before `input_scale`),
//! written after the networks' tensors in the data section. It is optional (a file without it
//! is what this format always was) and is no network parameter: PyTorch code that loads the
//! `layers.*` tensors is unaffected. [`ModelFile::tensor_sha256`] covers it.
//!
//! Every parameter and state must be finite: a file holding a NaN or an infinity is refused on
//! load, naming the tensor and the index.
//!
//! The same model always gives the same bytes (keys are written in sorted order).

use std::path::Path;

use sha2::{Digest, Sha256};

use crate::Error;
use crate::network::{GRU_TENSORS, GruParams, MAX_PARAMETERS, MlpParams};
use crate::obs::{ActionSpec, ObsSpec};
use crate::tensors::{
    MCAP_MAGIC, Persist, TEXT_PROBE_BYTES, TensorError, TensorReader, TensorWriter, check_finite, is_text, scan_header,
    truncated_header_reason,
};

pub use self::builder::ModelBuilder;
pub use self::meta::{ModelMeta, StateArena};
use self::meta::{decode_meta, parse_hidden_entry};

mod builder;
mod meta;

/// Value of the `format` metadata entry of every LFRL model file.
pub const FORMAT: &str = "lfrl-q-network";
/// The model file version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// The `format` entry of a training state ([`TrainState`](crate::TrainState)), named in the
/// error when one is given as a model.
pub(crate) const TRAIN_STATE_FORMAT: &str = "lfrl-train-state";

/// Tensor name prefix of the embedded feature extractor.
const EXTRACTOR_PREFIX: &str = "extractor.";

/// Tensor name prefix of the recurrent layer.
pub const RECURRENT_PREFIX: &str = "recurrent.";

/// Name of the optional tensor of observations ([`ModelFile::states`]).
pub const STATES_TENSOR: &str = "states";

/// Name of the optional tensor of the labels kept with the states
/// ([`ModelFile::state_labels`]).
pub const STATE_LABELS_TENSOR: &str = "state_labels";

/// Most values the `states` tensor may hold: 28,000,000 (1,000,000 observations of 28 values,
/// 112 MB).
pub const MAX_STATE_VALUES: u64 = 28_000_000;

/// Largest JSON header a model file may have: 1 MiB. A model of 28 inputs and 64,64 hidden
/// units needs about 3 KB (with the fusion metadata); 1 MiB holds the tensor entries of about
/// 7,000 layers or an `input_scale` of about 50,000 inputs. [`ModelFile::save`] refuses a
/// model whose header would be larger.
pub const MAX_HEADER_BYTES: u64 = 1 << 20;

/// Largest model file [`ModelFile::load`] reads: the 8 bytes of the header length, the
/// largest header, two networks (the Q-network and a feature extractor) of
/// [`MAX_PARAMETERS`] f32 parameters each, the largest `states` tensor ([`MAX_STATE_VALUES`]
/// f32) and as many `state_labels` values, 625,048,584 bytes.
pub const MAX_MODEL_FILE_BYTES: u64 = 8 + MAX_HEADER_BYTES + 2 * 4 * MAX_PARAMETERS + 2 * 4 * MAX_STATE_VALUES;

/// A Q-network with its metadata, as stored in a `.st` (safetensors) file.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelFile {
    /// The parameters (PyTorch layout).
    pub params: MlpParams,
    /// The frozen feature extractor whose outputs are appended to the inputs of `params`
    /// (feature-extractor transfer), or `None` for a plain Q-network.
    pub extractor: Option<MlpParams>,
    /// The recurrent layer (`[dqn.recurrent]`) whose state is appended to the scaled
    /// observation, or `None`. A model never has both it and an extractor.
    pub recurrent: Option<GruParams>,
    /// What the parameters mean.
    pub meta: ModelMeta,
    /// Raw observations the model was trained or distilled on, `[N, meta.obs.n_inputs]` row by
    /// row (the file's `states` tensor); empty for none (no tensor is written).
    pub states: Vec<f32>,
    /// The labels (Q-values, `[N, n_actions]`) a fusion kept with each of `states`, so the
    /// next fusion labels them as the private they came from did, not as this model now does
    /// (the file's `state_labels` tensor; `visited_labels: kept`); empty for none.
    pub state_labels: Vec<f32>,
}

impl ModelFile {
    /// Write the model to `path`: first to a temporary file in the same folder, then renamed over
    /// `path`, so `path` never holds a half-written model.
    pub fn save(&self, path: &Path) -> Result<(), Error> {
        let bytes = self.encode().map_err(|reason| model_error(path, reason))?;
        if path.file_name().is_none() {
            return Err(model_error(path, "is not a file name".to_string()));
        }
        lfrl_sim::write_atomic(path, &bytes).map_err(|error| Error::Io {
            action: "write model file",
            path: path.to_path_buf(),
            error,
        })
    }

    /// Read and check a model file.
    ///
    /// Only a regular file is read (a FIFO, a device or a folder is refused before it is
    /// opened), at most [`MAX_MODEL_FILE_BYTES`] of it, and its header length and the sizes the
    /// header gives are checked against the file's size before the rest is read.
    pub fn load(path: &Path) -> Result<ModelFile, Error> {
        let bytes = read_model_bytes(path)?;
        ModelFile::decode(&bytes).map_err(|reason| model_error(path, reason))
    }

    /// The bytes [`ModelFile::save`] writes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, Error> {
        self.encode().map_err(|reason| Error::Model { path: IN_MEMORY.to_string(), reason })
    }

    /// Parse and check the bytes of a model file.
    pub fn from_bytes(bytes: &[u8]) -> Result<ModelFile, Error> {
        ModelFile::decode(bytes).map_err(|reason| Error::Model { path: IN_MEMORY.to_string(), reason })
    }

    /// Refuse a model whose inputs or actions differ from the environment's, e.g.
    /// `model expects 26 inputs, environment gives 28`.
    ///
    /// Compares the input count, beams, laser range, layout and the actions; not `input_scale`,
    /// which is the model's own preprocessing and is applied from the file.
    pub fn check_compatible(&self, expected: &ObsSpec, expected_actions: &ActionSpec) -> Result<(), Error> {
        let obs = &self.meta.obs;
        let actions = &self.meta.actions;
        // One observation's inputs first, then how many observations (`[dqn] history`); a
        // driver of a history model keeps its history (`ObsHistory`): it checks against
        // `with_history(obs_spec(sim), model's history)`.
        let (frame, expected_frame) = (obs.n_inputs / obs.history.max(1), expected.n_inputs / expected.history.max(1));
        let problem = if frame != expected_frame {
            format!("model expects {frame} inputs, environment gives {expected_frame}")
        } else if obs.history != expected.history {
            format!(
                "model takes a history of {} observation(s), the other side {} (`[dqn] history`: models of other \
                 histories neither fuse nor transfer)",
                obs.history, expected.history
            )
        } else if obs.beams != expected.beams {
            format!("model expects {} laser beams, environment has {}", obs.beams, expected.beams)
        } else if obs.range_max != expected.range_max {
            format!("model expects a laser range of {} m, environment has {} m", obs.range_max, expected.range_max)
        } else if obs.is_waypoints() && expected.layout == crate::obs::OBS_LAYOUT {
            "model was trained in the waypoint mode (its heading and distance inputs are the planner's next waypoint \
             and the path's length); the environment gives the goal's own heading and distance"
                .to_string()
        } else if expected.is_waypoints() && obs.layout == crate::obs::OBS_LAYOUT {
            "model was trained without the waypoint mode (its heading and distance inputs are the goal's own); the \
             environment gives the planner's next waypoint and the path's length"
                .to_string()
        } else if obs.layout != expected.layout {
            format!("model expects inputs {:?}, environment gives {:?}", obs.layout, expected.layout)
        } else if actions.angular_velocities.len() != expected_actions.angular_velocities.len() {
            format!(
                "model has {} actions, environment has {}",
                actions.angular_velocities.len(),
                expected_actions.angular_velocities.len()
            )
        } else if actions != expected_actions {
            format!(
                "model actions are v = {} m/s, omega = {:?} rad/s; environment has v = {} m/s, omega = {:?} rad/s",
                actions.linear_velocity,
                actions.angular_velocities,
                expected_actions.linear_velocity,
                expected_actions.angular_velocities
            )
        } else {
            return Ok(());
        };
        Err(Error::Incompatible(problem))
    }

    /// The networks of the file with the prefix of their tensor names: the Q-network (`""`),
    /// then the feature extractor (`extractor.`) if there is one.
    pub fn networks(&self) -> impl Iterator<Item = (&'static str, &MlpParams)> {
        std::iter::once(("", &self.params)).chain(self.extractor.iter().map(|e| (EXTRACTOR_PREFIX, e)))
    }

    /// Number of actions (outputs of the Q-network).
    pub fn n_actions(&self) -> usize {
        self.meta.actions.angular_velocities.len()
    }

    /// Number of observations in [`ModelFile::states`].
    pub fn n_states(&self) -> usize {
        self.states.len() / self.meta.obs.n_inputs.max(1)
    }

    /// The observations of [`ModelFile::states`], one slice of `n_inputs` values each.
    pub fn state_rows(&self) -> std::slice::ChunksExact<'_, f32> {
        self.states.chunks_exact(self.meta.obs.n_inputs.max(1))
    }

    /// The arenas of [`ModelFile::states`], as runs of consecutive states covering them all:
    /// [`ModelMeta::state_arenas`] when recorded, else one run of [`ModelMeta::arena`] (none
    /// without states).
    pub fn state_arena_runs(&self) -> Vec<StateArena> {
        match self.n_states() {
            0 => Vec::new(),
            _ if !self.meta.state_arenas.is_empty() => self.meta.state_arenas.clone(),
            n => vec![StateArena { arena: self.meta.arena.clone(), states: n }],
        }
    }

    /// SHA-256 (64 lowercase hex digits) of the model's tensor data as its file stores it: every
    /// tensor's f32 little-endian values, in file order (`layers.0.weight`, `layers.0.bias`,
    /// `layers.2.weight`, .., then the extractor's in the same order, then `states` and
    /// `state_labels` if there are any). Equal to the hash of the file's data section; the metadata does not enter it.
    /// Lineage records it (so altered states are caught as altered parameters are), and the
    /// model store names private models by it. A model without states hashes as before states
    /// existed.
    pub fn tensor_sha256(&self) -> String {
        let mut hasher = Sha256::new();
        for (_, tensor) in self.data_tensors() {
            let bytes: Vec<u8> = tensor.iter().flat_map(|v| v.to_le_bytes()).collect();
            hasher.update(&bytes);
        }
        hasher.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Every tensor in file order with its name and shape: the networks', then `states`.
    fn data_tensors(&self) -> Vec<(crate::network::TensorSpec, &[f32])> {
        let mut tensors: Vec<(crate::network::TensorSpec, &[f32])> =
            self.networks().flat_map(|(prefix, params)| params.named_tensors(prefix)).collect();
        if let Some(gru) = &self.recurrent {
            for ((name, shape), values) in GRU_TENSORS.iter().zip(gru.shapes()).zip(gru.tensors()) {
                tensors.push((crate::network::TensorSpec { name: format!("{RECURRENT_PREFIX}{name}"), shape }, values));
            }
        }
        if !self.states.is_empty() {
            let shape = vec![self.n_states(), self.meta.obs.n_inputs];
            tensors.push((crate::network::TensorSpec { name: STATES_TENSOR.to_string(), shape }, &self.states));
        }
        if !self.state_labels.is_empty() {
            let shape = vec![self.n_states(), self.n_actions()];
            let spec = crate::network::TensorSpec { name: STATE_LABELS_TENSOR.to_string(), shape };
            tensors.push((spec, &self.state_labels));
        }
        tensors
    }

    /// The tensors and metadata of the file: the networks (their names from
    /// [`MlpParams::named_tensors`]), then `states`.
    fn writer(&self) -> Result<TensorWriter<'_>, String> {
        let mut out = TensorWriter::new();
        let recurrent_units = self.recurrent.as_ref().map(GruParams::units);
        out.meta_entries(self.meta.entries(self.extractor.as_ref().map(MlpParams::hidden), recurrent_units)?);
        for (prefix, params) in self.networks() {
            params.save(prefix, &mut out);
        }
        if let Some(gru) = &self.recurrent {
            gru.save(RECURRENT_PREFIX, &mut out);
        }
        if !self.states.is_empty() {
            out.f32(STATES_TENSOR, vec![self.n_states(), self.meta.obs.n_inputs], &self.states[..]);
        }
        if !self.state_labels.is_empty() {
            out.f32(STATE_LABELS_TENSOR, vec![self.n_states(), self.n_actions()], &self.state_labels[..]);
        }
        Ok(out)
    }

    /// The safetensors bytes, or why the model cannot be written.
    fn encode(&self) -> Result<Vec<u8>, String> {
        self.check_encodable()?;
        let out = self.writer()?;
        let header = out.header()?;
        if header.len() as u64 > MAX_HEADER_BYTES {
            return Err(format!(
                "the header would have {} bytes, more than the {MAX_HEADER_BYTES} a model file may have",
                header.len()
            ));
        }
        Ok(out.to_bytes(&header))
    }

    /// Why the model cannot be written, if it cannot: layer sizes that do not match the
    /// metadata, inconsistent metadata, or a non-finite parameter.
    fn check_encodable(&self) -> Result<(), String> {
        let meta = &self.meta;
        let units = self.recurrent.as_ref().map(GruParams::units);
        let sizes = expected_sizes(meta, self.extractor.as_ref().map(|e| e.hidden()), units);
        if let Some(gru) = &self.recurrent {
            if self.extractor.is_some() {
                return Err("a model has a recurrent layer or a feature extractor, not both".to_string());
            }
            if gru.n_inputs() != meta.obs.n_inputs {
                return Err(format!(
                    "the recurrent layer takes {} inputs, the observation spec {}",
                    gru.n_inputs(),
                    meta.obs.n_inputs
                ));
            }
            for (name, values) in GRU_TENSORS.iter().zip(gru.tensors()) {
                check_finite(&format!("{RECURRENT_PREFIX}{name}"), values)
                    .map_err(|reason| format!("{reason} (diverged training?)"))?;
            }
        }
        if self.params.sizes() != sizes {
            return Err(format!(
                "parameters have layer sizes {:?}, metadata implies {:?} (inputs, hidden, actions)",
                self.params.sizes(),
                sizes
            ));
        }
        if let Some(extractor) = &self.extractor {
            let want = extractor_sizes(meta, extractor.hidden());
            if extractor.sizes() != want {
                return Err(format!(
                    "the feature extractor has layer sizes {:?}, expected {want:?} (inputs, hidden, actions)",
                    extractor.sizes()
                ));
            }
        }
        meta.check_encodable()?;
        check_states_shape(self.states.len(), meta.obs.n_inputs)?;
        check_finite(STATES_TENSOR, &self.states)?;
        check_state_values(&self.meta, &self.states)?;
        check_state_arenas(&self.meta, self.n_states())?;
        check_state_labels(self.state_labels.len(), self.n_states(), self.n_actions())?;
        check_finite(STATE_LABELS_TENSOR, &self.state_labels)?;
        self.check_recorded_hash()?;
        // A model that load would refuse is not written (a diverged training run fails here,
        // naming the tensor, instead of leaving a file nothing can read).
        for (prefix, params) in self.networks() {
            for (spec, values) in params.named_tensors(prefix) {
                check_finite(&spec.name, values).map_err(|reason| format!("{reason} (diverged training?)"))?;
            }
        }
        Ok(())
    }

    /// Parse and check model file bytes, or say what is wrong.
    fn decode(bytes: &[u8]) -> Result<ModelFile, String> {
        let file = TensorReader::parse(bytes)?;
        let tensor_names = file.names();
        let meta = decode_meta(file.metadata(), &tensor_names)?;
        let hidden_text = file.get("hidden").expect("decode_meta checked the hidden entry");
        let extractor_hidden =
            file.get("extractor_hidden").map(|text| parse_hidden_entry("extractor_hidden", text)).transpose()?;
        let units = recurrent_units(file.get("recurrent_units"), extractor_hidden.is_some())?;

        // Tensors: exactly the chain inputs -> hidden.. -> actions (and the extractor's, or
        // the recurrent layer's).
        let sizes = expected_sizes(&meta, extractor_hidden.as_deref(), units);
        let mut networks = vec![("", sizes)];
        if let Some(hidden) = &extractor_hidden {
            networks.push((EXTRACTOR_PREFIX, extractor_sizes(&meta, hidden)));
        }
        let expected_names: Vec<String> = networks
            .iter()
            .flat_map(|(prefix, sizes)| MlpParams::tensor_specs(sizes, prefix).into_iter().flatten())
            .map(|spec| spec.name)
            .chain(units.into_iter().flat_map(|_| GRU_TENSORS.map(|name| format!("{RECURRENT_PREFIX}{name}"))))
            .chain([STATES_TENSOR.to_string(), STATE_LABELS_TENSOR.to_string()])
            .collect();
        let unexpected: Vec<&str> =
            tensor_names.iter().copied().filter(|n| !expected_names.iter().any(|e| e == n)).collect();
        if !unexpected.is_empty() {
            let layers = networks[0].1.len() - 1;
            let extractor_note = if extractor_hidden.is_some() { " plus the extractor's" } else { "" };
            return Err(format!(
                "unexpected tensors {unexpected:?} (hidden = {hidden_text:?} means {layers} layers{extractor_note}: {expected_names:?})"
            ));
        }
        let mut loaded = Vec::with_capacity(networks.len());
        for (prefix, sizes) in networks {
            loaded.push(read_network(&file, &tensor_names, prefix, sizes, hidden_text)?);
        }
        let extractor = if loaded.len() > 1 { loaded.pop() } else { None };
        let params = loaded.pop().expect("the main network");
        let recurrent =
            units.map(|units| read_recurrent(&file, &tensor_names, meta.obs.n_inputs, units)).transpose()?;
        let states = if file.has(STATES_TENSOR) { read_states(&file, meta.obs.n_inputs)? } else { Vec::new() };
        check_state_values(&meta, &states)?;
        let n_actions = meta.actions.angular_velocities.len();
        let state_labels = if file.has(STATE_LABELS_TENSOR) {
            let (values, shape) = file.f32_any(STATE_LABELS_TENSOR)?;
            let n_states = states.len() / meta.obs.n_inputs.max(1);
            if shape != [n_states, n_actions] {
                return Err(format!(
                    "{STATE_LABELS_TENSOR} has shape {shape:?}, expected [{n_states}, {n_actions}] (a label of the \
                     model's {n_actions} actions for each of its {n_states} states)"
                ));
            }
            check_finite(STATE_LABELS_TENSOR, &values)?;
            values
        } else {
            Vec::new()
        };
        let model = ModelFile { params, extractor, recurrent, meta, states, state_labels };
        check_state_arenas(&model.meta, model.n_states())?;
        model.check_recorded_hash()?;
        Ok(model)
    }

    /// Refuse a shared model whose tensor data does not have the hash its lineage records.
    fn check_recorded_hash(&self) -> Result<(), String> {
        let Some(recorded) = self.meta.provenance.shared().and_then(|s| s.tensor_sha256.as_deref()) else {
            return Ok(());
        };
        let actual = self.tensor_sha256();
        if actual != recorded {
            return Err(format!(
                "its tensor data has sha256 {actual}, but its metadata records {recorded} (a corrupt or altered file)"
            ));
        }
        Ok(())
    }
}

/// The `states` tensor of `file`, checked: F32, `[N, n_inputs]` with N >= 1, finite.
fn read_states(file: &TensorReader<'_>, n_inputs: usize) -> Result<Vec<f32>, String> {
    let (values, shape) = file.f32_any(STATES_TENSOR)?;
    if shape.len() != 2 || shape[1] != n_inputs || shape[0] == 0 {
        return Err(format!(
            "{STATES_TENSOR} has shape {shape:?}, expected [N, {n_inputs}] with N >= 1 (observations of the model's {n_inputs} inputs)"
        ));
    }
    check_states_shape(values.len(), n_inputs)?;
    check_finite(STATES_TENSOR, &values)?;
    Ok(values)
}

/// The network of layer widths `sizes` whose tensors are named with `prefix`, read from
/// `file` and checked (present, F32, of the right shape, finite).
fn read_network(
    file: &TensorReader<'_>,
    tensor_names: &[&str],
    prefix: &str,
    sizes: Vec<usize>,
    hidden_text: &str,
) -> Result<MlpParams, String> {
    let (n_inputs, n_actions) = (sizes[0], sizes[sizes.len() - 1]);
    let params = MlpParams::load(prefix, file, &sizes).map_err(|error| match error {
        TensorError::Missing(name) => format!("missing tensor {name} (found {tensor_names:?})"),
        shape @ TensorError::Shape { .. } => {
            format!("{shape} (inputs {n_inputs}, hidden {hidden_text:?}, {n_actions} actions)")
        }
        other => other.to_string(),
    })?;
    for (spec, values) in params.named_tensors(prefix) {
        check_finite(&spec.name, values)?;
    }
    Ok(params)
}

/// The `recurrent_units` entry: a positive count of at most
/// [`MAX_RECURRENT_UNITS`](crate::MAX_RECURRENT_UNITS), never beside an extractor.
fn recurrent_units(entry: Option<&str>, has_extractor: bool) -> Result<Option<usize>, String> {
    let Some(text) = entry else { return Ok(None) };
    match text.parse::<usize>() {
        Ok(units) if (1..=crate::MAX_RECURRENT_UNITS).contains(&units) && !has_extractor => Ok(Some(units)),
        Ok(_) if has_extractor => Err("a model has a recurrent layer or a feature extractor, not both".to_string()),
        _ => Err(format!("recurrent_units {text:?} is not a count of 1 to {} units", crate::MAX_RECURRENT_UNITS)),
    }
}

/// The recurrent layer of `units` units on `n_inputs` inputs, read and checked (present, F32,
/// of the right shapes, finite).
fn read_recurrent(
    file: &TensorReader<'_>,
    tensor_names: &[&str],
    n_inputs: usize,
    units: usize,
) -> Result<GruParams, String> {
    let gru = GruParams::load(RECURRENT_PREFIX, file, &(n_inputs, units)).map_err(|error| match error {
        TensorError::Missing(name) => format!("missing tensor {name} (found {tensor_names:?})"),
        shape @ TensorError::Shape { .. } => format!("{shape} (a GRU of {units} units on {n_inputs} inputs)"),
        other => other.to_string(),
    })?;
    for (name, values) in GRU_TENSORS.iter().zip(gru.tensors()) {
        check_finite(&format!("{RECURRENT_PREFIX}{name}"), values)?;
    }
    Ok(gru)
}

/// Refuse `states` holding an observation no robot of the model's spec can see
/// ([`ObsSpec::check_observation`](crate::ObsSpec::check_observation)).
fn check_state_values(meta: &ModelMeta, states: &[f32]) -> Result<(), String> {
    for (row, observation) in states.chunks_exact(meta.obs.n_inputs.max(1)).enumerate() {
        meta.obs
            .check_observation(observation)
            .map_err(|reason| format!("{STATES_TENSOR} row {row} is not an observation: {reason}"))?;
    }
    Ok(())
}

/// Refuse a `state_arenas` entry whose runs do not add up to the `n_states` states.
fn check_state_arenas(meta: &ModelMeta, n_states: usize) -> Result<(), String> {
    if meta.state_arenas.is_empty() {
        return Ok(());
    }
    let total = meta.state_arenas.iter().fold(0usize, |sum, run| sum.saturating_add(run.states));
    if total != n_states {
        return Err(format!("state_arenas counts {total} states, the {STATES_TENSOR} tensor holds {n_states}"));
    }
    Ok(())
}

/// Refuse `state_labels` of `len` values that are not one label of `n_actions` values for each
/// of `n_states` states (or none).
fn check_state_labels(len: usize, n_states: usize, n_actions: usize) -> Result<(), String> {
    if len != 0 && len != n_states * n_actions {
        return Err(format!(
            "{STATE_LABELS_TENSOR} holds {len} values, not one label of {n_actions} actions for each of the \
             {n_states} states"
        ));
    }
    Ok(())
}

/// Refuse `states` of `len` values that are not whole observations of `n_inputs` values, or
/// more than [`MAX_STATE_VALUES`].
fn check_states_shape(len: usize, n_inputs: usize) -> Result<(), String> {
    if n_inputs == 0 || !len.is_multiple_of(n_inputs) {
        return Err(format!("{STATES_TENSOR} holds {len} values, not whole observations of {n_inputs} inputs"));
    }
    if len as u64 > MAX_STATE_VALUES {
        return Err(format!(
            "{STATES_TENSOR} holds {len} values ({} observations), more than the {MAX_STATE_VALUES} a model file may have",
            len / n_inputs
        ));
    }
    Ok(())
}

/// The bytes of the model file at `path`, read only after checking that it is a regular file
/// of at most [`MAX_MODEL_FILE_BYTES`] whose header length fits the cap and the file, and whose
/// header's tensors need exactly the rest of the file. A file that passes is read whole (never
/// more than its size, even if the size lies); one that does not is refused naming the limit.
fn read_model_bytes(path: &Path) -> Result<Vec<u8>, Error> {
    use std::io::Read;
    let io = |error| Error::Io { action: "read model file", path: path.to_path_buf(), error };
    let refuse = |reason: String| Err(model_error(path, reason));
    let size = lfrl_sim::regular_file_size(path).map_err(|error| match error {
        lfrl_sim::ReadError::Io(error) => io(error),
        refused => model_error(path, refused.to_string()),
    })?;
    if size > MAX_MODEL_FILE_BYTES {
        return refuse(format!(
            "the file has {size} bytes, more than the {MAX_MODEL_FILE_BYTES} of the largest model \
             (two networks of {MAX_PARAMETERS} f32 parameters, {MAX_STATE_VALUES} f32 states, as many \
             state labels and a {MAX_HEADER_BYTES}-byte header)"
        ));
    }
    let mut file = std::fs::File::open(path).map_err(io)?;
    let mut read_up_to = |bytes: &mut Vec<u8>, total: u64| {
        let more = total.saturating_sub(bytes.len() as u64);
        (&mut file).take(more).read_to_end(bytes).map(|_| ()).map_err(io)
    };
    let mut bytes = Vec::new();
    read_up_to(&mut bytes, TEXT_PROBE_BYTES as u64)?;
    if bytes.len() < 8 || is_text(&bytes) {
        return Ok(bytes); // decode says what it is
    }
    if bytes.starts_with(MCAP_MAGIC) {
        return refuse(
            "this is an MCAP recording (`--mcap`; open it in Foxglove), not a safetensors model".to_string(),
        );
    }
    let header_len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
    if header_len > MAX_HEADER_BYTES {
        return refuse(format!(
            "not a valid safetensors file: the header length says {header_len} bytes, more than the \
             {MAX_HEADER_BYTES} a model file may have"
        ));
    }
    let rest = size.saturating_sub(8);
    if header_len > rest {
        return refuse(format!("not a valid safetensors file: {}", truncated_header_reason(header_len, rest)));
    }
    read_up_to(&mut bytes, 8 + header_len)?;
    // A header that does not parse is left to decode; the file's size bounds what is read.
    let mut total = size;
    if let Some(data_len) =
        scan_header(bytes.get(8..).unwrap_or_default()).map_err(|reason| model_error(path, reason))?
    {
        if data_len != rest - header_len {
            return refuse(format!(
                "not a valid safetensors file: the tensor data does not match the sizes in the header: \
                 they need {data_len} bytes, {} follow the header (truncated file, or extra bytes)",
                rest - header_len
            ));
        }
        total = 8 + header_len + data_len;
    }
    // One byte more than expected, so a file that grew (or whose size lies) is refused by decode.
    read_up_to(&mut bytes, total + 1)?;
    Ok(bytes)
}

/// Stands for the path in errors of [`ModelFile::to_bytes`] and [`ModelFile::from_bytes`].
const IN_MEMORY: &str = "(in memory)";

fn model_error(path: &Path, reason: String) -> Error {
    Error::Model { path: path.display().to_string(), reason }
}

/// `[n_inputs (+ n_actions with an extractor), hidden.., n_actions]`.
fn expected_sizes(meta: &ModelMeta, extractor_hidden: Option<&[usize]>, recurrent_units: Option<usize>) -> Vec<usize> {
    let n_actions = meta.actions.angular_velocities.len();
    let extra = if extractor_hidden.is_some() { n_actions } else { 0 } + recurrent_units.unwrap_or(0);
    let mut sizes = vec![meta.obs.n_inputs + extra];
    sizes.extend_from_slice(&meta.hidden);
    sizes.push(n_actions);
    sizes
}

/// `[n_inputs, extractor_hidden.., n_actions]`.
fn extractor_sizes(meta: &ModelMeta, hidden: &[usize]) -> Vec<usize> {
    let mut sizes = vec![meta.obs.n_inputs];
    sizes.extend_from_slice(hidden);
    sizes.push(meta.actions.angular_velocities.len());
    sizes
}

#[cfg(test)]
mod tests;
