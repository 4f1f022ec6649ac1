//! One progress bar over every environment step and fusion of an experiment: the
//! [`lfrl_lab::Observer`] of `lfrl lifelong` and `lfrl reproduce`.

use std::io::IsTerminal;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use indicatif::{HumanCount, ProgressBar, ProgressDrawTarget, ProgressStyle};
use lfrl_cloud::Published;
use lfrl_fusion::FusionConfig;
use lfrl_lab::{Approach, Run, RunResult};
use lfrl_rl::{DqnConfig, EpisodeReport, MetricsReport, TrainObserver};
use lfrl_sim::ArenaSpec;

use crate::inputs::count;

/// One progress bar over every environment step and fusion of an experiment, with an ETA.
///
/// The bar counts work in env steps: a run's steps as it takes them, and each fusion epoch as
/// [`fusion_epoch_work`] steps. So the bar moves and the ETA holds while the models distil
/// (it counted env steps alone, and showed ETAs of days while the generations fused).
pub struct Progress {
    bar: ProgressBar,
    /// Env steps and fusions done and planned, for the plain line.
    counts: Arc<Counts>,
    /// Env steps one fusion epoch counts for.
    epoch_work: u64,
    /// Epochs a fusion has at most (its share of the bar until it ends).
    max_epochs: u64,
    /// When stderr is not a terminal (nohup, CI logs), where the bar draws nothing: a thread
    /// that prints a plain progress line every [`PLAIN_INTERVAL`], stopped by `finish`.
    plain: Option<(Arc<AtomicBool>, std::thread::JoinHandle<()>)>,
}

/// What an experiment's work is made of.
#[derive(Default)]
struct Counts {
    env_done: AtomicU64,
    env_total: AtomicU64,
    fusions_done: AtomicU64,
    fusions_total: u64,
}

/// The env steps a fusion epoch counts for on the progress bar: its Adam steps over the
/// training samples, at the cost of DQN steps (one simulator step and one update of batch 64
/// each): 1/128 step per sample, the measured ratio of docs/results.md, scaled by the student's
/// parameters against the default 64-64 network's.
pub fn fusion_epoch_work(config: &FusionConfig) -> u64 {
    use lfrl_rl::network::{layer_sizes, parameter_count};
    let dqn_hidden = DqnConfig::default().hidden;
    let hidden = config.hidden.as_deref().unwrap_or(&dqn_hidden);
    let (n_in, n_out) = (lfrl_sim::OBS_DIM, lfrl_sim::N_ACTIONS);
    let ratio = parameter_count(&layer_sizes(n_in, hidden, n_out)) as f64
        / parameter_count(&layer_sizes(n_in, &dqn_hidden, n_out)) as f64;
    let n_train = config.samples - config.held_out();
    (n_train as f64 / 128.0 * ratio).round().max(1.0) as u64
}

/// How often a plain progress line is printed when stderr is not a terminal.
const PLAIN_INTERVAL: Duration = Duration::from_secs(30);

