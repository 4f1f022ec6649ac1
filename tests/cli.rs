//! End-to-end tests of the `lfrl` binary, run as a user would.

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::SeedableRng;

use crate::util::{fails, ok};

/// Every file and folder under `dir`, relative to it, sorted.
fn files_under(dir: &Path) -> Vec<String> {
    let mut found = Vec::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(folder) = pending.pop() {
        for entry in std::fs::read_dir(&folder).unwrap() {
            let path = entry.unwrap().path();
            found.push(path.strip_prefix(dir).unwrap().display().to_string());
            if path.is_dir() {
                pending.push(path);
            }
        }
    }
    found.sort();
    found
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
    // A copy named for nothing built in, its inherited requirement marked.
    assert!(toml.contains("name = \"env2-custom\"") && toml.contains("# Inherited from env2"), "{toml}");
    // A built-in prints its own file, comments and all; a file prints as parsed.
    assert!(toml.starts_with("# ROBOTIS TurtleBot3 DQN stage 2"), "{toml}");
    assert!(toml.contains("# 80% of the mean score"), "{toml}");
    std::fs::write(dir.path().join("mine.toml"), &toml).unwrap();
    let parsed = ok(&["arenas", "--show", "mine.toml"], dir.path());
    assert!(!parsed.contains('#') && parsed.contains("name = \"env2-custom\""), "{parsed}");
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
    // Regression: the OS error was printed twice.
    assert_eq!(err.trim_end(), "error: cannot read model file nope.st: No such file or directory (os error 2)");
    let err = fails(&["train", "--env", "env1", "--init", "nope.st", "--quiet"], dir.path());
    assert_eq!(err.trim_end(), "error: cannot read model file nope.st: No such file or directory (os error 2)");
}

#[test]
fn files_that_are_not_models_are_named_for_what_they_are() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("folder.st")).unwrap();
    std::fs::write(d.join("empty.st"), b"").unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let noise: Vec<u8> = (0..4096).map(|_| rand::Rng::random(&mut rng)).collect();
    std::fs::write(d.join("noise.st"), noise).unwrap();
    std::fs::write(d.join("summary.st"), b"{\"arena\": \"env1\", \"seed\": 1}\n").unwrap();
    let good = std::fs::read(write_model(d, "good.st", 28)).unwrap();
    std::fs::write(d.join("cut.st"), &good[..good.len() - 100]).unwrap();
    for (file, want) in [
        ("folder.st", "model file folder.st: is a directory, not a regular file"),
        ("empty.st", "model file empty.st: not a valid safetensors file: the file is empty"),
        ("noise.st", "model file noise.st: not a valid safetensors file: the header length says "),
        ("summary.st", "model file summary.st: not a valid safetensors file: it is text starting with "),
        ("cut.st", "model file cut.st: not a valid safetensors file: the tensor data does not match"),
    ] {
        for command in [&["eval", file, "--env", "env1"][..], &["inspect", file]] {
            let err = fails(command, d);
            assert!(err.starts_with(&format!("error: {want}")), "{command:?}: {err}");
        }
    }
}

#[test]
fn inspect_refuses_a_foreign_safetensors_file() {
    let dir = tempfile::tempdir().unwrap();
    let data = vec![0u8; 48];
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![4, 3], &data).unwrap();
    let path = dir.path().join("resnet.safetensors");
    let metadata = std::collections::HashMap::from([("format".to_string(), "pt".to_string())]);
    safetensors::serialize_to_file([("fc.weight", view)], Some(metadata), &path).unwrap();
    let err = fails(&["inspect", "resnet.safetensors"], dir.path());
    assert!(err.contains("not an lfrl model: format is \"pt\", expected \"lfrl-q-network\""), "{err}");
    assert!(err.contains("\"fc.weight\""), "the message lists what the file holds: {err}");
}

