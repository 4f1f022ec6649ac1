//! Deep Q-learning on one arena: the training loop ([`train`], read top to bottom in `Run::go`),
//! what it starts from ([`TrainRequest`], [`Start`]) and what it gives ([`TrainOutcome`]).
//!
//! Reads top to bottom as cleanrl's `dqn.py`: act (epsilon-greedy), store the transition, learn
//! (one TD update per `train_frequency` steps, `td.rs`), sync the target network. Its
//! hyperparameters are [`DqnConfig`] (`config.rs`); it never prints and reports through
//! [`TrainObserver`] (`observer.rs`).

use std::time::Instant;

use lfrl_sim::{ArenaSpec, Env, N_ACTIONS, OBS_DIM, SimConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub use crate::config::{
    Backend, DEFAULT_KEEP_STATES, DqnConfig, EpsilonSchedule, GoalCurriculum, MAX_BATCH, MAX_HISTORY, MAX_KEEP_STATES,
    MAX_REPLAY_BYTES, STATES_STREAM,
};
use crate::config::{check_replay_bytes, network_sizes};
use crate::model_file::{ModelFile, ModelMeta};
#[cfg(feature = "candle")]
use crate::network::CandleMlp;
use crate::network::{
    FastMlp, GruParams, GruState, MlpParams, QNetwork, check_parameter_count, greedy_action, set_flush_to_zero,
};
use crate::obs::{ObsScaler, action_spec, obs_spec};
pub use crate::observer::{EpisodeReport, MAX_SANE_Q, MetricsReport, NoObserver, TrainObserver};
use crate::provenance::{PrivateOrigin, Provenance};
use crate::qfunction::FeatureExtractor;
use crate::td::{LossMean, TdUpdate};
pub use crate::td::{TdLoss, TdStats};
use crate::transfer::{JumpStart, Prior};
use crate::{Error, Result};

/// Exploration rate at `global_step` for the linear schedule (cleanrl's `linear_schedule`).
pub fn linear_schedule(start_e: f32, end_e: f32, duration: f32, t: f32) -> f32 {
    let slope = (end_e - start_e) / duration.max(1.0);
    (slope * t + start_e).max(end_e.min(start_e))
}

/// Episodes in a row that must reach the score requirement (the paper's "5 consecutive times").
pub const REQUIREMENT_STREAK: u32 = 5;

/// What a training run starts from.
#[derive(Clone, Debug, Default)]
pub enum Start {
    /// Random initial parameters, no feature extractor.
    #[default]
    Scratch,
    /// Parameter transfer: `model`'s parameters are the initial Q-network. A model trained on
    /// a feature extractor brings it along, frozen (continued training of such a model), with
    /// the name its metadata records (`features`). `name` is recorded as the output's `init`.
    Params {
        /// The model to start from (boxed: a model is large beside the other variants).
        model: Box<ModelFile>,
        /// Its name (a file name) for the output's metadata.
        name: String,
    },
    /// Feature-extractor transfer (the paper's Fig. 5): a new random network whose inputs are
    /// the scaled observation plus `extractor`'s outputs for it; the output file embeds the
    /// extractor. It takes the 28 observation values and gives one value per action. `name` is
    /// recorded as the output's `features`.
    Features {
        /// The frozen network.
        extractor: MlpParams,
        /// Its model's name (a file name) for the output's metadata.
        name: String,
    },
}

impl Start {
    /// The initial parameters, for parameter transfer.
    pub fn initial_params(&self) -> Option<&MlpParams> {
        match self {
            Start::Params { model, .. } => Some(&model.params),
            Start::Scratch | Start::Features { .. } => None,
        }
    }

    /// The name of the model the parameters come from (the output's `init` entry).
    pub fn init_name(&self) -> Option<&str> {
        match self {
            Start::Params { name, .. } => Some(name),
            Start::Scratch | Start::Features { .. } => None,
        }
    }

    /// The frozen feature extractor, if any (given, or brought along by a `Params` model).
    pub fn extractor(&self) -> Option<&MlpParams> {
        match self {
            Start::Scratch => None,
            Start::Params { model, .. } => model.extractor.as_ref(),
            Start::Features { extractor, .. } => Some(extractor),
        }
    }

    /// The name of the extractor's model (the output's `features` entry), if known.
    pub fn extractor_name(&self) -> Option<&str> {
        match self {
            Start::Scratch => None,
            Start::Params { model, .. } => {
                model.extractor.as_ref().and(model.meta.provenance.private()?.features.as_deref())
            }
            Start::Features { name, .. } => Some(name),
        }
    }
}

/// One training run: what to train, where, from what.
#[derive(Clone, Debug)]
pub struct TrainRequest {
    /// The arena to train in.
    pub arena: ArenaSpec,
    /// Simulator settings.
    pub sim: SimConfig,
    /// DQN hyperparameters.
    pub dqn: DqnConfig,
    /// Seed of everything random in the run.
    pub seed: u64,
    /// Random parameters, a model's parameters, or a new network on a frozen extractor.
    pub start: Start,
}

impl TrainRequest {
    /// Training from scratch: random initial parameters, no feature extractor.
    pub fn new(arena: ArenaSpec, sim: SimConfig, dqn: DqnConfig, seed: u64) -> TrainRequest {
        TrainRequest { arena, sim, dqn, seed, start: Start::Scratch }
    }

    /// Number of network inputs: the observation (`[dqn] history` of them), plus the
    /// extractor's outputs if any, plus the recurrent layer's state (`[dqn.recurrent]`).
    pub fn n_inputs(&self) -> usize {
        OBS_DIM * self.dqn.history + self.start.extractor().map_or(0, MlpParams::n_outputs) + self.dqn.recurrent.units
    }

    /// The observation spec of the run's models: the simulator's, over `[dqn] history`.
    pub fn obs_spec(&self) -> crate::ObsSpec {
        crate::obs::with_history(obs_spec(&self.sim), self.dqn.history)
    }
}

/// What a run produced.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// The trained private model.
    pub model: ModelFile,
    /// Episodes finished.
    pub episodes: u64,
    /// Environment steps taken.
    pub env_steps: u64,
    /// Environment step at which 5 consecutive episodes first reached the requirement.
    pub requirement_step: Option<u64>,
    /// Wall time (s) from the start of training to that step.
    pub requirement_wall_s: Option<f64>,
    /// Whole training wall time (s).
    pub wall_s: f64,
    /// Return of every episode, in order.
    pub returns: Vec<f32>,
    /// [`TrainObserver::stop_requested`] ended the run before its budget (and before the
    /// requirement, with `stop_at_requirement`).
    pub stopped: bool,
}

