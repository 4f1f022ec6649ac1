//! [`Recorder`]: episodes turned into messages ([`super::messages`]) on a [`Sink`]'s channels,
//! on a clock of simulated steps.

use anyhow::Result;
use lfrl_sim::{Env, LASER_OFFSET_X, Motion, N_BEAMS, ROBOT_RADIUS, Shape, Step};
use serde_json::Value;

use super::channels::Channels;
use super::messages::{
    ArrowPrimitive, Color, CylinderPrimitive, EntityId, EpisodeEnd, FrameTransform, FrameTransforms, LaserScan, Log,
    Pose, PosesInFrame, Q, Quaternion, Raw, Reward, SceneEntity, SceneUpdate, Time, Vector3, write_json,
    write_shape_entity, write_step, yaw_quaternion,
};
use super::{Decision, RunInfo, Sink};

// `/q` has a field per action.
const _: () = assert!(lfrl_sim::N_ACTIONS == 5);

/// Episodes turned into Foxglove messages, written to a [`Sink`].
pub struct Recorder<S: Sink> {
    sink: S,
    channels: Channels,
    /// Time of the current step, ns since the Unix epoch.
    time_ns: u64,
    /// One step of the clock, ns ([`super::STEP_NS`] in a file; shorter for a faster live view).
    step_ns: u64,
    /// An episode has been started (the next one begins one step after the last).
    started: bool,
    /// Episodes begun.
    episode: u64,
    /// The current episode's poses so far, as a JSON array of Foxglove poses (kept written:
    /// the path message repeats them all).
    poses: Vec<u8>,
    /// Poses in `poses`.
    n_poses: usize,
    /// The current episode's reward sum.
    episodic_return: f64,
    /// Goals reached in the current episode.
    goals: u32,
    /// The current episode has been closed with its `/episode` message.
    closed: bool,
    /// The log writes `/episode` itself at each episode's end (rollout, eval); training writes
    /// it from its episode reports ([`Recorder::episode_report`]), recorded or not.
    episode_messages: bool,
    /// Reused for the messages of every step.
    buffer: Vec<u8>,
    /// The goal's scene entity after its timestamp, written, and where the goal was.
    goal_entity: Option<([f32; 2], Vec<u8>)>,
    /// The entities of a `/arena` message (reused).
    entities: Vec<u8>,
    /// `/robot/path` every this many steps (and at the reset and the episode's end); 1: every step.
    path_every: u32,
    /// What `/log` calls an episode: `episode`, or `evaluation episode` in a training file's
    /// final evaluation.
    episode_name: &'static str,
    /// The current episode's static shapes (walls, obstacles, robot), kept to repeat them.
    scene: Option<Vec<u8>>,
    /// Repeat `scene` every this many steps (0: never; a file has it once per episode).
    scene_every: u32,
}

impl<S: Sink> Recorder<S> {
    /// Records `info`'s run into `sink`, its clock starting at `time_ns` and moving `step_ns`
    /// a step.
    pub fn with_sink(mut sink: S, info: &RunInfo, time_ns: u64, step_ns: u64) -> Result<Recorder<S>> {
        let training = info.command == "train";
        let channels = Channels::add(&mut sink, info.sim_toml_range(), training)?;
        Ok(Recorder {
            sink,
            channels,
            time_ns,
            step_ns,
            started: false,
            episode: 0,
            poses: Vec::new(),
            n_poses: 0,
            episodic_return: 0.0,
            goals: 0,
            closed: true,
            episode_messages: !training,
            buffer: Vec::new(),
            goal_entity: None,
            entities: Vec::new(),
            // A path message per step of a training file's long episodes would cost training
            // (and file size) quadratically in their length: every 5 s of simulated time there,
            // and at each episode's end.
            path_every: if training { 25 } else { 1 },
            episode_name: "episode",
            scene: None,
            scene_every: 0,
        })
    }

    /// Training is over: the episodes that follow are the final evaluation's, recorded as
    /// `lfrl eval` records them (each closed with its `/episode` message, numbered from 1).
    pub fn begin_evaluation(&mut self) {
        self.episode_messages = true;
        self.path_every = 1;
        self.episode = 0;
        self.episode_name = "evaluation episode";
    }

