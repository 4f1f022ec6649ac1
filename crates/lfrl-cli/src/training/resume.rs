//! `lfrl train --resume RUN_DIR`: a [`Job`] of the stopped runs' training states.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use lfrl_cloud::Store;

use super::{Job, JobRun, LivePlan};
use crate::checkpoints::ResumeEntries;
use crate::run_dir::RunConfig;

/// The flags `lfrl train --resume` takes besides RUN_DIR.
pub struct Resume {
    /// `--threads`; default: one per run, at most the number of cores.
    pub threads: Option<usize>,
    /// `--quiet`.
    pub quiet: bool,
    /// `--json`.
    pub json: bool,
    /// `--checkpoint-every`; default: the states' own.
    pub checkpoint_every: Option<u64>,
    /// `--live`.
    pub live: Option<LivePlan>,
}

/// The training states of a run folder, sorted; refused when there is none.
fn state_paths(dir: &Path) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        bail!("--resume {}: no such run folder", dir.display());
    }
    let folder = dir.join(crate::checkpoints::FOLDER);
    let mut paths: Vec<PathBuf> = match std::fs::read_dir(&folder) {
        Ok(entries) => entries
            .filter_map(|entry| entry.ok().map(|e| e.path()))
            .filter(|path| path.extension().is_some_and(|e| e == "state") && path.is_file())
            .collect(),
        Err(_) => Vec::new(),
    };
    paths.sort();
    if paths.is_empty() {
        bail!(
            "--resume {}: nothing to resume, {} holds no training state (a run saves its state every \
             --checkpoint-every steps and when Ctrl-C or SIGTERM stops it, and removes it when it finishes)",
            dir.display(),
            folder.display()
        );
    }
    Ok(paths)
}

impl Job {
    /// `lfrl train --resume RUN_DIR`: the runs of RUN_DIR's training states, with the settings
    /// they carry.
    pub fn resume(dir: &Path, flags: Resume) -> Result<Job> {
        let paths = state_paths(dir)?;
        let mut runs = Vec::new();
        let mut settings = None;
        for path in paths {
            let state = lfrl_rl::TrainState::load(&path)?;
            let entries: ResumeEntries = state
                .extra()
                .with_context(|| format!("{}: the state's entries are not lfrl train's", path.display()))?;
            let out = entries.out(dir).map_err(|e| anyhow::anyhow!("--resume {}: {e}", path.display()))?;
            // The model's folder must still be there (the run is not trained for nothing).
            crate::output::check_writable("the resumed run's model file", &out)?;
            let name = entries.name.clone();
            let events = entries
                .tensorboard(dir)
                .map_err(|e| anyhow::anyhow!("--resume {}: {e}", path.display()))?
                .map(super::EventsAt::File);
            settings.get_or_insert((
                entries.eval_episodes,
                entries.upload,
                entries.robot,
                entries.key,
                entries.checkpoint_every,
            ));
            let metrics = dir.join(&entries.metrics);
            let request = state.request().clone();
            runs.push(JobRun { name, request, out, mcap: None, metrics, events, state: Some(state) });
        }
        let (eval_episodes, upload, robot, key, every) = settings.expect("at least one state");
        let checkpoint_every = flags.checkpoint_every.or(every);
        super::check_checkpoint_every(checkpoint_every)?;
        let config = RunConfig { dqn: runs[0].request.dqn.clone(), sim: runs[0].request.sim.clone() };
        let threads = flags.threads.unwrap_or(runs.len().min(super::cores())).max(1);
        if upload.is_some() {
            super::check_upload_recurrent(&config.dqn)?;
        }
        let key = super::read_upload_key(key.as_deref(), robot.as_deref()).context("--resume")?;
        let store = upload.as_deref().map(Store::open_or_create).transpose()?;
        if let Some(store) = &store {
            // The store's spec, and its enrolled robots, may have changed since the run stopped.
            super::check_upload_spec(store, &config)?;
            super::check_upload_signer(store, key.as_ref(), robot.as_deref())?;
        }
        Ok(Job {
            config,
            runs,
            run_dir: dir.to_path_buf(),
            threads,
            eval_episodes,
            quiet: flags.quiet,
            json: flags.json,
            upload_url: upload.clone(),
            upload: store,
            robot,
            key,
            mcap_every: 1,
            live: flags.live,
            checkpoint_every,
            resumed: true,
            out_dir: None,
        })
    }
}
