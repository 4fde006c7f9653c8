//! Serving one part of a bundle, one reference at a time: what the stages run.
//!
//! A stage loads only its own part (`pose`, `text` or `gate`) of each configuration it serves,
//! for every fold of the bundle, and scores each reference with the fold model that never saw
//! its room (else the fold named, else the all-rooms model), as `poserefer eval` does. The
//! arithmetic is the offline model's own (the same pathway `forward`, the same `znorm` and
//! gate), on a batch of one reference, so the decisions of the processes equal the offline
//! evaluator's.

use std::path::Path;

use candle_core::{DType, Device, Tensor};

use super::bundle::{BundleError, Manifest, ModelEntry};
use super::config::{CategoryEmbedding, GateKind, ModelConfig, ModelKind};
use super::net::{
    Batch, Gate, Mode, POSE_FEATURES, PosePathway, PoseRefer, TEXT_DIM, TextPathway, evidence,
    fuse, masked,
};

/// A part of a model, in its own file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    Pose,
    Text,
    Gate,
}

impl Part {
    pub fn name(self) -> &'static str {
        match self {
            Part::Pose => "pose",
            Part::Text => "text",
            Part::Gate => "gate",
        }
    }
}

/// Errors of serving.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Bundle(#[from] BundleError),
    #[error(transparent)]
    UnknownConfig(#[from] super::bundle::UnknownConfig),
    #[error(
        "config {spec:?}: {found} configurations with a {part} part to serve; this stage serves {min}..={max}"
    )]
    ConfigCount {
        spec: String,
        part: &'static str,
        found: usize,
        min: usize,
        max: usize,
    },
    #[error("configuration {config:?} has no {part} part")]
    NoPart { config: String, part: &'static str },
    #[error(
        "configuration {0:?} gates on the gesture classifier's score, which the pipeline does not carry"
    )]
    GestureGate(String),
    #[error(
        "configuration {config:?}: no model for room {room:?} (and no fold or all-rooms model)"
    )]
    NoModel { config: String, room: String },
    #[error("category {0:?} is not in the bundle's vocabulary")]
    UnknownCategory(String),
    #[error(
        "categories the bundle never saw, for {config:?}, whose {part} pathway learned its category table (only a frozen MiniLM table takes new ones): {categories:?}"
    )]
    UnseenLearned {
        config: String,
        part: &'static str,
        categories: Vec<String>,
    },
    #[error("embedding category names: {0}")]
    Embedding(String),
    #[error("{what}: {got} values, expected {want}")]
    Shape {
        what: &'static str,
        got: usize,
        want: usize,
    },
    #[error("scoring: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// One part of one configuration, for every fold of the bundle.
#[derive(Debug)]
pub struct ServedPart {
    pub config: ModelConfig,
    pub part: Part,
    models: Vec<(ModelEntry, PoseRefer)>,
    znorm_eps: f64,
}

/// Loads `part` of `config` from every model of the bundle; nothing else is read.
pub fn load_part(
    bundle: &Path,
    manifest: &Manifest,
    config: &str,
    part: Part,
) -> Result<ServedPart, ServeError> {
    let entry = manifest.config_entry(config)?;
    let cfg = entry.config.clone();
    let has = match part {
        Part::Pose => cfg.uses_pose() && cfg.pose.is_some(),
        Part::Text => cfg.uses_text() && cfg.text.is_some(),
        Part::Gate => cfg.kind == ModelKind::Fused,
    };
    if !has {
        return Err(ServeError::NoPart {
            config: config.into(),
            part: part.name(),
        });
    }
    if part == Part::Gate && cfg.gate == super::config::GateKind::Gesture {
        return Err(ServeError::GestureGate(config.into()));
    }
    let mut models = Vec::new();
    for m in &entry.models {
        models.push((m.clone(), load_one(bundle, manifest, &cfg, m, part)?));
    }
    Ok(ServedPart {
        config: cfg,
        part,
        models,
        znorm_eps: manifest.training.znorm_eps,
    })
}

fn tensor_err(path: &Path) -> impl Fn(candle_core::Error) -> BundleError + '_ {
    move |source| BundleError::Tensor {
        path: path.to_path_buf(),
        source,
    }
}

