//! [`AdmitFlags`]: the evolver's admission by simulation (`cloud evolve|run`, `lifelong`,
//! `reproduce`).

use anyhow::{Context, Result};
use lfrl_cloud::{ADMIT_EPISODES, AdmissionConfig, GATE_EPISODES};

/// Admission by simulation: each pending private is driven greedily in the arena it was
/// trained in before it is fused, and refused when it fails the bar (docs/cloud.md,
/// "Admission by simulation").
#[derive(clap::Args, Clone, Debug)]
pub struct AdmitFlags {
    /// Navigation episodes each private is driven in its own arena before it is fused; 0 fuses
    /// every private that loads, untested (the paper's cloud; for smoke runs too short to
    /// learn, which admission refuses).
    #[arg(long, value_name = "N", env = "LFRL_ADMIT_EPISODES", hide_env_values = true, default_value_t = ADMIT_EPISODES, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=10_000))]
    pub admit_episodes: usize,
    /// Least success rate a private must reach in its arena (0 to 1).
    #[arg(long, value_name = "RATE", default_value_t = AdmissionConfig::default().min_success, value_parser = parse_rate)]
    pub admit_min_success: f64,
    /// Most collision rate a private may have in its arena (0 to 1).
    #[arg(long, value_name = "RATE", default_value_t = AdmissionConfig::default().max_collision, value_parser = parse_rate)]
    pub admit_max_collision: f64,
    /// How far (success rate, 0 to 1) a private may fall under the previous generation in its
    /// own arena.
    #[arg(long, value_name = "RATE", default_value_t = AdmissionConfig::default().tolerance, value_parser = parse_rate)]
    pub admit_tolerance: f64,
    /// Arenas (TOML files) the evolver can drive privates in besides the built-ins, matched by
    /// the arena's name.
    #[arg(long, value_name = "FILE.toml", value_delimiter = ',')]
    pub admit_arena: Vec<String>,
    /// Admit, untested, a private whose arena the evolver cannot build (otherwise refused).
    #[arg(long)]
    pub trust: bool,
    /// Publish check: navigation episodes the new generation and the previous one are driven
    /// in each arena the lineage was evaluated in before it is published; 0 publishes every
    /// fusion unchecked. Runs only with admission (--admit-episodes > 0).
    #[arg(long, value_name = "N", env = "LFRL_GATE_EPISODES", hide_env_values = true, default_value_t = GATE_EPISODES, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=10_000))]
    pub gate_episodes: usize,
    /// How far (success rate, 0 to 1) the new generation may fall under the previous one in
    /// any of those arenas; beyond it, the privates responsible are found by leaving each out
    /// and refused.
    #[arg(long, value_name = "RATE", default_value_t = AdmissionConfig::default().gate_tolerance, value_parser = parse_rate)]
    pub gate_tolerance: f64,
    /// Weigh privates by the fusion's method alone (the paper's formula (1)), not also by the
    /// share of goals each reached in admission [default: calibrated, except with --recipe
    /// paper].
    #[arg(long)]
    pub no_calibration: bool,
}

/// A rate from 0 to 1.
fn parse_rate(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(rate) if (0.0..=1.0).contains(&rate) => Ok(rate),
        Ok(rate) => Err(format!("must be between 0 and 1, got {rate}")),
        Err(error) => Err(error.to_string()),
    }
}

impl AdmitFlags {
    /// The settings, with the `--admit-arena` files loaded; `extra` are arenas the caller can
    /// build too (an experiment's).
    pub fn resolve(&self, extra: &[lfrl_sim::ArenaSpec]) -> Result<AdmissionConfig> {
        let mut arenas = extra.to_vec();
        for file in &self.admit_arena {
            arenas.push(crate::inputs::load_arena(file).with_context(|| format!("--admit-arena {file}"))?);
        }
        Ok(AdmissionConfig {
            episodes: self.admit_episodes,
            min_success: self.admit_min_success,
            max_collision: self.admit_max_collision,
            tolerance: self.admit_tolerance,
            trust: self.trust,
            arenas,
            gate_episodes: self.gate_episodes,
            gate_tolerance: self.gate_tolerance,
            calibrate: !self.no_calibration,
            ..AdmissionConfig::default()
        })
    }
}
