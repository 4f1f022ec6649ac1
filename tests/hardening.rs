//! Issue 24's findings, each reproduced as the issue wrote it: what a hostile probe, a fleet on a
//! real S3 server and a new user found. One test per numbered item (`item_NN_...`).

use std::path::Path;

use crate::util::{fails, lfrl, ok, write_random_model};

/// A tiny training run's flags: `train --env env2 --steps 600` with no evaluation.
const TINY: [&str; 8] = ["train", "--env", "env2", "--steps", "600", "--eval-episodes", "0", "-q"];

fn tiny<'a>(extra: &[&'a str]) -> Vec<&'a str> {
    TINY.iter().copied().chain(extra.iter().copied()).collect()
}

#[test]
fn item_01_two_outputs_of_one_command_on_one_path_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // --run-dir R --mcap R/env2.st: the recording would be the model.
    let error = fails(&tiny(&["--run-dir", "R", "--mcap", "R/env2.st"]), d);
    assert!(error.contains("are the same file"), "{error}");
    assert!(!d.join("R").exists(), "nothing is written before the refusal");
    // --out x.st --mcap x.st.
    let error = fails(&tiny(&["--out", "x.st", "--mcap", "x.st", "--run-dir", "R"]), d);
    assert!(error.contains("--out x.st and --mcap x.st are the same file"), "{error}");
    assert!(!d.join("x.st").exists());
    // --out into the run folder's own files.
    for file in ["summary.json", "config.toml", "episodes-env2.csv", "metrics.csv"] {
        let out = format!("R/{file}");
        let error = fails(&tiny(&["--run-dir", "R", "--out", &out]), d);
        assert!(error.contains("are the same file") && error.contains(&out), "{file}: {error}");
    }
    assert!(!d.join("R").exists());
}

#[test]
fn item_02_a_model_file_is_kept_unless_force() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("private")).unwrap();
    let env1 = write_random_model(&d.join("private"), "env1.st", 28, 1);
    let before = std::fs::read(&env1).unwrap();
    // train --out FILE over an existing model: refused, the model untouched.
    let error = fails(&tiny(&["--out", "private/env1.st", "--run-dir", "R1"]), d);
    assert!(error.contains("private/env1.st already exists") && error.contains("--force"), "{error}");
    assert_eq!(std::fs::read(&env1).unwrap(), before);
    // train --out FOLDER/ over an existing <arena>.st.
    let env2 = write_random_model(&d.join("private"), "env2.st", 28, 2);
    let error = fails(&tiny(&["--out", "private/", "--run-dir", "R2"]), d);
    assert!(error.contains("env2.st already exists"), "{error}");
    // fuse --out and download --out over an existing file.
    let keep = write_random_model(d, "keep-1G.st", 28, 3);
    let kept = std::fs::read(&keep).unwrap();
    let error = fails(&["fuse", env2.to_str().unwrap(), "--out", "keep-1G.st", "--epochs", "1", "-q"], d);
    assert!(error.contains("keep-1G.st already exists"), "{error}");
    assert_eq!(std::fs::read(&keep).unwrap(), kept);
    let error = fails(&["download", "--store", "nostore", "--out", "keep-1G.st"], d);
    assert!(error.contains("keep-1G.st already exists"), "{error}");
    // With --force the file is replaced, and a model written under another arena's name warns.
    let out = lfrl(&tiny(&["--out", "private/env1.st", "--run-dir", "R3", "--force"]), d);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("warning: private/env1.st is named for arena env1, but this model is trained in env2"),
        "{stderr}"
    );
    assert_ne!(std::fs::read(&env1).unwrap(), before);
    ok(&["fuse", env2.to_str().unwrap(), "--out", "keep-1G.st", "--epochs", "1", "-q", "--force"], d);
    assert_ne!(std::fs::read(&keep).unwrap(), kept);
}

