//! Checkpoints of a training run: its whole state between two steps, written as a safetensors
//! file and read back, so a run resumed from step N ends with the model, bit for bit, of the
//! run that never stopped (`lfrl train --checkpoint-every N`, `lfrl train --resume RUN_DIR`).
//!
//! The file is a safetensors file whose metadata says `format = lfrl-train-state` and holds
//! the run's request (arena as TOML, sim and DQN configs as JSON, seed, what it started from)
//! and its counters; its tensors hold every number the loop carries (README, "Checkpoints and
//! resume", lists them). Floats are stored as tensors, never as decimal text, so nothing is
//! rounded; the configs' text is checked to read back to the same values before it is written.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::Instant;

use lfrl_sim::{ArenaSpec, EnvState, N_ACTIONS, OBS_DIM, PreviousGoal, SimConfig};
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, SafeTensors, View};
use serde::{Deserialize, Serialize};

use crate::dqn::{Checkpoint, Clock, DqnConfig, LossMean, Run, Start, TrainObserver, TrainOutcome, TrainRequest};
use crate::model_file::ModelFile;
use crate::network::{MlpParams, OptimizerState};
use crate::{Error, Result};

/// The `format` metadata entry of a training state file.
pub const STATE_FORMAT: &str = crate::model_file::TRAIN_STATE_FORMAT;
/// The `format_version` this build writes and reads.
pub const STATE_FORMAT_VERSION: u32 = 1;
/// The largest training state file read: two replay buffers' worth of the 4 GiB limit (the
/// buffer and the `--keep-states` log beside it) and 1 GiB for the rest.
pub const MAX_STATE_FILE_BYTES: u64 = 2 * crate::dqn::MAX_REPLAY_BYTES + (1 << 30);

impl Checkpoint<'_> {
    /// Write the run's whole state to `path` (a temporary file renamed over it), with `extra`
    /// (the caller's own entries, such as where the model goes) beside it; returns the file's
    /// size in bytes. [`TrainState::load`] reads it back.
    pub fn save(&self, path: &Path, extra: &BTreeMap<String, String>) -> Result<u64> {
        let error = |reason: String| Error::State { path: path.display().to_string(), reason };
        let (metadata, tensors) = encode(self.request, self.run, extra).map_err(error)?;
        if path.file_name().is_none() {
            return Err(error("is not a file name".into()));
        }
        crate::model_file::write_atomic_with(path, |tmp| {
            safetensors::serialize_to_file(tensors, Some(metadata), tmp).map_err(std::io::Error::other)
        })
        .map_err(|error| Error::Io { action: "write training state", path: path.to_path_buf(), error })?;
        std::fs::metadata(path).map(|m| m.len()).map_err(|error| Error::Io {
            action: "read training state",
            path: path.to_path_buf(),
            error,
        })
    }
}

/// A training state read back from a file: the run's request, the caller's entries, and the
/// state [`resume`](crate::resume) continues from.
pub struct TrainState {
    pub(crate) request: TrainRequest,
    pub(crate) extra: BTreeMap<String, String>,
    pub(crate) saved: SavedRun,
}

impl std::fmt::Debug for TrainState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrainState")
            .field("arena", &self.request.arena.name)
            .field("seed", &self.request.seed)
            .field("steps_done", &self.saved.counters.steps_done)
            .finish_non_exhaustive()
    }
}

impl TrainState {
    /// Read and check a training state file written by [`Checkpoint::save`]. A model file, a
    /// truncated file or one of another version is refused, naming what it is.
    pub fn load(path: &Path) -> Result<TrainState> {
        let error = |reason: String| Error::State { path: path.display().to_string(), reason };
        let size = lfrl_sim::regular_file_size(path).map_err(|e| match e {
            lfrl_sim::ReadError::Io(error) => {
                Error::Io { action: "read training state", path: path.to_path_buf(), error }
            }
            refused => error(refused.to_string()),
        })?;
        if size > MAX_STATE_FILE_BYTES {
            return Err(error(format!(
                "the file has {size} bytes, more than the {MAX_STATE_FILE_BYTES} of the largest state"
            )));
        }
        let bytes = std::fs::read(path).map_err(|e| Error::Io {
            action: "read training state",
            path: path.to_path_buf(),
            error: e,
        })?;
        decode(&bytes).map_err(error)
    }

    /// The run's request, as it was given when the run started.
    pub fn request(&self) -> &TrainRequest {
        &self.request
    }

    /// The caller's entries given to [`Checkpoint::save`].
    pub fn extra(&self) -> &BTreeMap<String, String> {
        &self.extra
    }