fn load_one(
    bundle: &Path,
    manifest: &Manifest,
    cfg: &ModelConfig,
    entry: &ModelEntry,
    part: Part,
) -> Result<PoseRefer, ServeError> {
    let dir = bundle.join(&entry.dir);
    let file = dir.join(format!("{}.safetensors", part.name()));
    if !entry.parts.iter().any(|p| p == part.name()) || !file.exists() {
        return Err(BundleError::Format {
            path: file,
            message: "the part is missing".into(),
        }
        .into());
    }
    let tensors = candle_core::safetensors::load(&file, &Device::Cpu).map_err(tensor_err(&file))?;
    let n = manifest.categories.len();
    let category = match part {
        Part::Pose => cfg.pose.map(|p| p.category),
        Part::Text => cfg.text.map(|p| p.category),
        Part::Gate => None,
    };
    // The frozen category vectors are the part's own constant buffer.
    let frozen = if category == Some(CategoryEmbedding::Minilm) {
        let path = dir.join("buffers.safetensors");
        let buffers =
            candle_core::safetensors::load(&path, &Device::Cpu).map_err(tensor_err(&path))?;
        buffers
            .get(&format!("{}.category_vectors", part.name()))
            .cloned()
            .ok_or_else(|| BundleError::Format {
                path: path.clone(),
                message: format!("no {}.category_vectors", part.name()),
            })?
    } else {
        Tensor::zeros((n.max(1), TEXT_DIM), DType::F32, &Device::Cpu).map_err(tensor_err(&dir))?
    };
    let tc = &manifest.training;
    let mut rng = super::net::Rng64::new(0);
    let mut model = PoseRefer {
        config: cfg.clone(),
        znorm_eps: tc.znorm_eps,
        pose: None,
        text: None,
        gate: None,
    };
    match (part, category) {
        (Part::Pose, Some(c)) => {
            model.pose =
                Some(PosePathway::new(c, tc, n, &frozen, &mut rng).map_err(tensor_err(&dir))?);
        }
        (Part::Text, Some(c)) => {
            let anchor = cfg.text.map(|t| t.anchor).unwrap_or_default();
            model.text = Some(
                TextPathway::new(c, anchor, tc, n, &frozen, &mut rng).map_err(tensor_err(&dir))?,
            );
        }
        _ => model.gate = Some(Gate::new(cfg.gate).map_err(tensor_err(&dir))?),
    }
    // Every parameter of the part must come from the file, never from the initialiser.
    for (name, _) in model.vars() {
        if !tensors.contains_key(&name) {
            return Err(BundleError::Format {
                path: file,
                message: format!("{name} is missing"),
            }
            .into());
        }
    }
    model.load(&tensors).map_err(tensor_err(&file))?;
    model.freeze().map_err(tensor_err(&file))?;
    Ok(model)
}

/// The categories a stage scores with: the bundle's, then those it has met since in the scenes
/// it was sent, as `poserefer eval` aligns a dataset's (issue 13: real rooms hold categories
/// the stand-in never had). A category the bundle never saw gets, in every frozen MiniLM
/// table of the served parts, the MiniLM vector of its name: exactly the row it would have had
/// in training. A learned table cannot take one, and the reference is refused, naming them.
#[derive(Debug, Clone)]
pub struct StageCategories {
    names: Vec<String>,
}

impl StageCategories {
    pub fn new(manifest: &Manifest) -> Self {
        Self {
            names: manifest.categories.clone(),
        }
    }