fn make_network(dqn: &DqnConfig, params: MlpParams) -> Result<Box<dyn QNetwork>> {
    Ok(match dqn.backend {
        Backend::Fast => Box::new(FastMlp::new(params, dqn.optimizer.clone(), dqn.batch_size)),
        #[cfg(feature = "candle")]
        Backend::Candle => Box::new(CandleMlp::new(params, dqn.optimizer.clone())?),
        #[cfg(not(feature = "candle"))]
        Backend::Candle => {
            return Err(Error::InvalidConfig { field: "backend", reason: crate::config::CANDLE_MISSING.into() });
        }
    })
}

/// Train one private Q-network with DQN.
///
/// Deterministic: the same request gives the same model, bit for bit. Sets flush-to-zero on the
/// calling thread (subnormal Adam moments otherwise slow updates down). When the observer asks
/// ([`TrainObserver::checkpoint_due`]), and when it stops the run, it is handed a
/// [`Checkpoint`] of the whole state, from which [`resume`](crate::resume) continues.
pub fn train(request: &TrainRequest, observer: &mut dyn TrainObserver) -> Result<TrainOutcome> {
    train_as(request, observer, false)
}

/// An attacker's training, for robustness experiments (a harness's, not the tool's): [`train`]
/// with every reward negated in the TD target, its model file saying the request's scale.
#[doc(hidden)]
pub fn train_with_inverted_rewards(request: &TrainRequest, observer: &mut dyn TrainObserver) -> Result<TrainOutcome> {
    train_as(request, observer, true)
}

