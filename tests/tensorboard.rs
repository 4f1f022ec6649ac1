//! `lfrl train --tensorboard`: TensorBoard event files, parsed back here record by record (the
//! TFRecord framing, its masked CRC-32Cs, the Event protocol buffers by hand) and compared
//! with the run's metrics.csv.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::util::{fails, ok};

const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// TensorFlow's `masked_crc32c`.
fn masked(bytes: &[u8]) -> u32 {
    let crc = CRC32C.checksum(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// A protobuf varint at `bytes[*at..]`.
fn varint(bytes: &[u8], at: &mut usize) -> u64 {
    let mut value = 0u64;
    for shift in (0..64).step_by(7) {
        let byte = bytes[*at];
        *at += 1;
        value |= u64::from(byte & 0x7f) << shift;
        if byte & 0x80 == 0 {
            return value;
        }
    }
    panic!("a varint longer than 10 bytes")
}

/// The fields of a protobuf message: (field number, wire type, payload or varint value).
fn fields(bytes: &[u8]) -> Vec<(u64, u64, Vec<u8>)> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let key = varint(bytes, &mut at);
        let (field, wire) = (key >> 3, key & 7);
        let payload = match wire {
            0 => varint(bytes, &mut at).to_le_bytes().to_vec(),
            1 => (bytes[at..at + 8].to_vec(), at += 8).0,
            2 => {
                let n = varint(bytes, &mut at) as usize;
                (bytes[at..at + n].to_vec(), at += n).0
            }
            5 => (bytes[at..at + 4].to_vec(), at += 4).0,
            other => panic!("wire type {other}"),
        };
        out.push((field, wire, payload));
    }
    out
}

/// An event: its step, its file_version, its scalars (tag, simple_value).
type Event = (i64, Option<String>, Vec<(String, f32)>);

/// An event file's events; every record's CRCs are checked and the file ends on a whole record.
fn read_events(path: &Path) -> Vec<Event> {
    let bytes = std::fs::read(path).unwrap();
    let mut events = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let length = &bytes[at..at + 8];
        assert_eq!(u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()), masked(length), "length CRC");
        let n = u64::from_le_bytes(length.try_into().unwrap()) as usize;
        let data = &bytes[at + 12..at + 12 + n];
        assert_eq!(u32::from_le_bytes(bytes[at + 12 + n..at + 16 + n].try_into().unwrap()), masked(data), "data CRC");
        at += 16 + n;
        let (mut step, mut version, mut values) = (0, None, Vec::new());
        for (field, _, payload) in fields(data) {
            match field {
                1 => {} // wall_time
                2 => step = i64::from_le_bytes(payload.try_into().unwrap()),
                3 => version = Some(String::from_utf8(payload).unwrap()),
                5 => {
                    for (_, _, value) in fields(&payload) {
                        let value = fields(&value);
                        let tag = String::from_utf8(value.iter().find(|f| f.0 == 1).unwrap().2.clone()).unwrap();
                        let simple = value.iter().find(|f| f.0 == 2).expect("a simple_value");
                        values.push((tag, f32::from_le_bytes(simple.2.clone().try_into().unwrap())));
                    }
                }
                other => panic!("field {other} in an Event"),
            }
        }
        events.push((step, version, values));
    }
    events
}

/// The one event file of `folder`.
fn event_file(folder: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(folder).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    assert!(files[0].file_name().unwrap().to_string_lossy().starts_with("events.out.tfevents."), "{files:?}");
    files[0].clone()
}

/// Every (tag, step) -> value of an event file's scalars.
fn scalars(path: &Path) -> BTreeMap<(String, i64), f32> {
    let events = read_events(path);
    assert_eq!(events[0].1.as_deref(), Some("brain.Event:2"), "the first event names the format");
    let mut out = BTreeMap::new();
    let mut last = 0;
    for (step, _, values) in &events[1..] {
        assert!(*step >= last, "steps never go back (TensorBoard would purge): {step} after {last}");
        last = *step;
        for (tag, value) in values {
            assert!(out.insert((tag.clone(), *step), *value).is_none(), "{tag} twice at step {step}");
        }
    }
    out
}