    /// Environment steps taken before the state was saved.
    pub fn steps_done(&self) -> u64 {
        self.saved.counters.steps_done
    }

    /// Episodes finished before the state was saved.
    pub fn episodes(&self) -> u64 {
        self.saved.counters.episode
    }

    /// The return of every episode finished before the state was saved.
    pub fn returns(&self) -> &[f32] {
        &self.saved.returns
    }

    /// Wall seconds the run had trained before the state was saved.
    pub fn wall_s(&self) -> f64 {
        self.saved.loop_f64[2]
    }
}

/// Continue a run from a training state a [`Checkpoint`] saved: the outcome, and the model bit
/// for bit, are those the run would have had without stopping (the observer sees the episodes
/// and metrics from the checkpoint on; its wall times count the time before it too).
pub fn resume(state: TrainState, observer: &mut dyn TrainObserver) -> Result<TrainOutcome> {
    let TrainState { request, saved, .. } = state;
    request.dqn.validate()?;
    crate::dqn::check_extractor(request.start.extractor())?;
    crate::network::set_flush_to_zero();
    let clock = Clock { started: Instant::now(), before_s: saved.loop_f64[2] };
    observer.on_start();
    let mut run = Run::new(&request, clock)?;
    run.restore(&request, saved).map_err(|reason| Error::State { path: "(resumed)".into(), reason })?;
    run.go(&request, observer)
}

/// [`resume`] several runs at once, as [`train_parallel`](crate::train_parallel) trains them:
/// `observers[i]` watching `states[i]`'s run, on a pool of `threads` threads.
pub fn resume_parallel<O: TrainObserver + Send>(
    states: Vec<TrainState>,
    observers: &mut [O],
    threads: usize,
) -> Result<Vec<Result<TrainOutcome>>> {
    use rayon::prelude::*;
    assert_eq!(states.len(), observers.len(), "one observer per state");
    Ok(crate::dqn::thread_pool(threads)?.install(|| {
        states.into_par_iter().zip(observers.par_iter_mut()).map(|(state, observer)| resume(state, observer)).collect()
    }))
}

impl Run {
    /// Put back a saved run's state into this fresh run of the same request.
    fn restore(&mut self, request: &TrainRequest, saved: SavedRun) -> Result<(), String> {
        let c = &saved.counters;
        if c.steps_done > request.dqn.total_timesteps {
            return Err(format!(
                "it is at step {}, past the run's {} steps",
                c.steps_done, request.dqn.total_timesteps
            ));
        }
        self.rng = saved.rng()?;
        self.env.set_state(&saved.env).map_err(|e| e.to_string())?;
        self.q_network.set_params(&saved.online);
        if !self.q_network.set_optimizer_state(&saved.optimizer) {
            return Err(format!("the {:?} backend cannot take an optimizer state", request.dqn.backend));
        }
        self.target_params = saved.target;
        let replay = crate::replay::ReplayParts {
            next: c.replay_next,
            obs: &saved.replay_obs,
            next_obs: &saved.replay_next_obs,
            actions: &saved.replay_actions,
            rewards: &saved.replay_rewards,
            terminated: &saved.replay_terminated,
        };
        self.replay.refill(&replay)?;
        match (&mut self.state_log, &saved.state_log, c.state_log_next) {
            (Some(log), Some(obs), Some(next)) => log.refill(obs, next)?,
            (None, None, None) => {}
            _ => return Err("its state log does not match keep_states".into()),
        }
        if saved.obs.len() != self.obs.len() {
            return Err(format!("its observation has {} inputs, the network {}", saved.obs.len(), self.obs.len()));
        }
        self.obs.copy_from_slice(&saved.obs);
        let [epsilon, episodic_return] = saved.loop_f32;
        let [loss_sum, requirement_wall_s, _] = saved.loop_f64;
        self.epsilon = epsilon;
        let [q_sum, abs_td_error_sum] = saved.td_sums;
        self.losses = LossMean { sums: [loss_sum, q_sum, abs_td_error_sum], count: c.loss_count };
        let e = &mut self.episodes;
        e.streak = c.streak;
        e.requirement_step = c.requirement_step;
        e.requirement_wall_s = (!requirement_wall_s.is_nan()).then_some(requirement_wall_s);
        e.episode = c.episode;
        e.episodic_return = episodic_return;
        e.length = c.length;
        e.goals = c.goals;
        e.returns = saved.returns;
        self.steps_done = c.steps_done;
        Ok(())
    }
}

