//! The environment: the robot driven through a world, laser noise, observation, reward and
//! episode rules (ML-2018 `environment_stage_N.py`; docs/arenas.md summarizes them).

use std::f64::consts::{PI, TAU};
use std::sync::OnceLock;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::arena::{ArenaSpec, Motion, Shape};
use crate::error::Error;
use crate::geodesic::OccupancyGrid;
use crate::goals::{GoalSampler, PreviousGoal};
use crate::planner::Planner;
use crate::robot::{
    ANGULAR_VELOCITIES, DT_SECONDS, LASER_MIN_RANGE, LINEAR_VELOCITY_F64, N_ACTIONS, N_BEAMS, Pose, RobotPose,
    integrate_unicycle, wrap_angle,
};
use crate::world::World;
use crate::{COLLISION_RANGE, OBS_DIM, Observation};

/// Floor of the distance-rate denominator, m (guards a goal drawn at the robot's position).
const MIN_GOAL_DISTANCE: f64 = 0.01;

/// Simulator settings that are not part of an arena.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Laser range cap, m: beams with no return read this value (TurtleBot3 LDS-01: 3.5).
    pub laser_range: f32,
    /// Standard deviation, m, of Gaussian noise added to every beam with a return (0 = off;
    /// Gazebo uses 0.01). Noisy readings are clamped to [0.12, `laser_range`].
    pub laser_noise_std: f32,
    /// Steps after which an episode is truncated; `None` uses the arena's `step_limit`
    /// (500 in ROBOTIS stages; the paper's 6000 training / 1000 testing are options).
    pub step_limit: Option<u32>,
    /// false (ROBOTIS): reaching the goal gives the goal reward, a new goal appears and the
    /// episode goes on. true: reaching the goal also terminates the episode (evaluation).
    pub end_at_goal: bool,
    /// false: a seeded reset puts the goal at the arena's initial goal ((0.6, 0) in every stage).
    /// true: a seeded reset draws the first goal from the arena's goal rule (evaluation).
    pub random_first_goal: bool,
    /// false (ROBOTIS): the heading and distance of the observation are the goal's own.
    /// true (the waypoint mode): they point at the next waypoint of the shortest path on the
    /// static map, [`LOOKAHEAD`](crate::LOOKAHEAD) ahead, and give the path's length to the goal,
    /// what a navigation stack's global planner hands its local policy; the reward's shaping
    /// follows them. Models of the two modes never mix (their observation specs differ).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub waypoints: bool,
}

impl Default for SimConfig {
    fn default() -> SimConfig {
        SimConfig {
            laser_range: 3.5,
            laser_noise_std: 0.0,
            step_limit: None,
            end_at_goal: false,
            random_first_goal: false,
            waypoints: false,
        }
    }
}

impl SimConfig {
    /// Checks every value; [`Env::new`] calls it. Call it to refuse a bad config before any work.
    pub fn validate(&self) -> Result<(), Error> {
        if !(self.laser_range.is_finite() && self.laser_range > COLLISION_RANGE) {
            return Err(Error::InvalidConfig {
                field: "laser_range",
                reason: format!(
                    "must be finite and above the collision range {COLLISION_RANGE}, got {}",
                    self.laser_range
                ),
            });
        }
        if !(self.laser_noise_std.is_finite() && self.laser_noise_std >= 0.0) {
            return Err(Error::InvalidConfig {
                field: "laser_noise_std",
                reason: format!("must be finite and >= 0, got {}", self.laser_noise_std),
            });
        }
        if self.step_limit == Some(0) {
            return Err(Error::InvalidConfig { field: "step_limit", reason: "must be at least 1, got 0".into() });
        }
        Ok(())
    }
}

/// Outcome of one [`Env::step`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// Reward of the transition.
    pub reward: f32,
    /// The episode ended by collision (or by reaching the goal with `end_at_goal`).
    pub terminated: bool,
    /// The episode hit the step limit without terminating.
    pub truncated: bool,
    /// The robot reached the goal on this step (a new goal has been drawn).
    pub goal_reached: bool,
    /// The robot collided on this step.
    pub collision: bool,
}

