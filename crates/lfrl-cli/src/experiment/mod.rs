//! What `lfrl lifelong` and `lfrl reproduce` share: their flags (`Common`, `StoreOption`), one
//! progress bar over every run and fusion (`progress`, the `lfrl_lab::Observer`), the lifelong
//! loop's files and picture (`outputs`), the manifest, the tables' cells and output folders.
//! The experiments themselves are `lfrl_lab`'s.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::HumanCount;
use lfrl_fusion::FusionConfig;
pub use lfrl_lab::lifelong::Lifelong;
use lfrl_lab::manifest::{MANIFEST, Manifest};
use lfrl_lab::rows::CsvRow;
pub use lfrl_lab::{NOT_RUN, RunResult, mean_std};
use lfrl_sim::ArenaSpec;

pub use self::outputs::{LIFELONG_FILES, write_curves_picture, write_lifelong_outputs};
pub use self::progress::Progress;
pub use self::shards::{Mode, SHARD_HELP, ShardFlags};

mod outputs;
mod progress;
pub mod shards;

/// What `--help` of `lfrl lifelong` and `lfrl reproduce` says of Ctrl-C.
pub const INTERRUPT_HELP: &str = "Ctrl-C or SIGTERM stops the experiment and keeps what finished: the training runs in \
progress end at their current step and are dropped (in the lifelong loop with their round), a fusion ends after its \
current epoch and publishes the best student so far; no run starts after it. The stored generations, the models and \
the finished runs are kept, and the tables, Markdown and pictures are written for them, labelled \"partial\". Exit \
code 130. A second Ctrl-C exits at once.";

/// What the first Ctrl-C or SIGTERM does to `lfrl lifelong` and `lfrl reproduce`.
pub const INTERRUPT: &str = "stopping the experiment: the training runs in progress end at their current step and \
                             are dropped, a fusion after its current epoch";

/// The flags every experiment takes: seeds, output folder, threads, quiet.
#[derive(clap::Args)]
pub struct Common {
    /// Number of seeds (first, first + 1, ..).
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub seeds: usize,
    /// First seed.
    #[arg(long, default_value_t = 1, value_name = "S")]
    pub seed: u64,
    /// Output folder (default: runs/<time>-<experiment>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write into an --out folder that is not empty (a previous run's files there are overwritten).
    #[arg(long)]
    pub force: bool,
    /// Threads (default: all cores).
    #[arg(long, value_name = "N", value_parser = crate::args::parse_threads)]
    pub threads: Option<usize>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
    /// n-step TD targets for every training run, from scratch and after a transfer alike
    /// (`[dqn] n_step`: N rewards, then a bootstrap with gamma^N; docs/results.md, "The eighth
    /// round" and "The ninth round") [default: the recipe's: 3 with lfrl, 1 with paper]
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=500))]
    pub n_step: Option<u16>,
    #[command(flatten)]
    pub admit: crate::args::AdmitFlags,
}

impl Common {
    /// The settings of runs of `steps` steps with `recipe` and `fusion`: `--n-step`, and the
    /// evolvers' admission (`--admit-*`), which can drive privates in `envs` too.
    pub fn settings(
        &self,
        recipe: lfrl_lab::Recipe,
        steps: u64,
        fusion: lfrl_fusion::FusionConfig,
        envs: &[lfrl_sim::ArenaSpec],
    ) -> anyhow::Result<lfrl_lab::Settings> {
        let mut settings =
            lfrl_lab::Settings::with_recipe(recipe, steps, fusion, self.threads).with_n_step(self.n_step(recipe));
        settings.admission = self.admit.resolve(envs)?;
        // The paper's recipe weighs by formula (1) alone.
        settings.admission.calibrate &= recipe != lfrl_lab::Recipe::Paper;
        Ok(settings)
    }

    /// `--n-step`, or the recipe's.
    pub fn n_step(&self, recipe: lfrl_lab::Recipe) -> usize {
        self.n_step.map_or_else(|| recipe.n_step(), usize::from)
    }
}

