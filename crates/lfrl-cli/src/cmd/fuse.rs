//! `lfrl fuse`

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use indicatif::{ProgressBar, ProgressDrawTarget};
use lfrl_fusion::{
    FusionConfig, FusionInput, FusionObserver, FusionReport, LrSchedule, Method, Normalization, Sampling, StudentInit,
    fuse_with_threads,
};
use lfrl_rl::ModelFile;

use crate::observer::bar_style;

#[derive(clap::Args)]
pub struct Args {
    /// Models to fuse: private models (from `lfrl train`) and, if one is among them, the current
    /// shared model, which its lineage names (so `lfrl fuse dir/*.st` fuses a folder's privates
    /// onto the shared model kept beside them).
    #[arg(required = true, value_name = "MODEL.st")]
    privates: Vec<PathBuf>,
    /// The current shared model (kG); the output is then generation k + 1. Needed only to pick
    /// one when several shared models are among the inputs (the others are then fused as
    /// privates).
    #[arg(long, value_name = "FILE.st")]
    shared: Option<PathBuf>,
    /// Output model file (the new shared model).
    #[arg(long, value_name = "FILE.st")]
    out: PathBuf,
    #[command(flatten)]
    fusion: FusionFlags,
    /// Threads for sampling and scoring (default: all cores); the result does not depend on it.
    #[arg(long, value_name = "N", value_parser = super::parse_threads)]
    threads: Option<usize>,
    /// Print one JSON object: generation, inputs (file, mean_entropy, mean_weight, mean_spread, ..), fit
    /// (r2, mse, action_agreement), seconds, out.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

/// Algorithm 2's settings as flags (`lfrl fuse`, `lfrl cloud evolve`, `lfrl cloud run`).
#[derive(clap::Args, Clone, Debug)]
pub struct FusionFlags {
    /// Generated samples K [default: 50000, the paper's].
    #[arg(long, value_name = "N")]
    samples: Option<usize>,
    /// How labels weigh the models: entropy (the paper's formula (1)), uniform, fedavg
    /// (parameter averaging), variance or std (spread of the scores).
    #[arg(long, value_enum, default_value = "entropy")]
    method: Method,
    /// Samples: uniform (the paper's independent draws), scenes (scans ray-cast in random
    /// rooms), visited (the states the inputs carry: observations robots kept with `train
    /// --keep-states`, a shared model's reservoir) or mixed (visited plus uniform samples).
    #[arg(long, value_enum, default_value = "uniform")]
    sampling: Sampling,
    /// With --sampling mixed: the share of visited states among the samples, in (0, 1]
    /// [default: 0.5].
    #[arg(long, value_name = "F")]
    visited_fraction: Option<f32>,
    /// With --sampling visited or mixed: the most states the new shared model carries forward
    /// (a seeded reservoir of the visited states it was fused on) [default: 20000].
    #[arg(long, value_name = "N")]
    max_states: Option<usize>,
    /// How Q-values become the distribution of formula (1): shift (subtract the smallest score
    /// when it is negative, so non-negative scores give the paper's p = s / sum s), min-shift
    /// (always subtract it: a better fit, a worse prior) or softmax.
    #[arg(long, value_enum, default_value = "shift")]
    normalize: Normalization,
    /// Softmax temperature, in Q-value units (with --normalize softmax; default 1).
    #[arg(long, value_name = "T")]
    temperature: Option<f32>,
    /// Seed of the samples, the split and the new network.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Hidden layer sizes of the new model (default: the shared model's, else the first private's).
    #[arg(long, value_name = "H1,H2,..", value_parser = super::parse_hidden)]
    hidden: Option<super::LayerSizes>,
    /// Where the new model's training starts: random, or teacher (the parameters of the input
    /// with the largest mean weight, if it has the new model's layer sizes; else random: a
    /// better fit, a worse prior).
    #[arg(long, value_enum, default_value = "random")]
    init: StudentInit,
    /// Weight of the policy-distillation (KL) term beside the MSE; 0 trains on the paper's MSE
    /// alone. A better fit of the greedy actions; as a prior, better in some arenas and worse
    /// in others (README).
    #[arg(long, value_name = "W", default_value_t = FusionConfig::default().kl_weight)]
    kl_weight: f32,
    /// Temperature of the policy-distillation term, in Q-value units.
    #[arg(long, value_name = "T", default_value_t = FusionConfig::default().kl_temperature)]
    kl_temperature: f32,
    /// Adam learning rate (at the first epoch with --cosine).
    #[arg(long, value_name = "LR", default_value_t = FusionConfig::default().learning_rate)]
    learning_rate: f32,
    /// Most training epochs (the length of the schedule with --cosine).
    #[arg(long, value_name = "N", default_value_t = FusionConfig::default().max_epochs)]
    epochs: usize,
    /// Samples per Adam step.
    #[arg(long, value_name = "N", default_value_t = FusionConfig::default().batch_size)]
    batch_size: usize,
    /// Stop after this many epochs without a better held-out MSE (0: never).
    #[arg(long, value_name = "N", default_value_t = FusionConfig::default().patience)]
    patience: usize,
    /// Let the learning rate fall to 0 on a cosine over --epochs.
    #[arg(long)]
    cosine: bool,
}

impl FusionFlags {
    /// The fusion config of the flags, checked, and which flags set which fields (for the
    /// checks the fusion makes with the inputs); errors name the flags.
    pub fn config(&self) -> Result<(FusionConfig, super::Flags)> {
        config(self)
    }
}

fn config(args: &FusionFlags) -> Result<(FusionConfig, super::Flags)> {
    let mut config = FusionConfig {
        method: args.method,
        sampling: args.sampling,
        normalization: match (args.normalize, args.temperature) {
            (Normalization::Softmax { .. }, temperature) => {
                Normalization::Softmax { temperature: temperature.unwrap_or(1.0) }
            }
            (_, Some(_)) => bail!("--temperature needs --normalize softmax"),
            (normalization, None) => normalization,
        },
        seed: args.seed,
        hidden: args.hidden.clone(),
        init: args.init,
        kl_weight: args.kl_weight,
        kl_temperature: args.kl_temperature,
        max_epochs: args.epochs,
        learning_rate: args.learning_rate,
        batch_size: args.batch_size,
        patience: args.patience,
        lr_schedule: if args.cosine { LrSchedule::Cosine } else { LrSchedule::Constant },
        visited_fraction: args.visited_fraction,
        max_states: args.max_states,
        ..FusionConfig::default()
    };
    if args.visited_fraction.is_some() && args.sampling != Sampling::Mixed {
        bail!("--visited-fraction needs --sampling mixed");
    }
    if args.max_states.is_some() && !args.sampling.uses_states() {
        bail!("--max-states needs --sampling visited or mixed");
    }
    if let Some(samples) = args.samples {
        config.samples = samples;
    }
    // The flags with defaults are always given.
    let mut flags = super::Flags::default();
    flags.set(args.samples.is_some(), "samples", "--samples");
    flags.set(args.temperature.is_some(), "normalization.temperature", "--temperature");
    flags.set(args.hidden.is_some(), "hidden", "--hidden");
    flags.set(args.visited_fraction.is_some(), "visited_fraction", "--visited-fraction");
    flags.set(args.max_states.is_some(), "max_states", "--max-states");
    for (field, flag) in [
        ("kl_weight", "--kl-weight"),
        ("kl_temperature", "--kl-temperature"),
        ("max_epochs", "--epochs"),
        ("learning_rate", "--learning-rate"),
        ("batch_size", "--batch-size"),
        ("patience", "--patience"),
    ] {
        flags.set(true, field, flag);
    }
    config.validate().map_err(|e| flags.fusion(e))?;
    Ok((config, flags))
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// A fusion with every input read and checked.
struct Job {
    config: FusionConfig,
    privates: Vec<FusionInput>,
    shared: Option<FusionInput>,
    /// Printed after the fusion's own checks, so a refused input gets its one error line alone.
    warnings: Vec<String>,
    /// The shared input was found among the positional inputs by its lineage.
    inferred_shared: bool,
    out: PathBuf,
    /// Fusion threads (0: one per core).
    threads: usize,
    quiet: bool,
    json: bool,
    /// Names the flags in the errors of the checks `fuse` makes with the inputs (memory).
    flags: super::Flags,
}

/// `lfrl fuse`'s flags as a [`Job`]: every input is checked before the work starts.
fn job(args: &Args) -> Result<Job> {
    let (config, flags) = args.fusion.config()?;
    let mut privates = args.privates.iter().map(|path| load(path)).collect::<Result<Vec<_>>>()?;
    let shared = match &args.shared {
        Some(path) => Some(load(path)?),
        None => infer_shared(&mut privates)?,
    };
    let inferred_shared = args.shared.is_none() && shared.is_some();
    let mut warnings = check_roles(args, &privates, shared.as_ref())?;
    let generation =
        shared.as_ref().and_then(|s| s.model.meta.provenance.generation()).map_or(1, |g| g.saturating_add(1));
    if let Some(named) = named_generation(&args.out)
        && named != generation
    {
        warnings.push(format!(
            "--out {} is named for generation {named}, but this fusion makes generation {generation}{}",
            args.out.display(),
            match &shared {
                Some(s) => format!(" (the shared input {} is {}G)", s.name, generation - 1),
                None => " (there is no shared input: give the current shared model too)".to_string(),
            }
        ));
    }
    super::check_writable("--out", &args.out)?;
    Ok(Job {
        config,
        privates,
        shared,
        warnings,
        inferred_shared,
        out: args.out.clone(),
        threads: args.threads.unwrap_or(0),
        quiet: args.quiet,
        json: args.json,
        flags,
    })
}

impl Job {
    fn run(self) -> Result<()> {
        crate::interrupt::install("stopping the distillation at the end of the current epoch")?;
        let bar = ProgressBar::new(0);
        bar.set_style(bar_style());
        if self.quiet || self.json {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        let plain = crate::observer::plain_progress(self.quiet || self.json);
        let mut observer = BarObserver { bar: bar.clone(), plain: plain.then(std::time::Instant::now) };
        let outcome =
            fuse_with_threads(&self.privates, self.shared.as_ref(), &self.config, self.threads, &mut observer);
        bar.finish_and_clear();
        let mut outcome = outcome.map_err(|e| self.flags.fusion(e))?;
        let interrupted = crate::interrupt::requested();
        if interrupted {
            let epochs = outcome.report.epochs;
            outcome.model.meta.stopped_at_epoch = Some(epochs as u64);
        }
        outcome.model.save(&self.out)?;
        for warning in &self.warnings {
            eprintln!("warning: {warning}");
        }

        let report = &outcome.report;
        if self.json {
            let mut value = serde_json::to_value(report)?;
            value["out"] = serde_json::Value::String(self.out.display().to_string());
            value["shared_from_lineage"] = serde_json::Value::Bool(self.inferred_shared);
            println!("{}", serde_json::to_string_pretty(&value)?);
            return self.interrupted(interrupted, report);
        }
        print_summary(report, &self.out);
        if let Some(shared) = self.shared.as_ref().filter(|_| self.inferred_shared) {
            let generation = shared.model.meta.provenance.generation().map_or("?".to_string(), |g| g.to_string());
            println!("shared input {} ({generation}G) found among the inputs by its lineage", shared.name);
        }
        self.interrupted(interrupted, report)
    }

    /// A fusion a signal stopped ends as [`crate::interrupt::Interrupted`], naming what it kept.
    fn interrupted(&self, interrupted: bool, report: &FusionReport) -> Result<()> {
        if !interrupted {
            return Ok(());
        }
        Err(crate::interrupt::Interrupted(format!(
            "kept {} (distillation stopped after epoch {} of at most {}: the best student so far, epoch {})",
            self.out.display(),
            report.epochs,
            self.config.max_epochs,
            report.best_epoch
        ))
        .into())
    }
}

/// Refuse an `--out` that is one of the inputs; return warnings about an input given twice (it
/// then weighs twice), a shared model among the privates and a `--shared` model that is not one
/// (the new model's generation would not follow its lineage).
fn check_roles(args: &Args, privates: &[FusionInput], shared: Option<&FusionInput>) -> Result<Vec<String>> {
    let mut warnings = Vec::new();
    let inputs: Vec<&Path> = args.privates.iter().chain(&args.shared).map(PathBuf::as_path).collect();
    super::check_not_an_input("--out", &args.out, &inputs)?;
    let canonical: Vec<Option<PathBuf>> = inputs.iter().map(|p| std::fs::canonicalize(p).ok()).collect();
    for (i, path) in canonical.iter().enumerate() {
        if path.is_some() && canonical[..i].contains(path) {
            warnings.push(format!("{} is given twice; its scores count twice in the labels", inputs[i].display()));
        }
    }
    for private in privates {
        if super::kind(&private.model) == Some("shared") {
            let generation = private.model.meta.provenance.generation();
            let (this, next) = generation
                .map_or(("?".to_string(), "?".to_string()), |g| (g.to_string(), g.saturating_add(1).to_string()));
            warnings.push(format!(
                "{} is a shared model ({this}G) given as a private one; pass the current shared model with --shared so the new one is generation {next}",
                private.name
            ));
        }
    }
    if let Some(shared) = shared
        && super::kind(&shared.model) != Some("shared")
    {
        warnings.push(format!(
            "--shared {} is not a fused model (kind = {}); the new model is generation 1",
            shared.name,
            super::kind(&shared.model).unwrap_or("unknown")
        ));
    }
    Ok(warnings)
}

/// Without `--shared`: the shared model among the inputs (its lineage says so) becomes the shared
/// input. None among them: a first generation; several: an error naming them.
fn infer_shared(inputs: &mut Vec<FusionInput>) -> Result<Option<FusionInput>> {
    let shared: Vec<usize> = (0..inputs.len()).filter(|&i| super::kind(&inputs[i].model) == Some("shared")).collect();
    match shared.as_slice() {
        [] => Ok(None),
        &[one] => {
            let input = inputs.remove(one);
            if inputs.is_empty() {
                bail!(
                    "{} is a shared model ({}G) and the only input: give the private models to fuse onto it",
                    input.name,
                    input.model.meta.provenance.generation().map_or("?".to_string(), |g| g.to_string())
                );
            }
            Ok(Some(input))
        }
        many => {
            let names: Vec<String> = many
                .iter()
                .map(|&i| {
                    let g = inputs[i].model.meta.provenance.generation().map_or("?".to_string(), |g| g.to_string());
                    format!("{} ({g}G)", inputs[i].name)
                })
                .collect();
            bail!(
                "{} shared models among the inputs: {}; pick the current one with --shared (the others are then fused as privates)",
                many.len(),
                names.join(", ")
            )
        }
    }
}

/// The generation a file name such as `shared-3G.st` or `3G.st` names: digits followed by `G`,
/// neither part of a longer word.
fn named_generation(path: &Path) -> Option<u32> {
    let stem = path.file_stem()?.to_str()?;
    let bytes = stem.as_bytes();
    let mut found = None;
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i].is_ascii_digit() && (i == 0 || !bytes[i - 1].is_ascii_alphanumeric()) {
            let start = i;
            while i < bytes.len() && bytes[i].is_ascii_digit() {
                i += 1;
            }
            let ends =
                bytes.get(i).is_some_and(|&b| b == b'G') && bytes.get(i + 1).is_none_or(|b| !b.is_ascii_alphanumeric());
            if ends {
                found = stem[start..i].parse().ok();
            }
        } else {
            i += 1;
        }
    }
    found
}

fn load(path: &Path) -> Result<FusionInput> {
    let model = ModelFile::load(path)?;
    Ok(FusionInput { name: path.display().to_string(), model })
}

fn print_summary(report: &FusionReport, out: &Path) {
    let width = report.inputs.iter().map(|i| i.file.len()).max().unwrap_or(4).max(5);
    println!("{:<width$}  {:<7}  {:<8}  {:>12}  {:>11}", "input", "role", "arena", "mean_entropy", "mean_weight");
    for input in &report.inputs {
        println!(
            "{:<width$}  {:<7}  {:<8}  {:>12.4}  {:>11.4}",
            input.file, input.role, input.arena, input.mean_entropy, input.mean_weight
        );
    }
    let fit = &report.fit;
    println!(
        "fit on {} held-out of {} samples: R^2 {:.4}, MSE {:.4}, action agreement {:.1}%, mean regret {:.4}",
        report.held_out,
        report.samples,
        fit.r2,
        fit.mse,
        100.0 * fit.action_agreement,
        fit.mean_regret
    );
    let training = if report.epochs == 0 {
        "parameters averaged".to_string()
    } else {
        format!("{} epochs (best {}) from {}", report.epochs, report.best_epoch, report.init)
    };
    println!(
        "method {}, sampling {}, hidden {:?}, {training}",
        report.method.name(),
        report.sampling.name(),
        report.hidden
    );
    if report.sampling.uses_states() {
        println!(
            "{} of the samples are visited states; the new model carries {} states",
            report.visited_samples, report.states_kept
        );
    }
    println!("wrote {} (generation {}) in {:.1} s", out.display(), report.generation, report.seconds);
}

/// Stages and epochs on one progress bar; without a terminal, plain lines instead.
pub struct BarObserver {
    pub bar: ProgressBar,
    /// Plain lines (stderr is not a terminal): when the last one was printed.
    pub plain: Option<std::time::Instant>,
}

impl BarObserver {
    /// A plain line, at most every [`crate::observer::PLAIN_INTERVAL`] unless `now`.
    fn plain_line(&mut self, now: bool) {
        let Some(last) = self.plain else { return };
        if !now && last.elapsed() < crate::observer::PLAIN_INTERVAL {
            return;
        }
        let (done, total) = (self.bar.position(), self.bar.length().unwrap_or(0).max(1));
        let message = self.bar.message();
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
}
