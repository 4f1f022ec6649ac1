//! The entries of a training state file (format version 2), each part of the run saved under a
//! name of its own by its [`Persist`] implementation:
//!
//! | part | entries (tensors; `meta:` metadata text) |
//! |---|---|
//! | request | `meta:` `arena` (TOML), `sim`, `dqn` (JSON), `seed`, `start` (`scratch`, `params`, `features`), `init_name` + tensor `init_model` (the model file's bytes), or `features_name` + `features_hidden` + `features.layers.*` |
//! | caller | `meta:` `extra` (JSON) |
//! | RNG | `rng.seed` (u8 32); `meta:` `rng.stream`, `rng.word_pos` |
//! | networks | `online.layers.*`, `target.layers.*` ([`MlpParams`]'s own names) |
//! | optimizer | `optimizer.moment1.layers.*`, `optimizer.moment2.layers.*`; with `[dqn] dueling`, the value head's `optimizer.value_moment1`, `optimizer.value_moment2` `[last hidden + 1]`; `meta:` `optimizer.step` |
//! | replay buffer | `replay.obs` `[n, inputs]`, `replay.next_obs`, `replay.actions` (u32), `replay.rewards`, `replay.terminated`; `meta:` `replay.next`; with `[dqn.prioritized]`, `replay.priorities` `[n]` and `replay.max_priority` |
//! | state log | `state_log.obs` `[n, 28 x history]`; `meta:` `state_log.next` (with `keep_states` only) |
//! | episodes | `episodes.returns`, `episodes.episodic_return`, `episodes.requirement_wall_s` (if met); `meta:` `episodes.episode`, `.length`, `.goals`, `.streak`, `.requirement_step` (if met) |
//! | TD means | `losses.loss_sum`, `losses.q_sum`, `losses.abs_td_error_sum` (f64); `meta:` `losses.count` |
//! | environment | `env.robot` (f64 x, y, yaw), `env.goal`, `env.goal_distance`, `env.heading`, `env.distance`, `env.min_range`, `env.min_reading`, `env.observation`, `env.previous_goal_point` (grid rules), `env.rng.*`; `meta:` `env.steps`, `env.previous_goal_index` (list rules) |
//! | recurrent layer | with `[dqn.recurrent]`: `recurrent.online.*`, `recurrent.target.*`, `recurrent.moment1.*`, `recurrent.moment2.*` (`weight_ih`, `weight_hh`, `bias_ih`, `bias_hh`), `recurrent.state` `[units]` (the acting state); `meta:` `recurrent.step` |
//! | loop | `obs` (the network input), `epsilon`, `wall_s`; `meta:` `steps_done` |