/// `--store`: where the lifelong loop keeps its models, a store per seed.
#[derive(clap::Args)]
pub struct StoreOption {
    /// Model store the lifelong loop runs through: a folder, file:///path or s3://bucket/prefix,
    /// with a store per seed in it (`<store>/seed-<n>`), each empty or absent; kept after the
    /// run (`lfrl cloud status --store <store>/seed-1`) [default: <out>/store].
    #[arg(long, value_name = "URL")]
    pub store: Option<String>,
}

impl StoreOption {
    /// Refuse a `--store` whose seed stores cannot be opened or are not empty, before the
    /// experiment's folder is made (the default, in a new folder, is empty).
    pub fn check(&self, seeds: &[u64]) -> Result<()> {
        if let Some(url) = &self.store {
            for &seed in seeds {
                lfrl_lab::lifelong::check_store(&lfrl_lab::lifelong::seed_store_url(url, seed))
                    .with_context(|| format!("--store {url}"))?;
            }
        }
        Ok(())
    }

    /// The stores' base address: `--store`, or `<dir>/store`. With `--force`, the default's seed
    /// stores of a previous run in `dir` are removed first (an explicit `--store` never is).
    pub fn base(&self, dir: &Path, seeds: &[u64], force: bool) -> Result<String> {
        if let Some(url) = &self.store {
            return Ok(url.clone());
        }
        let base = dir.join("store");
        if force {
            for &seed in seeds {
                let folder = PathBuf::from(lfrl_lab::lifelong::seed_store_url(&base.display().to_string(), seed));
                if folder.join(lfrl_cloud::MARKER_KEY).is_file() {
                    std::fs::remove_dir_all(&folder)
                        .with_context(|| format!("cannot remove the previous run's store {}", folder.display()))?;
                }
            }
        }
        Ok(base.display().to_string())
    }
}

/// `<store>/seed-<n>`: the stores of every seed under `store`, in a message.
pub fn seed_stores(store: &str) -> String {
    if store.starts_with("memory:") {
        return store.to_string();
    }
    format!("{}/seed-<n>", store.trim_end_matches('/'))
}

/// `2 of 4 rounds of the lifelong loop (env1, env2): generations 1G-2G of 3 seeds in
/// <store>/seed-<n> and <dir>/models`: what a stopped loop kept, for the message.
pub fn loop_kept(result: &Lifelong, envs: &[ArenaSpec], store: &str, models: &Path) -> String {
    let rounds = result.rounds_kept();
    let seeds = crate::inputs::count(result.chains.len(), "seed");
    if rounds == 0 {
        return format!("no round of the lifelong loop (of {})", envs.len());
    }
    let names: Vec<&str> = envs[..rounds.min(envs.len())].iter().map(|a| a.name.as_str()).collect();
    let generations = if rounds == 1 { "generation 1G".to_string() } else { format!("generations 1G-{rounds}G") };
    format!(
        "{rounds} of {} rounds of the lifelong loop ({}): {generations} of {seeds} in {} and {}",
        envs.len(),
        names.join(", "),
        seed_stores(store),
        models.display()
    )
}

/// Write `rows` as the CSV file `path` ([`lfrl_lab::rows`]: the header, then a line per row).
pub fn write_rows<R: CsvRow>(path: &Path, rows: impl IntoIterator<Item = R>) -> Result<()> {
    let bytes = lfrl_lab::rows::to_csv(rows).with_context(|| format!("cannot write {}", path.display()))?;
    crate::output::write_atomic(path, &bytes)
}

/// Write `dir/manifest.json`: `manifest` with the command line that runs this process and the
/// files listed, those of `files` that are in `dir` (a folder's name ending with `/`).
pub fn write_manifest(dir: &Path, mut manifest: Manifest, files: &[&str]) -> Result<()> {
    manifest.command = std::env::args().collect();
    manifest.files = files
        .iter()
        .filter(|name| {
            let path = dir.join(name.trim_end_matches('/'));
            if name.ends_with('/') { path.is_dir() } else { path.is_file() }
        })
        .map(|name| name.to_string())
        .collect();
    crate::output::write_atomic(&dir.join(MANIFEST), manifest.to_json().as_bytes())
}