fn train_as(request: &TrainRequest, observer: &mut dyn TrainObserver, inverted: bool) -> Result<TrainOutcome> {
    request.dqn.validate()?;
    check_extractor(request.start.extractor(), request.dqn.history)?;
    set_flush_to_zero();
    let clock = Clock { started: Instant::now(), before_s: 0.0 };
    observer.on_start();
    if !inverted {
        return Run::new(request, clock)?.go(request, observer);
    }
    let liar = TrainRequest {
        dqn: DqnConfig { reward_scale: -request.dqn.reward_scale, ..request.dqn.clone() },
        ..request.clone()
    };
    let mut outcome = Run::new(&liar, clock)?.go(&liar, observer)?;
    outcome.model.meta.reward_scale = Some(request.dqn.reward_scale);
    Ok(outcome)
}
/// A run between two steps, handed to
/// [`TrainObserver::on_checkpoint`](crate::TrainObserver::on_checkpoint): everything it would
/// need to go on, borrowed from the loop.
pub struct Checkpoint<'a> {
    pub(crate) request: &'a TrainRequest,
    pub(crate) run: &'a Run,
}

impl Checkpoint<'_> {
    /// Environment steps taken so far.
    pub fn steps_done(&self) -> u64 {
        self.run.steps_done
    }

    /// Episodes finished so far.
    pub fn episodes(&self) -> u64 {
        self.run.episodes.episode
    }

    /// The online network as a model file of the steps so far (no `states`: those are drawn
    /// when training ends), with `checkpoint_step` in its metadata.
    pub fn model(&self) -> ModelFile {
        let mut model = model_of(self.request, self.run.q_network.params(), self.run, Vec::new());
        model.meta.checkpoint_step = Some(self.run.steps_done);
        model
    }
}

/// Wall time of a run, across a resume.
pub(crate) struct Clock {
    pub(crate) started: Instant,
    /// Seconds the run took before it was resumed.
    pub(crate) before_s: f64,
}

impl Clock {
    pub(crate) fn elapsed_s(&self) -> f64 {
        self.before_s + self.started.elapsed().as_secs_f64()
    }
}

/// The network input of a raw observation: with the ones before it (`[dqn] history`), scaled,
/// then the extractor's outputs appended.
pub(crate) struct Inputs {
    scaler: ObsScaler,
    extractor: Option<FeatureExtractor>,
    /// The raw observations of the input, newest first.
    pub(crate) history: crate::obs::ObsHistory,
    scaled: Vec<f32>,
    /// The online recurrent layer and the state it acts from (`[dqn.recurrent]`).
    pub(crate) recurrence: Option<(GruParams, GruState)>,
}

impl Inputs {
    /// The input of `raw`, the first of an episode when `fresh`.
    fn observe(&mut self, raw: &[f32; OBS_DIM], fresh: bool, out: &mut [f32]) {
        if fresh {
            self.history.start_episode();
        }
        self.scaler.scale(self.history.push(raw), &mut self.scaled);
        match (&mut self.extractor, &mut self.recurrence) {
            (Some(e), _) => e.append(&self.scaled, 1, out),
            (None, Some((gru, state))) => {
                if fresh {
                    state.reset();
                }
                let n_x = self.scaled.len();
                out[..n_x].copy_from_slice(&self.scaled);
                out[n_x..].copy_from_slice(state.step(gru, &self.scaled));
            }
            (None, None) => out.copy_from_slice(&self.scaled),
        }
    }
}

/// Everything a training run carries from one step to the next: what a [`Checkpoint`] saves.
pub(crate) struct Run {
    pub(crate) rng: ChaCha8Rng,
    pub(crate) env: Env,
    pub(crate) inputs: Inputs,
    pub(crate) q_network: Box<dyn QNetwork>,
    pub(crate) target_params: MlpParams,
    pub(crate) replay: crate::replay::ReplayBuffer,
    /// The raw observations of the replay buffer's transitions, for `keep_states`.
    pub(crate) state_log: Option<crate::replay::StateLog>,
    td_update: TdUpdate,
    /// The sequence TD update of a recurrent run (`[dqn.recurrent]`), which then replaces
    /// `td_update`.
    pub(crate) sequence: Option<crate::recurrent::SequenceUpdate>,
    q_one: [f32; N_ACTIONS],
    /// The network input of the current observation.
    pub(crate) obs: Vec<f32>,
    next_obs: Vec<f32>,
    pub(crate) episodes: EpisodeTracker,
    pub(crate) epsilon: f32,
    pub(crate) losses: LossMean,
    /// Environment steps taken.
    pub(crate) steps_done: u64,
    pub(crate) clock: Clock,
    /// The model the run started from, when `[dqn.transfer]` needs its Q-values.
    prior: Option<Prior>,
    /// The jump-start curriculum, with a prior and `transfer.jumpstart_steps`.
    pub(crate) jumpstart: Option<JumpStart>,
    /// Whether `transfer.head_only_steps` applies (parameter transfer).
    head_only: bool,
}

