//! `lfrl train --checkpoint-every N` and `lfrl train --resume RUN_DIR`.

use std::path::Path;

use crate::util::{fails, ok};
#[cfg(unix)]
use crate::util::{interrupt, spawn, wait_until};

/// The episode log without its wall-clock column.
fn episodes_without_wall(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines().map(|line| line.rsplit_once(',').unwrap().0.to_string()).collect()
}

/// The metrics log without its steps-per-second column (`charts/SPS`, the 8th).
fn metrics_without_sps(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    let without = |line: &str| -> String {
        let cells: Vec<&str> = line.split(',').enumerate().filter(|&(i, _)| i != 7).map(|(_, c)| c).collect();
        cells.join(",")
    };
    text.lines().map(without).collect()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The issue's test, from the CLI: a run stopped by a real SIGINT after its first checkpoint and
/// resumed ends with the model file, bit for bit, of the run that never stopped; its episode log
/// and metrics log have the same rows (wall times and steps per second aside) and its summary
/// says where it resumed; the finished run
/// removes its training state and keeps the checkpoints' models.
#[cfg(unix)]
#[test]
fn a_run_stopped_by_sigint_and_resumed_ends_with_the_model_of_the_run_that_never_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let train = ["train", "--env", "env3", "--steps", "60000", "--checkpoint-every", "3000", "--keep-states", "300"];
    fn with<'a>(train: &[&'a str], run: &'a str) -> Vec<&'a str> {
        [train, &["--run-dir", run, "--eval-episodes", "5", "-q"]].concat()
    }
    ok(&with(&train, "straight"), d);

    let (child, pid) = spawn(&with(&train, "cut"), d);
    let first = d.join("cut/checkpoints/env3-3000.st");
    wait_until(120, "no checkpoint written", || first.exists());
    interrupt(&pid);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("the training state (cut/checkpoints/env3.state); continue with: lfrl train --resume cut"),
        "{stderr}"
    );
    let stopped = json(&d.join("cut/summary.json"))[0]["stopped_at_step"].as_u64().unwrap();
    assert!((3_000..60_000).contains(&stopped), "{stopped}");
    let state = lfrl_rl::TrainState::load(&d.join("cut/checkpoints/env3.state")).unwrap();
    assert_eq!(state.steps_done(), stopped, "the state is saved where the signal stopped the run");

    let summary = ok(&["train", "--resume", "cut"], d);
    assert!(summary.contains("resumed (env3) at step"), "{summary}");
    let straight = std::fs::read(d.join("straight/env3.st")).unwrap();
    assert_eq!(std::fs::read(d.join("cut/env3.st")).unwrap(), straight, "the resumed model is bit-identical");
    assert_eq!(
        episodes_without_wall(&d.join("cut/episodes-env3.csv")),
        episodes_without_wall(&d.join("straight/episodes-env3.csv"))
    );
    let metrics = metrics_without_sps(&d.join("cut/metrics.csv"));
    assert_eq!(
        metrics[0],
        "global_step,losses/td_loss,losses/q_values,losses/td_error_abs,losses/grad_norm,losses/target_abs_q,charts/epsilon,charts/mean_return,charts/episodes"
    );
    assert_eq!(metrics.len(), 1 + 12, "a row every 5,000 steps");
    assert_eq!(metrics, metrics_without_sps(&d.join("straight/metrics.csv")));
    let resumed = json(&d.join("cut/summary.json"));
    let never = json(&d.join("straight/summary.json"));
    assert_eq!(resumed[0]["resumed_at_step"].as_u64(), Some(stopped));
    assert!(resumed[0].get("stopped_at_step").is_none());
    for field in ["env_steps", "episodes", "steps_to_requirement", "last20_return", "eval"] {
        assert_eq!(resumed[0][field], never[0][field], "{field}");
    }
    assert!(!d.join("cut/checkpoints/env3.state").exists(), "a finished run removes its state");
    let snapshot = lfrl_rl::ModelFile::load(&d.join("cut/checkpoints/env3-57000.st")).unwrap();
    assert_eq!(snapshot.meta.checkpoint_step, Some(57000));
    assert_eq!(snapshot.meta.env_steps, 57_000);
    assert_eq!(
        std::fs::read(d.join("cut/checkpoints/env3-57000.st")).unwrap(),
        std::fs::read(d.join("straight/checkpoints/env3-57000.st")).unwrap()
    );
    let record = &never[0]["checkpoints"];
    assert_eq!(record["saved"].as_u64(), Some(19));
    assert_eq!(record["last_step"].as_u64(), Some(57_000));
    assert!(record["state_bytes"].as_u64().unwrap() > 1_000_000, "{record}");
}

#[test]
fn resume_refuses_a_folder_without_states_a_corrupt_state_and_other_flags() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let err = fails(&["train", "--resume", "nowhere"], d);
    assert!(err.contains("--resume nowhere: no such run folder"), "{err}");
    ok(
        &[
            "train",
            "--env",
            "env1",
            "--steps",
            "800",
            "--checkpoint-every",
            "300",
            "--run-dir",
            "r",
            "--eval-episodes",
            "0",
            "-q",
        ],
        d,
    );
    let err = fails(&["train", "--resume", "r"], d);
    assert!(err.contains("--resume r: nothing to resume, r/checkpoints holds no training state"), "{err}");
    std::fs::write(d.join("r/checkpoints/env1.state"), std::fs::read(d.join("r/checkpoints/env1-300.st")).unwrap())
        .unwrap();
    let err = fails(&["train", "--resume", "r"], d);
    assert!(
        err.contains("training state r/checkpoints/env1.state: this is a model file, not a training state"),
        "{err}"
    );
    std::fs::write(d.join("r/checkpoints/env1.state"), b"\x10\x00\x00\x00\x00\x00\x00\x00{\"a\":").unwrap();
    let err = fails(&["train", "--resume", "r"], d);
    assert!(err.contains("training state r/checkpoints/env1.state: not a valid safetensors file"), "{err}");
    let err = fails(&["train", "--resume", "r", "--steps", "10"], d);
    assert!(err.contains("the argument '--resume <RUN_DIR>' cannot be used with '--steps <N>'"), "{err}");
    for every in ["1", "99"] {
        let err = fails(&["train", "--env", "env1", "--checkpoint-every", every], d);
        assert!(err.contains(&format!("--checkpoint-every must be at least 100 steps, got {every}")), "{err}");
    }
}

#[cfg(unix)]
#[test]
fn a_training_state_given_as_a_model_is_named_for_what_it_is() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(
        &[
            "train",
            "--env",
            "env1",
            "--steps",
            "2000",
            "--checkpoint-every",
            "500",
            "--run-dir",
            "r",
            "--eval-episodes",
            "0",
            "-q",
        ],
        d,
    );
    // A finished run removed its state; stopping one keeps it.
    let (child, pid) = spawn(&["train", "--env", "env1", "--steps", "5000000", "--run-dir", "s", "-q"], d);
    let csv = d.join("s/episodes-env1.csv");
    wait_until(120, "no episodes logged", || std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) >= 3);
    interrupt(&pid);
    assert_eq!(child.wait_with_output().unwrap().status.code(), Some(130));
    let err = fails(&["inspect", "s/checkpoints/env1.state"], d);
    assert!(err.contains("s/checkpoints/env1.state: this is a training state, not a model: `lfrl train --resume RUN_DIR` continues it"), "{err}");
    ok(&["inspect", "r/checkpoints/env1-500.st"], d);
}
