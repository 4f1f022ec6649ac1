//! `lfrl._lfrl`: the simulator of `lfrl-sim` for Python. The Gymnasium classes are Python
//! (`python/lfrl/`); this module holds what they step:
//!
//! - `Sim`: one [`Env`], stepped one action at a time (`lfrl.LfrlEnv`);
//! - `VecSim`: N of them, stepped in one call on a rayon pool with the GIL released, numpy
//!   arrays in and out, autoreset in Gymnasium 1.x's next-step mode (`lfrl.VectorEnv`);
//! - `read_model` / `write_model`: model files through `lfrl_rl::ModelFile` (`lfrl.load_model`,
//!   `lfrl.save_model`).
//! - `upload` / `download`: the store through `lfrl_cloud`, the code of `lfrl upload` and
//!   `lfrl download` (`lfrl.upload`, `lfrl.download`), with the GIL released during store I/O.
//!
//! Bad input (an unknown arena, an action outside 0..4, a wrong shape) raises a Python
//! exception before anything is stepped; `Env::step`'s panic on a bad action is never reached.

use std::f64::consts::PI;

use lfrl_sim::{ArenaSpec, Env, Error, N_ACTIONS, N_BEAMS, OBS_DIM, SimConfig};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;

mod models;
mod sim;
mod store;
mod vector;

/// A simulator error as a Python exception: `OSError` when a file could not be read,
/// `ValueError` for everything else (unknown arena, invalid arena file, bad setting).
fn to_py(error: Error) -> PyErr {
    match error {
        Error::Io { .. } => PyOSError::new_err(error.to_string()),
        _ => PyValueError::new_err(error.to_string()),
    }
}

/// The simulator settings of a constructor's keywords, checked.
fn sim_config(
    laser_range: f32,
    laser_noise: f32,
    step_limit: Option<i64>,
    end_at_goal: bool,
    random_first_goal: bool,
    waypoints: bool,
) -> PyResult<SimConfig> {
    let step_limit = match step_limit {
        None => None,
        Some(limit) => Some(u32::try_from(limit).ok().filter(|&limit| limit >= 1).ok_or_else(|| {
            PyValueError::new_err(format!("step_limit must be at least 1 (and below 2^32), got {limit}"))
        })?),
    };
    let config =
        SimConfig { laser_range, laser_noise_std: laser_noise, step_limit, end_at_goal, random_first_goal, waypoints };
    config.validate().map_err(to_py)?;
    Ok(config)
}

/// A built-in arena's name or an arena TOML file, loaded and checked.
fn load_arena(arena: &str) -> PyResult<ArenaSpec> {
    ArenaSpec::load(arena).map_err(to_py)
}

/// One environment of `arena` with `config`.
fn new_env(arena: ArenaSpec, config: SimConfig) -> PyResult<Env> {
    Env::new(arena, config).map_err(to_py)
}

/// An action from Python, checked to be in 0..4.
fn checked_action(action: i64) -> PyResult<usize> {
    usize::try_from(action).ok().filter(|&a| a < N_ACTIONS).ok_or_else(|| {
        PyValueError::new_err(format!("action {action} is out of range: actions are 0..{}", N_ACTIONS - 1))
    })
}

/// The observation bounds for `laser_range`: (low, high), 28 values each. Ranges lie in
/// [0, laser_range], the heading in [-π, π], the goal distance in [0, the diagonal of the largest
/// arena] (start and goals lie within the walls' bounds, at most `MAX_ARENA_SIDE` a side), the
/// index in [0, 23].
#[pyfunction]
fn observation_bounds(laser_range: f32) -> (Vec<f32>, Vec<f32>) {
    let mut low = vec![0.0; OBS_DIM];
    let mut high = vec![laser_range; OBS_DIM];
    low[N_BEAMS] = -PI as f32;
    high[N_BEAMS] = PI as f32;
    high[N_BEAMS + 1] = lfrl_sim::MAX_ARENA_SIDE * std::f32::consts::SQRT_2;
    high[N_BEAMS + 3] = (N_BEAMS - 1) as f32;
    (low, high)
}

/// The Python module `lfrl._lfrl`.
#[pymodule]
fn _lfrl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<sim::Sim>()?;
    m.add_class::<vector::VecSim>()?;
    m.add_function(wrap_pyfunction!(observation_bounds, m)?)?;
    m.add_function(wrap_pyfunction!(models::read_model, m)?)?;
    m.add_function(wrap_pyfunction!(models::write_model, m)?)?;
    m.add_function(wrap_pyfunction!(store::upload, m)?)?;
    m.add_function(wrap_pyfunction!(store::download, m)?)?;
    m.add("StoreError", m.py().get_type::<store::StoreError>())?;
    m.add("ARENAS", ArenaSpec::builtin_names().to_vec())?;
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("N_ACTIONS", N_ACTIONS)?;
    m.add("N_BEAMS", N_BEAMS)?;
    m.add("DT", lfrl_sim::DT)?;
    Ok(())
}
