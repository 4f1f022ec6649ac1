//! `lfrl fuse`

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use lfrl_fusion::{FusionConfig, FusionInput, FusionReport, Sampling, fuse_with_threads};
use lfrl_rl::ModelFile;

use crate::args::{Flags, FusionFlags, FusionSeed, Json, ModelOut, Quiet};
use crate::progress::BarObserver;

#[derive(clap::Args)]
#[command(mut_arg("out", |arg| arg.help("Output model file (the new shared model)")))]
#[command(mut_arg("json", |arg| arg.help("Print one JSON object: generation, inputs (file, mean_entropy, mean_weight, \
    mean_spread, ..), fit (r2, mse, action_agreement), seconds, out")))]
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
    #[command(flatten)]
    out: ModelOut,
    #[command(flatten)]
    fusion: FusionFlags,
    #[command(flatten)]
    seed: FusionSeed,
    /// Threads for sampling and scoring (default: all cores); the result does not depend on it.
    #[arg(long, value_name = "N", value_parser = crate::args::parse_threads)]
    threads: Option<usize>,
    #[command(flatten)]
    json: Json,
    #[command(flatten)]
    quiet: Quiet,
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
    flags: Flags,
}

/// `lfrl fuse`'s flags as a [`Job`]: every input is checked before the work starts.
fn job(args: &Args) -> Result<Job> {
    let (config, flags) = args.fusion.resolve(Some(args.seed))?;
    let mut privates = args.privates.iter().map(|path| load(path)).collect::<Result<Vec<_>>>()?;
    let shared = match &args.shared {
        Some(path) => Some(load(path)?),
        None => infer_shared(&mut privates)?,
    };
    let inferred_shared = args.shared.is_none() && shared.is_some();
    let mut warnings = check_roles(args, &privates, shared.as_ref())?;
    let generation =
        shared.as_ref().and_then(|s| s.model.meta.provenance.generation()).map_or(1, |g| g.saturating_add(1));
    if let Some(named) = named_generation(&args.out.out)
        && named != generation
    {
        warnings.push(format!(
            "--out {} is named for generation {named}, but this fusion makes generation {generation}{}",
            args.out.out.display(),
            match &shared {
                Some(s) => format!(" (the shared input {} is {}G)", s.name, generation - 1),
                None => " (there is no shared input: give the current shared model too)".to_string(),
            }
        ));
    }
    crate::output::check_replaceable("--out", &args.out.out, args.out.force, &[])?;
    Ok(Job {
        config,
        privates,
        shared,
        warnings,
        inferred_shared,
        out: args.out.out.clone(),
        threads: args.threads.unwrap_or(0),
        quiet: args.quiet.quiet,
        json: args.json.json,
        flags,
    })
}

impl Job {
    fn run(self) -> Result<()> {
        crate::interrupt::install("stopping the distillation after the current step")?;
        let mut observer = BarObserver::new(self.quiet || self.json);
        let outcome =
            fuse_with_threads(&self.privates, self.shared.as_ref(), &self.config, self.threads, &mut observer);
        observer.finish();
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
        if let Some(note) = fewer_samples_note(report, &self.config) {
            eprintln!("note: {note}");
        }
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
        let kept = averaged(report).unwrap_or_else(|| format!("the best student so far, epoch {}", report.best_epoch));
        Err(crate::interrupt::Interrupted(format!(
            "kept {} (distillation stopped after epoch {} of at most {}: {kept})",
            self.out.display(),
            report.epochs,
            self.config.max_epochs,
        ))
        .into())
    }
}

/// The student a fusion with `average_epochs` kept, in words; `None` for the best epoch's.
fn averaged(report: &FusionReport) -> Option<String> {
    match report.averaged_epochs {
        0 => None,
        1 => Some("the last student".to_string()),
        n => Some(format!("the mean of the last {n} students")),
    }
}

/// Refuse an `--out` that is one of the inputs; return warnings about an input given twice (it
/// then weighs twice), a shared model among the privates and a `--shared` model that is not one
/// (the new model's generation would not follow its lineage).
fn check_roles(args: &Args, privates: &[FusionInput], shared: Option<&FusionInput>) -> Result<Vec<String>> {
    let mut warnings = Vec::new();
    let inputs: Vec<&Path> = args.privates.iter().chain(&args.shared).map(PathBuf::as_path).collect();
    crate::run_dir::check_not_an_input("--out", &args.out.out, &inputs)?;
    let canonical: Vec<Option<PathBuf>> = inputs.iter().map(|p| std::fs::canonicalize(p).ok()).collect();
    for (i, path) in canonical.iter().enumerate() {
        if path.is_some() && canonical[..i].contains(path) {
            warnings.push(format!("{} is given twice; its scores count twice in the labels", inputs[i].display()));
        }
    }
    for private in privates {
        if crate::inputs::kind(&private.model) == Some("shared") {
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
        && crate::inputs::kind(&shared.model) != Some("shared")
    {
        warnings.push(format!(
            "--shared {} is not a fused model (kind = {}); the new model is generation 1",
            shared.name,
            crate::inputs::kind(&shared.model).unwrap_or("unknown")
        ));
    }
    Ok(warnings)
}

/// Without `--shared`: the shared model among the inputs (its lineage says so) becomes the shared
/// input. None among them: a first generation; several: an error naming them.
fn infer_shared(inputs: &mut Vec<FusionInput>) -> Result<Option<FusionInput>> {
    let shared: Vec<usize> =
        (0..inputs.len()).filter(|&i| crate::inputs::kind(&inputs[i].model) == Some("shared")).collect();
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
    Ok(FusionInput::new(path.display().to_string(), model))
}

/// Why a fusion of states labelled fewer samples than `config.samples` (`--samples`), if it
/// did: the inputs carry fewer states than its visited share wants (they were all taken), and
/// mixed sampling keeps its shares.
fn fewer_samples_note(report: &FusionReport, config: &FusionConfig) -> Option<String> {
    let asked = config.samples;
    let wanted = match report.sampling {
        Sampling::Mixed => (asked as f64 * f64::from(config.resolved_visited_fraction())).round() as usize,
        Sampling::Visited => asked,
        _ => return None,
    };
    if report.visited_samples >= wanted {
        return None;
    }
    let generated = report.samples - report.visited_samples;
    Some(format!(
        "{} samples, not the {asked} asked: the inputs carry {} states in all, so the fusion labelled \
         them all{} (keep more states with `lfrl train --keep-states N`, or lower --visited-fraction)",
        report.samples,
        report.visited_samples,
        if generated > 0 {
            format!(" and {generated} generated samples, keeping the visited share")
        } else {
            String::new()
        }
    ))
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
    } else if let Some(kept) = averaged(report) {
        format!("{} epochs ({kept}, {} steps) from {}", report.epochs, report.steps, report.init)
    } else {
        format!("{} epochs (best {}, {} steps) from {}", report.epochs, report.best_epoch, report.steps, report.init)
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
    if report.rollout_samples > 0 {
        println!(
            "on-policy: the new model drove in {} and trained on the {} states it visited there",
            report.rollout_arenas.join(", "),
            report.rollout_samples
        );
        for (round, collisions) in report.rollout_collisions.iter().enumerate() {
            let by_arena: Vec<String> =
                report.rollout_arenas.iter().zip(collisions).map(|(arena, n)| format!("{arena} {n}")).collect();
            println!("  round {}: collisions {}", round + 1, by_arena.join(", "));
        }
    }
    println!("wrote {} (generation {}) in {:.1} s", out.display(), report.generation, report.seconds);
}
