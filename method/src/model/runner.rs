//! Training a bundle (every configuration, every leave-one-room-out fold, optionally all rooms)
//! and evaluating a bundle on a dataset. `poserefer train`, `eval` and `reproduce` are thin
//! layers over these.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::bundle::{self, BundleError, ConfigEntry, DataInfo, Manifest, ModelChoice, ModelEntry};
use super::config::{CategoryEmbedding, ModelConfig, ModelKind, TrainingConfig};
use super::net::{Mode, TEXT_DIM};
use super::prepare::{Prepared, TextEmbedder};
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
    #[error("{config}: the bundle has no {what} (it has: {has})")]
    NoChosenModel {
        config: String,
        what: String,
        has: String,
    },
    #[error(
        "{config}: its {pathway} pathway's learned category table has no row for {n} categor{plural} of the dataset: {list}",
        n = categories.len(),
        plural = if categories.len() == 1 { "y" } else { "ies" },
        list = quoted(categories)
    )]
    UnseenCategories {
        config: String,
        pathway: &'static str,
        categories: Vec<String>,
    },
    #[error("the categories of the data are not aligned to the bundle's (align_categories first)")]
    NotAligned,
    #[error("embedding category names: {0}")]
    Embedding(String),
}

fn quoted(names: &[String]) -> String {
    names
        .iter()
        .map(|c| format!("{c:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

impl From<BundleError> for RunError {
    fn from(e: BundleError) -> Self {
        RunError::Bundle(Box::new(e))
    }
}

/// A unit of training work: one configuration, one fold, of one bundle.
#[derive(Debug, Clone)]
struct Job {
    /// Which request (bundle) it belongs to.
    request: usize,
    config: ModelConfig,
    held_out: Option<usize>,
    /// Optimiser steps.
    steps: usize,
}

impl Job {
    /// What the job costs, in text-pathway steps: a pose pathway's step costs about four of
    /// the text pathway's (docs/PERFORMANCE.md: 0.41-0.60 s against 0.13-0.14 s an epoch).
    fn cost(&self) -> usize {
        let pose = if self.config.uses_pose() { 4 } else { 0 };
        let text = usize::from(self.config.uses_text());
        self.steps * (pose + text).max(1)
    }
}

/// What to train into a bundle.
pub struct TrainRequest<'a> {
    pub prep: &'a Prepared,
    pub configs: &'a [ModelConfig],
    pub training: &'a TrainingConfig,
    pub seed: u64,
    /// Also train a model on every room (for deployment on other data).
    pub all_rooms: bool,
    /// Configurations that get the model on every room even without `all_rooms` (what
    /// `reproduce` checks on real records).
    pub all_rooms_for: &'a [String],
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
/// seed and writes the bundle (see [`train_bundles`]).
pub fn train_bundle(req: &TrainRequest<'_>) -> Result<Manifest, RunError> {
    let mut out = train_bundles(std::slice::from_ref(req), req.progress)?;
    out.pop().ok_or_else(|| {
        RunError::Bundle(Box::new(BundleError::Format {
            path: req.out.to_path_buf(),
            message: "no bundle was trained".into(),
        }))
    })
}

/// Trains the bundles of several requests (seeds) as one pool of jobs, one (configuration,
/// fold) job per core, and writes each bundle. Jobs are taken longest first (greedy list
/// scheduling), so both cores stay busy to the end instead of idling at the tail of each
/// bundle; each job is deterministic on its own (its seed and data alone), so the bundles do
/// not depend on the number of threads or the order. `progress` gets (steps done, steps in
/// all) over every request.
pub fn train_bundles(
    reqs: &[TrainRequest<'_>],
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
) -> Result<Vec<Manifest>, RunError> {
    let mut jobs = Vec::new();
    for (r, req) in reqs.iter().enumerate() {
        let prep = req.prep;
        let steps = |held_out: Option<usize>| {
            let idx = train_indices(prep, held_out);
            train::epoch_batches(
                prep,
                &idx,
                req.training.batch,
                &mut super::net::Rng64::new(0),
            )
            .len()
                * req.training.epochs
        };
        for c in req.configs {
            if c.kind == ModelKind::Random {
                continue;
            }
            let mut folds: Vec<Option<usize>> = (0..prep.rooms.len()).map(Some).collect();
            if req.all_rooms || req.all_rooms_for.contains(&c.name) {
                folds.push(None);
            }
            for held_out in folds {
                jobs.push(Job {
                    request: r,
                    config: c.clone(),
                    held_out,
                    steps: steps(held_out),
                });
            }
        }
    }
    let total: usize = jobs.iter().map(|j| j.steps).sum();
    // Longest first; ties in the order above.
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(jobs[i].cost()));
    let done = AtomicUsize::new(0);
    let run_job = |job: &Job| -> Result<(usize, ModelConfig, ModelEntry), RunError> {
        let req = &reqs[job.request];
        let (prep, tc, out) = (req.prep, req.training, req.out);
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
        let model_seed = req
            .seed
            .wrapping_mul(1000)
            .wrapping_add(job.held_out.map_or(999, |r| r as u64));
        let model = train::train(prep, &job.config, tc, &idx, model_seed, Some(&tick)).map_err(
            |source| RunError::Train {
                config: job.config.name.clone(),
                fold: fold.clone(),
                source: Box::new(source),
            },
        )?;
        let dir = match job.held_out {
            Some(r) => format!("{}/fold-{}", job.config.name, prep.rooms[r].room_id),
            None => format!("{}/all", job.config.name),
        };
        let parts = bundle::save_model(&model, &out.join(&dir))?;
        Ok((
            job.request,
            job.config.clone(),
            ModelEntry {
                held_out: job.held_out.map(|r| prep.rooms[r].room_id.clone()),
                dir,
                parts,
            },
        ))
    };
    let mut results: Vec<(usize, (usize, ModelConfig, ModelEntry))> = Vec::new();
    for (i, r) in order.iter().zip(in_pool(&order, |&i| run_job(&jobs[i]))) {
        results.push((*i, r?));
    }
    // Back in the order of the jobs (configuration, then fold), whatever order they ran in.
    results.sort_by_key(|(i, _)| *i);
    let results: Vec<(usize, ModelConfig, ModelEntry)> =
        results.into_iter().map(|(_, r)| r).collect();
    let mut manifests = Vec::new();
    for (r, req) in reqs.iter().enumerate() {
        let mut map: BTreeMap<String, ConfigEntry> = BTreeMap::new();
        for c in req.configs {
            map.insert(
                c.name.clone(),
                ConfigEntry {
                    config: c.clone(),
                    models: Vec::new(),
                },
            );
        }
        for (_, c, e) in results.iter().filter(|(q, _, _)| *q == r) {
            if let Some(entry) = map.get_mut(&c.name) {
                entry.models.push(e.clone());
            }
        }
        let mut manifest = Manifest {
            format: bundle::FORMAT.into(),
            bundle_id: String::new(),
            seed: req.seed,
            training: req.training.clone(),
            data: req.data.clone(),
            minilm_sha256: req.minilm_sha256.into(),
            code_version: crate::CODE_VERSION.into(),
            categories: req.prep.categories.clone(),
            configs: map,
        };
        manifest.seal();
        manifest.write(req.out)?;
        manifests.push(manifest);
    }
    Ok(manifests)
}

/// Runs `f` on every item with one worker per core: each worker takes the next item in order
/// when it is done with one (greedy list scheduling, where rayon's splitting would hand each
/// thread half of the list up front). The results come in the order of `items`.
pub fn in_pool<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let workers = std::thread::available_parallelism()
        .map_or(1, usize::from)
        .min(items.len().max(1));
    let next = AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<R>>> =
        items.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let r = f(item);
                    if let Ok(mut slot) = slots[i].lock() {
                        *slot = Some(r);
                    }
                }
            });
        }
    });
    slots
        .into_iter()
        .filter_map(|m| m.into_inner().ok().flatten())
        .collect()
}