/// The integer counters of a run, the `counters` metadata entry (JSON).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Counters {
    pub steps_done: u64,
    pub episode: u64,
    pub length: u32,
    pub goals: u32,
    pub streak: u32,
    pub requirement_step: Option<u64>,
    pub loss_count: u64,
    pub adam_step: u64,
    pub replay_next: usize,
    pub state_log_next: Option<usize>,
    pub rng_stream: u64,
    /// u128, as text.
    pub rng_word_pos: String,
    pub env_steps: u32,
    pub env_rng_stream: u64,
    pub env_rng_word_pos: String,
    /// A list goal rule's previous index; `None`: a grid rule (its point is in `env.f64`).
    pub previous_goal_index: Option<usize>,
}

/// Everything of a run but its request, owned: what [`Run::restore`] puts back.
pub(crate) struct SavedRun {
    pub counters: Counters,
    pub rng_seed: [u8; 32],
    pub env: EnvState,
    pub online: MlpParams,
    pub optimizer: OptimizerState,
    pub target: MlpParams,
    pub replay_obs: Vec<f32>,
    pub replay_next_obs: Vec<f32>,
    pub replay_actions: Vec<u32>,
    pub replay_rewards: Vec<f32>,
    pub replay_terminated: Vec<f32>,
    pub state_log: Option<Vec<f32>>,
    pub returns: Vec<f32>,
    pub obs: Vec<f32>,
    /// epsilon, episodic_return.
    pub loop_f32: [f32; 2],
    /// loss_sum, requirement_wall_s (NaN: none), wall_s.
    pub loop_f64: [f64; 3],
    /// The sums of the batches' mean Q and mean |TD error| since the last metrics report.
    pub td_sums: [f64; 2],
}

impl SavedRun {
    /// The training RNG as it was.
    pub fn rng(&self) -> Result<ChaCha8Rng, String> {
        rng_of(self.rng_seed, self.counters.rng_stream, &self.counters.rng_word_pos)
    }
}

fn rng_of(seed: [u8; 32], stream: u64, word_pos: &str) -> Result<ChaCha8Rng, String> {
    use rand::SeedableRng;
    let word_pos: u128 = word_pos.parse().map_err(|_| format!("the RNG position {word_pos:?} is not a number"))?;
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(stream);
    rng.set_word_pos(word_pos);
    Ok(rng)
}

/// One tensor to write: its dtype, shape and little-endian bytes.
struct Tensor<'a> {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Cow<'a, [u8]>,
}

impl Tensor<'_> {
    fn f32(values: &[f32], shape: Vec<usize>) -> Tensor<'static> {
        Tensor { dtype: Dtype::F32, shape, data: Cow::Owned(values.iter().flat_map(|v| v.to_le_bytes()).collect()) }
    }
    fn f64(values: &[f64]) -> Tensor<'static> {
        let data = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        Tensor { dtype: Dtype::F64, shape: vec![values.len()], data: Cow::Owned(data) }
    }
    fn u32(values: &[u32]) -> Tensor<'static> {
        let data = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        Tensor { dtype: Dtype::U32, shape: vec![values.len()], data: Cow::Owned(data) }
    }
    fn u8(values: &[u8]) -> Tensor<'_> {
        Tensor { dtype: Dtype::U8, shape: vec![values.len()], data: Cow::Borrowed(values) }
    }
}

impl View for Tensor<'_> {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

type Encoded<'a> = (HashMap<String, String>, Vec<(String, Tensor<'a>)>);

