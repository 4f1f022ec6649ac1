//! `lfrl-sim`: the 2D navigation simulator of LFRL. A TurtleBot3 Burger with a 24-beam laser
//! drives in arenas rebuilt from the ROBOTIS TurtleBot3 DQN stages 1-4 (`env1`..`env4`) and in
//! three test arenas after the paper's Test-Env-1..3 (`test1`..`test3`). Geometry and ray casts
//! run on rapier2d; arenas are TOML data (`arenas/*.toml`, embedded); observation, reward and
//! episode rules follow ML-2018 `environment_stage_N.py` of ROBOTIS `turtlebot3_machine_learning`
//! (docs/arenas.md summarizes them).
//!
//! ```
//! use lfrl_sim::{ArenaSpec, Env, SimConfig, N_ACTIONS};
//!
//! let arena = ArenaSpec::builtin("env2").expect("env2 is builtin");
//! let mut env = Env::new(arena, SimConfig::default())?;
//! let observation = env.reset(Some(7));
//! assert_eq!(observation[25], 0.6); // distance to the initial goal (0.6, 0)
//! let mut episodic_return = 0.0;
//! for global_step in 0..1000 {
//!     let step = env.step(global_step % N_ACTIONS);
//!     episodic_return += step.reward;
//!     if step.terminated || step.truncated {
//!         env.reset(None);
//!     }
//! }
//! assert!(episodic_return.is_finite());
//! # Ok::<(), lfrl_sim::Error>(())
//! ```
//!
//! Choices where the ROBOTIS code leaves room (all documented at the item):
//! - collision = a laser reading below 0.13 m **or** the navigation footprint
//!   (x ∈ [-0.105, 0.041], y ∈ ±0.105 m) touching a shape, tested exactly every step;
//! - a reached goal is replaced at once and the same step's observation points at the new goal
//!   (ROBOTIS returns the state computed before the respawn, and pauses 0.5 s);
//! - episodes truncate on the `step_limit`-th step (ROBOTIS: after 501, stage 2: 502);
//! - noise-free readings below 0.12 m are kept as they are (Gazebo reports -inf there).
//!
//! Nothing in [`Env::step`] or [`Env::reset`] allocates; the same seed gives the same
//! episode bit for bit.

#![warn(missing_docs)]

pub use arena::{
    ArenaSpec, GoalRule, GoalSpec, GridGoalRule, MAX_ARENA_SIDE, MAX_GRID_VALUES, Motion, MovingObstacle,
    ProximityPenalty, Rewards, Shape,
};
pub use env::{Env, EnvState, SimConfig, Step, round2};
pub use error::Error;
pub use goals::PreviousGoal;
pub use io::{
    FileKind, ReadError, folder_of, read_capped, read_capped_to_string, regular_file_size, remove_stale_temporaries,
    write_atomic, write_atomic_with, write_target,
};
pub use load::MAX_ARENA_FILE_BYTES;
pub use planner::LOOKAHEAD;
pub use robot::{
    ANGULAR_VELOCITIES, DT, LASER_MIN_RANGE, LASER_OFFSET_X, LINEAR_VELOCITY, N_ACTIONS, N_BEAMS, Pose, ROBOT_RADIUS,
    beam_angle, wrap_angle,
};
pub use toml_error::describe_toml_error;

// Imports between these files run one way, leaves first: robot, io, toml_error, error (which
// names io's ReadError) <- arena (the data and its pure checks) <- world <- goals, geodesic <-
// planner (the waypoint mode's, on geodesic's grid), placement (the checks that need a world) <-
// load; env builds on everything but load.
mod arena;
mod env;
mod error;
mod geodesic;
mod goals;
mod io;
mod load;
mod placement;
mod planner;
mod robot;
mod toml_error;
mod world;

/// Observation length: 24 ranges, heading, goal distance, minimum range, its index.
pub const OBS_DIM: usize = 28;
/// One observation (see [`Env::observation`]).
pub type Observation = [f32; OBS_DIM];
/// A laser reading below this, m, is a collision (ML-2018 `min_range`).
pub const COLLISION_RANGE: f32 = 0.13;
/// The goal is reached when the rounded distance to it is below this, m.
pub const GOAL_RADIUS: f32 = 0.2;
