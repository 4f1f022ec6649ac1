//! [`Recorder`]: episodes turned into messages ([`super::messages`]) on a [`Sink`]'s channels,
//! on a clock of simulated steps.

use anyhow::Result;
use lfrl_sim::{Env, LASER_OFFSET_X, Motion, N_BEAMS, ROBOT_RADIUS, Step};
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
    /// The robot's scene entity after its timestamp, written once.
    robot_entity: Vec<u8>,
    /// The current episode's walls and static obstacles, each entity after its timestamp
    /// (`/arena/static` repeats them with every state).
    static_entities: Vec<Vec<u8>>,
    /// The entities of an `/arena` or `/arena/static` message (reused).
    entities: Vec<u8>,
    /// What `/log` calls an episode: `episode`, or `evaluation episode` in a training file's
    /// final evaluation.
    episode_name: &'static str,
    /// The training run's env step (a `train` file; `None` in `rollout` and `eval` files).
    env_steps: Option<u64>,
    /// Each recorded step adds one to `env_steps` (training; not its final evaluation).
    counts_env_steps: bool,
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
            robot_entity: entity_after_timestamp(&robot_entity()),
            static_entities: Vec::new(),
            entities: Vec::new(),
            episode_name: "episode",
            env_steps: training.then_some(0),
            counts_env_steps: training,
        })
    }

    /// Training is over after `env_steps` steps: the episodes that follow are the final
    /// evaluation's, recorded as `lfrl eval` records them (each closed with its `/episode`
    /// message, numbered from 1), their `/q` and `/reward` carrying `env_steps`.
    pub fn begin_evaluation(&mut self, env_steps: u64) {
        self.episode_messages = true;
        self.episode = 0;
        self.episode_name = "evaluation episode";
        self.env_steps = Some(env_steps);
        self.counts_env_steps = false;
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

    /// The time of the last message, ns since the Unix epoch.
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// Records a freshly reset `env` (with its seed, if known): `/log` (new episode), then its
    /// state ([`Recorder::write_state`]).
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
        self.static_entities = static_entities(env);
        self.write_state(env)
    }

    /// Records one step taken on `decision`'s `action` with outcome `step`; `env` is after it.
    pub fn step(&mut self, env: &Env, action: usize, decision: &Decision, step: &Step) -> Result<()> {
        self.time_ns += self.step_ns;
        self.episodic_return += f64::from(step.reward);
        if self.counts_env_steps {
            self.env_steps = self.env_steps.map(|n| n + 1);
        }
        let q = |i: usize| decision.q_values.and_then(|q| q.get(i)).copied().filter(|q| q.is_finite());
        let q = Q {
            q0: q(0),
            q1: q(1),
            q2: q(2),
            q3: q(3),
            q4: q(4),
            action,
            epsilon: decision.epsilon,
            greedy: u8::from(decision.greedy),
            env_steps: self.env_steps,
        };
        self.write_step_message(self.channels.q, &q)?;
        let observation = env.observation();
        let reward = Reward {
            reward: step.reward,
            episodic_return: self.episodic_return,
            distance: observation[N_BEAMS + 1],
            heading: observation[N_BEAMS],
            step: env.episode_steps(),
            env_steps: self.env_steps,
        };
        self.write_step_message(self.channels.reward, &reward)?;
        self.write_state(env)?;
        self.log_events(step, env.episode_steps())?;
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

    /// A training episode's `/episode` message (recorded or not), at the current time, ending
    /// at training's step `env_steps`. An episode that was not recorded step by step takes no
    /// log time: the recorded ones play back to back, and the messages' `env_steps` say where
    /// in training each one is.
    pub fn episode_report(&mut self, value: &Value, env_steps: u64) -> Result<()> {
        self.env_steps = Some(env_steps);
        self.write_flat_message(self.channels.episode, value)
    }

    /// A `/train` message at the current time (a `train` file only).
    pub fn train_metrics(&mut self, value: &Value) -> Result<()> {
        let channel = self.channels.train.expect("train_metrics in a train file");
        self.write_flat_message(channel, value)
    }

    /// The final evaluation's `/eval` message at the current time (a `train` file only).
    pub fn eval_report(&mut self, value: &Value) -> Result<()> {
        let channel = self.channels.eval.expect("eval_report in a train file");
        self.write_flat_message(channel, value)
    }

    /// A flat topic's message, its `null` fields (missing or not finite values) left out: the
    /// viewers read one type a field.
    fn write_flat_message(&mut self, channel_id: u16, value: &Value) -> Result<()> {
        match value {
            Value::Object(fields) if fields.values().any(Value::is_null) => {
                let kept: serde_json::Map<String, Value> =
                    fields.iter().filter(|(_, v)| !v.is_null()).map(|(k, v)| (k.clone(), v.clone())).collect();
                self.write_json_message(channel_id, &kept)
            }
            _ => self.write_json_message(channel_id, value),
        }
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
            env_steps: self.env_steps,
        };
        self.write_json_message(self.channels.episode, &end)
    }

    /// `/tf`, `/scan`, the walls and static obstacles on `/arena/static`, the moving obstacles,
    /// goal and robot on `/arena`, `/robot/path`, at the current time: every message a viewer
    /// needs to draw the state is the newest of its topic, so a seek to any time shows it whole.
    fn write_state(&mut self, env: &Env) -> Result<()> {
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
            // Drawn above the walls and obstacles (0.3 m), which would hide the points at the
            // laser's own height; the ranges are the laser's.
            pose: Pose::<f32>::yawed(0.0, 0.0, SCAN_DRAWN_ABOVE_LASER, 0.0),
            start_angle: 0.0,
            end_angle: std::f64::consts::TAU,
            ranges: &env.observation()[..N_BEAMS],
            intensities: [],
        };
        self.write_step_message(self.channels.scan, &scan)?;
        self.write_static(timestamp)?;
        self.write_moving(env, timestamp)?;
        self.write_path(env, timestamp)
    }

    /// The walls and static obstacles on `/arena/static`, stamped `timestamp`.
    fn write_static(&mut self, timestamp: Time) -> Result<()> {
        let entities = &mut self.entities;
        entities.clear();
        entities.push(b'[');
        for (i, rest) in self.static_entities.iter().enumerate() {
            if i > 0 {
                entities.push(b',');
            }
            push_entity(entities, timestamp, rest);
        }
        entities.push(b']');
        self.write_scene(self.channels.arena_static)
    }

    /// `self.entities` as a `SceneUpdate` on `channel_id`.
    fn write_scene(&mut self, channel_id: u16) -> Result<()> {
        let mut out = std::mem::take(&mut self.buffer);
        out.clear();
        write_step(&mut out, &SceneUpdate { deletions: [], entities: Raw(&self.entities) });
        let result = self.write_bytes(channel_id, &out);
        self.buffer = out;
        result
    }

    /// The moving obstacles where they are now, the goal and the robot, on `/arena`.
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
                let moved = shape.moved([cx, cy], turn as f32);
                let color = Color { r: 0.9, g: 0.5, b: 0.1, a: 1.0 };
                write_shape_entity(entities, timestamp, EntityId::Moving(group, i), &moved, color);
                entities.push(b',');
            }
        }
        // The goal's and the robot's entities: their timestamp, then the rest as written once.
        push_entity(entities, timestamp, goal_rest);
        entities.push(b',');
        push_entity(entities, timestamp, &self.robot_entity);
        entities.push(b']');
        self.write_scene(self.channels.arena)
    }

    /// Adds the robot's pose to the path, and writes `/robot/path`.
    fn write_path(&mut self, env: &Env, timestamp: Time) -> Result<()> {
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

/// The entities of `/arena/static`: the walls and the static obstacles of `env`'s arena, each
/// after its timestamp ([`entity_after_timestamp`]).
fn static_entities(env: &Env) -> Vec<Vec<u8>> {
    let arena = env.arena();
    let walls = arena.walls.iter().enumerate().map(|(i, shape)| (EntityId::Wall(i), shape, WALL_COLOR));
    let obstacles = arena.obstacles.iter().enumerate().map(|(i, shape)| (EntityId::Obstacle(i), shape, OBSTACLE_COLOR));
    walls
        .chain(obstacles)
        .map(|(id, shape, color)| {
            let mut text = Vec::new();
            write_shape_entity(&mut text, Time::FOREVER, id, shape, color);
            entity_after_timestamp(&text)
        })
        .collect()
}

/// Walls' colour.
const WALL_COLOR: Color<f32> = Color { r: 0.55, g: 0.55, b: 0.6, a: 1.0 };
/// Static obstacles' colour.
const OBSTACLE_COLOR: Color<f32> = Color { r: 0.45, g: 0.35, b: 0.3, a: 1.0 };

/// How far above the laser (0.17 m) `/scan` is drawn, m: at 0.35 m, above the walls and
/// obstacles (0.3 m) and the robot, so that no point hides inside one.
const SCAN_DRAWN_ABOVE_LASER: f64 = 0.18;

/// The robot, a blue disc with a white arrow for its heading, in `base_link` (frame-locked: it
/// moves with the robot's transform), written with [`write_json`] at timestamp 0.
fn robot_entity() -> Vec<u8> {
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
        ..SceneEntity::new(Time::FOREVER, "base_link", EntityId::Named("robot"))
    };
    let mut text = Vec::new();
    write_json(&mut text, &robot);
    text
}