#[test]
fn item_05_no_command_creates_parent_folders_it_was_not_asked_to() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let missing = d.join("nonexistent/dir");
    let model = write_random_model(d, "m.st", 28, 1);
    let p = missing.join("p.png");
    let error = fails(&["plot", d.to_str().unwrap(), "--out", p.to_str().unwrap()], d);
    assert!(error.contains("does not exist"), "{error}");
    let out = missing.join("x.st");
    let error = fails(&["fuse", model.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q"], d);
    assert!(error.contains("does not exist"), "{error}");
    let error = fails(&tiny(&["--out", out.to_str().unwrap(), "--run-dir", "R"]), d);
    assert!(error.contains("does not exist"), "{error}");
    let error = fails(&["arenas", "--render", "env2", "--out", p.to_str().unwrap()], d);
    assert!(error.contains("does not exist"), "{error}");
    assert!(!d.join("nonexistent").exists(), "no folder was made");
    // A folder asked for is made: `--out DIR/` and the run folder.
    ok(&tiny(&["--out", "asked/", "--run-dir", "R"]), d);
    assert!(Path::new(&d.join("asked/env2.st")).is_file());
}

/// A run of env2 stopped by SIGINT in folder `run` of `d`, its training state kept.
#[cfg(unix)]
fn stopped_run(d: &Path, run: &str, extra: &[&str]) {
    use crate::util::{interrupt, spawn, wait_until};
    let args: Vec<&str> =
        ["train", "--env", "env2", "--steps", "5000000", "--eval-episodes", "0", "-q", "--run-dir", run]
            .into_iter()
            .chain(extra.iter().copied())
            .collect();
    let (child, pid) = spawn(&args, d);
    let csv = d.join(run).join("episodes-env2.csv");
    wait_until(120, "no episodes logged", || std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) >= 3);
    interrupt(&pid);
    assert_eq!(child.wait_with_output().unwrap().status.code(), Some(130));
    assert!(d.join(run).join("checkpoints/env2.state").is_file());
}

/// `train --resume run` in `d`.
#[cfg(unix)]
fn resume_ok(d: &Path, run: &str) -> std::process::Output {
    lfrl(&["train", "--resume", run, "-q", "--threads", "1"], d)
}

#[cfg(unix)]
#[test]
fn item_03_a_resumed_run_writes_inside_the_folder_it_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A budget the resume finishes quickly: stop early in a run of 8,000 steps.
    stopped_run_of(d, "ra", 8_000);
    copy_dir(&d.join("ra"), &d.join("B"));
    // The stop saved the model so far in ra; the resume of the copy must not touch it.
    let stopped = std::fs::read(d.join("ra/env2.st")).unwrap();
    let out = resume_ok(d, "B");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_ne!(std::fs::read(d.join("B/env2.st")).unwrap(), stopped, "the finished model is written inside B");
    assert_eq!(std::fs::read(d.join("ra/env2.st")).unwrap(), stopped, "the original folder is left alone");
    // With the original renamed away, the copy still resumes and saves in itself.
    copy_dir(&d.join("ra"), &d.join("C"));
    std::fs::rename(d.join("ra"), d.join("gone")).unwrap();
    let out = resume_ok(d, "C");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(d.join("C/env2.st").is_file());
}

/// [`stopped_run`] of a `steps`-step budget (stopped before its end).
#[cfg(unix)]
fn stopped_run_of(d: &Path, run: &str, steps: u64) {
    use crate::util::{interrupt, spawn, wait_until};
    let steps = steps.to_string();
    let args = ["train", "--env", "env2", "--steps", &steps, "--eval-episodes", "0", "-q", "--run-dir", run];
    let (child, pid) = spawn(&args, d);
    let csv = d.join(run).join("episodes-env2.csv");
    wait_until(120, "no episodes logged", || std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) >= 2);
    interrupt(&pid);
    let code = child.wait_with_output().unwrap().status.code();
    assert_eq!(code, Some(130), "the run was stopped before its {steps} steps");
}

#[cfg(unix)]
fn copy_dir(from: &Path, to: &Path) {
    assert!(std::process::Command::new("cp").arg("-a").arg(from).arg(to).status().unwrap().success());
}

