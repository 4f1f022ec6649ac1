//! `--mcap FILE`: episodes recorded as an MCAP file that Foxglove opens; the same messages feed
//! the live view ([`crate::live`]).
//!
//! A [`Recorder`] turns episodes into messages, JSON-encoded under Foxglove's well-known schema
//! names (`foxglove.FrameTransforms`, `foxglove.LaserScan`, `foxglove.SceneUpdate`,
//! `foxglove.PosesInFrame`, `foxglove.Log`; schema encoding `jsonschema`), plus flat JSON topics
//! for the Plot panel (`/q`, `/reward`, `/episode`; a training file adds `/train` and `/eval`),
//! and writes them to a [`Sink`]. In a file ([`McapFile`], written with the `mcap` crate) time is
//! simulated: [`EPOCH_NS`] plus 0.2 s a step, episodes laid end to end, so the same seed gives
//! the same file; every message's log time, publish time and in-message timestamp are equal. The
//! file is built in memory and written to a temporary name, then renamed
//! ([`crate::output::write_atomic`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use lfrl_sim::{ArenaSpec, Env, LASER_OFFSET_X, Motion, N_BEAMS, ROBOT_RADIUS, Shape, Step};
use serde_json::{Value, json};

/// The simulated clock's zero: 2001-09-09T01:46:40Z (10^9 s), fixed so files repeat.
pub const EPOCH_NS: u64 = 1_000_000_000 * 1_000_000_000;
/// One simulator step, ns: the simulator step `DT` (0.2 s) exactly, where the f32 is 0.200000003 s.
pub const STEP_NS: u64 = 200_000_000;
/// Height of the walls and obstacles drawn in the 3D panel, m.
const OBSTACLE_HEIGHT: f64 = 0.3;

/// What the file's `lfrl` metadata record says about the run.
pub struct RunInfo<'a> {
    /// The command that wrote it: `rollout`, `eval`, `train`.
    pub command: &'a str,
    /// The arena.
    pub arena: &'a ArenaSpec,
    /// The (first) episode seed.
    pub seed: u64,
    /// The model's lineage kind (`private`, `shared`, `unrecorded`), or `none` for `--actions`.
    pub model_kind: &'a str,
    /// A shared model's generation.
    pub generation: Option<u32>,
    /// The simulator settings as TOML.
    pub sim_toml: String,
}

/// What chose an action, for `/q`.
pub struct Decision<'a> {
    /// The Q-values of the observation the action was chosen on, if a network chose it.
    pub q_values: Option<&'a [f32]>,
    /// The exploration rate in force (0 for a greedy policy).
    pub epsilon: f32,
    /// The action was the greedy one (not a random exploration).
    pub greedy: bool,
}

/// Feeds `lfrl_rl::evaluate_observed`'s episodes to an [`McapLog`], keeping the first error.
pub struct EvalRecorder<'a> {
    /// The file.
    pub log: &'a mut McapLog,
    /// Record the training-style score episodes too, not only the navigation episodes.
    pub score_episodes: bool,
    /// The first write error.
    pub error: Option<anyhow::Error>,
    /// The current episode is recorded.
    recording: bool,
}

impl<'a> EvalRecorder<'a> {
    /// Records into `log`; `score_episodes`: the training-style score episodes as well.
    pub fn new(log: &'a mut McapLog, score_episodes: bool) -> EvalRecorder<'a> {
        EvalRecorder { log, score_episodes, error: None, recording: false }
    }

    fn keep(&mut self, result: Result<()>) {
        if let Err(error) = result
            && self.error.is_none()
        {
            self.error = Some(error);
        }
    }
}

impl lfrl_rl::EvalObserver for EvalRecorder<'_> {
    fn on_reset(&mut self, env: &Env, seed: u64, score: bool) {
        self.recording = self.score_episodes || !score;
        if self.recording {
            let result = self.log.begin_episode(env, Some(seed));
            self.keep(result);
        }
    }

    fn on_step(&mut self, env: &Env, action: usize, q_values: &[f32; lfrl_sim::N_ACTIONS], step: &Step) {
        if self.recording {
            let decision = Decision { q_values: Some(q_values), epsilon: 0.0, greedy: true };
            let result = self.log.step(env, action, &decision, step);
            self.keep(result);
        }
    }
}

