//! An MCAP file being written: the wire channels and the Foxglove channels, chunks cut on a
//! clock so that a killed recorder loses at most its last chunk.
//!
//! The `mcap` crate writes each chunk straight into the file as messages come and fixes its
//! length when the chunk ends; what follows the last finished chunk of a killed recorder is
//! one partial chunk, which readers skip (see [`crate::read`]). Channels and schemas are
//! written first, in a chunk of their own that ends at once, so every later chunk can be read
//! whatever happens after it.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use poserefer_messages::Wire;

use crate::layout::Layout;

/// What went wrong writing a recording.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("creating the recording {path}: {source}")]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("writing the recording {path}: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
}

/// The message encoding of the wire channels: the bytes of the `#[repr(C)]` type, as they
/// travel on iceoryx2 and Zenoh (little-endian, `messages/LAYOUT.md`).
pub const WIRE_ENCODING: &str = "poserefer-wire";
/// The schema encoding of the wire channels: JSON listing every field's name, offset, size and
/// Rust type ([`Layout::schema`]).
pub const LAYOUT_ENCODING: &str = "poserefer-layout+json";
/// The MCAP profile: none of the registry's (the wire types are our own).
pub const PROFILE: &str = "";

/// A recording being written.
pub struct McapFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    topics: BTreeMap<String, u16>,
    sequence: u32,
    /// Messages written, and messages in chunks that have ended (what a kill cannot lose).
    pub written: u64,
    pub flushed: u64,
}

impl std::fmt::Debug for McapFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapFile")
            .field("path", &self.path)
            .field("written", &self.written)
            .finish_non_exhaustive()
    }
}

fn mcap_error(path: &Path) -> impl FnOnce(mcap::McapError) -> WriteError {
    let path = path.to_path_buf();
    move |source| WriteError::Mcap { path, source }
}

/// The first path of `base`, `base` with `.1`, `.2`, ... before its extension, that names no
/// file yet: a respawned recorder starts a new file beside the one its predecessor left, and
/// never writes over it.
pub fn free_path(base: &Path) -> PathBuf {
    if !base.exists() {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = base
        .extension()
        .map(|s| format!(".{}", s.to_string_lossy()))
        .unwrap_or_default();
    (1..)
        .map(|i| base.with_file_name(format!("{stem}.{i}{ext}")))
        .find(|p| !p.exists())
        .unwrap_or_else(|| base.to_path_buf())
}

impl McapFile {
    /// Creates the file (never over an existing one: see [`free_path`]). `chunk_bytes`: a chunk
    /// ends once it holds this much, or when [`Self::flush`] is called.
    pub fn create(
        base: &Path,
        chunk_bytes: u64,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, WriteError> {
        let path = free_path(base);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| WriteError::Create {
                path: path.clone(),
                source,
            })?;
        }
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|source| WriteError::Create {
                path: path.clone(),
                source,
            })?;
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("poserefer-recorder {}", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(Some(chunk_bytes.max(1024)))
            .create(BufWriter::new(file))
            .map_err(mcap_error(&path))?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "poserefer".into(),
                metadata: metadata.clone(),
            })
            .map_err(mcap_error(&path))?;
        Ok(Self {
            path,
            writer,
            topics: BTreeMap::new(),
            sequence: 0,
            written: 0,
            flushed: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A channel of wire messages of type `M` on `topic`, its schema the type's layout.
    pub fn add_wire<M: Wire + Layout>(&mut self, topic: &str) -> Result<u16, WriteError> {
        let schema = M::schema();
        let sid = self
            .writer
            .add_schema(M::TYPE_NAME, LAYOUT_ENCODING, schema.as_bytes())
            .map_err(mcap_error(&self.path))?;
        self.add_channel(sid, topic, WIRE_ENCODING)
    }

    /// A channel of JSON messages of the JSON Schema `schema` (named `name`) on `topic`.
    pub fn add_json(&mut self, topic: &str, name: &str, schema: &str) -> Result<u16, WriteError> {
        let sid = self
            .writer
            .add_schema(name, "jsonschema", schema.as_bytes())
            .map_err(mcap_error(&self.path))?;
        self.add_channel(sid, topic, "json")
    }

    fn add_channel(&mut self, sid: u16, topic: &str, encoding: &str) -> Result<u16, WriteError> {
        let id = self
            .writer
            .add_channel(sid, topic, encoding, &BTreeMap::new())
            .map_err(mcap_error(&self.path))?;
        self.topics.insert(topic.to_owned(), id);
        Ok(id)
    }

    /// Writes one message on channel `id`: `log_time` when the recorder got it, `publish_time`
    /// its event time (the recording's clock), both in nanoseconds.
    pub fn write(
        &mut self,
        id: u16,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: self.sequence,
            log_time,
            publish_time,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(mcap_error(&self.path))?;
        self.written += 1;
        Ok(())
    }

    /// Ends the chunk in progress and hands it to the kernel: what was written so far survives
    /// a kill of this process.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        self.writer.flush().map_err(mcap_error(&self.path))?;
        self.flushed = self.written;
        Ok(())
    }

    /// Writes the summary (indexes, statistics) and the footer: the file is then complete.
    pub fn finish(mut self) -> Result<PathBuf, WriteError> {
        self.writer.finish().map_err(mcap_error(&self.path))?;
        self.flushed = self.written;
        Ok(self.path.clone())
    }
}
