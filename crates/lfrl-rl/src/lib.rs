//! Deep Q-learning for the LFRL navigation arenas: Q-networks, the DQN loop, evaluation and
//! model files.
//!
//! ```no_run
//! use lfrl_rl::{DqnConfig, NoObserver, TrainRequest, train};
//! use lfrl_sim::{ArenaSpec, SimConfig};
//!
//! let request = TrainRequest {
//!     arena: ArenaSpec::builtin("env1").unwrap(),
//!     sim: SimConfig::default(),
//!     dqn: DqnConfig { total_timesteps: 20_000, ..DqnConfig::default() },
//!     seed: 1,
//!     init: None,
//!     init_name: None,
//!     features: None,
//!     features_name: None,
//! };
//! let outcome = train(&request, &mut NoObserver).unwrap();
//! outcome.model.save("env1.st".as_ref()).unwrap();
//! ```

pub use crate::dqn::{
    Backend, DqnConfig, EpisodeReport, EpsilonSchedule, MAX_BATCH, MAX_REPLAY, MetricsReport, NoObserver,
    REQUIREMENT_STREAK, TrainObserver, TrainOutcome, TrainRequest, linear_schedule, train, train_parallel,
};
pub use crate::error::{Error, Result};
pub use crate::eval::{EvalConfig, EvalReport, GreedyPolicy, evaluate};
pub use crate::model_file::{ActionSpec, ModelFile, ModelMeta, ObsSpec};
pub use crate::obs::{ObsScaler, action_spec, obs_spec};
pub use crate::qfunction::{FeatureExtractor, QFunction};

pub mod network;

mod dqn;
mod error;
mod eval;
mod model_file;
mod obs;
mod qfunction;
mod replay;

pub use crate::replay::{Batch, ReplayBuffer};
