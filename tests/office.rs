//! The office floor and the waypoint mode from the command line: the arena is listed and drawn,
//! a waypoint model records its mode, and models of the two modes never meet.

use crate::util::{fails, ok};

#[test]
fn the_office_is_built_in_and_drawn() {
    let dir = tempfile::tempdir().unwrap();
    let list = ok(&["arenas"], dir.path());
    assert!(list.lines().any(|line| line.starts_with("office")), "{list}");
    let picture = dir.path().join("office.png");
    ok(&["arenas", "--render", "office", "--out", picture.to_str().unwrap()], dir.path());
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&picture).unwrap()));
    let info = decoder.read_info().unwrap().info().clone();
    assert!(info.width >= 600 && info.height >= 600, "{}x{}", info.width, info.height);
}

#[test]
fn models_of_the_two_modes_never_mix() {
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let (waypoint, plain) = (path("waypoint.st"), path("plain.st"));
    let train = |out: &str, extra: &[&str]| {
        let mut args = vec!["train", "--env", "office", "--steps", "1500", "--eval-episodes", "2", "-q", "--out", out];
        args.extend_from_slice(extra);
        ok(&args, dir.path());
    };
    train(&waypoint, &["--waypoints", "--run-dir", &path("run-waypoint")]);
    train(&plain, &["--run-dir", &path("run-plain")]);

    // The mode is in the model's observation spec and in the run's config.
    let inspected = ok(&["inspect", &waypoint, "--json"], dir.path());
    assert!(inspected.contains("waypoint_heading,path_distance"), "{inspected}");
    let config = std::fs::read_to_string(dir.path().join("run-waypoint/config.toml")).unwrap();
    assert!(config.contains("waypoints = true"), "{config}");
    let config = std::fs::read_to_string(dir.path().join("run-plain/config.toml")).unwrap();
    assert!(!config.contains("waypoints"), "the default writes nothing new: {config}");

    // Evaluated, transferred or fused across modes: refused, naming the mode and the fix.
    let err = fails(&["eval", &waypoint, "--episodes", "2"], dir.path());
    assert!(err.contains("waypoint mode") && err.contains("pass --waypoints"), "{err}");
    let err = fails(&["eval", &plain, "--episodes", "2", "--waypoints"], dir.path());
    assert!(err.contains("without the waypoint mode") && err.contains("leave out --waypoints"), "{err}");
    let err = fails(&["train", "--env", "office", "--steps", "500", "--init", &waypoint, "-q"], dir.path());
    assert!(err.contains("waypoint mode"), "{err}");
    let err = fails(&["fuse", &waypoint, &plain, "--out", &path("fused.st")], dir.path());
    assert!(err.contains("waypoint") && err.contains("plain.st"), "{err}");
    assert!(!dir.path().join("fused.st").exists());

    // Within a mode everything goes on: evaluation, and a fusion of two waypoint models.
    let report = ok(&["eval", &waypoint, "--episodes", "2", "--waypoints", "--json"], dir.path());
    assert!(report.contains("\"success_rate\""), "{report}");
    let second = path("waypoint2.st");
    train(&second, &["--waypoints", "--seed", "2", "--run-dir", &path("run-waypoint2")]);
    ok(&["fuse", &waypoint, &second, "--out", &path("fused.st"), "--epochs", "2"], dir.path());
    let fused = ok(&["inspect", &path("fused.st"), "--json"], dir.path());
    assert!(fused.contains("waypoint_heading,path_distance"), "{fused}");
}