/// Channel ids of the topics.
struct Channels {
    tf: u16,
    scan: u16,
    arena: u16,
    path: u16,
    log: u16,
    q: u16,
    reward: u16,
    episode: u16,
    /// `/train`, in a `train` file.
    train: Option<u16>,
    /// `/eval`, in a `train` file.
    eval: Option<u16>,
}

/// Where a [`Recorder`]'s messages go: an MCAP file ([`McapFile`]) or the live view
/// ([`crate::live::LiveSink`]).
pub trait Sink {
    /// A topic whose messages are JSON under the JSON Schema `schema` named `schema_name`;
    /// returns the id [`Sink::write`] takes.
    fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &[u8],
        metadata: BTreeMap<String, String>,
    ) -> Result<u16>;
    /// A message on `channel` at `log_time` (ns since the Unix epoch).
    fn write(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<()>;
}

/// An MCAP file being built in memory (written out by [`McapLog::finish`]).
pub struct McapFile {
    path: PathBuf,
    writer: mcap::Writer<Cursor<Vec<u8>>>,
    /// Sequence number of the next message.
    sequence: u32,
}

impl Sink for McapFile {
    fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &[u8],
        metadata: BTreeMap<String, String>,
    ) -> Result<u16> {
        let schema_id = self.writer.add_schema(schema_name, "jsonschema", schema)?;
        Ok(self.writer.add_channel(schema_id, topic, "json", &metadata)?)
    }

    fn write(&mut self, channel_id: u16, log_time: u64, data: &[u8]) -> Result<()> {
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time, publish_time: log_time };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(&header, data).context("cannot write an MCAP message")
    }
}

/// An MCAP file being recorded.
pub type McapLog = Recorder<McapFile>;

/// Episodes turned into Foxglove messages, written to a [`Sink`].
pub struct Recorder<S: Sink> {
    sink: S,
    channels: Channels,
    /// Time of the current step, ns since the Unix epoch.
    time_ns: u64,
    /// One step of the clock, ns ([`STEP_NS`] in a file; shorter for a faster live view).
    step_ns: u64,
    /// An episode has been started (the next one begins one step after the last).
    started: bool,
    /// Episodes begun.
    episode: u64,
    /// The current episode's poses so far, as Foxglove poses in JSON, comma-separated (kept
    /// serialized: the path message repeats them all).
    poses: String,
    /// Poses in `poses`.
    n_poses: usize,
    /// The current episode's reward sum.
    episodic_return: f64,
    /// Goals reached in the current episode.
    goals: u32,
    /// The current episode has been closed with its `/episode` message.
    closed: bool,
    /// Laser range cap, m.
    range_max: f32,
    /// The log writes `/episode` itself at each episode's end (rollout, eval); training writes
    /// it from its episode reports ([`McapLog::episode_report`]), recorded or not.
    episode_messages: bool,
    /// Reused for the messages of every step.
    buffer: String,
    /// The goal's scene entity after its timestamp, serialized, and where the goal was.
    goal_entity: Option<([f32; 2], String)>,
    /// `/robot/path` every this many steps (and at the reset and the episode's end); 1: every step.
    path_every: u32,
    /// What `/log` calls an episode: `episode`, or `evaluation episode` in a training file's
    /// final evaluation.
    episode_name: &'static str,
    /// The current episode's static shapes (walls, obstacles, robot), kept to repeat them.
    scene: Option<String>,
    /// Repeat `scene` every this many steps (0: never; a file has it once per episode).
    scene_every: u32,
}

/// Refuses `--mcap FILE` before any work: an existing file (unless `force`), a folder, or a
/// place that cannot be written ([`crate::output::check_writable`]).
pub fn check_target(path: &Path, force: bool) -> Result<()> {
    if !force && std::fs::symlink_metadata(path).is_ok() && !path.is_dir() {
        anyhow::bail!("--mcap {} already exists; give a new file name, or --force to replace it", path.display());
    }
    crate::output::check_writable("--mcap", path)
}

