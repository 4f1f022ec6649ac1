//! [`McapFile`]: the [`Sink`] of `--mcap FILE`, an MCAP file built in memory, and [`McapLog`],
//! the recorder that writes one.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::{Channel, EPOCH_NS, Recorder, RunInfo, STEP_NS, Sink};

/// An MCAP file being built in memory (written out by [`McapLog::finish`]).
pub struct McapFile {
    path: PathBuf,
    writer: mcap::Writer<Cursor<Vec<u8>>>,
    /// Sequence number of the next message.
    sequence: u32,
}

impl Sink for McapFile {
    fn add_channel(&mut self, channel: &Channel) -> Result<u16> {
        let schema_id = self.writer.add_schema(channel.schema_name, "jsonschema", channel.schema)?;
        Ok(self.writer.add_channel(schema_id, channel.topic, "json", &channel.metadata)?)
    }

    fn write(&mut self, channel_id: u16, log_time: u64, data: &[u8]) -> Result<()> {
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time, publish_time: log_time };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(&header, data).context("cannot write an MCAP message")
    }
}

/// An MCAP file being recorded.
pub type McapLog = Recorder<McapFile>;

impl McapLog {
    /// Starts a file for `path` (checked by the caller: [`crate::output::check_writable`]), with
    /// its metadata and the arena TOML as an attachment.
    pub fn new(path: &Path, info: &RunInfo) -> Result<McapLog> {
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // One thread: the same input gives the same bytes, and training keeps its cores.
            .compression_threads(0)
            // zstd level 1: a recorded training step costs less; the file grows a little.
            .compression_level(1)
            // 4 MiB chunks (the crate's default is 1 MiB): each chunk's compression starts
            // afresh, and a state's path and static scene repeat the last state's, so fewer
            // restarts keep files smaller; a viewer still decompresses little to seek.
            .chunk_size(Some(4 << 20))
            .profile("")
            .library(format!("lfrl {}", env!("CARGO_PKG_VERSION")))
            .create(Cursor::new(Vec::new()))
            .context("cannot start the MCAP file")?;
        let mut metadata = BTreeMap::new();
        metadata.insert("command".to_string(), info.command.to_string());
        metadata.insert("arena".to_string(), info.arena.name.clone());
        metadata.insert("seed".to_string(), info.seed.to_string());
        metadata.insert("model_kind".to_string(), info.model_kind.to_string());
        metadata.insert("generation".to_string(), info.generation.map_or_else(|| "-".to_string(), |g| g.to_string()));
        metadata.insert("sim_config".to_string(), info.sim_toml.clone());
        writer.write_metadata(&mcap::records::Metadata { name: "lfrl".to_string(), metadata })?;
        let toml = info.arena.to_toml_string();
        writer.attach(&mcap::Attachment {
            log_time: EPOCH_NS,
            create_time: EPOCH_NS,
            name: format!("{}.toml", info.arena.name),
            media_type: "application/toml".to_string(),
            data: std::borrow::Cow::Owned(toml.into_bytes()),
        })?;
        let file = McapFile { path: path.to_path_buf(), writer, sequence: 0 };
        Recorder::with_sink(file, info, EPOCH_NS, STEP_NS)
    }

    /// Where the file goes.
    pub fn path(&self) -> &Path {
        &self.sink().path
    }

    /// Writes the file (temporary name, then rename) and returns its size in bytes.
    pub fn finish(self) -> Result<u64> {
        let McapFile { path, mut writer, .. } = self.into_sink()?;
        writer.finish().context("cannot finish the MCAP file")?;
        let bytes = writer.into_inner().into_inner();
        crate::output::write_atomic(&path, &bytes)?;
        Ok(bytes.len() as u64)
    }
}
