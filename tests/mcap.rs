//! `--mcap FILE` of `lfrl rollout` and `lfrl eval`: the files read back with the `mcap` crate's
//! reader, against what `lfrl rollout` prints for the same seed and actions.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::Value;

use crate::util::{fails, lfrl, ok, write_random_model};
use crate::viewer_schema;

/// One message as read back: topic, log time, publish time, JSON body.
struct Read {
    topic: String,
    log_time: u64,
    publish_time: u64,
    body: Value,
}

/// Every topic with its schema name: those of every file, then the two only training has
/// (`/train`, `/eval`); the live view offers them all.
pub const TOPICS: [(&str, &str); 11] = [
    ("/tf", "foxglove.FrameTransforms"),
    ("/scan", "foxglove.LaserScan"),
    ("/arena", "foxglove.SceneUpdate"),
    ("/arena/static", "foxglove.SceneUpdate"),
    ("/robot/path", "foxglove.PosesInFrame"),
    ("/log", "foxglove.Log"),
    ("/q", "lfrl.Q"),
    ("/reward", "lfrl.Reward"),
    ("/episode", "lfrl.Episode"),
    ("/train", "lfrl.Train"),
    ("/eval", "lfrl.Eval"),
];

/// Every message of the file, in file order, checking each channel's schema and encodings.
fn read_messages(bytes: &[u8]) -> Vec<Read> {
    let want: BTreeMap<&str, &str> = TOPICS[..9].iter().copied().collect();
    let mut messages = Vec::new();
    for message in ::mcap::MessageStream::new(bytes).expect("an MCAP file") {
        let message = message.expect("a readable message");
        let channel = &message.channel;
        let schema = channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(want.get(channel.topic.as_str()), Some(&schema.name.as_str()), "schema of {}", channel.topic);
        assert_eq!(schema.encoding, "jsonschema", "{}", channel.topic);
        assert_eq!(channel.message_encoding, "json", "{}", channel.topic);
        serde_json::from_slice::<Value>(&schema.data).expect("the schema is JSON");
        messages.push(Read {
            topic: channel.topic.clone(),
            log_time: message.log_time,
            publish_time: message.publish_time,
            body: serde_json::from_slice(&message.data).expect("a JSON message"),
        });
    }
    messages
}

fn count(messages: &[Read], topic: &str) -> usize {
    messages.iter().filter(|m| m.topic == topic).count()
}

fn bodies<'a>(messages: &'a [Read], topic: &'a str) -> impl Iterator<Item = &'a Value> + 'a {
    messages.iter().filter(move |m| m.topic == topic).map(|m| &m.body)
}

/// Log times never go back; publish time and any in-message timestamp equal the log time.
fn check_times(messages: &[Read]) {
    let mut last = 0;
    for m in messages {
        assert!(m.log_time >= last, "{} at {} after {last}", m.topic, m.log_time);
        last = m.log_time;
        assert_eq!(m.publish_time, m.log_time, "{}", m.topic);
        let stamp = match m.topic.as_str() {
            "/tf" => Some(&m.body["transforms"][0]["timestamp"]),
            "/scan" | "/robot/path" | "/log" => Some(&m.body["timestamp"]),
            "/arena" | "/arena/static" => Some(&m.body["entities"][0]["timestamp"]),
            _ => None,
        };
        if let Some(stamp) = stamp {
            let ns = stamp["sec"].as_u64().unwrap() * 1_000_000_000 + stamp["nsec"].as_u64().unwrap();
            assert_eq!(ns, m.log_time, "{} timestamp", m.topic);
        }
    }
}

/// The ids of a `SceneUpdate`'s entities.
fn entity_ids(scene: &Value) -> Vec<&str> {
    scene["entities"].as_array().unwrap().iter().map(|e| e["id"].as_str().unwrap()).collect()
}

fn f32s(value: &Value) -> Vec<f32> {
    value.as_array().expect("an array").iter().map(|v| v.as_f64().expect("a number") as f32).collect()
}

