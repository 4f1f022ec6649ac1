//! `VecSim`: N environments of one arena, stepped in one call with the GIL released.

use lfrl_sim::{Env, N_ACTIONS, OBS_DIM};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

/// At most this many environments in one `VecSim` (about 2.5 GB of simulators).
const MAX_ENVS: usize = 1 << 16;

/// N environments of one arena. `lfrl.VectorEnv` wraps it as a Gymnasium `VectorEnv`; use that.
///
/// Autoreset is Gymnasium 1.x's next-step mode: the step after an environment terminated or
/// truncated resets it (`reset()` without a seed) instead of stepping it, and gives the reset
/// observation, reward 0, terminated and truncated false.
#[pyclass(module = "lfrl._lfrl")]
pub struct VecSim {
    envs: Vec<Env>,
    /// Environments whose episode ended on the last step: the next step resets them.
    needs_reset: Vec<bool>,
    /// A pool of the requested size, or None for rayon's global pool.
    pool: Option<rayon::ThreadPool>,
}

/// Freshly allocated output arrays of one step (each value is written once, by its
/// environment, with the GIL released).
struct Outputs<'py> {
    obs: Bound<'py, PyArray2<f32>>,
    rewards: Bound<'py, PyArray1<f64>>,
    terminated: Bound<'py, PyArray1<bool>>,
    truncated: Bound<'py, PyArray1<bool>>,
    goal_reached: Bound<'py, PyArray1<bool>>,
    collision: Bound<'py, PyArray1<bool>>,
    pose: Bound<'py, PyArray2<f32>>,
    goal: Bound<'py, PyArray2<f32>>,
}

impl<'py> Outputs<'py> {
    fn new(py: Python<'py>, n: usize) -> Outputs<'py> {
        Outputs {
            obs: PyArray2::zeros(py, [n, OBS_DIM], false),
            rewards: PyArray1::zeros(py, n, false),
            terminated: PyArray1::zeros(py, n, false),
            truncated: PyArray1::zeros(py, n, false),
            goal_reached: PyArray1::zeros(py, n, false),
            collision: PyArray1::zeros(py, n, false),
            pose: PyArray2::zeros(py, [n, 3], false),
            goal: PyArray2::zeros(py, [n, 2], false),
        }
    }
}

/// An array this module just allocated as a mutable slice.
fn slice<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    array: &'a mut numpy::PyReadwriteArray<'_, T, D>,
) -> PyResult<&'a mut [T]> {
    array.as_slice_mut().map_err(|e| PyRuntimeError::new_err(format!("a fresh array is not contiguous: {e}")))
}

/// The pose and goal of `env` into their rows.
fn write_pose(env: &Env, pose: &mut [f32], goal: &mut [f32]) {
    let p = env.pose();
    pose.copy_from_slice(&[p.x, p.y, p.yaw]);
    goal.copy_from_slice(&env.goal());
}

/// Runs `f` on `pool` (None: rayon's global pool), with the GIL released.
fn run_on<F: FnOnce() + Send>(pool: Option<&rayon::ThreadPool>, py: Python<'_>, f: F) {
    match pool {
        Some(pool) => py.detach(|| pool.install(f)),
        None => py.detach(f),
    }
}

impl VecSim {
    /// Steps (or, where an episode ended on the last step, resets) every environment into `out`.
    fn step_into(&mut self, py: Python<'_>, actions: &[usize], out: &Outputs<'_>) -> PyResult<()> {
        let (mut obs, mut rewards) = (out.obs.readwrite(), out.rewards.readwrite());
        let (mut terminated, mut truncated) = (out.terminated.readwrite(), out.truncated.readwrite());
        let (mut goal_reached, mut collision) = (out.goal_reached.readwrite(), out.collision.readwrite());
        let (mut pose, mut goal) = (out.pose.readwrite(), out.goal.readwrite());
        let columns = (
            slice(&mut obs)?,
            slice(&mut rewards)?,
            slice(&mut terminated)?,
            slice(&mut truncated)?,
            slice(&mut goal_reached)?,
            slice(&mut collision)?,
            slice(&mut pose)?,
            slice(&mut goal)?,
        );
        let (obs, rewards, terminated, truncated, goal_reached, collision, pose, goal) = columns;
        let (envs, needs_reset, pool) = (&mut self.envs, &mut self.needs_reset, &self.pool);
        let work = move || {
            (
                envs.par_iter_mut(),
                needs_reset.par_iter_mut(),
                actions.par_iter(),
                obs.par_chunks_mut(OBS_DIM),
                rewards.par_iter_mut(),
                terminated.par_iter_mut(),
                truncated.par_iter_mut(),
                goal_reached.par_iter_mut(),
                collision.par_iter_mut(),
                pose.par_chunks_mut(3),
                goal.par_chunks_mut(2),
            )
                .into_par_iter()
                .with_min_len(4)
                .for_each(|(env, reset, &action, obs, reward, term, trunc, reached, hit, pose, goal)| {
                    if *reset {
                        obs.copy_from_slice(env.reset(None));
                        *reset = false;
                    } else {
                        let step = env.step(action);
                        obs.copy_from_slice(env.observation());
                        (*reward, *term, *trunc) = (f64::from(step.reward), step.terminated, step.truncated);
                        (*reached, *hit) = (step.goal_reached, step.collision);
                        *reset = step.terminated || step.truncated;
                    }
                    write_pose(env, pose, goal);
                });
        };
        run_on(pool.as_ref(), py, work);
        Ok(())
    }
}

