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
//! header and every length, float and text through [`Wire::validate`], and never panic.

#[cfg(target_endian = "big")]
compile_error!(
    "the PoseRefer wire format is little-endian and read in place: big-endian hosts are not supported"
);

pub mod example;
mod text;
mod types;

pub use text::{Text, TextTooLong};
pub use types::*;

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
/// # Safety
///
/// An implementor is `#[repr(C)]`, has no implicit padding (every byte belongs to a field, so
/// its bytes are always initialised), holds only integers, floats and arrays or structs of them
/// (so every bit pattern is a valid value), and contains no pointer. The tests of this crate
/// check the padding of every type here.
pub unsafe trait Wire: Copy + Send + Sync + core::fmt::Debug + 'static {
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
    // SAFETY: `Wire` guarantees every bit pattern, so all zeros, is a valid `M`.
    let mut m: M = unsafe { core::mem::zeroed() };
    *m.header_mut() = Header::new::<M>(0, 0, 0);
    m
}

/// Writes the all-zero value of `M` with a stamped header into uninitialised memory (an iceoryx2
/// loan) and returns it initialised, without a `size_of::<M>()` stack temporary.
pub fn init_in_place<M: Wire>(slot: &mut core::mem::MaybeUninit<M>) -> &mut M {
    // SAFETY: zero bytes are a valid `M` (see `Wire`), so after the write the slot is initialised.
    let m = unsafe {
        core::ptr::write_bytes(slot.as_mut_ptr(), 0, 1);
        slot.assume_init_mut()
    };
    *m.header_mut() = Header::new::<M>(0, 0, 0);
    m
}

/// A boxed all-zero `M` (the large types are several KiB; this keeps them off the stack).
pub fn zeroed_box<M: Wire>() -> Box<M> {
    let mut b = Box::<M>::new_uninit();
    init_in_place(&mut b);
    // SAFETY: `init_in_place` initialised it.
    unsafe { b.assume_init() }
}

/// The bytes of a message, as they go on the wire.
pub fn encode<M: Wire>(m: &M) -> &[u8] {
    // SAFETY: `Wire` types have no padding, so all `size_of::<M>()` bytes are initialised.
    unsafe { core::slice::from_raw_parts((m as *const M).cast::<u8>(), core::mem::size_of::<M>()) }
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
    let mut m = core::mem::MaybeUninit::<M>::uninit();
    // SAFETY: sizes are equal (checked) and every bit pattern is a valid `M` (`Wire`).
    let m = unsafe {
        core::ptr::copy_nonoverlapping(bytes.as_ptr(), m.as_mut_ptr().cast::<u8>(), bytes.len());
        m.assume_init()
    };
    m.validate()?;
    Ok(m)
}

/// Like [`decode`], into a box (for the types of several KiB).
pub fn decode_box<M: Wire>(bytes: &[u8]) -> Result<Box<M>, DecodeError> {
    check_size::<M>(bytes)?;
    let mut b = Box::<M>::new_uninit();
    // SAFETY: as in `decode`.
    let b = unsafe {
        core::ptr::copy_nonoverlapping(bytes.as_ptr(), b.as_mut_ptr().cast::<u8>(), bytes.len());
        b.assume_init()
    };
    b.validate()?;
    Ok(b)
}

/// Validates a message in place and borrows it, without a copy; the buffer must be aligned
/// to `align_of::<M>()` (iceoryx2 samples are).
pub fn view<M: Wire>(bytes: &[u8]) -> Result<&M, DecodeError> {
    check_size::<M>(bytes)?;
    let addr = bytes.as_ptr() as usize;
    let align = core::mem::align_of::<M>();
    if !addr.is_multiple_of(align) {
        return Err(DecodeError::Misaligned { addr, align });
    }
    // SAFETY: size and alignment checked; every bit pattern is a valid `M` (`Wire`).
    let m = unsafe { &*bytes.as_ptr().cast::<M>() };
    m.validate()?;
    Ok(m)
}

/// The kind and type name of the message in `bytes`, read from the header alone, to dispatch
/// on an untyped payload.
pub fn peek_kind(bytes: &[u8]) -> Result<u16, DecodeError> {
    let h = decode_header(bytes)?;
    Ok(h.kind)
}

fn decode_header(bytes: &[u8]) -> Result<Header, DecodeError> {
    if bytes.len() < core::mem::size_of::<Header>() {
        return Err(DecodeError::Truncated {
            type_name: "poserefer/Header/v1",
            got: bytes.len(),
            want: core::mem::size_of::<Header>(),
        });
    }
    let mut h = core::mem::MaybeUninit::<Header>::uninit();
    // SAFETY: enough bytes (checked); `Header` is plain integers.
    let h = unsafe {
        core::ptr::copy_nonoverlapping(
            bytes.as_ptr(),
            h.as_mut_ptr().cast::<u8>(),
            core::mem::size_of::<Header>(),
        );
        h.assume_init()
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
