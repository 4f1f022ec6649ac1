//! `lfrl lifelong`'s retention evaluation (retention.csv, cautious.csv, the stores' evals/) and
//! `lfrl cloud evolve --eval`, run as a user would.

use std::path::Path;

use crate::util::{fails, ok};

fn read_csv(path: &Path) -> (Vec<String>, Vec<csv::StringRecord>) {
    let mut reader = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header = reader.headers().unwrap().iter().map(str::to_string).collect();
    (header, reader.records().map(Result::unwrap).collect())
}

fn rate(row: &csv::StringRecord, index: usize) -> f64 {
    let value: f64 = row[index].parse().unwrap_or_else(|e| panic!("{row:?}: {e}"));
    assert!((0.0..=1.0).contains(&value), "a rate in [0, 1]: {row:?}");
    value
}

#[test]
fn lifelong_writes_retention_csv_with_the_documented_columns() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 1200 steps: both robots of env2 learn past 1G (below learning_starts they would upload 1G's
    // parameters twice, one private).
    let args =
        ["lifelong", "--envs", "env1,env2", "--seeds", "2", "--steps", "1200", "--samples", "200", "--robots", "2"];
    let out = ok(&[&args[..], &["--retention-episodes", "4", "-q", "--out", "ll"]].concat(), d);
    assert!(out.contains("## Retention") && out.contains("| model | env1 | env2 | test1 | test2 | test3 |"), "{out}");
    assert!(out.contains("\n| 2G | ") && out.contains("\n| private-env2-r1 | - | "), "{out}");
    assert!(out.contains("\n- 2G: collisions "), "{out}");
    assert!(out.contains("Retention evaluation: 28 evaluations (4 navigation + 4 score episodes each) in "), "{out}");
    assert!(std::fs::read_to_string(d.join("ll/lifelong.md")).unwrap().contains("## Retention"));

    let (header, rows) = read_csv(&d.join("ll/retention.csv"));
    assert_eq!(
        header,
        ["generation", "seed", "model", "arena", "success_rate", "collision_rate", "timeout_rate", "spl", "mean_score"]
    );
    // Per seed and generation: the generation in 2 + 3 arenas, then its 2 privates at home.
    let mut expected = Vec::new();
    for seed in ["1", "2"] {
        for (generation, home) in [("1", "env1"), ("2", "env2")] {
            for arena in ["env1", "env2", "test1", "test2", "test3"] {
                expected.push([generation.to_string(), seed.into(), format!("{generation}G"), arena.into()]);
            }
            for robot in 0..2 {
                expected.push([generation.into(), seed.into(), format!("private-{home}-r{robot}"), home.into()]);
            }
        }
    }
    let cells: Vec<[String; 4]> =
        rows.iter().map(|r| [r[0].to_string(), r[1].to_string(), r[2].to_string(), r[3].to_string()]).collect();
    assert_eq!(cells, expected);
    for row in &rows {
        let sum = rate(row, 4) + rate(row, 5) + rate(row, 6);
        assert!((sum - 1.0).abs() < 1e-9, "success + collision + timeout = 1: {row:?}");
        rate(row, 7);
        assert!(row[8].parse::<f64>().unwrap().is_finite(), "{row:?}");
    }

    let (header, cautious) = read_csv(&d.join("ll/cautious.csv"));
    assert_eq!(header[..4], ["generation", "seed", "arena", "input"]);
    assert_eq!(header[6..8], ["collision_rate", "input_collision_rate"]);
    // 1G against its 2 privates in env1; 2G against 1G in env1 and its 2 privates in env2.
    let inputs: Vec<String> =
        cautious.iter().filter(|r| &r[1] == "1").map(|r| format!("{} {} {}", &r[0], &r[2], &r[3])).collect();
    assert_eq!(
        inputs,
        [
            "1 env1 private-env1-r0",
            "1 env1 private-env1-r1",
            "2 env1 1G",
            "2 env2 private-env2-r0",
            "2 env2 private-env2-r1"
        ]
    );

    // Each generation's evaluation is in its store, and `cloud status` shows the same figures.
    let status: serde_json::Value =
        serde_json::from_str(&ok(&["cloud", "status", "--store", "ll/store/seed-2", "--json"], d)).unwrap();
    let evaluations = status["evaluations"].as_array().unwrap();
    assert_eq!(evaluations.len(), 2);
    let two = &evaluations[1];
    assert_eq!((two["generation"].as_u64(), two["key"].as_str()), (Some(2), Some("shared/000002.st")));
    let test3 = two["results"].as_array().unwrap().iter().find(|r| r["env"] == "test3").unwrap();
    let row = rows.iter().find(|r| &r[1] == "2" && &r[2] == "2G" && &r[3] == "test3").unwrap();
    assert_eq!(format!("{:.4}", test3["collision_rate"].as_f64().unwrap()), row[5]);
    assert_eq!(format!("{:.2}", test3["mean_score"].as_f64().unwrap()), row[8]);
    let text = ok(&["cloud", "status", "--store", "ll/store/seed-2"], d);
    assert!(text.contains("evaluations (greedy, without further training; evals/):"), "{text}");
    assert!(
        text.lines().any(|l| l.starts_with("  2G  test3 ") && l.contains(&format!(" {} ", &row[5][..5]))),
        "{text}"
    );

    // The same seeds give the same figures on one thread; 0 turns the evaluation off.
    ok(&[&args[..], &["--retention-episodes", "4", "-q", "--threads", "1", "--out", "one"]].concat(), d);
    assert_eq!(std::fs::read(d.join("one/retention.csv")).unwrap(), std::fs::read(d.join("ll/retention.csv")).unwrap());
    let out = ok(&[&args[..], &["--retention-episodes", "0", "-q", "--out", "off"]].concat(), d);
    assert!(
        !out.contains("Retention")
            && !d.join("off/retention.csv").exists()
            && !d.join("off/store/seed-1/evals").exists()
    );
    assert_eq!(
        std::fs::read(d.join("off/models/shared-2G-s2.st")).unwrap(),
        std::fs::read(d.join("ll/models/shared-2G-s2.st")).unwrap(),
        "the evaluation changes no model"
    );
}