    /// Each of `names`' index, extending every part of `parts` first with the categories never
    /// met before (their vectors from `embedder`).
    pub fn indices(
        &mut self,
        names: &[&str],
        parts: &mut [ServedPart],
        embedder: &dyn super::prepare::TextEmbedder,
    ) -> Result<Vec<u32>, ServeError> {
        let mut new: Vec<&str> = names
            .iter()
            .copied()
            .filter(|n| !self.names.iter().any(|x| x == n))
            .collect();
        new.sort_unstable();
        new.dedup();
        if !new.is_empty() {
            if let Some(p) = parts.iter().find(|p| !p.takes_unseen()) {
                return Err(ServeError::UnseenLearned {
                    config: p.config.name.clone(),
                    part: p.part.name(),
                    categories: new.iter().map(|c| c.to_string()).collect(),
                });
            }
            let vectors = embedder.embed(&new).map_err(ServeError::Embedding)?;
            let k = vectors.len();
            let flat: Vec<f32> = vectors.concat();
            if flat.len() != k * TEXT_DIM || k != new.len() {
                return Err(ServeError::Shape {
                    what: "category vectors",
                    got: flat.len(),
                    want: new.len() * TEXT_DIM,
                });
            }
            let t = Tensor::from_slice(&flat, (k, TEXT_DIM), &Device::Cpu)?;
            for p in parts.iter_mut() {
                p.extend_categories(&t)?;
            }
            tracing::info!(categories = ?new, "categories the bundle never saw: their MiniLM vectors join the frozen tables");
            self.names.extend(new.iter().map(|c| c.to_string()));
        }
        Ok(names
            .iter()
            .map(|n| self.names.iter().position(|x| x == n).unwrap_or(0) as u32)
            .collect())
    }
}

/// One reference's input to a pathway.
#[derive(Debug, Clone, Copy)]
pub struct Reference<'a> {
    /// The room (which fold model scores it).
    pub room: &'a str,
    /// Each candidate's index into the bundle's categories.
    pub categories: &'a [u32],
}

impl ServedPart {
    /// The model for a reference of `room`: the fold that held it out, else `fold`, else the
    /// all-rooms model (as `Manifest::model_for`).
    fn model_for(&self, room: &str, fold: Option<&str>) -> Result<&PoseRefer, ServeError> {
        let by_room = |r: &str| {
            self.models
                .iter()
                .find(|(e, _)| e.held_out.as_deref() == Some(r))
        };
        by_room(room)
            .or_else(|| fold.and_then(by_room))
            .or_else(|| self.models.iter().find(|(e, _)| e.held_out.is_none()))
            .map(|(_, m)| m)
            .ok_or_else(|| ServeError::NoModel {
                config: self.config.name.clone(),
                room: room.into(),
            })
    }

    /// Whether the part reads the referring phrase (an anchored text pathway): a stage embeds
    /// the phrase only then.
    pub fn reads_phrase(&self) -> bool {
        self.part == Part::Text
            && self
                .config
                .text
                .is_some_and(|t| t.anchor != super::config::Anchor::None)
    }

    /// Whether the part can take categories the bundle never saw: its pathway's category
    /// table is the frozen MiniLM vectors of the names (or it has none).
    pub fn takes_unseen(&self) -> bool {
        let c = match self.part {
            Part::Pose => self.config.pose.map(|p| p.category),
            Part::Text => self.config.text.map(|p| p.category),
            Part::Gate => None,
        };
        c != Some(CategoryEmbedding::Learned16)
    }

    /// Appends rows for categories the bundle never saw (their frozen MiniLM vectors,
    /// `[k, 384]`) to every fold model's table ([`PoseRefer::extend_categories`]).
    pub fn extend_categories(&mut self, vectors: &Tensor) -> Result<(), ServeError> {
        for (_, m) in &mut self.models {
            m.extend_categories(vectors)?;
        }
        Ok(())
    }

    /// The pathway's raw scores of one reference's candidates. `features`: `n x 6`
    /// affordance features (pose part); `utterance` and `phrase`: the 384-D embeddings of the
    /// utterance and of the phrase (else the utterance again; `prepare::anchor_text`) for the
    /// text part (the phrase is read by anchored pathways only; empty: the utterance's).
    pub fn score(
        &self,
        r: Reference<'_>,
        fold: Option<&str>,
        features: &[f32],
        utterance: &[f32],
        phrase: &[f32],
    ) -> Result<Vec<f32>, ServeError> {
        let n = r.categories.len();
        let model = self.model_for(r.room, fold)?;
        let phrase = if phrase.is_empty() { utterance } else { phrase };
        let batch = batch_of_one(n, features, utterance, phrase, r.categories)?;
        let s = match (self.part, &model.pose, &model.text) {
            (Part::Pose, Some(p), _) => p.forward(&batch, &mut None)?,
            (Part::Text, _, Some(t)) => t.forward(&batch, &mut None)?,
            _ => {
                return Err(ServeError::NoPart {
                    config: self.config.name.clone(),
                    part: self.part.name(),
                });
            }
        };
        Ok(s.flatten_all()?.to_vec1()?)
    }