#[test]
fn bad_arena_files_give_one_line_naming_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The parsed form: one field per line.
    let parsed = |name: &str| {
        std::fs::write(d.join("source.toml"), ok(&["arenas", "--show", name], d)).unwrap();
        ok(&["arenas", "--show", "source.toml"], d)
    };
    let (env2, env4) = (parsed("env2"), parsed("env4"));
    let radius_line = env2.lines().position(|l| l == "radius = 0.15").unwrap() + 1;
    let cases = [
        ("wrong-type.toml", env2.replacen("radius = 0.15", "radius = \"big\"", 1)),
        ("unknown-field.toml", env2.replacen("step_limit", "colour = \"red\"\nstep_limit", 1)),
        ("negative.toml", env2.replacen("radius = 0.15", "radius = -0.15", 1)),
        (
            "no-goals.toml",
            env4.lines()
                .map(|l| if l.starts_with("points = ") { "points = []" } else { l })
                .collect::<Vec<_>>()
                .join("\n"),
        ),
    ];
    for (file, text) in &cases {
        std::fs::write(d.join(file), text).unwrap();
    }
    let want = [
        format!("error: arena file wrong-type.toml, line {radius_line}, column 10: field `radius`: invalid type: string \"big\""),
        "error: arena file unknown-field.toml, line 3, column 1: unknown field `colour`".to_string(),
        "error: arena file negative.toml: invalid arena `env2-custom`: field `obstacles[0].circle.radius`: must be positive, got -0.15"
            .to_string(),
        "error: arena file no-goals.toml: invalid arena `env4-custom`: field `goals.rule.list.points`: needs at least 2 points"
            .to_string(),
    ];
    for ((file, _), want) in cases.iter().zip(want) {
        let err = fails(&["rollout", "--env", file, "--actions", "2"], d);
        assert!(err.starts_with(&want), "{file}: {err}");
        let err = fails(&["train", "--env", file, "--steps", "10", "--quiet"], d);
        assert!(err.starts_with(&want), "{file}: {err}");
    }
    // A missing file and a folder are named as files, not as unknown arena names.
    let err = fails(&["train", "--env", "some.toml", "--steps", "10", "--quiet"], d);
    assert_eq!(err.trim_end(), "error: cannot read arena file some.toml: No such file or directory (os error 2)");
    std::fs::create_dir(d.join("arenas")).unwrap();
    let err = fails(&["eval", "x.st", "--env", "arenas"], d);
    assert!(err.starts_with("error: cannot read arena file arenas: "), "{err}");
    let err = fails(&["train", "--env", "env9", "--steps", "10", "--quiet"], d);
    assert!(err.starts_with("error: unknown arena `env9`: not a builtin arena (env1, env2"), "{err}");
    assert!(!d.join("runs").exists(), "nothing is written for a refused arena");
}

#[test]
fn bad_config_file_names_key_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("typo.toml"), "[dqn]\ngamma = 0.9\nlearnin_rate = 0.1\n").unwrap();
    std::fs::write(d.join("type.toml"), "[dqn]\ngamma = \"high\"\n").unwrap();
    std::fs::write(d.join("sim.toml"), "[sim]\nlaser_noise_std = -1.0\n").unwrap();
    let train = |config: &str| fails(&["train", "--env", "env1", "--config", config, "--steps", "10", "--quiet"], d);
    let err = train("typo.toml");
    assert!(err.starts_with("error: config file typo.toml, line 3, column 1: unknown field `learnin_rate`"), "{err}");
    let err = train("type.toml");
    assert!(err.starts_with("error: config file type.toml, line 2, column 9: field `gamma`: invalid type"), "{err}");
    let err = train("sim.toml");
    assert!(err.contains("field `laser_noise_std`: must be finite and >= 0, got -1"), "{err}");
    let err = train("missing.toml");
    assert!(err.starts_with("error: cannot read config file missing.toml: "), "{err}");
    assert!(!d.join("runs").exists(), "a refused config starts no run folder");
}

/// A binary built without the cargo feature `candle` names the feature, before any work.
#[cfg(not(feature = "candle"))]
#[test]
fn the_candle_backend_needs_its_cargo_feature() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("candle.toml"), "[dqn]\nbackend = \"candle\"\n").unwrap();
    let err = fails(&["train", "--env", "env1", "--config", "candle.toml", "--steps", "10", "--quiet"], d);
    assert!(
        err.contains("backend = \"candle\" needs the cargo feature `candle`, and this build was made without it"),
        "{err}"
    );
    assert!(!d.join("runs").exists(), "a refused backend starts no run folder");
    let err = fails(&["bench", "--candle", "--sim-steps", "1", "--train-steps", "1"], d);
    assert!(err.contains("--candle needs the cargo feature `candle`, and this lfrl was built without it"), "{err}");
}