impl McapLog {
    /// Starts a file for `path` (checked by the caller: [`crate::output::check_writable`]), with
    /// its metadata and the arena TOML as an attachment.
    pub fn new(path: &Path, info: &RunInfo) -> Result<McapLog> {
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // One thread: the same input gives the same bytes, and training keeps its cores.
            .compression_threads(0)
            // zstd level 1: a recorded training step costs less; the file grows a little.
            .compression_level(1)
            .profile("")
            .library(format!("lfrl {}", env!("CARGO_PKG_VERSION")))
            .create(Cursor::new(Vec::new()))
            .context("cannot start the MCAP file")?;
        let mut metadata = BTreeMap::new();
        metadata.insert("command".to_string(), info.command.to_string());
        metadata.insert("arena".to_string(), info.arena.name.clone());
        metadata.insert("seed".to_string(), info.seed.to_string());
        metadata.insert("model_kind".to_string(), info.model_kind.to_string());
        metadata.insert("generation".to_string(), info.generation.map_or_else(|| "-".to_string(), |g| g.to_string()));
        metadata.insert("sim_config".to_string(), info.sim_toml.clone());
        writer.write_metadata(&mcap::records::Metadata { name: "lfrl".to_string(), metadata })?;
        let toml = info.arena.to_toml_string();
        writer.attach(&mcap::Attachment {
            log_time: EPOCH_NS,
            create_time: EPOCH_NS,
            name: format!("{}.toml", info.arena.name),
            media_type: "application/toml".to_string(),
            data: std::borrow::Cow::Owned(toml.into_bytes()),
        })?;
        let file = McapFile { path: path.to_path_buf(), writer, sequence: 0 };
        Recorder::with_sink(file, info, EPOCH_NS, STEP_NS)
    }

    /// Where the file goes.
    pub fn path(&self) -> &Path {
        &self.sink.path
    }

    /// Writes the file (temporary name, then rename) and returns its size in bytes.
    pub fn finish(mut self) -> Result<u64> {
        if !self.closed && self.started && self.episode_messages {
            self.end_episode("stopped")?;
        }
        let mut writer = self.sink.writer;
        writer.finish().context("cannot finish the MCAP file")?;
        let bytes = writer.into_inner().into_inner();
        crate::output::write_atomic(&self.sink.path, &bytes)?;
        Ok(bytes.len() as u64)
    }
}