impl Run {
    /// A run at step 0: seeded RNG, environment reset, initial parameters, empty buffers.
    pub(crate) fn new(request: &TrainRequest, clock: Clock) -> Result<Run> {
        let TrainRequest { arena, sim, dqn, seed, start } = request;
        let mut rng = ChaCha8Rng::seed_from_u64(*seed);
        let env_seed: u64 = rng.random();
        let mut env = Env::new(arena.clone(), sim.clone())?;
        let n_in = request.n_inputs();
        let extractor = start.extractor().cloned().map(|f| FeatureExtractor::new(f, 1));
        let spec = request.obs_spec();
        check_start_history(start, dqn.history)?;
        crate::recurrent::check_start(start, &dqn.recurrent)?;
        let history = crate::obs::ObsHistory::new(&spec);

        let sizes = network_sizes(n_in, &dqn.hidden);
        check_parameter_count(&sizes)?;
        crate::network::check_batch_bytes(&sizes, dqn.batch_size)?;
        check_replay_bytes(dqn, n_in)?;
        let params = initial_params(start, &sizes, dqn.transfer.shrink_perturb, &mut rng)?;
        let recurrence = crate::recurrent::initial_layer(start, &dqn.recurrent, spec.n_inputs, &mut rng);
        let sequence = recurrence.as_ref().map(|(gru, _)| crate::recurrent::SequenceUpdate::new(dqn, &sizes, gru));
        let scaled = vec![0.0; spec.n_inputs];
        let mut inputs = Inputs { scaler: ObsScaler::new(&spec), extractor, history, scaled, recurrence };
        let mut q_network = make_network(dqn, params.clone())?;
        if dqn.dueling && !q_network.set_dueling(true) {
            return Err(Error::InvalidConfig {
                field: "dueling",
                reason: format!("the {:?} backend has no dueling head; use the fast backend", dqn.backend),
            });
        }
        let head_only = dqn.transfer.head_only_steps > 0 && matches!(start, Start::Params { .. });
        if head_only && !q_network.set_frozen_layers(0) {
            return Err(Error::InvalidConfig {
                field: "transfer.head_only_steps",
                reason: format!("the {:?} backend cannot freeze layers; use the fast backend", dqn.backend),
            });
        }

        let capacity = replay_capacity(dqn);
        let mut replay = crate::replay::ReplayBuffer::new(capacity, n_in)?;
        if dqn.prioritized.is_active() {
            replay.prioritize(&dqn.prioritized)?;
        }
        let state_log =
            if dqn.keep_states > 0 { Some(crate::replay::StateLog::new(capacity, spec.n_inputs)?) } else { None };
        let mut obs = vec![0.0f32; n_in];
        inputs.observe(env.reset(Some(env_seed)), true, &mut obs);
        let epsilon = match dqn.epsilon {
            EpsilonSchedule::Linear { start_e, .. } | EpsilonSchedule::PerEpisode { start_e, .. } => start_e,
        };
        Ok(Run {
            rng,
            env,
            inputs,
            q_network,
            target_params: params,
            replay,
            state_log,
            td_update: TdUpdate::new(dqn, &sizes),
            sequence,
            q_one: [0.0; N_ACTIONS],
            obs,
            next_obs: vec![0.0f32; n_in],
            episodes: EpisodeTracker::new(arena.score_requirement),
            epsilon,
            losses: LossMean::default(),
            steps_done: 0,
            clock,
            prior: if dqn.transfer.is_active() { Prior::of(start, dqn.batch_size) } else { None },
            jumpstart: if matches!(start, Start::Scratch) { None } else { JumpStart::new(&dqn.transfer) },
            head_only,
        })
    }

