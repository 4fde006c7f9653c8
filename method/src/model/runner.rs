//! Training a bundle (every configuration, every leave-one-room-out fold, optionally all rooms)
//! and evaluating a bundle on a dataset. `poserefer train`, `eval` and `reproduce` are thin
//! layers over these.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;

use super::bundle::{self, BundleError, ConfigEntry, DataInfo, Manifest, ModelEntry};
use super::config::{ModelConfig, ModelKind, TrainingConfig};
use super::net::Mode;
use super::prepare::Prepared;
use super::train::{self, Scored};

/// Errors of training and evaluation runs.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Bundle(Box<BundleError>),
    #[error("training {config} (held out: {fold}): {source}")]
    Train {
        config: String,
        fold: String,
        source: Box<candle_core::Error>,
    },
    #[error("scoring with {config}: {source}")]
    Score {
        config: String,
        source: Box<candle_core::Error>,
    },
    #[error(transparent)]
    UnknownConfig(#[from] super::bundle::UnknownConfig),
    #[error(
        "reference {reference}: the bundle has no model for room {room} and no model trained on every room (name a fold)"
    )]
    NoModel { reference: String, room: String },
    #[error("category {0:?} of the dataset is not in the bundle's vocabulary")]
    UnknownCategory(String),
}

impl From<BundleError> for RunError {
    fn from(e: BundleError) -> Self {
        RunError::Bundle(Box::new(e))
    }
}

/// A unit of training work: one configuration, one fold.
#[derive(Debug, Clone)]
struct Job {
    config: ModelConfig,
    held_out: Option<usize>,
}

/// What to train into a bundle.
pub struct TrainRequest<'a> {
    pub prep: &'a Prepared,
    pub configs: &'a [ModelConfig],
    pub training: &'a TrainingConfig,
    pub seed: u64,
    /// Also train a model on every room (for deployment on other data).
    pub all_rooms: bool,
    pub data: DataInfo,
    pub minilm_sha256: &'a str,
    pub out: &'a Path,
    /// Called with (steps done, steps in all) as training goes.
    pub progress: Option<&'a (dyn Fn(usize, usize) + Sync)>,
}

impl std::fmt::Debug for TrainRequest<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrainRequest")
            .field("seed", &self.seed)
            .field("out", &self.out)
            .finish_non_exhaustive()
    }
}

/// Trains every configuration's fold models (and with `all_rooms` the all-rooms model) for one
/// seed and writes the bundle. Jobs run side by side, one per core; each is deterministic on its
/// own, so the bundle does not depend on the number of threads.
pub fn train_bundle(req: &TrainRequest<'_>) -> Result<Manifest, RunError> {
    let TrainRequest {
        prep,
        configs,
        training: tc,
        seed,
        all_rooms,
        ref data,
        minilm_sha256,
        out,
        progress,
    } = *req;
    let mut jobs = Vec::new();
    for c in configs {
        if c.kind == ModelKind::Random {
            continue;
        }
        for room in 0..prep.rooms.len() {
            jobs.push(Job {
                config: c.clone(),
                held_out: Some(room),
            });
        }
        if all_rooms {
            jobs.push(Job {
                config: c.clone(),
                held_out: None,
            });
        }
    }
    let steps_of = |job: &Job| {
        let idx = train_indices(prep, job.held_out);
        train::epoch_batches(prep, &idx, tc.batch, &mut super::net::Rng64::new(0)).len() * tc.epochs
    };
    let total: usize = jobs.iter().map(steps_of).sum();
    let done = AtomicUsize::new(0);
    let entries = jobs
        .par_iter()
        .map(|job| {
            let idx = train_indices(prep, job.held_out);
            let fold = job
                .held_out
                .map_or("none".to_string(), |r| prep.rooms[r].room_id.clone());
            let tick = |_: usize, _: usize, _: f32| {
                let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                if let Some(p) = progress {
                    p(d, total);
                }
            };
            // Every fold model of a seed starts from its own stream of that seed.
            let model_seed = seed
                .wrapping_mul(1000)
                .wrapping_add(job.held_out.map_or(999, |r| r as u64));
            let model = train::train(prep, &job.config, tc, &idx, model_seed, Some(&tick))
                .map_err(|source| RunError::Train {
                    config: job.config.name.clone(),
                    fold: fold.clone(),
                    source: Box::new(source),
                })?;
            let dir = match job.held_out {
                Some(r) => format!("{}/fold-{}", job.config.name, prep.rooms[r].room_id),
                None => format!("{}/all", job.config.name),
            };
            let parts = bundle::save_model(&model, &out.join(&dir))?;
            Ok((
                job.config.clone(),
                ModelEntry {
                    held_out: job.held_out.map(|r| prep.rooms[r].room_id.clone()),
                    dir,
                    parts,
                },
            ))
        })
        .collect::<Result<Vec<_>, RunError>>()?;
    let mut map: BTreeMap<String, ConfigEntry> = BTreeMap::new();
    for c in configs {
        map.insert(
            c.name.clone(),
            ConfigEntry {
                config: c.clone(),
                models: Vec::new(),
            },
        );
    }
    for (c, e) in entries {
        if let Some(entry) = map.get_mut(&c.name) {
            entry.models.push(e);
        }
    }
    let mut manifest = Manifest {
        format: bundle::FORMAT.into(),
        bundle_id: String::new(),
        seed,
        training: tc.clone(),
        data: data.clone(),
        minilm_sha256: minilm_sha256.into(),
        code_version: crate::CODE_VERSION.into(),
        categories: prep.categories.clone(),
        configs: map,
    };
    manifest.seal();
    manifest.write(out)?;
    Ok(manifest)
}

