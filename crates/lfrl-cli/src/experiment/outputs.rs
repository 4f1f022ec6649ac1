//! The lifelong loop's files, written by `lfrl lifelong` and by the loop `lfrl reproduce` runs
//! first: `lifelong.csv`, `curves.csv`, `fusion.csv`, `settings.json`, `lifelong.md` and
//! `curves.png` (Fig. 6).

use std::path::Path;

use anyhow::{Context, Result};
use lfrl_lab::lifelong::{Lifelong, Plan};
use lfrl_lab::rows::{CURVES_CSV, CurveRow, FUSION_CSV, FusionRow, LIFELONG_CSV, LifelongRow};
use lfrl_lab::{Partial, RunResult, Settings};
use lfrl_sim::ArenaSpec;

use crate::inputs::count;
use crate::output::write_atomic;
use crate::plot::experiments::curves_picture;
use crate::plot::{self, Format};

/// The files [`write_lifelong_outputs`] and [`write_curves_picture`] write.
pub const LIFELONG_FILES: [&str; 6] =
    [LIFELONG_CSV, CURVES_CSV, FUSION_CSV, "settings.json", "lifelong.md", "curves.png"];

/// Write `lifelong.csv`, `curves.csv`, `fusion.csv`, `settings.json` and `lifelong.md` of
/// `plan`'s `result`, the Markdown labelled with what `partial` left out; return the Markdown
/// (`curves.png` is drawn by [`write_curves_picture`]).
pub fn write_lifelong_outputs(dir: &Path, result: &Lifelong, plan: &Plan, partial: Option<&Partial>) -> Result<String> {
    let settings = &plan.settings;
    super::write_rows(&dir.join(LIFELONG_CSV), result.runs().map(LifelongRow::of))?;
    super::write_rows(&dir.join(CURVES_CSV), result.runs().flat_map(CurveRow::of))?;
    let fusions = result.chains.iter().flat_map(|chain| {
        chain.generations.iter().map(|g| FusionRow::of(chain.seed, &g.published.report, &g.saved, g.stopped_at_epoch))
    });
    super::write_rows(&dir.join(FUSION_CSV), fusions)?;
    write_atomic(&dir.join("settings.json"), serde_json::to_string_pretty(settings)?.as_bytes())?;

    let md = markdown(result, &plan.envs, settings, partial);
    write_atomic(&dir.join("lifelong.md"), md.as_bytes())?;
    Ok(md)
}

/// Draw `curves.csv` as the paper's Fig. 6 into `path` (PNG): a panel per arena of `envs`, in
/// their order, generic in blue and LFRL in red; the title says what `partial` left out.
pub fn write_curves_picture(
    path: &Path,
    result: &Lifelong,
    envs: &[ArenaSpec],
    budget: u64,
    partial: Option<&Partial>,
) -> Result<()> {
    let arenas: Vec<(String, Option<f32>)> = envs.iter().map(|a| (a.name.clone(), a.score_requirement)).collect();
    let runs = result.generic.iter().chain(&result.lfrl).map(|r| (r.approach, r.arena.as_str(), r.curve.as_slice()));
    let mut picture = curves_picture(&arenas, budget, result.chains.len(), runs);
    if let Some(partial) = partial {
        picture.title = partial.title(&picture.title);
    }
    let bytes = plot::render(&picture, Format::Png).context("cannot draw curves.png")?;
    write_atomic(path, &bytes)
}

/// `lifelong.md`: a row per arena of `envs` (those a signal left out say "not run").
fn markdown(result: &Lifelong, envs: &[ArenaSpec], settings: &Settings, partial: Option<&Partial>) -> String {
    let mut arenas: Vec<&str> = Vec::new();
    for arena in envs {
        if !arenas.contains(&arena.name.as_str()) {
            arenas.push(&arena.name);
        }
    }
    let n_seeds = result.chains.len();
    let mut md = format!(
        "# Lifelong learning (the paper's Fig. 6)\n\n{}{}, {} environment steps per run; mean ± std over seeds \
         (and robots). LFRL trains each arena from the previous generation's shared model (parameter transfer, \
         {}); generic trains each from scratch; every run learns with {}-step TD targets.\n\n\
         | arena | start | steps to requirement, LFRL | generic | wall s, LFRL | generic | mean return, LFRL | generic |\n\
         |---|---|---|---|---|---|---|---|\n",
        partial.map_or(String::new(), Partial::markdown),
        count(n_seeds, "seed"),
        settings.dqn.total_timesteps,
        settings.recipe.describe_transfer(),
        settings.dqn.n_step
    );
    for (k, arena) in arenas.iter().enumerate() {
        let lfrl: Vec<&RunResult> = result.lfrl.iter().filter(|r| r.arena == *arena).collect();
        let generic: Vec<&RunResult> = result.generic.iter().filter(|r| r.arena == *arena).collect();
        let start = if k == 0 { "scratch".to_string() } else { format!("{k}G") };
        let wall = |runs: &[&RunResult]| {
            if runs.is_empty() {
                return lfrl_lab::NOT_RUN.to_string();
            }
            let v: Vec<f64> = runs.iter().filter_map(|r| r.outcome.requirement_wall_s).collect();
            lfrl_lab::mean_std(&v)
                .map_or("-".into(), |(m, s)| format!("{m:.1}{}", super::plus_minus(v.len(), format!("{s:.1}"))))
        };
        md.push_str(&format!(
            "| {arena} | {start} | {} | {} | {} | {} | {} | {} |\n",
            super::steps_cell(&lfrl),
            super::steps_cell(&generic),
            wall(&lfrl),
            wall(&generic),
            super::value_cell(&lfrl, RunResult::mean_return),
            super::value_cell(&generic, RunResult::mean_return),
        ));
    }
    md.push_str("\nFusion (per seed): ");
    let fits: Vec<String> = result
        .chains
        .iter()
        .flat_map(|c| c.generations.iter().map(move |g| (c.seed, g)))
        .map(|(seed, g)| {
            let f = &g.published;
            let stopped = g
                .stopped_at_epoch
                .map_or(String::new(), |e| format!(" (stopped by a signal after epoch {e}: the best student so far)"));
            format!(
                "s{seed} {}G R2 {:.3} agreement {:.0}% {:.1} s{stopped}",
                f.report.generation,
                f.report.fit.r2,
                100.0 * f.report.fit.action_agreement,
                f.report.seconds
            )
        })
        .collect();
    md.push_str(if fits.is_empty() { "none" } else { "" });
    md.push_str(&fits.join("; "));
    md.push('\n');
    md
}
