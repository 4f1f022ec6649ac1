//! `--shard K/N`, `--shards N`, `--collect`, `--wait`: an experiment split over processes that
//! share one `--store` (`lfrl_lab::shards`), and its gathering.

use std::time::Duration;

use anyhow::{Result, bail};
use lfrl_lab::Partial;
use lfrl_lab::shards::{SeedState, Shard, seeds_text};

use super::StoreOption;

/// What `--help` says of sharding, after the flags.
pub const SHARD_HELP: &str = "Sharded runs: every shard (--shard K/N, or SLURM_ARRAY_TASK_ID with \
SLURM_ARRAY_TASK_COUNT, or JOB_COMPLETION_INDEX with --shards N) runs the seeds at positions K-1, K-1+N, .. (seed \
i of --seed S goes to shard (i - S) mod N + 1) into the shared --store, and records their results there \
create-only; a shard run again runs nothing it recorded. `--collect --store URL --out DIR` with the same flags \
writes the tables, CSV files and pictures from what the store holds, labelled partial when shards are missing.";

/// How an experiment is split: the flags every experiment that can be sharded takes.
#[derive(clap::Args)]
pub struct ShardFlags {
    /// Run shard K of N (1 <= K <= N) of the experiment into the shared --store; wins over
    /// SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT (K = ID - SLURM_ARRAY_TASK_MIN + 1) and
    /// JOB_COMPLETION_INDEX (K = index + 1, with --shards N).
    #[arg(long, value_name = "K/N", value_parser = parse_shard, conflicts_with = "collect")]
    pub shard: Option<Shard>,
    /// The number of shards, for a shard whose index is JOB_COMPLETION_INDEX (a Kubernetes
    /// Indexed Job: its completions); with --collect, to name the missing shards.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub shards: Option<u32>,
    /// Write the tables, CSV files and pictures of a sharded experiment from what --store
    /// holds (run with the shards' flags); labelled partial, naming them, when shards are missing.
    #[arg(long)]
    pub collect: bool,
    /// How long a shard waits for another shard's results it needs (e.g. Table 1's test runs
    /// wait for the lifelong loops of other shards' seeds).
    #[arg(long, value_name = "DURATION", default_value = "2h", value_parser = parse_wait)]
    pub wait: Duration,
}

/// How a command runs the experiment.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Mode {
    /// All of it, in this process.
    Whole,
    /// One shard; the text says where its index came from.
    Shard(Shard, String),
    /// Gather the shards' results.
    Collect,
}

impl ShardFlags {
    /// The mode of these flags and the environment; a shard or `--collect` needs `--store`.
    pub fn mode(&self, store: &StoreOption) -> Result<Mode> {
        let mode = if self.collect {
            Mode::Collect
        } else {
            match shard_of(self.shard, self.shards, &|name| std::env::var(name).ok().filter(|v| !v.is_empty()))? {
                Some((shard, from)) => Mode::Shard(shard, from),
                None => Mode::Whole,
            }
        };
        if mode != Mode::Whole && store.store.is_none() {
            let what = match &mode {
                Mode::Shard(shard, from) => format!("shard {shard} ({from})"),
                _ => "--collect".to_string(),
            };
            bail!("{what} needs --store URL: the store every shard of the experiment shares");
        }
        Ok(mode)
    }
}

fn parse_shard(text: &str) -> Result<Shard, String> {
    let (k, n) = text.split_once('/').ok_or_else(|| format!("{text:?} is not K/N (e.g. 2/3)"))?;
    let number = |part: &str| part.trim().parse::<usize>().map_err(|_| format!("{text:?} is not K/N (e.g. 2/3)"));
    let (k, n) = (number(k)?, number(n)?);
    if n > 1000 {
        return Err(format!("{n} shards is more than the most, 1000"));
    }
    Shard::new(k, n)
}

fn parse_wait(text: &str) -> Result<Duration, String> {
    humantime::parse_duration(text).map_err(|e| format!("{e} (e.g. 30s, 5m, 2h)"))
}

