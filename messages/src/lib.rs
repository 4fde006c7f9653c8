//! Wire types between the PoseRefer stages (issue 5): the one contract every stage, transport
//! and foreign writer (a Python capture, say) shares.
//!
//! Every type is plain `#[repr(C)]` data with fixed capacities and explicit lengths, no
//! implicit padding, no pointers, and no field type with invalid bit patterns (no `bool`, enum or
//! `char`: a foreign writer could otherwise make a read undefined behaviour). Integers that stand
//! for a choice (a decision's mode) are validated on decode instead. The bytes are the in-memory
//! representation on a little-endian machine, so the same bytes travel in iceoryx2's shared
//! memory and in a Zenoh payload; `LAYOUT.md` documents every offset.
//!
//! Reading is [`decode`] (copy into an aligned value) or [`view`] (borrow an aligned buffer in
//! place, as iceoryx2 hands it over); both check the size (so trailing bytes are rejected), the
//! header and every length, float and text through [`Wire::validate`], and never panic. The
//! casts are zerocopy's, whose derives check layout and padding at compile time: this crate
//! has no `unsafe` code (`#![forbid(unsafe_code)]`).

#![forbid(unsafe_code)]

#[cfg(target_endian = "big")]
compile_error!(
    "the PoseRefer wire format is little-endian and read in place: big-endian hosts are not supported"
);

pub mod example;
pub mod json;
mod text;
mod types;

pub use text::{Text, TextTooLong};
pub use types::*;
/// zerocopy, for wire types defined outside this crate (the benchmark's payloads): derive with
/// `#[zerocopy(crate = "poserefer_messages::zerocopy")]`.
pub use zerocopy;

use zerocopy::{FromBytes, FromZeros, Immutable, IntoBytes, KnownLayout};

/// First four bytes of every message: `"PREF"` read as a little-endian `u32`.
pub const MAGIC: u32 = u32::from_le_bytes(*b"PREF");
/// The schema version this build writes and reads. A change of layout bumps it, and the
/// versioned type names (`poserefer/<Type>/v<N>`) with it.
pub const SCHEMA_VERSION: u16 = 2;