fn train_indices(prep: &Prepared, held_out: Option<usize>) -> Vec<usize> {
    (0..prep.samples.len())
        .filter(|&i| Some(prep.samples[i].room) != held_out)
        .collect()
}

/// Rewrites a prepared dataset's category indices onto a bundle's vocabulary, followed by the
/// dataset's categories the bundle never saw (sorted), which it returns. `categories` and
/// `category_vectors` become that list and the MiniLM vectors of its names, from `embedder`
/// (the on-disk cache: a name is embedded on first sight, as the stand-in's were).
pub fn align_categories(
    prep: &mut Prepared,
    categories: &[String],
    embedder: &dyn TextEmbedder,
) -> Result<Vec<String>, RunError> {
    let old = prep.categories.clone();
    let unseen: Vec<String> = old
        .iter()
        .filter(|c| !categories.contains(c))
        .cloned()
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let aligned: Vec<String> = categories.iter().chain(&unseen).cloned().collect();
    for room in &mut prep.rooms {
        for c in &mut room.candidate_categories {
            let name = &old[*c as usize];
            // Every name of `old` is in `aligned` by construction.
            *c = aligned.iter().position(|x| x == name).unwrap_or(0) as u32;
        }
    }
    let names: Vec<&str> = aligned.iter().map(String::as_str).collect();
    prep.category_vectors = embedder
        .embed(&names)
        .map_err(RunError::Embedding)?
        .concat();
    prep.categories = aligned;
    Ok(unseen)
}

