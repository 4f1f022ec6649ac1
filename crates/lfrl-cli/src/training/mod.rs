//! Training runs as `lfrl train` and `lfrl transfer` run them: a [`Plan`] (the flags applied
//! to the config) becomes a [`Job`] (every input read and checked), which trains, saves,
//! evaluates and writes the run folder.
//!
//! - `start.rs`: what the runs start from (`--init`, `--features`) and the DQN flags.
//! - `resume.rs`: a job of a run folder's training states (`--resume`).
//! - `run.rs`: [`Job::run`]: the observers, training, saving and uploads.
//! - `summary.rs`: `summary.json` and the printed table, with each run's evaluation.
//! - `paths.rs`: where the models, logs and recordings go.

mod paths;
mod resume;
mod run;
mod start;
mod summary;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use lfrl_cloud::{RobotKey, Store};
use lfrl_rl::{Start, TrainRequest};

pub use resume::Resume;
pub use start::{apply_exploration, apply_hidden, resolve_start};

use crate::args::{Flags, JobFlags, TrainingFlags};
use crate::checkpoints::ResumeEntries;
use crate::run_dir::RunConfig;

/// `--live [ADDR]` and `--live-speed X` of `lfrl train`.
#[derive(Clone, Copy)]
pub struct LivePlan {
    /// Where the server listens.
    pub addr: std::net::SocketAddr,
    /// How many times faster than the robot shown episodes play.
    pub speed: f64,
}

/// `--mcap [FILE]` and `--mcap-every N` of `lfrl train`.
pub struct McapPlan {
    /// The file; `None`: `RUN_DIR/run.mcap`.
    pub file: Option<PathBuf>,
    /// Every this many episodes one is recorded step by step.
    pub every: u64,
}

/// A `lfrl train` or `lfrl transfer` job as its flags give it, before any check: the config
/// with the flags applied, what the runs start from, where they go.
pub struct Plan<'a> {
    /// `--config` (or the defaults) with the flags' values in.
    pub config: RunConfig,
    /// Which flags set which fields, for errors.
    pub flags: Flags,
    /// What every run starts from.
    pub start: Start,
    /// The model files `start` was read from: no output may overwrite them.
    pub inputs: Vec<PathBuf>,
    /// The arenas (one run each; repeats of an arena add 1, 2, .. to the seed), outputs,
    /// evaluation and upload.
    pub training: &'a TrainingFlags,
    /// Threads, progress bars, JSON.
    pub job: JobFlags,
    /// `--mcap`.
    pub mcap: Option<McapPlan>,
    /// `--live`.
    pub live: Option<LivePlan>,
    /// `--checkpoint-every`.
    pub checkpoint_every: Option<u64>,
}

/// One run of a [`Job`].
struct JobRun {
    /// `env1`, or `env1-1` for the second run in env1.
    name: String,
    request: TrainRequest,
    /// Where the model goes.
    out: PathBuf,
    /// Where its MCAP recording goes (`--mcap`).
    mcap: Option<PathBuf>,
    /// `--resume`: the state it continues from.
    state: Option<lfrl_rl::TrainState>,
    /// Its metrics log: `RUN_DIR/metrics.csv`, or `metrics-<name>.csv` beside the others'.
    metrics: PathBuf,
    /// `--tensorboard`: where its event file goes.
    events: Option<EventsAt>,
}

/// Where a run's TensorBoard event file goes.
#[derive(Clone, Debug)]
enum EventsAt {
    /// A new run: a new file in this folder (`DIR/<run>`).
    Folder(PathBuf),
    /// A resumed run: its file, continued.
    File(PathBuf),
}