impl Progress {
    /// A bar over `total_steps` env steps and `fusions` fusions with `fusion`'s settings.
    pub fn new(total_steps: u64, fusions: u64, fusion: &FusionConfig, quiet: bool) -> Progress {
        let (epoch_work, max_epochs) = (fusion_epoch_work(fusion), fusion.max_epochs as u64);
        let counts =
            Arc::new(Counts { env_total: AtomicU64::new(total_steps), fusions_total: fusions, ..Counts::default() });
        let bar = ProgressBar::new(total_steps + fusions * max_epochs * epoch_work);
        let plain_mode = !quiet && !std::io::stderr().is_terminal();
        if quiet || plain_mode {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>10} [{bar:28.cyan/blue}] {percent:>3}% {elapsed:>4} ETA {eta:>4}  {msg}",
            )
            .expect("valid progress template")
            .progress_chars("=> "),
        );
        bar.enable_steady_tick(Duration::from_millis(500));
        let plain = plain_mode.then(|| {
            let done = Arc::new(AtomicBool::new(false));
            let (bar, stop, counts) = (bar.clone(), done.clone(), counts.clone());
            let handle = std::thread::spawn(move || {
                let mut last = Instant::now();
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(200));
                    if last.elapsed() >= PLAIN_INTERVAL {
                        last = Instant::now();
                        eprintln!("{}", plain_line(&bar, &counts));
                    }
                }
            });
            (done, handle)
        });
        Progress { bar, counts, epoch_work, max_epochs, plain }
    }

    /// A run stopped `unused` steps before its budget.
    fn drop_env_steps(&self, unused: u64) {
        self.counts.env_total.fetch_sub(unused, Ordering::Relaxed);
        self.bar.set_length(self.bar.length().unwrap_or(0).saturating_sub(unused));
    }

    /// A fusion ended after `epochs` epochs: its unused epochs leave the bar.
    fn fusion_done(&self, epochs: u64) {
        self.counts.fusions_done.fetch_add(1, Ordering::Relaxed);
        let unused = self.max_epochs.saturating_sub(epochs) * self.epoch_work;
        self.bar.set_length(self.bar.length().unwrap_or(0).saturating_sub(unused));
    }

    pub fn stage(&self, prefix: &str, message: String) {
        self.bar.set_prefix(prefix.to_string());
        if self.plain.is_some() {
            eprintln!("{prefix}: {message}");
        }
        self.bar.set_message(message);
    }

    /// A line above the bar (on stderr when there is no bar to draw; dropped with `--quiet`).
    pub fn println(&self, line: String) {
        if self.plain.is_some() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
        if let Some((done, _)) = &self.plain {
            done.store(true, Ordering::Relaxed);
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some((done, handle)) = self.plain.take() {
            done.store(true, Ordering::Relaxed);
            let _ = handle.join();
        }
    }
}

/// `table1 41% (1,230,000 of 3,000,000 env steps, 12 of 12 fusions), 3m 05s elapsed, ETA 4m 27s: ..`.
fn plain_line(bar: &ProgressBar, counts: &Counts) -> String {
    let (done, total) = (bar.position(), bar.length().unwrap_or(0).max(1));
    let fusions = match counts.fusions_total {
        0 => String::new(),
        n => format!(", {} of {n} fusions", counts.fusions_done.load(Ordering::Relaxed)),
    };
    format!(
        "{} {}% ({} of {} env steps{fusions}), {} elapsed, ETA {}: {}",
        bar.prefix(),
        (100 * done / total).min(100),
        HumanCount(counts.env_done.load(Ordering::Relaxed)),
        HumanCount(counts.env_total.load(Ordering::Relaxed)),
        crate::observer::short_duration(bar.elapsed()),
        crate::observer::short_duration(bar.eta()),
        bar.message()
    )
}

/// Counts a run's steps into the shared bar.
struct StepCounter {
    bar: ProgressBar,
    counts: Arc<Counts>,
    counted: u64,
    /// `lfrl in env2 (seed 1, robot 0)`, for its warning.
    name: String,
    warned: bool,
}

impl StepCounter {
    fn advance(&mut self, global_step: u64) {
        if global_step > self.counted {
            let steps = global_step - self.counted;
            self.counts.env_done.fetch_add(steps, Ordering::Relaxed);
            self.bar.inc(steps);
            self.counted = global_step;
        }
    }
}

impl TrainObserver for StepCounter {
    fn on_episode_end(&mut self, r: &EpisodeReport) {
        self.advance(r.global_step);
    }
    fn on_metrics(&mut self, m: &MetricsReport) {
        crate::observer::warn_once(&mut self.warned, &self.bar, &self.name, m);
        self.advance(m.global_step);
    }
}

