//! One module per subcommand. Each stands on the shared modules beside `cmd/` (`args`,
//! `training`, `inputs`, `run_dir`, `store_input`, `progress`, ..), never on another
//! subcommand.

pub mod arenas;
pub mod bench;
pub mod cloud;
pub mod download;
pub mod eval;
pub mod fuse;
pub mod inspect;
pub mod lifelong;
pub mod plot;
pub mod reproduce;
pub mod rollout;
pub mod train;
pub mod transfer;
pub mod upload;

// The shared helpers under their old names, for the experiment commands (`experiment.rs`,
// `lifelong.rs`, `reproduce.rs`, `plot.rs`) that still call them as `super::..`.
pub use crate::args::{Flags, parse_threads};
pub use crate::inputs::{count, kind, load_arena, load_model};
pub use crate::output::{check_writable, write_atomic};
pub use crate::run_dir::{check_fresh_folder, fresh_run_dir};
