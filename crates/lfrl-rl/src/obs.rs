//! The observation and action specs every model carries ([`ObsSpec`], [`ActionSpec`], those of
//! the simulator: [`obs_spec`], [`action_spec`]), and the fixed input scaling ([`ObsScaler`]).
//!
//! Every arena gives the same 28 values (24 ranges, heading, goal distance, min range, index of
//! the min range), so every model takes the same inputs and any two can be fused. Before layer 0
//! each input is multiplied by a fixed factor derived from the laser alone (`input_scale` in the
//! model file): ranges, goal distance and min range by `1 / range_max`, heading by `1 / pi`, the
//! index by `1 / (beams - 1)`. The scale depends on nothing arena-specific.

use lfrl_sim::{ANGULAR_VELOCITIES, LINEAR_VELOCITY, N_BEAMS, OBS_DIM, SimConfig};
use serde::{Deserialize, Serialize};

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
    /// Observations the inputs hold, newest first (`[dqn] history`, frame stacking): the
    /// `n_inputs` are `history` observations of `n_inputs / history` values each, the layout
    /// and scale of one repeated. 1 (the default, left out of the file): the current one.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub history: usize,
}

fn one() -> usize {
    1
}

fn is_one(value: &usize) -> bool {
    *value == 1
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
    let history = if obs.history > 1 { format!(", a history of {}", obs.history) } else { String::new() };
    format!(
        "{} inputs ({}{history}), {} beams, laser range {} m, {} actions (v = {} m/s, omega = {:?} rad/s)",
        obs.n_inputs,
        obs.layout,
        obs.beams,
        obs.range_max,
        actions.angular_velocities.len(),
        actions.linear_velocity,
        actions.angular_velocities
    )
}

impl ObsSpec {
    /// True for the waypoint mode's inputs ([`WAYPOINT_LAYOUT`]).
    pub fn is_waypoints(&self) -> bool {
        self.layout == WAYPOINT_LAYOUT
    }

    /// Refuse an observation no robot under this spec can see, naming the first impossible
    /// value: a range or the min range outside `[0, range_max]`, a heading outside `[-pi, pi]`,
    /// a goal distance outside `[0, the diagonal of the largest arena]`, an index of the min
    /// range that is not a beam's. Only for the simulator's layout (`ranges[24],heading,..`;
    /// another passes).
    pub fn check_observation(&self, values: &[f32]) -> Result<(), String> {
        let frame = self.beams + 4;
        if self.history > 1 && values.len() == frame * self.history {
            // Each observation of the history alone, named by its place in the row.
            for (k, one) in values.chunks_exact(frame).enumerate() {
                self.check_frame(one).map_err(|e| format!("observation {k} of the history: {e}"))?;
            }
            return Ok(());
        }
        self.check_frame(values)
    }