impl<S: Sink> Recorder<S> {
    /// Records `info`'s run into `sink`, its clock starting at `time_ns` and moving `step_ns`
    /// a step.
    pub fn with_sink(mut sink: S, info: &RunInfo, time_ns: u64, step_ns: u64) -> Result<Recorder<S>> {
        let training = info.command == "train";
        let channels = add_channels(&mut sink, info.sim_toml_range(), training)?;
        Ok(Recorder {
            sink,
            channels,
            time_ns,
            step_ns,
            started: false,
            episode: 0,
            poses: String::new(),
            n_poses: 0,
            episodic_return: 0.0,
            goals: 0,
            closed: true,
            range_max: info.sim_toml_range(),
            episode_messages: !training,
            buffer: String::new(),
            goal_entity: None,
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

    /// Writes the arena's static shapes again every `steps` steps of an episode (a live viewer
    /// that connects mid-episode sees them).
    pub fn repeat_scene_every(&mut self, steps: u32) {
        self.scene_every = steps;
    }

    /// The time of the last message, ns since the Unix epoch.
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// Records a freshly reset `env` (with its seed, if known): `/log` (new episode), the arena's static shapes, the
    /// moving obstacles, goal and robot, the transforms, the scan and the path's first pose.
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
        self.log(2, begins)?;
        let stamp = stamp(self.time_ns);
        let t = stamp.to_string();
        let arena = env.arena();
        let mut scene = String::from("{\"deletions\":[],\"entities\":[");
        for (i, shape) in arena.walls.iter().enumerate() {
            write_shape_entity(&mut scene, &t, format_args!("wall/{i}"), shape, [0.55, 0.55, 0.6, 1.0]);
            scene.push(',');
        }
        for (i, shape) in arena.obstacles.iter().enumerate() {
            write_shape_entity(&mut scene, &t, format_args!("obstacle/{i}"), shape, [0.45, 0.35, 0.3, 1.0]);
            scene.push(',');
        }
        let mut robot = entity(&stamp, "robot", "base_link");
        robot["frame_locked"] = json!(true);
        robot["cylinders"] = json!([{
            "pose": pose_json(0.0, 0.0, 0.05, 0.0),
            "size": {"x": 2.0 * f64::from(ROBOT_RADIUS), "y": 2.0 * f64::from(ROBOT_RADIUS), "z": 0.1},
            "bottom_scale": 1.0, "top_scale": 1.0,
            "color": color([0.1, 0.4, 0.9, 0.8]),
        }]);
        robot["arrows"] = json!([{
            "pose": pose_json(0.0, 0.0, 0.11, 0.0),
            "shaft_length": 0.12, "shaft_diameter": 0.02, "head_length": 0.05, "head_diameter": 0.05,
            "color": color([1.0, 1.0, 1.0, 1.0]),
        }]);
        write!(scene, "{robot}]}}").expect("writing to a String");
        self.write_bytes(self.channels.arena, scene.as_bytes())?;
        if self.scene_every > 0 {
            self.scene = Some(scene);
        }
        self.write_state(env, false)
    }

    /// Records one step taken on `decision`'s `action` with outcome `step`; `env` is after it.
    pub fn step(&mut self, env: &Env, action: usize, decision: &Decision, step: &Step) -> Result<()> {
        self.time_ns += self.step_ns;
        self.episodic_return += f64::from(step.reward);
        let mut out = std::mem::take(&mut self.buffer);
        out.clear();
        out.push('{');
        for i in 0..lfrl_sim::N_ACTIONS {
            match decision.q_values.and_then(|q| q.get(i)) {
                Some(&value) => write!(out, "\"q{i}\":{},", Num(value)),
                None => write!(out, "\"q{i}\":null,"),
            }
            .expect("writing to a String");
        }
        write!(
            out,
            "\"action\":{action},\"epsilon\":{},\"greedy\":{}}}",
            Num(decision.epsilon),
            u8::from(decision.greedy)
        )
        .expect("writing to a String");
        self.write_bytes(self.channels.q, out.as_bytes())?;
        let observation = env.observation();
        out.clear();
        write!(
            out,
            "{{\"reward\":{},\"return\":{},\"distance\":{},\"heading\":{},\"step\":{}}}",
            Num(step.reward),
            Num(self.episodic_return),
            Num(observation[N_BEAMS + 1]),
            Num(observation[N_BEAMS]),
            env.episode_steps()
        )
        .expect("writing to a String");
        self.write_bytes(self.channels.reward, out.as_bytes())?;
        self.buffer = out;
        self.write_state(env, step.terminated || step.truncated)?;
        let steps = env.episode_steps();
        if self.scene_every > 0
            && steps.is_multiple_of(self.scene_every)
            && let Some(scene) = self.scene.take()
        {
            let result = self.write_bytes(self.channels.arena, scene.as_bytes());
            self.scene = Some(scene);
            result?;
        }
        if step.goal_reached {
            self.goals += 1;
            self.log(2, format!("goal reached at step {steps} (goal {} of the episode)", self.goals))?;
        }
        if step.collision {
            self.log(3, format!("collision at step {steps}"))?;
        }
        if step.truncated {
            self.log(2, format!("truncated at step {steps} (step limit)"))?;
        }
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
        self.write_json(self.channels.episode, value)
    }

    /// A `/train` message at the current time (a `train` file only).
    pub fn train_metrics(&mut self, value: &Value) -> Result<()> {
        let channel = self.channels.train.expect("train_metrics in a train file");
        self.write_json(channel, value)
    }

    /// The final evaluation's `/eval` message at the current time (a `train` file only).
    pub fn eval_report(&mut self, value: &Value) -> Result<()> {
        let channel = self.channels.eval.expect("eval_report in a train file");
        self.write_json(channel, value)
    }

    /// Closes the current episode with its `/episode` message (`outcome`: `collision`,
    /// `truncated`, `goal`, or `stopped` for one the caller ended).
    fn end_episode(&mut self, outcome: &str) -> Result<()> {
        self.closed = true;
        let length = self.n_poses.saturating_sub(1);
        let code = match outcome {
            "collision" => 1,
            "truncated" => 2,
            "goal" => 3,
            _ => 0,
        };
        self.write_json(
            self.channels.episode,
            &json!({
                "episode": self.episode,
                "return": self.episodic_return,
                "length": length,
                "goals": self.goals,
                "outcome": outcome,
                "outcome_code": code,
            }),
        )
    }

    /// `/tf`, `/scan`, moving obstacles and goal on `/arena`, `/robot/path`, at the current time.
    /// `last`: the episode's last state, whose path is always written.
    fn write_state(&mut self, env: &Env, last: bool) -> Result<()> {
        let stamp = stamp(self.time_ns);
        let pose = env.pose();
        let yaw = f64::from(pose.yaw);
        let (_, _, rotation_z, rotation_w) = yaw_quaternion(yaw);
        // The messages of every step are written straight into a reused buffer: building
        // `serde_json::Value`s for them costs a recorded training step more than the step.
        let (sec, nsec) = (self.time_ns / 1_000_000_000, self.time_ns % 1_000_000_000);
        let mut out = std::mem::take(&mut self.buffer);
        out.clear();
        let t = format!("{{\"sec\":{sec},\"nsec\":{nsec}}}");
        write!(
            out,
            "{{\"transforms\":[{{\"timestamp\":{t},\"parent_frame_id\":\"world\",\"child_frame_id\":\"base_link\",\
             \"translation\":{{\"x\":{},\"y\":{},\"z\":0}},\"rotation\":{{\"x\":0,\"y\":0,\"z\":{},\"w\":{}}}}},\
             {{\"timestamp\":{t},\"parent_frame_id\":\"base_link\",\"child_frame_id\":\"base_scan\",\
             \"translation\":{{\"x\":{},\"y\":0,\"z\":0.17}},\"rotation\":{{\"x\":0,\"y\":0,\"z\":0,\"w\":1}}}}]}}",
            Num(pose.x),
            Num(pose.y),
            Num(rotation_z),
            Num(rotation_w),
            Num(LASER_OFFSET_X),
        )
        .expect("writing to a String");
        self.write_bytes(self.channels.tf, out.as_bytes())?;
        out.clear();
        write!(
            out,
            "{{\"timestamp\":{t},\"frame_id\":\"base_scan\",\"pose\":{{\"position\":{{\"x\":0,\"y\":0,\"z\":0}},\
             \"orientation\":{{\"x\":0,\"y\":0,\"z\":0,\"w\":1}}}},\"start_angle\":0,\"end_angle\":{},\"ranges\":[",
            std::f64::consts::TAU
        )
        .expect("writing to a String");
        for (i, &range) in env.observation()[..N_BEAMS].iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            write!(out, "{}", Num(range)).expect("writing to a String");
        }
        write!(out, "],\"intensities\":[],\"range_max\":{}}}", Num(self.range_max)).expect("writing to a String");
        self.write_bytes(self.channels.scan, out.as_bytes())?;
        self.buffer = out;
        let goal = env.goal();
        if self.goal_entity.as_ref().is_none_or(|(at, _)| *at != goal) {
            // The goal's entity after its timestamp (`entity` puts the timestamp first).
            let mut entity = entity(&json!(0), "goal", "world");
            entity["cylinders"] = json!([{
                "pose": pose_json(f64::from(goal[0]), f64::from(goal[1]), 0.01, 0.0),
                "size": {"x": 2.0 * f64::from(lfrl_sim::GOAL_RADIUS), "y": 2.0 * f64::from(lfrl_sim::GOAL_RADIUS), "z": 0.02},
                "bottom_scale": 1.0, "top_scale": 1.0,
                "color": color([0.1, 0.8, 0.2, 0.6]),
            }]);
            let text = entity.to_string();
            let rest = text.strip_prefix("{\"timestamp\":0").expect("the timestamp comes first").to_string();
            self.goal_entity = Some((goal, rest));
        }
        let (_, goal_rest) = self.goal_entity.as_ref().expect("set above");
        let mut out = std::mem::take(&mut self.buffer);
        out.clear();
        out.push_str("{\"deletions\":[],\"entities\":[");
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
                write_shape_entity(&mut out, &t, format_args!("moving/{group}/{i}"), &moved, [0.9, 0.5, 0.1, 1.0]);
                out.push(',');
            }
        }
        write!(out, "{{\"timestamp\":{t}{goal_rest}]}}").expect("writing to a String");
        self.write_bytes(self.channels.arena, out.as_bytes())?;
        self.buffer = out;
        if self.n_poses > 0 {
            self.poses.push(',');
        }
        self.n_poses += 1;
        // f32 values, printed shortest: the path repeats every pose in every message.
        let (_, _, qz, qw) = yaw_quaternion(yaw);
        let pose = json!({
            "position": {"x": pose.x, "y": pose.y, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": qz as f32, "w": qw as f32},
        });
        self.poses.push_str(&pose.to_string());
        if !last && !env.episode_steps().is_multiple_of(self.path_every) {
            return Ok(());
        }
        let head = json!({"timestamp": stamp, "frame_id": "world"}).to_string();
        let path = format!("{},\"poses\":[{}]}}", &head[..head.len() - 1], self.poses);
        self.write_bytes(self.channels.path, path.as_bytes())
    }