#[test]
fn rollout_mcap_holds_what_rollout_prints() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Turn, go straight, turn back: 60 steps of env2 (static obstacles), seed 3.
    let actions: Vec<String> = (0..60).map(|i| ["2", "1", "2", "3", "0"][i % 5].to_string()).collect();
    let actions = actions.join(",");
    let args = ["rollout", "--env", "env2", "--seed", "3", "--actions", &actions, "--mcap", "run.mcap"];
    let printed = ok(&args, d);
    let lines: Vec<Value> = printed.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let steps = lines.len() - 1;
    assert!(steps >= 1, "{printed}");
    let bytes = std::fs::read(d.join("run.mcap")).unwrap();
    let messages = read_messages(&bytes);

    // One state (tf, scan, path) at the reset and after every step; one /q, /reward per step.
    assert_eq!(count(&messages, "/tf"), steps + 1);
    assert_eq!(count(&messages, "/scan"), steps + 1);
    assert_eq!(count(&messages, "/robot/path"), steps + 1);
    assert_eq!(count(&messages, "/q"), steps);
    assert_eq!(count(&messages, "/reward"), steps);
    // With every state: the walls and static obstacles, and the goal, moving obstacles and robot.
    assert_eq!(count(&messages, "/arena"), steps + 1);
    assert_eq!(count(&messages, "/arena/static"), steps + 1);
    assert_eq!(count(&messages, "/episode"), 1);
    check_times(&messages);
    let first = messages.first().unwrap().log_time;
    let last = messages.last().unwrap().log_time;
    assert_eq!(last - first, steps as u64 * 200_000_000, "0.2 s a step");

    for (line, scan) in lines.iter().zip(bodies(&messages, "/scan")) {
        assert_eq!(f32s(&scan["ranges"]), f32s(&line["obs"])[..24], "t = {}", line["t"]);
        assert_eq!(scan["frame_id"], "base_scan");
    }
    for (line, tf) in lines.iter().zip(bodies(&messages, "/tf")) {
        let pose = f32s(&line["pose"]);
        let robot = &tf["transforms"][0];
        assert_eq!(
            (robot["parent_frame_id"].as_str(), robot["child_frame_id"].as_str()),
            (Some("world"), Some("base_link"))
        );
        assert_eq!(robot["translation"]["x"].as_f64().unwrap() as f32, pose[0]);
        assert_eq!(robot["translation"]["y"].as_f64().unwrap() as f32, pose[1]);
        let yaw = 2.0 * robot["rotation"]["z"].as_f64().unwrap().atan2(robot["rotation"]["w"].as_f64().unwrap());
        let turn = (yaw - f64::from(pose[2])).rem_euclid(std::f64::consts::TAU);
        assert!(turn.min(std::f64::consts::TAU - turn) < 1e-5, "yaw {yaw} vs {}", pose[2]);
        assert_eq!(tf["transforms"][1]["child_frame_id"], "base_scan");
    }
    for (line, reward) in lines[1..].iter().zip(bodies(&messages, "/reward")) {
        assert_eq!(reward["reward"].as_f64().unwrap() as f32, line["reward"].as_f64().unwrap() as f32);
    }
    for (line, q) in lines[1..].iter().zip(bodies(&messages, "/q")) {
        assert_eq!(q["action"], line["action"]);
    }
    // The walls and obstacles with stable ids in every static update, the robot and the goal in
    // every other.
    for scene in bodies(&messages, "/arena/static") {
        let ids = entity_ids(scene);
        assert!(ids.contains(&"wall/3") && ids.contains(&"obstacle/0") && !ids.contains(&"robot"), "{ids:?}");
    }
    for scene in bodies(&messages, "/arena") {
        let ids = entity_ids(scene);
        assert!(ids.contains(&"robot") && ids.contains(&"goal") && !ids.contains(&"wall/0"), "{ids:?}");
    }
    // A rollout has no training run: no env_steps.
    assert!(bodies(&messages, "/q").all(|q| q.get("env_steps").is_none()));
    let path = bodies(&messages, "/robot/path").last().unwrap();
    assert_eq!(path["poses"].as_array().unwrap().len(), steps + 1);
    let episode = bodies(&messages, "/episode").next().unwrap();
    assert_eq!(episode["length"].as_u64(), Some(steps as u64));

    // Metadata and the arena as an attachment.
    let summary = ::mcap::Summary::read(&bytes).unwrap().expect("a summary section");
    assert_eq!(summary.chunk_indexes.iter().filter(|c| c.compression == "zstd").count(), summary.chunk_indexes.len());
    let metadata = ::mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(metadata.name, "lfrl");
    assert_eq!(metadata.metadata["arena"], "env2");
    assert_eq!(metadata.metadata["seed"], "3");
    assert_eq!(metadata.metadata["model_kind"], "none");
    let attachment = ::mcap::read::attachment(&bytes, &summary.attachment_indexes[0]).unwrap();
    assert_eq!(attachment.name, "env2.toml");
    let toml = std::str::from_utf8(&attachment.data).unwrap();
    assert!(toml.contains("name = \"env2\""), "{toml}");

    // An existing file is refused; --force replaces it, with the same bytes for the same seed.
    let err = fails(&args, d);
    assert!(err.contains("--mcap run.mcap already exists") && err.contains("--force"), "{err}");
    let forced = [&args[..], &["--force"]].concat();
    assert_eq!(ok(&forced, d), printed);
    assert_eq!(std::fs::read(d.join("run.mcap")).unwrap(), bytes, "same seed and actions, same file");
}

