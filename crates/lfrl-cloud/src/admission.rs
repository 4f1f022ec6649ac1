//! Admission by simulation: before a private is fused, the evolver drives it greedily in the
//! arena it was trained in (its metadata's `arena`) and refuses one that fails the bar. The
//! entropy weighting trusts how sure a model looks; a simulator can check what it does.
//!
//! The bar, in the private's own arena, on the same seeded episodes for every model:
//! - its success rate at least [`AdmissionConfig::min_success`], and its collision rate at most
//!   [`AdmissionConfig::max_collision`];
//! - and, when there is a previous generation, its success rate at most
//!   [`AdmissionConfig::tolerance`] under that generation's there: a robot that trained in an
//!   arena should not do worse there than the model it started from.
//!
//! A private whose arena the cloud cannot build (not a built-in) is refused, unless
//! [`AdmissionConfig::trust`] admits it untested.

use lfrl_rl::{EvalConfig, EvalJob, EvalReport, ModelFile, evaluate_parallel};
use lfrl_sim::{ArenaSpec, SimConfig};
use serde::Serialize;

use crate::{Error, Result};

/// Settings of admission by simulation (the defaults were measured: docs/cloud.md).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AdmissionConfig {
    /// Navigation episodes each private is driven in its arena; 0 turns admission off (every
    /// private that loads is fused, as the paper's cloud does).
    pub episodes: usize,
    /// Least success rate, 0 to 1.
    pub min_success: f64,
    /// Most collision rate, 0 to 1.
    pub max_collision: f64,
    /// How far, in success rate (0 to 1), a private may fall under the previous generation in
    /// its own arena.
    pub tolerance: f64,
    /// Admit, untested, a private whose arena the cloud cannot build.
    pub trust: bool,
    /// Arenas the cloud can build besides the built-ins (an experiment's TOML arenas; `cloud
    /// evolve --admit-arena`), matched by name; a built-in of the same name is shadowed.
    #[serde(skip)]
    pub arenas: Vec<ArenaSpec>,
    /// First episode seed (episodes `seed`, `seed + 1`, ..).
    pub seed: u64,
    /// Navigation episodes of the publish check ([`crate::GateReport`]): the new generation and the
    /// previous one driven in every arena the lineage has been evaluated in; 0 turns it off.
    /// It runs only when admission does ([`AdmissionConfig::episodes`] > 0).
    pub gate_episodes: usize,
    /// How far, in success rate (0 to 1), the new generation may fall under the previous one
    /// in any of those arenas before the privates responsible are looked for and refused.
    pub gate_tolerance: f64,
    /// Weigh each private admitted by its measured success rate in its own arena too (its
    /// [`lfrl_fusion::FusionInput::trust`]), not by its self-reported sharpness alone; the
    /// shared model it continues keeps trust 1, and so does a private admitted untested.
    pub calibrate: bool,
}

/// Admission's default episodes per private.
pub const ADMIT_EPISODES: usize = 20;
/// The publish check's default episodes per arena.
pub const GATE_EPISODES: usize = 20;

impl Default for AdmissionConfig {
    fn default() -> Self {
        AdmissionConfig {
            episodes: ADMIT_EPISODES,
            min_success: 0.5,
            max_collision: 0.5,
            tolerance: 0.3,
            trust: false,
            arenas: Vec::new(),
            seed: 0,
            gate_episodes: GATE_EPISODES,
            gate_tolerance: 0.25,
            calibrate: true,
        }
    }
}

impl AdmissionConfig {
    /// No checks by simulation: every private that loads is fused, and every fusion published.
    pub fn off() -> AdmissionConfig {
        AdmissionConfig { episodes: 0, gate_episodes: 0, ..AdmissionConfig::default() }
    }

    /// Whether privates are driven before they are fused.
    pub fn is_active(&self) -> bool {
        self.episodes > 0
    }

    /// Whether a new generation is checked against the previous one before it is published.
    pub fn gate_is_active(&self) -> bool {
        self.is_active() && self.gate_episodes > 0
    }

    /// Refuse rates outside 0 to 1.
    pub fn validate(&self) -> Result<()> {
        for (name, value) in [
            ("min_success", self.min_success),
            ("max_collision", self.max_collision),
            ("tolerance", self.tolerance),
            ("gate_tolerance", self.gate_tolerance),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(Error::Evolve(format!("admission {name} must be between 0 and 1, got {value}")));
            }
        }
        Ok(())
    }

    /// The arena named `name`: one of [`AdmissionConfig::arenas`], else a built-in.
    pub fn arena(&self, name: &str) -> Option<ArenaSpec> {
        self.arenas.iter().find(|a| a.name == name).cloned().or_else(|| ArenaSpec::builtin(name))
    }

    fn eval_config(&self) -> EvalConfig {
        EvalConfig { episodes: self.episodes, score_episodes: 1, seed: self.seed }
    }

    /// The publish check's evaluation settings.
    pub(crate) fn gate_eval_config(&self) -> EvalConfig {
        EvalConfig { episodes: self.gate_episodes, score_episodes: 1, seed: self.seed }
    }
}