    /// A `/log` line at the current time (`level`: 2 info, 3 warning).
    fn log(&mut self, level: u8, message: String) -> Result<()> {
        let value = json!({
            "timestamp": stamp(self.time_ns), "level": level, "message": message,
            "name": "lfrl", "file": "", "line": 0,
        });
        self.write_json(self.channels.log, &value)
    }

    fn write_json(&mut self, channel_id: u16, value: &Value) -> Result<()> {
        let data = serde_json::to_vec(value).expect("a JSON value serializes");
        self.write_bytes(channel_id, &data)
    }

    fn write_bytes(&mut self, channel_id: u16, data: &[u8]) -> Result<()> {
        self.sink.write(channel_id, self.time_ns, data)
    }
}

impl RunInfo<'_> {
    /// The laser range cap from the simulator settings (3.5 m unless they say otherwise).
    fn sim_toml_range(&self) -> f32 {
        toml::from_str::<lfrl_sim::SimConfig>(&self.sim_toml).map_or(3.5, |sim| sim.laser_range)
    }
}

/// Schemas and channels of every topic.
fn add_channels(sink: &mut impl Sink, range_max: f32, training: bool) -> Result<Channels> {
    let mut foxglove = |topic: &str, schema: &str, data: &[u8], metadata: BTreeMap<String, String>| {
        sink.add_channel(topic, schema, data, metadata)
    };
    let none = BTreeMap::new;
    let mut scan_metadata = BTreeMap::new();
    scan_metadata.insert("range_min".to_string(), lfrl_sim::LASER_MIN_RANGE.to_string());
    scan_metadata.insert("range_max".to_string(), range_max.to_string());
    let tf = foxglove("/tf", "foxglove.FrameTransforms", schemas::FRAME_TRANSFORMS, none())?;
    let scan = foxglove("/scan", "foxglove.LaserScan", schemas::LASER_SCAN, scan_metadata)?;
    let arena = foxglove("/arena", "foxglove.SceneUpdate", schemas::SCENE_UPDATE, none())?;
    let path = foxglove("/robot/path", "foxglove.PosesInFrame", schemas::POSES_IN_FRAME, none())?;
    let log = foxglove("/log", "foxglove.Log", schemas::LOG, none())?;
    let mut channel = |topic: &str, schema: &str, schema_json: Value, metadata: BTreeMap<String, String>| {
        let data = serde_json::to_vec(&schema_json).expect("a JSON value serializes");
        sink.add_channel(topic, schema, &data, metadata)
    };
    Ok(Channels {
        tf,
        scan,
        arena,
        path,
        log,
        q: channel(
            "/q",
            "lfrl.Q",
            schemas::flat(&["q0", "q1", "q2", "q3", "q4", "action", "epsilon", "greedy"]),
            none(),
        )?,
        reward: channel(
            "/reward",
            "lfrl.Reward",
            schemas::flat(&["reward", "return", "distance", "heading", "step"]),
            none(),
        )?,
        episode: channel(
            "/episode",
            "lfrl.Episode",
            schemas::flat(&["episode", "return", "length", "goals", "outcome_code", "epsilon", "env_steps"]),
            none(),
        )?,
        train: match training {
            true => Some(channel(
                "/train",
                "lfrl.Train",
                schemas::flat(&[
                    "td_loss",
                    "q_values",
                    "td_error_abs",
                    "grad_norm",
                    "mean_abs_q",
                    "sps",
                    "epsilon",
                    "mean_return",
                    "env_steps",
                    "episodes",
                ]),
                none(),
            )?),
            false => None,
        },
        eval: match training {
            true => Some(channel(
                "/eval",
                "lfrl.Eval",
                schemas::flat(&[
                    "episodes",
                    "success_rate",
                    "collision_rate",
                    "timeout_rate",
                    "spl",
                    "mean_score",
                    "env_steps",
                ]),
                none(),
            )?),
            false => None,
        },
    })
}

