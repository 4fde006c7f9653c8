//! Motion arrays: `.npy` float32 `(T, J, 3)` joint positions in metres, in the project frame.

use std::path::Path;

use crate::error::{DataError, DataErrorKind};
use crate::geometry::Vec3;

/// One recording's joint positions, frame-major: `data[(t * joints + j) * 3 + axis]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    pub fps: f64,
    pub joints: usize,
    pub frames: usize,
    pub data: Vec<f32>,
}

impl Motion {
    /// Position of joint `j` at frame `t`. Callers index within `frames` and `joints`.
    pub fn joint(&self, t: usize, j: usize) -> Vec3 {
        let i = (t * self.joints + j) * 3;
        Vec3::new(self.data[i], self.data[i + 1], self.data[i + 2])
    }

    /// Duration in seconds.
    pub fn duration(&self) -> f64 {
        self.frames as f64 / self.fps
    }

    /// Reads and validates a motion file: dtype `<f4`, C order, shape `(T, joints, 3)`, the
    /// whole array present, no trailing bytes, every value finite.
    pub fn read_npy(path: &Path, joints: usize, fps: f64) -> Result<Self, DataError> {
        let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
        Self::from_npy_bytes(path, &bytes, joints, fps)
    }

    /// [`Motion::read_npy`] on bytes already in memory; `path` only names them in errors.
    pub fn from_npy_bytes(
        path: &Path,
        bytes: &[u8],
        joints: usize,
        fps: f64,
    ) -> Result<Self, DataError> {
        let err = |kind| DataError::file(path, kind);
        let mut rest: &[u8] = bytes;
        let header = npyz::NpyHeader::from_reader(&mut rest)
            .map_err(|e| err(DataErrorKind::NpyHeader(e.to_string())))?;
        let dtype = header.dtype();
        let dtype_str = dtype.descr();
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
        let found = rest.len() as u64;
        if found < expected {
            return Err(err(DataErrorKind::NpyTruncated { expected, found }));
        }
        if found > expected {
            return Err(err(DataErrorKind::NpyTrailing(found - expected)));
        }
        let data: Vec<f32> = rest
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(err(DataErrorKind::NonFiniteMotion {
                frame: i / (joints * 3),
                joint: (i / 3) % joints,
                axis: i % 3,
                value: data[i],
            }));
        }
        Ok(Self {
            fps,
            joints,
            frames: frames as usize,
            data,
        })
    }

    /// Writes the array as `.npy` (`<f4`, C order, `(T, J, 3)`).
    pub fn write_npy(&self, path: &Path) -> std::io::Result<()> {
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
