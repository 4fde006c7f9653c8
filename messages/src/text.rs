//! Fixed-capacity UTF-8 text: a `u32` byte length, then `N` bytes, zero past the length (so a
//! message has one encoding, which golden tests and byte-for-byte replay rely on).

#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout, Unaligned};

use crate::DecodeError;

/// Up to `N` bytes of UTF-8.
///
/// Both fields are byte arrays (the length is a little-endian `u32` on the wire): zerocopy
/// derives `IntoBytes` for a generic struct only when every field is `Unaligned`, so `Text`
/// has alignment 1. The structs that hold it are checked for padding by their own derives,
/// which is where `N` must keep the next field aligned (every capacity here is a multiple of 4).
#[derive(Clone, Copy, PartialEq, Eq, FromBytes, IntoBytes, KnownLayout, Immutable, Unaligned)]
#[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
#[repr(C)]
pub struct Text<const N: usize> {
    /// Bytes used, at most `N`, as a little-endian `u32` (see [`Text::raw_len`]).
    pub len: [u8; 4],
    /// The UTF-8 bytes, then zeros.
    pub bytes: [u8; N],
}

/// Text longer than its field's capacity.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("text of {len} bytes does not fit in {cap} bytes")]
pub struct TextTooLong {
    pub len: usize,
    pub cap: usize,
}

impl<const N: usize> Text<N> {
    /// The capacity in bytes.
    pub const CAPACITY: usize = N;

    /// Empty text.
    pub const fn empty() -> Self {
        Self {
            len: [0; 4],
            bytes: [0; N],
        }
    }

    /// The length field as written, which may exceed `N` in bytes that failed validation.
    pub const fn raw_len(&self) -> u32 {
        u32::from_le_bytes(self.len)
    }

    /// Text holding `s`, or an error when it does not fit.
    pub fn new(s: &str) -> Result<Self, TextTooLong> {
        let mut t = Self::empty();
        t.set(s)?;
        Ok(t)
    }

    /// Replaces the content with `s` (zeroing the rest), or errors and leaves it unchanged.
    pub fn set(&mut self, s: &str) -> Result<(), TextTooLong> {
        let b = s.as_bytes();
        if b.len() > N {
            return Err(TextTooLong {
                len: b.len(),
                cap: N,
            });
        }
        self.bytes[..b.len()].copy_from_slice(b);
        self.bytes[b.len()..].fill(0);
        // Fits: b.len() <= N, and capacities are far below u32::MAX.
        self.len = (b.len() as u32).to_le_bytes();
        Ok(())
    }

    /// The longest prefix of `s` that fits on a character boundary (for utterances that the
    /// encoder would truncate anyway); returns whether anything was cut.
    pub fn set_truncated(&mut self, s: &str) -> bool {
        let mut end = s.len().min(N);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        // `end` is a char boundary within capacity, so this cannot fail.
        let _ = self.set(&s[..end]);
        end < s.len()
    }

    /// The text. On a value that failed validation this is the valid UTF-8 prefix.
    pub fn as_str(&self) -> &str {
        let n = self.len();
        match core::str::from_utf8(&self.bytes[..n]) {
            Ok(s) => s,
            Err(e) => core::str::from_utf8(&self.bytes[..e.valid_up_to()]).unwrap_or(""),
        }
    }

    /// Bytes in use.
    pub fn len(&self) -> usize {
        (self.raw_len() as usize).min(N)
    }

    /// Whether the text is empty.
    pub fn is_empty(&self) -> bool {
        self.raw_len() == 0
    }

    /// Length within capacity, UTF-8, zeros past the length.
    pub fn validate(&self, field: &'static str) -> Result<(), DecodeError> {
        let n = self.raw_len() as usize;
        if n > N {
            return Err(DecodeError::Length {
                field,
                len: u64::from(self.raw_len()),
                cap: N as u64,
            });
        }
        core::str::from_utf8(&self.bytes[..n])
            .map_err(|source| DecodeError::Utf8 { field, source })?;
        if self.bytes[n..].iter().any(|&b| b != 0) {
            return Err(DecodeError::NonZeroPadding { field });
        }
        Ok(())
    }

    /// Like [`Text::validate`], and not empty.
    pub fn validate_nonempty(&self, field: &'static str) -> Result<(), DecodeError> {
        self.validate(field)?;
        if self.raw_len() == 0 {
            return Err(DecodeError::Empty { field });
        }
        Ok(())
    }
}

impl<const N: usize> Default for Text<N> {
    fn default() -> Self {
        Self::empty()
    }
}

impl<const N: usize> core::fmt::Debug for Text<N> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        core::fmt::Debug::fmt(self.as_str(), f)
    }
}
