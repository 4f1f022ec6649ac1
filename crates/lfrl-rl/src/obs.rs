//! The observation and action specs every model carries, and the fixed input scaling.
//!
//! Every arena gives the same 28 values (24 ranges, heading, goal distance, min range, index of
//! the min range), so every model takes the same inputs and any two can be fused. Before layer 0
//! each input is multiplied by a fixed factor derived from the laser alone (`input_scale` in the
//! model file): ranges, goal distance and min range by `1 / range_max`, heading by `1 / pi`, the
//! index by `1 / (beams - 1)`. The scale depends on nothing arena-specific.

use lfrl_sim::{ANGULAR_VELOCITIES, LINEAR_VELOCITY, N_BEAMS, OBS_DIM, SimConfig};

use crate::model_file::{ActionSpec, ObsSpec};

/// The order of the 28 inputs, as recorded in model files.
pub const OBS_LAYOUT: &str = "ranges[24],heading,goal_distance,min_range,min_range_index";

/// The observation spec of the simulator under `sim`.
pub fn obs_spec(sim: &SimConfig) -> ObsSpec {
    let range_max = sim.laser_range;
    let mut input_scale = vec![1.0 / range_max; OBS_DIM];
    input_scale[N_BEAMS] = 1.0 / std::f32::consts::PI;
    input_scale[N_BEAMS + 1] = 1.0 / range_max;
    input_scale[N_BEAMS + 2] = 1.0 / range_max;
    input_scale[N_BEAMS + 3] = 1.0 / (N_BEAMS as f32 - 1.0);
    ObsSpec { n_inputs: OBS_DIM, beams: N_BEAMS, range_max, layout: OBS_LAYOUT.to_string(), input_scale }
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