#[test]
fn bad_flags_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let init = write_model(d, "init.st", 28);
    let err = fails(
        &["train", "--env", "env1", "--init", init.to_str().unwrap(), "--hidden", "32", "--steps", "10", "--quiet"],
        d,
    );
    assert!(err.contains("--init model has hidden layers [64, 64], training asks for [32]"), "{err}");
    let err = fails(&["train", "--env", "env1", "--init", "init.st", "--out", "./init.st", "--steps", "10"], d);
    assert!(err.contains("--out ./init.st is also an input (init.st); write to another file"), "{err}");
    let err = fails(&["train", "--env", "env1", "--laser-noise", "-1", "--steps", "10", "--quiet"], d);
    assert_eq!(err.trim_end(), "error: --laser-noise must be finite and >= 0, got -1");
    let err = fails(&["eval", "init.st", "--env", "env1", "--episodes", "0"], d);
    assert_eq!(err.trim_end(), "error: --episodes must be at least 1, got 0");
    let err = fails(&["rollout", "--env", "env1"], d);
    assert!(err.contains("rollout needs a policy: give --actions") && err.contains("--model"), "{err}");
    let err = fails(&["rollout", "--env", "env1", "--actions", "7"], d);
    assert!(err.contains("action 7 is out of range: actions are 0..4"), "{err}");
    // clap's usage errors too are one line with status 1 (no usage block).
    for hidden in ["0,3", "abc"] {
        let err = fails(&["train", "--env", "env1", "--hidden", hidden, "--quiet"], d);
        let want = format!("hidden sizes are positive integers separated by commas, got {hidden:?}");
        assert!(err.starts_with("error: invalid value ") && err.contains(&want), "{err}");
    }
    let err = fails(&["rollout", "--env", "env1", "--actions", "2", "--model", "init.st"], d);
    assert!(err.contains("'--actions <A,A,..>' cannot be used with '--model <MODEL.st>'"), "{err}");
    let err = fails(&["train", "--env", "env1", "--stpes", "10"], d);
    assert!(err.contains("unexpected argument '--stpes' found; tip: a similar argument exists: '--steps'"), "{err}");
    let err = fails(&["train", "--steps", "10"], d);
    assert!(err.contains("required arguments were not provided: --env"), "{err}");
    // A typo in --threads is refused before threads are spawned; 0 is refused too.
    let err = fails(&["train", "--env", "env1", "--threads", "100000", "--steps", "10"], d);
    assert!(err.contains("100000 threads is more than the most, 256"), "{err}");
    for command in [&["fuse", "init.st", "--out", "o.st"][..], &["lifelong", "--envs", "env1"][..]] {
        let err = fails(&[command, &["--threads", "0"]].concat(), d);
        assert!(err.contains("invalid value '0' for '--threads <N>': must be at least 1"), "{err}");
    }
    // A negative number reaches the flag's own check, not "unexpected argument '-1'".
    let err = fails(&["train", "--env", "env1", "--exploration-fraction", "-1", "--steps", "10"], d);
    assert_eq!(err.trim_end(), "error: --exploration-fraction must be in (0, 1], got -1");
    let err = fails(&["bench", "--repeats", "0"], d);
    assert!(err.contains("--repeats must be at least 1"), "{err}");
    let err = fails(&["bench", "--train-env", "nosuch", "--sim-steps", "1"], d);
    assert!(err.contains("nosuch"), "{err}");
    // Flags are refused with their own names, not the config fields they set.
    let err = fails(&["eval", "init.st", "--env", "env2", "--laser-noise", "-1"], d);
    assert_eq!(err.trim_end(), "error: --laser-noise must be finite and >= 0, got -1");
    let err = fails(&["rollout", "--env", "env2", "--actions", "2", "--laser-noise", "nan"], d);
    assert_eq!(err.trim_end(), "error: --laser-noise must be finite and >= 0, got NaN");
    let err = fails(&["train", "--env", "env2", "--step-limit", "0"], d);
    assert_eq!(err.trim_end(), "error: --step-limit must be at least 1, got 0");
    let err = fails(&["train", "--env", "env2", "--start-e", "2"], d);
    assert_eq!(err.trim_end(), "error: --start-e must be in [0, 1], got 2");
    let err = fails(&["train", "--env", "env2", "--hidden", "100000,100000"], d);
    assert!(err.starts_with("error: --hidden sizes [100000, 100000] make a network of 10,003,500,005"), "{err}");
    let err = fails(&["fuse", "init.st", "--out", "o.st", "--epochs", "0"], d);
    assert_eq!(err.trim_end(), "error: --epochs must be at least 1, got 0");
    // A value from a config file keeps the config's field name.
    std::fs::write(d.join("gamma.toml"), "[dqn]\ngamma = 2.0\n").unwrap();
    let err = fails(&["train", "--env", "env2", "--config", "gamma.toml"], d);
    assert_eq!(err.trim_end(), "error: invalid config: gamma must be in [0, 1], got 2");
    let err = fails(&["arenas", "--json", "--show", "env1"], d);
    assert!(err.contains("'--json' cannot be used with '--show <ARENA>'"), "{err}");
    // An optimizer setting in [dqn] says where it goes; a duplicated key is named.
    std::fs::write(d.join("opt.toml"), "[dqn]\nlearning_rate = 0.01\n").unwrap();
    let err = fails(&["train", "--env", "env2", "--config", "opt.toml"], d);
    assert!(err.contains("`learning_rate` is an optimizer setting: it goes in the [dqn.optimizer] table"), "{err}");
    std::fs::write(d.join("dup.toml"), "[dqn]\ngamma = 0.9\ngamma = 0.8\n").unwrap();
    let err = fails(&["train", "--env", "env2", "--config", "dup.toml"], d);
    assert!(err.contains("dup.toml, line 3, column 1: duplicate key `gamma`"), "{err}");
    // `--out x.st/` names a folder; when x.st is a file, that is the error.
    std::fs::write(d.join("taken.st"), "").unwrap();
    let err = fails(&["train", "--env", "env2", "--steps", "10", "--out", "taken.st/"], d);
    assert_eq!(err.trim_end(), "error: --out taken.st/ names a folder, but taken.st is a file");
    assert!(!d.join("runs").exists(), "refused flags start no run folder");
}