#[test]
fn mcap_into_a_place_that_cannot_be_written_is_refused_before_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("file"), "x").unwrap();
    let err = fails(&["rollout", "--env", "env1", "--actions", "2", "--mcap", "file/run.mcap"], d);
    assert!(err.contains("--mcap file/run.mcap: file is a file, not a folder"), "{err}");
    std::fs::create_dir(d.join("folder")).unwrap();
    let err = fails(&["rollout", "--env", "env1", "--actions", "2", "--mcap", "folder"], d);
    assert!(err.contains("--mcap folder is a folder; give a file name"), "{err}");
    write_random_model(d, "m.st", 28, 1);
    let err = fails(&["eval", "m.st", "--env", "env1", "--episodes", "1", "--mcap", "file/e.mcap"], d);
    assert!(err.contains("--mcap file/e.mcap: file is a file, not a folder"), "{err}");
    // Refused before any output: nothing printed, no file.
    let out = lfrl(&["rollout", "--env", "env1", "--actions", "2", "--mcap", "file/run.mcap"], d);
    assert!(out.stdout.is_empty());
    assert!(!d.join("folder/run.mcap").exists());
}

#[test]
fn eval_mcap_records_every_episode() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_random_model(d, "m.st", 28, 1);
    let report: Value = serde_json::from_str(&ok(
        &["eval", "m.st", "--env", "env1", "--episodes", "2", "--step-limit", "40", "--json", "--mcap", "e.mcap"],
        d,
    ))
    .unwrap();
    assert_eq!(report["episodes"], 2);
    let bytes = std::fs::read(d.join("e.mcap")).unwrap();
    let messages = read_messages(&bytes);
    check_times(&messages);
    // Two navigation episodes, then two training-style score episodes.
    let episodes: Vec<&Value> = bodies(&messages, "/episode").collect();
    assert_eq!(episodes.len(), 4);
    let steps: u64 = episodes.iter().map(|e| e["length"].as_u64().unwrap()).sum();
    assert_eq!(count(&messages, "/q") as u64, steps);
    assert_eq!(count(&messages, "/scan") as u64, steps + 4);
    assert_eq!(bodies(&messages, "/log").filter(|l| l["message"].as_str().unwrap().contains("begins")).count(), 4);
    for q in bodies(&messages, "/q") {
        let values: Vec<f64> = (0..5).map(|i| q[format!("q{i}")].as_f64().expect("a Q-value")).collect();
        let best = (0..5).fold(0, |best, a| if values[a] > values[best] { a } else { best });
        assert_eq!(q["action"].as_u64(), Some(best as u64), "greedy: {q}");
        assert_eq!(q["greedy"], 1);
    }
    let summary = ::mcap::Summary::read(&bytes).unwrap().unwrap();
    let metadata = ::mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(metadata.metadata["command"], "eval");
    assert_eq!(metadata.metadata["model_kind"], "unrecorded");
}