/// Training runs with every input read and checked: what `lfrl train` and `lfrl transfer` run.
pub struct Job {
    /// Written to the run folder's `config.toml`.
    config: RunConfig,
    runs: Vec<JobRun>,
    run_dir: PathBuf,
    threads: usize,
    eval_episodes: usize,
    quiet: bool,
    json: bool,
    /// Where the trained models are uploaded.
    upload: Option<Store>,
    /// `--upload`'s text, for the training states.
    upload_url: Option<String>,
    robot: Option<String>,
    /// `--key`: the key that signs the uploads, and its file (absolute, for the training states).
    key: Option<(PathBuf, RobotKey)>,
    /// `--mcap-every`.
    mcap_every: u64,
    /// `--live`.
    live: Option<LivePlan>,
    /// `--checkpoint-every`.
    checkpoint_every: Option<u64>,
    /// `--resume`: the runs continue from their states.
    resumed: bool,
    /// `--out DIR/`: the models' folder, made with the run folder.
    out_dir: Option<PathBuf>,
}

impl Job {
    /// Check the plan's config (errors name the flags), load the arenas, name the runs and
    /// check their outputs; nothing is written but probe files.
    pub fn new(plan: Plan) -> Result<Job> {
        let Plan { config, flags, start, inputs, training, job, mcap, live, checkpoint_every } = plan;
        let TrainingFlags { env, seed, out, run_dir, force, eval_episodes, upload, robot, key, .. } = training;
        let (seed, force, out) = (*seed, *force, out.as_deref());
        check_config(&config, &flags, checkpoint_every)?;
        let (names, requests) = requests(env, seed, &start, &config)?;
        // Every input is checked before the run folder is made and before training starts.
        let run_dir = run_dir.as_deref().map_or_else(|| paths::default_run_dir(&names, seed), Path::to_path_buf);
        crate::run_dir::check_fresh_folder("--run-dir", &run_dir, force)?;
        let outputs = paths::output_paths(out, &run_dir, &names)?;
        // The folders this job makes: the run folder, and an `--out DIR/` for the models.
        let out_dir = out.filter(|_| outputs.len() > 1 || paths::is_folder(out.unwrap_or(&run_dir)));
        let made: Vec<&Path> = std::iter::once(run_dir.as_path()).chain(out_dir).collect();
        let what = if out.is_some() { "--out" } else { "model file" };
        let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
        for (out, request) in outputs.iter().zip(&requests) {
            crate::run_dir::check_not_an_input(what, out, &inputs)?;
            crate::output::check_replaceable(what, out, force, &made)?;
            paths::warn_other_arena(out, &request.arena.name);
        }
        let metrics = paths::per_run_paths(&run_dir.join("metrics.csv"), &names, "csv");
        paths::check_run_files(&run_dir, &names, &outputs, &metrics)?;
        let mcap_paths = match &mcap {
            Some(plan) => {
                if plan.every == 0 {
                    bail!("--mcap-every must be at least 1, got 0");
                }
                let paths = paths::mcap_paths(plan.file.as_deref(), &run_dir, &names);
                for path in &paths {
                    crate::mcap_log::check_target(path, force, &made)?;
                }
                paths.into_iter().map(Some).collect()
            }
            None => vec![None; names.len()],
        };
        paths::check_distinct(&run_dir, &names, what, &outputs, &mcap_paths, &metrics)?;
        let events = event_folders(training.tensorboard.as_ref(), &run_dir, &names, force)?;
        let threads = job.threads.unwrap_or(requests.len().min(cores())).max(1);
        let runs = names
            .into_iter()
            .zip(requests)
            .zip(outputs)
            .zip(mcap_paths)
            .zip(metrics)
            .zip(events)
            .map(|(((((name, request), out), mcap), metrics), events)| JobRun {
                name,
                request,
                out,
                mcap,
                metrics,
                events,
                state: None,
            })
            .collect();
        // Last of the checks: a local store's folder is made here.
        if let Some(url) = upload {
            check_upload_recurrent(&config.dqn)?;
            crate::store_input::check_lasting("--upload", url)?;
        }
        let key = read_upload_key(key.as_deref(), robot.as_deref())?;
        let upload_url = upload.clone();
        let upload = upload.as_deref().map(Store::open_or_create).transpose()?;
        if let Some(store) = &upload {
            check_upload_spec(store, &config)?;
            check_upload_signer(store, key.as_ref(), robot.as_deref())?;
        }
        let robot = robot.clone();
        let mcap_every = mcap.map_or(1, |plan| plan.every);
        Ok(Job {
            config,
            runs,
            run_dir,
            threads,
            eval_episodes: *eval_episodes,
            quiet: job.quiet.quiet,
            json: job.json.json,
            upload,
            upload_url,
            robot,
            key,
            mcap_every,
            live,
            checkpoint_every,
            resumed: false,
            out_dir: out_dir.map(Path::to_path_buf),
        })
    }