/// Python's `round(x, 2)`: the exact binary value rounded to hundredths, exact ties to even
/// (how ROBOTIS rounds the heading, distances and ranges of an observation).
pub fn round2(value: f64) -> f64 {
    let scaled = value * 100.0;
    let floor = scaled.floor();
    let rounded = if scaled - floor == 0.5 {
        // The product may have been rounded onto the tie: its exact residual decides.
        let residual = value.mul_add(100.0, -scaled);
        if residual > 0.0 {
            floor + 1.0
        } else if residual < 0.0 {
            floor
        } else {
            scaled.round_ties_even()
        }
    } else {
        scaled.round()
    };
    rounded / 100.0
}

/// [`GOAL_RADIUS`](crate::GOAL_RADIUS) in f64, as ROBOTIS compares with it (`current_distance < 0.2`). Widening the
/// f32 constant gives 0.2000000030, above the rounded distance 0.20, which would count a robot
/// 0.195..0.2 m from the goal as arrived.
const GOAL_RADIUS_F64: f64 = 0.2;

/// ROBOTIS' goal test (ML-2018 `getState`): the distance rounded to 2 d.p. (`rounded_distance`,
/// as [`round2`] gives it) is below 0.2 m. A robot 0.196 m away (0.20) has not arrived, one
/// 0.194 m away (0.19) has.
pub(crate) fn reaches_goal(rounded_distance: f64) -> bool {
    rounded_distance < GOAL_RADIUS_F64
}

/// Heading shaping of ML-2018 `setReward`, literally:
/// `1 - 4·|0.5 - modf(0.25 + ((0.5·angle) mod 2π)/π)[0]|` with
/// `angle = -π/4 + heading + (π/8)·i + π/2`; equals `1 - 2·|wrap(heading + (i-2)·π/8)|/π`.
pub(crate) fn heading_shaping(heading: f64, action: usize) -> f64 {
    let angle = -PI / 4.0 + heading + (PI / 8.0) * action as f64 + PI / 2.0;
    let fraction = (0.25 + (0.5 * angle).rem_euclid(TAU) / PI).fract();
    1.0 - 4.0 * (0.5 - fraction).abs()
}

/// Everything an [`Env`] changes as it runs, beyond its arena and config: [`Env::state`] takes
/// it, [`Env::set_state`] puts it back, so a run can stop mid-episode and continue bit for bit
/// (`lfrl train --resume`). The moving obstacles follow from the step count; the laser ranges
/// are the observation's first [`N_BEAMS`] values.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvState {
    /// The episode RNG (goal draws, laser noise): ChaCha8's 32-byte seed.
    pub rng_seed: [u8; 32],
    /// Its stream.
    pub rng_stream: u64,
    /// Its word position (how far it has been drawn).
    pub rng_word_pos: u128,
    /// What the goal rule remembers of the previous goal.
    pub previous_goal: PreviousGoal,
    /// Robot pose in f64: x, y (m), yaw (rad).
    pub robot: [f64; 3],
    /// Steps since the last reset.
    pub steps: u32,
    /// Current goal, m.
    pub goal: [f32; 2],
    /// Rounded distance to the goal when it was set (ROBOTIS `goal_distance`).
    pub goal_distance: f64,
    /// Rounded heading to the goal, rad.
    pub heading: f64,
    /// Rounded distance to the goal, m.
    pub distance: f64,
    /// Rounded minimum laser range, m.
    pub min_range: f64,
    /// Unrounded minimum laser reading, m.
    pub min_reading: f32,
    /// The current observation.
    pub observation: Observation,
}