use lfrl_sim::{ArenaSpec, EnvState, N_ACTIONS, OBS_DIM, PreviousGoal, SimConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::{STATE_FORMAT, STATE_FORMAT_VERSION, TrainState};
use crate::DqnConfig;
use crate::dqn::{EpisodeTracker, Run, Start, TrainRequest, replay_capacity};
use crate::model_file::ModelFile;
use crate::network::{GruOptimizer, GruParams, MlpParams, OptimizerState, hidden_string, layer_sizes, parse_hidden};
use crate::replay::priority::PrioritizedConfig;
use crate::replay::{ReplayBuffer, ReplayParts, StateLog};
use crate::td::LossMean;
use crate::tensors::{Persist, TensorError, TensorReader, TensorWriter};

/// Everything of a run but its request, owned: what [`Run::restore`] puts back.
pub(crate) struct SavedRun {
    pub steps_done: u64,
    pub rng: ChaCha8Rng,
    pub env: EnvState,
    pub online: MlpParams,
    pub optimizer: OptimizerState,
    pub target: MlpParams,
    pub replay: ReplayBuffer,
    pub state_log: Option<StateLog>,
    pub episodes: EpisodeTracker,
    pub losses: LossMean,
    /// The network input of the current observation.
    pub obs: Vec<f32>,
    /// The raw observations of that input, newest first, with `[dqn] history` > 1.
    pub history: Option<Vec<f32>>,
    pub epsilon: f32,
    /// Wall seconds trained before the state was saved.
    pub wall_s: f64,
    /// The recurrent layer, with `[dqn.recurrent]`.
    pub recurrence: Option<SavedRecurrence>,
}

/// A recurrent run's layer: the online and target GRUs, the optimizer's moments and the state
/// the robot acts from.
pub(crate) struct SavedRecurrence {
    pub online: GruParams,
    pub target: GruParams,
    pub optimizer: GruOptimizer,
    pub state: Vec<f32>,
}

/// The entries of a run's state, or why it cannot be saved.
/// The parts of a run that are copies (the network's optimizer state, the environment's state)
/// are `parts`.
pub(super) fn encode<'a>(
    request: &'a TrainRequest,
    run: &'a Run,
    parts: &'a (OptimizerState, EnvState),
    extra: String,
) -> Result<TensorWriter<'a>, String> {
    let (optimizer, env) = parts;
    let mut out = TensorWriter::new();
    out.meta("format", STATE_FORMAT);
    out.meta("format_version", STATE_FORMAT_VERSION.to_string());
    out.meta("arena", checked_arena_toml(&request.arena)?);
    out.meta("sim", checked_json(&request.sim)?);
    out.meta("dqn", checked_json(&request.dqn)?);
    out.meta("seed", request.seed.to_string());
    out.meta("extra", extra);
    match &request.start {
        Start::Scratch => out.meta("start", "scratch"),
        Start::Params { model, name } => {
            out.meta("start", "params");
            out.meta("init_name", name.clone());
            // The model as its file; its states do not take part in training.
            let plain = ModelFile { states: Vec::new(), state_labels: Vec::new(), ..(**model).clone() };
            let bytes = plain.to_bytes().map_err(|e| format!("cannot embed the initial model: {e}"))?;
            out.bytes("init_model", bytes);
        }
        Start::Features { extractor, name } => {
            out.meta("start", "features");
            out.meta("features_name", name.clone());
            out.meta("features_hidden", hidden_string(extractor.hidden()));
            extractor.save("features.", &mut out);
        }
    }
    run.rng.save("rng.", &mut out);
    run.q_network.params().save("online.", &mut out);
    run.target_params.save("target.", &mut out);
    optimizer.save("optimizer.", &mut out);
    run.replay.save("replay.", &mut out);
    if let Some(log) = &run.state_log {
        log.save("state_log.", &mut out);
    }
    run.episodes.save("episodes.", &mut out);
    run.losses.save("losses.", &mut out);
    env.save("env.", &mut out);
    if let (Some((gru, state)), Some(sequence)) = (&run.inputs.recurrence, &run.sequence) {
        gru.save("recurrent.online.", &mut out);
        sequence.target.save("recurrent.target.", &mut out);
        sequence.optimizer.moment1.save("recurrent.moment1.", &mut out);
        sequence.optimizer.moment2.save("recurrent.moment2.", &mut out);
        out.meta("recurrent.step", sequence.optimizer.step.to_string());
        out.f32_vec("recurrent.state", state.state());
    }
    out.f32_vec("obs", &run.obs[..]);
    if run.inputs.history.len() > 1 {
        out.f32_vec("history", run.inputs.history.row());
    }
    out.f32_scalar("epsilon", run.epsilon);
    out.f64_scalar("wall_s", run.clock.elapsed_s());
    out.meta("steps_done", run.steps_done.to_string());
    Ok(out)
}

/// The metadata entry of the data section's SHA-256 ([`TensorWriter::data_sha256`]).
pub(super) const CHECKSUM: &str = "data_sha256";

/// Refuse a state whose data section is not what was written (a flipped byte, a partial copy):
/// its SHA-256 must be the `data_sha256` entry. A file of another format or version passes
/// here and is named for what it is by [`decode`].
pub(super) fn verify_checksum(file: &TensorReader<'_>, bytes: &[u8]) -> Result<(), String> {
    use sha2::Digest;
    if file.get("format") != Some(STATE_FORMAT) || file.get("format_version") != Some(&STATE_FORMAT_VERSION.to_string())
    {
        return Ok(());
    }
    let want = file.entry(CHECKSUM)?;
    let header_len = bytes.get(..8).map_or(0, |b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize);
    let data = bytes.get(8 + header_len..).unwrap_or_default();
    let found = crate::tensors::hex(&sha2::Sha256::digest(data));
    if found != want {
        return Err(format!(
            "its data does not match its checksum (SHA-256 {found}, the state says {want}): the file was damaged after it was written"
        ));
    }
    Ok(())
}

