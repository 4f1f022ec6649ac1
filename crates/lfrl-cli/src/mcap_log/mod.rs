//! `--mcap FILE`: episodes recorded as an MCAP file that Foxglove opens; the same messages feed
//! the live view ([`crate::live`]).
//!
//! A [`Recorder`] (`recorder.rs`) turns episodes into messages, serde structs of Foxglove's
//! well-known schemas (`foxglove.FrameTransforms`, `foxglove.LaserScan`, `foxglove.SceneUpdate`,
//! `foxglove.PosesInFrame`, `foxglove.Log`; schema encoding `jsonschema`) and of flat JSON topics
//! for the Plot panel (`/q`, `/reward`, `/episode`; a training file adds `/train` and `/eval`)
//! (`messages.rs`, JSON-encoded; the topics and schemas in `channels.rs`), and writes them to a
//! [`Sink`]. In a file ([`McapFile`](file::McapFile), `file.rs`, written with the `mcap` crate) time is
//! simulated: [`EPOCH_NS`] plus 0.2 s a step, the recorded episodes laid end to end (a training
//! file's unrecorded ones take no time; `env_steps` says where in training a message is), so the
//! same seed gives the same file; every message's log time, publish time and in-message timestamp
//! are equal. Every state writes all that draws it (the walls on `/arena/static`, the rest of the
//! scene on `/arena`), so a viewer that seeks finds it in the newest message of each topic; every
//! schema gives each field one type, as the Foxglove-family viewers read JSON Schema. The file is
//! built in memory and written to a temporary name, then renamed
//! ([`crate::output::write_atomic`]).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use lfrl_sim::{ArenaSpec, Env, Step};

pub use self::file::McapLog;
pub use self::recorder::Recorder;

mod channels;
mod file;
mod messages;
mod recorder;

/// The simulated clock's zero: 2001-09-09T01:46:40Z (10^9 s), fixed so files repeat.
pub const EPOCH_NS: u64 = 1_000_000_000 * 1_000_000_000;
/// One simulator step, ns: the simulator step `DT` (0.2 s) exactly, where the f32 is 0.200000003 s.
pub const STEP_NS: u64 = 200_000_000;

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
    fn stop_requested(&mut self) -> bool {
        crate::interrupt::requested()
    }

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

/// A topic whose messages are JSON under the JSON Schema `schema` named `schema_name`.
pub struct Channel<'a> {
    /// `/tf`, `/scan`, ..
    pub topic: &'a str,
    /// `foxglove.LaserScan`, `lfrl.Q`, ..
    pub schema_name: &'a str,
    /// The JSON Schema.
    pub schema: &'a [u8],
    /// The channel's metadata (`/scan`'s range limits).
    pub metadata: BTreeMap<String, String>,
}

/// Where a [`Recorder`]'s messages go: an MCAP file ([`file::McapFile`]) or the live view
/// ([`crate::live::LiveSink`]).
pub trait Sink {
    /// Adds `channel`; returns the id [`Sink::write`] takes.
    fn add_channel(&mut self, channel: &Channel) -> Result<u16>;
    /// A message on `channel` at `log_time` (ns since the Unix epoch).
    fn write(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<()>;
}

/// Refuses `--mcap FILE` before any work: an existing file (unless `force`), a folder, or a
/// place that cannot be written ([`crate::output::check_writable_in`]; `made`: the folders the
/// command makes, such as its run folder).
pub fn check_target(path: &Path, force: bool, made: &[&Path]) -> Result<()> {
    crate::output::check_replaceable("--mcap", path, force, made)
}

impl RunInfo<'_> {
    /// The laser range cap from the simulator settings (3.5 m unless they say otherwise).
    pub(crate) fn sim_toml_range(&self) -> f32 {
        toml::from_str::<lfrl_sim::SimConfig>(&self.sim_toml).map_or(3.5, |sim| sim.laser_range)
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