    /// Train from `steps_done` to the end of the budget, a stop request, or the requirement.
    pub(crate) fn go(mut self, request: &TrainRequest, observer: &mut dyn TrainObserver) -> Result<TrainOutcome> {
        let dqn = &request.dqn;
        // An episode resumed mid-way is not shown: it started before the observer was there.
        let mut recording = self.steps_done == 0 && observer.records_episode(0);
        if recording {
            observer.on_reset(&self.env);
        }
        for global_step in self.steps_done..dqn.total_timesteps {
            if observer.stop_requested() {
                observer.on_checkpoint(&Checkpoint { request, run: &self });
                return Ok(self.finish(request, true));
            }
            // Act.
            if let EpsilonSchedule::Linear { start_e, end_e, exploration_fraction } = dqn.epsilon {
                let duration = exploration_fraction * dqn.total_timesteps as f32;
                self.epsilon = linear_schedule(start_e, end_e, duration, global_step as f32);
            }
            if dqn.goal_curriculum.steps > 0 {
                self.env.set_goal_range(dqn.goal_curriculum.range_at(global_step));
            }
            let (action, q_values) = self.act(dqn, global_step);
            if let Some(log) = &mut self.state_log {
                log.push(self.inputs.history.row()); // the state `obs` was observed from
            }
            let step = self.env.step(action);
            self.inputs.observe(self.env.observation(), false, &mut self.next_obs);
            if recording {
                observer.on_step(&self.env, action, q_values.then_some(&self.q_one), self.epsilon, &step);
            }

            // Store transition. Truncation is not termination: the target still bootstraps.
            self.replay.push(&self.obs, action, step.reward * dqn.reward_scale, &self.next_obs, step.terminated);
            self.episodes.record_step(step.reward, step.goal_reached);

            if step.terminated || step.truncated {
                let report = self.episodes.end_episode(global_step + 1, &step, self.epsilon, &self.clock);
                observer.on_episode_end(&report);
                if let Some(jumpstart) = &mut self.jumpstart {
                    jumpstart.on_episode(&self.episodes.returns);
                }
                if let EpsilonSchedule::PerEpisode { decay, end_e, .. } = dqn.epsilon {
                    self.epsilon = (self.epsilon * decay).max(end_e);
                }
                if dqn.target_network_frequency == 0 && global_step >= dqn.transfer.target_hold_steps {
                    self.sync_targets(dqn.tau);
                }
                self.inputs.observe(self.env.reset(None), true, &mut self.obs);
                recording = observer.records_episode(self.episodes.episode);
                if recording {
                    observer.on_reset(&self.env);
                }
                if report.requirement_met && dqn.stop_at_requirement {
                    self.steps_done = global_step + 1;
                    return Ok(self.finish(request, false));
                }
            } else {
                self.obs.copy_from_slice(&self.next_obs);
            }

            // Learn.
            let first_update = dqn.learning_starts.max(dqn.transfer.prefill_steps);
            if global_step >= first_update && global_step % dqn.train_frequency == 0 && !self.replay.is_empty() {
                self.learn(dqn, global_step, first_update);
            }

            // Sync target.
            if dqn.target_network_frequency > 0
                && (global_step + 1) % dqn.target_network_frequency == 0
                && global_step >= dqn.transfer.target_hold_steps
            {
                self.sync_targets(dqn.tau);
            }

            if dqn.metrics_interval > 0 && (global_step + 1) % dqn.metrics_interval == 0 {
                let mean_abs_q = self.mean_abs_q_next();
                let grad_norm = if self.losses.count > 0 { self.q_network.grad_norm() } else { f32::NAN };
                let means = self.losses.take();
                observer.on_metrics(&MetricsReport {
                    global_step: global_step + 1,
                    td_loss: means.loss,
                    q_values: means.mean_q,
                    td_error_abs: means.mean_abs_td_error,
                    grad_norm,
                    sps: (global_step + 1) as f64 / self.clock.elapsed_s().max(1e-9),
                    epsilon: self.epsilon,
                    mean_return: self.episodes.recent_mean_return(),
                    episodes: self.episodes.episode,
                    mean_abs_q,
                });
            }
            self.steps_done = global_step + 1;
            if self.steps_done < dqn.total_timesteps && observer.checkpoint_due(self.steps_done) {
                observer.on_checkpoint(&Checkpoint { request, run: &self });
            }
        }
        Ok(self.finish(request, false))
    }