/// The request and state of a training state file, or why it is not one.
pub(super) fn decode(file: &TensorReader<'_>) -> Result<TrainState, String> {
    match file.get("format") {
        Some(STATE_FORMAT) => {}
        Some(crate::model_file::FORMAT) => {
            return Err(
                "this is a model file, not a training state (a run folder's checkpoints/<run>.state is one)".into()
            );
        }
        Some(other) => return Err(format!("format is {other:?}, not {STATE_FORMAT:?}")),
        None => return Err(format!("no `format` metadata: not a training state ({STATE_FORMAT})")),
    }
    match file.get("format_version").unwrap_or("(none)") {
        version if version == STATE_FORMAT_VERSION.to_string() => {}
        "1" => {
            return Err(format!(
                "format_version is 1, whose numbers are packed by position; this build reads version \
                 {STATE_FORMAT_VERSION}: rerun the training (or resume with the lfrl that wrote it)"
            ));
        }
        "2" => {
            return Err(format!(
                "format_version is 2, which carries no checksum; this build reads version \
                 {STATE_FORMAT_VERSION}: rerun the training (or resume with the lfrl that wrote it)"
            ));
        }
        version => {
            return Err(format!(
                "format_version is {version}; this build reads version {STATE_FORMAT_VERSION} (resume with the lfrl that wrote it)"
            ));
        }
    }
    let request = decode_request(file)?;
    let extra = file.entry("extra")?.to_string();
    let saved = decode_run(file, &request)?;
    Ok(TrainState { request, extra, saved })
}

/// The run's request: configs, seed and start.
fn decode_request(file: &TensorReader<'_>) -> Result<TrainRequest, String> {
    let arena = ArenaSpec::from_toml_str(file.entry("arena")?).map_err(|e| format!("its arena: {e}"))?;
    let sim: SimConfig = serde_json::from_str(file.entry("sim")?).map_err(|e| format!("its sim config: {e}"))?;
    let dqn: DqnConfig = serde_json::from_str(file.entry("dqn")?).map_err(|e| format!("its DQN config: {e}"))?;
    let seed: u64 = file.number("seed")?;
    let start = match file.entry("start")? {
        "scratch" => Start::Scratch,
        "params" => {
            let bytes = file.bytes("init_model", None)?;
            let model = ModelFile::from_bytes(&bytes).map_err(|e| format!("its initial model: {e}"))?;
            Start::Params { model: Box::new(model), name: file.entry("init_name")?.to_string() }
        }
        "features" => {
            let hidden = parse_hidden(file.entry("features_hidden")?).map_err(|e| format!("features_hidden: {e}"))?;
            let extractor = MlpParams::load("features.", file, &layer_sizes(OBS_DIM, &hidden, N_ACTIONS))?;
            Start::Features { extractor, name: file.entry("features_name")?.to_string() }
        }
        other => return Err(format!("unknown start {other:?}")),
    };
    let request = TrainRequest { arena, sim, dqn, seed, start };
    request.dqn.validate().map_err(|e| format!("its DQN config: {e}"))?;
    request.sim.validate().map_err(|e| format!("its sim config: {e}"))?;
    Ok(request)
}

/// Everything the loop carries, checked against the request's shapes.
fn decode_run(file: &TensorReader<'_>, request: &TrainRequest) -> Result<SavedRun, String> {
    let n_in = request.n_inputs();
    let sizes = layer_sizes(n_in, &request.dqn.hidden, N_ACTIONS);
    let capacity = replay_capacity(&request.dqn);
    let prioritized = Some(request.dqn.prioritized.clone()).filter(PrioritizedConfig::is_active);
    let state_log = match request.dqn.keep_states > 0 {
        true => Some(StateLog::load("state_log.", file, &(capacity, OBS_DIM * request.dqn.history))?),
        false => None,
    };
    let epsilon = file.f32_scalar("epsilon")?;
    if !(0.0..=1.0).contains(&epsilon) {
        return Err(format!("epsilon is {epsilon}, not in [0, 1]"));
    }
    let obs = file.f32("obs", &[n_in])?;
    if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
        return Err(format!("obs[{i}] is {}, not a finite number", obs[i]));
    }
    let history = match request.dqn.history {
        1 => None,
        k => Some(file.f32("history", &[OBS_DIM * k])?),
    };
    let recurrence = match request.dqn.recurrent.units {
        0 => None,
        units => {
            let shape = (OBS_DIM * request.dqn.history, units);
            let optimizer = GruOptimizer {
                step: file.number("recurrent.step")?,
                moment1: GruParams::load("recurrent.moment1.", file, &shape)?,
                moment2: GruParams::load("recurrent.moment2.", file, &shape)?,
            };
            let state = file.f32("recurrent.state", &[units])?;
            if let Some(i) = state.iter().position(|v| !v.is_finite()) {
                return Err(format!("recurrent.state[{i}] is {}, not a finite number", state[i]));
            }
            let online = GruParams::load("recurrent.online.", file, &shape)?;
            Some(SavedRecurrence {
                online,
                target: GruParams::load("recurrent.target.", file, &shape)?,
                optimizer,
                state,
            })
        }
    };
    Ok(SavedRun {
        steps_done: file.number("steps_done")?,
        rng: ChaCha8Rng::load("rng.", file, &())?,
        env: EnvState::load("env.", file, &())?,
        online: MlpParams::load("online.", file, &sizes)?,
        optimizer: OptimizerState::load("optimizer.", file, &sizes)?,
        target: MlpParams::load("target.", file, &sizes)?,
        replay: ReplayBuffer::load("replay.", file, &(capacity, n_in, prioritized))?,
        state_log,
        episodes: EpisodeTracker::load("episodes.", file, &request.arena.score_requirement)?,
        losses: LossMean::load("losses.", file, &())?,
        obs,
        history,
        epsilon,
        wall_s: file.f64_scalar("wall_s")?,
        recurrence,
    })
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

