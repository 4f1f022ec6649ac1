//! The robot, a TurtleBot3 Burger: its pose, action set, kinematics, navigation footprint and
//! laser geometry. Pure geometry; it knows nothing of arenas or the world.

use std::f64::consts::{PI, TAU};

use serde::{Deserialize, Serialize};

/// Number of laser beams (Gazebo samples edited 360 -> 24 for the DQN).
pub const N_BEAMS: usize = 24;
/// Number of discrete actions.
pub const N_ACTIONS: usize = 5;
/// Angular velocity of action a, rad/s: (2 - a) * 0.75 => [1.5, 0.75, 0.0, -0.75, -1.5]
/// (positive = counter-clockwise = left).
pub const ANGULAR_VELOCITIES: [f32; N_ACTIONS] = [1.5, 0.75, 0.0, -0.75, -1.5];
/// Forward speed for every action, m/s.
pub const LINEAR_VELOCITY: f32 = 0.15;
/// Simulated seconds per step (one 5 Hz laser scan).
pub const DT: f32 = 0.2;
/// Laser origin along the robot's x axis, m (behind the axle).
pub const LASER_OFFSET_X: f32 = -0.032;
/// Lower clamp of noisy laser readings, m (Gazebo `range min`).
pub const LASER_MIN_RANGE: f32 = 0.12;
/// Robot radius used to inflate the static map for [`Env::geodesic_distance`](crate::Env::geodesic_distance),
/// m (the Burger navigation footprint's half width).
pub const ROBOT_RADIUS: f32 = 0.105;

/// Step length, s, in f64 (the [`DT`] constant is its f32 value).
pub(crate) const DT_SECONDS: f64 = 0.2;
/// Forward speed, m/s, in f64 (the [`LINEAR_VELOCITY`] constant is its f32 value).
pub(crate) const LINEAR_VELOCITY_F64: f64 = 0.15;

/// Navigation footprint of the Burger (`costmap_common_params_burger.yaml`): x ∈ [-0.105, 0.041],
/// y ∈ [-0.105, 0.105] in the robot frame, m. It covers the body box and the wheels.
pub(crate) const FOOTPRINT_MIN_X: f32 = -0.105;
/// Front edge of the navigation footprint, m, in the robot frame.
pub(crate) const FOOTPRINT_MAX_X: f32 = 0.041;
/// Half width of the navigation footprint, m.
pub(crate) const FOOTPRINT_HALF_WIDTH: f32 = 0.105;

/// A planar pose: position of the robot's `base_footprint` (wheel-axle midpoint) and heading.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// x position, m.
    pub x: f32,
    /// y position, m.
    pub y: f32,
    /// Heading, rad, counter-clockwise from +x.
    pub yaw: f32,
}

/// Robot pose in f64 (yaw kept in (-π, π]), the precision the robot is simulated in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct RobotPose {
    pub(crate) x: f64,
    pub(crate) y: f64,
    pub(crate) yaw: f64,
}

impl From<Pose> for RobotPose {
    fn from(pose: Pose) -> RobotPose {
        RobotPose { x: f64::from(pose.x), y: f64::from(pose.y), yaw: wrap_angle(f64::from(pose.yaw)) }
    }
}

/// Wraps an angle, rad, into (-π, π].
pub fn wrap_angle(angle: f64) -> f64 {
    let wrapped = (angle + PI).rem_euclid(TAU) - PI;
    if wrapped <= -PI { wrapped + TAU } else { wrapped }
}

/// Exact unicycle motion over `dt`: an arc of radius `v / ω`, or a straight line when ω = 0.
pub(crate) fn integrate_unicycle(pose: RobotPose, linear: f64, angular: f64, dt: f64) -> RobotPose {
    if angular == 0.0 {
        let (sin, cos) = pose.yaw.sin_cos();
        return RobotPose { x: pose.x + linear * dt * cos, y: pose.y + linear * dt * sin, yaw: pose.yaw };
    }
    let yaw_end = pose.yaw + angular * dt;
    let radius = linear / angular;
    RobotPose {
        x: pose.x + radius * (yaw_end.sin() - pose.yaw.sin()),
        y: pose.y - radius * (yaw_end.cos() - pose.yaw.cos()),
        yaw: wrap_angle(yaw_end),
    }
}

/// Beam `index`'s angle in the laser's frame, rad: `index · 2π / (N_BEAMS - 1)` counter-clockwise
/// from straight ahead (observation `index` is its range).
pub fn beam_angle(index: usize) -> f64 {
    index as f64 * TAU / (N_BEAMS - 1) as f64
}

/// (cos, sin) of every beam's angle in the robot frame: beam `i` at `i · 2π / (N_BEAMS - 1)`
/// counter-clockwise from straight ahead, so the first and last beams both point forward.
pub(crate) fn beam_directions() -> [[f64; 2]; N_BEAMS] {
    let mut directions = [[0.0; 2]; N_BEAMS];
    for (index, direction) in directions.iter_mut().enumerate() {
        let angle = beam_angle(index);
        *direction = [angle.cos(), angle.sin()];
    }
    directions
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_range() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(-7.0) - (-7.0 + TAU)).abs() < 1e-12);
    }
}