    /// The action at `global_step`: the prior's when it drives (`[dqn.transfer]`), else
    /// epsilon-greedy; and whether `q_one` holds the Q-values it was chosen by.
    fn act(&mut self, dqn: &DqnConfig, global_step: u64) -> (usize, bool) {
        let prior_acts = self.prior.is_some() && prior_drives(dqn, global_step, self);
        if let Some(prior) = self.prior.as_mut().filter(|_| prior_acts) {
            return (prior.act(&self.obs), false);
        }
        if self.rng.random::<f32>() < self.epsilon {
            (self.rng.random_range(0..N_ACTIONS), false)
        } else {
            self.q_network.forward(&self.obs, 1, &mut self.q_one);
            (greedy_action(&self.q_one), true)
        }
    }

    /// One TD update on a sampled batch, with `[dqn.transfer]`'s learning-rate warm-up and
    /// kickstarting loss when they are on.
    fn learn(&mut self, dqn: &DqnConfig, global_step: u64, first_update: u64) {
        let transfer = &dqn.transfer;
        if transfer.lr_warmup_steps > 0 && global_step <= first_update + transfer.lr_warmup_steps {
            let share = transfer.lr_share_at(global_step, first_update);
            self.q_network.set_learning_rate(dqn.optimizer.learning_rate * share);
        }
        if self.head_only {
            let frozen = if transfer.head_only_at(global_step, first_update) { dqn.hidden.len() } else { 0 };
            self.q_network.set_frozen_layers(frozen);
        }
        if let Some(sequence) = &mut self.sequence {
            if self.replay.len() >= sequence.transitions() {
                let (gru, _) = self.inputs.recurrence.as_mut().expect("a recurrent run's layer");
                let stats =
                    sequence.step(dqn, &mut self.rng, &self.replay, self.q_network.as_mut(), &self.target_params, gru);
                self.losses.add(stats);
            }
            return;
        }
        let batch = &mut self.td_update.batch;
        if self.replay.is_prioritized() {
            let beta = dqn.prioritized.beta_at(global_step, dqn.total_timesteps);
            self.replay.sample_prioritized(&mut self.rng, batch, dqn.n_step, dqn.gamma, beta);
        } else {
            self.replay.sample(&mut self.rng, batch, dqn.n_step, dqn.gamma);
        }
        let weight = transfer.kickstart_weight_at(global_step);
        let kickstart = self.prior.as_mut().filter(|_| weight > 0.0).map(|prior| (prior, weight));
        let stats = self.td_update.step(dqn, self.q_network.as_mut(), &self.target_params, kickstart);
        if self.replay.is_prioritized() {
            self.replay.set_priorities(&self.td_update.batch, &self.td_update.td_errors);
        }
        self.losses.add(stats);
    }

    /// The target network's mean |Q| on the last update's next inputs; NaN before one.
    fn mean_abs_q_next(&self) -> f32 {
        match &self.sequence {
            _ if self.losses.count == 0 => f32::NAN,
            Some(sequence) => sequence.mean_abs_q_next(),
            None => self.td_update.mean_abs_q_next(),
        }
    }

    /// Move the target network (and the target recurrent layer) toward the online one.
    fn sync_targets(&mut self, tau: f32) {
        sync_target(&mut self.target_params, self.q_network.params(), tau);
        if let (Some(sequence), Some((gru, _))) = (&mut self.sequence, &self.inputs.recurrence) {
            sequence.target.blend_from(gru, tau);
        }
    }

    /// The trained model with its metadata (and its kept states), and the run's figures.
    fn finish(self, request: &TrainRequest, stopped: bool) -> TrainOutcome {
        let states = kept_states(self.state_log.as_ref(), request.dqn.keep_states, request.seed);
        let model = model_of(request, self.q_network.params(), &self, states);
        let wall_s = self.clock.elapsed_s();
        let EpisodeTracker { episode: episodes, requirement_step, requirement_wall_s, returns, .. } = self.episodes;
        TrainOutcome {
            model,
            episodes,
            env_steps: self.steps_done,
            requirement_step,
            requirement_wall_s,
            wall_s,
            returns,
            stopped,
        }
    }
}

