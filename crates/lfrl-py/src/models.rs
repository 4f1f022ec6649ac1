//! Model files from Python: `read_model` gives a file's networks, scaling and metadata as numpy
//! arrays and strings; `write_model` writes a private model from them. Both go through
//! `lfrl_rl::ModelFile`, so a file is checked, and an error worded, as the CLI does.

use std::path::PathBuf;

use lfrl_rl::network::MlpParams;
use lfrl_rl::{ModelFile, ModelMeta, PrivateOrigin, Provenance, action_spec, obs_spec};
use lfrl_sim::SimConfig;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyFileExistsError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

/// An `lfrl_rl` error as a Python exception: `OSError` when a file could not be read or
/// written, `ValueError` for a file or values that are not a valid model.
pub fn to_py(error: lfrl_rl::Error) -> PyErr {
    match error {
        lfrl_rl::Error::Io { .. } => PyOSError::new_err(error.to_string()),
        _ => PyValueError::new_err(error.to_string()),
    }
}

/// A network's layers as a list of `(weight [out, in], bias [out])` float32 arrays.
fn layers<'py>(py: Python<'py>, params: &MlpParams) -> PyResult<Bound<'py, PyList>> {
    let sizes = params.sizes();
    let list = PyList::empty(py);
    for l in 0..params.n_layers() {
        let weight = PyArray1::from_slice(py, params.weights(l)).reshape([sizes[l + 1], sizes[l]])?;
        list.append((weight, PyArray1::from_slice(py, params.biases(l))))?;
    }
    Ok(list)
}

/// `values` (`rows * width` floats) as a `[rows, width]` array, or None when empty.
fn matrix<'py>(py: Python<'py>, values: &[f32], width: usize) -> PyResult<Option<Bound<'py, PyArray2<f32>>>> {
    if values.is_empty() || width == 0 {
        return Ok(None);
    }
    Ok(Some(PyArray1::from_slice(py, values).reshape([values.len() / width, width])?))
}

/// The model file at `path`, read and checked as `lfrl inspect` does: a dict of `layers`,
/// `extractor` (or None), `input_scale`, `obs_spec` and `action_spec` (JSON text), `hidden`,
/// `arena`, `env_steps`, `seed`, `format_version`, `entries` (the lineage, training facts and
/// other entries, text), `tensor_sha256`, `states` and `state_labels` (arrays or None).
#[pyfunction]
pub fn read_model(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyDict>> {
    let model = py.detach(|| ModelFile::load(&path)).map_err(to_py)?;
    let meta = &model.meta;
    let out = PyDict::new(py);
    out.set_item("layers", layers(py, &model.params)?)?;
    out.set_item("extractor", model.extractor.as_ref().map(|e| layers(py, e)).transpose()?)?;
    out.set_item("input_scale", PyArray1::from_slice(py, &meta.obs.input_scale))?;
    out.set_item("obs_spec", json(&meta.obs))?;
    out.set_item("action_spec", json(&meta.actions))?;
    out.set_item("hidden", meta.hidden.clone())?;
    out.set_item("arena", meta.arena.clone())?;
    out.set_item("env_steps", meta.env_steps)?;
    out.set_item("seed", meta.seed)?;
    out.set_item("format_version", meta.format_version)?;
    out.set_item("entries", meta.recorded_entries())?;
    out.set_item("tensor_sha256", model.tensor_sha256())?;
    out.set_item("states", matrix(py, &model.states, meta.obs.n_inputs)?)?;
    out.set_item("state_labels", matrix(py, &model.state_labels, model.n_actions())?)?;
    Ok(out)
}

/// A spec as the JSON text the file stores.
fn json<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("a spec serializes")
}

