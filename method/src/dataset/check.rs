//! The summary `poserefer data check` prints.

use std::collections::BTreeMap;

use serde::Serialize;

use super::{Dataset, Filtered, RefType};
use crate::gesture::{GestureTiers, Tier};

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RoomSummary {
    pub room_id: String,
    /// Candidate objects (structure excluded).
    pub objects: usize,
}

/// Counts over the references that pass the filter, except `records` and `filtered`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CheckReport {
    pub rooms: Vec<RoomSummary>,
    pub records: usize,
    pub references: usize,
    pub filtered: BTreeMap<String, usize>,
    pub ref_types: BTreeMap<String, usize>,
    /// Empty when the tiers could not be computed (no gesture labels to train on).
    pub tiers: BTreeMap<String, usize>,
    pub fps: f64,
    pub joints: usize,
    /// The gesture classifier's held-out AUCs, where there were labels to train on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gesture: Option<GestureSummary>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct GestureSummary {
    /// Clear pointing against no pointing gesture (what the forest was trained to separate).
    pub auc_clear_vs_none: Option<f64>,
    /// Any pointing, casual too, against no pointing.
    pub auc_pointing_vs_not: Option<f64>,
    /// Where the labels came from (`truth` or `sample_table`).
    pub labels: String,
}

impl CheckReport {
    /// `gesture`: the out-of-fold tiers of the passing references, where they could be computed.
    pub fn new(data: &Dataset, filtered: &Filtered, gesture: Option<&GestureTiers>) -> Self {
        let mut ref_types: BTreeMap<String, usize> = RefType::ALL
            .iter()
            .map(|t| (t.name().to_string(), 0))
            .collect();
        for r in &filtered.references {
            *ref_types
                .entry(data.records[r.record].ref_type.name().to_string())
                .or_default() += 1;
        }
        let mut tier_counts = BTreeMap::new();
        if let Some(g) = gesture {
            for t in Tier::ALL {
                tier_counts.insert(t.name().to_string(), 0);
            }
            for t in &g.tiers {
                *tier_counts.entry(t.name().to_string()).or_default() += 1;
            }
        }
        Self {
            rooms: data
                .rooms
                .iter()
                .map(|r| RoomSummary {
                    room_id: r.room_id.clone(),
                    objects: r.candidates().count(),
                })
                .collect(),
            records: data.records.len(),
            references: filtered.references.len(),
            filtered: filtered
                .dropped
                .iter()
                .map(|(k, v)| (k.name().to_string(), *v))
                .collect(),
            ref_types,
            tiers: tier_counts,
            fps: data.metadata.fps,
            joints: data.metadata.joint_layout.joints(),
            gesture: gesture.map(|g| GestureSummary {
                auc_clear_vs_none: g.auc_clear_vs_none,
                auc_pointing_vs_not: g.auc_pointing_vs_not,
                labels: g.labels.clone(),
            }),
        }
    }
}