#[pymethods]
impl VecSim {
    /// `num_envs` environments of `arena` (a built-in name or an arena TOML file) with the given
    /// simulator settings; `num_threads` threads step them (None: rayon's global pool, one
    /// thread per core or `RAYON_NUM_THREADS`). The results do not depend on the thread count.
    #[new]
    #[pyo3(signature = (arena, num_envs, *, num_threads = None, laser_range = 3.5, laser_noise = 0.0, step_limit = None, end_at_goal = false, random_first_goal = false, waypoints = false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        arena: &str,
        num_envs: i64,
        num_threads: Option<i64>,
        laser_range: f32,
        laser_noise: f32,
        step_limit: Option<i64>,
        end_at_goal: bool,
        random_first_goal: bool,
        waypoints: bool,
    ) -> PyResult<VecSim> {
        let n = usize::try_from(num_envs)
            .ok()
            .filter(|n| (1..=MAX_ENVS).contains(n))
            .ok_or_else(|| PyValueError::new_err(format!("num_envs must be in 1..={MAX_ENVS}, got {num_envs}")))?;
        let pool = match num_threads {
            None => None,
            Some(threads) => {
                let threads = usize::try_from(threads)
                    .ok()
                    .filter(|t| (1..=1024).contains(t))
                    .ok_or_else(|| PyValueError::new_err(format!("num_threads must be in 1..=1024, got {threads}")))?;
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build();
                Some(pool.map_err(|e| PyRuntimeError::new_err(format!("cannot start {threads} threads: {e}")))?)
            }
        };
        let config =
            crate::sim_config(laser_range, laser_noise, step_limit, end_at_goal, random_first_goal, waypoints)?;
        let arena = crate::load_arena(arena)?;
        let envs = (0..n).map(|_| crate::new_env(arena.clone(), config.clone())).collect::<PyResult<Vec<_>>>()?;
        Ok(VecSim { envs, needs_reset: vec![false; n], pool })
    }

    /// The number of environments.
    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Resets every environment, environment i with `seeds[i]` (None: go on with its RNG
    /// stream); returns observations (N, 28) and info (pose (N, 3), goal (N, 2)).
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Vec<Option<u64>>,
    ) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyDict>)> {
        if seeds.len() != self.envs.len() {
            return Err(PyValueError::new_err(format!(
                "reset needs one seed (or None) per environment: {} environments, {} seeds",
                self.envs.len(),
                seeds.len()
            )));
        }
        let out = Outputs::new(py, self.envs.len());
        {
            let (mut obs, mut pose, mut goal) = (out.obs.readwrite(), out.pose.readwrite(), out.goal.readwrite());
            let (obs, pose, goal) = (slice(&mut obs)?, slice(&mut pose)?, slice(&mut goal)?);
            let envs = &mut self.envs;
            let work = move || {
                (envs.par_iter_mut(), seeds.par_iter(), obs.par_chunks_mut(OBS_DIM), pose.par_chunks_mut(3))
                    .into_par_iter()
                    .zip(goal.par_chunks_mut(2))
                    .for_each(|((env, &seed, obs, pose), goal)| {
                        obs.copy_from_slice(env.reset(seed));
                        write_pose(env, pose, goal);
                    });
            };
            run_on(self.pool.as_ref(), py, work);
        }
        self.needs_reset.fill(false);
        let info = PyDict::new(py);
        info.set_item("pose", &out.pose)?;
        info.set_item("goal", &out.goal)?;
        Ok((out.obs, info))
    }

    /// Steps every environment i with `actions[i]` (int64, 0..4), or resets it if its episode
    /// ended on the last step: (observations (N, 28) float32, rewards (N,) float64, terminated
    /// (N,) bool, truncated (N,) bool, info). info has pose (N, 3), goal (N, 2), goal_reached and
    /// collision (N,), and Gymnasium's masks `_pose`, `_goal`, `_goal_reached`, `_collision`
    /// (the last two false for environments that were reset).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyDict>,
    )> {
        let n = self.envs.len();
        let raw = actions.as_slice().map_err(|_| PyValueError::new_err("actions must be a contiguous array"))?;
        if raw.len() != n {
            return Err(PyValueError::new_err(format!(
                "actions must have shape ({n},), one per environment, got ({},)",
                raw.len()
            )));
        }
        let mut checked = Vec::with_capacity(n);
        for (index, &action) in raw.iter().enumerate() {
            match usize::try_from(action).ok().filter(|&a| a < N_ACTIONS) {
                Some(a) => checked.push(a),
                // An ended episode ignores its action, but a bad one is a caller's bug all the same.
                None => {
                    return Err(PyValueError::new_err(format!(
                        "actions[{index}] = {action} is out of range: actions are 0..{}",
                        N_ACTIONS - 1
                    )));
                }
            }
        }
        let out = Outputs::new(py, n);
        // Gymnasium's masks: an environment that was reset has no goal_reached or collision.
        let stepped: Vec<bool> = self.needs_reset.iter().map(|&reset| !reset).collect();
        self.step_into(py, &checked, &out)?;
        let info = PyDict::new(py);
        info.set_item("pose", &out.pose)?;
        info.set_item("_pose", PyArray1::from_vec(py, vec![true; n]))?;
        info.set_item("goal", &out.goal)?;
        info.set_item("_goal", PyArray1::from_vec(py, vec![true; n]))?;
        info.set_item("goal_reached", &out.goal_reached)?;
        info.set_item("_goal_reached", PyArray1::from_slice(py, &stepped))?;
        info.set_item("collision", &out.collision)?;
        info.set_item("_collision", PyArray1::from_vec(py, stepped))?;
        Ok((out.obs, out.rewards, out.terminated, out.truncated, info))
    }
}