/// Layers from Python (`(weight [out, in], bias [out])` pairs) as checked parameters.
fn mlp_params(layers: Vec<(PyReadonlyArray2<'_, f32>, PyReadonlyArray1<'_, f32>)>, what: &str) -> PyResult<MlpParams> {
    if layers.is_empty() {
        return Err(PyValueError::new_err(format!("{what} has no layers")));
    }
    let mut sizes = vec![layers[0].0.as_array().dim().1];
    let (mut weights, mut biases) = (Vec::new(), Vec::new());
    for (l, (weight, bias)) in layers.iter().enumerate() {
        let (rows, cols) = weight.as_array().dim();
        if cols != *sizes.last().expect("not empty") {
            return Err(PyValueError::new_err(format!(
                "{what} layer {l} takes {cols} inputs, the layer before gives {}",
                sizes.last().expect("not empty")
            )));
        }
        let n_biases = bias.as_array().len();
        if n_biases != rows {
            return Err(PyValueError::new_err(format!("{what} layer {l} has {rows} outputs but {n_biases} biases")));
        }
        sizes.push(rows);
        weights.push(weight.as_array().iter().copied().collect());
        biases.push(bias.as_array().iter().copied().collect());
    }
    MlpParams::new(sizes, weights, biases).map_err(|e| PyValueError::new_err(format!("{what}: {}", to_py(e))))
}

/// Where a private model written from Python came from, and what it records (a dict).
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub struct Record {
    arena: String,
    env_steps: u64,
    seed: u64,
    robot: Option<String>,
    init: Option<String>,
    features: Option<String>,
    reward_scale: Option<f32>,
    gamma: Option<f32>,
    episodes: Option<u64>,
}

/// Writes a private model file at `path` (temporary file, then renamed): `layers` (the
/// Q-network, `(weight, bias)` pairs), `input_scale` (28 values), the optional frozen
/// `extractor` and `states` ([N, 28] raw observations), the simulator's observation spec for
/// `laser_range` and its action spec, and `record`'s lineage and facts. The model is checked
/// as loading checks it before anything is written; an existing file is kept unless
/// `overwrite`. Returns the model's tensor SHA-256.
#[pyfunction]
#[pyo3(signature = (path, layers, input_scale, record, *, extractor = None, states = None, laser_range = 3.5, overwrite = false))]
#[allow(clippy::too_many_arguments)]
pub fn write_model(
    py: Python<'_>,
    path: PathBuf,
    layers: Vec<(PyReadonlyArray2<'_, f32>, PyReadonlyArray1<'_, f32>)>,
    input_scale: PyReadonlyArray1<'_, f32>,
    record: Record,
    extractor: Option<Vec<(PyReadonlyArray2<'_, f32>, PyReadonlyArray1<'_, f32>)>>,
    states: Option<PyReadonlyArray2<'_, f32>>,
    laser_range: f32,
    overwrite: bool,
) -> PyResult<String> {
    let sim = SimConfig { laser_range, ..SimConfig::default() };
    sim.validate().map_err(crate::to_py)?;
    let mut obs = obs_spec(&sim);
    let input_scale: Vec<f32> = input_scale.as_array().iter().copied().collect();
    if input_scale.len() != obs.n_inputs {
        return Err(PyValueError::new_err(format!(
            "input_scale has {} values, the observations have {}",
            input_scale.len(),
            obs.n_inputs
        )));
    }
    obs.input_scale = input_scale;
    let params = mlp_params(layers, "the Q-network")?;
    let extractor = extractor.map(|layers| mlp_params(layers, "the feature extractor")).transpose()?;
    let states = match states {
        None => Vec::new(),
        Some(states) => states.as_array().iter().copied().collect(),
    };
    let Record { arena, env_steps, seed, robot, init, features, reward_scale, gamma, episodes } = record;
    let meta = ModelMeta {
        arena,
        env_steps,
        seed,
        provenance: Provenance::Private(PrivateOrigin { robot, init, features }),
        reward_scale,
        gamma,
        episodes,
        ..ModelMeta::new(obs, action_spec(), params.hidden().to_vec())
    };
    let model = ModelFile { params, extractor, recurrent: None, meta, states, state_labels: Vec::new() };
    // Every check of loading, before anything is written.
    let bytes = model.to_bytes().map_err(to_py)?;
    let checked = ModelFile::from_bytes(&bytes).map_err(to_py)?;
    if !overwrite && std::fs::symlink_metadata(&path).is_ok() {
        return Err(PyFileExistsError::new_err(format!(
            "{} exists: pass overwrite=True to replace it",
            path.display()
        )));
    }
    py.detach(|| checked.save(&path)).map_err(to_py)?;
    Ok(checked.tensor_sha256())
}