/// `{prefix}{name}`.
fn key(prefix: &str, name: &str) -> String {
    format!("{prefix}{name}")
}

/// The entries of a ChaCha8 RNG of `seed`, `stream`, `word_pos`.
fn save_rng(prefix: &str, seed: [u8; 32], stream: u64, word_pos: u128, out: &mut TensorWriter<'_>) {
    out.bytes(key(prefix, "seed"), seed.to_vec());
    out.meta(key(prefix, "stream"), stream.to_string());
    out.meta(key(prefix, "word_pos"), word_pos.to_string());
}

/// A ChaCha8 RNG: its seed (bytes), stream and word position (text: a u128).
impl Persist for ChaCha8Rng {
    type Shape = ();

    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>) {
        save_rng(prefix, self.get_seed(), self.get_stream(), self.get_word_pos(), out);
    }

    fn load(prefix: &str, file: &TensorReader<'_>, _: &()) -> Result<ChaCha8Rng, TensorError> {
        let seed: [u8; 32] = file.bytes(&key(prefix, "seed"), Some(32))?.try_into().expect("shape checked");
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(file.number(&key(prefix, "stream"))?);
        rng.set_word_pos(file.number(&key(prefix, "word_pos"))?);
        Ok(rng)
    }
}

/// The environment between two steps ([`lfrl_sim::Env::state`]).
impl Persist for EnvState {
    type Shape = ();

    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>) {
        save_rng(&key(prefix, "rng."), self.rng_seed, self.rng_stream, self.rng_word_pos, out);
        match self.previous_goal {
            PreviousGoal::Point(point) => out.f64_vec(key(prefix, "previous_goal_point"), point.to_vec()),
            PreviousGoal::Index(index) => out.meta(key(prefix, "previous_goal_index"), index.to_string()),
        }
        out.f64_vec(key(prefix, "robot"), self.robot.to_vec());
        out.meta(key(prefix, "steps"), self.steps.to_string());
        out.f32_vec(key(prefix, "goal"), self.goal.to_vec());
        for (name, value) in [
            ("goal_distance", self.goal_distance),
            ("heading", self.heading),
            ("distance", self.distance),
            ("min_range", self.min_range),
        ] {
            out.f64_scalar(key(prefix, name), value);
        }
        out.f32_scalar(key(prefix, "min_reading"), self.min_reading);
        out.f32_vec(key(prefix, "observation"), self.observation.to_vec());
    }

    fn load(prefix: &str, file: &TensorReader<'_>, _: &()) -> Result<EnvState, TensorError> {
        let rng = ChaCha8Rng::load(&key(prefix, "rng."), file, &())?;
        let index_key = key(prefix, "previous_goal_index");
        let previous_goal = match file.optional_number(&index_key)? {
            Some(index) => PreviousGoal::Index(index),
            None => {
                let point = file.f64(&key(prefix, "previous_goal_point"), &[2])?;
                PreviousGoal::Point([point[0], point[1]])
            }
        };
        let scalar = |name: &str| file.f64_scalar(&key(prefix, name));
        Ok(EnvState {
            rng_seed: rng.get_seed(),
            rng_stream: rng.get_stream(),
            rng_word_pos: rng.get_word_pos(),
            previous_goal,
            robot: file.f64(&key(prefix, "robot"), &[3])?.try_into().expect("shape checked"),
            steps: file.number(&key(prefix, "steps"))?,
            goal: file.f32(&key(prefix, "goal"), &[2])?.try_into().expect("shape checked"),
            goal_distance: scalar("goal_distance")?,
            heading: scalar("heading")?,
            distance: scalar("distance")?,
            min_range: scalar("min_range")?,
            min_reading: file.f32_scalar(&key(prefix, "min_reading"))?,
            observation: file.f32(&key(prefix, "observation"), &[OBS_DIM])?.try_into().expect("shape checked"),
        })
    }
}