#[test]
fn train_mcap_records_sampled_episodes_and_every_episode_s_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args =
        small_training(d, "metrics_interval = 1000", ["--env", "env1", "--steps", "3000", "--eval-episodes", "0"]);
    ok(&[&args[..], &["--run-dir", "run", "--mcap", "--mcap-every", "3"]].concat(), d);
    let bytes = std::fs::read(d.join("run/run.mcap")).unwrap();
    let messages = read_messages_with_train(&bytes);
    check_times(&messages);
    let csv = std::fs::read_to_string(d.join("run/episodes-env1.csv")).unwrap();
    let lengths: Vec<u64> = csv.lines().skip(1).map(|l| l.split(',').nth(5).unwrap().parse().unwrap()).collect();
    // Every episode's numbers, as the CSV has them.
    let episodes: Vec<&Value> = bodies(&messages, "/episode").collect();
    assert_eq!(episodes.len(), lengths.len());
    for (i, (episode, length)) in episodes.iter().zip(&lengths).enumerate() {
        assert_eq!(episode["episode"].as_u64(), Some(i as u64));
        assert_eq!(episode["length"].as_u64(), Some(*length));
    }
    // Episodes 0, 3, 6, .. step by step (the last one may be cut by the budget).
    let recorded: u64 = lengths.iter().step_by(3).sum();
    let cut = 3000 - lengths.iter().sum::<u64>();
    // The episode the budget cut is recorded if its number is a multiple of 3 (its reset, at least).
    let last_recorded = lengths.len().is_multiple_of(3);
    let want = recorded + if last_recorded { cut } else { 0 };
    assert_eq!(count(&messages, "/q") as u64, want);
    assert_eq!(count(&messages, "/tf") as u64, want + lengths.len().div_ceil(3) as u64 + u64::from(last_recorded));
    let train: Vec<u64> = bodies(&messages, "/train").map(|t| t["env_steps"].as_u64().unwrap()).collect();
    assert_eq!(train, [1000, 2000, 3000]);
    // The recorded episodes play back to back, 0.2 s a step and a step between episodes; the
    // unrecorded ones take no time.
    let n_recorded = lengths.len().div_ceil(3) as u64 + u64::from(last_recorded);
    let last = messages.last().unwrap().log_time;
    assert_eq!(last - messages[0].log_time, (want + n_recorded - 1) * 200_000_000);
    let states: Vec<u64> = messages.iter().filter(|m| m.topic == "/tf").map(|m| m.log_time).collect();
    assert!(states.windows(2).all(|w| w[1] - w[0] == 200_000_000), "no gap between recorded states");
    // Each recorded step says which step of training it is: episode k's steps follow the
    // steps of the episodes before it.
    let mut steps_of_recorded = Vec::new();
    let mut done = 0;
    for (k, length) in lengths.iter().chain([&cut]).enumerate() {
        if k.is_multiple_of(3) {
            steps_of_recorded.extend(done + 1..=done + length);
        }
        done += length;
    }
    let q_steps: Vec<u64> = bodies(&messages, "/q").map(|q| q["env_steps"].as_u64().unwrap()).collect();
    assert_eq!(q_steps, steps_of_recorded);
    let reward_steps: Vec<u64> = bodies(&messages, "/reward").map(|r| r["env_steps"].as_u64().unwrap()).collect();
    assert_eq!(reward_steps, steps_of_recorded);
    // The path with every state.
    assert_eq!(count(&messages, "/robot/path"), count(&messages, "/tf"));
    // Recording changes nothing in the model.
    ok(&[&args[..], &["--run-dir", "plain"]].concat(), d);
    assert_eq!(std::fs::read(d.join("run/env1.st")).unwrap(), std::fs::read(d.join("plain/env1.st")).unwrap());
    // An existing file is refused before training.
    let err = fails(
        &["train", "--env", "env1", "--steps", "100", "--quiet", "--run-dir", "other", "--mcap", "run/run.mcap"],
        d,
    );
    assert!(err.contains("--mcap run/run.mcap already exists"), "{err}");
    assert!(!d.join("other/env1.st").exists());
}