#[cfg(unix)]
#[test]
fn item_04_a_run_folder_is_locked_while_a_process_trains_in_it() {
    use crate::util::{spawn, wait_until};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    stopped_run(d, "ra", &[]);
    let episodes_before = std::fs::read_to_string(d.join("ra/episodes-env2.csv")).unwrap().lines().count();
    let (mut first, _pid) = spawn(&["train", "--resume", "ra", "-q"], d);
    // The first resume holds the lock once it trains (its episode log grows).
    wait_until(120, "the first resume never trained", || {
        std::fs::read_to_string(d.join("ra/episodes-env2.csv")).map_or(0, |t| t.lines().count()) > episodes_before
    });
    let error = fails(&["train", "--resume", "ra", "-q"], d);
    assert!(error.contains("run folder ra is in use"), "{error}");
    first.kill().unwrap();
    first.wait().unwrap();
    // A killed process releases the lock: the folder resumes again.
    let lines = || std::fs::read_to_string(d.join("ra/episodes-env2.csv")).map_or(0, |t| t.lines().count());
    let killed_at = lines();
    let (second, pid) = spawn(&["train", "--resume", "ra", "-q"], d);
    wait_until(120, "the second resume never trained", || lines() != killed_at);
    crate::util::interrupt(&pid);
    assert_eq!(second.wait_with_output().unwrap().status.code(), Some(130));
    // No episode is logged twice.
    let log = std::fs::read_to_string(d.join("ra/episodes-env2.csv")).unwrap();
    let episodes: Vec<&str> = log.lines().skip(1).map(|l| l.split(',').nth(2).unwrap()).collect();
    let unique: std::collections::BTreeSet<&str> = episodes.iter().copied().collect();
    assert_eq!(episodes.len(), unique.len(), "duplicated episodes in the log");
}

/// `state` rewritten with `edit` applied to its tensors and its checksum recomputed, as a tool
/// that edits a state on purpose would.
fn rewrite_state(state: &Path, edit: impl Fn(&str, &mut Vec<u8>)) {
    use safetensors::tensor::{Dtype, TensorView};
    let bytes = std::fs::read(state).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut metadata = header.metadata().clone().unwrap();
    let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = file
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let mut data = view.data().to_vec();
            edit(&name, &mut data);
            (name, view.dtype(), view.shape().to_vec(), data)
        })
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let serialize = |metadata: &std::collections::HashMap<String, String>| {
        let views: Vec<(String, TensorView<'_>)> = tensors
            .iter()
            .map(|(name, dtype, shape, data)| (name.clone(), TensorView::new(*dtype, shape.clone(), data).unwrap()))
            .collect();
        safetensors::serialize(views, Some(metadata.clone())).unwrap()
    };
    let first = serialize(&metadata);
    let header_len = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
    use sha2::Digest;
    let sum: String = sha2::Sha256::digest(&first[8 + header_len..]).iter().map(|b| format!("{b:02x}")).collect();
    metadata.insert("data_sha256".into(), sum);
    std::fs::write(state, serialize(&metadata)).unwrap();
}

#[cfg(unix)]
#[test]
fn item_14_a_training_state_is_checked_value_by_value_and_by_its_checksum() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    stopped_run(d, "ra", &[]);
    let state = d.join("ra/checkpoints/env2.state");
    let good = std::fs::read(&state).unwrap();
    // A flipped byte in the tensors.
    let mut flipped = good.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x40;
    std::fs::write(&state, &flipped).unwrap();
    let error = fails(&["train", "--resume", "ra", "-q"], d);
    assert!(error.contains("does not match its checksum"), "{error}");
    // replay.actions set to 7 (with the checksum made to fit): refused, not a panic.
    std::fs::write(&state, &good).unwrap();
    rewrite_state(&state, |name, data| {
        if name == "replay.actions" {
            data[..4].copy_from_slice(&7u32.to_le_bytes());
        }
    });
    let error = fails(&["train", "--resume", "ra", "-q"], d);
    assert!(error.contains("replay.actions[0] is 7, out of range for 5 actions"), "{error}");
    // The intact state still resumes.
    std::fs::write(&state, &good).unwrap();
    lfrl_rl::TrainState::load(&state).unwrap();
}