    /// Restarts the clock at `time_ns` for the next episode (the live view plays each episode
    /// it shows from the moment it starts showing it).
    pub fn restart_clock(&mut self, time_ns: u64) {
        self.time_ns = time_ns;
        self.started = false;
    }

    /// The sink.
    pub fn sink(&self) -> &S {
        &self.sink
    }

    /// Closes an episode left open (one the caller stopped) and gives the sink back.
    pub fn into_sink(mut self) -> Result<S> {
        if !self.closed && self.started && self.episode_messages {
            self.end_episode("stopped")?;
        }
        Ok(self.sink)
    }

    /// Writes the arena's static shapes again every `steps` steps of an episode (a live viewer
    /// that connects mid-episode sees them).
    pub fn repeat_scene_every(&mut self, steps: u32) {
        self.scene_every = steps;
    }

    /// The time of the last message, ns since the Unix epoch.
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// Records a freshly reset `env` (with its seed, if known): `/log` (new episode), the
    /// arena's static shapes, the moving obstacles, goal and robot, the transforms, the scan and
    /// the path's first pose.
    pub fn begin_episode(&mut self, env: &Env, seed: Option<u64>) -> Result<()> {
        if !self.closed {
            self.end_episode("stopped")?;
        }
        if self.started {
            self.time_ns += self.step_ns;
        }
        self.started = true;
        self.closed = false;
        self.episode += 1;
        self.poses.clear();
        self.n_poses = 0;
        self.episodic_return = 0.0;
        self.goals = 0;
        let begins = match seed {
            Some(seed) => format!("{} {} begins (seed {seed})", self.episode_name, self.episode),
            None => format!("{} {} begins", self.episode_name, self.episode),
        };
        self.log(2, &begins)?;
        let scene = static_scene(env, Time::from_ns(self.time_ns));
        self.write_bytes(self.channels.arena, &scene)?;
        if self.scene_every > 0 {
            self.scene = Some(scene);
        }
        self.write_state(env, false)
    }

    /// Records one step taken on `decision`'s `action` with outcome `step`; `env` is after it.
    pub fn step(&mut self, env: &Env, action: usize, decision: &Decision, step: &Step) -> Result<()> {
        self.time_ns += self.step_ns;
        self.episodic_return += f64::from(step.reward);
        let q = |i: usize| decision.q_values.and_then(|q| q.get(i)).copied();
        let q = Q {
            q0: q(0),
            q1: q(1),
            q2: q(2),
            q3: q(3),
            q4: q(4),
            action,
            epsilon: decision.epsilon,
            greedy: u8::from(decision.greedy),
        };
        self.write_step_message(self.channels.q, &q)?;
        let observation = env.observation();
        let reward = Reward {
            reward: step.reward,
            episodic_return: self.episodic_return,
            distance: observation[N_BEAMS + 1],
            heading: observation[N_BEAMS],
            step: env.episode_steps(),
        };
        self.write_step_message(self.channels.reward, &reward)?;
        self.write_state(env, step.terminated || step.truncated)?;
        let steps = env.episode_steps();
        if self.scene_every > 0
            && steps.is_multiple_of(self.scene_every)
            && let Some(scene) = self.scene.take()
        {
            let result = self.write_bytes(self.channels.arena, &scene);
            self.scene = Some(scene);
            result?;
        }
        self.log_events(step, steps)?;
        if step.terminated || step.truncated {
            let outcome = if step.collision {
                "collision"
            } else if step.truncated {
                "truncated"
            } else {
                "goal"
            };
            if self.episode_messages {
                self.end_episode(outcome)?;
            } else {
                self.closed = true;
            }
        }
        Ok(())
    }

    /// `/log` lines for what happened at step `steps`: a goal, a collision, the step limit.
    fn log_events(&mut self, step: &Step, steps: u32) -> Result<()> {
        if step.goal_reached {
            self.goals += 1;
            self.log(2, &format!("goal reached at step {steps} (goal {} of the episode)", self.goals))?;
        }
        if step.collision {
            self.log(3, &format!("collision at step {steps}"))?;
        }
        if step.truncated {
            self.log(2, &format!("truncated at step {steps} (step limit)"))?;
        }
        Ok(())
    }