/// A number as JSON: the shortest decimal that reads back to it, `null` if not finite.
struct Num<T>(T);

impl<T: Into<f64> + Copy + std::fmt::Display> std::fmt::Display for Num<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        if self.0.into().is_finite() { write!(f, "{}", self.0) } else { f.write_str("null") }
    }
}

/// A Foxglove `Time` (`sec`, `nsec`).
fn stamp(time_ns: u64) -> Value {
    json!({"sec": time_ns / 1_000_000_000, "nsec": time_ns % 1_000_000_000})
}

/// (x, y, z, w) of a rotation by `yaw` about +z.
fn yaw_quaternion(yaw: f64) -> (f64, f64, f64, f64) {
    (0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos())
}

/// A Foxglove `Pose` at (x, y, z) turned by `yaw` about +z.
fn pose_json(x: f64, y: f64, z: f64, yaw: f64) -> Value {
    let (qx, qy, qz, qw) = yaw_quaternion(yaw);
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}})
}

fn color([r, g, b, a]: [f64; 4]) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

/// A `SceneEntity` with no primitives yet, living until replaced (lifetime 0).
fn entity(stamp: &Value, id: &str, frame_id: &str) -> Value {
    json!({
        "timestamp": stamp, "frame_id": frame_id, "id": id, "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false, "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
        "lines": [], "triangles": [], "texts": [], "models": [],
    })
}

