//! End-to-end tests of `lfrl plot`: train runs' learning curves side by side, experiment
//! folders drawn again, and the errors of bad folders, files and flags.

use std::path::Path;

use crate::pictures::decode_png;
use crate::util::{fails, lfrl, ok};

/// `lfrl train` of `envs` for 1,500 steps from `seed` into `dir`, without evaluation.
fn train(d: &Path, envs: &str, seed: &str, dir: &str) {
    ok(&["train", "--env", envs, "--steps", "1500", "--seed", seed, "--run-dir", dir, "--eval-episodes", "0", "-q"], d);
}

/// The text of every `<text>` element of an SVG file plotters wrote (`<text ..>\nTEXT\n</text>`).
fn svg_texts(path: &Path) -> Vec<String> {
    let svg = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(svg.starts_with("<svg "), "{}: {}", path.display(), &svg[..60.min(svg.len())]);
    assert!(svg.trim_end().ends_with("</svg>"), "{}", path.display());
    assert_eq!(
        svg.matches("<text").count(),
        svg.matches("</text>").count(),
        "{}: balanced text elements",
        path.display()
    );
    svg.split("<text")
        .skip(1)
        .map(|t| t.split('>').nth(1).unwrap_or("").replace("</text", "").trim().to_string())
        .collect()
}

/// The `width` and `height` of an SVG file's root element.
fn svg_size(path: &Path) -> (u32, u32) {
    let svg = std::fs::read_to_string(path).unwrap();
    let attribute = |name: &str| -> u32 {
        let start = svg.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
        svg[start..].split('"').next().unwrap().parse().unwrap()
    };
    (attribute("width"), attribute("height"))
}

#[test]
fn train_runs_are_drawn_side_by_side_as_png_and_svg() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    train(d, "env1,env2", "1", "r1");
    train(d, "env1,env2", "2", "r2");

    std::fs::create_dir(d.join("pics")).unwrap();
    let out = ok(&["plot", "r1", "r2", "--out", "pics/runs.png"], d);
    assert!(out.contains("wrote pics/runs.png") && out.contains("4 runs of 2 folders"), "{out}");
    // Two panels side by side (620 x 430 each) under a 100-pixel header.
    assert_eq!(decode_png(&d.join("pics/runs.png")), (1240, 530));

    ok(&["plot", "r1", "r2", "--out", "runs.svg", "--title", "Two seeds"], d);
    assert_eq!(svg_size(&d.join("runs.svg")), (1240, 530));
    let texts = svg_texts(&d.join("runs.svg"));
    for want in ["Two seeds", "r1", "r2", "env1 (2 runs)", "env2 (2 runs)", "environment steps", "score requirement"] {
        assert!(texts.iter().any(|t| t == want), "{want:?} not in {texts:?}");
    }
    assert!(texts.iter().any(|t| t.starts_with("requirement 3660")), "env1's requirement: {texts:?}");
    assert!(!texts.iter().any(|t| t.contains("standard deviation")), "one run a line has no band: {texts:?}");

    // The same label: one line, the mean of the two seeds with a band; a third arena adds a panel.
    train(d, "env3", "3", "r3");
    ok(&["plot", "r1", "r2", "r3", "--labels", "dqn,dqn,other", "--window", "5", "--out", "mean.svg"], d);
    assert_eq!(svg_size(&d.join("mean.svg")), (1860, 530), "three panels in a row");
    let texts = svg_texts(&d.join("mean.svg"));
    assert!(texts.iter().any(|t| t == "dqn") && texts.iter().any(|t| t == "other"), "{texts:?}");
    assert!(!texts.iter().any(|t| t == "r1"), "labels replace the folder names: {texts:?}");
    assert!(texts.iter().any(|t| t == "env3 (1 run)"), "{texts:?}");
    let note = texts.iter().find(|t| t.starts_with("lines:")).unwrap();
    assert!(note.contains("rolling mean of 5 episodes") && note.contains("± one standard deviation"), "{note}");

    ok(&["plot", "r1", "--x", "time", "--out", "time.png"], d);
    assert_eq!(decode_png(&d.join("time.png")), (1240, 530));
    ok(&["plot", "r1", "--x", "time", "--out", "time.svg"], d);
    assert!(svg_texts(&d.join("time.svg")).iter().any(|t| t == "wall time (s)"));
}