    /// Fusion's scores for one reference from the pathways' raw scores (either may be
    /// absent), and the mode they were decided in. Single-pathway configurations pass their
    /// pathway's scores through; fused ones z-normalise and gate, or z-normalise the one
    /// pathway present, exactly as the offline model.
    pub fn fuse(
        &self,
        room: &str,
        fold: Option<&str>,
        pose: Option<&[f32]>,
        text: Option<&[f32]>,
    ) -> Result<Option<(Vec<f32>, Mode)>, ServeError> {
        let row = |s: &[f32]| Tensor::from_slice(s, (1, s.len()), &Device::Cpu);
        Ok(match (self.config.kind, pose, text) {
            (ModelKind::Pose, Some(p), _) => Some((p.to_vec(), Mode::PoseOnly)),
            (ModelKind::Text, _, Some(t)) => Some((t.to_vec(), Mode::TextOnly)),
            (ModelKind::Fused, p, t) => {
                let n = match (p, t) {
                    (Some(p), Some(t)) if p.len() != t.len() => {
                        return Err(ServeError::Shape {
                            what: "text scores",
                            got: t.len(),
                            want: p.len(),
                        });
                    }
                    (Some(s), _) | (None, Some(s)) => s.len(),
                    (None, None) => return Ok(None),
                };
                let (p, t) = (p.map(row).transpose()?, t.map(row).transpose()?);
                let mask = Tensor::ones((1, n), DType::F32, &Device::Cpu)?;
                // The gate is needed only when both pathways scored; its errors stay typed.
                let g = match (&p, &t) {
                    (Some(_), Some(_)) => {
                        let model = self.model_for(room, fold)?;
                        let Some(gate) = &model.gate else {
                            return Err(ServeError::NoPart {
                                config: self.config.name.clone(),
                                part: "gate",
                            });
                        };
                        Some(gate)
                    }
                    _ => None,
                };
                let gate = || match (g, &p, &t) {
                    // The offline model's own gate, on what the offline model reads.
                    (Some(g), Some(p), Some(t)) if g.kind == GateKind::Evidence => {
                        g.alpha_of_evidence(&evidence(p, t, &mask, self.znorm_eps)?)
                    }
                    (Some(g), _, _) => candle_nn::ops::sigmoid(&g.w.as_tensor().reshape((1, 1))?),
                    _ => candle_core::bail!("the gate of {} was not loaded", self.config.name),
                };
                match fuse(p.as_ref(), t.as_ref(), &mask, gate, self.znorm_eps)? {
                    Some((logits, _, mode)) => {
                        Some((masked(&logits, &mask)?.flatten_all()?.to_vec1()?, mode))
                    }
                    None => None,
                }
            }
            _ => None,
        })
    }

    /// The gate `a = sigmoid(w)` of the model serving `room`, for fused configurations with
    /// a scalar gate (an evidence gate's depends on the reference: `None`).
    pub fn alpha(&self, room: &str, fold: Option<&str>) -> Option<f32> {
        let g = self.model_for(room, fold).ok()?.gate.as_ref()?;
        if g.kind != GateKind::Scalar {
            return None;
        }
        let w: f32 = g.w.as_tensor().flatten_all().ok()?.to_vec1::<f32>().ok()?[0];
        Some(1.0 / (1.0 + (-w).exp()))
    }
}