/// The shard of `--shard`, else of the Slurm or Kubernetes variables `var` reads, with where it
/// came from; `None` for a whole experiment.
fn shard_of(
    flag: Option<Shard>,
    count: Option<u32>,
    var: &dyn Fn(&str) -> Option<String>,
) -> Result<Option<(Shard, String)>> {
    if let Some(shard) = flag {
        return Ok(Some((shard, "--shard".to_string())));
    }
    let number = |name: &str| -> Result<Option<u64>> {
        match var(name) {
            None => Ok(None),
            Some(text) => match text.trim().parse::<u64>() {
                Ok(n) => Ok(Some(n)),
                Err(_) => bail!("{name}={text:?} is not a whole number"),
            },
        }
    };
    if let Some(id) = number("SLURM_ARRAY_TASK_ID")? {
        let Some(n) = number("SLURM_ARRAY_TASK_COUNT")? else {
            bail!(
                "SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not: run in a Slurm job array, or pass --shard K/N"
            );
        };
        let min = number("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        let step = number("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
        let from = format!("SLURM_ARRAY_TASK_ID={id} of SLURM_ARRAY_TASK_COUNT={n} from {min}");
        if id < min || (id - min) % step != 0 {
            bail!("{from} (step {step}) is not a task of the array");
        }
        let k = (id - min) / step + 1;
        let shard = Shard::new(k as usize, n as usize).map_err(|e| anyhow::anyhow!("{from}: {e}"))?;
        return Ok(Some((shard, from)));
    }
    if let Some(index) = number("JOB_COMPLETION_INDEX")? {
        let Some(n) = count else {
            bail!(
                "JOB_COMPLETION_INDEX={index} is set (a Kubernetes Indexed Job) but --shards N is not: pass the Job's \
                 completions as --shards"
            );
        };
        let from = format!("JOB_COMPLETION_INDEX={index} of --shards {n}");
        let shard = Shard::new(index as usize + 1, n as usize).map_err(|e| anyhow::anyhow!("{from}: {e}"))?;
        return Ok(Some((shard, from)));
    }
    if count.is_some() {
        bail!("--shards N counts the shards of JOB_COMPLETION_INDEX or --collect; for one shard pass --shard K/N");
    }
    Ok(None)
}

/// The seeds `shard` runs of `seeds` whose stores under `store` hold nothing yet, and those it
/// recorded before (a shard run again runs nothing twice). A seed whose store was started but
/// holds no record is refused.
pub fn shard_seeds(shard: Shard, seeds: &[u64], store: &str) -> Result<(Vec<u64>, Vec<u64>)> {
    let (mut todo, mut done) = (Vec::new(), Vec::new());
    for seed in shard.pick(seeds) {
        match lfrl_lab::shards::seed_state(&lfrl_lab::lifelong::seed_store_url(store, seed))? {
            SeedState::Fresh => todo.push(seed),
            SeedState::Done => done.push(seed),
            SeedState::Started(message) => return Err(seed_started(shard, seed, &message)),
        }
    }
    Ok((todo, done))
}

/// The error of a shard whose seed's store holds a started loop and no record
/// ([`SeedState::Started`]): it may be another copy of the shard running now.
pub fn seed_started(shard: Shard, seed: u64, message: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "shard {shard}, seed {seed}: {message}; if another copy of shard {shard} runs with this --store at once \
         (e.g. a requeued job whose first attempt still runs), let it finish: its record is the seed's and a shard \
         run after it runs nothing"
    )
}

/// The error of a shard's lifelong loop of `seeds` that failed with `error`, saying when
/// another process wrote the same seed's store at once (two copies of one shard: the second
/// finds generations or privates it did not expect).
pub fn loop_failed(error: lfrl_lab::Error, shard: Shard, seeds: &[u64], store: &str) -> anyhow::Error {
    let mut recorded = Vec::new();
    for &seed in seeds {
        if lfrl_lab::shards::loop_done(store, seed).unwrap_or(false) {
            recorded.push(seed);
        }
    }
    if !recorded.is_empty() {
        return anyhow::anyhow!(
            "shard {shard}: another process recorded the lifelong loop of {} in {} while this one ran it: another \
             copy of shard {shard} ran with this --store at once; its record is kept and this copy recorded nothing \
             ({error})",
            seeds_text(&recorded),
            super::seed_stores(store)
        );
    }
    anyhow::anyhow!(
        "shard {shard}, {}: {error}; if another copy of shard {shard} runs with this --store at once (e.g. a \
         requeued job whose first attempt still runs), the second fails so: let the first finish, its record is \
         the seed's and a shard run after it runs nothing",
        seeds_text(seeds)
    )
}

/// The label of a shard's own outputs: only its seeds.
pub fn shard_partial(shard: Shard, seeds: &[u64]) -> Partial {
    Partial::new(format!(
        "shard {shard} of the experiment, {}; `--collect` gathers every shard's from the store",
        seeds_text(seeds)
    ))
}

/// Refuse a `--collect` that found no seed's records at all (`missing` is every one of
/// `seeds`): a wrong `--store`, or shards that never ran, not a partial experiment.
pub fn refuse_nothing_found(missing: &[u64], seeds: &[u64], store: &str) -> Result<()> {
    if !seeds.is_empty() && missing.len() == seeds.len() {
        bail!(
            "nothing to collect: none of {} has results in {} (did the shards run with this --store?)",
            seeds_text(seeds),
            crate::experiment::seed_stores(store)
        );
    }
    Ok(())
}

/// The label of a `--collect` that found no record of the runs `missing` (their numbers and
/// seeds) of `planned` runs of `what` (`test runs`, `transfer runs`): naming their shards
/// (`shard_of(run, shards)`) when `shards` is known, and the lifelong loop's label after it.
/// The loop's label alone when no run is missing.
pub fn missing_runs_partial(
    what: &str,
    missing: &[(u32, u64)],
    planned: usize,
    shards: Option<u32>,
    shard_of: impl Fn(usize, usize) -> usize,
    loop_partial: Option<&Partial>,
) -> Option<Partial> {
    if missing.is_empty() {
        return loop_partial.cloned();
    }
    let mut partial = Partial::new(format!("{} of {planned} {what} missing in the store", missing.len()));
    if let Some(n) = shards {
        let mut named: Vec<usize> = missing.iter().map(|&(j, _)| shard_of(j as usize, n as usize)).collect();
        named.sort();
        named.dedup();
        let list: Vec<String> = named.iter().map(|k| format!("{k}/{n}")).collect();
        partial.details.push(format!("no {what} of shard {}", list.join(", ")));
    }
    if let Some(loop_partial) = loop_partial {
        partial.details.push(loop_partial.line());
    }
    Some(partial)
}