impl lfrl_lab::Observer for Progress {
    fn run_observer(&self, run: &Run) -> Box<dyn TrainObserver + Send + '_> {
        Box::new(StepCounter {
            bar: self.bar.clone(),
            counts: self.counts.clone(),
            counted: 0,
            name: run.name(),
            warned: false,
        })
    }

    fn on_run_end(&self, result: &RunResult) {
        // A run that stopped early leaves steps the bar counted on.
        if result.outcome.env_steps < result.budget {
            self.drop_env_steps(result.budget - result.outcome.env_steps);
        }
        if !result.stopped {
            self.println(format!("finished {}", run_line(result)));
        }
    }

    fn stop_requested(&self) -> bool {
        crate::interrupt::requested()
    }

    fn on_batch(&self, runs: &[Run]) {
        let mut arenas: Vec<&str> = Vec::new();
        let mut seeds: Vec<u64> = Vec::new();
        for run in runs {
            if !arenas.contains(&run.request.arena.name.as_str()) {
                arenas.push(&run.request.arena.name);
            }
            if !seeds.contains(&run.seed) {
                seeds.push(run.seed);
            }
        }
        if runs.iter().any(|r| Approach::TRANSFER[1..].contains(&r.approach)) {
            // Fig. 8: one test arena.
            let message = format!("{} runs: scratch, params, features x {}", runs.len(), count(seeds.len(), "seed"));
            self.stage(&arenas.join(", "), message);
        } else {
            self.stage("tests", format!("{} transfer runs in {}", runs.len(), arenas.join(", ")));
        }
    }

    fn on_round(&self, arena: &ArenaSpec, generic: usize, lfrl: usize) {
        self.stage(&arena.name, format!("training {} ({generic} generic, {lfrl} lfrl)", count(generic + lfrl, "run")));
    }

    fn on_evolve(&self, generation: u32, stores: usize) {
        self.stage(&format!("{generation}G"), format!("fusing {}", count(stores, "shared model")));
    }

    fn on_fusion_epoch(&self, _seed: u64, _epoch: usize, _train_mse: f64, _val_mse: f64) {
        self.bar.inc(self.epoch_work);
    }

    fn on_published(&self, _seed: u64, published: &Published, saved: &Path) {
        let report = &published.report;
        self.fusion_done(report.epochs as u64);
        self.println(format!(
            "fused {} (generation {}): R2 {:.3}, action agreement {:.1}%, {:.1} s",
            saved.display(),
            report.generation,
            report.fit.r2,
            100.0 * report.fit.action_agreement,
            report.seconds
        ));
    }
}

/// `generic in env1 (seed 1, robot 0): 1,200 steps, requirement met at step 900, mean return 812`.
pub fn run_line(r: &RunResult) -> String {
    let requirement = match r.steps_to_requirement() {
        Some(step) => format!("requirement met at step {}", HumanCount(step)),
        None => "requirement not met".to_string(),
    };
    let mean = r.mean_return().map_or(String::new(), |m| format!(", mean return {m:.0}"));
    format!("{}: {} steps, {requirement}{mean}", r.name(), HumanCount(r.outcome.env_steps))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fusion_epochs_count_on_the_bar_and_unused_ones_leave_it() {
        let fusion = FusionConfig::default();
        // 45,000 training samples at 1/128 step each, for the default 64-64 student.
        assert_eq!(fusion_epoch_work(&fusion), 352);
        let wide = FusionConfig { hidden: Some(vec![128, 128]), ..FusionConfig::default() };
        assert!(fusion_epoch_work(&wide) > 3 * 352, "a wider student counts for more");

        let progress = Progress::new(1000, 2, &fusion, true);
        assert_eq!(progress.bar.length(), Some(1000 + 2 * 500 * 352));
        for epoch in 1..=300 {
            lfrl_lab::Observer::on_fusion_epoch(&progress, 1, epoch, 0.0, 0.0);
        }
        progress.fusion_done(300);
        assert_eq!(progress.bar.position(), 300 * 352);
        assert_eq!(progress.bar.length(), Some(1000 + 500 * 352 + 300 * 352), "200 unused epochs leave the bar");
        progress.drop_env_steps(400);
        assert_eq!(progress.bar.length(), Some(600 + 800 * 352));
        let line = plain_line(&progress.bar, &progress.counts);
        assert!(line.contains("(0 of 600 env steps, 1 of 2 fusions)"), "{line}");
        let no_fusions = Progress::new(1000, 0, &fusion, true);
        let line = plain_line(&no_fusions.bar, &no_fusions.counts);
        assert!(line.contains("(0 of 1,000 env steps)"), "{line}");
    }
}