    /// Numbers the next episode `number` (1-based) in `/log`; training skips episodes.
    pub fn number_next_episode(&mut self, number: u64) {
        self.episode = number.saturating_sub(1);
    }

    /// An episode that was not recorded step by step: the clock moves over its `length` steps
    /// (and the reset before it), as if it had been.
    pub fn skip_episode(&mut self, length: u32) {
        if self.started {
            self.time_ns += self.step_ns;
        }
        self.started = true;
        self.time_ns += u64::from(length) * self.step_ns;
    }

    /// A training episode's `/episode` message (recorded or not), at the current time.
    pub fn episode_report(&mut self, value: &Value) -> Result<()> {
        self.write_json_message(self.channels.episode, value)
    }

    /// A `/train` message at the current time (a `train` file only).
    pub fn train_metrics(&mut self, value: &Value) -> Result<()> {
        let channel = self.channels.train.expect("train_metrics in a train file");
        self.write_json_message(channel, value)
    }

    /// The final evaluation's `/eval` message at the current time (a `train` file only).
    pub fn eval_report(&mut self, value: &Value) -> Result<()> {
        let channel = self.channels.eval.expect("eval_report in a train file");
        self.write_json_message(channel, value)
    }

    /// Closes the current episode with its `/episode` message (`outcome`: `collision`,
    /// `truncated`, `goal`, or `stopped` for one the caller ended).
    fn end_episode(&mut self, outcome: &str) -> Result<()> {
        self.closed = true;
        let outcome_code = match outcome {
            "collision" => 1,
            "truncated" => 2,
            "goal" => 3,
            _ => 0,
        };
        let end = EpisodeEnd {
            episode: self.episode,
            episodic_return: self.episodic_return,
            length: self.n_poses.saturating_sub(1),
            goals: self.goals,
            outcome,
            outcome_code,
        };
        self.write_json_message(self.channels.episode, &end)
    }

    /// `/tf`, `/scan`, moving obstacles and goal on `/arena`, `/robot/path`, at the current time.
    /// `last`: the episode's last state, whose path is always written.
    fn write_state(&mut self, env: &Env, last: bool) -> Result<()> {
        let timestamp = Time::from_ns(self.time_ns);
        let pose = env.pose();
        let (rotation_z, rotation_w) = yaw_quaternion(f64::from(pose.yaw));
        let transforms = FrameTransforms {
            transforms: [
                FrameTransform {
                    timestamp,
                    parent_frame_id: "world",
                    child_frame_id: "base_link",
                    translation: Vector3 { x: pose.x, y: pose.y, z: 0.0 },
                    rotation: Quaternion { x: 0.0, y: 0.0, z: rotation_z, w: rotation_w },
                },
                FrameTransform {
                    timestamp,
                    parent_frame_id: "base_link",
                    child_frame_id: "base_scan",
                    translation: Vector3 { x: LASER_OFFSET_X, y: 0.0, z: 0.17 },
                    rotation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
                },
            ],
        };
        self.write_step_message(self.channels.tf, &transforms)?;
        let scan = LaserScan {
            timestamp,
            frame_id: "base_scan",
            pose: Pose::<f32>::yawed(0.0, 0.0, 0.0, 0.0),
            start_angle: 0.0,
            end_angle: std::f64::consts::TAU,
            ranges: &env.observation()[..N_BEAMS],
            intensities: [],
        };
        self.write_step_message(self.channels.scan, &scan)?;
        self.write_moving(env, timestamp)?;
        self.write_path(env, timestamp, last)
    }

