//! Retention, measured: every generation of a lifelong experiment evaluated greedily, without
//! further training, in every arena of the run and some more (the test arenas), beside each
//! private model in its own arena (what the generations were to retain); and the paper's claim
//! that the shared model is "cautious" (it "will not make serious mistakes"): each generation's
//! collision rate against its inputs'.

use std::collections::BTreeSet;
use std::time::Instant;

use lfrl_cloud::GenerationEvaluation;
use lfrl_rl::{EvalConfig, EvalJob, EvalReport, ModelFile, evaluate_parallel};
use lfrl_sim::ArenaSpec;

use crate::lifelong::{Lifelong, Plan};
use crate::{Error, Result};

/// One evaluation of [`retention`]: a model of one seed's chain in one arena.
#[derive(Clone, Debug)]
pub struct RetentionRow {
    /// The generation; for a private model, the generation that fused it.
    pub generation: u32,
    /// The experiment seed.
    pub seed: u64,
    /// `2G` for a generation, `private-<arena>-r<robot>` for a private model.
    pub model: String,
    /// The evaluation (its `env` is the arena).
    pub report: EvalReport,
}

impl RetentionRow {
    /// Whether the row evaluates a private model.
    pub fn is_private(&self) -> bool {
        self.model.starts_with("private-")
    }
}

/// What [`retention`] measured.
#[derive(Clone, Debug)]
pub struct Retention {
    /// Per seed (in the plan's order), per generation: the generation in every arena, then the
    /// privates it fused by robot, each in its own arena.
    pub rows: Vec<RetentionRow>,
    /// The arenas the generations were evaluated in, in order: the run's, then the others.
    pub arenas: Vec<String>,
    /// Navigation episodes per evaluation (as many score episodes).
    pub episodes: usize,
    /// Wall time of all evaluations and store writes, s.
    pub seconds: f64,
}

/// How [`retention`] evaluates the models of seed `seed`: `episodes` navigation episodes from
/// seed `seed` and as many training-style score episodes, as `lfrl eval --episodes <episodes>
/// --seed <seed>` does. The same seeds for every model of a chain, so they are compared on the
/// same episodes.
pub fn retention_config(seed: u64, episodes: usize) -> EvalConfig {
    EvalConfig { episodes, score_episodes: episodes, seed }
}

/// The arenas [`retention`] evaluates every generation in: `envs`, then those of `extra` not
/// already there (by name), each once.
pub fn retention_arenas(envs: &[ArenaSpec], extra: &[ArenaSpec]) -> Vec<ArenaSpec> {
    let mut arenas: Vec<ArenaSpec> = Vec::new();
    for arena in envs.iter().chain(extra) {
        if !arenas.iter().any(|a| a.name == arena.name) {
            arenas.push(arena.clone());
        }
    }
    arenas
}