    fn check_frame(&self, values: &[f32]) -> Result<(), String> {
        let waypoints = self.layout == WAYPOINT_LAYOUT;
        if !(self.layout == OBS_LAYOUT || waypoints) || values.len() != self.beams + 4 {
            return Ok(());
        }
        // ROBOTIS rounds ranges, heading and distances to 2 decimals: allow that much over.
        const ROUNDING: f32 = 0.005 + 1e-4;
        let range = |v: f32| (-ROUNDING..=self.range_max + ROUNDING).contains(&v);
        // A path may wind through the arena: bounded by the planner's grid (every 0.05 m cell
        // once, at most 0.0707 m each) rather than the diagonal.
        let max_distance = if waypoints {
            lfrl_sim::MAX_ARENA_SIDE * lfrl_sim::MAX_ARENA_SIDE / 0.05 * std::f32::consts::SQRT_2
        } else {
            lfrl_sim::MAX_ARENA_SIDE * std::f32::consts::SQRT_2 + ROUNDING
        };
        let beams = self.beams;
        // The messages are built only for a value out of bounds: this runs on every state a
        // model file carries.
        let check = |index: usize, ok: bool, what: &dyn Fn() -> String, bound: &dyn Fn() -> String| {
            if ok {
                Ok(())
            } else {
                Err(format!("value {index} ({}) is {:?}, outside {}", what(), values[index], bound()))
            }
        };
        let range_bound = || format!("[0, {}] (the laser range)", self.range_max);
        for (i, &v) in values[..beams].iter().enumerate() {
            check(i, range(v), &|| format!("range {i}"), &range_bound)?;
        }
        let pi = std::f32::consts::PI + ROUNDING;
        check(beams, (-pi..=pi).contains(&values[beams]), &|| "heading".to_string(), &|| "[-pi, pi]".to_string())?;
        let distance = values[beams + 1];
        check(beams + 1, (-ROUNDING..=max_distance).contains(&distance), &|| "goal distance".to_string(), &|| {
            format!("[0, {max_distance}]")
        })?;
        check(beams + 2, range(values[beams + 2]), &|| "min range".to_string(), &range_bound)?;
        let index = values[beams + 3];
        let whole = index.fract() == 0.0 && (0.0..beams as f32).contains(&index);
        check(beams + 3, whole, &|| "index of the min range".to_string(), &|| format!("the beams 0..={}", beams - 1))
    }
}

/// The order of the 28 inputs, as recorded in model files.
pub const OBS_LAYOUT: &str = "ranges[24],heading,goal_distance,min_range,min_range_index";

/// The order of the 28 inputs in the waypoint mode ([`SimConfig::waypoints`]): the heading to
/// the planner's next waypoint and the path's length to the goal in place of the goal's own
/// heading and distance.
pub const WAYPOINT_LAYOUT: &str = "ranges[24],waypoint_heading,path_distance,min_range,min_range_index";

/// The observation spec of the simulator under `sim`.
pub fn obs_spec(sim: &SimConfig) -> ObsSpec {
    let range_max = sim.laser_range;
    let mut input_scale = vec![1.0 / range_max; OBS_DIM];
    input_scale[N_BEAMS] = 1.0 / std::f32::consts::PI;
    input_scale[N_BEAMS + 1] = 1.0 / range_max;
    input_scale[N_BEAMS + 2] = 1.0 / range_max;
    input_scale[N_BEAMS + 3] = 1.0 / (N_BEAMS as f32 - 1.0);
    let layout = if sim.waypoints { WAYPOINT_LAYOUT } else { OBS_LAYOUT };
    ObsSpec { n_inputs: OBS_DIM, beams: N_BEAMS, range_max, layout: layout.to_string(), input_scale, history: 1 }
}

/// `spec` (of one observation) over a history of `history` observations: the inputs and their
/// scale repeated, newest first ([`ObsHistory`]).
pub fn with_history(spec: ObsSpec, history: usize) -> ObsSpec {
    let frame = spec.n_inputs / spec.history.max(1);
    let one = &spec.input_scale[..frame];
    let input_scale = (0..history).flat_map(|_| one.iter().copied()).collect();
    ObsSpec { n_inputs: frame * history, input_scale, history, ..spec }
}

/// The last `k` raw observations, newest first, as one row of a history model's inputs
/// ([`ObsSpec::history`]); an episode's first observation fills every place (a robot that
/// stood still before it). Never allocates after construction.
#[derive(Clone, Debug)]
pub struct ObsHistory {
    frame: usize,
    values: Vec<f32>,
    fresh: bool,
}

impl ObsHistory {
    /// The history a model of `spec` takes.
    pub fn new(spec: &ObsSpec) -> ObsHistory {
        let frame = spec.n_inputs / spec.history.max(1);
        ObsHistory { frame, values: vec![0.0; spec.n_inputs], fresh: true }
    }

    /// Observations held (1: the current one only).
    pub fn len(&self) -> usize {
        self.values.len() / self.frame
    }