/// How [`evaluate_with`] scores a configuration.
#[derive(Debug, Clone)]
pub struct Scoring {
    /// Which model scores the references.
    pub model: ModelChoice,
    /// Score categories the bundle never saw with a learned table's fallback (the mean of its
    /// rows); without, a pathway with a learned table refuses them.
    pub unseen_fallback: bool,
}

/// The pathways that score under `mode`, with their kind of category table.
fn scoring_pathways(config: &ModelConfig, mode: Mode) -> Vec<(&'static str, CategoryEmbedding)> {
    let pose = config.uses_pose() && mode != Mode::TextOnly;
    let text = config.uses_text() && mode != Mode::PoseOnly;
    let mut out = Vec::new();
    if let (true, Some(p)) = (pose, config.pose) {
        out.push(("pose", p.category));
    }
    if let (true, Some(t)) = (text, config.text) {
        out.push(("text", t.category));
    }
    out
}

/// Whether `config` scored under `mode` uses the pose pathway (and so needs motion).
pub fn needs_motion(config: &ModelConfig, mode: Mode) -> bool {
    scoring_pathways(config, mode)
        .iter()
        .any(|(p, _)| *p == "pose")
}

/// The pathways of `config` under `mode` that score categories the bundle never saw with the
/// learned-table fallback (empty when there are none, or the pathways' tables are frozen).
pub fn fallback_pathways(config: &ModelConfig, mode: Mode, unseen: &[String]) -> Vec<&'static str> {
    if unseen.is_empty() {
        return Vec::new();
    }
    scoring_pathways(config, mode)
        .into_iter()
        .filter(|(_, c)| *c == CategoryEmbedding::Learned16)
        .map(|(p, _)| p)
        .collect()
}