/// Waits up to `seconds` for `child` to exit (a hang fails the test instead of blocking it).
#[cfg(unix)]
fn exits_within(child: &mut std::process::Child, seconds: u64, what: &str) -> std::process::ExitStatus {
    let mut status = None;
    crate::util::wait_until(seconds, what, || {
        status = child.try_wait().unwrap();
        status.is_some()
    });
    status.unwrap()
}

#[cfg(unix)]
#[test]
fn item_15_the_first_ctrl_c_stops_the_final_evaluation_and_a_fusion_epoch() {
    use std::io::{BufRead, BufReader};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // train's final evaluation of 100,000 episodes (tens of minutes): stopped by the first signal.
    let args = ["train", "--env", "env2", "--steps", "300", "--eval-episodes", "100000", "-q", "--run-dir", "r"];
    let (mut child, pid) = crate::util::spawn(&args, d);
    crate::util::wait_until(120, "the model was never saved", || d.join("r/env2.st").is_file());
    crate::util::interrupt(&pid);
    let status = exits_within(&mut child, 60, "the evaluation did not stop at the first Ctrl-C");
    assert_eq!(status.code(), Some(130));
    let mut stderr = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(stderr.contains("r/env2.st (trained; not evaluated)"), "{stderr}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("r/summary.json")).unwrap()).unwrap();
    assert!(summary[0]["eval"].is_null(), "{summary}");

    // A fusion whose one epoch takes minutes (a 1500x1500 student on 300,000 samples): the first
    // Ctrl-C ends it within the epoch and keeps the student so far.
    let model = write_random_model(d, "m.st", 28, 1);
    let args = ["fuse", model.to_str().unwrap(), "--out", "f.st", "--samples", "300000", "--hidden", "1500,1500"];
    let (mut child, pid) = crate::util::spawn(&args, d);
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let distilling = lines.by_ref().map_while(Result::ok).any(|line| line.starts_with("fuse: distilling"));
    assert!(distilling, "the fusion never started distilling");
    crate::util::interrupt(&pid);
    let status = exits_within(&mut child, 60, "the fusion epoch did not stop at the first Ctrl-C");
    assert_eq!(status.code(), Some(130));
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    assert!(rest.iter().any(|l| l.contains("interrupted: kept f.st (distillation stopped after epoch 1")), "{rest:?}");
    let fused = lfrl_rl::ModelFile::load(&d.join("f.st")).unwrap();
    assert_eq!(fused.meta.stopped_at_epoch, Some(1));
}

#[test]
fn item_17_no_credential_is_printed_and_masking_touches_only_the_credential() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = write_random_model(d, "m.st", 28, 1);
    let upload = |envs: &[(&str, &str)]| {
        let mut command = std::process::Command::new(crate::util::lfrl_bin());
        command.args(["upload", model.to_str().unwrap(), "--store", "s3://fleet/lab"]).current_dir(d);
        for (key, value) in envs {
            command.env(key, value);
        }
        let out = command.env("AWS_ALLOW_HTTP", "true").output().unwrap();
        assert_eq!(out.status.code(), Some(1));
        String::from_utf8(out.stderr).unwrap()
    };
    let error = upload(&[
        ("AWS_ENDPOINT_URL", "http://AKIDUSER:hunter2pass@127.0.0.1:1"),
        ("AWS_ACCESS_KEY_ID", "AKIDUSER"),
        ("AWS_SECRET_ACCESS_KEY", "hunter2pass"),
    ]);
    assert!(error.starts_with("error: "), "{error}");
    assert!(!error.contains("hunter2pass") && !error.contains("AKIDUSER"), "{error}");
    // A one-letter key: the message still reads as written.
    let error = upload(&[
        ("AWS_ENDPOINT_URL", "http://127.0.0.1:1"),
        ("AWS_ACCESS_KEY_ID", "a"),
        ("AWS_SECRET_ACCESS_KEY", "b"),
    ]);
    assert!(error.contains("s3://fleet/lab"), "{error}");
    assert!(!error.contains("l***b") && !error.contains("***fter"), "{error}");
}