/// Writes an arena shape as a `SceneEntity` in the `world` frame, stamped `stamp` (a `Time` as
/// JSON), into `out`: circles as cylinders, boxes and segments as cubes, polygons as prisms'
/// outlines (line loops). Written as text: the moving obstacles' entities are rewritten every
/// recorded step.
fn write_shape_entity(out: &mut String, stamp: &str, id: std::fmt::Arguments, shape: &Shape, rgba: [f64; 4]) {
    let height = OBSTACLE_HEIGHT;
    let centre_z = height / 2.0;
    let [r, g, b, a] = rgba;
    let color = format!("{{\"r\":{r},\"g\":{g},\"b\":{b},\"a\":{a}}}");
    write!(
        out,
        "{{\"timestamp\":{stamp},\"frame_id\":\"world\",\"id\":\"{id}\",\"lifetime\":{{\"sec\":0,\"nsec\":0}},\
         \"frame_locked\":false,\"metadata\":[],\"arrows\":[],\"cubes\":["
    )
    .expect("writing to a String");
    let cube = match shape {
        Shape::Box { centre: [x, y], size: [sx, sy], angle } => {
            Some(([f64::from(*x), f64::from(*y)], f64::from(*angle), [f64::from(*sx), f64::from(*sy)]))
        }
        Shape::Segment { from: [x0, y0], to: [x1, y1], thickness } => {
            let (dx, dy) = (f64::from(x1 - x0), f64::from(y1 - y0));
            let centre = [f64::from(x0 + x1) / 2.0, f64::from(y0 + y1) / 2.0];
            Some((centre, dy.atan2(dx), [dx.hypot(dy), f64::from(*thickness)]))
        }
        _ => None,
    };
    if let Some(([x, y], yaw, [sx, sy])) = cube {
        out.push_str("{\"pose\":");
        write_pose(out, x, y, centre_z, yaw);
        write!(
            out,
            ",\"size\":{{\"x\":{},\"y\":{},\"z\":{height}}},\"color\":{color}}}",
            Num(sx as f32),
            Num(sy as f32)
        )
        .expect("writing to a String");
    }
    out.push_str("],\"spheres\":[],\"cylinders\":[");
    if let Shape::Circle { centre: [x, y], radius } = shape {
        let d = 2.0 * f64::from(*radius);
        out.push_str("{\"pose\":");
        write_pose(out, f64::from(*x), f64::from(*y), centre_z, 0.0);
        write!(
            out,
            ",\"size\":{{\"x\":{},\"y\":{},\"z\":{height}}},\"bottom_scale\":1,\"top_scale\":1,\"color\":{color}}}",
            Num(d as f32),
            Num(d as f32)
        )
        .expect("writing to a String");
    }
    out.push_str("],\"lines\":[");
    if let Shape::Polygon { points } = shape {
        out.push_str("{\"type\":0,\"pose\":");
        write_pose(out, 0.0, 0.0, 0.0, 0.0);
        out.push_str(",\"thickness\":0.02,\"scale_invariant\":false,\"points\":[");
        for (k, level) in [0.0, height].into_iter().enumerate() {
            for (i, &[x, y]) in points.iter().enumerate() {
                if k + i > 0 {
                    out.push(',');
                }
                write!(out, "{{\"x\":{},\"y\":{},\"z\":{level}}}", Num(x), Num(y)).expect("writing to a String");
            }
        }
        write!(out, "],\"color\":{color},\"colors\":[],\"indices\":[").expect("writing to a String");
        // Two closed rings: the bottom outline, then the top one.
        let n = points.len();
        for (k, offset) in [0, n].into_iter().enumerate() {
            for i in 0..=n {
                if k + i > 0 {
                    out.push(',');
                }
                write!(out, "{}", offset + i % n.max(1)).expect("writing to a String");
            }
        }
        out.push_str("]}");
    }
    out.push_str("],\"triangles\":[],\"texts\":[],\"models\":[]}");
}