#[test]
fn train_mcap_ends_with_the_final_evaluation_and_the_summary_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["train", "--env", "env1", "--steps", "1500", "--eval-episodes", "3", "--quiet", "--json"];
    let out = ok(&[&args[..], &["--run-dir", "run", "--mcap", "--mcap-every", "1000"]].concat(), d);
    let summary: Value = serde_json::from_str(&out).unwrap();
    let bytes = std::fs::read(d.join("run/run.mcap")).unwrap();
    assert_eq!(summary[0]["mcap"]["path"], "run/run.mcap");
    assert_eq!(summary[0]["mcap"]["bytes"].as_u64(), Some(bytes.len() as u64));
    let messages = read_messages_with_train(&bytes);
    check_times(&messages);
    let csv = std::fs::read_to_string(d.join("run/episodes-env1.csv")).unwrap();
    let training_episodes = csv.lines().count() - 1;
    // The evaluation's three navigation episodes, step by step, after training's.
    let logs: Vec<&str> = bodies(&messages, "/log").map(|l| l["message"].as_str().unwrap()).collect();
    let evaluation: Vec<&&str> = logs.iter().filter(|m| m.starts_with("evaluation episode")).collect();
    assert_eq!(
        evaluation,
        [
            &"evaluation episode 1 begins (seed 0)",
            &"evaluation episode 2 begins (seed 1)",
            &"evaluation episode 3 begins (seed 2)"
        ]
    );
    let episodes: Vec<&Value> = bodies(&messages, "/episode").collect();
    assert_eq!(episodes.len(), training_episodes + 3);
    // /eval: the summary's figures, once, last.
    let eval: Vec<&Value> = bodies(&messages, "/eval").collect();
    assert_eq!(eval.len(), 1);
    for field in ["success_rate", "collision_rate", "timeout_rate", "spl", "mean_score"] {
        assert_eq!(eval[0][field].as_f64(), summary[0]["eval"][field].as_f64(), "{field}");
    }
    assert_eq!(eval[0]["episodes"], 3);
    assert_eq!(eval[0]["env_steps"], 1500);
    assert_eq!(messages.last().unwrap().topic, "/eval");
    // The evaluation's outcomes on /episode add up to its rates.
    let goals = episodes[training_episodes..].iter().filter(|e| e["outcome"] == "goal").count();
    assert_eq!(goals as f64 / 3.0, summary[0]["eval"]["success_rate"].as_f64().unwrap());
}