#[test]
fn unwritable_out_is_refused_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("plain-file"), b"x").unwrap();
    let train = |out: &str| fails(&["train", "--env", "env1", "--steps", "10", "--out", out, "--quiet"], d);
    let err = train("plain-file/deep/m.st");
    assert_eq!(err.trim_end(), "error: --out plain-file/deep/m.st: plain-file is a file, not a folder");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let read_only = d.join("read-only");
        std::fs::create_dir(&read_only).unwrap();
        std::fs::set_permissions(&read_only, std::fs::Permissions::from_mode(0o555)).unwrap();
        // root writes into read-only folders anyway; only check the refusal where it applies.
        if std::fs::write(read_only.join("root-check"), b"").is_ok() {
            std::fs::remove_file(read_only.join("root-check")).unwrap();
        } else {
            let err = train("read-only/m.st");
            assert!(err.contains("--out read-only/m.st: cannot write into folder read-only: "), "{err}");
        }
        std::fs::set_permissions(&read_only, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    assert!(!d.join("runs").exists(), "no run folder for a refused --out");
    // A file in a folder that does not exist is refused (no folder is made unasked); a folder
    // asked for with a trailing `/` is made.
    let err = train("a/b/c/m.st");
    assert!(err.contains("--out a/b/c/m.st: folder a/b/c does not exist; make it first"), "{err}");
    assert!(!d.join("a").exists());
    ok(&["train", "--env", "env1", "--steps", "10", "--out", "a/b/c/", "--eval-episodes", "0", "--quiet"], d);
    assert!(d.join("a/b/c/env1.st").is_file());
    assert!(!files_under(d).iter().any(|f| f.contains(".tmp") || f.contains("probe")), "{:?}", files_under(d));
}

#[test]
fn zero_steps_and_zero_eval_episodes_print_no_nan() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["train", "--env", "env1", "--out", "m.st", "--run-dir", "run", "--quiet"];
    // 0 steps is refused, as lifelong and reproduce refuse it, by flag or by config.
    let err = fails(&[&args[..], &["--steps", "0", "--eval-episodes", "2"]].concat(), d);
    assert!(err.contains("'--steps <N>': must be at least 1: 0 steps train nothing"), "{err}");
    std::fs::write(d.join("zero.toml"), "[dqn]\ntotal_timesteps = 0\n").unwrap();
    let err = fails(&[&args[..], &["--config", "zero.toml"]].concat(), d);
    assert!(err.contains("total_timesteps in --config must be at least 1"), "{err}");
    assert!(!d.join("m.st").exists() && !d.join("run").exists());
    // A run that ends before its first episode: no mean return, no NaN.
    let text = ok(&[&args[..], &["--steps", "5", "--eval-episodes", "2"]].concat(), d);
    assert!(!text.contains("NaN"), "{text}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("run/summary.json")).unwrap()).unwrap();
    assert_eq!(summary[0]["env_steps"], 5);
    assert_eq!(summary[0]["last20_return"], serde_json::Value::Null, "no episode, no mean return");
    assert_eq!(summary[0]["eval"]["episodes"], 2);
    let info: serde_json::Value = serde_json::from_str(&ok(&["inspect", "m.st", "--json"], d)).unwrap();
    assert_eq!(info["env_steps"], 5);
    // inspect --json: numbers as numbers, f32 values as the shortest decimal of the f32.
    assert_eq!(info["action_spec"]["linear_velocity"].as_f64(), Some(0.15), "{info}");
    assert_eq!(info["obs_spec"]["range_max"].as_f64(), Some(3.5));
    assert!(info["extra"]["gamma"].is_number(), "{info}");
    assert_eq!(info["extra"]["kind"], "private");
    let text = ok(&[&args[..], &["--steps", "5", "--eval-episodes", "0", "--force"]].concat(), d);
    assert!(!text.contains("NaN"), "{text}");
    let row = text.lines().find(|l| l.starts_with("env1")).unwrap();
    let columns: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(columns[6..10], ["-", "-", "-", "-"], "ret(20), success, spl and score are blank: {row}");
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
    crate::util::write_random_model(dir, name, n_inputs, 0)
}

