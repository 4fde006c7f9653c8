//! Motion arrays: `.npy` float32 `(T, J, 3)` joint positions in metres, in the project frame.

use std::path::Path;

use crate::error::{DataError, DataErrorKind};
use crate::geometry::Vec3;

/// One recording's joint positions, frame-major: `data[(t * joints + j) * 3 + axis]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    pub fps: f64,
    pub joints: usize,
    /// Frames of the recording so far: the valid frame indices are `first..frames`.
    pub frames: usize,
    /// The first frame `data` holds: 0 for a whole recording. A live stage keeps a bounded
    /// window of an open-ended session and drops the frames before it, while frame indices
    /// (and so every window the features read) stay those of the session.
    pub first: usize,
    pub data: Samples,
}

/// A motion array's values: in memory, or mapped from the `.npy` file they were read from.
///
/// Mapped, the processes that read one dataset (both replays, the scorer, `eval`) share the
/// page cache instead of each copying hundreds of megabytes at start-up. Reads are plain
/// slices either way; the first mutable access copies a mapped array into memory.
///
/// A mapped file must not be truncated while it is mapped: the next read of the lost pages is
/// a `SIGBUS`, as with any mapped file (candle maps its weights the same way). A dataset is
/// read-only while a pipeline replays it.
pub struct Samples {
    repr: Repr,
}

enum Repr {
    Owned(Vec<f32>),
    Mapped {
        /// Keeps the mapping alive as long as `ptr` is read.
        _map: std::sync::Arc<memmap2::Mmap>,
        ptr: *const f32,
        len: usize,
    },
}

// SAFETY: a mapped array is read-only and owned by its `Arc`'d mapping, which is `Send` and
// `Sync`; `ptr` points into it and is only read.
unsafe impl Send for Samples {}
// SAFETY: as for `Send`: shared references only read the mapping.
unsafe impl Sync for Samples {}

impl Samples {
    /// Maps `len` floats at byte `offset` of `file` if the host reads `<f4` natively and the
    /// offset is aligned for `f32` (npy pads its header to 64 bytes); `None` otherwise.
    fn map(file: &std::fs::File, offset: u64, len: usize) -> Option<Self> {
        if cfg!(target_endian = "big") || !offset.is_multiple_of(std::mem::align_of::<f32>() as u64)
        {
            return None;
        }
        // SAFETY: the mapping is read-only and kept alive by the `Arc` beside the pointer into
        // it; the file being changed under it is the caller's contract (see the type's doc).
        let map = unsafe { memmap2::Mmap::map(file) }.ok()?;
        let start = usize::try_from(offset).ok()?;
        let bytes = map.get(start..start.checked_add(len.checked_mul(4)?)?)?;
        // Page-aligned mapping plus an aligned offset: the pointer is aligned for `f32`.
        let ptr = bytes.as_ptr().cast::<f32>();
        if !ptr.is_aligned() {
            return None;
        }
        Some(Self {
            repr: Repr::Mapped {
                _map: std::sync::Arc::new(map),
                ptr,
                len,
            },
        })
    }

    /// Whether the values are mapped from their file (not copied into memory).
    pub fn is_mapped(&self) -> bool {
        matches!(self.repr, Repr::Mapped { .. })
    }

    /// The values as a growable vector, copied out of the mapping the first time.
    pub fn to_mut(&mut self) -> &mut Vec<f32> {
        if let Repr::Mapped { .. } = self.repr {
            self.repr = Repr::Owned(self.to_vec());
        }
        match &mut self.repr {
            Repr::Owned(v) => v,
            Repr::Mapped { .. } => unreachable!("copied into memory just above"),
        }
    }
}

impl std::ops::Deref for Samples {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        match &self.repr {
            Repr::Owned(v) => v,
            // SAFETY: `ptr` and `len` were checked against the mapping (in bounds, aligned) when
            // it was made, and the mapping lives as long as `self`.
            Repr::Mapped { ptr, len, .. } => unsafe { std::slice::from_raw_parts(*ptr, *len) },
        }
    }
}