/// `examples/foxglove-layout.json` is a layout of panels on topics a training file has.
#[test]
fn the_foxglove_layout_shows_topics_training_files_have() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let dqn = "metrics_interval = 100\nlearning_starts = 100";
    let args = small_training(d, dqn, ["--env", "env1", "--steps", "300", "--eval-episodes", "1"]);
    ok(&[&args[..], &["--run-dir", "run", "--mcap"]].concat(), d);
    let bytes = std::fs::read(d.join("run/run.mcap")).unwrap();
    let topics: std::collections::BTreeSet<String> =
        read_messages_with_train(&bytes).into_iter().map(|m| m.topic).collect();
    let layout_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/foxglove-layout.json");
    let layout: Value = serde_json::from_str(&std::fs::read_to_string(layout_path).unwrap()).unwrap();
    let panels = layout["configById"].as_object().unwrap();
    let mut used = Vec::new();
    for (id, config) in panels {
        for path in config["paths"].as_array().into_iter().chain([&vec![config["xAxisPath"].clone()]]).flatten() {
            if path.is_null() {
                continue;
            }
            let value = path["value"].as_str().unwrap();
            let (topic, field) = value.split_once('.').unwrap();
            used.push(topic.to_string());
            // The field is one the topic's messages have (a field may be absent from some, as
            // the Q-values of a random action).
            let on_topic: Vec<Read> =
                read_messages_with_train(&bytes).into_iter().filter(|m| m.topic == topic).collect();
            assert!(!on_topic.is_empty(), "{id}: no message on {topic}");
            assert!(on_topic.iter().any(|m| m.body.get(field).is_some()), "{id}: {value}: no message has {field}");
        }
        if let Some(shown) = config["topics"].as_object() {
            used.extend(shown.keys().cloned());
        }
        if let Some(topic) = config["topicToRender"].as_str() {
            used.push(topic.to_string());
        }
    }
    for topic in &used {
        assert!(topics.contains(topic), "the layout shows {topic}, which a training file does not have");
    }
    // A top-down view of the world that stays put (following base_link turns the view with the
    // robot's first heading), showing the static scene's topic.
    let scene = &panels["3D!lfrlscene"];
    assert_eq!((scene["followTf"].as_str(), scene["followMode"].as_str()), (Some("world"), Some("follow-none")));
    assert_eq!(
        (scene["cameraState"]["phi"].as_f64(), scene["cameraState"]["perspective"].as_bool()),
        (Some(0.0), Some(false))
    );
    assert_eq!(scene["topics"]["/arena/static"]["visible"], true);
    // The rules Lichtblick imposes, which its browser check found (docs/foxglove.md): a plot
    // with a following window or a custom x axis draws nothing, and a 3D panel that does not
    // preload transforms raises an alert.
    for (id, config) in panels.iter().filter(|(id, _)| id.starts_with("Plot!")) {
        assert!(config.get("followingViewWidth").is_none(), "{id}: a following window draws nothing");
        assert_eq!(config["xAxisVal"], "timestamp", "{id}: a custom x axis draws nothing");
    }
    assert_eq!(scene["scene"]["transforms"]["enablePreloading"], true);
    for kind in ["3D!", "Plot!", "StateTransitions!", "RosOut!"] {
        assert!(panels.keys().any(|id| id.starts_with(kind)), "a {kind} panel");
    }
    // Every panel of the layout tree is configured.
    fn leaves(node: &Value, out: &mut Vec<String>) {
        match node {
            Value::String(id) => out.push(id.clone()),
            Value::Object(split) => {
                leaves(&split["first"], out);
                leaves(&split["second"], out);
            }
            other => panic!("a layout node: {other}"),
        }
    }
    let mut ids = Vec::new();
    leaves(&layout["layout"], &mut ids);
    ids.sort();
    let mut configured: Vec<String> = panels.keys().cloned().collect();
    configured.sort();
    assert_eq!(ids, configured);
}

/// Writes `env3.mcap` and `test3.mcap` (rollouts in arenas with moving obstacles and polygons)
/// and `train.mcap` (a `steps`-step training run in `train_env` with its evaluation) into `d`.
fn record_sample_files(d: &Path, train_env: &str, steps: &str) {
    let actions = [vec!["2"; 15], vec!["0"; 10], vec!["2"; 10]].concat().join(",");
    for env in ["env3", "test3"] {
        ok(&["rollout", "--env", env, "--seed", "2", "--actions", &actions, "--mcap", &format!("{env}.mcap")], d);
    }
    let dqn = "metrics_interval = 100\nlearning_starts = 100";
    let args = small_training(d, dqn, ["--env", train_env, "--steps", steps, "--eval-episodes", "2"]);
    ok(&[&args[..], &["--run-dir", "run", "--mcap", "train.mcap", "--mcap-every", "2"]].concat(), d);
}