/// `lfrl rollout .. | head -1`: a closed pipe ends the output quietly, without a panic.
#[test]
fn a_closed_stdout_pipe_is_not_a_panic() {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    let dir = tempfile::tempdir().unwrap();
    // Circling on the spot (action 0) until the 500-step limit: about 200 kB of JSON lines.
    let actions = vec!["0"; 500].join(",");
    let mut child = Command::new(crate::util::lfrl_bin())
        .args(["rollout", "--env", "env2", "--seed", "1", "--actions", &actions])
        .current_dir(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut first).unwrap(); // then the pipe closes
    let out = child.wait_with_output().unwrap();
    assert!(first.starts_with('{'), "{first}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// `--out dir/` takes `<arena>.st`; runs started in the same second get their own folders.
#[test]
fn out_folders_and_default_run_folders() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["train", "--env", "env1", "--steps", "10", "--eval-episodes", "0", "--quiet"];
    ok(&[&args[..], &["--out", "models/"]].concat(), d);
    assert!(d.join("models/env1.st").is_file(), "{:?}", files_under(d));
    ok(&[&args[..], &["--out", "models", "--force"]].concat(), d); // now an existing folder, its model replaced
    let runs: Vec<String> = (0..2)
        .map(|_| {
            let text = ok(&args, d);
            text.lines().find_map(|l| l.strip_prefix("run folder: ")).unwrap().to_string()
        })
        .collect();
    assert_ne!(runs[0], runs[1], "two runs, two folders");
    for run in &runs {
        assert!(d.join(run).join("env1.st").is_file() && d.join(run).join("summary.json").is_file(), "{run}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join(&runs[0]).join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary[0]["init"], serde_json::Value::Null);
    assert_eq!(summary[0]["seed"], 1);
}

/// A model trained with other [sim] settings evaluates with its run's config.toml.
#[test]
fn eval_and_rollout_take_the_runs_sim_settings() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("short.toml"), "[sim]\nlaser_range = 2.0\n").unwrap();
    let train = ["train", "--env", "env1", "--steps", "200", "--config", "short.toml", "--out", "m.st"];
    ok(&[&train[..], &["--run-dir", "run", "--eval-episodes", "0", "--quiet"]].concat(), d);
    let err = fails(&["eval", "m.st", "--env", "env1", "--episodes", "2"], d);
    assert!(err.contains("laser range") && err.contains("--config"), "{err}");
    let report: serde_json::Value = serde_json::from_str(&ok(
        &["eval", "m.st", "--env", "env1", "--episodes", "2", "--config", "run/config.toml", "--json"],
        d,
    ))
    .unwrap();
    assert_eq!(report["episodes"], 2);
    let text = ok(&["rollout", "--env", "env1", "--model", "m.st", "--steps", "3", "--config", "run/config.toml"], d);
    let first: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let obs = first["obs"].as_array().unwrap();
    assert!(obs[..24].iter().all(|r| r.as_f64().unwrap() <= 2.0 + 1e-6), "ranges clipped at 2 m: {obs:?}");
}

/// A FIFO made in `dir` (never a system file).
#[cfg(unix)]
fn mkfifo(dir: &Path, name: &str) -> PathBuf {
    let fifo = dir.join(name);
    assert!(Command::new("mkfifo").arg(&fifo).status().expect("run mkfifo").success());
    fifo
}

/// Regression: `fuse` and `train` renamed their output over whatever was at `--out` (a FIFO, a
/// device, a symlink). Now a non-regular file is refused before any work, and a symlink is
/// written through to its target.
#[cfg(unix)]
#[test]
fn out_replaces_whatever_is_at_the_path() {
    use std::os::unix::fs::FileTypeExt;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let fifo = mkfifo(d, "pipe.st");
    let train = ["train", "--env", "env1", "--steps", "10", "--eval-episodes", "0", "--quiet"];
    let err = fails(&[&train[..], &["--out", "pipe.st", "--run-dir", "r0"]].concat(), d);
    let want = "error: --out pipe.st is a FIFO (named pipe), not a regular file; lfrl only replaces regular files";
    assert_eq!(err.trim_end(), want);
    assert!(!d.join("r0").exists(), "refused before training: no run folder");
    ok(&[&train[..], &["--out", "m.st", "--run-dir", "r1"]].concat(), d);
    let err = fails(&["fuse", "m.st", "--out", "pipe.st", "--samples", "100"], d);
    assert_eq!(err.trim_end(), want);
    assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "the FIFO is still there");
    // A symlink is written through: the link stays, its target gets the model.
    std::os::unix::fs::symlink("real.st", d.join("link.st")).unwrap();
    ok(&["fuse", "m.st", "--out", "link.st", "--samples", "100", "-q"], d);
    assert!(std::fs::symlink_metadata(d.join("link.st")).unwrap().file_type().is_symlink());
    assert!(d.join("real.st").is_file());
    ok(&[&train[..], &["--out", "link.st", "--run-dir", "r2", "--force"]].concat(), d);
    assert!(std::fs::symlink_metadata(d.join("link.st")).unwrap().file_type().is_symlink());
    // A dangling symlink into a missing folder is refused: no folder is made where it points.
    std::os::unix::fs::symlink("missing/x.st", d.join("dangling.st")).unwrap();
    let err = fails(&["fuse", "m.st", "--out", "dangling.st", "--samples", "100"], d);
    assert!(err.contains("is a symlink to ./missing/x.st, whose folder does not exist"), "{err}");
    assert!(!d.join("missing").exists());
    // A symlink to a FIFO is refused, and so is a FIFO where a run folder's file goes.
    std::os::unix::fs::symlink("pipe.st", d.join("to-pipe.st")).unwrap();
    let err = fails(&["fuse", "m.st", "--out", "to-pipe.st", "--samples", "100"], d);
    assert!(err.contains("is a symlink to ./pipe.st, which is a FIFO (named pipe)"), "{err}");
    std::fs::create_dir(d.join("r3")).unwrap();
    mkfifo(&d.join("r3"), "episodes-env1.csv");
    let err = fails(&[&train[..], &["--out", "m3.st", "--run-dir", "r3", "--force"]].concat(), d);
    assert!(err.contains("r3/episodes-env1.csv is a FIFO (named pipe)"), "{err}");
}