impl std::ops::DerefMut for Samples {
    fn deref_mut(&mut self) -> &mut [f32] {
        self.to_mut()
    }
}

impl From<Vec<f32>> for Samples {
    fn from(v: Vec<f32>) -> Self {
        Self {
            repr: Repr::Owned(v),
        }
    }
}

impl FromIterator<f32> for Samples {
    fn from_iter<I: IntoIterator<Item = f32>>(iter: I) -> Self {
        iter.into_iter().collect::<Vec<f32>>().into()
    }
}

impl Default for Samples {
    fn default() -> Self {
        Vec::new().into()
    }
}

impl Clone for Samples {
    fn clone(&self) -> Self {
        match &self.repr {
            Repr::Owned(v) => v.clone().into(),
            Repr::Mapped { _map, ptr, len } => Self {
                repr: Repr::Mapped {
                    _map: _map.clone(),
                    ptr: *ptr,
                    len: *len,
                },
            },
        }
    }
}

impl PartialEq for Samples {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

impl std::fmt::Debug for Samples {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Samples({} values, {})",
            self.len(),
            if self.is_mapped() {
                "mapped"
            } else {
                "in memory"
            }
        )
    }
}

impl Motion {
    /// Position of joint `j` at frame `t`. Callers index within `first..frames` and `joints`.
    pub fn joint(&self, t: usize, j: usize) -> Vec3 {
        let i = ((t - self.first) * self.joints + j) * 3;
        Vec3::new(self.data[i], self.data[i + 1], self.data[i + 2])
    }

    /// Duration in seconds.
    pub fn duration(&self) -> f64 {
        self.frames as f64 / self.fps
    }

    /// Reads and validates a motion file: dtype `<f4`, C order, shape `(T, joints, 3)`, the
    /// whole array present, no trailing bytes, every value finite. The array is read straight
    /// mapped from the file where the host can (see [`Samples`]), else read straight into its
    /// buffer: the stages that replay a dataset read hundreds of megabytes of it at start-up.
    pub fn read_npy(path: &Path, joints: usize, fps: f64) -> Result<Self, DataError> {
        use std::io::Read;
        let io = |e| DataError::io(path, e);
        let mut file = std::fs::File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        // Unbuffered, so the file's position after the header is what the header took.
        let mut counted = Counted {
            inner: &mut file,
            read: 0,
        };
        let header = npyz::NpyHeader::from_reader(&mut counted)
            .map_err(|e| DataError::file(path, DataErrorKind::NpyHeader(e.to_string())))?;
        let offset = counted.read;
        let frames = checked_shape(path, &header, joints, len.saturating_sub(offset))?;
        let n = frames * joints * 3;
        let data = match Samples::map(&file, offset, n) {
            Some(mapped) => mapped,
            None => {
                let mut data = vec![0f32; n];
                file.read_exact(zerocopy::IntoBytes::as_mut_bytes(&mut data[..]))
                    .map_err(io)?;
                from_little_endian(&mut data);
                data.into()
            }
        };
        Self::finish(path, data, joints, frames, fps)
    }

    /// [`Motion::read_npy`] on bytes already in memory; `path` only names them in errors.
    pub fn from_npy_bytes(
        path: &Path,
        bytes: &[u8],
        joints: usize,
        fps: f64,
    ) -> Result<Self, DataError> {
        let mut rest: &[u8] = bytes;
        let header = npyz::NpyHeader::from_reader(&mut rest)
            .map_err(|e| DataError::file(path, DataErrorKind::NpyHeader(e.to_string())))?;
        let frames = checked_shape(path, &header, joints, rest.len() as u64)?;
        let data: Vec<f32> = rest
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Self::finish(path, data.into(), joints, frames, fps)
    }