    /// Whether it holds no observation (never: at least the current one).
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The next [`ObsHistory::push`] starts an episode.
    pub fn start_episode(&mut self) {
        self.fresh = true;
    }

    /// Add the current observation `obs` (one frame) and return the row, newest first.
    pub fn push(&mut self, obs: &[f32]) -> &[f32] {
        let frame = self.frame;
        if self.fresh {
            for place in self.values.chunks_exact_mut(frame) {
                place.copy_from_slice(&obs[..frame]);
            }
            self.fresh = false;
        } else {
            let n = self.values.len();
            self.values.copy_within(..n - frame, frame);
            self.values[..frame].copy_from_slice(&obs[..frame]);
        }
        &self.values
    }

    /// The row as it stands.
    pub fn row(&self) -> &[f32] {
        &self.values
    }

    /// Put back a row [`ObsHistory::row`] gave (a resumed run); the next push continues it.
    pub fn set_row(&mut self, row: &[f32]) {
        self.values.copy_from_slice(row);
        self.fresh = false;
    }
}

/// The action spec of the simulator: constant forward speed, 5 angular velocities.
pub fn action_spec() -> ActionSpec {
    ActionSpec { linear_velocity: LINEAR_VELOCITY, angular_velocities: ANGULAR_VELOCITIES.to_vec() }
}

/// Multiplies raw observations by a model's `input_scale`.
#[derive(Clone, Debug)]
pub struct ObsScaler {
    scale: Vec<f32>,
}

impl ObsScaler {
    /// The scaler of `spec`.
    pub fn new(spec: &ObsSpec) -> ObsScaler {
        ObsScaler { scale: spec.input_scale.clone() }
    }

    /// `out[i] = raw[i] * scale[i]`.
    pub fn scale(&self, raw: &[f32], out: &mut [f32]) {
        for ((o, r), s) in out.iter_mut().zip(raw).zip(&self.scale) {
            *o = r * s;
        }
    }
}

#[cfg(test)]
mod history_tests {
    use super::*;

    /// Newest first; an episode's first observation fills every place; the spec over a history
    /// repeats the one observation's scale.
    #[test]
    fn a_history_holds_the_last_observations_newest_first() {
        let spec = with_history(obs_spec(&SimConfig::default()), 3);
        assert_eq!((spec.n_inputs, spec.history, spec.input_scale.len()), (84, 3, 84));
        assert_eq!(spec.input_scale[28..56], spec.input_scale[..28]);
        let mut history = ObsHistory::new(&spec);
        assert_eq!(history.len(), 3);
        let frame = |v: f32| [v; OBS_DIM];
        let firsts: Vec<f32> = history.push(&frame(1.0)).chunks(28).map(|f| f[0]).collect();
        assert_eq!(firsts, [1.0, 1.0, 1.0], "the first observation fills the history");
        history.push(&frame(2.0));
        let row: Vec<f32> = history.push(&frame(3.0)).chunks(28).map(|f| f[0]).collect();
        assert_eq!(row, [3.0, 2.0, 1.0]);
        history.start_episode();
        assert!(history.push(&frame(9.0)).iter().all(|&v| v == 9.0), "a new episode forgets the old one");
        // One observation: the row is the observation, and the spec is the simulator's.
        let one = with_history(obs_spec(&SimConfig::default()), 1);
        assert_eq!(one, obs_spec(&SimConfig::default()));
        let mut single = ObsHistory::new(&one);
        assert_eq!(single.push(&frame(4.0)), &frame(4.0)[..]);
        assert_eq!(single.push(&frame(5.0)), &frame(5.0)[..]);
        // A spec file without the field reads as history 1; history 1 is not written.
        let json = serde_json::to_string(&one).unwrap();
        assert!(!json.contains("history"), "{json}");
        assert!(serde_json::to_string(&spec).unwrap().contains("\"history\":3"));
    }
}