/// Regression: reusing `--run-dir` (or an experiment's `--out`) overwrote some of the first
/// run's files and left the others, silently. A folder that is not empty needs `--force`.
#[test]
fn reusing_run_dir_silently_overwrites_or_mixes_runs() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let train = ["train", "--env", "env1", "--steps", "10", "--eval-episodes", "0", "--quiet", "--run-dir", "run"];
    ok(&train, d);
    let before = std::fs::read(d.join("run/env1.st")).unwrap();
    let err = fails(&[&train[..], &["--seed", "2"]].concat(), d);
    assert!(err.contains("--run-dir run is not empty") && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(d.join("run/env1.st")).unwrap(), before, "the first run's model is untouched");
    ok(&[&train[..], &["--seed", "2", "--force"]].concat(), d);
    assert_ne!(std::fs::read(d.join("run/env1.st")).unwrap(), before, "--force writes into it");
    std::fs::create_dir(d.join("old")).unwrap();
    std::fs::write(d.join("old/notes.txt"), b"keep").unwrap();
    for command in [&["lifelong", "--envs", "env1"][..], &["reproduce", "table1"], &["reproduce", "transfer"]] {
        let err = fails(&[command, &["--out", "old"]].concat(), d);
        assert!(err.contains("--out old is not empty") && err.contains("--force"), "{command:?}: {err}");
    }
    assert_eq!(files_under(&d.join("old")), ["notes.txt"]);
}

/// Regression: `lifelong`/`reproduce --seeds 18446744073709551615` panicked, `--seeds 10000000`
/// and `--robots 100000` were accepted and exhausted memory, and `seed + k` wrapped from 2^64 - 1
/// to 0 (lifelong, train's repeated arenas, eval's episode seeds). Each is refused before any
/// folder is made.
#[test]
fn huge_counts_and_overflowing_seeds_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let max = "18446744073709551615";
    let cases: [(&[&str], &str); 9] = [
        (&["lifelong", "--seeds", max], "--seeds 18446744073709551615 is more than the most, 1000"),
        (&["lifelong", "--seeds", "10000000"], "it would make 70,000,000 training runs (7 per seed)"),
        (&["lifelong", "--robots", "100000"], "--robots 100000 is more than the most, 64"),
        (
            &["lifelong", "--robots", "13", "--samples", "10000000"],
            "--samples 10000000 with 14 models would take 8.8 GB",
        ),
        (&["reproduce", "table1", "--seeds", max], "--seeds 18446744073709551615 is more than the most, 1000"),
        (&["reproduce", "transfer", "--seeds", "1001"], "it would make 3,003 training runs (3 per seed)"),
        (
            &["lifelong", "--seed", max, "--seeds", "2"],
            "--seed 18446744073709551615 is too large: 2 seeds from it pass",
        ),
        (&["train", "--env", "env1,env1", "--seed", max, "--steps", "10"], "repeat 1 of env1 trains with seed + 1"),
        (&["eval", "m.st", "--env", "env1", "--seed", max], "--seed 18446744073709551615 is too large: 100 episodes"),
    ];
    for (args, needle) in cases {
        let err = fails(args, d);
        assert!(err.contains(needle), "lfrl {args:?}: {needle:?} missing from {err}");
    }
    assert_eq!(files_under(d), Vec::<String>::new(), "a refused command left files");
}

/// Regression: a learning rate of 1e6 trained to Q-values of 1e21 with no warning.
#[test]
fn a_diverging_run_is_warned_about_once() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(
        d.join("lr.toml"),
        "[dqn]\nlearning_starts = 100\nmetrics_interval = 500\n[dqn.optimizer]\nlearning_rate = 1e6\n",
    )
    .unwrap();
    let args = ["train", "--env", "env1", "--steps", "3000", "--config", "lr.toml", "--quiet", "--eval-episodes", "0"];
    let out = crate::util::ok_output(&[&args[..], &["--run-dir", "r", "--out", "m.st"]].concat(), d);
    let stderr = String::from_utf8(out.stderr).unwrap();
    let warnings: Vec<&str> = stderr.lines().filter(|l| l.starts_with("warning: ")).collect();
    assert_eq!(warnings.len(), 1, "{stderr}");
    assert!(
        warnings[0].starts_with("warning: env1 (seed 1): the ") && warnings[0].contains("training diverges"),
        "{stderr}"
    );
    let out = crate::util::ok_output(
        &[
            "train",
            "--env",
            "env1",
            "--steps",
            "3000",
            "--quiet",
            "--eval-episodes",
            "0",
            "--run-dir",
            "s",
            "--out",
            "s.st",
        ],
        d,
    );
    assert!(!String::from_utf8(out.stderr).unwrap().contains("warning"), "a sane run is not warned about");
}