    /// Checks that every value is finite.
    fn finish(
        path: &Path,
        data: Samples,
        joints: usize,
        frames: usize,
        fps: f64,
    ) -> Result<Self, DataError> {
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(DataError::file(
                path,
                DataErrorKind::NonFiniteMotion {
                    frame: i / (joints * 3),
                    joint: (i / 3) % joints,
                    axis: i % 3,
                    value: data[i],
                },
            ));
        }
        Ok(Self {
            fps,
            joints,
            frames,
            first: 0,
            data,
        })
    }

    /// Writes the array as `.npy` (`<f4`, C order, `(T, J, 3)`).
    pub fn write_npy(&self, path: &Path) -> std::io::Result<()> {
        if self.first != 0 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "{}: a motion window from frame {} is not a whole recording",
                    path.display(),
                    self.first
                ),
            ));
        }
        let file = std::fs::File::create(path)?;
        use npyz::WriterBuilder;
        let mut writer = npyz::WriteOptions::<f32>::new()
            .default_dtype()
            .shape(&[self.frames as u64, self.joints as u64, 3])
            .writer(std::io::BufWriter::new(file))
            .begin_nd()?;
        writer.extend(self.data.iter().copied())?;
        writer.finish()
    }
}

/// The frame count of a motion header with `found` data bytes after it: dtype `<f4`, C order,
/// shape `(T, joints, 3)`, exactly `T * joints * 12` bytes.
fn checked_shape(
    path: &Path,
    header: &npyz::NpyHeader,
    joints: usize,
    found: u64,
) -> Result<usize, DataError> {
    let err = |kind| DataError::file(path, kind);
    let dtype_str = header.dtype().descr();
    if dtype_str != "'<f4'" {
        return Err(err(DataErrorKind::NpyDtype {
            found: dtype_str.trim_matches('\'').to_string(),
        }));
    }
    if header.order() == npyz::Order::Fortran {
        return Err(err(DataErrorKind::NpyFortranOrder));
    }
    let shape = header.shape().to_vec();
    if shape.len() != 3 || shape[1] != joints as u64 || shape[2] != 3 {
        return Err(err(DataErrorKind::NpyShape {
            found: shape,
            joints,
        }));
    }
    let frames = shape[0];
    let expected = frames
        .checked_mul(joints as u64 * 3 * 4)
        .ok_or_else(|| err(DataErrorKind::NpyHeader("array size overflows".into())))?;
    if found < expected {
        return Err(err(DataErrorKind::NpyTruncated { expected, found }));
    }
    if found > expected {
        return Err(err(DataErrorKind::NpyTrailing(found - expected)));
    }
    usize::try_from(frames)
        .map_err(|_| err(DataErrorKind::NpyHeader("array size overflows".into())))
}

/// `<f4` values read as bytes into native floats: nothing to do on a little-endian host.
fn from_little_endian(data: &mut [f32]) {
    if cfg!(target_endian = "big") {
        for v in data {
            *v = f32::from_bits(v.to_bits().swap_bytes());
        }
    }
}

/// A reader that counts what it gave.
struct Counted<'a, R> {
    inner: &'a mut R,
    read: u64,
}