/// An entity written at timestamp 0, less its opening and timestamp: [`push_entity`] puts a
/// message's own timestamp before the rest.
fn entity_after_timestamp(text: &[u8]) -> Vec<u8> {
    let head = b"{\"timestamp\":{\"sec\":0,\"nsec\":0}";
    assert!(text.starts_with(head), "the timestamp comes first");
    text[head.len()..].to_vec()
}

/// An entity at the end of `out`: its opening, `timestamp`, then `rest`
/// ([`entity_after_timestamp`]).
fn push_entity(out: &mut Vec<u8>, timestamp: Time, rest: &[u8]) {
    out.extend_from_slice(b"{\"timestamp\":");
    write_json(out, &timestamp);
    out.extend_from_slice(rest);
}

/// The goal's scene entity at `goal`, written with [`write_json`], after its timestamp
/// ([`entity_after_timestamp`]).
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
    entity_after_timestamp(&text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mcap_log::Channel;

    /// A sink that keeps every message, by topic.
    #[derive(Default)]
    struct Kept {
        topics: Vec<String>,
        messages: Vec<(String, Value)>,
    }

    impl Sink for Kept {
        fn add_channel(&mut self, channel: &Channel) -> Result<u16> {
            self.topics.push(channel.topic.to_string());
            Ok(u16::try_from(self.topics.len() - 1).expect("few topics"))
        }

        fn write(&mut self, channel: u16, _log_time: u64, data: &[u8]) -> Result<()> {
            let message = serde_json::from_slice(data).expect("a JSON message");
            self.messages.push((self.topics[usize::from(channel)].clone(), message));
            Ok(())
        }
    }

    #[test]
    fn a_missing_or_non_finite_value_is_left_out_never_null() {
        let arena = lfrl_sim::ArenaSpec::builtin("env1").expect("a built-in arena");
        let info = RunInfo {
            command: "train",
            arena: &arena,
            seed: 1,
            model_kind: "none",
            generation: None,
            sim_toml: String::new(),
        };
        let mut recorder = Recorder::with_sink(Kept::default(), &info, 0, 1).unwrap();
        let metrics = serde_json::json!({"td_loss": f32::NAN, "sps": 10.0, "env_steps": 100});
        recorder.train_metrics(&metrics).unwrap();
        let episode = serde_json::json!({"episode": 0, "return": f32::INFINITY, "env_steps": 7});
        recorder.episode_report(&episode, 7).unwrap();
        let kept = recorder.into_sink().unwrap().messages;
        assert_eq!(kept[0], ("/train".to_string(), serde_json::json!({"sps": 10.0, "env_steps": 100})));
        assert_eq!(kept[1], ("/episode".to_string(), serde_json::json!({"episode": 0, "env_steps": 7})));
    }
}