#[test]
fn item_16_malformed_urls_and_stores_that_keep_nothing_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = write_random_model(d, "m.st", 28, 1);
    let m = model.to_str().unwrap();
    for url in ["s3:/fleet/lab", "file:x", "s3//fleet/lab"] {
        let error = fails(&["upload", m, "--store", url], d);
        assert!(error.contains("a malformed URL"), "{url}: {error}");
    }
    assert!(!d.join("s3:").exists() && !d.join("file:x").exists() && !d.join("s3").exists(), "no folder made");
    let error = fails(&["upload", m, "--store", "memory://"], d);
    assert!(error.contains("memory:// keeps nothing after this command exits"), "{error}");
    let error = fails(&tiny(&["--upload", "memory://", "--run-dir", "R"]), d);
    assert!(error.contains("--upload memory:// keeps nothing"), "{error}");
    assert!(!d.join("R").exists(), "refused before training");
    // A missing local store for --init is an error, not an empty fleet.
    let error = fails(&tiny(&["--init", "nostore@latest", "--run-dir", "R"]), d);
    assert!(error.contains("nostore"), "{error}");
    assert!(!error.contains("has no shared model yet"), "{error}");
    assert!(!d.join("R").exists());
}

#[test]
fn item_18_small_ones_steps_with_suffixes_near_arena_names_and_an_mcap_file_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // `--steps 10k`, `1.5M` and `250_000` are step counts.
    let out =
        ok(&["train", "--env", "env2", "--steps", "1k", "--eval-episodes", "0", "-q", "--run-dir", "R", "--json"], d);
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary[0]["env_steps"], 1000);
    for steps in ["1.5M", "250_000"] {
        ok(&["lifelong", "--steps", steps, "--help"], d);
    }
    let error = fails(&["train", "--env", "env2", "--steps", "1.5", "-q"], d);
    assert!(error.contains("a whole number of steps such as 250000, 250_000, 10k or 1.5M"), "{error}");
    // An unknown arena suggests the near name.
    let error = fails(&["train", "--env", "evn2", "-q"], d);
    assert!(error.contains("did you mean `env2`?"), "{error}");
    // An MCAP file given as a model says it is one.
    ok(&["rollout", "--env", "env1", "--actions", "2,2,1", "--mcap", "r.mcap"], d);
    let error = fails(&["train", "--env", "env2", "--init", "r.mcap", "-q"], d);
    assert!(error.contains("this is an MCAP recording"), "{error}");
}

#[test]
fn item_20_every_field_a_message_carries_is_in_its_schema() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["train", "--env", "env2", "--steps", "600", "--eval-episodes", "2", "-q", "--run-dir", "R", "--mcap"];
    ok(&args, d);
    let bytes = std::fs::read(d.join("R/run.mcap")).unwrap();
    let mut seen = std::collections::BTreeSet::new();
    for message in ::mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let schema = message.channel.schema.as_ref().unwrap();
        let schema: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        let properties = schema["properties"].as_object().unwrap();
        let body: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
        for key in body.as_object().unwrap().keys() {
            assert!(properties.contains_key(key), "{} carries `{key}`, which its schema lacks", message.channel.topic);
        }
        seen.insert(message.channel.topic.clone());
    }
    assert!(seen.contains("/scan") && seen.contains("/episode"), "{seen:?}");
}