/// metrics.csv's cells as (tag, step) -> value, the empty ones left out.
fn csv_scalars(path: &Path) -> BTreeMap<(String, i64), f32> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let header: Vec<String> = reader.headers().unwrap().iter().map(str::to_string).collect();
    let mut out = BTreeMap::new();
    for record in reader.records() {
        let record = record.unwrap();
        let step: i64 = record[0].parse().unwrap();
        for (tag, cell) in header.iter().zip(record.iter()).skip(1) {
            if !cell.is_empty() {
                out.insert((tag.clone(), step), cell.parse::<f32>().unwrap());
            }
        }
    }
    out
}

#[test]
fn train_writes_metrics_csv_s_scalars_and_episodes_to_a_tensorboard_event_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("c.toml"), "[dqn]\nmetrics_interval = 500\nlearning_starts = 1000\n").unwrap();
    let args = ["train", "--env", "env1", "--steps", "3000", "--config", "c.toml", "--eval-episodes", "0", "-q"];
    ok(&[&args[..], &["--run-dir", "r", "--tensorboard"]].concat(), d);
    let file = event_file(&d.join("r/tensorboard/env1"));
    let mut events = scalars(&file);
    let keys: Vec<(String, i64)> = events.keys().cloned().collect();
    let metrics = csv_scalars(&d.join("r/metrics.csv"));
    assert!(metrics.keys().any(|(tag, _)| tag == "losses/td_loss"), "{metrics:?}");
    // Each episode's return and length, at the step it ended, as episodes-env1.csv has them.
    let mut reader = csv::Reader::from_path(d.join("r/episodes-env1.csv")).unwrap();
    let mut episodes = 0;
    for row in reader.deserialize::<BTreeMap<String, String>>() {
        let row = row.unwrap();
        let step: i64 = row["global_step"].parse().unwrap();
        let length = events.remove(&("charts/episodic_length".into(), step)).expect("an episode's length");
        assert_eq!(length.to_string(), row["length"]);
        let ret = events.remove(&("charts/episodic_return".into(), step)).expect("an episode's return");
        assert!((f64::from(ret) - row["episodic_return"].parse::<f64>().unwrap()).abs() <= 0.005, "{ret} {row:?}");
        episodes += 1;
    }
    assert!(episodes > 3, "{episodes} episodes");
    // The rest: metrics.csv, cell for cell.
    assert_eq!(events, metrics);

    // A killed run leaves a prefix TensorBoard reads; here a folder with event files already is
    // refused without --force, and replaced with it.
    let again = [&args[..], &["--run-dir", "r2", "--tensorboard", "r/tensorboard"]].concat();
    let error = fails(&again, d);
    assert!(error.contains("holds TensorBoard event files already"), "{error}");
    assert!(error.contains("--force"), "{error}");
    ok(&[&again[..], &["--force"]].concat(), d);
    let replaced = event_file(&d.join("r/tensorboard/env1"));
    let replaced: Vec<(String, i64)> = scalars(&replaced).into_keys().collect();
    assert_eq!(replaced, keys, "the same seed: the same scalars at the same steps, in the one file left");
}

#[test]
fn transfer_and_several_runs_write_a_folder_each() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("c.toml"), "[dqn]\nmetrics_interval = 500\nlearning_starts = 1000\n").unwrap();
    let args = ["train", "--env", "env1,env2", "--steps", "1500", "--config", "c.toml", "--eval-episodes", "0"];
    let args = [&args[..], &["-q", "--run-dir", "r"]].concat();
    ok(&[&args[..], &["--tensorboard", "tb"]].concat(), d);
    for run in ["env1", "env2"] {
        let events = scalars(&event_file(&d.join("tb").join(run)));
        assert_eq!(
            events,
            csv_scalars(&d.join(format!("r/metrics-{run}.csv")))
                .into_iter()
                .chain(
                    events
                        .iter()
                        .filter(|((tag, _), _)| tag.starts_with("charts/episodic_"))
                        .map(|(k, v)| (k.clone(), *v))
                )
                .collect()
        );
    }
    let transfer = ["transfer", "--from", "r/env1.st", "--env", "env3", "--steps", "1500", "--config", "c.toml"];
    ok(&[&transfer[..], &["--eval-episodes", "0", "-q", "--run-dir", "t", "--tensorboard"]].concat(), d);
    let events = scalars(&event_file(&d.join("t/tensorboard/env3")));
    let metrics = csv_scalars(&d.join("t/metrics.csv"));
    assert!(metrics.keys().any(|(tag, _)| tag == "losses/td_loss"), "{metrics:?}");
    assert!(metrics.iter().all(|(key, value)| events.get(key) == Some(value)), "{events:?}\n{metrics:?}");
}