/// A TurtleBot3 Burger in an arena, stepped at 5 Hz with 5 discrete actions.
pub struct Env {
    arena: ArenaSpec,
    config: SimConfig,
    world: World,
    goals: GoalSampler,
    rng: ChaCha8Rng,
    noise: Option<Normal<f32>>,
    step_limit: u32,
    robot: RobotPose,
    steps: u32,
    goal: [f32; 2],
    /// Rounded distance to the goal when it was set (ROBOTIS `goal_distance`).
    goal_distance: f64,
    /// Rounded heading to the goal, rad.
    heading: f64,
    /// Rounded distance to the goal, m.
    distance: f64,
    /// Rounded distance the shaping and the observation use, m: `distance`, or in the
    /// waypoint mode the path's length to the goal.
    progress: f64,
    /// Rounded minimum laser range, m.
    min_range: f64,
    /// Unrounded minimum laser reading, m.
    min_reading: f32,
    ranges: [f32; N_BEAMS],
    observation: Observation,
    occupancy: OnceLock<OccupancyGrid>,
    /// The waypoint mode's planner.
    planner: Option<Box<Planner>>,
    /// The farthest a newly drawn goal may be from the robot ([`Env::set_goal_range`]).
    goal_range: Option<f32>,
}

impl Env {
    /// Builds an environment; it starts as after `reset(Some(0))`.
    pub fn new(arena: ArenaSpec, config: SimConfig) -> Result<Env, Error> {
        arena.validate()?;
        config.validate()?;
        let world = World::new(&arena);
        let goals = GoalSampler::new(&arena.goals, &world).map_err(|reason| Error::InvalidArena {
            arena: arena.name.clone(),
            field: "goals.rule".into(),
            reason,
        })?;
        let noise = (config.laser_noise_std > 0.0)
            .then(|| Normal::new(0.0, config.laser_noise_std).expect("noise std was validated"));
        let step_limit = config.step_limit.unwrap_or(arena.step_limit);
        let robot = RobotPose::from(arena.start);
        let goal = goals.initial();
        // A plan kept for every goal the rule can draw (the planner bounds how many).
        let planner = config.waypoints.then(|| Box::new(Planner::new(&world, &arena, goals.candidates().len() + 1)));
        let mut env = Env {
            arena,
            config,
            world,
            goals,
            rng: ChaCha8Rng::seed_from_u64(0),
            noise,
            step_limit,
            robot,
            steps: 0,
            goal,
            goal_distance: 1.0,
            heading: 0.0,
            distance: 0.0,
            progress: 0.0,
            min_range: 0.0,
            min_reading: 0.0,
            ranges: [0.0; N_BEAMS],
            observation: [0.0; OBS_DIM],
            occupancy: OnceLock::new(),
            planner,
            goal_range: None,
        };
        env.reset(Some(0));
        Ok(env)
    }

