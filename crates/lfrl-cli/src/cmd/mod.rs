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
pub mod robot;
pub mod rollout;
pub mod train;
pub mod transfer;
pub mod upload;