#[test]
fn bad_folders_files_and_flags_are_refused_with_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    train(d, "env1", "1", "r1");

    let err = fails(&["plot", "nowhere", "--out", "x.png"], d);
    assert!(err.contains("RUN_DIR nowhere: does not exist"), "{err}");
    std::fs::create_dir(d.join("empty")).unwrap();
    let err = fails(&["plot", "empty", "--out", "x.png"], d);
    assert!(err.contains("empty is not a train run folder: no episodes-*.csv"), "{err}");
    let err = fails(&["plot", "r1", "--out", "x.jpg"], d);
    assert!(err.contains("unknown picture format .jpg; use .png or .svg"), "{err}");
    let err = fails(&["plot", "r1", "r1/", "--out", "x.png"], d);
    assert!(err.contains("is given twice"), "{err}");
    let err = fails(&["plot", "r1", "--labels", "a,b", "--out", "x.png"], d);
    assert!(err.contains("--labels gives 2 labels for 1 folder"), "{err}");

    // A malformed episode log: the file and line.
    std::fs::create_dir(d.join("bad")).unwrap();
    let header = "arena,seed,episode,global_step,episodic_return,length,goals,terminated,truncated,epsilon,wall_s";
    let rows = "env1,1,0,50,-10.00,50,0,true,false,0.9000,0.010\nenv1,1,1,1x0,5.00,50,0,true,false,0.8000,0.020\n";
    std::fs::write(d.join("bad/episodes-env1.csv"), format!("{header}\n{rows}")).unwrap();
    let err = fails(&["plot", "bad", "--out", "x.png"], d);
    assert!(err.contains("bad/episodes-env1.csv, line 3: global_step: invalid digit"), "{err}");
    std::fs::write(d.join("bad/episodes-env1.csv"), "episode,steps\n1,2\n").unwrap();
    let err = fails(&["plot", "bad", "--out", "x.png"], d);
    assert!(err.contains("bad/episodes-env1.csv, line 1: no `global_step` column"), "{err}");
    assert!(!d.join("x.png").exists(), "nothing written for a refused input");

    // A run with no finished episode: nothing drawn for it, said so; alone, an error.
    std::fs::create_dir(d.join("none")).unwrap();
    std::fs::write(d.join("none/episodes-env1.csv"), format!("{header}\n")).unwrap();
    let err = fails(&["plot", "none", "--out", "x.png"], d);
    assert!(err.contains("no run has a finished episode"), "{err}");
    let out = lfrl(&["plot", "r1", "none", "--out", "x.png"], d);
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("warning: none/episodes-env1.csv has no finished episode: nothing is drawn for it"),
        "{stderr}"
    );
    assert_eq!(decode_png(&d.join("x.png")), (1240, 530));

    // An existing --out needs --force.
    let err = fails(&["plot", "r1", "--out", "x.png"], d);
    assert!(err.contains("--out x.png already exists; give a new file name, or --force to replace it"), "{err}");
    ok(&["plot", "r1", "--out", "x.png", "--force"], d);

    // Kinds are not mixed; an experiment's lines are its own.
    ok(&["lifelong", "--envs", "env1", "--seeds", "1", "--steps", "300", "--samples", "200", "-q", "--out", "ll"], d);
    let err = fails(&["plot", "r1", "ll", "--out", "y.png"], d);
    assert!(
        err.contains("r1 is a train run folder and ll is an `lfrl lifelong` folder: plot one kind at a time"),
        "{err}"
    );
    let err = fails(&["plot", "ll", "--labels", "a", "--out", "y.png"], d);
    assert!(err.contains("--labels names the lines of train runs"), "{err}");
    let err = fails(&["plot", "ll", "--x", "time", "--out", "y.png"], d);
    assert!(err.contains("--x time needs the episode logs' wall time"), "{err}");
}