/// The metadata and tensors of a run's state, or why it cannot be saved.
fn encode<'a>(
    request: &'a TrainRequest,
    run: &'a Run,
    extra: &BTreeMap<String, String>,
) -> Result<Encoded<'a>, String> {
    let optimizer = run.q_network.optimizer_state().ok_or_else(|| {
        format!(
            "the {:?} backend cannot give its optimizer state: checkpoints need the fast backend",
            request.dqn.backend
        )
    })?;
    let mut meta = HashMap::new();
    meta.insert("format".to_string(), STATE_FORMAT.to_string());
    meta.insert("format_version".to_string(), STATE_FORMAT_VERSION.to_string());
    meta.insert("arena".to_string(), checked_arena_toml(&request.arena)?);
    meta.insert("sim".to_string(), checked_json(&request.sim)?);
    meta.insert("dqn".to_string(), checked_json(&request.dqn)?);
    meta.insert("seed".to_string(), request.seed.to_string());
    meta.insert("extra".to_string(), serde_json::to_string(extra).map_err(|e| e.to_string())?);

    let mut tensors: Vec<(String, Tensor<'a>)> = Vec::new();
    let network = |prefix: &str, params: &MlpParams, tensors: &mut Vec<(String, Tensor<'a>)>| {
        for (spec, values) in params.named_tensors(prefix) {
            tensors.push((spec.name, Tensor::f32(values, spec.shape)));
        }
    };
    match &request.start {
        Start::Scratch => {
            meta.insert("start".into(), "scratch".into());
        }
        Start::Params { model, name } => {
            meta.insert("start".into(), "params".into());
            meta.insert("init_name".into(), name.clone());
            // The model as its file; its states do not take part in training.
            let plain = ModelFile { states: Vec::new(), ..(**model).clone() };
            let bytes = plain.to_bytes().map_err(|e| format!("cannot embed the initial model: {e}"))?;
            tensors.push((
                "init_model".into(),
                Tensor { dtype: Dtype::U8, shape: vec![bytes.len()], data: Cow::Owned(bytes) },
            ));
        }
        Start::Features { extractor, name } => {
            meta.insert("start".into(), "features".into());
            meta.insert("features_name".into(), name.clone());
            network("features.", extractor, &mut tensors);
        }
    }
    network("online.", run.q_network.params(), &mut tensors);
    network("target.", &run.target_params, &mut tensors);
    network("adam_m.", &optimizer.moment1, &mut tensors);
    network("adam_v.", &optimizer.moment2, &mut tensors);

    let n_in = request.n_inputs();
    let replay = run.replay.filled();
    let n = replay.actions.len();
    tensors.push(("replay.obs".into(), Tensor::f32(replay.obs, vec![n, n_in])));
    tensors.push(("replay.next_obs".into(), Tensor::f32(replay.next_obs, vec![n, n_in])));
    tensors.push(("replay.actions".into(), Tensor::u32(replay.actions)));
    tensors.push(("replay.rewards".into(), Tensor::f32(replay.rewards, vec![n])));
    tensors.push(("replay.terminated".into(), Tensor::f32(replay.terminated, vec![n])));
    let state_log_next = run.state_log.as_ref().map(|log| {
        let (obs, next) = log.filled();
        tensors.push(("state_log".into(), Tensor::f32(obs, vec![obs.len() / OBS_DIM, OBS_DIM])));
        next
    });
    let episodes = &run.episodes;
    tensors.push(("returns".into(), Tensor::f32(&episodes.returns, vec![episodes.returns.len()])));
    tensors.push(("obs".into(), Tensor::f32(&run.obs, vec![run.obs.len()])));
    tensors.push(("loop.f32".into(), Tensor::f32(&[run.epsilon, episodes.episodic_return], vec![2])));
    let requirement_wall_s = episodes.requirement_wall_s.unwrap_or(f64::NAN);
    let [loss_sum, q_sum, abs_td_error_sum] = run.losses.sums;
    tensors.push(("loop.f64".into(), Tensor::f64(&[loss_sum, requirement_wall_s, run.clock.elapsed_s()])));
    tensors.push(("loop.td_sums".into(), Tensor::f64(&[q_sum, abs_td_error_sum])));

    let env = run.env.state();
    let (previous_point, previous_goal_index) = match env.previous_goal {
        PreviousGoal::Point(point) => (point, None),
        PreviousGoal::Index(index) => ([f64::NAN; 2], Some(index)),
    };
    let [x, y, yaw] = env.robot;
    tensors.push((
        "env.f64".into(),
        Tensor::f64(&[
            x,
            y,
            yaw,
            env.goal_distance,
            env.heading,
            env.distance,
            env.min_range,
            previous_point[0],
            previous_point[1],
        ]),
    ));
    let mut env_f32 = vec![env.goal[0], env.goal[1], env.min_reading];
    env_f32.extend_from_slice(&env.observation);
    tensors.push(("env.f32".into(), Tensor::f32(&env_f32, vec![env_f32.len()])));
    tensors.push(("env.rng_seed".into(), Tensor::u8(&env.rng_seed).into_owned()));
    let rng_seed = run.rng.get_seed();
    tensors.push(("rng_seed".into(), Tensor::u8(&rng_seed).into_owned()));

    let counters = Counters {
        steps_done: run.steps_done,
        episode: episodes.episode,
        length: episodes.length,
        goals: episodes.goals,
        streak: episodes.streak,
        requirement_step: episodes.requirement_step,
        loss_count: run.losses.count,
        adam_step: optimizer.step,
        replay_next: replay.next,
        state_log_next,
        rng_stream: run.rng.get_stream(),
        rng_word_pos: run.rng.get_word_pos().to_string(),
        env_steps: env.steps,
        env_rng_stream: env.rng_stream,
        env_rng_word_pos: env.rng_word_pos.to_string(),
        previous_goal_index,
    };
    meta.insert("counters".into(), serde_json::to_string(&counters).map_err(|e| e.to_string())?);
    Ok((meta, tensors))
}

