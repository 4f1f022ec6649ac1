//! End-to-end tests of the `lfrl` binary, run as a user would: one test binary (as ripgrep's
//! `tests/tests.rs`), one module per area, small helpers in `util`.

mod util;

mod admission;
mod cli;
mod cloud;
mod docs;
mod evolve;
mod experiments;
mod fuse;
mod hardening;
mod hardening_store;
mod house;
mod live;
mod load;
mod mcap;
mod metrics;
mod office;
mod pictures;
mod plot;
mod reference;
mod resume;
mod retention;
mod shards;
mod signing;
mod tensorboard;
mod viewer_schema;