fn batch_of_one(
    n: usize,
    features: &[f32],
    utterance: &[f32],
    phrase: &[f32],
    categories: &[u32],
) -> Result<Batch, ServeError> {
    let dev = Device::Cpu;
    let features = if features.is_empty() {
        vec![0.0; n * POSE_FEATURES]
    } else if features.len() == n * POSE_FEATURES {
        features.to_vec()
    } else {
        return Err(ServeError::Shape {
            what: "affordance features",
            got: features.len(),
            want: n * POSE_FEATURES,
        });
    };
    let utterance = if utterance.is_empty() {
        vec![0.0; TEXT_DIM]
    } else if utterance.len() == TEXT_DIM {
        utterance.to_vec()
    } else {
        return Err(ServeError::Shape {
            what: "utterance embedding",
            got: utterance.len(),
            want: TEXT_DIM,
        });
    };
    let phrase = if phrase.is_empty() {
        utterance.clone()
    } else if phrase.len() == TEXT_DIM {
        phrase.to_vec()
    } else {
        return Err(ServeError::Shape {
            what: "phrase embedding",
            got: phrase.len(),
            want: TEXT_DIM,
        });
    };
    Ok(Batch {
        features: Tensor::from_vec(features, (1, n, POSE_FEATURES), &dev)?,
        utterance: Tensor::from_vec(utterance, (1, TEXT_DIM), &dev)?,
        phrase: Tensor::from_vec(phrase, (1, TEXT_DIM), &dev)?,
        categories: Tensor::from_slice(categories, n, &dev)?,
        mask: Tensor::ones((1, n), DType::F32, &dev)?,
        targets: Tensor::zeros(1, DType::U32, &dev)?,
        gesture: Tensor::zeros((1, 1), DType::F32, &dev)?,
        b: 1,
        n,
    })
}

/// Each candidate's index into the bundle's categories.
pub fn category_indices(manifest: &Manifest, names: &[&str]) -> Result<Vec<u32>, ServeError> {
    names
        .iter()
        .map(|c| {
            manifest
                .categories
                .iter()
                .position(|x| x == c)
                .map(|i| i as u32)
                .ok_or_else(|| ServeError::UnknownCategory((*c).to_string()))
        })
        .collect()
}

/// The configurations a stage serves: `*` for every one of the bundle that has `part` (and can
/// be served: not chance, not gated on the gesture score), else a comma-separated list.
pub fn select_configs(
    manifest: &Manifest,
    spec: &str,
    part: Part,
) -> Result<Vec<String>, ServeError> {
    let has = |c: &ModelConfig| match part {
        Part::Pose => c.uses_pose() && c.pose.is_some(),
        Part::Text => c.uses_text() && c.text.is_some(),
        Part::Gate => c.kind != ModelKind::Random,
    };
    let servable =
        |c: &ModelConfig| c.kind != ModelKind::Random && c.gate != super::config::GateKind::Gesture;
    if spec.trim() == "*" {
        return Ok(manifest
            .configs
            .iter()
            .filter(|(_, e)| has(&e.config) && servable(&e.config))
            .map(|(n, _)| n.clone())
            .collect());
    }
    let mut out = Vec::new();
    for name in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let e = manifest.config_entry(name)?;
        if e.config.gate == super::config::GateKind::Gesture {
            return Err(ServeError::GestureGate(name.into()));
        }
        if !has(&e.config) {
            return Err(ServeError::NoPart {
                config: name.into(),
                part: part.name(),
            });
        }
        if !out.iter().any(|x| x == name) {
            out.push(name.to_string());
        }
    }
    Ok(out)
}

/// What a pathway stage serves: part `part` of each configuration `spec` selects
/// ([`select_configs`]), for every fold, with the bundle's manifest. `count` is how many
/// configurations its message can carry; a selection outside it is refused.
pub fn load_parts(
    bundle: &Path,
    spec: &str,
    part: Part,
    count: std::ops::RangeInclusive<usize>,
) -> Result<(Manifest, Vec<ServedPart>), ServeError> {
    let manifest = Manifest::read(bundle)?;
    let names = select_configs(&manifest, spec, part)?;
    if !count.contains(&names.len()) {
        return Err(ServeError::ConfigCount {
            spec: spec.to_string(),
            part: part.name(),
            found: names.len(),
            min: *count.start(),
            max: *count.end(),
        });
    }
    let served = names
        .iter()
        .map(|n| load_part(bundle, &manifest, n, part))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((manifest, served))
}