/// The learner's options behind `[dqn]` tables (prioritized replay, the goal-distance
/// curriculum): read from a config file, recorded in the run's config, the same model from the
/// same seed, and a value out of range refused by name.
#[test]
fn learner_options_come_from_the_config_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let options = "[dqn.prioritized]\nalpha = 0.6\n\n[dqn.goal_curriculum]\nsteps = 1000\nstart = 1.5\nend = 3.0\n";
    std::fs::write(d.join("options.toml"), options).unwrap();
    for run in ["a", "b"] {
        let out = format!("{run}.st");
        let run_dir = format!("run-{run}");
        let args = ["train", "--env", "office", "--steps", "1500", "--config", "options.toml", "--eval-episodes", "0"];
        ok(&[&args[..], &["-q", "--out", &out, "--run-dir", &run_dir]].concat(), d);
    }
    assert_eq!(std::fs::read(d.join("a.st")).unwrap(), std::fs::read(d.join("b.st")).unwrap(), "seeded");
    let config = std::fs::read_to_string(d.join("run-a/config.toml")).unwrap();
    assert!(config.contains("[dqn.prioritized]") && config.contains("alpha = 0.6"), "{config}");
    assert!(config.contains("[dqn.goal_curriculum]") && config.contains("steps = 1000"), "{config}");

    std::fs::write(d.join("bad.toml"), "[dqn.prioritized]\nalpha = 1.5\n").unwrap();
    let err = fails(&["train", "--env", "office", "--steps", "500", "--config", "bad.toml", "-q"], d);
    assert!(err.contains("prioritized.alpha") && err.contains("must be in [0, 1], got 1.5"), "{err}");
    std::fs::write(d.join("bad.toml"), "[dqn.goal_curriculum]\nsteps = 10\nstart = 2.0\nend = 1.0\n").unwrap();
    let err = fails(&["train", "--env", "office", "--steps", "500", "--config", "bad.toml", "-q"], d);
    assert!(err.contains("goal_curriculum.end") && err.contains("at least start = 2"), "{err}");
}

/// `[dqn] history = 2` from the command line: the model records the history, `eval` drives it,
/// two such models fuse (uniform samples of two observations, and their kept states), and a
/// model of another history is refused, naming the history, by `fuse`, by `train --init` and,
/// before step 0, by `train --upload` into a store of one-observation models.
#[test]
fn a_history_model_evaluates_and_fuses_and_never_mixes_with_another_history() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("h2.toml"), "[dqn]\nhistory = 2\n").unwrap();
    let train = |env: &str, out: &str, more: &[&str]| {
        let args = ["train", "--env", env, "--steps", "600", "--eval-episodes", "0", "-q", "--out", out];
        ok(&[&args[..], more].concat(), d)
    };
    train("env1", "a.st", &["--config", "h2.toml", "--keep-states", "200"]);
    train("env2", "b.st", &["--config", "h2.toml", "--keep-states", "200"]);
    train("env2", "one.st", &[]);
    let a = lfrl_rl::ModelFile::load(&d.join("a.st")).unwrap();
    assert_eq!((a.meta.obs.history, a.meta.obs.n_inputs, a.params.n_inputs()), (2, 56, 56));
    assert_eq!(a.n_states(), 200);
    assert!(ok(&["inspect", "a.st"], d).contains("a history of 2"), "inspect names the history");
    let eval = ok(&["eval", "a.st", "--env", "env1", "--episodes", "3"], d);
    assert!(eval.contains("success rate"), "{eval}");
    for sampling in ["uniform", "mixed"] {
        let out = format!("s-{sampling}.st");
        // The rollouts drive the student, which keeps its history as it goes.
        let fuse =
            ["fuse", "a.st", "b.st", "--out", &out, "--samples", "300", "--epochs", "2", "--rollout-steps", "300"];
        ok(&[&fuse[..], &["--sampling", sampling, "-q"]].concat(), d);
        let fused = lfrl_rl::ModelFile::load(&d.join(&out)).unwrap();
        assert_eq!((fused.meta.obs.history, fused.params.n_inputs()), (2, 56), "{sampling}");
    }
    let err = fails(&["fuse", "a.st", "one.st", "--out", "x.st", "--samples", "300"], d);
    assert!(err.contains("history of"), "{err}");
    let err = fails(&["train", "--env", "env2", "--steps", "300", "--init", "a.st", "-q", "--out", "y.st"], d);
    assert!(err.contains("a history of 2") && err.contains("[dqn] history"), "{err}");
    assert!(!d.join("x.st").exists() && !d.join("y.st").exists());
    // A store of one-observation models refuses a history run's upload before it trains.
    ok(&["cloud", "init", "--store", "S"], d);
    let upload = ["train", "--env", "env1", "--steps", "300", "--config", "h2.toml", "--upload", "S", "-q"];
    let err = fails(&[&upload[..], &["--out", "u.st"]].concat(), d);
    assert!(err.contains("--upload") && err.contains("would be refused") && err.contains("history"), "{err}");
    assert!(!d.join("u.st").exists(), "refused before step 0");
    std::fs::write(d.join("bad.toml"), "[dqn]\nhistory = 9\n").unwrap();
    let err = fails(&["train", "--env", "env1", "--steps", "300", "--config", "bad.toml", "-q"], d);
    assert!(err.contains("history") && err.contains("must be in 1..=8, got 9"), "{err}");
}