/// Adam's (or RMSprop's) moments, as two networks of the online network's shape, and its step.
impl Persist for OptimizerState {
    /// The network's layer widths.
    type Shape = [usize];

    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>) {
        self.moment1.save(&key(prefix, "moment1."), out);
        self.moment2.save(&key(prefix, "moment2."), out);
        if let Some([m1, m2]) = &self.value_moments {
            out.f32(key(prefix, "value_moment1"), vec![m1.len()], m1);
            out.f32(key(prefix, "value_moment2"), vec![m2.len()], m2);
        }
        out.meta(key(prefix, "step"), self.step.to_string());
    }

    fn load(prefix: &str, file: &TensorReader<'_>, sizes: &[usize]) -> Result<OptimizerState, TensorError> {
        // A dueling head's: one weight per input of the output layer, and the bias.
        let value_len = [sizes[sizes.len() - 2] + 1];
        let value_moments = if file.has(&key(prefix, "value_moment1")) {
            Some([
                file.f32(&key(prefix, "value_moment1"), &value_len)?,
                file.f32(&key(prefix, "value_moment2"), &value_len)?,
            ])
        } else {
            None
        };
        Ok(OptimizerState {
            step: file.number(&key(prefix, "step"))?,
            moment1: MlpParams::load(&key(prefix, "moment1."), file, sizes)?,
            moment2: MlpParams::load(&key(prefix, "moment2."), file, sizes)?,
            value_moments,
        })
    }
}

/// The stored transitions (the filled slots) and the slot written next.
impl Persist for ReplayBuffer {
    /// Capacity, observation length and prioritized replay's settings (when on).
    type Shape = (usize, usize, Option<PrioritizedConfig>);

    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>) {
        let parts = self.filled();
        let (n, d) = (parts.actions.len(), self.obs_dim());
        out.f32(key(prefix, "obs"), vec![n, d], parts.obs);
        out.f32(key(prefix, "next_obs"), vec![n, d], parts.next_obs);
        out.u32_vec(key(prefix, "actions"), parts.actions);
        out.f32_vec(key(prefix, "rewards"), parts.rewards);
        out.f32_vec(key(prefix, "terminated"), parts.terminated);
        out.meta(key(prefix, "next"), parts.next.to_string());
        if let Some((leaves, max_priority)) = self.priority_leaves() {
            out.f32_vec(key(prefix, "priorities"), leaves);
            out.f32_scalar(key(prefix, "max_priority"), max_priority);
        }
    }

    fn load(prefix: &str, file: &TensorReader<'_>, shape: &Self::Shape) -> Result<Self, TensorError> {
        let (capacity, d, prioritized) = (shape.0, shape.1, shape.2.as_ref());
        let actions = file.u32_vec(&key(prefix, "actions"), None)?;
        let n = actions.len();
        let rows = |name: &str| -> Result<Vec<f32>, TensorError> {
            let (values, shape) = file.f32_any(&key(prefix, name))?;
            if shape == [n, d] {
                return Ok(values);
            }
            Err(TensorError::Shape { name: key(prefix, name), found: shape, expected: format!("[{n}, {d}]") })
        };
        let (obs, next_obs) = (rows("obs")?, rows("next_obs")?);
        let rewards = file.f32(&key(prefix, "rewards"), &[n])?;
        let terminated = file.f32(&key(prefix, "terminated"), &[n])?;
        let next = file.number(&key(prefix, "next"))?;
        let parts = ReplayParts {
            next,
            obs: &obs,
            next_obs: &next_obs,
            actions: &actions,
            rewards: &rewards,
            terminated: &terminated,
        };
        let mut replay = ReplayBuffer::new(capacity, d).map_err(|e| TensorError::Invalid(e.to_string()))?;
        if let Some(config) = prioritized {
            replay.prioritize(config).map_err(|e| TensorError::Invalid(e.to_string()))?;
        }
        replay.refill(&parts)?;
        if prioritized.is_some() {
            let leaves = file.f32(&key(prefix, "priorities"), &[n])?;
            replay.refill_priorities(&leaves, file.f32_scalar(&key(prefix, "max_priority"))?)?;
        }
        Ok(replay)
    }
}