/// The label of a `--collect` that found no record of `missing` seeds of `seeds`, naming
/// their shards when `shards` is known.
pub fn missing_partial(missing: &[u64], seeds: &[u64], shards: Option<u32>, what: &str) -> Option<Partial> {
    if missing.is_empty() {
        return None;
    }
    let mut partial = Partial::new(format!("{} of {} missing in the store", seeds_text(missing), seeds.len()));
    if let Some(n) = shards {
        let mut named: Vec<usize> = missing
            .iter()
            .filter_map(|s| seeds.iter().position(|x| x == s))
            .map(|i| Shard::of(i, n as usize))
            .collect();
        named.dedup();
        named.sort();
        named.dedup();
        let list: Vec<String> = named.iter().map(|k| format!("{k}/{n}")).collect();
        partial.details.push(format!("no {what} of shard {}", list.join(", ")));
    }
    Some(partial)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |name| pairs.iter().find(|(n, _)| *n == name).map(|(_, v)| v.to_string())
    }

    #[test]
    fn the_shard_comes_from_the_flag_then_slurm_then_kubernetes() {
        let two = Shard::new(2, 3).unwrap();
        let slurm = [("SLURM_ARRAY_TASK_ID", "3"), ("SLURM_ARRAY_TASK_COUNT", "3"), ("SLURM_ARRAY_TASK_MIN", "1")];
        assert_eq!(shard_of(Some(two), None, &env(&slurm)).unwrap().unwrap().0, two);
        let (shard, from) = shard_of(None, None, &env(&slurm)).unwrap().unwrap();
        assert_eq!(
            (shard, from.as_str()),
            (Shard::new(3, 3).unwrap(), "SLURM_ARRAY_TASK_ID=3 of SLURM_ARRAY_TASK_COUNT=3 from 1")
        );
        let zero = [("SLURM_ARRAY_TASK_ID", "0"), ("SLURM_ARRAY_TASK_COUNT", "3")];
        assert_eq!(shard_of(None, None, &env(&zero)).unwrap().unwrap().0, Shard::new(1, 3).unwrap());
        let stepped = [
            ("SLURM_ARRAY_TASK_ID", "5"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_STEP", "2"),
        ];
        assert_eq!(shard_of(None, None, &env(&stepped)).unwrap().unwrap().0, Shard::new(3, 3).unwrap());
        let k8s = [("JOB_COMPLETION_INDEX", "0")];
        assert_eq!(shard_of(None, Some(2), &env(&k8s)).unwrap().unwrap().0, Shard::new(1, 2).unwrap());
        assert_eq!(shard_of(None, None, &env(&[])).unwrap(), None);
    }

    #[test]
    fn bad_shard_values_are_named() {
        let err = |flag, count, pairs: &[(&str, &str)]| shard_of(flag, count, &env(pairs)).unwrap_err().to_string();
        assert!(err(None, None, &[("JOB_COMPLETION_INDEX", "1")]).contains("--shards N is not"));
        assert!(err(None, Some(2), &[("JOB_COMPLETION_INDEX", "2")]).contains("shard 3 of 2 is not one of 1..=2"));
        assert!(
            err(None, None, &[("SLURM_ARRAY_TASK_ID", "x")])
                .contains("SLURM_ARRAY_TASK_ID=\"x\" is not a whole number")
        );
        assert!(err(None, None, &[("SLURM_ARRAY_TASK_ID", "1")]).contains("SLURM_ARRAY_TASK_COUNT is not"));
        assert!(
            err(None, None, &[("SLURM_ARRAY_TASK_ID", "5"), ("SLURM_ARRAY_TASK_COUNT", "3")]).contains("shard 6 of 3")
        );
        assert!(err(None, Some(3), &[]).contains("for one shard pass --shard K/N"));
        assert_eq!(parse_shard("2/3").unwrap(), Shard::new(2, 3).unwrap());
        assert_eq!(parse_shard("3").unwrap_err(), "\"3\" is not K/N (e.g. 2/3)");
        assert_eq!(parse_shard("0/3").unwrap_err(), "shard 0 of 3 is not one of 1..=3");
        assert_eq!(parse_shard("a/b").unwrap_err(), "\"a/b\" is not K/N (e.g. 2/3)");
    }

    #[test]
    fn a_missing_seed_names_its_shard() {
        let partial = missing_partial(&[2, 5], &[1, 2, 3, 4, 5], Some(3), "results").unwrap();
        assert_eq!(partial.what, "seeds 2, 5 of 5 missing in the store");
        assert_eq!(partial.details, ["no results of shard 2/3"]);
        assert!(missing_partial(&[], &[1], None, "results").is_none());
    }
}
