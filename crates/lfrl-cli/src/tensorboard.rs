//! `lfrl train --tensorboard [DIR]`: TensorBoard event files, written as training goes.
//!
//! An event file is a sequence of TFRecords, each `length` (u64, little-endian), the masked
//! CRC-32C of those 8 bytes (u32), `length` bytes of an `Event` protocol buffer, and the masked
//! CRC-32C of those bytes. The first event names the format (`file_version: "brain.Event:2"`);
//! every other holds a `Summary` of scalars (`simple_value`) at a step. Each record goes out in
//! one write, so a run that is stopped or killed leaves a file TensorBoard reads up to its last
//! whole record, as it reads the file of a run still training.
//!
//! No crate was taken for the format: `tensorboard-rs` says it is no longer maintained and
//! brings protobuf 2 and image 0.23, `tfrecord`'s build script downloads TensorFlow's sources,
//! and `tboard` needs `protoc` at build time; the three messages below with `prost`'s derive
//! (already built for the live view) and `crc`'s CRC-32C are the whole format.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use prost::Message;

/// Where TensorBoard's files go by default: `RUN_DIR/tensorboard`.
pub const FOLDER: &str = "tensorboard";

/// The CRC-32C (Castagnoli) of TFRecords.
const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// The largest event file read back when a run resumes.
const MAX_EVENT_FILE_BYTES: u64 = 1 << 30;

/// `tensorflow.Event`, the fields written.
#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    wall_time: f64,
    /// The env step.
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(oneof = "What", tags = "3, 5")]
    what: Option<What>,
}

