//! The simulator flags of `train`, `eval` and `rollout`.

use anyhow::Result;
use lfrl_sim::SimConfig;

use super::Flags;

/// Simulator settings over the config's `[sim]` table.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct SimFlags {
    /// Gaussian laser noise standard deviation in metres (Gazebo uses 0.01).
    #[arg(long, value_name = "SIGMA")]
    pub laser_noise: Option<f32>,
    /// Episode step limit (default: the arena's, 500 as ROBOTIS).
    #[arg(long, value_name = "N")]
    pub step_limit: Option<u32>,
    /// The waypoint mode: the heading and distance inputs point at the next waypoint of the
    /// shortest path on the arena's static map (0.35 m ahead) and give the path's length, as a
    /// navigation stack's global planner hands its local policy a plan. Recorded in the model's
    /// observation spec: models of the two modes never fuse or transfer into each other, and a
    /// waypoint model is evaluated with --waypoints too
    #[arg(long)]
    pub waypoints: bool,
}

impl SimFlags {
    /// Set the given flags' fields of `sim`, recording them in `flags` (unchecked).
    pub fn apply(&self, sim: &mut SimConfig, flags: &mut Flags) {
        flags.set(self.laser_noise.is_some(), "laser_noise_std", "--laser-noise");
        flags.set(self.step_limit.is_some(), "step_limit", "--step-limit");
        flags.set(self.waypoints, "waypoints", "--waypoints");
        if let Some(sigma) = self.laser_noise {
            sim.laser_noise_std = sigma;
        }
        if self.step_limit.is_some() {
            sim.step_limit = self.step_limit;
        }
        if self.waypoints {
            sim.waypoints = true;
        }
    }

    /// `sim` with the flags applied, checked; errors name the flags.
    pub fn checked(&self, mut sim: SimConfig) -> Result<SimConfig> {
        let mut flags = Flags::default();
        self.apply(&mut sim, &mut flags);
        sim.validate().map_err(|e| flags.sim(e))?;
        Ok(sim)
    }
}
