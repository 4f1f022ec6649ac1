//! Ctrl-C and SIGTERM for the long commands: the first signal asks the work to stop where it can
//! keep what it did (training: at the end of the current step; the model, the episode log and the
//! summary are written), the second exits at once with 130. Every file is written to a temporary
//! name and renamed, so neither leaves a half-written one.

use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result};

/// Signals received.
static SIGNALS: AtomicUsize = AtomicUsize::new(0);

/// Set by the first signal, for the libraries' loops that check it inside long steps (a
/// fusion epoch).
static STOP: std::sync::LazyLock<std::sync::Arc<std::sync::atomic::AtomicBool>> =
    std::sync::LazyLock::new(Default::default);

/// The flag the first signal sets.
pub fn flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    STOP.clone()
}

/// The exit code of a command stopped by a signal (128 + SIGINT), as shells report Ctrl-C.
pub const EXIT_CODE: u8 = 130;

/// The error a stopped command ends with: what was kept, for the message; `main` exits with
/// [`EXIT_CODE`].
#[derive(Debug)]
pub struct Interrupted(pub String);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "interrupted: {}", self.0)
    }
}

impl std::error::Error for Interrupted {}

/// Installs the handler; `what` says what the first signal does ("stopping training at the end
/// of the current step").
pub fn install(what: &'static str) -> Result<()> {
    ctrlc::set_handler(move || {
        if SIGNALS.fetch_add(1, Ordering::SeqCst) >= 1 {
            eprintln!("second interrupt: exiting now");
            std::process::exit(i32::from(EXIT_CODE));
        }
        STOP.store(true, Ordering::SeqCst);
        eprintln!("interrupt: {what}, keeping what is done (again to exit now)");
    })
    .context("cannot install the Ctrl-C handler")
}

/// A first signal has come.
pub fn requested() -> bool {
    SIGNALS.load(Ordering::Relaxed) > 0
}