/// `Event.what`.
#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    /// The first event of a file: `brain.Event:2`.
    #[prost(string, tag = "3")]
    FileVersion(String),
    /// Scalars.
    #[prost(message, tag = "5")]
    Summary(Summary),
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value`, a scalar.
#[derive(Clone, PartialEq, prost::Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    /// In the `value` oneof: written even when 0.
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// TFRecord's masked CRC-32C: rotated right by 15 bits plus a constant.
pub fn masked_crc32c(bytes: &[u8]) -> u32 {
    let crc = CRC32C.checksum(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// `data` framed as one TFRecord.
fn record(data: &[u8]) -> Vec<u8> {
    let length = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&length);
    out.extend_from_slice(&masked_crc32c(&length).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// The events of `bytes` up to the first record that is cut short or fails its CRCs.
fn read_records(bytes: &[u8]) -> Vec<Event> {
    let mut events = Vec::new();
    let mut rest = bytes;
    while rest.len() >= 12 {
        let (length, crc) = (&rest[..8], u32::from_le_bytes(rest[8..12].try_into().expect("4 bytes")));
        let n = u64::from_le_bytes(length.try_into().expect("8 bytes"));
        if crc != masked_crc32c(length) || n > (rest.len() as u64).saturating_sub(16) {
            break;
        }
        let n = n as usize;
        let data = &rest[12..12 + n];
        let data_crc = u32::from_le_bytes(rest[12 + n..16 + n].try_into().expect("4 bytes"));
        let Ok(event) = Event::decode(data) else { break };
        if data_crc != masked_crc32c(data) {
            break;
        }
        events.push(event);
        rest = &rest[16 + n..];
    }
    events
}

/// Seconds since the Unix epoch.
fn now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// `DIR/<run>`: the folder of a run's event file, a run in TensorBoard's list.
pub fn run_folder(dir: &Path, run: &str) -> PathBuf {
    dir.join(run)
}

/// The event files in `folder` (names holding `tfevents`, as TensorBoard finds them), sorted.
pub fn event_files(folder: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(folder) else { return Vec::new() };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|entry| entry.ok())
        .filter(|entry| entry.file_name().to_string_lossy().contains("tfevents"))
        .map(|entry| entry.path())
        .collect();
    files.sort();
    files
}

/// Refuse a run's folder under `--tensorboard` that holds event files already, unless `force`
/// (TensorBoard would draw both runs as one); a file where the folder goes is refused.
pub fn check_folder(folder: &Path, force: bool) -> Result<()> {
    if folder.exists() && !folder.is_dir() {
        bail!("--tensorboard: {} is a file, where the run's event folder goes", folder.display());
    }
    let existing = event_files(folder);
    if let Some(first) = existing.first()
        && !force
    {
        bail!(
            "--tensorboard: {} holds TensorBoard event files already ({}), which TensorBoard would draw as one \
             run with this one: give another --tensorboard DIR, or --force to replace them",
            folder.display(),
            first.display()
        );
    }
    Ok(())
}

/// A run's event file, written as training goes.
pub struct EventFile {
    file: File,
    /// The file, for errors.
    path: PathBuf,
    /// The first write error.
    error: Option<String>,
}

impl EventFile {
    /// A new event file in `folder` (made if missing), `events.out.tfevents.<unix seconds>.lfrl`;
    /// event files there already (a `--force`d run's) are removed first.
    pub fn create(folder: &Path) -> Result<EventFile> {
        std::fs::create_dir_all(folder).with_context(|| format!("cannot create folder {}", folder.display()))?;
        for old in event_files(folder) {
            std::fs::remove_file(&old).with_context(|| format!("cannot remove {}", old.display()))?;
        }
        let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let path = folder.join(format!("events.out.tfevents.{secs}.lfrl"));
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&path)
            .with_context(|| format!("cannot create event file {}", path.display()))?;
        let mut events = EventFile { file, path, error: None };
        events.write(&Event { wall_time: now(), step: 0, what: Some(What::FileVersion("brain.Event:2".into())) });
        events.error.take().map_or(Ok(events), |e| bail!("cannot write event file: {e}"))
    }

    /// The event file of a resumed run at `path`, `steps_done` steps in: its whole records up to
    /// that step are kept (a run killed after its last checkpoint wrote events the resumed run
    /// writes again), written to a temporary file and renamed over it, then events are
    /// appended. A missing file starts over.
    pub fn resumed(path: &Path, steps_done: u64) -> Result<EventFile> {
        let bytes = match lfrl_sim::read_capped(path, MAX_EVENT_FILE_BYTES, "an event file") {
            Ok(bytes) => bytes,
            Err(lfrl_sim::ReadError::Io(error)) if error.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(error) => return Err(error).with_context(|| format!("cannot read event file {}", path.display())),
        };
        let mut kept = Vec::new();
        for event in read_records(&bytes).into_iter().filter(|e| e.step as u64 <= steps_done) {
            kept.extend(record(&event.encode_to_vec()));
        }
        if kept.is_empty() {
            let version = Event { wall_time: now(), step: 0, what: Some(What::FileVersion("brain.Event:2".into())) };
            kept = record(&version.encode_to_vec());
        }
        crate::output::write_atomic(path, &kept)?;
        let file = File::options()
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open event file {}", path.display()))?;
        Ok(EventFile { file, path: path.to_path_buf(), error: None })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Write `scalars` (tag, value) as one event at `step`; the first error is kept for
    /// [`EventFile::finish`].
    pub fn scalars(&mut self, step: u64, scalars: &[(&str, f32)]) {
        let value =
            scalars.iter().map(|&(tag, v)| SummaryValue { tag: tag.to_string(), simple_value: Some(v) }).collect();
        let step = i64::try_from(step).unwrap_or(i64::MAX);
        self.write(&Event { wall_time: now(), step, what: Some(What::Summary(Summary { value })) });
    }

    /// Append `event` as one record in one write.
    fn write(&mut self, event: &Event) {
        if let Err(e) = self.file.write_all(&record(&event.encode_to_vec()))
            && self.error.is_none()
        {
            self.error = Some(e.to_string());
        }
    }

    /// Flush the file, reporting the first write error, if any.
    pub fn finish(mut self) -> Result<()> {
        let path = self.path.display();
        match (self.file.flush(), self.error) {
            (Err(e), _) => Err(anyhow::Error::new(e).context(format!("cannot write event file {path}"))),
            (Ok(()), Some(e)) => Err(anyhow::anyhow!("cannot write event file {path}: {e}")),
            (Ok(()), None) => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_masked_crc_is_tensorflow_s() {
        // CRC-32C of "123456789" is 0xE3069283 (the catalogue's check value); TensorFlow's
        // `masked_crc32c` is ((crc >> 15) | (crc << 17)) + 0xa282ead8 mod 2^32, by Python:
        // c = 0xE3069283; hex((((c >> 15) | (c << 17)) & 0xffffffff) + 0xa282ead8 & 0xffffffff)
        assert_eq!(CRC32C.checksum(b"123456789"), 0xe306_9283);
        assert_eq!(masked_crc32c(b"123456789"), 0xc78ab0e5);
    }

    #[test]
    fn a_resumed_file_keeps_its_whole_records_up_to_the_state_and_appends() {
        let dir = tempfile::tempdir().unwrap();
        let mut events = EventFile::create(&dir.path().join("env1")).unwrap();
        for step in [1000, 2000, 3000] {
            events.scalars(step, &[("losses/td_loss", 0.5)]);
        }
        let path = events.path().to_path_buf();
        events.finish().unwrap();
        // Killed mid-record after its checkpoint at 2500.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.extend_from_slice(&record(b"cut")[..10]);
        std::fs::write(&path, &bytes).unwrap();
        let mut events = EventFile::resumed(&path, 2500).unwrap();
        events.scalars(3000, &[("losses/td_loss", 0.25)]);
        events.finish().unwrap();
        let read = read_records(&std::fs::read(&path).unwrap());
        let steps: Vec<i64> = read.iter().map(|e| e.step).collect();
        assert_eq!(steps, [0, 1000, 2000, 3000]);
        assert_eq!(read[0].what, Some(What::FileVersion("brain.Event:2".into())));
        let Some(What::Summary(summary)) = &read[3].what else { panic!("{:?}", read[3]) };
        assert_eq!(summary.value, [SummaryValue { tag: "losses/td_loss".into(), simple_value: Some(0.25) }]);
    }

    #[test]
    fn a_folder_with_event_files_needs_force() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("env1");
        check_folder(&folder, false).unwrap();
        EventFile::create(&folder).unwrap().finish().unwrap();
        let error = check_folder(&folder, false).unwrap_err().to_string();
        assert!(error.contains("holds TensorBoard event files already"), "{error}");
        check_folder(&folder, true).unwrap();
        let events = EventFile::create(&folder).unwrap();
        assert_eq!(event_files(&folder), [events.path().to_path_buf()], "the old file is replaced");
    }
}