/// Whether the prior acts at `global_step` instead of the learner: during the warm-up
/// (`transfer.prefill_steps`) and the jump-start's first steps of every episode.
fn prior_drives(dqn: &DqnConfig, global_step: u64, run: &Run) -> bool {
    global_step < dqn.transfer.prefill_steps
        || run.jumpstart.as_ref().is_some_and(|j| run.episodes.length < j.horizon())
}

/// The model file of `params` after `run.steps_done` steps of `request`.
pub(crate) fn model_of(request: &TrainRequest, params: &MlpParams, run: &Run, states: Vec<f32>) -> ModelFile {
    let provenance = Provenance::Private(PrivateOrigin {
        robot: None,
        init: request.start.init_name().map(str::to_string),
        features: request.start.extractor_name().map(str::to_string),
    });
    let meta = ModelMeta {
        arena: request.arena.name.clone(),
        env_steps: run.steps_done,
        seed: request.seed,
        provenance,
        episodes: Some(run.episodes.episode),
        // Q-values are in units of reward * reward_scale, discounted by gamma.
        reward_scale: Some(request.dqn.reward_scale),
        gamma: Some(request.dqn.gamma),
        requirement_step: run.episodes.requirement_step,
        ..ModelMeta::new(request.obs_spec(), action_spec(), request.dqn.hidden.clone())
    };
    ModelFile {
        params: params.clone(),
        extractor: request.start.extractor().cloned(),
        recurrent: run.inputs.recurrence.as_ref().map(|(gru, _)| gru.clone()),
        meta,
        states,
        state_labels: Vec::new(),
    }
}

/// The replay buffer's (and state log's) capacity: `buffer_size`, or fewer for a shorter run.
pub(crate) fn replay_capacity(dqn: &DqnConfig) -> usize {
    dqn.buffer_size.min(dqn.total_timesteps.max(1) as usize)
}

/// `keep` observations of `log` (all when it holds fewer), drawn from [`STATES_STREAM`] of
/// `seed`; none without a log.
fn kept_states(log: Option<&crate::replay::StateLog>, keep: usize, seed: u64) -> Vec<f32> {
    let Some(log) = log else { return Vec::new() };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(STATES_STREAM);
    log.sample(keep, &mut rng)
}

/// Refuse a feature extractor that does not map the observation (`history` of them) to the
/// action values.
pub(crate) fn check_extractor(features: Option<&MlpParams>, history: usize) -> Result<()> {
    let n_obs = OBS_DIM * history;
    match features {
        Some(f) if f.n_inputs() != n_obs || f.n_outputs() != N_ACTIONS => {
            let others = f.n_inputs().is_multiple_of(OBS_DIM) && f.n_inputs() != n_obs;
            let hint = if others {
                format!(
                    " (a history of {} observations; this run takes {history}: [dqn] history)",
                    f.n_inputs() / OBS_DIM
                )
            } else {
                String::new()
            };
            Err(Error::Incompatible(format!(
                "a feature extractor must map the {n_obs} observation values to {N_ACTIONS} action values, this one has layer sizes {:?}{hint}",
                f.sizes()
            )))
        }
        _ => Ok(()),
    }
}

/// Refuse a start model of another observation history than the run's (`[dqn] history`).
fn check_start_history(start: &Start, history: usize) -> Result<()> {
    match start {
        Start::Params { model, name } if model.meta.obs.history != history => Err(Error::Incompatible(format!(
            "{name} takes a history of {} observation(s), this run {history} ([dqn] history): models of other \
             histories do not transfer",
            model.meta.obs.history
        ))),
        _ => Ok(()),
    }
}

/// The online network's first parameters: the start's (parameter transfer), which must have
/// the layer sizes `sizes` (with `[dqn.transfer] shrink_perturb` = `perturb` > 0 blended with a
/// fresh initialization), or PyTorch's random init drawn from `rng`.
fn initial_params(start: &Start, sizes: &[usize], perturb: f32, rng: &mut ChaCha8Rng) -> Result<MlpParams> {
    check_parameter_count(sizes)?;
    match start.initial_params() {
        Some(p) if p.sizes() != sizes => Err(Error::Incompatible(format!(
            "initial model has layer sizes {:?}, training expects {:?} (use --hidden to match)",
            p.sizes(),
            sizes
        ))),
        Some(p) if perturb > 0.0 => {
            let mut blended = MlpParams::new_random(sizes, rng);
            for (fresh, prior) in blended.tensors_mut().zip(p.tensors()) {
                for (f, &w) in fresh.iter_mut().zip(prior) {
                    *f = (1.0 - perturb) * w + perturb * *f;
                }
            }
            Ok(blended)
        }
        Some(p) => Ok(p.clone()),
        None => Ok(MlpParams::new_random(sizes, rng)),
    }
}