/// Evaluate what `result` (the outcome of `plan`) produced: every generation of every seed in
/// every arena of [`retention_arenas`]`(plan.envs, extra)`, and each private model in its own
/// arena, with [`retention_config`]`(seed, episodes)`, on `plan.settings.threads` threads (the
/// numbers do not depend on it), with `plan.settings.sim`. Each generation's evaluation is also
/// stored in its seed's store ([`Store::put_evaluation`](lfrl_cloud::Store::put_evaluation)), its
/// `seconds` being its share of the whole batch's wall time. Nothing
/// trained or fused is touched: the models, and every random stream behind them, are as before.
pub fn retention(plan: &Plan, result: &Lifelong, extra: &[ArenaSpec], episodes: usize) -> Result<Retention> {
    let started = Instant::now();
    let arenas = retention_arenas(&plan.envs, extra);
    let sim = &plan.settings.sim;
    let configs: Vec<EvalConfig> = result.chains.iter().map(|c| retention_config(c.seed, episodes)).collect();
    for config in &configs {
        config.validate().map_err(|e| Error::Evaluate(e.to_string()))?;
    }

    // What to evaluate, in the order of the rows.
    let targets = targets(plan, result, &arenas)?;

    // Evaluate, side by side.
    let jobs: Vec<EvalJob> =
        targets.iter().map(|t| EvalJob { model: t.model, arena: t.arena, sim, config: &configs[t.chain] }).collect();
    let reports = evaluate_parallel(&jobs, plan.settings.threads).map_err(|e| Error::Evaluate(e.to_string()))?;
    let mut rows = Vec::with_capacity(targets.len());
    for (target, report) in targets.iter().zip(reports) {
        let report = report.map_err(|e| {
            Error::Evaluate(format!(
                "{} of seed {} in {}: {e}",
                target.model_name, result.chains[target.chain].seed, target.arena.name
            ))
        })?;
        rows.push(RetentionRow {
            generation: target.generation,
            seed: result.chains[target.chain].seed,
            model: target.model_name.clone(),
            report,
        });
    }

    // Store each generation's evaluation with it.
    let seconds_each = started.elapsed().as_secs_f64() / targets.len().max(1) as f64;
    for chain in &result.chains {
        for generation in &chain.generations {
            let number = generation.published.generation;
            let results: Vec<EvalReport> = rows
                .iter()
                .filter(|r| r.seed == chain.seed && r.generation == number && !r.is_private())
                .map(|r| r.report.clone())
                .collect();
            let seconds = seconds_each * results.len() as f64;
            let evaluation = GenerationEvaluation::new(number, &generation.published.model, results, seconds)?;
            chain.store.put_evaluation(&evaluation)?;
        }
    }
    Ok(Retention {
        rows,
        arenas: arenas.iter().map(|a| a.name.clone()).collect(),
        episodes,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// What [`retention`] evaluates: a model of a chain in an arena.
struct Target<'a> {
    chain: usize,
    generation: u32,
    model_name: String,
    model: &'a ModelFile,
    arena: &'a ArenaSpec,
}

/// The evaluations of [`retention`], in the order of its rows: per chain and generation, the
/// generation in every arena of `arenas`, then the privates it fused by robot, each at home.
fn targets<'a>(plan: &'a Plan, result: &'a Lifelong, arenas: &'a [ArenaSpec]) -> Result<Vec<Target<'a>>> {
    let private_hashes: Vec<String> = result.lfrl.iter().map(|r| r.outcome.model.tensor_sha256()).collect();
    let mut targets: Vec<Target> = Vec::new();
    for (chain_index, chain) in result.chains.iter().enumerate() {
        for generation in &chain.generations {
            let number = generation.published.generation;
            for arena in arenas {
                targets.push(Target {
                    chain: chain_index,
                    generation: number,
                    model_name: format!("{number}G"),
                    model: &generation.published.model,
                    arena,
                });
            }
            let mut privates = Vec::with_capacity(generation.published.fused.len());
            // An intruder's privates ([`crate::lifelong::Intruder`]) are no run's: not evaluated.
            let intruders = chain.intruders.get(number as usize - 1).map_or(&[][..], Vec::as_slice);
            for sha in &generation.published.fused {
                if intruders.iter().any(|name| name.contains(sha.as_str())) {
                    continue;
                }
                let Some(run) = result
                    .lfrl
                    .iter()
                    .zip(&private_hashes)
                    .find(|(r, hash)| r.seed == chain.seed && *hash == sha)
                    .map(|(r, _)| r)
                else {
                    return Err(Error::Experiment(format!(
                        "{number}G of seed {} fused the private {sha}, which no run of the experiment trained",
                        chain.seed
                    )));
                };
                let arena = plan.envs.iter().find(|a| a.name == run.arena).ok_or_else(|| {
                    Error::Experiment(format!(
                        "the private {sha} was trained in {}, not an arena of the plan",
                        run.arena
                    ))
                })?;
                privates.push((run, arena));
            }
            // By robot (the generation fused them in key order).
            privates.sort_by_key(|(run, _)| run.robot);
            for (run, arena) in privates {
                targets.push(Target {
                    chain: chain_index,
                    generation: number,
                    model_name: format!("private-{}-r{}", run.arena, run.robot),
                    model: &run.outcome.model,
                    arena,
                });
            }
        }
    }

    Ok(targets)
}

/// One arena of a generation's inputs, for the "cautious" claim: the generation against the
/// input that stands for the arena.
#[derive(Clone, Debug, PartialEq)]
pub struct CautiousRow {
    /// The generation (1 for 1G).
    pub generation: u32,
    /// The experiment seed.
    pub seed: u64,
    /// An arena its inputs were trained in.
    pub arena: String,
    /// The input standing for the arena: a private fused into this generation, in its own
    /// arena, or the previous generation (`1G`) in the arenas it covered.
    pub input: String,
    /// The generation's success rate in the arena.
    pub success_rate: f64,
    /// The input's.
    pub input_success_rate: f64,
    /// The generation's collision rate in the arena.
    pub collision_rate: f64,
    /// The input's.
    pub input_collision_rate: f64,
    /// The generation's timeout rate in the arena.
    pub timeout_rate: f64,
    /// The input's.
    pub input_timeout_rate: f64,
}