impl<R: std::io::Read> std::io::Read for Counted<'_, R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.read += n as u64;
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn sample(frames: usize, joints: usize) -> Motion {
        let data = (0..frames * joints * 3).map(|i| i as f32 * 0.01).collect();
        Motion {
            fps: 30.0,
            joints,
            frames,
            first: 0,
            data,
        }
    }

    fn written(m: &Motion) -> (tempfile::TempDir, std::path::PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.npy");
        m.write_npy(&path).unwrap();
        (dir, path)
    }

    #[test]
    fn round_trips() {
        let m = sample(7, 55);
        let (_d, path) = written(&m);
        assert_eq!(Motion::read_npy(&path, 55, 30.0).unwrap(), m);
    }

    #[test]
    fn truncated_array_names_the_sizes() {
        let (_d, path) = written(&sample(7, 22));
        let bytes = std::fs::read(&path).unwrap();
        let e = Motion::from_npy_bytes(&path, &bytes[..bytes.len() - 10], 22, 30.0).unwrap_err();
        assert!(matches!(e.kind, DataErrorKind::NpyTruncated { .. }), "{e}");
        assert!(e.to_string().contains("m.npy"), "{e}");
    }

    /// The file reader (which reads the array straight into its buffer) refuses a short or a
    /// long file as the bytes reader does, and reads what it reads.
    #[test]
    fn the_file_reader_checks_sizes_and_agrees_with_the_bytes_reader() {
        let m = sample(6, 22);
        let (_d, path) = written(&m);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            Motion::from_npy_bytes(&path, &bytes, 22, 30.0).unwrap(),
            Motion::read_npy(&path, 22, 30.0).unwrap()
        );
        std::fs::write(&path, &bytes[..bytes.len() - 6]).unwrap();
        let e = Motion::read_npy(&path, 22, 30.0).unwrap_err();
        assert!(
            matches!(e.kind, DataErrorKind::NpyTruncated { expected, found } if expected == found + 6),
            "{e}"
        );
        let mut long = bytes.clone();
        long.extend_from_slice(&[0u8; 5]);
        std::fs::write(&path, &long).unwrap();
        let e = Motion::read_npy(&path, 22, 30.0).unwrap_err();
        assert!(matches!(e.kind, DataErrorKind::NpyTrailing(5)), "{e}");
        std::fs::write(&path, &bytes[..20]).unwrap();
        let e = Motion::read_npy(&path, 22, 30.0).unwrap_err();
        assert!(matches!(e.kind, DataErrorKind::NpyHeader(_)), "{e}");
    }

    /// A file is mapped, not copied; a clone shares the mapping; the first write copies it
    /// into memory and leaves the file as it was.
    #[test]
    fn a_motion_file_is_mapped_and_copied_on_its_first_write() {
        let m = sample(5, 22);
        let (_d, path) = written(&m);
        let mut read = Motion::read_npy(&path, 22, 30.0).unwrap();
        assert!(read.data.is_mapped(), "{:?}", read.data);
        let shared = read.clone();
        assert!(shared.data.is_mapped());
        read.data[7] = -1.0;
        assert!(!read.data.is_mapped());
        assert_eq!(read.data[7], -1.0);
        assert_eq!(shared, m, "the mapping is unchanged");
        assert_eq!(
            Motion::read_npy(&path, 22, 30.0).unwrap(),
            m,
            "and so is the file"
        );
    }

    #[test]
    fn wrong_joint_count_is_rejected() {
        let (_d, path) = written(&sample(4, 22));
        let e = Motion::read_npy(&path, 55, 30.0).unwrap_err();
        assert!(matches!(e.kind, DataErrorKind::NpyShape { .. }), "{e}");
        assert!(e.to_string().contains("expected (T, 55, 3)"), "{e}");
    }

    #[test]
    fn wrong_dtype_is_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f8.npy");
        use npyz::WriterBuilder;
        let file = std::fs::File::create(&path).unwrap();
        let mut w = npyz::WriteOptions::<f64>::new()
            .default_dtype()
            .shape(&[3, 22, 3])
            .writer(file)
            .begin_nd()
            .unwrap();
        w.extend(vec![0.0f64; 3 * 22 * 3]).unwrap();
        w.finish().unwrap();
        let e = Motion::read_npy(&path, 22, 30.0).unwrap_err();
        assert!(
            matches!(e.kind, DataErrorKind::NpyDtype { ref found } if found == "<f8"),
            "{e}"
        );
    }

    #[test]
    fn nan_is_located() {
        let mut m = sample(5, 22);
        m.data[(3 * 22 + 21) * 3 + 1] = f32::NAN;
        let (_d, path) = written(&m);
        let e = Motion::read_npy(&path, 22, 30.0).unwrap_err();
        assert!(
            matches!(
                e.kind,
                DataErrorKind::NonFiniteMotion {
                    frame: 3,
                    joint: 21,
                    axis: 1,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let path = Path::new("garbage.npy");
        for bytes in [&b""[..], b"\x93NUMPY", b"hello world, not an array at all"] {
            assert!(Motion::from_npy_bytes(path, bytes, 55, 30.0).is_err());
        }
    }
}