/// Regression: input files were read whole before any check: a 2 GB file whose header claimed
/// 2^60 bytes took 2.1 GB, `lfrl inspect /dev/zero` grew to 15.6 GB, and a FIFO blocked.
#[test]
fn input_files_that_are_not_small_regular_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut huge = std::fs::File::create(d.join("huge.st")).unwrap();
    std::io::Write::write_all(&mut huge, &(1u64 << 60).to_le_bytes()).unwrap();
    huge.set_len(2 << 30).unwrap(); // sparse
    let err = fails(&["inspect", "huge.st"], d);
    assert!(err.contains("model file huge.st: the file has 2147483648 bytes, more than the 625048584"), "{err}");
    let err = fails(&["inspect", "/dev/zero"], d);
    assert_eq!(err.trim_end(), "error: model file /dev/zero: is a character device, not a regular file");
    assert!(std::process::Command::new("mkfifo").arg(d.join("fifo")).status().unwrap().success());
    let err = fails(&["inspect", "fifo"], d);
    assert_eq!(err.trim_end(), "error: model file fifo: is a FIFO, not a regular file");

    let train = |config: &str| fails(&["train", "--env", "env1", "--config", config, "--steps", "10", "--quiet"], d);
    let err = train("/dev/zero");
    assert_eq!(err.trim_end(), "error: cannot read config file /dev/zero: is a character device, not a regular file");
    let err = train("fifo");
    assert_eq!(err.trim_end(), "error: cannot read config file fifo: is a FIFO, not a regular file");
    std::fs::File::create(d.join("big.toml")).unwrap().set_len(2 << 20).unwrap();
    let err = train("big.toml");
    let want =
        "error: cannot read config file big.toml: the file has more than the 1048576 bytes a config file may have";
    assert_eq!(err.trim_end(), want);
    let err = fails(&["train", "--env", "./fifo", "--steps", "10", "--quiet"], d);
    assert_eq!(err.trim_end(), "error: cannot read arena file ./fifo: is a FIFO, not a regular file");
    let err = fails(&["lifelong", "--steps", "100", "--fusion-config", "/dev/zero"], d);
    assert!(err.starts_with("error: cannot read --fusion-config /dev/zero: is a character device"), "{err}");
}

/// Regression: `[]` was accepted as a fusion config (serde reads a struct from an array too).
#[test]
fn a_fusion_config_that_is_not_an_object_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for (name, text) in [("empty.json", "[]"), ("null.json", "null"), ("list.json", " [5000]")] {
        std::fs::write(d.join(name), text).unwrap();
        let err = fails(&["lifelong", "--steps", "100", "--fusion-config", name], d);
        let want = format!(
            "error: --fusion-config {name} is not a fusion config: it must hold a JSON object such as {{\"kl_weight\": 3}}"
        );
        assert_eq!(err.trim_end(), want);
    }
}

