//! Pictures of LFRL arenas seen from above, drawn with plotters on any backend: the arena as
//! its file describes it (`lfrl arenas --render`), or a live frame of an [`Env`] (the robot,
//! its scan and the current goal: the Python package's `render_mode="rgb_array"`). One drawing
//! serves both, so a frame is the CLI's picture with the episode's state on it.
//!
//! ```
//! use lfrl_render::ArenaPicture;
//! use lfrl_sim::{ArenaSpec, Env, SimConfig};
//!
//! let mut env = Env::new(ArenaSpec::load("env2")?, SimConfig::default())?;
//! env.reset(Some(0));
//! env.step(2);
//! let picture = ArenaPicture::live(&env);
//! let rgb = picture.rgb()?; // height x width x 3 bytes, row by row
//! let (width, height) = picture.size();
//! assert_eq!(rgb.len(), (width * height * 3) as usize);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! Text uses the bundled DejaVu Sans (`assets/DejaVuSans.ttf`), registered by
//! [`register_fonts`], so a picture looks the same on a machine without system fonts; every
//! picture of the workspace draws in the one style of [`style`].

#![warn(missing_docs)]

use std::sync::Once;

use plotters::prelude::*;

pub use self::arena::{ArenaPicture, Frame};

mod arena;
pub mod style;

#[cfg(doc)]
use lfrl_sim::Env;

/// A drawing error (plotters' errors are generic over the backend; this keeps their text).
#[derive(Debug, thiserror::Error)]
#[error("cannot draw the picture: {0}")]
pub struct Error(pub String);

/// A plotters drawing error as an [`Error`].
pub fn drawing<E: std::fmt::Display>(error: E) -> Error {
    Error(error.to_string())
}

/// DejaVu Sans 2.37 (Debian `fonts-dejavu-core`; licence in `assets/DejaVuSans-LICENSE`).
static DEJAVU_SANS: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the bundled font under [`style::FONT`] (once per process); every drawing of this
/// crate calls it, and so must any other picture that uses [`style::text`].
pub fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font(style::FONT, FontStyle::Normal, DEJAVU_SANS).is_err() {
            panic!("the bundled DejaVuSans.ttf is a valid font");
        }
    });
}