/// Each generation of each seed against its inputs, in the arenas the inputs stand for: a
/// private fused into generation k in its own arena; generation k-1 in every arena of its own
/// inputs (so k's arenas are those of all the privates up to k). A row per arena and input
/// (several privates of one arena give several rows).
pub fn cautious(rows: &[RetentionRow]) -> Vec<CautiousRow> {
    let mut out = Vec::new();
    let seeds: Vec<u64> = rows.iter().map(|r| r.seed).collect::<BTreeSet<_>>().into_iter().collect();
    for seed in seeds {
        let of_seed: Vec<&RetentionRow> = rows.iter().filter(|r| r.seed == seed).collect();
        let generations: BTreeSet<u32> = of_seed.iter().map(|r| r.generation).collect();
        // The arenas generation k-1 covered, in the order they came.
        let mut covered: Vec<String> = Vec::new();
        for generation in generations {
            let find = |model: &str, arena: &str| {
                of_seed.iter().find(|r| r.model == model && r.report.env == arena && !r.is_private())
            };
            let this = format!("{generation}G");
            let previous = format!("{}G", generation - 1);
            let privates: Vec<&&RetentionRow> =
                of_seed.iter().filter(|r| r.generation == generation && r.is_private()).collect();
            let mut pairs: Vec<(String, &RetentionRow)> = Vec::new();
            for arena in &covered {
                if privates.iter().any(|p| &p.report.env == arena) {
                    continue; // a new private stands for this arena now
                }
                if let Some(input) = find(&previous, arena) {
                    pairs.push((arena.clone(), input));
                }
            }
            for private in &privates {
                pairs.push((private.report.env.clone(), private));
            }
            for (arena, input) in pairs {
                let Some(own) = find(&this, &arena) else { continue };
                out.push(CautiousRow {
                    generation,
                    seed,
                    arena: arena.clone(),
                    input: input.model.clone(),
                    success_rate: own.report.success_rate,
                    input_success_rate: input.report.success_rate,
                    collision_rate: own.report.collision_rate,
                    input_collision_rate: input.report.collision_rate,
                    timeout_rate: own.report.timeout_rate,
                    input_timeout_rate: input.report.timeout_rate,
                });
                if !covered.contains(&arena) {
                    covered.push(arena);
                }
            }
        }
    }
    out
}

/// A generation against its inputs, over seeds: [`cautious`]'s rows averaged per arena (over
/// the inputs that stand for it), then over the arenas, then over the seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct CautiousSummary {
    /// The generation.
    pub generation: u32,
    /// The seeds averaged.
    pub seeds: usize,
    /// Which input stands for which arena (of the first seed): `1G in env1`.
    pub inputs: Vec<String>,
    /// Mean success rate of the generation / of its inputs.
    pub success_rate: (f64, f64),
    /// Mean collision rate of the generation / of its inputs.
    pub collision_rate: (f64, f64),
    /// Mean timeout rate of the generation / of its inputs.
    pub timeout_rate: (f64, f64),
}

impl CautiousSummary {
    /// Whether the generation collides no more often than its inputs do.
    pub fn is_cautious(&self) -> bool {
        self.collision_rate.0 <= self.collision_rate.1
    }
}

/// One [`CautiousSummary`] per generation, ascending.
pub fn cautious_summary(rows: &[CautiousRow]) -> Vec<CautiousSummary> {
    let generations: BTreeSet<u32> = rows.iter().map(|r| r.generation).collect();
    let mut out = Vec::new();
    for generation in generations {
        let of_generation: Vec<&CautiousRow> = rows.iter().filter(|r| r.generation == generation).collect();
        let seeds: Vec<u64> = of_generation.iter().map(|r| r.seed).collect::<BTreeSet<_>>().into_iter().collect();
        let mut per_seed: Vec<[f64; 6]> = Vec::new();
        for &seed in &seeds {
            let of_seed: Vec<&&CautiousRow> = of_generation.iter().filter(|r| r.seed == seed).collect();
            let mut arenas: Vec<&str> = Vec::new();
            for row in &of_seed {
                if !arenas.contains(&row.arena.as_str()) {
                    arenas.push(&row.arena);
                }
            }
            let per_arena: Vec<[f64; 6]> = arenas
                .iter()
                .map(|arena| {
                    let here: Vec<&&&CautiousRow> = of_seed.iter().filter(|r| r.arena == *arena).collect();
                    let n = here.len() as f64;
                    let mean_input = |f: fn(&CautiousRow) -> f64| here.iter().map(|r| f(r)).sum::<f64>() / n;
                    [
                        here[0].success_rate,
                        mean_input(|r| r.input_success_rate),
                        here[0].collision_rate,
                        mean_input(|r| r.input_collision_rate),
                        here[0].timeout_rate,
                        mean_input(|r| r.input_timeout_rate),
                    ]
                })
                .collect();
            per_seed.push(mean_of(&per_arena));
        }
        let m = mean_of(&per_seed);
        let first_seed = seeds[0];
        let inputs = of_generation
            .iter()
            .filter(|r| r.seed == first_seed)
            .map(|r| format!("{} in {}", r.input, r.arena))
            .collect();
        out.push(CautiousSummary {
            generation,
            seeds: seeds.len(),
            inputs,
            success_rate: (m[0], m[1]),
            collision_rate: (m[2], m[3]),
            timeout_rate: (m[4], m[5]),
        });
    }
    out
}

