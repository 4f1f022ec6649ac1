//! The paper's experiments as a library: the lifelong loop of Fig. 6 ([`lifelong`]), run
//! through one model store per seed as Algorithm 1 runs it, the retention evaluation of its
//! generations ([`retention`]), Table 1 ([`table1`]) and Fig. 8 ([`transfer`]). Each returns
//! typed results: runs tagged with their [`Approach`], what a stop request left out
//! ([`Partial`]). The rows of the CSV files they fill ([`rows`]) and the `manifest.json` of an
//! experiment folder ([`manifest`]) are defined here once, for the writer and every reader.
//!
//! Nothing here prints or knows flags: progress goes to an [`Observer`], which also says when
//! to stop (a Ctrl-C handler sets what it reads). The numbers do not depend on the thread
//! count (wall times aside).
//!
//! ```no_run
//! use lfrl_lab::{Approach, Settings, Silent, lifelong};
//! let plan = lifelong::Plan {
//!     envs: ["env1", "env2"].iter().map(|n| lfrl_sim::ArenaSpec::builtin(n).unwrap()).collect(),
//!     seeds: vec![1],
//!     robots: 1,
//!     settings: Settings::new(2_000, lfrl_fusion::FusionConfig::default(), None),
//!     store: "runs/ll/store".into(),
//!     models_dir: "runs/ll/models".into(),
//! };
//! let result = lifelong::run(&plan, &Silent)?;
//! assert!(result.generic.iter().all(|r| r.approach == Approach::Generic));
//! let csv = lfrl_lab::rows::to_csv(result.runs().map(lfrl_lab::rows::LifelongRow::of))?;
//! assert!(csv.starts_with(b"arena,approach,seed,"));
//! # Ok::<(), lfrl_lab::Error>(())
//! ```

#![warn(missing_docs)]

pub use crate::approach::{Approach, UnknownApproach};
pub use crate::batch::run_batch;
pub use crate::error::{Error, Result};
pub use crate::observer::{Observer, Silent};
pub use crate::partial::Partial;
pub use crate::recipe::{Recipe, UnknownRecipe};
pub use crate::runs::{Run, RunResult, Settings, mean, mean_std};
pub use crate::seeds::{MAX_ROBOTS, MAX_SEEDS, SeedsError, seeds};

pub mod lifelong;
pub mod manifest;
pub mod retention;
pub mod rows;
pub mod shards;
pub mod table1;
pub mod transfer;

mod approach;
mod batch;
mod error;
mod observer;
mod partial;
mod recipe;
mod runs;
mod seeds;

/// What a table's cell of no runs says: only a run a stop request cut short leaves one.
pub const NOT_RUN: &str = "not run";