/// A bundle's scores for the samples of a prepared dataset aligned by [`align_categories`],
/// each by the model `scoring.model` names: every sample, except that a configuration scoring
/// with its pose pathway scores only those with motion (the others are what the full validity
/// filter drops as `no_motion`). Categories the bundle never saw get rows in each
/// model's tables: the MiniLM vectors of their names in a frozen table; in a learned table the
/// fallback, which a scoring pathway uses only with `scoring.unseen_fallback` (else the
/// configuration is refused, with every missing category of the scored references' rooms).
pub fn evaluate_with(
    bundle_dir: &Path,
    manifest: &Manifest,
    prep: &Prepared,
    config: &str,
    mode: Mode,
    scoring: &Scoring,
) -> Result<Vec<Scored>, RunError> {
    let entry = manifest.config_entry(config)?;
    let n = manifest.categories.len();
    if prep.categories.get(..n) != Some(manifest.categories.as_slice())
        || prep.category_vectors.len() != prep.categories.len() * TEXT_DIM
    {
        return Err(RunError::NotAligned);
    }
    let unseen = &prep.categories[n..];
    // The pose pathway scores only the references with motion.
    let needs = needs_motion(&entry.config, mode);
    let indices: Vec<usize> = (0..prep.samples.len())
        .filter(|&i| !needs || prep.samples[i].has_motion)
        .collect();
    // The unseen categories a scored reference's room holds (the others need no row).
    let met: std::collections::BTreeSet<usize> = indices
        .iter()
        .flat_map(|&i| prep.rooms[prep.samples[i].room].candidate_categories.iter())
        .map(|&c| c as usize)
        .filter(|&c| c >= n)
        .collect();
    if let Some(pathway) = fallback_pathways(&entry.config, mode, unseen).first()
        && !scoring.unseen_fallback
        && !met.is_empty()
    {
        return Err(RunError::UnseenCategories {
            config: config.into(),
            pathway,
            categories: met.iter().map(|&c| prep.categories[c].clone()).collect(),
        });
    }
    let extra = candle_core::Tensor::from_slice(
        &prep.category_vectors[n * TEXT_DIM..],
        (unseen.len(), TEXT_DIM),
        &candle_core::Device::Cpu,
    )
    .map_err(|source| RunError::Score {
        config: config.into(),
        source: Box::new(source),
    })?;
    let has = || {
        entry
            .models
            .iter()
            .map(|m| m.held_out.as_deref().unwrap_or("all"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let pick = |room: &str| -> Result<&ModelEntry, RunError> {
        manifest
            .model_by(config, room, &scoring.model)
            .ok_or_else(|| RunError::NoChosenModel {
                config: config.into(),
                what: match &scoring.model {
                    ModelChoice::Loro => format!("fold that held out room {room}"),
                    ModelChoice::All => {
                        "model trained on every room (train with --folds all)".into()
                    }
                    ModelChoice::Fold(r) => format!("fold that held out room {r}"),
                },
                has: format!("models held out: {}", has()),
            })
    };
    score_by(
        bundle_dir,
        manifest,
        prep,
        &indices,
        config,
        mode,
        pick,
        Some(&extra),
    )
}

/// A bundle's scores for every sample of a prepared dataset whose categories are the bundle's:
/// each reference scored by the fold model that never saw its room, else the fold named, else
/// the all-rooms model (the stages' rule). `poserefer eval` uses [`evaluate_with`].
pub fn evaluate(
    bundle_dir: &Path,
    manifest: &Manifest,
    prep: &Prepared,
    config: &str,
    mode: Mode,
    fold: Option<&str>,
) -> Result<Vec<Scored>, RunError> {
    let pick = |room: &str| -> Result<&ModelEntry, RunError> {
        manifest
            .model_for(config, room, fold)
            .ok_or_else(|| RunError::NoModel {
                reference: String::new(),
                room: room.into(),
            })
    };
    let all: Vec<usize> = (0..prep.samples.len()).collect();
    score_by(bundle_dir, manifest, prep, &all, config, mode, pick, None)
}

/// Scores the samples `indices` with the model `pick` gives for each one's room; `extra`: rows
/// to append to each model's category tables (categories the bundle never saw).
#[allow(clippy::too_many_arguments)]
fn score_by<'m>(
    bundle_dir: &Path,
    manifest: &'m Manifest,
    prep: &Prepared,
    indices: &[usize],
    config: &str,
    mode: Mode,
    pick: impl Fn(&str) -> Result<&'m ModelEntry, RunError>,
    extra: Option<&candle_core::Tensor>,
) -> Result<Vec<Scored>, RunError> {
    let entry = manifest.config_entry(config)?;
    if entry.config.kind == ModelKind::Random {
        // Chance has no model: every candidate scores the same.
        return Ok(indices
            .iter()
            .map(|&i| Scored {
                sample: i,
                scores: vec![0.0; prep.candidates(&prep.samples[i])],
                alpha: None,
            })
            .collect());
    }
    let mut by_model: BTreeMap<String, (ModelEntry, Vec<usize>)> = BTreeMap::new();
    for &i in indices {
        let s = &prep.samples[i];
        let room = &prep.rooms[s.room].room_id;
        let m = pick(room).map_err(|e| match e {
            RunError::NoModel { room, .. } => RunError::NoModel {
                reference: s.reference_id.clone(),
                room,
            },
            e => e,
        })?;
        by_model
            .entry(m.dir.clone())
            .or_insert_with(|| (m.clone(), Vec::new()))
            .1
            .push(i);
    }
    let score_err = |source| RunError::Score {
        config: config.into(),
        source: Box::new(source),
    };
    let mut out = Vec::with_capacity(indices.len());
    for (_, (m, idx)) in by_model {
        let mut model = bundle::load_model(bundle_dir, manifest, &entry.config, &m)?;
        if let Some(extra) = extra {
            model.extend_categories(extra).map_err(score_err)?;
        }
        out.extend(
            // One reference per forward pass, as the stages score: the same arithmetic gives
            // the same bits, so online and offline rankings agree even between tied candidates.
            train::score(&model, prep, &idx, mode, 1).map_err(score_err)?,
        );
    }
    out.sort_by_key(|s| s.sample);
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::model::prepare::PreparedRoom;

    /// Embeds a name as 384 copies of its length, and counts what it embedded.
    struct Lengths(std::cell::RefCell<Vec<String>>);

    impl TextEmbedder for Lengths {
        fn embed(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, String> {
            self.0
                .borrow_mut()
                .extend(texts.iter().map(|t| t.to_string()));
            Ok(texts
                .iter()
                .map(|t| vec![t.len() as f32; TEXT_DIM])
                .collect())
        }
    }

    #[test]
    fn alignment_puts_the_bundles_categories_first_then_the_unseen_with_their_vectors() {
        let mut prep = Prepared {
            categories: vec!["fireplace".into(), "sofa".into(), "teddy bear".into()],
            category_vectors: vec![0.0; 3 * TEXT_DIM],
            rooms: vec![PreparedRoom {
                room_id: "R".into(),
                candidate_ids: vec!["a".into(), "b".into(), "c".into()],
                candidate_categories: vec![2, 1, 0],
            }],
            samples: Vec::new(),
        };
        let bundle = vec!["chair".to_string(), "sofa".to_string()];
        let embedder = Lengths(Default::default());
        let unseen = align_categories(&mut prep, &bundle, &embedder).unwrap();
        assert_eq!(unseen, ["fireplace", "teddy bear"]);
        assert_eq!(
            prep.categories,
            ["chair", "sofa", "fireplace", "teddy bear"]
        );
        // teddy bear, sofa, fireplace
        assert_eq!(prep.rooms[0].candidate_categories, [3, 1, 2]);
        let row = |i: usize| prep.category_vectors[i * TEXT_DIM];
        assert_eq!((row(0), row(2), row(3)), (5.0, 9.0, 10.0));
        assert_eq!(
            embedder.0.borrow().len(),
            4,
            "every name through the embedder"
        );
    }

    #[test]
    fn which_pathways_need_motion_and_a_fallback() {
        let cfg = |n: &str| ModelConfig::shipped(n).unwrap().unwrap();
        assert!(!needs_motion(&cfg("T_minilm"), Mode::TextOnly));
        assert!(needs_motion(&cfg("PT_minilm"), Mode::Fused));
        assert!(!needs_motion(&cfg("PT_minilm"), Mode::TextOnly));
        assert!(!needs_motion(&cfg("Random"), Mode::Fused));
        let unseen = vec!["fireplace".to_string()];
        assert!(fallback_pathways(&cfg("T_minilm"), Mode::TextOnly, &unseen).is_empty());
        assert!(fallback_pathways(&cfg("PT_minilm_both"), Mode::Fused, &unseen).is_empty());
        assert_eq!(
            fallback_pathways(&cfg("PT_minilm"), Mode::Fused, &unseen),
            ["pose"]
        );
        assert!(fallback_pathways(&cfg("PT_minilm"), Mode::TextOnly, &unseen).is_empty());
        assert_eq!(
            fallback_pathways(&cfg("PT"), Mode::Fused, &unseen),
            ["pose", "text"]
        );
        assert!(fallback_pathways(&cfg("PT"), Mode::Fused, &[]).is_empty());
    }
}
