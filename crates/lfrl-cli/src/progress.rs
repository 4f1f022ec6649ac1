//! Progress bars of the commands that fuse: [`BarObserver`], a fusion's stages and epochs on
//! one bar (`fuse`, `cloud evolve|run`).

use indicatif::ProgressBar;
use lfrl_fusion::FusionObserver;

/// Stages and epochs on one progress bar; without a terminal, plain lines instead.
pub struct BarObserver {
    pub bar: ProgressBar,
    /// Plain lines (stderr is not a terminal): when the last one was printed.
    pub plain: Option<std::time::Instant>,
}

impl BarObserver {
    /// A bar on stderr, hidden when `quiet`; plain lines instead when stderr is no terminal.
    pub fn new(quiet: bool) -> BarObserver {
        let bar = ProgressBar::new(0);
        bar.set_style(crate::observer::bar_style());
        if quiet {
            bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        let plain = crate::observer::plain_progress(quiet).then(std::time::Instant::now);
        BarObserver { bar, plain }
    }

    /// Clear the bar (the work is done).
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }

    /// A plain line, at most every [`crate::observer::PLAIN_INTERVAL`] unless `now`.
    fn plain_line(&mut self, now: bool) {
        let Some(last) = self.plain else { return };
        if !now && last.elapsed() < crate::observer::PLAIN_INTERVAL {
            return;
        }
        let (done, total) = (self.bar.position(), self.bar.length().unwrap_or(0).max(1));
        let message = self.bar.message();
        if done == 0 {
            // Nothing done yet: no rate to tell the time left by.
            eprintln!("fuse: {} (0 of {total})", self.bar.prefix());
            self.plain = Some(std::time::Instant::now());
            return;
        }
        eprintln!(
            "fuse: {} {}% ({done} of {total}), ETA {}{}{message}",
            self.bar.prefix(),
            (100 * done / total).min(100),
            crate::observer::short_duration(self.bar.eta()),
            if message.is_empty() { "" } else { ": " },
        );
        self.plain = Some(std::time::Instant::now());
    }
}

impl FusionObserver for BarObserver {
    fn on_stage(&mut self, stage: &str, total: u64) {
        self.bar.set_prefix(stage.to_string());
        self.bar.set_length(total);
        self.bar.set_position(0);
        self.bar.set_message("");
        self.bar.reset_eta();
        self.plain_line(true);
    }

    fn on_progress(&mut self, done: u64) {
        self.bar.set_position(done);
        self.plain_line(false);
    }

    fn on_epoch(&mut self, epoch: usize, train_mse: f64, val_mse: f64) {
        self.bar.set_message(format!("epoch {epoch}  train MSE {train_mse:.3e}  val MSE {val_mse:.3e}"));
        self.plain_line(false);
    }

    fn stop_requested(&mut self) -> bool {
        crate::interrupt::requested()
    }

    fn stop_flag(&self) -> Option<std::sync::Arc<std::sync::atomic::AtomicBool>> {
        Some(crate::interrupt::flag())
    }
}