    /// Starts an episode (Gymnasium semantics). `Some(seed)` reseeds the RNG and puts the goal
    /// back to the initial goal (or draws one, with `random_first_goal`); `None` continues the
    /// RNG stream and keeps the current goal, as ROBOTIS' reset does. Always: robot at the start
    /// pose, time 0, moving obstacles at their `t = 0` poses, step count 0.
    pub fn reset(&mut self, seed: Option<u64>) -> &Observation {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
            self.goals.restart();
            let start = [self.arena.start.x, self.arena.start.y];
            self.goal = if self.config.random_first_goal {
                self.goals.next_goal_within(&mut self.rng, start, self.goal_range)
            } else {
                self.goals.initial()
            };
        }
        self.robot = RobotPose::from(self.arena.start);
        self.steps = 0;
        self.world.set_time(0.0);
        self.sense();
        self.goal_distance = self.progress;
        &self.observation
    }

    /// Applies action `action` for one step of [`DT`](crate::DT) seconds: the robot drives the
    /// exact unicycle arc, moving obstacles go to their poses at the new time, the laser is cast.
    ///
    /// Reward: `round(5·tr[action], 2) · 2^(distance / goal_distance)` plus the arena's
    /// proximity penalty, replaced by the collision reward on a collision (a laser reading
    /// below [`COLLISION_RANGE`] or the navigation footprint touching a
    /// shape) and by the goal reward when the rounded goal distance is below
    /// [`GOAL_RADIUS`](crate::GOAL_RADIUS) (both on one step: goal reward, terminated). On a goal
    /// a new goal is drawn at once, and the returned observation already points at it. The step
    /// that reaches the step limit is truncated unless it terminated. Stepping on after an
    /// episode ended simply continues; callers reset.
    ///
    /// # Panics
    /// If `action >= N_ACTIONS` (a caller bug).
    pub fn step(&mut self, action: usize) -> Step {
        let angular = *ANGULAR_VELOCITIES
            .get(action)
            .unwrap_or_else(|| panic!("action {action} is out of range: expected 0..{N_ACTIONS}"));

        // Move.
        self.robot = integrate_unicycle(self.robot, LINEAR_VELOCITY_F64, f64::from(angular), DT_SECONDS);
        self.steps += 1;
        self.world.set_time(self.time_f64());

        // Sense.
        self.sense();
        let collision = self.min_reading < COLLISION_RANGE || self.world.footprint_collides(&self.robot);
        let goal_reached = reaches_goal(self.distance);

        // Reward: shaping, replaced by the terminal values.
        let rewards = &self.arena.rewards;
        let mut reward = round2(heading_shaping(self.heading, action) * 5.0)
            * 2f64.powf(self.progress / self.goal_distance.max(MIN_GOAL_DISTANCE));
        if let Some(proximity) = &rewards.proximity
            && self.min_range < f64::from(proximity.distance)
        {
            reward += f64::from(proximity.value);
        }
        if collision {
            reward = f64::from(rewards.collision);
        }
        if goal_reached {
            reward = f64::from(rewards.goal);
            let here = [self.robot.x as f32, self.robot.y as f32];
            self.goal = self.goals.next_goal_within(&mut self.rng, here, self.goal_range);
            self.update_goal_terms();
            self.goal_distance = self.progress;
        }

        let terminated = collision || (goal_reached && self.config.end_at_goal);
        Step {
            reward: reward as f32,
            terminated,
            truncated: !terminated && self.steps >= self.step_limit,
            goal_reached,
            collision,
        }
    }

    /// The state of the running episode, to continue it later with [`Env::set_state`].
    pub fn state(&self) -> EnvState {
        EnvState {
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos(),
            previous_goal: self.goals.previous(),
            robot: [self.robot.x, self.robot.y, self.robot.yaw],
            steps: self.steps,
            goal: self.goal,
            goal_distance: self.goal_distance,
            heading: self.heading,
            distance: self.distance,
            min_range: self.min_range,
            min_reading: self.min_reading,
            observation: self.observation,
        }
    }

    /// Continues the episode [`Env::state`] took (from an `Env` of the same arena and config):
    /// the next [`Env::step`] gives what it would have given then. Refuses a state that cannot
    /// come from this arena (another kind of goal rule, a non-finite value) as
    /// [`Error::InvalidState`], leaving the environment as it was.
    pub fn set_state(&mut self, state: &EnvState) -> Result<(), Error> {
        let invalid = |reason: String| Error::InvalidState { arena: self.arena.name.clone(), reason };
        let finite =
            state.robot.iter().chain([&state.goal_distance, &state.heading, &state.distance, &state.min_range]);
        if !finite.copied().all(f64::is_finite)
            || !state.goal.iter().chain([&state.min_reading]).chain(&state.observation).all(|v| v.is_finite())
        {
            return Err(invalid("a value is not finite".into()));
        }
        self.goals.set_previous(state.previous_goal).map_err(invalid)?;
        let mut rng = ChaCha8Rng::from_seed(state.rng_seed);
        rng.set_stream(state.rng_stream);
        rng.set_word_pos(state.rng_word_pos);
        self.rng = rng;
        self.robot = RobotPose { x: state.robot[0], y: state.robot[1], yaw: state.robot[2] };
        self.steps = state.steps;
        self.goal = state.goal;
        self.goal_distance = state.goal_distance;
        self.heading = state.heading;
        self.distance = state.distance;
        self.min_range = state.min_range;
        self.min_reading = state.min_reading;
        self.observation = state.observation;
        self.ranges.copy_from_slice(&state.observation[..N_BEAMS]);
        self.world.set_time(self.time_f64());
        // The waypoint and the path follow from the pose and the goal.
        self.update_goal_terms();
        Ok(())
    }

    /// The current observation: 24 ranges (m), heading to the goal (rad, 2 d.p.), distance to
    /// the goal (m, 2 d.p.), minimum range (m, 2 d.p.), index of the minimum range.
    pub fn observation(&self) -> &Observation {
        &self.observation
    }

    /// Robot pose (`base_footprint`, the wheel-axle midpoint); yaw in (-π, π].
    pub fn pose(&self) -> Pose {
        Pose { x: self.robot.x as f32, y: self.robot.y as f32, yaw: self.robot.yaw as f32 }
    }

    /// Goals drawn from now on lie at most `range` metres (straight-line) from the robot when
    /// they are drawn (a curriculum over goal distance; the rule's draws that land farther are
    /// dropped, and after a thousand the next is kept wherever it lands). `None` (the default):
    /// the arena's rule alone, as ROBOTIS's. Not part of [`EnvState`]: the trainer sets it
    /// before every step.
    pub fn set_goal_range(&mut self, range: Option<f32>) {
        self.goal_range = range;
    }

    /// Current goal, m.
    pub fn goal(&self) -> [f32; 2] {
        self.goal
    }

    /// Simulated seconds since the last reset.
    pub fn time(&self) -> f32 {
        self.time_f64() as f32
    }

    fn time_f64(&self) -> f64 {
        f64::from(self.steps) * DT_SECONDS
    }

    /// Steps since the last reset.
    pub fn episode_steps(&self) -> u32 {
        self.steps
    }

    /// The arena.
    pub fn arena(&self) -> &ArenaSpec {
        &self.arena
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Centres of the moving obstacles' shapes now, m, in arena order (allocates).
    pub fn obstacle_positions(&self) -> Vec<[f32; 2]> {
        self.world.moving_positions()
    }

    /// The moving obstacles' shapes now, in arena order (their centres at
    /// [`obstacle_positions`](Env::obstacle_positions), a rotating group's shapes turned with it;
    /// allocates).
    pub fn moving_shapes(&self) -> Vec<Shape> {
        let time = f64::from(self.time());
        let mut positions = self.obstacle_positions().into_iter();
        let mut shapes = Vec::new();
        for group in &self.arena.moving {
            let turn = match group.motion {
                Motion::Rotation { rate, .. } => (f64::from(rate) * time) as f32,
                Motion::WaypointLoop { .. } => 0.0,
            };
            for shape in &group.shapes {
                let Some(centre) = positions.next() else { return shapes };
                shapes.push(shape.moved(centre, turn));
            }
        }
        shapes
    }

    /// Every goal the arena's goal rule can draw (list points, or admissible grid points
    /// ignoring the previous-goal rule), m; for evaluation and tests (allocates).
    pub fn goal_candidates(&self) -> Vec<[f32; 2]> {
        self.goals.candidates()
    }

    /// Shortest path length, m, from `from` to `to` on the static map (moving obstacles ignored)
    /// for a disc robot of radius [`ROBOT_RADIUS`](crate::ROBOT_RADIUS): a 0.05 m occupancy grid,
    /// A* with 16 neighbours and line-of-sight shortcuts. `None` if either point is blocked or
    /// no path exists. The grid is built on first use.
    pub fn geodesic_distance(&self, from: [f32; 2], to: [f32; 2]) -> Option<f32> {
        self.occupancy.get_or_init(|| OccupancyGrid::new(&self.world, &self.arena)).distance(from, to)
    }

    /// Teleports the robot (tests, demos) and recomputes the observation; time, step count and
    /// goal are unchanged.
    pub fn set_pose(&mut self, pose: Pose) {
        self.robot = RobotPose::from(pose);
        self.sense();
    }

    /// True when the robot footprint at the current pose overlaps a wall or obstacle.
    pub fn footprint_collides(&self) -> bool {
        self.world.footprint_collides(&self.robot)
    }

    /// Casts the laser and fills the observation.
    fn sense(&mut self) {
        let range_cap = self.config.laser_range;
        self.world.scan(&self.robot, range_cap, &mut self.ranges);
        if let Some(noise) = &self.noise {
            for range in &mut self.ranges {
                let sample = noise.sample(&mut self.rng);
                if *range < range_cap {
                    *range = (*range + sample).clamp(LASER_MIN_RANGE, range_cap);
                }
            }
        }
        let mut min_index = 0;
        for (index, range) in self.ranges.iter().enumerate() {
            if *range < self.ranges[min_index] {
                min_index = index;
            }
        }
        self.min_reading = self.ranges[min_index];
        self.min_range = round2(f64::from(self.min_reading));
        self.observation[..N_BEAMS].copy_from_slice(&self.ranges);
        self.observation[N_BEAMS + 2] = self.min_range as f32;
        self.observation[N_BEAMS + 3] = min_index as f32;
        self.update_goal_terms();
    }

    /// Recomputes heading and distance to the goal (both rounded to 2 d.p.), in the waypoint
    /// mode the heading to the waypoint and the path's length.
    fn update_goal_terms(&mut self) {
        let dx = f64::from(self.goal[0]) - self.robot.x;
        let dy = f64::from(self.goal[1]) - self.robot.y;
        self.distance = round2(dx.hypot(dy));
        let (dx, dy) = match self.planner.as_deref_mut() {
            Some(planner) => {
                planner.plan(self.goal);
                let (waypoint, length) = planner.waypoint([self.robot.x, self.robot.y]);
                self.progress = round2(length);
                (waypoint[0] - self.robot.x, waypoint[1] - self.robot.y)
            }
            None => {
                self.progress = self.distance;
                (dx, dy)
            }
        };
        self.heading = round2(wrap_angle(dy.atan2(dx) - self.robot.yaw));
        self.observation[N_BEAMS] = self.heading as f32;
        self.observation[N_BEAMS + 1] = self.progress as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A state taken mid-episode and put into a fresh environment continues exactly: moving
    /// obstacles, laser noise, goal draws (grid and list rules), resets after it.
    #[test]
    fn a_state_put_into_a_fresh_env_continues_bit_for_bit() {
        use rand::Rng;
        let config = SimConfig { laser_noise_std: 0.01, ..SimConfig::default() };
        for arena in ["env3", "env4", "test3"] {
            let spec = ArenaSpec::builtin(arena).unwrap();
            let mut env = Env::new(spec.clone(), config.clone()).unwrap();
            env.reset(Some(7));
            let mut actions = ChaCha8Rng::seed_from_u64(3);
            let drive = |env: &mut Env, steps: usize, actions: &mut ChaCha8Rng| {
                let mut trace = Vec::new();
                for _ in 0..steps {
                    let step = env.step(actions.random_range(0..N_ACTIONS));
                    trace.push((step, *env.observation(), env.goal()));
                    if step.terminated || step.truncated {
                        env.reset(None);
                    }
                }
                trace
            };
            drive(&mut env, 333, &mut actions);
            let state = env.state();
            let mut copy = Env::new(spec, config.clone()).unwrap();
            copy.set_state(&state).unwrap();
            assert_eq!(copy.state(), state);
            let mut same_actions = actions.clone();
            let a = drive(&mut env, 2000, &mut actions);
            let b = drive(&mut copy, 2000, &mut same_actions);
            assert!(
                a.iter().any(|(step, ..)| step.goal_reached || step.terminated),
                "{arena}: the trace does something"
            );
            assert_eq!(a, b, "{arena}");
        }
    }

    #[test]
    fn a_state_of_another_goal_rule_is_refused() {
        let mut env = Env::new(ArenaSpec::builtin("env1").unwrap(), SimConfig::default()).unwrap();
        let before = env.state();
        let state = EnvState { previous_goal: PreviousGoal::Index(3), ..before.clone() };
        let err = env.set_state(&state).unwrap_err().to_string();
        assert!(err.starts_with("cannot continue an episode in arena `env1`: the grid goal rule"), "{err}");
        assert_eq!(env.state(), before);
    }

    #[test]
    fn heading_shaping_matches_spec_example_and_closed_form() {
        // Spec §5: heading 0 -> [0.5, 0.75, 1, 0.75, 0.5].
        let at_zero: Vec<f64> = (0..N_ACTIONS).map(|action| heading_shaping(0.0, action)).collect();
        for (value, expected) in at_zero.iter().zip([0.5, 0.75, 1.0, 0.75, 0.5]) {
            assert!((value - expected).abs() < 1e-12, "{at_zero:?}");
        }
        // Closed form 1 - 2|wrap(heading + (i - 2)π/8)|/π over a sweep of headings.
        for k in -314..=314 {
            let heading = f64::from(k) / 100.0;
            for action in 0..N_ACTIONS {
                let closed = 1.0 - 2.0 * wrap_angle(heading + (action as f64 - 2.0) * PI / 8.0).abs() / PI;
                assert!((heading_shaping(heading, action) - closed).abs() < 1e-9, "{heading} {action}");
            }
        }
    }

    /// The goal-distance curriculum: with a range, every goal drawn on arrival lies within it
    /// of the robot, in a grid arena (env2) and a listed one (office); without, farther ones come.
    #[test]
    fn a_goal_range_keeps_new_goals_near_the_robot() {
        for (name, range) in [("env2", 1.6f32), ("office", 2.0)] {
            let mut env = Env::new(ArenaSpec::builtin(name).unwrap(), SimConfig::default()).unwrap();
            let mut farthest = [0.0f32; 2];
            for (limited, farthest) in farthest.iter_mut().enumerate() {
                env.set_goal_range((limited == 1).then_some(range));
                env.reset(Some(7));
                for _ in 0..60 {
                    let [x, y] = env.goal();
                    env.set_pose(Pose { x, y, yaw: 0.0 });
                    let step = env.step(2);
                    assert!(step.goal_reached, "{name}: the robot stands on its goal");
                    let (here, next) = (env.pose(), env.goal());
                    *farthest = farthest.max((next[0] - here.x).hypot(next[1] - here.y));
                }
            }
            assert!(farthest[1] <= range, "{name}: a goal {} m away with range {range}", farthest[1]);
            assert!(farthest[0] > range, "{name}: without a range goals come farther ({})", farthest[0]);
        }
    }

    #[test]
    fn goal_test_compares_the_rounded_distance_with_0_2() {
        // ROBOTIS: round(hypot(...), 2) < 0.2. 0.196 -> 0.20 (not reached), 0.194 -> 0.19 (reached).
        assert!(!reaches_goal(round2(0.196)));
        assert!(!reaches_goal(round2(0.2)));
        assert!(reaches_goal(round2(0.194)));
        assert!(reaches_goal(round2(0.0)));
    }

    #[test]
    fn round2_is_python_round() {
        assert_eq!(round2(0.125), 0.12); // tie to even, as round(0.125, 2)
        assert_eq!(round2(0.375), 0.38);
        assert_eq!(round2(2.675), 2.67); // 2.675 is 2.67499999... in binary
        assert_eq!(round2(-1.005), -1.0);
        assert_eq!(round2(0.6), 0.6);
    }

    #[test]
    fn every_builtin_goal_is_clear_of_static_obstacles_and_reachable() {
        for name in ArenaSpec::builtin_names() {
            let env = Env::new(ArenaSpec::builtin(name).unwrap(), SimConfig::default()).unwrap();
            let start = [env.arena.start.x, env.arena.start.y];
            let mut goals = env.goal_candidates();
            goals.push(env.arena.goals.initial);
            assert!(!goals.is_empty());
            for goal in goals {
                let clearance = env.world.static_clearance(goal);
                assert!(clearance >= 0.25, "{name}: goal {goal:?} only {clearance} m from a static shape");
                assert!(
                    env.geodesic_distance(start, goal).is_some(),
                    "{name}: goal {goal:?} unreachable from {start:?}"
                );
            }
        }
    }

    #[test]
    fn every_builtin_start_is_collision_free() {
        for name in ArenaSpec::builtin_names() {
            let env = Env::new(ArenaSpec::builtin(name).unwrap(), SimConfig::default()).unwrap();
            assert!(!env.footprint_collides(), "{name}");
            assert!(env.observation()[26] >= 0.3, "{name}: {}", env.observation()[26]);
        }
    }
}