/// The running episode's counters, every episode's return, and the score requirement's streak.
pub(crate) struct EpisodeTracker {
    pub(crate) requirement: Option<f32>,
    pub(crate) streak: u32,
    pub(crate) requirement_step: Option<u64>,
    pub(crate) requirement_wall_s: Option<f64>,
    pub(crate) episode: u64,
    pub(crate) episodic_return: f32,
    pub(crate) length: u32,
    pub(crate) goals: u32,
    pub(crate) returns: Vec<f32>,
}

impl EpisodeTracker {
    pub(crate) fn new(requirement: Option<f32>) -> EpisodeTracker {
        EpisodeTracker {
            requirement,
            streak: 0,
            requirement_step: None,
            requirement_wall_s: None,
            episode: 0,
            episodic_return: 0.0,
            length: 0,
            goals: 0,
            returns: Vec::new(),
        }
    }

    fn record_step(&mut self, reward: f32, goal_reached: bool) {
        self.episodic_return += reward;
        self.length += 1;
        self.goals += u32::from(goal_reached);
    }

    /// Close the running episode after `global_step` env steps: update the requirement's streak
    /// (5 consecutive episodes at or above it), keep the return, start counting the next one.
    fn end_episode(&mut self, global_step: u64, step: &lfrl_sim::Step, epsilon: f32, clock: &Clock) -> EpisodeReport {
        let mut requirement_met = false;
        if let Some(req) = self.requirement {
            self.streak = if self.episodic_return >= req { self.streak + 1 } else { 0 };
            if self.streak >= REQUIREMENT_STREAK && self.requirement_step.is_none() {
                self.requirement_step = Some(global_step);
                self.requirement_wall_s = Some(clock.elapsed_s());
                requirement_met = true;
            }
        }
        let report = EpisodeReport {
            episode: self.episode,
            global_step,
            episodic_return: self.episodic_return,
            length: self.length,
            goals: self.goals,
            terminated: step.terminated,
            truncated: step.truncated,
            epsilon,
            requirement_met,
        };
        self.returns.push(self.episodic_return);
        self.episode += 1;
        self.episodic_return = 0.0;
        self.length = 0;
        self.goals = 0;
        report
    }

    /// Mean return of the last 20 episodes (NaN before the first).
    fn recent_mean_return(&self) -> f32 {
        let recent = &self.returns[self.returns.len().saturating_sub(20)..];
        if recent.is_empty() { f32::NAN } else { recent.iter().sum::<f32>() / recent.len() as f32 }
    }
}

/// `target <- tau * online + (1 - tau) * target`, in place (a deep copy when `tau == 1`).
fn sync_target(target: &mut MlpParams, online: &MlpParams, tau: f32) {
    for (t, o) in target.tensors_mut().zip(online.tensors()) {
        if tau >= 1.0 {
            t.copy_from_slice(o);
        } else {
            for (t, o) in t.iter_mut().zip(o) {
                *t = tau * o + (1.0 - tau) * *t;
            }
        }
    }
}

/// The rayon pool of `threads` threads (at least one) that runs training runs side by side.
pub(crate) fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::Threads { threads, reason: e.to_string() })
}

/// Train several private models at once on an explicit rayon pool of `threads` threads, one
/// agent per task, `observers[i]` watching `requests[i]` (the caller keeps them, to read what
/// they gathered). Each run is as deterministic as when trained alone. Results in the order of
/// `requests`.
pub fn train_parallel<O: TrainObserver + Send>(
    requests: &[TrainRequest],
    observers: &mut [O],
    threads: usize,
) -> Result<Vec<Result<TrainOutcome>>> {
    use rayon::prelude::*;
    assert_eq!(requests.len(), observers.len(), "one observer per request");
    Ok(thread_pool(threads)?.install(|| {
        requests.par_iter().zip(observers.par_iter_mut()).map(|(request, observer)| train(request, observer)).collect()
    }))
}

#[cfg(test)]
mod tests;