/// Every message of a file is valid under the JSON Schema its channel carries, and the
/// well-known ones are Foxglove's own (`@foxglove/schemas`): rollouts in arenas with moving
/// obstacles (env3) and polygons (test3), and a training file with its evaluation.
#[test]
fn every_message_is_valid_under_the_schema_its_file_carries() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    record_sample_files(d, "env3", "400");
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../crates/lfrl-cli/assets/foxglove-schemas");
    for file in ["env3.mcap", "test3.mcap", "train.mcap"] {
        let bytes = std::fs::read(d.join(file)).unwrap();
        let mut validators = BTreeMap::new();
        let mut checked = BTreeMap::<String, usize>::new();
        for message in ::mcap::MessageStream::new(&bytes).unwrap() {
            let message = message.unwrap();
            let schema = message.channel.schema.as_ref().expect("a schema");
            assert_eq!(schema.encoding, "jsonschema");
            let validator = validators.entry(message.channel.id).or_insert_with(|| {
                if let Some(name) = schema.name.strip_prefix("foxglove.") {
                    let published = std::fs::read(assets.join(format!("{name}.json"))).unwrap();
                    assert_eq!(schema.data.as_ref(), published, "{} is Foxglove's {name}", message.channel.topic);
                }
                let schema: Value = serde_json::from_slice(&schema.data).expect("a JSON schema");
                jsonschema::validator_for(&schema).expect("a valid JSON Schema")
            });
            let body: Value = serde_json::from_slice(&message.data).expect("a JSON message");
            if let Err(error) = validator.validate(&body) {
                panic!("{file}: {} message {body} is invalid: {error}", message.channel.topic);
            }
            *checked.entry(message.channel.topic.clone()).or_default() += 1;
        }
        for topic in ["/tf", "/scan", "/arena", "/robot/path", "/log"] {
            assert!(checked.get(topic).is_some_and(|&n| n > 0), "{file}: no {topic} messages: {checked:?}");
        }
    }
}

/// The files as the Foxglove-family viewers read them (Lichtblick, Foxglove Studio): every
/// schema is one they parse ([`viewer_schema::read_schema`]: one type a field) with supported
/// keywords only, every message fits it with no undeclared field, and a seek to any time (the
/// viewers restore the newest message of each topic) finds the whole scene: every wall and
/// static obstacle in the newest `/arena/static`, the robot and the goal in the newest `/arena`,
/// both of the newest state. Rollouts in arenas with moving obstacles (env3) and polygons
/// (test3), a training file with its evaluation.
#[test]
fn files_hold_to_the_rules_the_foxglove_viewers_impose() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    record_sample_files(d, "env2", "600");
    for file in ["env3.mcap", "test3.mcap", "train.mcap"] {
        let bytes = std::fs::read(d.join(file)).unwrap();
        let mut datatypes = BTreeMap::new();
        let mut messages = Vec::new();
        for message in ::mcap::MessageStream::new(&bytes).unwrap() {
            let message = message.unwrap();
            let topic = message.channel.topic.clone();
            let datatype = datatypes.entry(message.channel.id).or_insert_with(|| {
                let schema = message.channel.schema.as_ref().expect("a schema");
                let json: Value = serde_json::from_slice(&schema.data).expect("a JSON schema");
                let unsupported = viewer_schema::unsupported_keywords(&json);
                assert!(unsupported.is_empty(), "{file}: {topic}'s schema uses {unsupported:?}");
                viewer_schema::read_schema(&json, &schema.name)
                    .unwrap_or_else(|error| panic!("{file}: the viewers refuse {topic}'s schema: {error}"))
            });
            let body: Value = serde_json::from_slice(&message.data).expect("a JSON message");
            if let Err(error) = viewer_schema::check_message(&body, datatype) {
                panic!("{file}: {topic} message {body}: {error}");
            }
            messages.push(Read { topic, log_time: message.log_time, publish_time: message.publish_time, body });
        }
        assert!(datatypes.len() >= 9, "{file}: {} topics", datatypes.len());
        // The arena's walls and static obstacles, as its attached TOML lists them.
        let summary = ::mcap::Summary::read(&bytes).unwrap().unwrap();
        let attachment = ::mcap::read::attachment(&bytes, &summary.attachment_indexes[0]).unwrap();
        let toml = std::str::from_utf8(&attachment.data).unwrap();
        let n = |table: &str| toml.lines().filter(|l| l.trim() == table).count();
        let mut want: Vec<String> = (0..n("[[walls]]")).map(|i| format!("wall/{i}")).collect();
        want.extend((0..n("[[obstacles]]")).map(|i| format!("obstacle/{i}")));
        assert!(want.len() >= 4, "{file}: {want:?}");
        check_seeks(file, &messages, &want);
    }
}

