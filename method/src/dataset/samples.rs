//! The referential-gesture challenge's sample table (CSV), read for its `peak_frame`: the
//! gesture's hold frame where the annotation records have none.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, DataErrorKind, Location};

/// One row of the sample table, with the columns of the public release.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleRow {
    pub sample_id: String,
    pub recording_id: String,
    pub room_id: String,
    pub object_id: String,
    /// 0 left, 1 right.
    pub hand: u8,
    /// The peak of the stroke, in frames from the clip's start.
    pub peak_frame: u64,
    pub clip_length: u64,
    pub target_pelvis_x: f64,
    pub target_pelvis_y: f64,
    pub target_pelvis_z: f64,
    pub target_world_x: f64,
    pub target_world_y: f64,
    pub target_world_z: f64,
    pub alignment_score: f64,
    pub alignment_angle_deg: f64,
    pub global_recording_start_frame: u64,
    pub global_recording_end_frame: u64,
}

impl SampleRow {
    /// The peak frame in frames of the whole recording.
    pub fn global_peak_frame(&self) -> u64 {
        self.global_recording_start_frame + self.peak_frame
    }
}

/// Reads and validates the sample table.
pub fn read_sample_table(path: &Path) -> Result<Vec<SampleRow>, DataError> {
    let mut reader = csv::Reader::from_path(path)
        .map_err(|e| DataError::file(path, DataErrorKind::Csv(e.to_string())))?;
    let mut rows = Vec::new();
    for (i, row) in reader.deserialize::<SampleRow>().enumerate() {
        let name = format!("at row {}", i + 1);
        let row = row.map_err(|e| {
            DataError::new(
                path,
                Location::record(&name),
                DataErrorKind::Csv(e.to_string()),
            )
        })?;
        if row.hand > 1 {
            return Err(DataError::field(
                path,
                &name,
                "hand",
                DataErrorKind::Invalid(format!("{} is not 0 (left) or 1 (right)", row.hand)),
            ));
        }
        if row.global_recording_end_frame < row.global_recording_start_frame {
            return Err(DataError::field(
                path,
                &name,
                "global_recording_end_frame",
                DataErrorKind::Invalid("ends before the clip starts".into()),
            ));
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Writes a sample table.
pub fn write_sample_table(path: &Path, rows: &[SampleRow]) -> Result<(), csv::Error> {
    let mut w = csv::Writer::from_path(path)?;
    for r in rows {
        w.serialize(r)?;
    }
    w.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const HEADER: &str = "sample_id,recording_id,room_id,object_id,hand,peak_frame,clip_length,target_pelvis_x,target_pelvis_y,target_pelvis_z,target_world_x,target_world_y,target_world_z,alignment_score,alignment_angle_deg,global_recording_start_frame,global_recording_end_frame\n";

    #[test]
    fn reads_rows_and_global_peak() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("samples.csv");
        std::fs::write(&path, format!("{HEADER}s1,hsi_1_0101_209_001,FloorPlan209,Sofa_1,1,12,40,0.1,0.2,0.3,1,2,3,0.9,4.5,100,140\n")).unwrap();
        let rows = read_sample_table(&path).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].global_peak_frame(), 112);
    }

    #[test]
    fn bad_hand_names_row_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("samples.csv");
        std::fs::write(
            &path,
            format!("{HEADER}s1,r,FloorPlan209,Sofa_1,2,12,40,0,0,0,0,0,0,0,0,100,140\n"),
        )
        .unwrap();
        let e = read_sample_table(&path).unwrap_err();
        assert!(
            e.to_string().contains("record at row 1: field `hand`"),
            "{e}"
        );
    }

    #[test]
    fn non_numeric_cell_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("samples.csv");
        std::fs::write(
            &path,
            format!("{HEADER}s1,r,FloorPlan209,Sofa_1,1,twelve,40,0,0,0,0,0,0,0,0,100,140\n"),
        )
        .unwrap();
        assert!(
            read_sample_table(&path)
                .unwrap_err()
                .to_string()
                .contains("samples.csv: record at row 1")
        );
    }
}