impl Tensor<'_> {
    fn into_owned(self) -> Tensor<'static> {
        Tensor { dtype: self.dtype, shape: self.shape, data: Cow::Owned(self.data.into_owned()) }
    }
}

/// The arena as TOML, checked to read back to the same arena (so no value is rounded).
fn checked_arena_toml(arena: &ArenaSpec) -> Result<String, String> {
    let text = arena.to_toml_string();
    match ArenaSpec::from_toml_str(&text) {
        Ok(back) if back == *arena => Ok(text),
        Ok(_) => Err(format!("arena `{}` does not read back from its TOML text unchanged", arena.name)),
        Err(e) => Err(format!("arena `{}` does not read back from its TOML text: {e}", arena.name)),
    }
}

/// `value` as JSON, checked to read back to the same value.
fn checked_json<T: Serialize + serde::de::DeserializeOwned + PartialEq>(value: &T) -> Result<String, String> {
    let text = serde_json::to_string(value).map_err(|e| e.to_string())?;
    match serde_json::from_str::<T>(&text) {
        Ok(back) if back == *value => Ok(text),
        _ => Err(format!("a config does not read back from its JSON text unchanged: {text}")),
    }
}

/// The request and state of a training state file's bytes, or why they are not one.
fn decode(bytes: &[u8]) -> Result<TrainState, String> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| format!("not a valid safetensors file: {e}"))?;
    let meta = header.metadata().clone().unwrap_or_default();
    match meta.get("format").map(String::as_str) {
        Some(STATE_FORMAT) => {}
        Some(crate::model_file::FORMAT) => {
            return Err(
                "this is a model file, not a training state (a run folder's checkpoints/<run>.state is one)".into()
            );
        }
        Some(other) => return Err(format!("format is {other:?}, not {STATE_FORMAT:?}")),
        None => return Err(format!("no `format` metadata: not a training state ({STATE_FORMAT})")),
    }
    let version = meta.get("format_version").map(String::as_str).unwrap_or("(none)");
    if version != STATE_FORMAT_VERSION.to_string() {
        return Err(format!(
            "format_version is {version}; this build reads version {STATE_FORMAT_VERSION} (resume with the lfrl that wrote it)"
        ));
    }
    let file = SafeTensors::deserialize(bytes).map_err(|e| format!("not a valid safetensors file: {e}"))?;
    let entry = |key: &str| meta.get(key).ok_or_else(|| format!("missing metadata entry `{key}`"));
    let arena = ArenaSpec::from_toml_str(entry("arena")?).map_err(|e| format!("its arena: {e}"))?;
    let sim: SimConfig = serde_json::from_str(entry("sim")?).map_err(|e| format!("its sim config: {e}"))?;
    let dqn: DqnConfig = serde_json::from_str(entry("dqn")?).map_err(|e| format!("its DQN config: {e}"))?;
    let seed: u64 = entry("seed")?.parse().map_err(|_| "its seed is not a number".to_string())?;
    let extra: BTreeMap<String, String> =
        serde_json::from_str(entry("extra")?).map_err(|e| format!("its `extra` entry: {e}"))?;
    let counters: Counters = serde_json::from_str(entry("counters")?).map_err(|e| format!("its counters: {e}"))?;

    let reader = Reader { file: &file };
    let start = match entry("start")?.as_str() {
        "scratch" => Start::Scratch,
        "params" => {
            let bytes = reader.bytes("init_model", None)?;
            let model = ModelFile::from_bytes(&bytes).map_err(|e| format!("its initial model: {e}"))?;
            Start::Params { model: Box::new(model), name: entry("init_name")?.clone() }
        }
        "features" => {
            let sizes = crate::network::layer_sizes(OBS_DIM, &reader.hidden_of("features.")?, N_ACTIONS);
            let extractor = reader.network("features.", sizes)?;
            Start::Features { extractor, name: entry("features_name")?.clone() }
        }
        other => return Err(format!("unknown start {other:?}")),
    };
    let request = TrainRequest { arena, sim, dqn, seed, start };
    request.dqn.validate().map_err(|e| format!("its DQN config: {e}"))?;
    request.sim.validate().map_err(|e| format!("its sim config: {e}"))?;

    let n_in = request.n_inputs();
    let sizes = crate::network::layer_sizes(n_in, &request.dqn.hidden, N_ACTIONS);
    let online = reader.network("online.", sizes.clone())?;
    let target = reader.network("target.", sizes.clone())?;
    let moment1 = reader.network("adam_m.", sizes.clone())?;
    let moment2 = reader.network("adam_v.", sizes)?;
    let replay_actions = reader.u32("replay.actions")?;
    let n = replay_actions.len();
    let replay_obs = reader.f32("replay.obs", Some(&[n, n_in]))?;
    let replay_next_obs = reader.f32("replay.next_obs", Some(&[n, n_in]))?;
    let replay_rewards = reader.f32("replay.rewards", Some(&[n]))?;
    let replay_terminated = reader.f32("replay.terminated", Some(&[n]))?;
    let state_log = match counters.state_log_next {
        Some(_) => Some(reader.f32("state_log", None)?),
        None => None,
    };
    let returns = reader.f32("returns", Some(&[counters.episode as usize]))?;
    let obs = reader.f32("obs", Some(&[n_in]))?;
    let loop_f32: [f32; 2] = reader.f32("loop.f32", Some(&[2]))?.try_into().expect("shape checked");
    let loop_f64: [f64; 3] = reader.f64("loop.f64", 3)?.try_into().expect("shape checked");
    let td_sums: [f64; 2] = reader.f64("loop.td_sums", 2)?.try_into().expect("shape checked");
    let env_f64 = reader.f64("env.f64", 9)?;
    let env_f32 = reader.f32("env.f32", Some(&[3 + OBS_DIM]))?;
    let env_rng_seed: [u8; 32] = reader.bytes("env.rng_seed", Some(32))?.try_into().expect("shape checked");
    let rng_seed: [u8; 32] = reader.bytes("rng_seed", Some(32))?.try_into().expect("shape checked");
    let env = EnvState {
        rng_seed: env_rng_seed,
        rng_stream: counters.env_rng_stream,
        rng_word_pos: counters
            .env_rng_word_pos
            .parse()
            .map_err(|_| format!("the environment's RNG position {:?} is not a number", counters.env_rng_word_pos))?,
        previous_goal: match counters.previous_goal_index {
            Some(index) => PreviousGoal::Index(index),
            None => PreviousGoal::Point([env_f64[7], env_f64[8]]),
        },
        robot: [env_f64[0], env_f64[1], env_f64[2]],
        steps: counters.env_steps,
        goal: [env_f32[0], env_f32[1]],
        goal_distance: env_f64[3],
        heading: env_f64[4],
        distance: env_f64[5],
        min_range: env_f64[6],
        min_reading: env_f32[2],
        observation: env_f32[3..].try_into().expect("shape checked"),
    };
    let optimizer = OptimizerState { step: counters.adam_step, moment1, moment2 };
    let saved = SavedRun {
        counters,
        rng_seed,
        env,
        online,
        optimizer,
        target,
        replay_obs,
        replay_next_obs,
        replay_actions,
        replay_rewards,
        replay_terminated,
        state_log,
        returns,
        obs,
        loop_f32,
        loop_f64,
        td_sums,
    };
    // The RNG positions parse.
    saved.rng()?;
    Ok(TrainState { request, extra, saved })
}