/// Writes a Foxglove `Pose` at (x, y, z) turned by `yaw` about +z into `out`, its numbers at
/// f32 precision (the simulator's), printed shortest.
fn write_pose(out: &mut String, x: f64, y: f64, z: f64, yaw: f64) {
    let (_, _, qz, qw) = yaw_quaternion(yaw);
    write!(
        out,
        "{{\"position\":{{\"x\":{},\"y\":{},\"z\":{}}},\"orientation\":{{\"x\":0,\"y\":0,\"z\":{},\"w\":{}}}}}",
        Num(x as f32),
        Num(y as f32),
        Num(z as f32),
        Num(qz as f32),
        Num(qw as f32)
    )
    .expect("writing to a String");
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

/// The topics' JSON Schemas: Foxglove's own for its well-known schemas (as it publishes them,
/// `assets/foxglove-schemas`), and flat objects of numbers for the Plot panel's topics.
mod schemas {
    use serde_json::{Value, json};

    /// `foxglove.FrameTransforms`.
    pub static FRAME_TRANSFORMS: &[u8] = include_bytes!("../assets/foxglove-schemas/FrameTransforms.json");
    /// `foxglove.LaserScan`.
    pub static LASER_SCAN: &[u8] = include_bytes!("../assets/foxglove-schemas/LaserScan.json");
    /// `foxglove.SceneUpdate`.
    pub static SCENE_UPDATE: &[u8] = include_bytes!("../assets/foxglove-schemas/SceneUpdate.json");
    /// `foxglove.PosesInFrame`.
    pub static POSES_IN_FRAME: &[u8] = include_bytes!("../assets/foxglove-schemas/PosesInFrame.json");
    /// `foxglove.Log`.
    pub static LOG: &[u8] = include_bytes!("../assets/foxglove-schemas/Log.json");

    /// An object of the named numeric fields (the Plot panel's kind of message); `null` where a
    /// value is missing (the Q-values of a random or played action) or not finite.
    pub fn flat(fields: &[&str]) -> Value {
        let properties: serde_json::Map<String, Value> =
            fields.iter().map(|f| (f.to_string(), json!({"type": ["number", "null"]}))).collect();
        json!({"type": "object", "properties": properties})
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lfrl_sim::DT;

    #[test]
    fn a_step_of_the_clock_is_the_simulator_s_step() {
        assert_eq!(STEP_NS, (f64::from(DT) * 1e6).round() as u64 * 1000);
    }
}
