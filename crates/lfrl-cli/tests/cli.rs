//! End-to-end tests of the `lfrl` binary, run as a user would.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use lfrl_rl::network::MlpParams;
use lfrl_rl::{ModelFile, ModelMeta, action_spec, obs_spec};
use lfrl_sim::SimConfig;
use rand::SeedableRng;

fn lfrl(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lfrl")).args(args).current_dir(dir).output().expect("run lfrl")
}

fn ok(args: &[&str], dir: &Path) -> String {
    let out = lfrl(args, dir);
    assert!(
        out.status.success(),
        "lfrl {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8(out.stdout).expect("utf-8 stdout")
}

/// Runs lfrl expecting failure; returns stderr.
fn fails(args: &[&str], dir: &Path) -> String {
    let out = lfrl(args, dir);
    assert!(!out.status.success(), "lfrl {args:?} should fail but succeeded");
    assert_eq!(out.status.code(), Some(1), "a refused input exits with 1, not a panic");
    let stderr = String::from_utf8(out.stderr).expect("utf-8 stderr");
    assert!(!stderr.contains("panicked"), "lfrl {args:?} panicked: {stderr}");
    stderr
}

fn train_small(dir: &Path, name: &str, seed: &str) -> PathBuf {
    let out = dir.join(name);
    ok(
        &[
            "train",
            "--env",
            "env1",
            "--steps",
            "3000",
            "--seed",
            seed,
            "--out",
            out.to_str().unwrap(),
            "--run-dir",
            dir.join(format!("run-{name}")).to_str().unwrap(),
            "--eval-episodes",
            "5",
            "--quiet",
        ],
        dir,
    );
    out
}

#[test]
fn arenas_lists_every_builtin() {
    let dir = tempfile::tempdir().unwrap();
    let text = ok(&["arenas"], dir.path());
    for name in ["env1", "env2", "env3", "env4", "test1", "test2", "test3"] {
        assert!(text.contains(name), "{name} missing from:\n{text}");
    }
    let toml = ok(&["arenas", "--show", "env2"], dir.path());
    assert!(toml.contains("name = \"env2\""), "{toml}");
}

#[test]
fn train_writes_model_run_folder_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let a = train_small(dir.path(), "a.st", "7");
    let b = train_small(dir.path(), "b.st", "7");
    let c = train_small(dir.path(), "c.st", "8");
    let bytes_a = std::fs::read(&a).unwrap();
    assert_eq!(bytes_a, std::fs::read(&b).unwrap(), "same seed must give the same model, bit for bit");
    assert_ne!(bytes_a, std::fs::read(&c).unwrap(), "another seed gives another model");
    let run = dir.path().join("run-a.st");
    for file in ["config.toml", "episodes-env1.csv", "summary.json"] {
        assert!(run.join(file).is_file(), "{file} missing from the run folder");
    }
    let csv = std::fs::read_to_string(run.join("episodes-env1.csv")).unwrap();
    assert!(csv.starts_with("arena,seed,episode,global_step,episodic_return"), "{csv}");
    assert!(csv.lines().count() > 2, "episodes were logged");
    // The resolved config repeats the run.
    let d = dir.path().join("d.st");
    ok(
        &[
            "train",
            "--env",
            "env1",
            "--seed",
            "7",
            "--config",
            run.join("config.toml").to_str().unwrap(),
            "--out",
            d.to_str().unwrap(),
            "--eval-episodes",
            "0",
            "--quiet",
            "--run-dir",
            dir.path().join("run-d").to_str().unwrap(),
        ],
        dir.path(),
    );
    assert_eq!(bytes_a, std::fs::read(&d).unwrap(), "config.toml reproduces the run");

    let info: serde_json::Value =
        serde_json::from_str(&ok(&["inspect", a.to_str().unwrap(), "--json"], dir.path())).unwrap();
    assert_eq!(info["obs_spec"]["n_inputs"], 28);
    assert_eq!(info["arena"], "env1");
    assert_eq!(info["env_steps"], 3000);
    assert_eq!(info["layers"][0]["shape"], serde_json::json!([64, 28]));

    let eval: serde_json::Value = serde_json::from_str(&ok(
        &["eval", a.to_str().unwrap(), "--env", "env1", "--episodes", "10", "--json"],
        dir.path(),
    ))
    .unwrap();
    for key in
        ["env", "episodes", "success_rate", "collision_rate", "timeout_rate", "mean_steps_to_goal", "spl", "mean_score"]
    {
        assert!(eval.get(key).is_some(), "eval --json lacks {key}: {eval}");
    }
    let rates = ["success_rate", "collision_rate", "timeout_rate"].map(|k| eval[k].as_f64().unwrap());
    assert!((rates.iter().sum::<f64>() - 1.0).abs() < 1e-9, "every episode ends one way: {rates:?}");
}