/// Reads named tensors of a state file, checking dtype and shape.
struct Reader<'a> {
    file: &'a SafeTensors<'a>,
}

impl Reader<'_> {
    fn view(&self, name: &str, dtype: Dtype) -> Result<safetensors::tensor::TensorView<'_>, String> {
        let view = self.file.tensor(name).map_err(|_| format!("missing tensor {name}"))?;
        if view.dtype() != dtype {
            return Err(format!("{name} has dtype {}, expected {dtype}", view.dtype()));
        }
        Ok(view)
    }

    fn f32(&self, name: &str, shape: Option<&[usize]>) -> Result<Vec<f32>, String> {
        let view = self.view(name, Dtype::F32)?;
        if let Some(shape) = shape
            && view.shape() != shape
        {
            return Err(format!("{name} has shape {:?}, expected {shape:?}", view.shape()));
        }
        Ok(view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
    }

    fn f64(&self, name: &str, len: usize) -> Result<Vec<f64>, String> {
        let view = self.view(name, Dtype::F64)?;
        if view.shape() != [len] {
            return Err(format!("{name} has shape {:?}, expected [{len}]", view.shape()));
        }
        Ok(view.data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes"))).collect())
    }

    fn u32(&self, name: &str) -> Result<Vec<u32>, String> {
        let view = self.view(name, Dtype::U32)?;
        if view.shape().len() != 1 {
            return Err(format!("{name} has shape {:?}, expected one dimension", view.shape()));
        }
        Ok(view.data().chunks_exact(4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
    }

    fn bytes(&self, name: &str, len: Option<usize>) -> Result<Vec<u8>, String> {
        let view = self.view(name, Dtype::U8)?;
        if view.shape().len() != 1 || len.is_some_and(|len| view.shape() != [len]) {
            return Err(format!(
                "{name} has shape {:?}, expected [{}]",
                view.shape(),
                len.map_or("n".into(), |l| l.to_string())
            ));
        }
        Ok(view.data().to_vec())
    }

    /// The hidden sizes of the network whose tensors start with `prefix`, from its weights' shapes.
    fn hidden_of(&self, prefix: &str) -> Result<Vec<usize>, String> {
        let mut hidden = Vec::new();
        for l in 0.. {
            let Ok(view) = self.file.tensor(&format!("{prefix}layers.{}.weight", 2 * l)) else { break };
            hidden.push(*view.shape().first().ok_or_else(|| format!("{prefix}layers.{}.weight has no shape", 2 * l))?);
        }
        hidden.pop().ok_or_else(|| format!("missing tensor {prefix}layers.0.weight"))?;
        Ok(hidden)
    }

    fn network(&self, prefix: &str, sizes: Vec<usize>) -> Result<MlpParams, String> {
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for [weight, bias] in MlpParams::tensor_specs(&sizes, prefix) {
            weights.push(self.f32(&weight.name, Some(&weight.shape))?);
            biases.push(self.f32(&bias.name, Some(&bias.shape))?);
        }
        MlpParams::new(sizes, weights, biases).map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::{EpsilonSchedule, NoObserver, TrainObserver, TrainOutcome, resume, train};

    /// Saves the state after `at` steps and trains on, or (`stop`) stops the run there.
    struct SaveAt {
        at: u64,
        stop: bool,
        path: PathBuf,
        /// Calls of stop_requested: one before every step.
        asked: u64,
        saved: Option<u64>,
    }

    impl SaveAt {
        fn new(at: u64, stop: bool, path: PathBuf) -> SaveAt {
            SaveAt { at, stop, path, asked: 0, saved: None }
        }
    }

    impl TrainObserver for SaveAt {
        fn stop_requested(&mut self) -> bool {
            self.asked += 1;
            self.stop && self.asked == self.at + 1
        }
        fn checkpoint_due(&mut self, steps_done: u64) -> bool {
            !self.stop && steps_done == self.at
        }
        fn on_checkpoint(&mut self, checkpoint: &Checkpoint<'_>) {
            let extra = BTreeMap::from([("out".to_string(), "x.st".to_string())]);
            checkpoint.save(&self.path, &extra).unwrap();
            self.saved = Some(checkpoint.steps_done());
        }
    }

    fn request(arena: &str, start: Start, keep_states: usize, epsilon: Option<EpsilonSchedule>) -> TrainRequest {
        let dqn = DqnConfig {
            total_timesteps: 4_000,
            learning_starts: 400,
            target_network_frequency: 300,
            metrics_interval: 1_000,
            buffer_size: 2_500,
            keep_states,
            epsilon: epsilon.unwrap_or(DqnConfig::default().epsilon),
            ..DqnConfig::default()
        };
        let sim = SimConfig { laser_noise_std: 0.01, ..SimConfig::default() };
        TrainRequest { start, ..TrainRequest::new(ArenaSpec::builtin(arena).unwrap(), sim, dqn, 11) }
    }

    fn assert_same(a: &TrainOutcome, b: &TrainOutcome, what: &str) {
        assert_eq!(a.model.to_bytes().unwrap(), b.model.to_bytes().unwrap(), "{what}: the model file");
        assert_eq!(
            (a.episodes, a.env_steps, a.requirement_step),
            (b.episodes, b.env_steps, b.requirement_step),
            "{what}"
        );
        assert_eq!(a.returns, b.returns, "{what}: the returns");
    }

    /// The test: resumed from step N, a run ends with the model, bit for bit, of the run
    /// that never stopped; across the replay buffer wrapping, the target syncs, a feature
    /// extractor, a parameter-transfer start, kept states and both epsilon schedules.
    #[test]
    fn a_resumed_run_ends_with_the_model_of_the_run_that_never_stopped() {
        let dir = tempfile::tempdir().unwrap();
        let base = train(&request("env2", Start::Scratch, 0, None), &mut NoObserver).unwrap();
        let per_episode = Some(EpsilonSchedule::PerEpisode { start_e: 1.0, decay: 0.97, end_e: 0.05 });
        let cases = [
            ("env3 from scratch", request("env3", Start::Scratch, 200, None), 2_777, false),
            (
                "env4 on an extractor",
                request("env4", Start::Features { extractor: base.model.params.clone(), name: "b.st".into() }, 0, None),
                3_001,
                true,
            ),
            (
                "test3 from a model",
                request(
                    "test3",
                    Start::Params { model: Box::new(base.model.clone()), name: "b.st".into() },
                    0,
                    per_episode,
                ),
                2_900,
                false,
            ),
        ];
        for (what, request, at, stop) in cases {
            let straight = train(&request, &mut NoObserver).unwrap();
            let path = dir.path().join("run.state");
            let mut saver = SaveAt::new(at, stop, path.clone());
            let first = train(&request, &mut saver).unwrap();
            assert_eq!(saver.saved, Some(at), "{what}");
            assert_eq!(first.stopped, stop, "{what}");
            if stop {
                assert_eq!(first.env_steps, at, "{what}");
            } else {
                assert_same(&first, &straight, &format!("{what}, with a checkpoint taken"));
            }
            let state = TrainState::load(&path).unwrap();
            assert_eq!(state.steps_done(), at, "{what}");
            assert_eq!(state.extra()["out"], "x.st");
            assert_eq!(state.request().dqn, request.dqn);
            assert_eq!(state.request().start.init_name(), request.start.init_name());
            assert_eq!(state.request().start.extractor_name(), request.start.extractor_name());
            let resumed = resume(state, &mut NoObserver).unwrap();
            assert!(!resumed.stopped);
            assert_same(&resumed, &straight, &format!("{what}, resumed from step {at}"));
        }
    }

    /// The metrics reports after a resume are those of the run that never stopped (but for the
    /// steps per second): the state keeps the sums of the interval the stop cut in two.
    #[test]
    fn a_resumed_run_reports_the_metrics_of_the_run_that_never_stopped() {
        #[derive(Default)]
        struct Reports(Vec<crate::MetricsReport>);
        impl TrainObserver for Reports {
            fn on_metrics(&mut self, report: &crate::MetricsReport) {
                self.0.push(report.clone());
            }
        }
        let numbers = |r: &crate::MetricsReport| {
            let floats = [r.td_loss, r.q_values, r.td_error_abs, r.grad_norm, r.mean_abs_q, r.epsilon, r.mean_return];
            (r.global_step, r.episodes, floats.map(f32::to_bits))
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.state");
        let request = request("env2", Start::Scratch, 0, None);
        let mut straight = Reports::default();
        train(&request, &mut straight).unwrap();
        train(&request, &mut SaveAt::new(2_500, true, path.clone())).unwrap();
        let mut resumed = Reports::default();
        resume(TrainState::load(&path).unwrap(), &mut resumed).unwrap();
        let after: Vec<_> = straight.0.iter().filter(|r| r.global_step > 2_500).map(numbers).collect();
        assert_eq!(after.len(), 2);
        assert!(after.iter().all(|(_, _, floats)| floats.iter().all(|&x| f32::from_bits(x).is_finite())));
        assert_eq!(resumed.0.iter().map(numbers).collect::<Vec<_>>(), after);
    }

    #[test]
    fn files_that_are_not_a_training_state_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.state");
        let request = request("env1", Start::Scratch, 0, None);
        train(&request, &mut SaveAt::new(1_500, true, path.clone())).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let load = |bytes: &[u8]| {
            let file = dir.path().join("other.state");
            std::fs::write(&file, bytes).unwrap();
            TrainState::load(&file).unwrap_err().to_string()
        };
        let truncated = load(&bytes[..bytes.len() - 100]);
        assert!(truncated.contains("other.state: not a valid safetensors file"), "{truncated}");
        let model = train(&request, &mut NoObserver).unwrap().model.to_bytes().unwrap();
        let err = load(&model);
        assert!(
            err.ends_with("this is a model file, not a training state (a run folder's checkpoints/<run>.state is one)"),
            "{err}"
        );
        let err = load(b"[dqn]\ngamma = 0.9\n");
        assert!(err.contains("not a valid safetensors file"), "{err}");
        let key = b"\"format_version\":\"1\"";
        let at = bytes.windows(key.len()).position(|w| w == key).expect("the version entry");
        let mut newer = bytes.clone();
        newer[at + key.len() - 2] = b'9';
        let err = load(&newer);
        assert!(err.contains("format_version is 9; this build reads version 1"), "{err}");
        let missing = TrainState::load(&dir.path().join("none.state")).unwrap_err().to_string();
        assert!(missing.starts_with("cannot read training state"), "{missing}");
    }
}