/// What fusion needs of a configuration: the gate of a fused one (every fold), nothing for a
/// single-pathway one (its pathway's scores pass through).
pub fn load_fusion(
    bundle: &Path,
    manifest: &Manifest,
    config: &str,
) -> Result<ServedPart, ServeError> {
    let entry = manifest.config_entry(config)?;
    if entry.config.kind == ModelKind::Fused {
        return load_part(bundle, manifest, config, Part::Gate);
    }
    Ok(ServedPart {
        config: entry.config.clone(),
        part: Part::Gate,
        models: Vec::new(),
        znorm_eps: manifest.training.znorm_eps,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::model::bundle::{ConfigEntry, DataInfo, FORMAT, save_model};
    use crate::model::config::TrainingConfig;
    use std::collections::BTreeMap;

    /// What the stages compute from a bundle (the pose and text parts' raw scores, then
    /// fusion's gate on them) is the offline model's forward on the same reference, bit for
    /// bit, for the anchored configurations (the evidence gate reads the scores themselves).
    #[test]
    fn served_parts_fuse_to_the_offline_models_bits_for_the_anchored_configurations() {
        let dev = Device::Cpu;
        let tc = TrainingConfig::shipped().unwrap();
        let c = 6;
        let vectors = Tensor::randn(0f32, 1.0, (c, TEXT_DIM), &dev).unwrap();
        for name in ["PT_anchored", "T_anchored", "PT_minilm"] {
            let dir = tempfile::tempdir().unwrap();
            let cfg = ModelConfig::shipped(name).unwrap().unwrap();
            let mut model = PoseRefer::new(&cfg, &tc, &vectors, 7).unwrap();
            // Move every parameter off its start (a zero last layer, a zero gate) so the test
            // sees each of them.
            for (_, v) in model.vars() {
                let t = v.as_tensor();
                v.set(&(t + Tensor::randn(0f32, 0.3, t.shape(), &dev).unwrap()).unwrap())
                    .unwrap();
            }
            let parts = save_model(&model, &dir.path().join("m")).unwrap();
            let mut configs = BTreeMap::new();
            configs.insert(
                name.to_string(),
                ConfigEntry {
                    config: cfg.clone(),
                    models: vec![ModelEntry {
                        held_out: Some("R".into()),
                        dir: "m".into(),
                        parts,
                    }],
                },
            );
            let mut manifest = Manifest {
                format: FORMAT.into(),
                bundle_id: String::new(),
                seed: 0,
                training: tc.clone(),
                data: DataInfo {
                    dataset: "t".into(),
                    root: ".".into(),
                    hash: String::new(),
                    rooms: vec!["R".into()],
                },
                minilm_sha256: String::new(),
                code_version: String::new(),
                categories: (0..c).map(|i| format!("c{i}")).collect(),
                configs,
            };
            manifest.seal();
            manifest.write(dir.path()).unwrap();
            model.freeze().unwrap();
            let n = 5;
            let cats = vec![0u32, 3, 3, 5, 1];
            let features: Vec<f32> = Tensor::randn(0f32, 1.0, n * POSE_FEATURES, &dev)
                .unwrap()
                .to_vec1()
                .unwrap();
            let utt: Vec<f32> = Tensor::randn(0f32, 1.0, TEXT_DIM, &dev)
                .unwrap()
                .to_vec1()
                .unwrap();
            let phrase: Vec<f32> = Tensor::randn(0f32, 1.0, TEXT_DIM, &dev)
                .unwrap()
                .to_vec1()
                .unwrap();
            let batch = batch_of_one(n, &features, &utt, &phrase, &cats).unwrap();
            let offline: Vec<f32> = masked(
                &model.forward(&batch, Mode::Fused, None).unwrap().logits,
                &batch.mask,
            )
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
            let r = Reference {
                room: "R",
                categories: &cats,
            };
            let pose = cfg.uses_pose().then(|| {
                load_part(dir.path(), &manifest, name, Part::Pose)
                    .unwrap()
                    .score(r, None, &features, &[], &[])
                    .unwrap()
            });
            let text = load_part(dir.path(), &manifest, name, Part::Text)
                .unwrap()
                .score(r, None, &[], &utt, &phrase)
                .unwrap();
            let (online, mode) = load_fusion(dir.path(), &manifest, name)
                .unwrap()
                .fuse("R", None, pose.as_deref(), Some(&text))
                .unwrap()
                .unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&online), bits(&offline), "{name} ({mode:?})");
        }
    }
}