fn train_indices(prep: &Prepared, held_out: Option<usize>) -> Vec<usize> {
    (0..prep.samples.len())
        .filter(|&i| Some(prep.samples[i].room) != held_out)
        .collect()
}

/// Rewrites a prepared dataset's category indices onto a bundle's vocabulary.
pub fn align_categories(prep: &mut Prepared, categories: &[String]) -> Result<(), RunError> {
    let old = prep.categories.clone();
    for room in &mut prep.rooms {
        for c in &mut room.candidate_categories {
            let name = &old[*c as usize];
            *c = categories
                .iter()
                .position(|x| x == name)
                .ok_or_else(|| RunError::UnknownCategory(name.clone()))? as u32;
        }
    }
    prep.categories = categories.to_vec();
    Ok(())
}

/// A bundle's scores for every sample of a prepared dataset (aligned to the bundle's
/// vocabulary): each reference scored by the fold model that never saw its room, else the
/// fold named, else the all-rooms model.
pub fn evaluate(
    bundle_dir: &Path,
    manifest: &Manifest,
    prep: &Prepared,
    config: &str,
    mode: Mode,
    fold: Option<&str>,
) -> Result<Vec<Scored>, RunError> {
    let entry = manifest.config_entry(config)?;
    if entry.config.kind == ModelKind::Random {
        // Chance has no model: every candidate scores the same.
        return Ok((0..prep.samples.len())
            .map(|i| Scored {
                sample: i,
                scores: vec![0.0; prep.candidates(&prep.samples[i])],
                alpha: None,
            })
            .collect());
    }
    let mut by_model: BTreeMap<String, (ModelEntry, Vec<usize>)> = BTreeMap::new();
    for (i, s) in prep.samples.iter().enumerate() {
        let room = &prep.rooms[s.room].room_id;
        let m = manifest
            .model_for(config, room, fold)
            .ok_or_else(|| RunError::NoModel {
                reference: s.reference_id.clone(),
                room: room.clone(),
            })?;
        by_model
            .entry(m.dir.clone())
            .or_insert_with(|| (m.clone(), Vec::new()))
            .1
            .push(i);
    }
    let mut out = Vec::with_capacity(prep.samples.len());
    for (_, (m, idx)) in by_model {
        let model = bundle::load_model(bundle_dir, manifest, &entry.config, &m)?;
        out.extend(
            // One reference per forward pass, as the stages score: the same arithmetic gives
            // the same bits, so online and offline rankings agree even between tied candidates.
            train::score(&model, prep, &idx, mode, 1).map_err(|source| RunError::Score {
                config: config.into(),
                source: Box::new(source),
            })?,
        );
    }
    out.sort_by_key(|s| s.sample);
    Ok(out)
}