#[test]
fn item_18_robot_names_are_visible_text_and_init_s_at_n_suggests_s_at_latest() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = write_random_model(d, "m.st", 28, 1);
    let m = model.to_str().unwrap();
    for name in ["tb3\u{202E}a", "tb3\u{2028}a", "tb3\u{200B}a", "tb3\u{1b}[31ma"] {
        let error = fails(&["upload", m, "--store", "s", "--robot", name], d);
        assert!(error.contains("invisible or control character"), "{name:?}: {error}");
        assert!(!error.contains('\u{1b}') && !error.contains('\u{202E}'), "the name is echoed escaped: {error:?}");
    }
    // A store with 1G only: `--init s@7` suggests `s@latest`, not a download flag.
    let shared = d.join("shared.st");
    ok(&["fuse", m, "--out", shared.to_str().unwrap(), "--samples", "500", "--epochs", "1", "-q"], d);
    let store = lfrl_cloud::Store::open_with(
        d.join("s").to_str().unwrap(),
        &lfrl_cloud::OpenOptions { create: true, ..lfrl_cloud::OpenOptions::default() },
    )
    .unwrap();
    store.put_generation(1, &std::fs::read(&shared).unwrap()).unwrap();
    let error = fails(&tiny(&["--init", "s@7", "--run-dir", "R"]), d);
    assert!(error.contains("the store s has no generation 7") && error.contains("(s@latest)"), "{error}");
    assert!(!error.contains("--generation"), "{error}");
}

#[cfg(unix)]
#[test]
fn item_13_an_idle_connection_that_never_handshakes_does_not_hold_the_run_open() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = ["train", "--env", "env2", "--steps", "3000", "--eval-episodes", "0", "-q", "--run-dir", "R"];
    let (mut child, _pid) = crate::util::spawn(&[&args[..], &["--live", "127.0.0.1:0"]].concat(), d);
    let mut stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    stderr.read_line(&mut line).unwrap();
    let url = line.split_whitespace().find(|w| w.starts_with("ws://")).expect("the live view's address").to_string();
    // A TCP connection that never sends a byte, held open until the run has ended.
    let idle = std::net::TcpStream::connect(url.trim_start_matches("ws://")).unwrap();
    let status = exits_within(&mut child, 60, "the run did not end while an idle connection was open");
    assert!(status.success(), "{status:?}");
    assert!(d.join("R/summary.json").is_file(), "summary.json is written when the work ends");
    drop(idle);
}

#[test]
fn item_19_a_custom_arena_does_not_keep_the_built_in_identity() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // `lfrl arenas --show env2 > my.toml`: named for nothing built in, the requirement marked.
    let shown = ok(&["arenas", "--show", "env2"], d);
    assert!(shown.contains("name = \"env2-custom\""), "{shown}");
    assert!(shown.contains("# Inherited from env2"), "{shown}");
    // A file that reuses a built-in name anyway is named after its stem, with a warning.
    std::fs::write(d.join("my.toml"), shown.replace("env2-custom", "env2")).unwrap();
    let args =
        ["train", "--env", "my.toml", "--steps", "600", "--eval-episodes", "0", "-q", "--run-dir", "R", "--json"];
    let out = lfrl(&args, d);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("warning: my.toml reuses the built-in arena name env2; it is called my here"), "{stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary[0]["arena"], "my");
    // `lfrl eval MODEL` takes the arena from the model when --env is absent.
    let model = d.join("m.st");
    ok(
        &[
            "train",
            "--env",
            "env2",
            "--steps",
            "600",
            "--eval-episodes",
            "0",
            "-q",
            "--run-dir",
            "R2",
            "--out",
            model.to_str().unwrap(),
        ],
        d,
    );
    let report: serde_json::Value =
        serde_json::from_str(&ok(&["eval", "m.st", "--episodes", "2", "--json"], d)).unwrap();
    assert_eq!(report["env"], "env2");
}