    /// The moving obstacles where they are now and the goal, on `/arena`.
    fn write_moving(&mut self, env: &Env, timestamp: Time) -> Result<()> {
        let goal = env.goal();
        if self.goal_entity.as_ref().is_none_or(|(at, _)| *at != goal) {
            self.goal_entity = Some((goal, goal_entity_after_timestamp(goal)));
        }
        let (_, goal_rest) = self.goal_entity.as_ref().expect("set above");
        let entities = &mut self.entities;
        entities.clear();
        entities.push(b'[');
        let time = f64::from(env.time());
        let positions = env.obstacle_positions();
        let mut index = 0;
        for (group, moving) in env.arena().moving.iter().enumerate() {
            let turn = match moving.motion {
                Motion::Rotation { rate, .. } => f64::from(rate) * time,
                Motion::WaypointLoop { .. } => 0.0,
            };
            for (i, shape) in moving.shapes.iter().enumerate() {
                let Some(&[cx, cy]) = positions.get(index) else { break };
                index += 1;
                let moved = moved_shape(shape, [cx, cy], turn as f32);
                let color = Color { r: 0.9, g: 0.5, b: 0.1, a: 1.0 };
                write_shape_entity(entities, timestamp, EntityId::Moving(group, i), &moved, color);
                entities.push(b',');
            }
        }
        // The goal's entity: its timestamp, then the rest as written once.
        entities.extend_from_slice(b"{\"timestamp\":");
        write_json(entities, &timestamp);
        entities.extend_from_slice(goal_rest);
        entities.push(b']');
        let mut out = std::mem::take(&mut self.buffer);
        out.clear();
        write_step(&mut out, &SceneUpdate { deletions: [], entities: Raw(&self.entities) });
        let result = self.write_bytes(self.channels.arena, &out);
        self.buffer = out;
        result
    }

    /// Adds the robot's pose to the path, and writes `/robot/path` every `path_every` steps and
    /// at the episode's end (`last`).
    fn write_path(&mut self, env: &Env, timestamp: Time, last: bool) -> Result<()> {
        let pose = env.pose();
        // The simulator's f32 values (the quaternion's rounded to f32), printed as the f64s they
        // are, as the path has always had them.
        let (qz, qw) = yaw_quaternion(f64::from(pose.yaw));
        let pose = Pose {
            position: Vector3 { x: f64::from(pose.x), y: f64::from(pose.y), z: 0.0 },
            orientation: Quaternion { x: 0.0, y: 0.0, z: f64::from(qz as f32), w: f64::from(qw as f32) },
        };
        if self.n_poses == 0 {
            self.poses.push(b'[');
        } else {
            self.poses.pop();
            self.poses.push(b',');
        }
        write_json(&mut self.poses, &pose);
        self.poses.push(b']');
        self.n_poses += 1;
        if !last && !env.episode_steps().is_multiple_of(self.path_every) {
            return Ok(());
        }
        let path = PosesInFrame { timestamp, frame_id: "world", poses: Raw(&self.poses) };
        let mut out = std::mem::take(&mut self.buffer);
        out.clear();
        write_step(&mut out, &path);
        let result = self.write_bytes(self.channels.path, &out);
        self.buffer = out;
        result
    }

    /// A `/log` line at the current time (`level`: 2 info, 3 warning).
    fn log(&mut self, level: u8, message: &str) -> Result<()> {
        let log = Log { timestamp: Time::from_ns(self.time_ns), level, message, name: "lfrl", file: "", line: 0 };
        self.write_json_message(self.channels.log, &log)
    }

    /// A message written with [`write_step`] (in the reused buffer).
    fn write_step_message(&mut self, channel_id: u16, message: &impl serde::Serialize) -> Result<()> {
        let mut out = std::mem::take(&mut self.buffer);
        out.clear();
        write_step(&mut out, message);
        let result = self.write_bytes(channel_id, &out);
        self.buffer = out;
        result
    }

    /// A message written with [`write_json`].
    fn write_json_message(&mut self, channel_id: u16, message: &impl serde::Serialize) -> Result<()> {
        let mut data = Vec::new();
        write_json(&mut data, message);
        self.write_bytes(channel_id, &data)
    }

    fn write_bytes(&mut self, channel_id: u16, data: &[u8]) -> Result<()> {
        self.sink.write(channel_id, self.time_ns, data)
    }
}