/// How one private did in admission.
#[derive(Clone, Debug, PartialEq)]
pub struct AdmissionResult {
    /// Its input name, `privates/<sha256>.st`.
    pub name: String,
    /// The arena it claims.
    pub arena: String,
    /// Its evaluation there; `None` when it was admitted untested (`trust`).
    pub report: Option<EvalReport>,
    /// The previous generation's success rate in that arena, on the same episodes.
    pub previous_success: Option<f64>,
    /// Why it was refused; `None` when it was admitted.
    pub refusal: Option<String>,
    /// Its share of the wall time of the admission's evaluations (the previous generation's
    /// included), s.
    pub seconds: f64,
}

/// Drive every model of `candidates` (input name, model) in its own arena, and the previous
/// generation `previous` in each of those arenas, side by side on `threads` threads (0: one per
/// core; the figures do not depend on it); one result per candidate, in order.
pub fn admit(
    candidates: &[(&str, &ModelFile)],
    previous: Option<&ModelFile>,
    config: &AdmissionConfig,
    threads: usize,
) -> Result<Vec<AdmissionResult>> {
    config.validate()?;
    let started = std::time::Instant::now();
    let arenas: Vec<Option<ArenaSpec>> = candidates.iter().map(|(_, model)| config.arena(&model.meta.arena)).collect();
    // The previous generation once per arena.
    let mut previous_arenas: Vec<&ArenaSpec> = Vec::new();
    if previous.is_some() {
        for arena in arenas.iter().flatten() {
            if !previous_arenas.iter().any(|a| a.name == arena.name) {
                previous_arenas.push(arena);
            }
        }
    }
    let eval = config.eval_config();
    let sims: Vec<SimConfig> = candidates.iter().map(|(_, model)| sim_of(model)).collect();
    let previous_sim = previous.map(sim_of).unwrap_or_default();
    let mut jobs = Vec::new();
    for ((_, model), (arena, sim)) in candidates.iter().zip(arenas.iter().zip(&sims)) {
        if let Some(arena) = arena {
            jobs.push(EvalJob { model, arena, sim, config: &eval });
        }
    }
    if let Some(previous) = previous {
        for arena in &previous_arenas {
            jobs.push(EvalJob { model: previous, arena, sim: &previous_sim, config: &eval });
        }
    }
    let mut reports = evaluate_parallel(&jobs, threads).map_err(|e| Error::Evaluate(e.to_string()))?.into_iter();
    let mut results = Vec::with_capacity(candidates.len());
    for ((name, model), arena) in candidates.iter().zip(&arenas) {
        let claimed = model.meta.arena.clone();
        let (report, refusal) = match arena {
            None if config.trust => (None, None),
            None => (
                None,
                Some(format!(
                    "admission: its arena `{claimed}` is not one the cloud can build (a built-in: {}{}); give \
                     it with --admit-arena FILE.toml, or admit untested privates with --trust, after \
                     `lfrl cloud readmit` lifts this refusal",
                    ArenaSpec::builtin_names().join(", "),
                    config.arenas.iter().map(|a| format!(", {}", a.name)).collect::<String>()
                )),
            ),
            Some(_) => match reports.next().expect("one report per job") {
                Ok(report) => (Some(report), None),
                Err(error) => (None, Some(format!("admission: it cannot be driven in {claimed}: {error}"))),
            },
        };
        results.push(AdmissionResult {
            name: name.to_string(),
            arena: claimed,
            report,
            previous_success: None,
            refusal,
            seconds: 0.0,
        });
    }
    let previous_reports: Vec<EvalReport> =
        reports.map(|r| r.map_err(|e| Error::Evaluate(e.to_string()))).collect::<Result<_>>()?;
    for result in &mut results {
        result.previous_success = previous_reports.iter().find(|r| r.env == result.arena).map(|r| r.success_rate);
        if result.refusal.is_none()
            && let Some(report) = &result.report
        {
            result.refusal = judge(report, result.previous_success, config);
        }
    }
    let share = started.elapsed().as_secs_f64() / results.len().max(1) as f64;
    for result in &mut results {
        result.seconds = share;
    }
    Ok(results)
}

/// The simulator a model's observations come from.
pub(crate) fn sim_of(model: &ModelFile) -> SimConfig {
    SimConfig {
        laser_range: model.meta.obs.range_max,
        waypoints: model.meta.obs.is_waypoints(),
        ..SimConfig::default()
    }
}

/// Why `report` fails the bar, with the figures; `None` when it passes.
fn judge(report: &EvalReport, previous_success: Option<f64>, config: &AdmissionConfig) -> Option<String> {
    let percent = |rate: f64| format!("{:.0}%", rate * 100.0);
    let mut failed = Vec::new();
    if report.success_rate < config.min_success {
        failed.push(format!(
            "reached the goal in {} (at least {} needed)",
            percent(report.success_rate),
            percent(config.min_success)
        ));
    }
    if report.collision_rate > config.max_collision {
        failed.push(format!(
            "collided in {} (at most {})",
            percent(report.collision_rate),
            percent(config.max_collision)
        ));
    }
    if let Some(previous) = previous_success
        && report.success_rate < previous - config.tolerance
    {
        failed.push(format!(
            "reached the goal in {} where the previous generation reaches {} (at most {} points under it)",
            percent(report.success_rate),
            percent(previous),
            (config.tolerance * 100.0).round()
        ));
    }
    (!failed.is_empty()).then(|| {
        format!("admission: driven in {} for {} episodes, it {}", report.env, report.episodes, failed.join("; "))
    })
}