#[test]
fn experiment_folders_are_drawn_again_as_svg() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let args = ["lifelong", "--envs", "env1,env2", "--seeds", "2", "--steps", "300", "--samples", "200", "-q"];
    ok(&[&args[..], &["--out", "ll"]].concat(), d);
    ok(&["plot", "ll", "--out", "fig6.svg"], d);
    assert_eq!(svg_size(&d.join("fig6.svg")), (1240, 530));
    let texts = svg_texts(&d.join("fig6.svg"));
    let title = "Lifelong learning (Fig. 6): episode return against environment steps, 2 seeds";
    for want in [title, "generic (each arena from scratch)", "LFRL (from the previous shared model)"] {
        assert!(texts.iter().any(|t| t == want), "{want:?} not in {texts:?}");
    }
    assert!(
        texts.iter().any(|t| t.starts_with("env1 (")) && texts.iter().any(|t| t.starts_with("env2 (")),
        "{texts:?}"
    );
    // The folder's manifest says what made it; plot reads it and the CSV rows, never Markdown.
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("ll/manifest.json")).unwrap()).unwrap();
    assert_eq!((manifest["format"].as_str(), manifest["kind"].as_str()), (Some("lfrl-experiment"), Some("lifelong")));
    assert_eq!(manifest["seeds"], serde_json::json!([1, 2]));
    assert_eq!(manifest["budgets"]["steps"], 300);
    assert_eq!(manifest["recipe"]["fusion"]["samples"], 200);
    assert!(manifest["partial"].is_null(), "{manifest}");
    let files: Vec<&str> = manifest["files"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
    for file in ["lifelong.csv", "curves.csv", "fusion.csv", "retention.csv", "curves.png", "models/"] {
        assert!(files.contains(&file), "{file} not in {files:?}");
    }
    std::fs::remove_file(d.join("ll/lifelong.md")).unwrap();
    // As PNG: the picture lifelong drew.
    ok(&["plot", "ll", "--out", "fig6.png"], d);
    assert_eq!(decode_png(&d.join("fig6.png")), decode_png(&d.join("ll/curves.png")));

    // Table 1's bars come from whole numbers of steps: the same bytes as the experiment's.
    let args = ["reproduce", "table1", "--envs", "env1", "--tests", "test1", "--seeds", "1", "--steps", "300"];
    ok(&[&args[..], &["--test-steps", "300", "--samples", "200", "-q", "--out", "t1"]].concat(), d);
    ok(&["plot", "t1", "--out", "table1.png"], d);
    assert_eq!(std::fs::read(d.join("table1.png")).unwrap(), std::fs::read(d.join("t1/table1.png")).unwrap());
    // A table1 folder's lifelong curves too.
    ok(&["plot", "t1", "--picture", "curves", "--out", "t1-curves.png"], d);
    assert_eq!(decode_png(&d.join("t1-curves.png")), decode_png(&d.join("t1/curves.png")));
    let err = fails(&["plot", "ll", "--picture", "table1", "--out", "no.png"], d);
    assert!(err.contains("--picture table1: ll is an `lfrl lifelong` folder, which has no table1.png"), "{err}");
    ok(&["plot", "t1", "--out", "table1.svg"], d);
    let texts = svg_texts(&d.join("table1.svg"));
    assert!(texts.iter().any(|t| t.starts_with("Table 1: environment steps to the requirement")), "{texts:?}");

    let args = ["reproduce", "transfer", "--env", "test1", "--envs", "env1", "--seeds", "2", "--steps", "300"];
    ok(&[&args[..], &["--test-steps", "300", "--samples", "200", "-q", "--out", "tr"]].concat(), d);
    ok(&["plot", "tr", "--out", "fig8.svg", "--title", "Fig. 8 again"], d);
    let texts = svg_texts(&d.join("fig8.svg"));
    for want in ["Fig. 8 again", "from scratch", "parameter transfer", "feature extractor", "requirement 2310"] {
        assert!(texts.iter().any(|t| t == want), "{want:?} not in {texts:?}");
    }
    let err = fails(&["plot", "ll", "tr", "--out", "both.png"], d);
    assert!(err.contains("plot one kind at a time"), "{err}");
    // A folder of an lfrl before manifests is refused by name.
    std::fs::remove_file(d.join("tr/manifest.json")).unwrap();
    let err = fails(&["plot", "tr", "--out", "old.png"], d);
    assert!(err.contains("tr has transfer.csv but no manifest.json"), "{err}");
}

#[test]
fn metric_columns_are_drawn_against_env_steps_and_an_unknown_one_names_the_columns() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    std::fs::write(d.join("c.toml"), "[dqn]\nmetrics_interval = 500\nlearning_starts = 500\n").unwrap();
    let args = ["train", "--env", "env1", "--steps", "2000", "--config", "c.toml", "--eval-episodes", "0", "-q"];
    ok(&[&args[..], &["--run-dir", "r1"]].concat(), d);
    ok(
        &[
            "train",
            "--env",
            "env1,env2",
            "--steps",
            "2000",
            "--config",
            "c.toml",
            "--eval-episodes",
            "0",
            "-q",
            "--run-dir",
            "r2",
        ],
        d,
    );

    let out = ok(&["plot", "r1", "--metric", "losses/td_loss", "--out", "td.png"], d);
    assert!(out.contains("wrote td.png") && out.contains("losses/td_loss of 1 run"), "{out}");
    assert_eq!(decode_png(&d.join("td.png")), (1240, 530), "one panel under the header");
    // Two columns of two folders (metrics.csv and metrics-<run>.csv): a row of arenas each.
    ok(&["plot", "r1", "r2", "--metric", "losses/td_loss", "--metric", "charts/epsilon", "--out", "m.svg"], d);
    assert_eq!(svg_size(&d.join("m.svg")), (1240, 960), "2 x 2 panels");
    let texts = svg_texts(&d.join("m.svg"));
    for want in ["Training metrics against environment steps", "losses/td_loss", "charts/epsilon", "env2 (1 run)"] {
        assert!(texts.iter().any(|t| t == want), "{want:?} not in {texts:?}");
    }

    let error = fails(&["plot", "r1", "--metric", "losses/nope", "--out", "x.png"], d);
    assert!(error.contains("--metric losses/nope: r1/metrics.csv has no such column"), "{error}");
    assert!(error.contains("its columns are: losses/td_loss, losses/q_values"), "{error}");
    assert!(!d.join("x.png").exists(), "nothing is written");
}
