//! `Sim`: one environment, stepped one action at a time.

use lfrl_render::ArenaPicture;
use lfrl_sim::Env;
use numpy::{PyArray1, PyArray3, PyArrayMethods};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// One arena's environment (`lfrl-sim`'s `Env`). `lfrl.LfrlEnv` wraps it as a Gymnasium
/// environment; use that.
#[pyclass(module = "lfrl._lfrl")]
pub struct Sim {
    env: Env,
}

/// The info dict of a reset (`step` = None) or a step: pose `[x, y, yaw]` and goal `[x, y]`
/// (float32 arrays, m and rad), the episode's step count, and for a step whether the goal was
/// reached and whether the robot collided.
fn info<'py>(py: Python<'py>, env: &Env, step: Option<&lfrl_sim::Step>) -> PyResult<Bound<'py, PyDict>> {
    let info = PyDict::new(py);
    let pose = env.pose();
    info.set_item("pose", PyArray1::from_slice(py, &[pose.x, pose.y, pose.yaw]))?;
    info.set_item("goal", PyArray1::from_slice(py, &env.goal()))?;
    info.set_item("steps", env.episode_steps())?;
    if let Some(step) = step {
        info.set_item("goal_reached", step.goal_reached)?;
        info.set_item("collision", step.collision)?;
    }
    Ok(info)
}

/// What a step returns: observation, reward, terminated, truncated, info.
type StepResult<'py> = (Bound<'py, PyArray1<f32>>, f64, bool, bool, Bound<'py, PyDict>);

#[pymethods]
impl Sim {
    /// An environment of `arena` (a built-in name or an arena TOML file) with the given
    /// simulator settings (as `lfrl train`'s `[sim]`).
    #[new]
    #[pyo3(signature = (arena, *, laser_range = 3.5, laser_noise = 0.0, step_limit = None, end_at_goal = false, random_first_goal = false, waypoints = false))]
    fn new(
        arena: &str,
        laser_range: f32,
        laser_noise: f32,
        step_limit: Option<i64>,
        end_at_goal: bool,
        random_first_goal: bool,
        waypoints: bool,
    ) -> PyResult<Sim> {
        let config =
            crate::sim_config(laser_range, laser_noise, step_limit, end_at_goal, random_first_goal, waypoints)?;
        Ok(Sim { env: crate::new_env(crate::load_arena(arena)?, config)? })
    }

    /// Starts an episode: `seed` reseeds it (the same seed gives the same episode); None goes on
    /// with the RNG stream and keeps the current goal. Returns (observation, info).
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyDict>)> {
        let obs = PyArray1::from_slice(py, self.env.reset(seed));
        Ok((obs, info(py, &self.env, None)?))
    }

    /// One step of `action` (0..4): (observation, reward, terminated, truncated, info).
    fn step<'py>(&mut self, py: Python<'py>, action: i64) -> PyResult<StepResult<'py>> {
        let action = crate::checked_action(action)?;
        let step = self.env.step(action);
        let obs = PyArray1::from_slice(py, self.env.observation());
        Ok((obs, f64::from(step.reward), step.terminated, step.truncated, info(py, &self.env, Some(&step))?))
    }

    /// A top-down picture of the arena with the robot, its scan and the goal now (the drawing
    /// of `lfrl arenas --render`): an (height, width, 3) uint8 array, drawn with the GIL released.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let picture = ArenaPicture::live(&self.env);
        let (width, height) = picture.size();
        let rgb = py.detach(|| picture.rgb()).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        PyArray1::from_vec(py, rgb).reshape([height as usize, width as usize, 3])
    }

    /// The arena's name.
    #[getter]
    fn arena_name(&self) -> String {
        self.env.arena().name.clone()
    }

    /// The arena's description.
    #[getter]
    fn description(&self) -> String {
        self.env.arena().description.clone()
    }

    /// The laser range cap, m.
    #[getter]
    fn laser_range(&self) -> f32 {
        self.env.config().laser_range
    }

    /// Steps after which an episode is truncated.
    #[getter]
    fn step_limit(&self) -> u32 {
        self.env.config().step_limit.unwrap_or(self.env.arena().step_limit)
    }
}