    /// The entries a run's training state carries for `--resume`; `events`: its event file.
    fn state_entries(&self, run: &JobRun, events: Option<&Path>) -> ResumeEntries {
        ResumeEntries {
            name: run.name.clone(),
            out: run.out.clone(),
            out_absolute: std::path::absolute(&run.out).unwrap_or_else(|_| run.out.clone()),
            out_in_run: crate::output::relative_inside(&run.out, &self.run_dir),
            eval_episodes: self.eval_episodes,
            upload: self.upload_url.clone(),
            robot: self.robot.clone(),
            key: self.key.as_ref().map(|(file, _)| file.clone()),
            checkpoint_every: self.checkpoint_every,
            metrics: file_name(&run.metrics),
            tensorboard: events.map(|file| {
                crate::output::relative_inside(file, &self.run_dir)
                    .unwrap_or_else(|| std::path::absolute(file).unwrap_or_else(|_| file.to_path_buf()))
            }),
            lfrl_version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }
}

/// `--tensorboard [DIR]`: each run's folder `DIR/<run>` (DIR defaults to `RUN_DIR/tensorboard`),
/// checked; `None` for every run without the flag.
fn event_folders(
    tensorboard: Option<&Option<PathBuf>>,
    run_dir: &Path,
    names: &[String],
    force: bool,
) -> Result<Vec<Option<EventsAt>>> {
    let Some(dir) = tensorboard else { return Ok(vec![None; names.len()]) };
    let dir = dir.clone().unwrap_or_else(|| run_dir.join(crate::tensorboard::FOLDER));
    let mut folders = Vec::new();
    for name in names {
        let folder = crate::tensorboard::run_folder(&dir, name);
        crate::tensorboard::check_folder(&folder, force)?;
        folders.push(Some(EventsAt::Folder(folder)));
    }
    Ok(folders)
}

/// The number of cores, for the default `--threads`.
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Refuse an `--upload` store whose spec is not the one the run's models will have (the
/// simulator's observation over `[dqn] history`): they would be refused after training, so
/// refuse them before step 0.
pub fn check_upload_spec(store: &Store, config: &RunConfig) -> Result<()> {
    let obs = lfrl_rl::with_history(lfrl_rl::obs_spec(&config.sim), config.dqn.history);
    let spec = lfrl_cloud::StoreSpec { obs, actions: lfrl_rl::action_spec() };
    store.check_spec(&spec).map_err(|error| match error {
        lfrl_cloud::Error::Refused(reason) => {
            anyhow::anyhow!("--upload {}: the trained models would be refused: {reason}", store.url())
        }
        other => other.into(),
    })
}

/// `--key`, read and checked before the store is opened (or made): the key and its file,
/// absolute. A key signs for a robot, so it needs `--robot`.
pub fn read_upload_key(file: Option<&Path>, robot: Option<&str>) -> Result<Option<(PathBuf, RobotKey)>> {
    let Some(file) = file else { return Ok(None) };
    let key = crate::store_input::read_key("--key", file)?;
    if robot.is_none() {
        bail!("--key signs for a robot: give --robot NAME");
    }
    Ok(Some((std::path::absolute(file).unwrap_or_else(|_| file.to_path_buf()), key)))
}

/// Refuse an `--upload` store that would refuse the trained models' uploads, signed with `key`
/// or not, before step 0: an unsigned upload into a store that enrolls robots, a key that is
/// not the enrolled key of `robot`.
pub fn check_upload_signer(store: &Store, key: Option<&(PathBuf, RobotKey)>, robot: Option<&str>) -> Result<()> {
    let public_key = key.map(|(_, key)| key.public_key());
    store.check_signer(public_key.as_ref(), robot, lfrl_cloud::Wording::CLI).map_err(|error| match error {
        lfrl_cloud::Error::Refused(reason) => {
            anyhow::anyhow!("--upload {}: the trained models would be refused: {reason}", store.url())
        }
        other => other.into(),
    })
}

/// Refuse `--upload` for recurrent runs before step 0: the cloud fuses feed-forward models,
/// and the store would refuse theirs after training.
pub fn check_upload_recurrent(dqn: &lfrl_rl::DqnConfig) -> Result<()> {
    if dqn.recurrent.is_active() {
        anyhow::bail!(
            "--upload: a recurrent run ([dqn.recurrent] units = {}) makes models the cloud cannot fuse (their \
             Q-values depend on the episode so far); train without --upload, or without the layer",
            dqn.recurrent.units
        );
    }
    Ok(())
}

/// The fewest steps between two checkpoints: each writes the whole training state (megabytes:
/// the replay buffer), and SB3's `CheckpointCallback` users pick tens of thousands.
pub const MIN_CHECKPOINT_EVERY: u64 = 100;

/// Refuse checkpoints more often than every [`MIN_CHECKPOINT_EVERY`] steps.
pub fn check_checkpoint_every(every: Option<u64>) -> Result<()> {
    match every {
        Some(every) if every < MIN_CHECKPOINT_EVERY => bail!(
            "--checkpoint-every must be at least {MIN_CHECKPOINT_EVERY} steps, got {every}: each checkpoint \
             writes the whole training state (the replay buffer: megabytes) and a model file"
        ),
        _ => Ok(()),
    }
}

/// Refuse a config that trains nothing, and checkpoints the backend cannot write; errors name
/// the flags.
fn check_config(config: &RunConfig, flags: &Flags, checkpoint_every: Option<u64>) -> Result<()> {
    config.dqn.validate().map_err(|e| flags.rl(e))?;
    config.sim.validate().map_err(|e| flags.sim(e))?;
    if config.dqn.total_timesteps == 0 {
        // One rule with `lifelong` and `reproduce`: a run of no steps is refused, not saved as
        // an untrained model.
        bail!(
            "{} must be at least 1: 0 steps train nothing",
            flags.flag_of("total_timesteps").unwrap_or("total_timesteps in --config")
        );
    }
    check_checkpoint_every(checkpoint_every)?;
    if checkpoint_every.is_some() && config.dqn.backend != lfrl_rl::Backend::Fast {
        bail!("--checkpoint-every needs the fast backend: the candle backend cannot save its optimizer state");
    }
    Ok(())
}

/// The runs of `env`, named and seeded: `env1`, then `env1-1` with seed + 1 for a second run
/// in env1.
fn requests(env: &[String], seed: u64, start: &Start, config: &RunConfig) -> Result<(Vec<String>, Vec<TrainRequest>)> {
    let arenas = env.iter().map(|name| crate::inputs::load_arena(name)).collect::<Result<Vec<_>>>()?;
    let mut seen = BTreeMap::<String, usize>::new();
    let mut names = Vec::new();
    let mut requests = Vec::new();
    for arena in arenas {
        let count = seen.entry(arena.name.clone()).or_default();
        let repeat = *count;
        *count += 1;
        names.push(if repeat == 0 { arena.name.clone() } else { format!("{}-{}", arena.name, repeat) });
        let Some(run_seed) = seed.checked_add(repeat as u64) else {
            bail!(
                "--seed {seed} is too large: repeat {repeat} of {} trains with seed + {repeat}, past {}",
                arena.name,
                u64::MAX
            );
        };
        requests.push(TrainRequest {
            start: start.clone(),
            ..TrainRequest::new(arena, config.sim.clone(), config.dqn.clone(), run_seed)
        });
    }
    Ok((names, requests))
}

/// A path's file name (the whole path when it has none), as the training state records the
/// metrics log.
fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned())
}
