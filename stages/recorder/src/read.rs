//! Reading a recording back, whole or cut short: a recorder killed mid-chunk leaves a file
//! without its summary and footer, ending in one partial chunk. Its messages up to the last
//! finished chunk are read as from a whole file; the partial tail is reported, not an error.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// What went wrong reading a recording.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("reading the recording {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file: {why}")]
    NotMcap { path: PathBuf, why: String },
}

/// One message as the file holds it.
#[derive(Debug, Clone)]
pub struct Recorded<'a> {
    pub topic: &'a str,
    /// The schema's name (a wire type's versioned name, or `foxglove.SceneUpdate`).
    pub schema: &'a str,
    pub encoding: &'a str,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
}

/// What a scan found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Scan {
    /// Messages read.
    pub messages: u64,
    /// The file has its summary and footer (the recorder finished it).
    pub complete: bool,
    /// Why reading stopped before the end of the file, if it did (a partial last chunk).
    pub tail: Option<String>,
}

/// One channel of a finished recording, as its summary gives it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelCount {
    pub topic: String,
    /// The schema's name (empty for a channel without one).
    pub schema: String,
    pub encoding: String,
    pub messages: u64,
}

/// The channels of the recording at `path` and how many messages each holds, from the
/// summary at its end: milliseconds, where [`scan`] reads every chunk. `None` for a file
/// without a summary or without message counts (a recorder killed mid-run leaves one);
/// then only a scan can tell.
pub fn channel_counts(path: &Path) -> Result<Option<Vec<ChannelCount>>, ReadError> {
    let map = map(path)?;
    let Ok(Some(summary)) = mcap::Summary::read(&map) else {
        return Ok(None);
    };
    let Some(stats) = summary.stats else {
        return Ok(None);
    };
    let mut out: Vec<ChannelCount> = summary
        .channels
        .values()
        .map(|c| ChannelCount {
            topic: c.topic.clone(),
            schema: c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            encoding: c.message_encoding.clone(),
            messages: stats
                .channel_message_counts
                .get(&c.id)
                .copied()
                .unwrap_or(0),
        })
        .collect();
    out.sort_by(|a, b| a.topic.cmp(&b.topic));
    Ok(Some(out))
}

/// The file mapped, once it is known to begin as an MCAP file does.
fn map(path: &Path) -> Result<memmap2::Mmap, ReadError> {
    let file = std::fs::File::open(path).map_err(|source| ReadError::Io {
        path: path.into(),
        source,
    })?;
    // SAFETY: the map is read only; a recording is not changed while it is read (a recorder
    // only ever appends to a file of its own, and a replay reads finished ones).
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|source| ReadError::Io {
        path: path.into(),
        source,
    })?;
    if !map.starts_with(mcap::MAGIC) {
        return Err(ReadError::NotMcap {
            path: path.into(),
            why: format!(
                "it does not begin with MCAP's magic bytes {:?}",
                mcap::MAGIC
            ),
        });
    }
    Ok(map)
}

/// Reads every message of the recording at `path` in file order, handing each to `each`
/// until it says [`ControlFlow::Break`].
pub fn scan(
    path: &Path,
    mut each: impl FnMut(&Recorded<'_>) -> ControlFlow<()>,
) -> Result<Scan, ReadError> {
    let map = map(path)?;
    let complete = matches!(mcap::Summary::read(&map), Ok(Some(_)));
    let stream = mcap::MessageStream::new(&map).map_err(|e| ReadError::NotMcap {
        path: path.into(),
        why: e.to_string(),
    })?;
    let mut out = Scan {
        complete,
        ..Scan::default()
    };
    for m in stream {
        match m {
            Ok(m) => {
                let (schema, _) = m
                    .channel
                    .schema
                    .as_ref()
                    .map_or(("", ""), |s| (s.name.as_str(), s.encoding.as_str()));
                out.messages += 1;
                let flow = each(&Recorded {
                    topic: &m.channel.topic,
                    schema,
                    encoding: &m.channel.message_encoding,
                    log_time: m.log_time,
                    publish_time: m.publish_time,
                    data: &m.data,
                });
                if flow.is_break() {
                    break;
                }
            }
            Err(e) => {
                out.tail = Some(e.to_string());
                break;
            }
        }
    }
    Ok(out)
}