#[test]
fn train_several_arenas_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("private");
    ok(
        &[
            "train",
            "--env",
            "env1,env2",
            "--steps",
            "1500",
            "--out",
            out.to_str().unwrap(),
            "--eval-episodes",
            "0",
            "--quiet",
            "--run-dir",
            dir.path().join("run").to_str().unwrap(),
        ],
        dir.path(),
    );
    assert!(out.join("env1.st").is_file() && out.join("env2.st").is_file());
    // Each model is the one training alone would give.
    let alone = dir.path().join("alone.st");
    ok(
        &[
            "train",
            "--env",
            "env2",
            "--steps",
            "1500",
            "--out",
            alone.to_str().unwrap(),
            "--eval-episodes",
            "0",
            "--quiet",
            "--run-dir",
            dir.path().join("run2").to_str().unwrap(),
        ],
        dir.path(),
    );
    assert_eq!(std::fs::read(out.join("env2.st")).unwrap(), std::fs::read(alone).unwrap());
}

#[test]
fn truncated_model_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let good = write_model(dir.path(), "good.st", 28);
    let bytes = std::fs::read(&good).unwrap();
    let bad = dir.path().join("truncated.st");
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let err = fails(&["eval", bad.to_str().unwrap(), "--env", "env1"], dir.path());
    assert!(err.contains("truncated.st") && err.contains("safetensors"), "{err}");
    let err = fails(&["inspect", bad.to_str().unwrap()], dir.path());
    assert!(err.contains("safetensors"), "{err}");
}

#[test]
fn foreign_safetensors_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = vec![0u8; 16];
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2, 2], &data).unwrap();
    let path = dir.path().join("foreign.safetensors");
    safetensors::serialize_to_file([("weight", view)], None, &path).unwrap();
    let err = fails(&["eval", path.to_str().unwrap(), "--env", "env1"], dir.path());
    assert!(err.contains("not an lfrl model"), "{err}");
}

#[test]
fn model_with_26_inputs_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_model(dir.path(), "stage1-26.st", 26);
    let err = fails(&["eval", path.to_str().unwrap(), "--env", "env1"], dir.path());
    assert!(err.contains("26") && err.contains("28"), "{err}");
    let err =
        fails(&["train", "--env", "env1", "--steps", "10", "--init", path.to_str().unwrap(), "--quiet"], dir.path());
    assert!(err.contains("26") && err.contains("28"), "{err}");
}

#[test]
fn missing_model_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = fails(&["eval", "nope.st", "--env", "env1"], dir.path());
    assert!(err.contains("nope.st"), "{err}");
}

#[test]
fn malformed_arena_file_is_refused_with_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let good = ok(&["arenas", "--show", "env2"], dir.path());
    // Misspell the first field of the file's second line.
    let mut lines: Vec<String> = good.lines().map(str::to_string).collect();
    let (line_no, line) = lines.iter_mut().enumerate().find(|(_, l)| l.starts_with("description")).unwrap();
    *line = line.replacen("description", "descripton", 1);
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, lines.join("\n")).unwrap();
    let err = fails(&["rollout", "--env", path.to_str().unwrap(), "--actions", "2"], dir.path());
    assert!(err.contains(&format!("line {}", line_no + 1)), "error should name line {}: {err}", line_no + 1);
    assert!(err.contains("descripton"), "{err}");
    let err = fails(&["train", "--env", "no-such-arena", "--steps", "10", "--quiet"], dir.path());
    assert!(err.contains("env1"), "unknown arena lists the built-ins: {err}");
}

#[test]
fn rollout_prints_one_json_object_per_step() {
    let dir = tempfile::tempdir().unwrap();
    let text = ok(&["rollout", "--env", "env1", "--seed", "3", "--actions", "2,2,1,0,2"], dir.path());
    let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 6, "reset state plus 5 steps");
    assert_eq!(lines[0]["t"], 0);
    assert_eq!(lines[0]["pose"], serde_json::json!([0.0, 0.0, 0.0]));
    assert_eq!(lines[0]["goal"], serde_json::json!([0.6, 0.0]));
    assert_eq!(lines[0]["obs"].as_array().unwrap().len(), 28);
    assert_eq!(lines[5]["t"], 5);
    assert_eq!(lines[2]["action"], 2);
    // Straight ahead at 0.15 m/s for two 0.2 s steps.
    assert!((lines[2]["pose"][0].as_f64().unwrap() - 0.06).abs() < 1e-5, "{}", lines[2]);
    let err = fails(&["rollout", "--env", "env1", "--actions", "2,9"], dir.path());
    assert!(err.contains("9"), "{err}");
}

#[test]
fn bench_reports_json() {
    let dir = tempfile::tempdir().unwrap();
    let text = ok(&["bench", "--json", "--sim-steps", "2000", "--train-steps", "500"], dir.path());
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(v["sim"]["env2"].as_f64().unwrap() > 0.0, "{v}");
    assert!(v["train"]["env2"].as_f64().unwrap() > 0.0, "{v}");
}

fn write_model(dir: &Path, name: &str, n_inputs: usize) -> PathBuf {
    let sim = SimConfig::default();
    let mut obs = obs_spec(&sim);
    obs.n_inputs = n_inputs;
    obs.input_scale.truncate(n_inputs);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let params = MlpParams::new_random(&[n_inputs, 64, 64, 5], &mut rng);
    let meta = ModelMeta {
        format_version: 1,
        obs,
        actions: action_spec(),
        hidden: vec![64, 64],
        arena: "env1".into(),
        env_steps: 0,
        seed: 0,
        extra: Default::default(),
    };
    let path = dir.join(name);
    ModelFile { params, meta }.save(&path).unwrap();
    path
}