/// Why bytes are not a valid message. Every decoder returns this; none panics.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("{type_name}: {got} bytes is too short, the message is {want} bytes")]
    Truncated {
        type_name: &'static str,
        got: usize,
        want: usize,
    },
    #[error("{type_name}: {extra} trailing bytes after the {want}-byte message")]
    TrailingBytes {
        type_name: &'static str,
        extra: usize,
        want: usize,
    },
    #[error("buffer at address {addr:#x} is not aligned to {align} bytes for an in-place view")]
    Misaligned { addr: usize, align: usize },
    #[error("bad magic {0:#010x} (not a PoseRefer message)")]
    Magic(u32),
    #[error("schema version {got}, this build reads version {want}")]
    Version { got: u16, want: u16 },
    #[error("message kind {got}, expected {want} ({type_name})")]
    Kind {
        type_name: &'static str,
        got: u16,
        want: u16,
    },
    #[error("{field}: length {len} exceeds the capacity {cap}")]
    Length {
        field: &'static str,
        len: u64,
        cap: u64,
    },
    #[error("{field}: not UTF-8")]
    Utf8 {
        field: &'static str,
        #[source]
        source: core::str::Utf8Error,
    },
    #[error("{field}: bytes past the length are not zero")]
    NonZeroPadding { field: &'static str },
    #[error("{field}[{index}]: not a finite number")]
    NonFinite { field: &'static str, index: usize },
    #[error("{field}: value {value} is out of range")]
    Range { field: &'static str, value: i64 },
    #[error("{field}: must not be empty")]
    Empty { field: &'static str },
}

/// A wire type: `#[repr(C)]` plain data that may be read from and written to raw bytes.
///
/// The byte casts are zerocopy's: its derives check at compile time that a type has no padding
/// (`IntoBytes`, so every byte is initialised), that every bit pattern is a valid value
/// (`FromBytes`, so no `bool`, enum, `char` or pointer) and that it has no interior mutability
/// (`Immutable`). This trait adds the message's identity and its semantic checks.
pub trait Wire:
    FromBytes + IntoBytes + KnownLayout + Immutable + Copy + Send + Sync + core::fmt::Debug + 'static
{
    /// The message kind in the header.
    const KIND: u16;
    /// The versioned type name, also given to iceoryx2 (which compares name, size and
    /// alignment only, so the version belongs in the name).
    const TYPE_NAME: &'static str;
    /// The common header.
    fn header(&self) -> &Header;
    /// The common header, to fill in before sending.
    fn header_mut(&mut self) -> &mut Header;
    /// Checks everything past the header: lengths within capacity, finite numbers, UTF-8 text,
    /// zeroed unused slots, values in range.
    fn validate_body(&self) -> Result<(), DecodeError>;

    /// Checks the header (magic, version, kind) and then the body.
    fn validate(&self) -> Result<(), DecodeError> {
        self.header().validate::<Self>()?;
        self.validate_body()
    }
}

/// A value of `M` with every byte zero: the starting point for writing one (every text empty,
/// every count zero), with the header stamped with magic, version and kind.
pub fn zeroed<M: Wire>() -> M {
    let mut m = M::new_zeroed();
    *m.header_mut() = Header::new::<M>(0, 0, 0);
    m
}

/// Zeroes `m` in place and stamps its header, as [`zeroed`] but without a temporary: for a
/// buffer that is reused from one message to the next.
pub fn reset<M: Wire>(m: &mut M) {
    m.zero();
    *m.header_mut() = Header::new::<M>(0, 0, 0);
}

/// Writes zeros over every byte of uninitialised memory (an iceoryx2 loan) in place, without a
/// `size_of::<M>()` stack temporary. All zeros is a valid `M` (`FromZeros`), but the slot's
/// type still says `MaybeUninit`: its owner marks it initialised (iceoryx2's
/// `SampleMutUninit::assume_init`), and then [`Header::new`] stamps the header.
pub fn zero_in_place<M: Wire>(slot: &mut core::mem::MaybeUninit<M>) {
    slot.zero();
}

/// A boxed all-zero `M` with a stamped header (the large types are several KiB; this keeps
/// them off the stack).
pub fn zeroed_box<M: Wire>() -> Box<M> {
    let mut b = new_box::<M>();
    *b.header_mut() = Header::new::<M>(0, 0, 0);
    b
}

/// A boxed all-zero `M`, allocated zeroed (no stack temporary).
fn new_box<M: Wire>() -> Box<M> {
    M::new_box_zeroed()
        .unwrap_or_else(|_| std::alloc::handle_alloc_error(std::alloc::Layout::new::<M>()))
}

/// The bytes of a message, as they go on the wire.
pub fn encode<M: Wire>(m: &M) -> &[u8] {
    m.as_bytes()
}

fn check_size<M: Wire>(bytes: &[u8]) -> Result<(), DecodeError> {
    let want = core::mem::size_of::<M>();
    match bytes.len() {
        n if n < want => Err(DecodeError::Truncated {
            type_name: M::TYPE_NAME,
            got: n,
            want,
        }),
        n if n > want => Err(DecodeError::TrailingBytes {
            type_name: M::TYPE_NAME,
            extra: n - want,
            want,
        }),
        _ => Ok(()),
    }
}

/// Decodes and validates a message from bytes of any alignment (copying them).
pub fn decode<M: Wire>(bytes: &[u8]) -> Result<M, DecodeError> {
    check_size::<M>(bytes)?;
    let m = M::read_from_bytes(bytes).map_err(|_| size_error::<M>(bytes))?;
    m.validate()?;
    Ok(m)
}

/// Like [`decode`], into a box (for the types of several KiB): the bytes are copied straight
/// into the heap.
pub fn decode_box<M: Wire>(bytes: &[u8]) -> Result<Box<M>, DecodeError> {
    check_size::<M>(bytes)?;
    let mut b = new_box::<M>();
    b.as_mut_bytes().copy_from_slice(bytes);
    b.validate()?;
    Ok(b)
}

/// Validates a message in place and borrows it, without a copy; the buffer must be aligned
/// to `align_of::<M>()` (iceoryx2 samples are).
pub fn view<M: Wire>(bytes: &[u8]) -> Result<&M, DecodeError> {
    check_size::<M>(bytes)?;
    let m = M::ref_from_bytes(bytes).map_err(|e| match e {
        zerocopy::ConvertError::Alignment(_) => DecodeError::Misaligned {
            addr: bytes.as_ptr() as usize,
            align: core::mem::align_of::<M>(),
        },
        zerocopy::ConvertError::Size(_) => size_error::<M>(bytes),
    })?;
    m.validate()?;
    Ok(m)
}

/// The error for bytes of the wrong size (which [`check_size`] has already ruled out, so this
/// only keeps the decoders free of a panic path).
fn size_error<M: Wire>(bytes: &[u8]) -> DecodeError {
    check_size::<M>(bytes)
        .err()
        .unwrap_or(DecodeError::Truncated {
            type_name: M::TYPE_NAME,
            got: bytes.len(),
            want: core::mem::size_of::<M>(),
        })
}

/// The kind and type name of the message in `bytes`, read from the header alone, to dispatch
/// on an untyped payload.
pub fn peek_kind(bytes: &[u8]) -> Result<u16, DecodeError> {
    let h = decode_header(bytes)?;
    Ok(h.kind)
}

fn decode_header(bytes: &[u8]) -> Result<Header, DecodeError> {
    let Ok((h, _)) = Header::read_from_prefix(bytes) else {
        return Err(DecodeError::Truncated {
            type_name: "poserefer/Header/v1",
            got: bytes.len(),
            want: core::mem::size_of::<Header>(),
        });
    };
    if h.magic != MAGIC {
        return Err(DecodeError::Magic(h.magic));
    }
    if h.schema_version != SCHEMA_VERSION {
        return Err(DecodeError::Version {
            got: h.schema_version,
            want: SCHEMA_VERSION,
        });
    }
    Ok(h)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn zeroed_values_are_all_zero_but_the_stamped_header() {
        let want = zeroed::<SceneGraph>();
        assert_eq!(want.header, Header::new::<SceneGraph>(0, 0, 0));
        assert!(encode(&want)[size_of::<Header>()..].iter().all(|&b| b == 0));
        assert_eq!(encode(&*zeroed_box::<SceneGraph>()), encode(&want));
        let mut m = example::scene_graph(3, 64);
        reset(&mut m);
        assert_eq!(encode(&m), encode(&want));
    }

    #[test]
    fn errors_name_what_is_wrong() {
        assert_eq!(
            peek_kind(&[0; 31]),
            Err(DecodeError::Truncated {
                type_name: "poserefer/Header/v1",
                got: 31,
                want: 32
            })
        );
        let m = example::end_of_recording(1);
        let mut buf = [0u64; 16];
        let bytes = buf.as_mut_bytes();
        bytes[1..113].copy_from_slice(encode(&m));
        let addr = bytes[1..].as_ptr() as usize;
        assert_eq!(
            view::<EndOfRecording>(&bytes[1..113]),
            Err(DecodeError::Misaligned { addr, align: 8 })
        );
        // The size is checked before the alignment.
        assert!(matches!(
            view::<EndOfRecording>(&bytes[1..112]),
            Err(DecodeError::Truncated { got: 111, .. })
        ));
        assert_eq!(*decode_box::<EndOfRecording>(&bytes[1..113]).unwrap(), m);
    }
}