/// The `/arena` message of an episode's start: the walls, the static obstacles and the robot.
fn static_scene(env: &Env, timestamp: Time) -> Vec<u8> {
    let arena = env.arena();
    let mut entities = vec![b'['];
    for (i, shape) in arena.walls.iter().enumerate() {
        write_shape_entity(
            &mut entities,
            timestamp,
            EntityId::Wall(i),
            shape,
            Color { r: 0.55, g: 0.55, b: 0.6, a: 1.0 },
        );
        entities.push(b',');
    }
    for (i, shape) in arena.obstacles.iter().enumerate() {
        let color = Color { r: 0.45, g: 0.35, b: 0.3, a: 1.0 };
        write_shape_entity(&mut entities, timestamp, EntityId::Obstacle(i), shape, color);
        entities.push(b',');
    }
    let diameter = 2.0 * f64::from(ROBOT_RADIUS);
    let body = CylinderPrimitive {
        pose: Pose::<f64>::yawed(0.0, 0.0, 0.05, 0.0),
        size: Vector3 { x: diameter, y: diameter, z: 0.1 },
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Color { r: 0.1, g: 0.4, b: 0.9, a: 0.8 },
    };
    let heading = ArrowPrimitive {
        pose: Pose::<f64>::yawed(0.0, 0.0, 0.11, 0.0),
        shaft_length: 0.12,
        shaft_diameter: 0.02,
        head_length: 0.05,
        head_diameter: 0.05,
        color: Color { r: 1.0, g: 1.0, b: 1.0, a: 1.0 },
    };
    let robot = SceneEntity {
        frame_locked: true,
        arrows: std::slice::from_ref(&heading),
        cylinders: std::slice::from_ref(&body),
        ..SceneEntity::new(timestamp, "base_link", EntityId::Named("robot"))
    };
    write_json(&mut entities, &robot);
    entities.push(b']');
    let mut scene = Vec::new();
    write_step(&mut scene, &SceneUpdate { deletions: [], entities: Raw(&entities) });
    scene
}

/// The goal's scene entity at `goal`, written with [`write_json`], after its timestamp (the
/// timestamp comes first; each message puts its own before the rest).
fn goal_entity_after_timestamp(goal: [f32; 2]) -> Vec<u8> {
    let diameter = 2.0 * f64::from(lfrl_sim::GOAL_RADIUS);
    let disc = CylinderPrimitive {
        pose: Pose::<f64>::yawed(f64::from(goal[0]), f64::from(goal[1]), 0.01, 0.0),
        size: Vector3 { x: diameter, y: diameter, z: 0.02 },
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Color { r: 0.1, g: 0.8, b: 0.2, a: 0.6 },
    };
    let entity = SceneEntity {
        cylinders: std::slice::from_ref(&disc),
        ..SceneEntity::new(Time::FOREVER, "world", EntityId::Named("goal"))
    };
    let mut text = Vec::new();
    write_json(&mut text, &entity);
    let head = b"{\"timestamp\":{\"sec\":0,\"nsec\":0}";
    assert!(text.starts_with(head), "the timestamp comes first");
    text.split_off(head.len())
}

/// `shape` (as the arena gives it at t = 0) with its centre moved to `centre` and turned by
/// `turn` rad about it (a rotating group turns its shapes with it).
fn moved_shape(shape: &Shape, centre: [f32; 2], turn: f32) -> Shape {
    match shape {
        Shape::Circle { radius, .. } => Shape::Circle { centre, radius: *radius },
        Shape::Box { size, angle, .. } => Shape::Box { centre, size: *size, angle: angle + turn },
        Shape::Segment { from, to, thickness } => {
            let half = [(to[0] - from[0]) / 2.0, (to[1] - from[1]) / 2.0];
            let (sin, cos) = turn.sin_cos();
            let half = [half[0] * cos - half[1] * sin, half[0] * sin + half[1] * cos];
            Shape::Segment {
                from: [centre[0] - half[0], centre[1] - half[1]],
                to: [centre[0] + half[0], centre[1] + half[1]],
                thickness: *thickness,
            }
        }
        Shape::Polygon { points } => {
            let n = points.len().max(1) as f32;
            let mean = points.iter().fold([0.0f32; 2], |acc, p| [acc[0] + p[0] / n, acc[1] + p[1] / n]);
            let (sin, cos) = turn.sin_cos();
            let points = points
                .iter()
                .map(|p| {
                    let d = [p[0] - mean[0], p[1] - mean[1]];
                    [centre[0] + d[0] * cos - d[1] * sin, centre[1] + d[0] * sin + d[1] * cos]
                })
                .collect();
            Shape::Polygon { points }
        }
    }
}
