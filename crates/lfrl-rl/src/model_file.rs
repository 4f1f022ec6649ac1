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

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::Error;
use crate::network::{MAX_PARAMETERS, MlpParams};
use crate::provenance::{LINEAGE_KEYS, Provenance};

/// Value of the `format` metadata entry of every LFRL model file.
pub const FORMAT: &str = "lfrl-q-network";
/// The model file version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// The `format` entry of a training state ([`TrainState`](crate::TrainState)), named in the
/// error when one is given as a model.
pub(crate) const TRAIN_STATE_FORMAT: &str = "lfrl-train-state";

/// Metadata keys written by [`ModelFile`] besides the lineage; [`ModelMeta::extra`] may not use them.
const RESERVED_KEYS: [&str; 9] =
    ["format", "format_version", "obs_spec", "action_spec", "hidden", "arena", "env_steps", "seed", "extractor_hidden"];

/// A key [`ModelMeta::extra`] may not use: a standard entry or a lineage entry.
fn is_reserved(key: &str) -> bool {
    RESERVED_KEYS.contains(&key) || LINEAGE_KEYS.contains(&key)
}

/// Tensor name prefix of the embedded feature extractor.
const EXTRACTOR_PREFIX: &str = "extractor.";

/// Name of the optional tensor of observations ([`ModelFile::states`]).
pub const STATES_TENSOR: &str = "states";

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
/// [`MAX_PARAMETERS`] f32 parameters each and the largest `states` tensor
/// ([`MAX_STATE_VALUES`] f32), 513,048,584 bytes.
pub const MAX_MODEL_FILE_BYTES: u64 = 8 + MAX_HEADER_BYTES + 2 * 4 * MAX_PARAMETERS + 4 * MAX_STATE_VALUES;

/// Bytes at the start of a file that tell text from a binary model.
const TEXT_PROBE_BYTES: usize = 64;

/// What the network's inputs are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObsSpec {
    /// Number of inputs (28).
    pub n_inputs: usize,
    /// Laser beams among them (24).
    pub beams: usize,
    /// Laser range (m) at which readings saturate (3.5).
    pub range_max: f32,
    /// Order of the inputs, e.g. `ranges[24],heading,goal_distance,min_range,min_range_index`.
    pub layout: String,
    /// Per-input multiplier applied to raw observations before layer 0; `n_inputs` values.
    pub input_scale: Vec<f32>,
}

/// What the network's outputs mean: output `a` drives at `linear_velocity` and
/// `angular_velocities[a]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionSpec {
    /// Forward speed (m/s) of every action.
    pub linear_velocity: f32,
    /// Turn rate (rad/s) of each action, e.g. `[1.5, 0.75, 0, -0.75, -1.5]`.
    pub angular_velocities: Vec<f32>,
}

/// A spec in words, for errors that compare two: `28 inputs (ranges[24],..), 24 beams, laser
/// range 3.5 m, 5 actions (v = 0.15 m/s, omega = [1.5, ..] rad/s)`.
pub fn describe_spec(obs: &ObsSpec, actions: &ActionSpec) -> String {
    format!(
        "{} inputs ({}), {} beams, laser range {} m, {} actions (v = {} m/s, omega = {:?} rad/s)",
        obs.n_inputs,
        obs.layout,
        obs.beams,
        obs.range_max,
        actions.angular_velocities.len(),
        actions.linear_velocity,
        actions.angular_velocities
    )
}

/// Everything in a model file besides the parameters.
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
    /// Other entries (e.g. `episodes`, `gamma`), stored as metadata entries of their own.
    pub extra: BTreeMap<String, String>,
}

/// A Q-network with its metadata, as stored in a `.st` (safetensors) file.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelFile {
    /// The parameters (PyTorch layout).
    pub params: MlpParams,
    /// The frozen feature extractor whose outputs are appended to the inputs of `params`
    /// (feature-extractor transfer), or `None` for a plain Q-network.
    pub extractor: Option<MlpParams>,
    /// What the parameters mean.
    pub meta: ModelMeta,
    /// Raw observations the model was trained or distilled on, `[N, meta.obs.n_inputs]` row by
    /// row (the file's `states` tensor); empty for none (no tensor is written).
    pub states: Vec<f32>,
}

