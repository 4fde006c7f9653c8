//! The runtime's one error type.

use poserefer_messages::DecodeError;

type Source = Box<dyn std::error::Error + Send + Sync + 'static>;

/// What went wrong on the bus. Transport errors keep their source.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error(transparent)]
    Name(#[from] crate::names::NameError),
    #[error("iceoryx2: {what}")]
    Iceoryx {
        what: String,
        #[source]
        source: Source,
    },
    #[error("zenoh: {what}")]
    Zenoh {
        what: String,
        #[source]
        source: Source,
    },
    #[error("received an invalid message")]
    Decode(#[from] DecodeError),
    #[error("certificates: {what}")]
    Certs {
        what: String,
        #[source]
        source: Source,
    },
    #[error("{what}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Config(String),
}

impl BusError {
    pub(crate) fn iox<E: std::fmt::Debug>(what: impl Into<String>, e: E) -> Self {
        // iceoryx2's errors are plain enums with Debug; keep their text as the source.
        BusError::Iceoryx {
            what: what.into(),
            source: format!("{e:?}").into(),
        }
    }

    pub(crate) fn zenoh(what: impl Into<String>, e: zenoh::Error) -> Self {
        BusError::Zenoh {
            what: what.into(),
            source: e,
        }
    }

    /// An I/O error with what was being done.
    pub fn io(what: impl Into<String>, e: std::io::Error) -> Self {
        BusError::Io {
            what: what.into(),
            source: e,
        }
    }
}