/// Overwrites every value of the `states` tensor of the model file at `path` with `value`, in
/// place (the header and every other byte unchanged).
fn overwrite_states(path: &Path, value: f32) {
    let mut bytes = std::fs::read(path).unwrap();
    let (start, len) = {
        let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let data = file.tensor("states").unwrap().data();
        (data.as_ptr() as usize - bytes.as_ptr() as usize, data.len())
    };
    for chunk in bytes[start..start + len].chunks_exact_mut(4) {
        chunk.copy_from_slice(&value.to_le_bytes());
    }
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn item_08_impossible_states_are_refused_at_upload_and_fusion() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&tiny(&["--keep-states", "50", "--out", "m.st"]), d);
    let good = std::fs::read(d.join("m.st")).unwrap();
    overwrite_states(&d.join("m.st"), 3e38);
    let error = fails(&["upload", "m.st", "--store", "S"], d);
    assert!(
        error.contains("states row 0 is not an observation: value 0 (range 0) is 3e38, outside [0, 3.5]"),
        "{error}"
    );
    let error = fails(&["fuse", "m.st", "--sampling", "visited", "--out", "g.st", "-q"], d);
    assert!(error.contains("states row 0 is not an observation"), "{error}");
    assert!(!d.join("g.st").exists() && !d.join("S/privates").exists());
    // One impossible value of each kind is named: the heading, the index of the min range.
    std::fs::write(d.join("m.st"), &good).unwrap();
    let mut model = lfrl_rl::ModelFile::load(&d.join("m.st")).unwrap();
    model.states[24] = 4.0;
    let error = model.save(&d.join("bad.st")).unwrap_err().to_string();
    assert!(error.contains("value 24 (heading) is 4.0, outside [-pi, pi]"), "{error}");
    model.states[24] = 0.0;
    model.states[27] = 2.5;
    let error = model.save(&d.join("bad.st")).unwrap_err().to_string();
    assert!(error.contains("value 27 (index of the min range) is 2.5"), "{error}");
    assert!(!d.join("bad.st").exists());
    // The intact model uploads.
    std::fs::write(d.join("m.st"), &good).unwrap();
    ok(&["upload", "m.st", "--store", "S"], d);
}

#[test]
fn item_18_cloud_run_shows_a_fusion_s_stages_and_no_stage_line_claims_eta_0s() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for seed in [1, 2] {
        write_random_model(d, &format!("p{seed}.st"), 28, seed);
        ok(&["upload", &format!("p{seed}.st"), "--store", "S"], d);
    }
    let out = lfrl(&["cloud", "run", "--store", "S", "--min-privates", "1", "--generations", "1", "--epochs", "3"], d);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    for stage in ["sampling", "scoring", "labelling", "distilling (0 of 3)"] {
        assert!(stderr.contains(&format!("fuse: {stage}")), "{stage}: {stderr}");
    }
    assert!(!stderr.contains("0% (0 of") && !stderr.contains("ETA 0s"), "{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("check 1: published 1G"));
    // `cloud evolve` says the same, and --quiet and --json keep stderr free of it.
    write_random_model(d, "p3.st", 28, 3);
    ok(&["upload", "p3.st", "--store", "S"], d);
    let out = lfrl(&["cloud", "evolve", "--store", "S", "--min-privates", "1", "--epochs", "3", "--json"], d);
    assert!(out.status.success() && !String::from_utf8_lossy(&out.stderr).contains("fuse:"));
}

#[cfg(unix)]
#[test]
fn item_07_a_resumed_run_checks_its_upload_store_s_spec_before_it_trains() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    stopped_run(d, "ra", &["--upload", "S"]);
    // The store is made anew meanwhile, for models of another laser range.
    std::fs::remove_dir_all(d.join("S")).unwrap();
    let mut odd = lfrl_rl::ModelFile::load(&write_random_model(d, "odd.st", 28, 1)).unwrap();
    odd.meta.obs.range_max = 4.0;
    odd.save(&d.join("odd.st")).unwrap();
    ok(&["cloud", "init", "--store", "S", "--like", "odd.st"], d);
    let error = fails(&["train", "--resume", "ra", "-q"], d);
    assert!(error.contains("--upload") && error.contains("would be refused"), "{error}");
    assert!(d.join("ra/checkpoints/env2.state").is_file(), "the state is kept for a later resume");
}