impl ModelFile {
    /// Write the model to `path`: first to a temporary file in the same folder, then renamed over
    /// `path`, so `path` never holds a half-written model.
    pub fn save(&self, path: &Path) -> Result<(), Error> {
        let bytes = self.encode().map_err(|reason| model_error(path, reason))?;
        if path.file_name().is_none() {
            return Err(model_error(path, "is not a file name".to_string()));
        }
        write_atomic(path, &bytes).map_err(|error| Error::Io {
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
        let problem = if obs.n_inputs != expected.n_inputs {
            format!("model expects {} inputs, environment gives {}", obs.n_inputs, expected.n_inputs)
        } else if obs.beams != expected.beams {
            format!("model expects {} laser beams, environment has {}", obs.beams, expected.beams)
        } else if obs.range_max != expected.range_max {
            format!("model expects a laser range of {} m, environment has {} m", obs.range_max, expected.range_max)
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

    /// Number of observations in [`ModelFile::states`].
    pub fn n_states(&self) -> usize {
        self.states.len() / self.meta.obs.n_inputs.max(1)
    }

    /// The observations of [`ModelFile::states`], one slice of `n_inputs` values each.
    pub fn state_rows(&self) -> std::slice::ChunksExact<'_, f32> {
        self.states.chunks_exact(self.meta.obs.n_inputs.max(1))
    }

    /// SHA-256 (64 lowercase hex digits) of the model's tensor data as its file stores it: every
    /// tensor's f32 little-endian values, in file order (`layers.0.weight`, `layers.0.bias`,
    /// `layers.2.weight`, .., then the extractor's in the same order, then `states` if there
    /// are any). Equal to the hash of the file's data section; the metadata does not enter it.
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
        if !self.states.is_empty() {
            let shape = vec![self.n_states(), self.meta.obs.n_inputs];
            tensors.push((crate::network::TensorSpec { name: STATES_TENSOR.to_string(), shape }, &self.states));
        }
        tensors
    }

    /// The safetensors bytes, or why the model cannot be written.
    fn encode(&self) -> Result<Vec<u8>, String> {
        self.check_encodable()?;
        let metadata = self.metadata_entries()?;

        // Header: {"__metadata__": {..}, "layers.0.bias": {dtype, shape, data_offsets}, ..}.
        let mut header = serde_json::Map::new();
        header.insert("__metadata__".to_string(), serde_json::to_value(&metadata).map_err(|e| e.to_string())?);
        let mut data: Vec<&[f32]> = Vec::new();
        let mut offset = 0usize;
        let mut entries = BTreeMap::new();
        for (spec, values) in self.data_tensors() {
            let end = offset + 4 * values.len();
            let entry = serde_json::json!({ "dtype": "F32", "shape": spec.shape, "data_offsets": [offset, end] });
            entries.insert(spec.name, entry);
            data.push(values);
            offset = end;
        }
        header.extend(entries);
        let mut header = serde_json::to_string(&header).map_err(|e| e.to_string())?.into_bytes();
        header.resize(header.len().next_multiple_of(8), b' ');
        if header.len() as u64 > MAX_HEADER_BYTES {
            return Err(format!(
                "the header would have {} bytes, more than the {MAX_HEADER_BYTES} a model file may have",
                header.len()
            ));
        }

        let mut bytes = Vec::with_capacity(8 + header.len() + offset);
        bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&header);
        for values in data {
            for v in values {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        Ok(bytes)
    }

    /// Why the model cannot be written, if it cannot: layer sizes that do not match the
    /// metadata, inconsistent metadata, or a non-finite parameter.
    fn check_encodable(&self) -> Result<(), String> {
        let meta = &self.meta;
        let sizes = expected_sizes(meta, self.extractor.as_ref().map(|e| e.hidden()));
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
        if meta.obs.input_scale.len() != meta.obs.n_inputs {
            return Err(format!(
                "input_scale has {} values, obs_spec has {} inputs",
                meta.obs.input_scale.len(),
                meta.obs.n_inputs
            ));
        }
        check_meta_finite(meta)?;
        check_states_shape(self.states.len(), meta.obs.n_inputs)?;
        check_finite(STATES_TENSOR, &self.states)?;
        if let Some(key) = meta.extra.keys().find(|k| is_reserved(k)) {
            return Err(format!("extra metadata entry {key:?} would overwrite a standard entry"));
        }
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

    /// The `__metadata__` entries of the file.
    fn metadata_entries(&self) -> Result<BTreeMap<String, String>, String> {
        let meta = &self.meta;
        let mut metadata = BTreeMap::new();
        metadata.insert("format".to_string(), FORMAT.to_string());
        metadata.insert("format_version".to_string(), meta.format_version.to_string());
        metadata.insert("obs_spec".to_string(), serde_json::to_string(&meta.obs).map_err(|e| e.to_string())?);
        metadata.insert("action_spec".to_string(), serde_json::to_string(&meta.actions).map_err(|e| e.to_string())?);
        metadata.insert("hidden".to_string(), hidden_string(&meta.hidden));
        metadata.insert("arena".to_string(), meta.arena.clone());
        metadata.insert("env_steps".to_string(), meta.env_steps.to_string());
        metadata.insert("seed".to_string(), meta.seed.to_string());
        if let Some(extractor) = &self.extractor {
            metadata.insert("extractor_hidden".to_string(), hidden_string(extractor.hidden()));
        }
        metadata.extend(meta.provenance.entries());
        metadata.extend(meta.extra.iter().map(|(k, v)| (k.clone(), v.clone())));
        Ok(metadata)
    }

    /// Parse and check model file bytes, or say what is wrong.
    fn decode(bytes: &[u8]) -> Result<ModelFile, String> {
        if bytes.is_empty() {
            return Err("not a valid safetensors file: the file is empty".to_string());
        }
        // The parser keeps the last of repeated keys; a file holding two is refused instead.
        if let Some(header_len) = bytes.get(..8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
            && let Some(header) = usize::try_from(header_len).ok().and_then(|n| bytes.get(8..8usize.checked_add(n)?))
        {
            scan_header(header)?;
        }
        let file = SafeTensors::deserialize(bytes).map_err(|e| not_safetensors(bytes, &e))?;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| not_safetensors(bytes, &e))?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let mut tensor_names: Vec<&str> = file.names();
        tensor_names.sort_unstable();
        let meta = decode_meta(&metadata, &tensor_names)?;
        let hidden_text = metadata.get("hidden").expect("decode_meta checked the hidden entry");
        let extractor_hidden =
            match metadata.get("extractor_hidden") {
                Some(text) => Some(parse_hidden(text).ok_or_else(|| {
                    format!("extractor_hidden {text:?} is not a list of positive sizes like \"64,64\"")
                })?),
                None => None,
            };

        // Tensors: exactly the chain inputs -> hidden.. -> actions (and the extractor's).
        let sizes = expected_sizes(&meta, extractor_hidden.as_deref());
        let mut networks = vec![("", sizes)];
        if let Some(hidden) = &extractor_hidden {
            networks.push((EXTRACTOR_PREFIX, extractor_sizes(&meta, hidden)));
        }
        let expected_names: Vec<String> = networks
            .iter()
            .flat_map(|(prefix, sizes)| MlpParams::tensor_specs(sizes, prefix).into_iter().flatten())
            .map(|spec| spec.name)
            .chain(std::iter::once(STATES_TENSOR.to_string()))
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
        let states = match tensor_names.binary_search(&STATES_TENSOR) {
            Ok(_) => read_states(&file, meta.obs.n_inputs)?,
            Err(_) => Vec::new(),
        };
        let model = ModelFile { params, extractor, meta, states };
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

/// The metadata of a model file, checked; `tensor_names` (sorted) for the error of a file
/// that is not an lfrl model.
fn decode_meta(metadata: &HashMap<String, String>, tensor_names: &[&str]) -> Result<ModelMeta, String> {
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
    let hidden = parse_hidden(hidden_text)
        .ok_or_else(|| format!("hidden {hidden_text:?} is not a list of positive sizes like \"64,64\""))?;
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
    if actions.angular_velocities.is_empty() {
        return Err("action_spec has no actions".to_string());
    }
    let provenance = Provenance::from_entries(metadata)?;
    let meta =
        ModelMeta { format_version, obs, actions, hidden, arena, env_steps, seed, provenance, extra: BTreeMap::new() };
    check_meta_finite(&meta)?;
    let extra: BTreeMap<String, String> =
        metadata.iter().filter(|(k, _)| !is_reserved(k)).map(|(k, v)| (k.clone(), v.clone())).collect();
    Ok(ModelMeta { extra, ..meta })
}

/// The `states` tensor of `file`, checked: F32, `[N, n_inputs]` with N >= 1, finite.
fn read_states(file: &SafeTensors<'_>, n_inputs: usize) -> Result<Vec<f32>, String> {
    let view = file.tensor(STATES_TENSOR).map_err(|e| format!("tensor {STATES_TENSOR}: {e}"))?;
    if view.dtype() != Dtype::F32 {
        return Err(format!("{STATES_TENSOR} has dtype {}, expected F32", view.dtype()));
    }
    let shape = view.shape();
    if shape.len() != 2 || shape[1] != n_inputs || shape[0] == 0 {
        return Err(format!(
            "{STATES_TENSOR} has shape {shape:?}, expected [N, {n_inputs}] with N >= 1 (observations of the model's {n_inputs} inputs)"
        ));
    }
    let values: Vec<f32> = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    check_states_shape(values.len(), n_inputs)?;
    check_finite(STATES_TENSOR, &values)?;
    Ok(values)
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

/// Refuse a non-finite number in the metadata (`obs_spec.input_scale` of `1e300` reads as an
/// infinity in f32, and the policy would then output constants).
fn check_meta_finite(meta: &ModelMeta) -> Result<(), String> {
    let fields = [
        ("obs_spec.range_max", std::slice::from_ref(&meta.obs.range_max)),
        ("obs_spec.input_scale", meta.obs.input_scale.as_slice()),
        ("action_spec.linear_velocity", std::slice::from_ref(&meta.actions.linear_velocity)),
        ("action_spec.angular_velocities", meta.actions.angular_velocities.as_slice()),
    ];
    fields.into_iter().try_for_each(|(name, values)| check_finite(name, values))
}

/// The network of layer widths `sizes` whose tensors are named with `prefix`, read from
/// `file` and checked (present, F32, of the right shape, finite).
fn read_network(
    file: &SafeTensors<'_>,
    tensor_names: &[&str],
    prefix: &str,
    sizes: Vec<usize>,
    hidden_text: &str,
) -> Result<MlpParams, String> {
    let n_layers = sizes.len() - 1;
    let mut weights = Vec::with_capacity(n_layers);
    let mut biases = Vec::with_capacity(n_layers);
    for [weight, bias] in MlpParams::tensor_specs(&sizes, prefix) {
        for (spec, values_of_kind) in [(weight, &mut weights), (bias, &mut biases)] {
            let name = &spec.name;
            let view = file.tensor(name).map_err(|_| format!("missing tensor {name} (found {tensor_names:?})"))?;
            if view.dtype() != Dtype::F32 {
                return Err(format!("{name} has dtype {}, expected F32", view.dtype()));
            }
            if view.shape() != spec.shape.as_slice() {
                return Err(format!(
                    "{name} has shape {:?}, expected {:?} (inputs {}, hidden {hidden_text:?}, {} actions)",
                    view.shape(),
                    spec.shape,
                    sizes[0],
                    sizes[n_layers]
                ));
            }
            let values: Vec<f32> =
                view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            check_finite(name, &values)?;
            values_of_kind.push(values);
        }
    }
    MlpParams::new(sizes, weights, biases).map_err(|e| e.to_string())
}

/// Why `bytes` did not parse as safetensors, in the words of a user holding the wrong file: text
/// (a JSON or TOML file given as a model), a truncated file, or the parser's own reason.
fn not_safetensors(bytes: &[u8], error: &safetensors::SafeTensorError) -> String {
    let head = &bytes[..bytes.len().min(TEXT_PROBE_BYTES)];
    let reason = if is_text(head) {
        text_reason(head)
    } else if bytes.len() < 8 {
        format!("the file has {} bytes, fewer than the 8 of the header length", bytes.len())
    } else {
        let header_len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
        let rest = bytes.len() as u64 - 8;
        if header_len > rest {
            truncated_header_reason(header_len, rest)
        } else if let safetensors::SafeTensorError::MetadataIncompleteBuffer = error {
            "the tensor data does not match the sizes in the header (truncated file, or extra bytes)".to_string()
        } else {
            error.to_string()
        }
    };
    format!("not a valid safetensors file: {reason}")
}

/// Whether the start of a file is text (a JSON or TOML file given as a model).
fn is_text(head: &[u8]) -> bool {
    head.iter().all(|b| b.is_ascii_graphic() || b.is_ascii_whitespace())
        || std::str::from_utf8(head).is_ok_and(|text| !text.contains('\0'))
}

fn text_reason(head: &[u8]) -> String {
    let start: String = String::from_utf8_lossy(head).lines().next().unwrap_or("").chars().take(24).collect();
    format!("it is text starting with {start:?}, not a binary safetensors model")
}

fn truncated_header_reason(header_len: u64, rest: u64) -> String {
    format!("the header length says {header_len} bytes but only {rest} follow (truncated or not safetensors)")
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
             (two networks of {MAX_PARAMETERS} f32 parameters, {MAX_STATE_VALUES} f32 states and a \
             {MAX_HEADER_BYTES}-byte header)"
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

/// Scan the JSON header of a safetensors file: an error for a key given twice (at the top
/// level or in `__metadata__`); otherwise the bytes of tensor data the header's entries need
/// (the largest end offset), or `None` for a header that does not parse as one (the
/// safetensors parser then says why).
fn scan_header(header: &[u8]) -> Result<Option<u64>, String> {
    let mut deserializer = serde_json::Deserializer::from_slice(header);
    match serde::Deserializer::deserialize_map(&mut deserializer, HeaderScan) {
        Ok(Ok(data_len)) => Ok(Some(data_len)),
        Ok(Err(duplicate)) => Err(duplicate),
        Err(_) => Ok(None),
    }
}

/// The visitor of [`scan_header`].
struct HeaderScan;

/// The one field of a tensor entry [`scan_header`] needs.
#[derive(Deserialize)]
struct TensorEntry {
    data_offsets: (u64, u64),
}

impl<'de> serde::de::Visitor<'de> for HeaderScan {
    type Value = Result<u64, String>;

    fn expecting(&self, formatter: &mut std::fmt::Formatter) -> std::fmt::Result {
        formatter.write_str("a safetensors header")
    }

    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let mut keys = std::collections::HashSet::new();
        let mut data_len = 0u64;
        let mut duplicate = None;
        while let Some(key) = map.next_key::<String>()? {
            if key == "__metadata__" {
                let MetadataKeys(repeated) = map.next_value()?;
                if let Some(repeated) = repeated {
                    duplicate.get_or_insert(format!("metadata entry {repeated:?} appears twice in the header"));
                }
            } else {
                data_len = data_len.max(map.next_value::<TensorEntry>()?.data_offsets.1);
            }
            if !keys.insert(key.clone()) {
                duplicate.get_or_insert(format!("tensor key {key:?} appears twice in the header"));
            }
        }
        Ok(duplicate.map_or(Ok(data_len), Err))
    }
}

/// The first key of `__metadata__` given twice, if one is.
struct MetadataKeys(Option<String>);

impl<'de> Deserialize<'de> for MetadataKeys {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Keys;
        impl<'de> serde::de::Visitor<'de> for Keys {
            type Value = MetadataKeys;
            fn expecting(&self, formatter: &mut std::fmt::Formatter) -> std::fmt::Result {
                formatter.write_str("a map of strings")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<MetadataKeys, A::Error> {
                let mut keys = std::collections::HashSet::new();
                let mut repeated = None;
                while let Some(key) = map.next_key::<String>()? {
                    map.next_value::<serde::de::IgnoredAny>()?;
                    if !keys.insert(key.clone()) {
                        repeated.get_or_insert(key);
                    }
                }
                Ok(MetadataKeys(repeated))
            }
        }
        deserializer.deserialize_map(Keys)
    }
}

/// Stands for the path in errors of [`ModelFile::to_bytes`] and [`ModelFile::from_bytes`].
const IN_MEMORY: &str = "(in memory)";

fn model_error(path: &Path, reason: String) -> Error {
    Error::Model { path: path.display().to_string(), reason }
}

/// `name holds a non-finite value (NaN) at index 3` for the first NaN or infinity in `values`.
fn check_finite(name: &str, values: &[f32]) -> Result<(), String> {
    match values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((index, value)) => Err(format!("{name} holds a non-finite value ({value}) at index {index}")),
        None => Ok(()),
    }
}

/// `[n_inputs (+ n_actions with an extractor), hidden.., n_actions]`.
fn expected_sizes(meta: &ModelMeta, extractor_hidden: Option<&[usize]>) -> Vec<usize> {
    let n_actions = meta.actions.angular_velocities.len();
    let mut sizes = vec![meta.obs.n_inputs + if extractor_hidden.is_some() { n_actions } else { 0 }];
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

/// `[64, 64]` -> `"64,64"`; no hidden layers -> `""`.
fn hidden_string(hidden: &[usize]) -> String {
    hidden.iter().map(usize::to_string).collect::<Vec<_>>().join(",")
}

fn parse_hidden(text: &str) -> Option<Vec<usize>> {
    if text.trim().is_empty() {
        return Some(Vec::new());
    }
    text.split(',').map(|s| s.trim().parse().ok().filter(|&n: &usize| n > 0)).collect()
}

/// Write `bytes` to `path` atomically: to a temporary file `.<name>.<pid>-<n>.tmp` in the same
/// folder (which must exist), synced, then renamed over `path`. So `path` holds either its old
/// content or all of `bytes`, and on failure the temporary file is removed. The name is unique
/// per process and call, so concurrent writes never share a temporary file.
///
/// `path` must be a regular file or absent ([`write_target`]): a folder, FIFO, device or socket
/// there is refused, never replaced. A symlink is written through, as `cp` and `>` do: its target
/// gets the new content and the link stays. Temporary files of the target left by killed
/// processes are removed first ([`remove_stale_temporaries`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    write_atomic_with(path, |tmp| std::fs::File::create(tmp).and_then(|mut file| file.write_all(bytes)))
}

/// [`write_atomic`] for content that `write` puts into the temporary file it is given (a
/// serializer that writes to a path): the file is then synced and renamed over `path`, or
/// removed when anything failed.
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&Path) -> std::io::Result<()>) -> std::io::Result<()> {
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let target = write_target(path)?;
    let path = target.as_path();
    let dir = folder_of(path);
    let name = path.file_name().unwrap_or("out".as_ref());
    remove_stale_temporaries(dir, name);
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    tmp_name.push(format!(".{}-{n}.tmp", std::process::id()));
    let tmp = dir.join(tmp_name);
    let written = write(&tmp)
        .and_then(|()| std::fs::File::open(&tmp).and_then(|file| file.sync_all()))
        .and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// The folder a file goes into (`.` for a bare file name).
fn folder_of(path: &Path) -> &Path {
    path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// The most symlinks [`write_target`] follows (Linux's own limit is 40).
const MAX_SYMLINKS: usize = 40;

/// The file a write to `path` replaces: `path` itself when it is a regular file or absent; for a
/// symlink, the file it points to (followed to the end, which may be absent). Refused, with an
/// [`InvalidInput`](std::io::ErrorKind::InvalidInput) error saying what is there: a folder, a
/// FIFO, a device, a socket, or a symlink loop.
pub fn write_target(path: &Path) -> std::io::Result<std::path::PathBuf> {
    let mut target = path.to_path_buf();
    for _ in 0..=MAX_SYMLINKS {
        let file_type = match std::fs::symlink_metadata(&target) {
            Ok(metadata) => metadata.file_type(),
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(target),
            Err(error) => return Err(error),
        };
        if file_type.is_file() {
            return Ok(target);
        }
        if !file_type.is_symlink() {
            let what = describe_file_type(&file_type);
            let reason = if target == path {
                format!("is {what}, not a regular file; lfrl only replaces regular files")
            } else {
                format!("is a symlink to {}, which is {what}, not a regular file", target.display())
            };
            return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, reason));
        }
        let link = std::fs::read_link(&target)?;
        target = folder_of(&target).join(link);
    }
    let reason = format!("is a symlink that leads through more than {MAX_SYMLINKS} links");
    Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, reason))
}

/// `a folder`, `a FIFO (named pipe)`, `a character device`, ..
fn describe_file_type(file_type: &std::fs::FileType) -> &'static str {
    if file_type.is_dir() {
        return "a folder";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if file_type.is_fifo() {
            return "a FIFO (named pipe)";
        }
        if file_type.is_char_device() {
            return "a character device";
        }
        if file_type.is_block_device() {
            return "a block device";
        }
        if file_type.is_socket() {
            return "a socket";
        }
    }
    "not a regular file"
}

/// Remove the temporary files of [`write_atomic`] for `name` in `dir` that processes no longer
/// running left behind (killed mid-write): exactly the regular files `.<name>.<pid>-<n>.tmp`
/// whose `<pid>` is no live process on this machine. Temporaries of live processes (this one
/// included) are kept; on platforms without a liveness check (not Unix) none are removed.
/// Failures are ignored: the cleanup is a courtesy, the write does not depend on it.
pub fn remove_stale_temporaries(dir: &Path, name: &std::ffi::OsStr) {
    let Some(name) = name.to_str() else { return };
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(pid) = file_name.to_str().and_then(|file| temporary_pid(file, name)) else { continue };
        if process_is_gone(pid) && entry.file_type().is_ok_and(|t| t.is_file()) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// The `<pid>` of `.<name>.<pid>-<n>.tmp`, or `None` for any other file name.
fn temporary_pid(file: &str, name: &str) -> Option<i32> {
    let rest = file.strip_prefix('.')?.strip_prefix(name)?.strip_prefix('.')?.strip_suffix(".tmp")?;
    let (pid, n) = rest.split_once('-')?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if !digits(pid) || !digits(n) {
        return None;
    }
    pid.parse().ok().filter(|&pid: &i32| pid > 0)
}

/// Whether no process `pid` runs on this machine (`kill(pid, 0)` fails with `ESRCH`).
#[cfg(unix)]
fn process_is_gone(pid: i32) -> bool {
    // SAFETY: signal 0 sends nothing; it only asks whether `pid` (> 0: one process) exists.
    let result = unsafe { libc::kill(pid, 0) };
    result != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH)
}

/// Without a liveness check, every process counts as running: nothing is removed.
#[cfg(not(unix))]
fn process_is_gone(_pid: i32) -> bool {
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn obs_spec(n_inputs: usize) -> ObsSpec {
        ObsSpec {
            n_inputs,
            beams: 24,
            range_max: 3.5,
            layout: "ranges[24],heading,goal_distance,min_range,min_range_index".to_string(),
            input_scale: vec![1.0 / 3.5; n_inputs],
        }
    }

    fn action_spec() -> ActionSpec {
        ActionSpec { linear_velocity: 0.15, angular_velocities: vec![1.5, 0.75, 0.0, -0.75, -1.5] }
    }

    fn model(n_inputs: usize, hidden: &[usize]) -> ModelFile {
        let mut sizes = vec![n_inputs];
        sizes.extend_from_slice(hidden);
        sizes.push(5);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut extra = BTreeMap::new();
        extra.insert("episodes".to_string(), "17".to_string());
        let provenance = Provenance::Shared(crate::SharedOrigin {
            generation: 2,
            tensor_sha256: None,
            inputs: vec![crate::FusedInput {
                file: "env1.st".to_string(),
                role: crate::InputRole::Private,
                arena: "env1".to_string(),
                seed: 3,
                generation: None,
                sha256: "0f".repeat(32),
            }],
            fusion_config: r#"{"samples":50000}"#.to_string(),
            fit: crate::FitReport { r2: 0.875, mse: 0.5, action_agreement: 0.9, mean_regret: 0.01 },
        });
        ModelFile {
            params: MlpParams::new_random(&sizes, &mut rng),
            extractor: None,
            meta: ModelMeta {
                format_version: FORMAT_VERSION,
                obs: obs_spec(n_inputs),
                actions: action_spec(),
                hidden: hidden.to_vec(),
                arena: "env1".to_string(),
                env_steps: 123_456,
                seed: u64::MAX,
                provenance,
                extra,
            },
            states: Vec::new(),
        }
    }

    /// A safetensors file with the given tensors (all F32) and metadata.
    fn raw_file(tensors: &[(&str, Vec<usize>)], metadata: Option<BTreeMap<String, String>>) -> Vec<u8> {
        let buffers: Vec<Vec<u8>> = tensors.iter().map(|(_, s)| vec![0u8; 4 * s.iter().product::<usize>()]).collect();
        let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
            .iter()
            .zip(&buffers)
            .map(|((name, shape), data)| {
                (name.to_string(), safetensors::tensor::TensorView::new(Dtype::F32, shape.clone(), data).unwrap())
            })
            .collect();
        safetensors::serialize(views, metadata.map(|m| m.into_iter().collect())).unwrap()
    }

    /// The metadata of `model` as written, for building variants.
    fn metadata_of(model: &ModelFile) -> BTreeMap<String, String> {
        let bytes = model.to_bytes().unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        header.metadata().clone().unwrap().into_iter().collect()
    }

    fn error_of(bytes: &[u8]) -> String {
        ModelFile::from_bytes(bytes).unwrap_err().to_string()
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.st");
        for hidden in [&[64, 64][..], &[32, 16, 8], &[]] {
            let original = model(28, hidden);
            original.save(&path).unwrap();
            let loaded = ModelFile::load(&path).unwrap();
            assert_eq!(loaded, original);
            let bits = |p: &MlpParams| p.tensors().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&loaded.params), bits(&original.params));
            assert_eq!(std::fs::read(&path).unwrap(), original.to_bytes().unwrap(), "same model, same bytes");
        }
    }

    /// A model with `n` states of distinct values.
    fn with_states(n: usize) -> ModelFile {
        let mut m = model(28, &[8]);
        m.states = (0..n * 28).map(|i| i as f32 * 0.01).collect();
        m
    }

    #[test]
    fn states_survive_save_and_load_and_networks_ignore_them() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("states.st");
        let m = with_states(3);
        m.save(&path).unwrap();
        let loaded = ModelFile::load(&path).unwrap();
        assert_eq!(loaded, m);
        assert_eq!((loaded.n_states(), loaded.state_rows().nth(2).unwrap()[0]), (3, (2 * 28) as f32 * 0.01));
        let bytes = std::fs::read(&path).unwrap();
        let file = SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(file.tensor("states").unwrap().shape(), [3, 28]);
        // The network's tensors are those of the model without states, and the data section
        // is theirs followed by the states.
        let plain = ModelFile { states: Vec::new(), ..m.clone() };
        let plain_bytes = plain.to_bytes().unwrap();
        let plain_file = SafeTensors::deserialize(&plain_bytes).unwrap();
        for name in plain_file.names() {
            assert_eq!(file.tensor(name).unwrap().data(), plain_file.tensor(name).unwrap().data(), "{name}");
        }
        assert_eq!(file.names().len(), plain_file.names().len() + 1);
        let data_start = |b: &[u8]| 8 + u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
        let (data, plain_data) = (&bytes[data_start(&bytes)..], &plain_bytes[data_start(&plain_bytes)..]);
        assert_eq!(&data[..plain_data.len()], plain_data);
        assert_eq!(data.len() - plain_data.len(), 3 * 28 * 4);
        // The hash covers the states, and a model without them hashes as before.
        let hash = |d: &[u8]| Sha256::digest(d).iter().map(|b| format!("{b:02x}")).collect::<String>();
        assert_eq!(m.tensor_sha256(), hash(data));
        assert_eq!(plain.tensor_sha256(), hash(plain_data));
    }

    #[test]
    fn a_tampered_states_tensor_of_a_shared_model_is_caught() {
        let mut m = with_states(2);
        let hash = m.tensor_sha256();
        if let Provenance::Shared(shared) = &mut m.meta.provenance {
            shared.tensor_sha256 = Some(hash);
        }
        let mut bytes = m.to_bytes().unwrap();
        ModelFile::from_bytes(&bytes).unwrap();
        let last = bytes.len() - 4;
        bytes[last..].copy_from_slice(&9.5f32.to_le_bytes()); // the last state value
        let err = error_of(&bytes);
        assert!(err.contains("but its metadata records") && err.contains("altered file"), "{err}");
    }

    #[test]
    fn misshapen_or_non_finite_states_are_refused() {
        let m = model(28, &[8]);
        let mut tensors: Vec<(&str, Vec<usize>)> = vec![
            ("layers.0.weight", vec![8, 28]),
            ("layers.0.bias", vec![8]),
            ("layers.2.weight", vec![5, 8]),
            ("layers.2.bias", vec![5]),
        ];
        let meta = metadata_of(&m);
        for (shape, needle) in [
            (vec![4, 27], "states has shape [4, 27], expected [N, 28] with N >= 1"),
            (vec![0, 28], "states has shape [0, 28]"),
            (vec![112], "states has shape [112]"),
        ] {
            tensors.push(("states", shape));
            let err = error_of(&raw_file(&tensors, Some(meta.clone())));
            assert!(err.contains(needle), "{err}");
            tensors.pop();
        }
        let mut nan = with_states(2);
        nan.states[30] = f32::NAN;
        assert!(nan.to_bytes().unwrap_err().to_string().ends_with("states holds a non-finite value (NaN) at index 30"));
        let mut ragged = with_states(2);
        ragged.states.pop();
        let err = ragged.to_bytes().unwrap_err().to_string();
        assert!(err.ends_with("states holds 55 values, not whole observations of 28 inputs"), "{err}");
    }

    #[test]
    fn tensor_sha256_hashes_the_data_section_only() {
        let mut zeros = model(28, &[8]);
        for l in 0..zeros.params.n_layers() {
            zeros.params.weights_mut(l).fill(0.0);
            zeros.params.biases_mut(l).fill(0.0);
        }
        // 28*8 + 8 + 8*5 + 5 = 277 zero f32s: hashlib.sha256(b"\0" * 1108).hexdigest().
        assert_eq!(zeros.tensor_sha256(), "b61465acf0031e6a4cc34a66d568bd1735668abf591a6badb1f5f5bc20bf9919");
        let mut renamed = zeros.clone();
        renamed.meta.extra.insert("robot".to_string(), "r2".to_string());
        assert_eq!(renamed.tensor_sha256(), zeros.tensor_sha256(), "metadata is not hashed");
        renamed.params.biases_mut(1)[4] = -0.0;
        assert_ne!(renamed.tensor_sha256(), zeros.tensor_sha256(), "bits are hashed");
    }

    #[test]
    fn files_follow_the_pytorch_naming() {
        let m = model(28, &[64, 64]);
        let bytes = m.to_bytes().unwrap();
        let file = SafeTensors::deserialize(&bytes).unwrap();
        let mut names = file.names();
        names.sort_unstable();
        assert_eq!(
            names,
            [
                "layers.0.bias",
                "layers.0.weight",
                "layers.2.bias",
                "layers.2.weight",
                "layers.4.bias",
                "layers.4.weight"
            ]
        );
        assert_eq!(file.tensor("layers.2.weight").unwrap().shape(), [64, 64]);
        assert_eq!(file.tensor("layers.4.weight").unwrap().shape(), [5, 64]);
        let meta = metadata_of(&m);
        assert_eq!(meta["format"], "lfrl-q-network");
        assert_eq!(meta["format_version"], "1");
        assert_eq!(meta["hidden"], "64,64");
        assert_eq!(meta["seed"], u64::MAX.to_string());
        assert_eq!(meta["generation"], "2");
        assert_eq!(serde_json::from_str::<ObsSpec>(&meta["obs_spec"]).unwrap(), m.meta.obs);
        let first = f32::from_le_bytes(file.tensor("layers.0.weight").unwrap().data()[..4].try_into().unwrap());
        assert_eq!(first, m.params.weights(0)[0], "[out, in] row-major, little-endian");
    }

    #[test]
    fn save_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.st");
        model(28, &[8]).save(&path).unwrap();
        model(28, &[8]).save(&path).unwrap(); // over an existing file
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["m.st"]);
    }

    #[test]
    fn save_into_a_missing_folder_fails_cleanly() {
        let dir = tempfile::tempdir().unwrap();
        let err = model(28, &[8]).save(&dir.path().join("nope/m.st")).unwrap_err().to_string();
        assert!(err.contains("nope/m.st"), "{err}");
    }

    #[test]
    fn truncated_and_random_bytes_are_refused() {
        let bytes = model(28, &[16]).to_bytes().unwrap();
        for cut in [0, 7, 8, 100, bytes.len() - 1] {
            let err = error_of(&bytes[..cut]);
            assert!(
                err.contains("is not a valid safetensors file") || err.contains("not a valid safetensors file"),
                "{err}"
            );
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let noise: Vec<u8> = (0..4096).map(|_| rand::Rng::random(&mut rng)).collect();
        assert!(error_of(&noise).contains("not a valid safetensors file"));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.st");
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = ModelFile::load(&path).unwrap_err().to_string();
        assert!(err.starts_with(&format!("model file {}: not a valid safetensors file: ", path.display())), "{err}");
    }

    #[test]
    fn wrong_files_are_named_for_what_they_are() {
        let bytes = model(28, &[16]).to_bytes().unwrap();
        assert!(error_of(&[]).ends_with("not a valid safetensors file: the file is empty"));
        assert!(error_of(&bytes[..5]).contains("the file has 5 bytes"), "{}", error_of(&bytes[..5]));
        let err = error_of(&bytes[..100]);
        assert!(err.contains("the header length says") && err.contains("only 92 follow"), "{err}");
        let err = error_of(&bytes[..bytes.len() - 4]);
        assert!(err.contains("tensor data does not match the sizes in the header"), "{err}");
        let err = error_of(b"{\"episodes\": 10, \"seed\": 1}\n");
        assert!(err.contains("it is text starting with \"{\\\"episodes\\\""), "{err}");
        let err = error_of(b"name = \"env1\"\n");
        assert!(err.contains("it is text"), "{err}");
    }

    /// Regression: `Io` printed its cause and returned it as `source()`, so anyhow's `{:#}`
    /// showed "No such file or directory" twice.
    #[test]
    fn io_errors_print_their_cause_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("missing.st");
        let err = ModelFile::load(&path).unwrap_err();
        assert!(std::error::Error::source(&err).is_none());
        assert!(err.to_string().starts_with(&format!("cannot read model file {}: ", path.display())), "{err}");
    }

    #[test]
    fn foreign_safetensors_file_is_refused() {
        let err = error_of(&raw_file(&[("weight", vec![4, 3])], None));
        assert!(err.contains("not an lfrl model") && err.contains("\"weight\""), "{err}");
        let mut meta = BTreeMap::new();
        meta.insert("format".to_string(), "pt".to_string());
        let err = error_of(&raw_file(&[("weight", vec![4, 3])], Some(meta)));
        assert!(err.contains("format is \"pt\", expected \"lfrl-q-network\""), "{err}");
    }

    #[test]
    fn unsupported_version_is_refused() {
        let m = model(28, &[8]);
        let mut meta = metadata_of(&m);
        meta.insert("format_version".to_string(), "2".to_string());
        let tensors = [
            ("layers.0.weight", vec![8, 28]),
            ("layers.0.bias", vec![8]),
            ("layers.2.weight", vec![5, 8]),
            ("layers.2.bias", vec![5]),
        ];
        let err = error_of(&raw_file(&tensors, Some(meta)));
        assert!(err.contains("format_version 2 is not supported"), "{err}");
    }

    #[test]
    fn wrong_shapes_missing_and_extra_tensors_are_refused() {
        let m = model(28, &[64, 64]);
        let meta = metadata_of(&m);
        let good = vec![
            ("layers.0.weight", vec![64, 28]),
            ("layers.0.bias", vec![64]),
            ("layers.2.weight", vec![64, 64]),
            ("layers.2.bias", vec![64]),
            ("layers.4.weight", vec![5, 64]),
            ("layers.4.bias", vec![5]),
        ];
        assert!(ModelFile::from_bytes(&raw_file(&good, Some(meta.clone()))).is_ok());

        let mut bad = good.clone();
        bad[2].1 = vec![64, 32];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.st");
        std::fs::write(&path, raw_file(&bad, Some(meta.clone()))).unwrap();
        let err = ModelFile::load(&path).unwrap_err().to_string();
        let want = format!("model file {}: layers.2.weight has shape [64, 32], expected [64, 64]", path.display());
        assert!(err.starts_with(&want), "{err}");

        let err = error_of(&raw_file(&good[..5], Some(meta.clone())));
        assert!(err.contains("missing tensor layers.4.bias"), "{err}");

        let mut extra = good.clone();
        extra.push(("layers.6.weight", vec![5, 5]));
        let err = error_of(&raw_file(&extra, Some(meta.clone())));
        assert!(err.contains("unexpected tensors [\"layers.6.weight\"]"), "{err}");

        let mut hidden_lies = meta.clone();
        hidden_lies.insert("hidden".to_string(), "64,32".to_string());
        let err = error_of(&raw_file(&good, Some(hidden_lies)));
        assert!(err.contains("layers.2.weight has shape [64, 64], expected [32, 64]"), "{err}");

        let mut bad_scale = meta.clone();
        let mut obs = m.meta.obs.clone();
        obs.input_scale.pop();
        bad_scale.insert("obs_spec".to_string(), serde_json::to_string(&obs).unwrap());
        let err = error_of(&raw_file(&good, Some(bad_scale)));
        assert!(err.contains("input_scale has 27 values, obs_spec has 28 inputs"), "{err}");

        let mut no_arena = meta;
        no_arena.remove("arena");
        assert!(error_of(&raw_file(&good, Some(no_arena))).contains("no `arena` entry"));
    }

    #[test]
    fn other_input_count_loads_but_is_incompatible() {
        let bytes = model(26, &[64, 64]).to_bytes().unwrap();
        let loaded = ModelFile::from_bytes(&bytes).unwrap();
        assert_eq!(loaded.params.n_inputs(), 26);
        let err = loaded.check_compatible(&obs_spec(28), &action_spec()).unwrap_err().to_string();
        assert!(err.contains("model expects 26 inputs, environment gives 28"), "{err}");
        let ok = model(28, &[64, 64]);
        ok.check_compatible(&obs_spec(28), &action_spec()).unwrap();
        let three = ActionSpec { linear_velocity: 0.15, angular_velocities: vec![1.0, 0.0, -1.0] };
        let err = ok.check_compatible(&obs_spec(28), &three).unwrap_err().to_string();
        assert!(err.contains("model has 5 actions, environment has 3"), "{err}");
    }

    #[test]
    fn an_embedded_feature_extractor_round_trips() {
        let mut m = model(28, &[64, 64]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        m.params = MlpParams::new_random(&[33, 64, 64, 5], &mut rng);
        m.extractor = Some(MlpParams::new_random(&[28, 32, 5], &mut rng));
        let bytes = m.to_bytes().unwrap();
        assert_eq!(ModelFile::from_bytes(&bytes).unwrap(), m);
        let file = SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(file.tensor("layers.0.weight").unwrap().shape(), [64, 33], "28 inputs + 5 features");
        assert_eq!(file.tensor("extractor.layers.0.weight").unwrap().shape(), [32, 28]);
        assert_eq!(file.tensor("extractor.layers.2.weight").unwrap().shape(), [5, 32]);
        assert_eq!(metadata_of(&m)["extractor_hidden"], "32");

        // Without the extractor_hidden entry the extractor's tensors are unexpected.
        let mut meta = metadata_of(&m);
        meta.remove("extractor_hidden");
        let tensors: Vec<(String, Vec<usize>)> =
            file.tensors().into_iter().map(|(name, view)| (name, view.shape().to_vec())).collect();
        let tensors: Vec<(&str, Vec<usize>)> = tensors.iter().map(|(n, s)| (n.as_str(), s.clone())).collect();
        let err = error_of(&raw_file(&tensors, Some(meta.clone())));
        assert!(err.contains("unexpected tensors [\"extractor.layers.0.bias\""), "{err}");
        meta.insert("extractor_hidden".to_string(), "16".to_string());
        let err = error_of(&raw_file(&tensors, Some(meta)));
        assert!(err.contains("extractor.layers.0.weight has shape [32, 28], expected [16, 28]"), "{err}");

        let mut wrong = m.clone();
        wrong.extractor = Some(MlpParams::new_random(&[28, 32, 4], &mut rng));
        assert!(wrong.to_bytes().unwrap_err().to_string().contains("feature extractor has layer sizes [28, 32, 4]"));
    }

    /// Regression: a model whose parameters had diverged to NaN or infinity loaded, and every
    /// evaluation, fusion or transfer from it silently computed garbage.
    #[test]
    fn non_finite_parameters_are_refused_naming_the_tensor() {
        /// `m`'s bytes with the parameter that holds `marker` (a value no random init gives)
        /// replaced by `value`: a file from elsewhere, since `to_bytes` refuses non-finite values.
        fn bytes_with(m: &ModelFile, marker: f32, value: f32) -> Vec<u8> {
            let mut bytes = m.to_bytes().unwrap();
            let at = bytes.windows(4).position(|w| w == marker.to_le_bytes()).expect("marker in the data");
            bytes[at..at + 4].copy_from_slice(&value.to_le_bytes());
            bytes
        }
        const MARKER: f32 = 1234.5678;

        let mut m = model(28, &[64, 64]);
        m.params.biases_mut(2)[3] = MARKER;
        let err = error_of(&bytes_with(&m, MARKER, f32::NAN));
        assert!(err.ends_with("layers.4.bias holds a non-finite value (NaN) at index 3"), "{err}");
        m.params.biases_mut(2)[3] = f32::NAN;
        let err = m.to_bytes().unwrap_err().to_string();
        assert!(err.ends_with("layers.4.bias holds a non-finite value (NaN) at index 3 (diverged training?)"), "{err}");

        let mut m = model(28, &[16]);
        m.params.weights_mut(0)[100] = MARKER;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("inf.st");
        std::fs::write(&path, bytes_with(&m, MARKER, f32::NEG_INFINITY)).unwrap();
        let err = ModelFile::load(&path).unwrap_err().to_string();
        let want =
            format!("model file {}: layers.0.weight holds a non-finite value (-inf) at index 100", path.display());
        assert_eq!(err, want);
        m.params.weights_mut(0)[100] = f32::NEG_INFINITY;
        let out = dir.path().join("diverged.st");
        assert!(m.save(&out).unwrap_err().to_string().contains("layers.0.weight holds a non-finite value (-inf)"));
        assert!(!out.exists(), "nothing written");

        let mut m = model(28, &[64, 64]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        m.params = MlpParams::new_random(&[33, 64, 64, 5], &mut rng);
        let mut extractor = MlpParams::new_random(&[28, 32, 5], &mut rng);
        extractor.weights_mut(1)[7] = MARKER;
        m.extractor = Some(extractor);
        let err = error_of(&bytes_with(&m, MARKER, f32::INFINITY));
        assert!(err.ends_with("extractor.layers.2.weight holds a non-finite value (inf) at index 7"), "{err}");
    }

    /// Regression: a file was read whole before any check, so a 2 GB file whose header length
    /// claims 2^60 bytes took 2.1 GB of memory before it was refused.
    #[test]
    fn huge_header_length_is_refused_without_reading_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("huge.st");
        let mut bytes = (1u64 << 60).to_le_bytes().to_vec();
        bytes.resize(1024, 0);
        std::fs::write(&path, &bytes).unwrap();
        let err = ModelFile::load(&path).unwrap_err().to_string();
        let want = format!(
            "model file {}: not a valid safetensors file: the header length says 1152921504606846976 bytes, more than the 1048576 a model file may have",
            path.display()
        );
        assert_eq!(err, want);

        bytes[..8].copy_from_slice(&2000u64.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let err = ModelFile::load(&path).unwrap_err().to_string();
        assert!(err.ends_with("the header length says 2000 bytes but only 1016 follow (truncated or not safetensors)"));

        // A sparse 2 GB file is refused by its size alone.
        std::fs::File::create(&path).unwrap().set_len(2 << 30).unwrap();
        let err = ModelFile::load(&path).unwrap_err().to_string();
        assert!(err.contains("the file has 2147483648 bytes, more than the 513048584 of the largest model"), "{err}");
    }

    #[test]
    fn tensor_data_of_the_wrong_size_is_refused_before_it_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.st");
        let mut bytes = model(28, &[16]).to_bytes().unwrap();
        bytes.extend_from_slice(&[0; 4]);
        std::fs::write(&path, &bytes).unwrap();
        let err = ModelFile::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("the tensor data does not match the sizes in the header: they need 2196 bytes, 2200 follow"),
            "{err}"
        );
    }

    /// Regression: `lfrl inspect /dev/zero` grew to 15.6 GB; a FIFO blocked forever.
    #[test]
    fn files_that_are_not_regular_are_refused_before_they_are_opened() {
        let err = ModelFile::load(Path::new("/dev/zero")).unwrap_err().to_string();
        assert_eq!(err, "model file /dev/zero: is a character device, not a regular file");
        let dir = tempfile::tempdir().unwrap();
        let err = ModelFile::load(dir.path()).unwrap_err().to_string();
        assert!(err.ends_with(": is a directory, not a regular file"), "{err}");
        let fifo = dir.path().join("fifo.st");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status().unwrap();
        assert!(made.success());
        let err = ModelFile::load(&fifo).unwrap_err().to_string();
        assert!(err.ends_with(": is a FIFO, not a regular file"), "{err}");
    }

    /// Regression: the safetensors parser silently kept the last of two entries with one name.
    #[test]
    fn duplicate_header_keys_are_refused() {
        let bytes = model(28, &[16]).to_bytes().unwrap();
        // `bytes` with one key of the header renamed to another of the same length.
        let same_length = |from: &str, to: &str| {
            let end = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
            let header = std::str::from_utf8(&bytes[8..end]).unwrap().replacen(from, to, 1);
            assert_eq!(header.len(), end - 8);
            [&bytes[..8], header.as_bytes(), &bytes[end..]].concat()
        };
        let err = error_of(&same_length("\"layers.2.bias\"", "\"layers.0.bias\""));
        assert!(err.ends_with("tensor key \"layers.0.bias\" appears twice in the header"), "{err}");
        let err = error_of(&same_length("\"hidden\":", "\"format\":"));
        assert!(err.ends_with("metadata entry \"format\" appears twice in the header"), "{err}");
    }

    /// Regression: a non-finite `input_scale` loaded, and the policy output constants.
    #[test]
    fn non_finite_metadata_values_are_refused() {
        let m = model(28, &[8]);
        let tensors = [
            ("layers.0.weight", vec![8, 28]),
            ("layers.0.bias", vec![8]),
            ("layers.2.weight", vec![5, 8]),
            ("layers.2.bias", vec![5]),
        ];
        let with_obs = |obs: String| {
            let mut meta = metadata_of(&m);
            meta.insert("obs_spec".to_string(), obs);
            raw_file(&tensors, Some(meta))
        };
        let obs = serde_json::to_string(&m.meta.obs).unwrap();
        let scale = serde_json::to_string(&m.meta.obs.input_scale[3]).unwrap();
        let at = obs.find(&format!(",{scale}")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scale.st");
        std::fs::write(&path, with_obs(format!("{}1e300{}", &obs[..at + 1], &obs[at + 1 + scale.len()..]))).unwrap();
        // An f32 beyond f32::MAX is refused as it is parsed (serde_json's exact float parsing).
        let err = ModelFile::load(&path).unwrap_err().to_string();
        let want = format!("model file {}: obs_spec is not valid: number out of range at line 1", path.display());
        assert!(err.starts_with(&want), "{err}");
        let err = error_of(&with_obs(obs.replace("\"range_max\":3.5", "\"range_max\":-1e39")));
        assert!(err.contains("obs_spec is not valid: number out of range"), "{err}");

        let mut nan = m.clone();
        nan.meta.obs.input_scale[5] = f32::NAN;
        let err = nan.to_bytes().unwrap_err().to_string();
        assert!(err.ends_with("obs_spec.input_scale holds a non-finite value (NaN) at index 5"), "{err}");
    }

    #[test]
    fn inconsistent_models_are_not_saved() {
        let mut m = model(28, &[8]);
        m.meta.hidden = vec![9];
        assert!(m.to_bytes().unwrap_err().to_string().contains("metadata implies [28, 9, 5]"));
        let mut m = model(28, &[8]);
        m.meta.extra.insert("seed".to_string(), "1".to_string());
        assert!(m.to_bytes().is_err());
    }

    /// A FIFO made in `dir` (never a system file).
    #[cfg(unix)]
    fn fifo_in(dir: &Path) -> std::path::PathBuf {
        let fifo = dir.join("pipe.st");
        let status = std::process::Command::new("mkfifo").arg(&fifo).status().expect("run mkfifo");
        assert!(status.success());
        fifo
    }

    /// Regression: `--out` naming a FIFO (or a device) was replaced by a regular file.
    #[cfg(unix)]
    #[test]
    fn out_replaces_whatever_is_at_the_path_a_fifo_is_refused_and_kept() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let fifo = fifo_in(dir.path());
        let err = model(28, &[8]).save(&fifo).unwrap_err().to_string();
        let want = format!(
            "cannot write model file {}: is a FIFO (named pipe), not a regular file; lfrl only replaces regular files",
            fifo.display()
        );
        assert_eq!(err, want);
        assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "the FIFO is still there");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file left");
        let err = write_atomic(dir.path(), b"x").unwrap_err().to_string();
        assert!(err.starts_with("is a folder, not a regular file"), "{err}");
    }

    /// Regression: a symlink at `--out` was replaced by a regular file; it is written through.
    #[cfg(unix)]
    #[test]
    fn out_replaces_whatever_is_at_the_path_a_symlink_is_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let (target, link) = (dir.path().join("target.st"), dir.path().join("link.st"));
        std::fs::write(&target, b"old").unwrap();
        std::os::unix::fs::symlink("target.st", &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link stays");
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        // A dangling link: its target is created.
        std::fs::remove_file(&target).unwrap();
        write_atomic(&link, b"again").unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"again");
        // A link to a FIFO is refused, naming the FIFO.
        let fifo = fifo_in(dir.path());
        let to_fifo = dir.path().join("to-fifo.st");
        std::os::unix::fs::symlink(&fifo, &to_fifo).unwrap();
        let err = write_atomic(&to_fifo, b"x").unwrap_err().to_string();
        assert_eq!(
            err,
            format!("is a symlink to {}, which is a FIFO (named pipe), not a regular file", fifo.display())
        );
        // A loop is refused.
        std::os::unix::fs::symlink("loop-b", dir.path().join("loop-a")).unwrap();
        std::os::unix::fs::symlink("loop-a", dir.path().join("loop-b")).unwrap();
        let err = write_atomic(&dir.path().join("loop-a"), b"x").unwrap_err().to_string();
        assert!(err.contains("more than 40 links"), "{err}");
    }

    /// A PID no process has: above the kernel's largest.
    fn dead_pid() -> u64 {
        let max = std::fs::read_to_string("/proc/sys/kernel/pid_max").ok().and_then(|s| s.trim().parse().ok());
        max.unwrap_or(4_194_304) + 1
    }

    /// Regression: temporary files of a killed write were never cleaned.
    #[cfg(unix)]
    #[test]
    fn temporary_files_left_by_a_kill_are_removed_when_the_target_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let stale = dir.path().join(format!(".m.st.{}-0.tmp", dead_pid()));
        let live = dir.path().join(format!(".m.st.{}-7.tmp", std::process::id()));
        let other = [format!(".m.st.{}-0.tmp.keep", dead_pid()), format!(".n.st.{}-0.tmp", dead_pid())];
        for path in [&stale, &live].into_iter().cloned().chain(other.iter().map(|o| dir.path().join(o))) {
            std::fs::write(path, b"half a model").unwrap();
        }
        write_atomic(&dir.path().join("m.st"), b"model").unwrap();
        assert!(!stale.exists(), "the dead process's temporary file is removed");
        assert!(live.exists(), "a live process's temporary file is kept");
        assert!(other.iter().all(|o| dir.path().join(o).exists()), "other names are kept");
        assert_eq!(temporary_pid(".m.st.12-3.tmp", "m.st"), Some(12));
        for name in [
            ".m.st.-3.tmp",
            ".m.st.12-.tmp",
            ".m.st.0-1.tmp",
            ".m.st.1x-1.tmp",
            "m.st.12-3.tmp",
            ".m.st.99999999999-1.tmp",
        ] {
            assert_eq!(temporary_pid(name, "m.st"), None, "{name}");
        }
    }
}