/// A store `dir/store` with two private models trained briefly (with seeds of their own: below
/// learning_starts a model is its seed's initial network).
fn store_with_privates(d: &Path) -> String {
    for (name, env, seed) in [("a.st", "env1", "1"), ("b.st", "env2", "2")] {
        ok(&["train", "--env", env, "--steps", "300", "--seed", seed, "--out", name, "-q", "--eval-episodes", "0"], d);
    }
    ok(&["upload", "a.st", "b.st", "--store", "store"], d);
    "store".to_string()
}

#[test]
fn cloud_evolve_eval_stores_an_evaluation_that_status_shows() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let store = store_with_privates(d);

    // A bad --eval is refused before any work.
    let err = fails(&["cloud", "evolve", "--store", &store, "--samples", "500", "--eval", "env1,nowhere"], d);
    assert!(err.contains("--eval nowhere: unknown arena `nowhere`"), "{err}");
    let err = fails(&["cloud", "evolve", "--store", &store, "--eval", "env1", "--eval-episodes", "0"], d);
    assert!(err.contains("--eval-episodes must be at least 1, got 0"), "{err}");
    let err = fails(&["cloud", "run", "--store", &store, "--eval", "nowhere", "--generations", "1"], d);
    assert!(err.contains("--eval nowhere"), "{err}");
    let status: serde_json::Value =
        serde_json::from_str(&ok(&["cloud", "status", "--store", &store, "--json"], d)).unwrap();
    assert_eq!(status["latest"], serde_json::Value::Null, "nothing was fused: {status}");
    assert_eq!(status["evaluations"], serde_json::json!([]));

    let text = ok(
        &[
            "cloud",
            "evolve",
            "--store",
            &store,
            "--samples",
            "500",
            "--eval",
            "env1,test1",
            "--eval-episodes",
            "5",
            "-q",
        ],
        d,
    );
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].starts_with("published 1G (shared/000001.st)"), "{text}");
    assert!(lines[1].starts_with("evaluated 1G (evals/000001.json, 5 episodes from seed 0, "), "{text}");
    assert!(lines[1].contains("): env1 success ") && lines[1].contains("; test1 success "), "{text}");
    assert!(d.join("store/evals/000001.json").is_file());

    // The stored figures are `lfrl eval`'s for the published model.
    let status: serde_json::Value =
        serde_json::from_str(&ok(&["cloud", "status", "--store", &store, "--json"], d)).unwrap();
    let evaluation = &status["evaluations"][0];
    assert_eq!(evaluation["generation"], 1);
    assert_eq!(evaluation["sha256"], status["generations"][0]["sha256"]);
    let test1 = &evaluation["results"][1];
    let alone: serde_json::Value = serde_json::from_str(&ok(
        &["eval", "store/shared/000001.st", "--env", "test1", "--episodes", "5", "--seed", "0", "--json"],
        d,
    ))
    .unwrap();
    for field in ["env", "episodes", "success_rate", "collision_rate", "timeout_rate", "spl", "mean_score", "seed"] {
        assert_eq!(test1[field], alone[field], "{field}");
    }
    let text = ok(&["cloud", "status", "--store", &store], d);
    assert!(text.lines().any(|l| l.starts_with("  1G  test1 ") && l.contains("       5       0  ")), "{text}");

    // --json carries the evaluation; without --eval there is none.
    ok(&["train", "--env", "env3", "--steps", "300", "--seed", "3", "--out", "c.st", "-q", "--eval-episodes", "0"], d);
    ok(&["upload", "c.st", "--store", &store], d);
    let value: serde_json::Value = serde_json::from_str(&ok(
        &["cloud", "evolve", "--store", &store, "--samples", "500", "--eval", "env3", "--eval-episodes", "2", "--json"],
        d,
    ))
    .unwrap();
    assert_eq!(value["published"]["generation"], 2);
    assert_eq!(value["evaluation"]["key"], "shared/000002.st");
    assert_eq!(value["evaluation"]["results"][0]["env"], "env3");
    ok(&["train", "--env", "env4", "--steps", "300", "--seed", "4", "--out", "e.st", "-q", "--eval-episodes", "0"], d);
    ok(&["upload", "e.st", "--store", &store], d);
    let value: serde_json::Value =
        serde_json::from_str(&ok(&["cloud", "evolve", "--store", &store, "--samples", "500", "--json"], d)).unwrap();
    assert_eq!(value["published"]["generation"], 3);
    assert_eq!(value["evaluation"], serde_json::Value::Null);
    assert!(!d.join("store/evals/000003.json").exists());
}
