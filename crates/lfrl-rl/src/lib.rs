//! Deep Q-learning for the LFRL navigation arenas: Q-networks, the DQN loop, evaluation and
//! model files.
//!
//! Train a private model in stage 1, save it, load it back and evaluate it greedily (what `lfrl
//! train --env env1` and `lfrl eval` do):
//!
//! ```
//! use lfrl_rl::{DqnConfig, EvalConfig, ModelFile, NoObserver, Start, TrainRequest, evaluate, train};
//! use lfrl_sim::{ArenaSpec, SimConfig};
//!
//! let arena = ArenaSpec::builtin("env1").unwrap();
//! let request = TrainRequest {
//!     arena: arena.clone(),
//!     sim: SimConfig::default(),
//!     dqn: DqnConfig { total_timesteps: 5_000, ..DqnConfig::default() },
//!     seed: 1,
//!     start: Start::Scratch,
//! };
//! let outcome = train(&request, &mut NoObserver)?;
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("env1.st");
//! outcome.model.save(&path)?;
//! let model = ModelFile::load(&path)?;
//! assert_eq!(model.params, outcome.model.params, "a model file keeps every parameter, bit for bit");
//!
//! let episodes = EvalConfig { episodes: 10, score_episodes: 2, seed: 0 };
//! let report = evaluate(&model, &arena, &SimConfig::default(), &episodes)?;
//! println!("success {:.2}, SPL {:.2}, score {:.0}", report.success_rate, report.spl, report.mean_score);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub use crate::checkpoint::{
    MAX_STATE_FILE_BYTES, STATE_FORMAT, STATE_FORMAT_VERSION, TrainState, resume, resume_parallel,
};
pub use crate::dqn::{
    Backend, Checkpoint, DEFAULT_KEEP_STATES, DqnConfig, EpisodeReport, EpsilonSchedule, GoalCurriculum, MAX_BATCH,
    MAX_HISTORY, MAX_KEEP_STATES, MAX_REPLAY_BYTES, MAX_SANE_Q, MetricsReport, NoObserver, REQUIREMENT_STREAK,
    STATES_STREAM, Start, TdLoss, TdStats, TrainObserver, TrainOutcome, TrainRequest, linear_schedule, train,
    train_parallel, train_with_inverted_rewards,
};
pub use crate::error::{Error, Result, human_bytes};
pub use crate::eval::{
    EvalConfig, EvalJob, EvalObserver, EvalReport, GreedyPolicy, SCORE_SEED_OFFSET, evaluate, evaluate_observed,
    evaluate_parallel,
};
pub use crate::model_file::{
    MAX_HEADER_BYTES, MAX_MODEL_FILE_BYTES, MAX_STATE_VALUES, ModelBuilder, ModelFile, ModelMeta, STATES_TENSOR,
    StateArena,
};
pub use crate::network::parse_hidden;
pub use crate::obs::{
    ActionSpec, OBS_LAYOUT, ObsHistory, ObsScaler, ObsSpec, WAYPOINT_LAYOUT, action_spec, describe_spec, obs_spec,
    with_history,
};
pub use crate::provenance::{FitReport, FusedInput, InputRole, PrivateOrigin, Provenance, SharedOrigin};
pub use crate::qfunction::{FeatureExtractor, QFunction};

pub mod network;
pub mod provenance;

mod checkpoint;
mod config;
mod dqn;
mod error;
mod eval;
mod model_file;
mod obs;
mod observer;
mod qfunction;
mod recurrent;
mod replay;
mod td;
mod tensors;
mod transfer;

pub use crate::recurrent::{MAX_RECURRENT_UNITS, MAX_SEQUENCE, RecurrentConfig};
pub use crate::replay::priority::PrioritizedConfig;
pub use crate::replay::{Batch, ReplayBuffer, StateLog};
pub use crate::transfer::{JUMPSTART_MAX_STAGE_EPISODES, JUMPSTART_WINDOW, TransferConfig};