/// The manifest's recipe: `--recipe`'s name and what it resolved to under the flags (the fusion
/// config, the transfer runs' exploration and `[dqn.transfer]`).
pub fn manifest(kind: lfrl_lab::manifest::Kind, settings: &lfrl_lab::Settings, seeds: &[u64]) -> Manifest {
    let mut manifest = Manifest { seeds: seeds.to_vec(), ..Manifest::new(kind, settings.fusion.clone()) };
    manifest.recipe.name = Some(settings.recipe.name().to_string());
    manifest.recipe.transfer_epsilon = Some(settings.dqn_transfer.epsilon.clone());
    manifest.recipe.transfer = Some(settings.dqn_transfer.transfer.clone());
    manifest
}

/// ` ± {spread}` after a mean over `n` values; nothing for one value, whose spread is unknown.
pub fn plus_minus(n: usize, spread: impl std::fmt::Display) -> String {
    if n < 2 { String::new() } else { format!(" ± {spread}") }
}

/// `12,345 ± 1,234 (2/3 met)`-style cell for steps to requirement over seeds; [`NOT_RUN`] for no
/// runs.
pub fn steps_cell(runs: &[&RunResult]) -> String {
    if runs.is_empty() {
        return NOT_RUN.to_string();
    }
    let met: Vec<f64> = runs.iter().filter_map(|r| r.steps_to_requirement()).map(|s| s as f64).collect();
    let budget = runs.first().map_or(0, |r| r.budget);
    match mean_std(&met) {
        None => format!("not met (> {})", HumanCount(budget)),
        Some((m, s)) => {
            let cell = format!("{}{}", rounded(m), plus_minus(met.len(), rounded(s)));
            if met.len() == runs.len() { cell } else { format!("{cell} ({}/{} met)", met.len(), runs.len()) }
        }
    }
}

/// `1234 ± 56` over seeds of a per-run value; [`NOT_RUN`] for no runs.
pub fn value_cell(runs: &[&RunResult], value: impl Fn(&RunResult) -> Option<f64>) -> String {
    if runs.is_empty() {
        return NOT_RUN.to_string();
    }
    let values: Vec<f64> = runs.iter().filter_map(|r| value(r)).collect();
    match mean_std(&values) {
        Some((m, s)) => format!("{m:.0}{}", plus_minus(values.len(), format!("{s:.0}"))),
        None => "-".into(),
    }
}

/// A mean or spread of step counts, rounded, with its digits grouped: `12345.6` -> `12,346`.
/// Step counts are never negative.
pub fn rounded(x: f64) -> HumanCount {
    HumanCount(x.round() as u64)
}

/// The experiment's output folder: `--out`, or `runs/<time>-<name>`; refuses a file, and a
/// folder that is not empty unless `force` (`--force`).
pub fn out_dir(out: Option<&Path>, name: &str, force: bool) -> Result<PathBuf> {
    let dir = match out {
        Some(d) => d.to_path_buf(),
        None => {
            let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
            crate::run_dir::fresh_run_dir(&format!("{secs}-{name}"))
        }
    };
    if dir.is_file() {
        bail!("--out {} is a file, not a folder", dir.display());
    }
    crate::run_dir::check_fresh_folder("--out", &dir, force)?;
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create folder {}", dir.display()))?;
    crate::output::check_writable("--out", &dir.join("probe"))?;
    Ok(dir)
}