/// Without a terminal (`lfrl train > o.txt 2> e.txt`), train and fuse print plain progress
/// lines on stderr; `--quiet` prints none.
#[test]
fn progress_without_a_terminal_is_plain_lines() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = crate::util::ok_output(
        &["train", "--env", "env1", "--steps", "3000", "--eval-episodes", "0", "--run-dir", "r"],
        d,
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.starts_with("env1: training 3,000 env steps (seed 1)\n"), "{stderr}");
    assert!(!stderr.contains('\r') && !stderr.contains('\x1b'), "no bar drawing: {stderr:?}");
    let out = crate::util::ok_output(&["fuse", "r/env1.st", "--out", "s.st", "--samples", "1000"], d);
    let stderr = String::from_utf8_lossy(&out.stderr);
    for stage in ["fuse: sampling", "fuse: scoring", "fuse: labelling", "fuse: distilling"] {
        assert!(stderr.contains(stage), "{stage} missing: {stderr}");
    }
    let out = crate::util::ok_output(
        &["train", "--env", "env1", "--steps", "300", "--eval-episodes", "0", "--run-dir", "q", "-q"],
        d,
    );
    assert!(out.stderr.is_empty(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// SIGINT (a real signal to a real process) stops `lfrl train` at the end of a step: it exits
/// 130 and leaves a loadable model marked where it stopped, complete episode and metrics logs and
/// the summary; nothing half-written.
#[cfg(unix)]
#[test]
fn sigint_during_train_keeps_the_model_the_log_and_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (child, pid) = crate::util::spawn(&["train", "--env", "env2", "--steps", "5000000", "--run-dir", "r", "-q"], d);
    // Wait for some finished episodes and two metrics rows, then interrupt.
    let csv = d.join("r/episodes-env2.csv");
    let metrics = d.join("r/metrics.csv");
    let lines = |path: &Path| std::fs::read_to_string(path).map_or(0, |t| t.lines().count());
    crate::util::wait_until(120, "no episodes or metrics logged", || lines(&csv) >= 5 && lines(&metrics) >= 3);
    crate::util::interrupt(&pid);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted: kept r/env2.st (stopped at step"), "{stderr}");
    let model = lfrl_rl::ModelFile::load(&d.join("r/env2.st")).expect("a loadable model");
    let stopped: u64 = model.meta.stopped_at_step.unwrap();
    assert_eq!(model.meta.env_steps, stopped);
    assert!(stopped > 0 && stopped < 5_000_000);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("r/summary.json")).unwrap()).unwrap();
    assert_eq!(summary[0]["stopped_at_step"].as_u64(), Some(stopped));
    assert_eq!(summary[0]["env_steps"].as_u64(), Some(stopped));
    assert!(summary[0]["eval"].is_null(), "a stopped run is not evaluated");
    let log = std::fs::read_to_string(&csv).unwrap();
    assert!(log.ends_with('\n'), "the last row is complete");
    let columns = log.lines().next().unwrap().split(',').count();
    assert!(log.lines().all(|l| l.split(',').count() == columns), "every row is whole");
    let last_step: u64 = log.lines().last().unwrap().split(',').nth(3).unwrap().parse().unwrap();
    assert!(last_step <= stopped);
    let log = std::fs::read_to_string(&metrics).unwrap();
    assert!(log.starts_with("global_step,losses/td_loss,") && log.ends_with('\n'), "{log}");
    assert!(log.lines().all(|l| l.split(',').count() == 10), "every row is whole: {log}");
    let steps: Vec<u64> = log.lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect();
    assert!(steps.len() >= 2 && steps.iter().enumerate().all(|(i, &s)| s == 5000 * (i as u64 + 1)), "{steps:?}");
    assert!(*steps.last().unwrap() <= stopped);
    let names: Vec<String> =
        std::fs::read_dir(d.join("r")).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(!names.iter().any(|n| n.contains(".tmp")), "{names:?}");
}

/// SIGINT during `lfrl fuse`'s distillation ends it after the current epoch: the best student so
/// far is saved (marked `stopped_at_epoch`), the message names it, the exit code is 130.
#[cfg(unix)]
#[test]
fn sigint_during_fuse_keeps_the_best_student_so_far() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    crate::util::ok(&["train", "--env", "env1", "--steps", "500", "--eval-episodes", "0", "-q", "--out", "a.st"], d);
    let fuse = ["fuse", "a.st", "--out", "s.st", "--samples", "5000", "--epochs", "1000000", "--patience", "0"];
    let (mut child, pid) = crate::util::spawn(&fuse, d);
    // Without a terminal fuse prints plain lines: wait for the distillation to start.
    let mut stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        assert!(stderr.read_line(&mut line).unwrap() > 0, "fuse ended early: {seen}");
        seen.push_str(&line);
        if line.starts_with("fuse: distilling") {
            break;
        }
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    crate::util::interrupt(&pid);
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{seen}{rest}");
    assert!(rest.contains("interrupted: kept s.st (distillation stopped after epoch"), "{rest}");
    let model = lfrl_rl::ModelFile::load(&d.join("s.st")).expect("a loadable shared model");
    assert_eq!(model.meta.provenance.generation(), Some(1));
    let epochs = model.meta.stopped_at_epoch.unwrap() as usize;
    assert!((1..1_000_000).contains(&epochs), "{epochs}");
}

/// `train`'s TD targets: the recipe's (3 with lfrl, 1 with paper), a `--config` file's
/// `n_step` over it, `--n-step` over both; each recorded in the run's config.toml.
#[test]
fn train_takes_its_n_step_from_the_recipe_unless_told() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("two.toml"), "[dqn]\nn_step = 2\n").unwrap();
    let n_step = |run: &str, extra: &[&str]| {
        let mut args = vec!["train", "--env", "env1", "--steps", "300", "--eval-episodes", "0", "-q", "--run-dir", run];
        args.extend_from_slice(extra);
        ok(&args, d);
        let config: toml::Table = std::fs::read_to_string(d.join(run).join("config.toml")).unwrap().parse().unwrap();
        config["dqn"]["n_step"].as_integer().unwrap()
    };
    assert_eq!(n_step("lfrl", &[]), 3);
    assert_eq!(n_step("paper", &["--recipe", "paper"]), 1);
    assert_eq!(n_step("file", &["--config", "two.toml"]), 2);
    assert_eq!(n_step("flag", &["--config", "two.toml", "--n-step", "5"]), 5);
    // A run's own config.toml repeats it, under either recipe.
    assert_eq!(n_step("again", &["--config", "paper/config.toml"]), 1);
    let err = fails(&["train", "--env", "env1", "--n-step", "0"], d);
    assert!(err.contains("--n-step"), "{err}");
}