/// Seeks to a dozen times of the file and to each episode's start: the newest messages then
/// hold the whole scene (`want`: the static entities' ids) of the newest state.
fn check_seeks(file: &str, messages: &[Read], want: &[String]) {
    let (first, last) = (messages[0].log_time, messages.last().unwrap().log_time);
    let mut times: Vec<u64> = (0..=12).map(|i| first + (last - first) * i / 12).collect();
    let begins =
        messages.iter().filter(|m| m.topic == "/log" && m.body["message"].as_str().unwrap().contains("begins"));
    times.extend(begins.map(|m| m.log_time));
    assert!(times.len() >= 14, "{file}: an episode begins");
    for t in times {
        let newest = |topic: &str| messages.iter().rfind(|m| m.topic == topic && m.log_time <= t);
        let state = newest("/tf").unwrap_or_else(|| panic!("{file}: no state by {t}"));
        let scene = newest("/arena/static").unwrap_or_else(|| panic!("{file}: no /arena/static by {t}"));
        let ids = entity_ids(&scene.body);
        for id in want {
            assert!(ids.contains(&id.as_str()), "{file}: a seek to {t} shows no {id}: {ids:?}");
        }
        let moving = newest("/arena").unwrap_or_else(|| panic!("{file}: no /arena by {t}"));
        let ids = entity_ids(&moving.body);
        assert!(ids.contains(&"robot") && ids.contains(&"goal"), "{file}: a seek to {t} shows {ids:?}");
        assert_eq!((scene.log_time, moving.log_time), (state.log_time, state.log_time), "{file}: at {t}");
    }
}

/// `lfrl train FLAGS --quiet --config metrics.toml`, where `d/metrics.toml` holds `dqn` as its
/// `[dqn]` table.
fn small_training<'a>(d: &Path, dqn: &str, flags: [&'a str; 6]) -> Vec<&'a str> {
    std::fs::write(d.join("metrics.toml"), format!("[dqn]\n{dqn}\n")).unwrap();
    [&["train"][..], &flags, &["--quiet", "--config", "metrics.toml"]].concat()
}

/// [`read_messages`] for a training file, which also has `/train` and `/eval`.
fn read_messages_with_train(bytes: &[u8]) -> Vec<Read> {
    let mut messages = Vec::new();
    for message in ::mcap::MessageStream::new(bytes).expect("an MCAP file") {
        let message = message.expect("a readable message");
        let schema = message.channel.schema.as_ref().expect("a schema");
        if message.channel.topic == "/train" {
            assert_eq!(schema.name, "lfrl.Train");
        }
        if message.channel.topic == "/eval" {
            assert_eq!(schema.name, "lfrl.Eval");
        }
        messages.push(Read {
            topic: message.channel.topic.clone(),
            log_time: message.log_time,
            publish_time: message.publish_time,
            body: serde_json::from_slice(&message.data).expect("a JSON message"),
        });
    }
    messages
}