/// Seeds `first, first + 1, ..` (`count` of them), for an experiment of `runs_per_seed`
/// training runs per seed whose runs and fusions add up to `span` to a seed
/// ([`lfrl_lab::seeds`]); the errors name `--seeds` and `--seed`.
pub fn seeds(first: u64, count: usize, runs_per_seed: usize, span: u64) -> Result<Vec<u64>> {
    use lfrl_lab::{MAX_SEEDS, SeedsError};
    lfrl_lab::seeds(first, count, span).map_err(|error| match error {
        SeedsError::None => anyhow::anyhow!("--seeds must be at least 1"),
        SeedsError::TooMany { count } => {
            let runs = (count as u64).saturating_mul(runs_per_seed as u64);
            anyhow::anyhow!(
                "--seeds {count} is more than the most, {MAX_SEEDS}: it would make {} training runs ({runs_per_seed} \
                 per seed), each kept in memory with its model and curve",
                HumanCount(runs)
            )
        }
        SeedsError::TooLarge { first, count, span, largest } => {
            let offsets =
                if span > 0 { format!(" (plus up to {span} for robots and the fusion seed)") } else { String::new() };
            anyhow::anyhow!(
                "--seed {first} is too large: {} from it{offsets} pass {}; the largest first seed is {largest}",
                crate::inputs::count(count, "seed"),
                u64::MAX,
            )
        }
    })
}

/// Refuse `--robots` outside 1..=[`lfrl_lab::MAX_ROBOTS`], and fusions of `robots` private models and
/// the shared one whose samples would not fit [`lfrl_fusion::MAX_FUSION_BYTES`].
pub fn check_robots(robots: usize, fusion: &FusionConfig) -> Result<()> {
    if robots == 0 {
        bail!("--robots must be at least 1");
    }
    use lfrl_lab::MAX_ROBOTS;
    if robots > MAX_ROBOTS {
        bail!(
            "--robots {robots} is more than the most, {MAX_ROBOTS}: every generation would train {robots} runs per \
             seed and fuse {} models",
            robots + 1
        );
    }
    let mut flags = crate::args::Flags::default();
    flags.set(true, "samples", "--samples");
    fusion.check_memory(robots + 1, lfrl_sim::OBS_DIM, lfrl_sim::N_ACTIONS).map_err(|e| flags.fusion(e))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression: `--seeds 18446744073709551615` panicked, `--seeds 10000000` was accepted and
    /// exhausted memory, and `--seed 18446744073709551615 --seeds 2` wrapped to seed 0.
    #[test]
    fn seed_counts_and_ranges_are_bounded() {
        assert_eq!(seeds(5, 3, 7, 0).unwrap(), [5, 6, 7]);
        let err = seeds(1, usize::MAX, 7, 0).unwrap_err().to_string();
        assert!(err.starts_with("--seeds 18446744073709551615 is more than the most, 1000"), "{err}");
        let err = seeds(1, 10_000_000, 7, 0).unwrap_err().to_string();
        assert!(err.contains("it would make 70,000,000 training runs (7 per seed)"), "{err}");
        assert_eq!(seeds(u64::MAX - 1001, 2, 7, 1000).unwrap(), [u64::MAX - 1001, u64::MAX - 1000]);
        let err = seeds(u64::MAX, 2, 7, 0).unwrap_err().to_string();
        assert_eq!(
            err,
            "--seed 18446744073709551615 is too large: 2 seeds from it pass 18446744073709551615; the largest first \
             seed is 18446744073709551614"
        );
        let err = seeds(u64::MAX - 1001, 2, 7, 1001).unwrap_err().to_string();
        assert!(err.contains("(plus up to 1001 for robots and the fusion seed)"), "{err}");
    }

    /// Regression: `--robots 100000` was accepted and exhausted memory.
    #[test]
    fn robot_counts_are_bounded_with_the_fusion_memory() {
        let fusion = FusionConfig::default();
        check_robots(lfrl_lab::MAX_ROBOTS, &fusion).unwrap();
        let err = check_robots(100_000, &fusion).unwrap_err().to_string();
        assert!(err.starts_with("--robots 100000 is more than the most, 64"), "{err}");
        let big = FusionConfig { samples: 10_000_000, ..FusionConfig::default() };
        let err = check_robots(13, &big).unwrap_err().to_string();
        assert!(err.starts_with("--samples 10000000 with 14 models would take 8.8 GB"), "{err}");
    }

    #[test]
    fn the_stores_of_every_seed_are_named_once() {
        assert_eq!(seed_stores("runs/x/store/"), "runs/x/store/seed-<n>");
        assert_eq!(seed_stores("memory://"), "memory://");
    }
}