/// The raw observations of the stored transitions (`keep_states`) and the slot written next.
impl Persist for StateLog {
    /// Capacity and observation length.
    type Shape = (usize, usize);

    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>) {
        let (obs, next) = self.filled();
        let d = self.obs_dim();
        out.f32(key(prefix, "obs"), vec![obs.len() / d, d], obs);
        out.meta(key(prefix, "next"), next.to_string());
    }

    fn load(prefix: &str, file: &TensorReader<'_>, &(capacity, d): &(usize, usize)) -> Result<Self, TensorError> {
        let (obs, shape) = file.f32_any(&key(prefix, "obs"))?;
        if shape.len() != 2 || shape[1] != d {
            return Err(TensorError::Shape { name: key(prefix, "obs"), found: shape, expected: format!("[n, {d}]") });
        }
        let mut log = StateLog::new(capacity, d).map_err(|e| TensorError::Invalid(e.to_string()))?;
        log.refill(&obs, file.number(&key(prefix, "next"))?)?;
        Ok(log)
    }
}

/// The running episode's counters, every finished episode's return, the requirement's streak.
impl Persist for EpisodeTracker {
    /// The arena's score requirement.
    type Shape = Option<f32>;

    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>) {
        out.f32_vec(key(prefix, "returns"), &self.returns[..]);
        out.f32_scalar(key(prefix, "episodic_return"), self.episodic_return);
        if let Some(wall_s) = self.requirement_wall_s {
            out.f64_scalar(key(prefix, "requirement_wall_s"), wall_s);
        }
        if let Some(step) = self.requirement_step {
            out.meta(key(prefix, "requirement_step"), step.to_string());
        }
        out.meta(key(prefix, "episode"), self.episode.to_string());
        out.meta(key(prefix, "length"), self.length.to_string());
        out.meta(key(prefix, "goals"), self.goals.to_string());
        out.meta(key(prefix, "streak"), self.streak.to_string());
    }

    fn load(prefix: &str, file: &TensorReader<'_>, requirement: &Option<f32>) -> Result<Self, TensorError> {
        let episode = file.number(&key(prefix, "episode"))?;
        let wall_key = key(prefix, "requirement_wall_s");
        let requirement_wall_s = file.has(&wall_key).then(|| file.f64_scalar(&wall_key)).transpose()?;
        Ok(EpisodeTracker {
            streak: file.number(&key(prefix, "streak"))?,
            requirement_step: file.optional_number(&key(prefix, "requirement_step"))?,
            requirement_wall_s,
            episode,
            episodic_return: file.f32_scalar(&key(prefix, "episodic_return"))?,
            length: file.number(&key(prefix, "length"))?,
            goals: file.number(&key(prefix, "goals"))?,
            returns: file.f32(&key(prefix, "returns"), &[usize::try_from(episode).unwrap_or(usize::MAX)])?,
            ..EpisodeTracker::new(*requirement)
        })
    }
}

/// The sums of the TD updates' statistics since the last metrics report, and their count.
impl Persist for LossMean {
    type Shape = ();

    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>) {
        let [loss_sum, q_sum, abs_td_error_sum] = self.sums;
        for (name, sum) in [("loss_sum", loss_sum), ("q_sum", q_sum), ("abs_td_error_sum", abs_td_error_sum)] {
            out.f64_scalar(key(prefix, name), sum);
        }
        out.meta(key(prefix, "count"), self.count.to_string());
    }

    fn load(prefix: &str, file: &TensorReader<'_>, _: &()) -> Result<LossMean, TensorError> {
        let sum = |name: &str| file.f64_scalar(&key(prefix, name));
        Ok(LossMean {
            sums: [sum("loss_sum")?, sum("q_sum")?, sum("abs_td_error_sum")?],
            count: file.number(&key(prefix, "count"))?,
        })
    }
}