/// `[dqn.recurrent] units = 16` from the command line: the model keeps its GRU, `inspect`
/// names it, `eval` and `rollout` drive it (stepping its state), a run resumes from its
/// checkpoint, and what cannot take it says why: `fuse`, and `train --init` into a run
/// without the layer (or with another one), and a batch that the sequences do not divide.
#[test]
fn a_recurrent_model_trains_evaluates_and_is_refused_where_it_cannot_go() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("r16.toml"), "[dqn.recurrent]\nunits = 16\nsequence = 4\nburn_in = 2\n").unwrap();
    let train = |env: &str, out: &str, more: &[&str]| {
        let args = ["train", "--env", env, "--steps", "1500", "--eval-episodes", "0", "-q", "--out", out];
        ok(&[&args[..], more].concat(), d)
    };
    train("env1", "r.st", &["--config", "r16.toml"]);
    train("env2", "one.st", &[]);
    let r = lfrl_rl::ModelFile::load(&d.join("r.st")).unwrap();
    assert_eq!((r.recurrent.as_ref().map(|g| g.units()), r.params.n_inputs()), (Some(16), 44));
    assert!(ok(&["inspect", "r.st"], d).contains("a GRU of 16 units"), "inspect names the layer");
    assert!(ok(&["eval", "r.st", "--env", "env1", "--episodes", "3"], d).contains("success rate"));
    let rollout = ok(&["rollout", "--env", "env1", "--model", "r.st", "--steps", "20"], d);
    assert!(rollout.lines().count() > 5 && rollout.contains("\"q\""), "{rollout}");
    // From the layer into a run with the same layer, and a resumed run.
    train("env2", "r2.st", &["--config", "r16.toml", "--init", "r.st"]);
    let state_args = ["--config", "r16.toml", "--run-dir", "run", "--checkpoint-every", "700"];
    train("env1", "c.st", &state_args);
    let err = fails(&["fuse", "r.st", "one.st", "--out", "x.st", "--samples", "300"], d);
    assert!(err.contains("recurrent layer") && err.contains("fuse feed-forward models"), "{err}");
    let err = fails(&["train", "--env", "env2", "--steps", "300", "--init", "r.st", "-q", "--out", "y.st"], d);
    assert!(err.contains("a recurrent layer of 16 units") && err.contains("[dqn.recurrent]"), "{err}");
    assert!(!d.join("x.st").exists() && !d.join("y.st").exists());
    // The cloud fuses feed-forward models: refused at upload, and by `train --upload` before step 0.
    let err = fails(&["upload", "r.st", "--store", "store"], d);
    assert!(err.contains("a recurrent model (16 units"), "{err}");
    let err =
        fails(&["train", "--env", "env1", "--steps", "300", "--config", "r16.toml", "--upload", "store2", "-q"], d);
    assert!(err.contains("--upload: a recurrent run"), "{err}");
    assert!(!d.join("store2").exists(), "no store folder is made for a refused run");
    std::fs::write(d.join("bad.toml"), "[dqn]\nbatch_size = 30\n[dqn.recurrent]\nunits = 8\n").unwrap();
    let err = fails(&["train", "--env", "env1", "--steps", "300", "--config", "bad.toml", "-q"], d);
    assert!(err.contains("batch_size") && err.contains("multiple of recurrent.sequence = 8"), "{err}");
}