/// The element-wise mean of `values` (at least one).
fn mean_of(values: &[[f64; 6]]) -> [f64; 6] {
    let mut sum = [0.0; 6];
    for v in values {
        for (s, x) in sum.iter_mut().zip(v) {
            *s += x;
        }
    }
    sum.map(|s| s / values.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(generation: u32, model: &str, arena: &str, success: f64, collision: f64) -> RetentionRow {
        RetentionRow {
            generation,
            seed: 1,
            model: model.to_string(),
            report: EvalReport {
                env: arena.to_string(),
                episodes: 100,
                success_rate: success,
                collision_rate: collision,
                timeout_rate: 1.0 - success - collision,
                mean_steps_to_goal: None,
                spl: 0.0,
                mean_score: 0.0,
                score_episodes: 100,
                seed: 1,
            },
        }
    }

    #[test]
    fn each_generation_meets_the_inputs_that_stand_for_its_arenas() {
        let rows = vec![
            row(1, "1G", "env1", 0.9, 0.1),
            row(1, "1G", "env2", 0.2, 0.5),
            row(1, "private-env1-r0", "env1", 0.8, 0.2),
            row(2, "2G", "env1", 0.7, 0.0),
            row(2, "2G", "env2", 0.6, 0.3),
            row(2, "private-env2-r0", "env2", 0.5, 0.25),
            row(2, "private-env2-r1", "env2", 0.5, 0.35),
        ];
        let cautious = cautious(&rows);
        let pairs: Vec<(u32, &str, &str)> =
            cautious.iter().map(|r| (r.generation, r.arena.as_str(), r.input.as_str())).collect();
        assert_eq!(
            pairs,
            [
                (1, "env1", "private-env1-r0"),
                (2, "env1", "1G"),
                (2, "env2", "private-env2-r0"),
                (2, "env2", "private-env2-r1")
            ]
        );
        assert_eq!((cautious[1].collision_rate, cautious[1].input_collision_rate), (0.0, 0.1));
        let summary = cautious_summary(&cautious);
        assert_eq!(summary.len(), 2);
        assert_eq!(summary[0].collision_rate, (0.1, 0.2));
        assert!(summary[0].is_cautious());
        // 2G: env1 0.0 against 1G's 0.1; env2 0.3 against the privates' mean 0.3.
        let (own, inputs) = summary[1].collision_rate;
        assert!((own - 0.15).abs() < 1e-12 && (inputs - 0.2).abs() < 1e-12, "{own} {inputs}");
        assert_eq!(summary[1].inputs, ["1G in env1", "private-env2-r0 in env2", "private-env2-r1 in env2"]);
        let (own, inputs) = summary[1].success_rate;
        assert!((own - 0.65).abs() < 1e-12 && (inputs - 0.7).abs() < 1e-12, "{own} {inputs}");
    }

    #[test]
    fn a_generation_without_its_private_has_no_input_to_meet() {
        assert!(cautious(&[row(1, "1G", "env1", 1.0, 0.0)]).is_empty());
    }

    #[test]
    fn arenas_are_the_run_s_then_the_others_once() {
        let spec = |n: &str| ArenaSpec::builtin(n).unwrap();
        let arenas = retention_arenas(&[spec("env1"), spec("test1"), spec("env1")], &[spec("test1"), spec("test2")]);
        let names: Vec<&str> = arenas.iter().map(|a| a.name.as_str()).collect();
        assert_eq!(names, ["env1", "test1", "test2"]);
    }
}
