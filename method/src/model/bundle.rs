//! Model bundles: for one seed, each configuration's leave-one-room-out fold models (and,
//! optionally, one trained on every room). Each pathway's learned parameters are in their own
//! safetensors file, constant buffers beside them, and a manifest says what is where.
//!
//! ```text
//! BUNDLE/manifest.json
//! BUNDLE/<config>/fold-<held-out room>/{pose,text,gate}.safetensors, buffers.safetensors
//! BUNDLE/<config>/all/...
//! ```
//! A stage loads only its own pathway's file (`pose.safetensors` for affordance).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::config::{CategoryEmbedding, ModelConfig, TrainingConfig};
use super::net::{PoseRefer, TEXT_DIM};

pub const MANIFEST: &str = "manifest.json";
pub const FORMAT: &str = "poserefer-bundle/v1";

/// Where a model of a configuration lives in the bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelEntry {
    /// The room held out (`None` for the model trained on every room).
    pub held_out: Option<String>,
    /// Directory relative to the bundle.
    pub dir: String,
    /// Parts present: `pose`, `text`, `gate`.
    pub parts: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfigEntry {
    pub config: ModelConfig,
    pub models: Vec<ModelEntry>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    /// A hash of everything below: two bundles with the same id hold the same models.
    pub bundle_id: String,
    pub seed: u64,
    pub training: TrainingConfig,
    /// The dataset trained on: its name, directory and the hash of its annotation and scene files.
    pub data: DataInfo,
    pub minilm_sha256: String,
    pub code_version: String,
    /// The rows of every category table and buffer, in order.
    pub categories: Vec<String>,
    pub configs: BTreeMap<String, ConfigEntry>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataInfo {
    pub dataset: String,
    pub root: String,
    pub hash: String,
    pub rooms: Vec<String>,
}

/// Errors reading or writing bundles.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Tensor {
        path: PathBuf,
        source: candle_core::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> BundleError + '_ {
    move |source| BundleError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The hash of a dataset's annotation, scene and metadata files (motion is too large to hash
/// on every run; its files are named by recording).
pub fn data_hash(root: &Path, files: &[PathBuf]) -> Result<String, BundleError> {
    let mut h = Sha256::new();
    let mut files = files.to_vec();
    files.sort();
    for f in files {
        let bytes = std::fs::read(&f).map_err(io(&f))?;
        h.update(
            f.strip_prefix(root)
                .unwrap_or(&f)
                .to_string_lossy()
                .as_bytes(),
        );
        h.update(bytes);
    }
    Ok(hex::encode(h.finalize()))
}

/// A configuration the bundle does not have, with the ones it has.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the bundle has no configuration {name:?} (it has: {has})")]
pub struct UnknownConfig {
    pub name: String,
    pub has: String,
}

/// Which model of a configuration scores the references (`poserefer eval --model`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelChoice {
    /// Each reference by the fold model that held its room out (leave-one-room-out).
    Loro,
    /// Every reference by the model trained on every room (`train --folds all`).
    All,
    /// Every reference by the fold model that held out this room.
    Fold(String),
}

impl std::fmt::Display for ModelChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ModelChoice::Loro => f.write_str("loro"),
            ModelChoice::All => f.write_str("all"),
            ModelChoice::Fold(r) => write!(f, "fold:{r}"),
        }
    }
}

/// A `--model` value that is none of `all`, `loro`, `fold:ROOM`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("model {0:?}: expected all, loro or fold:ROOM")]
pub struct BadModelChoice(pub String);

impl std::str::FromStr for ModelChoice {
    type Err = BadModelChoice;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "all" => Ok(ModelChoice::All),
            "loro" => Ok(ModelChoice::Loro),
            other => match other.strip_prefix("fold:").map(str::trim) {
                Some(room) if !room.is_empty() => Ok(ModelChoice::Fold(room.into())),
                _ => Err(BadModelChoice(s.into())),
            },
        }
    }
}

impl Manifest {
    /// The entry of configuration `name`, or which ones the bundle has.
    pub fn config_entry(&self, name: &str) -> Result<&ConfigEntry, UnknownConfig> {
        self.configs.get(name).ok_or_else(|| UnknownConfig {
            name: name.into(),
            has: self.configs.keys().cloned().collect::<Vec<_>>().join(", "),
        })
    }

    /// Sets the bundle id from the rest of the manifest.
    pub fn seal(&mut self) {
        self.bundle_id = String::new();
        let bytes = serde_json::to_vec(self).unwrap_or_default();
        self.bundle_id = hex::encode(&Sha256::digest(&bytes)[..8]);
    }

    pub fn read(bundle: &Path) -> Result<Self, BundleError> {
        let path = bundle.join(MANIFEST);
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| BundleError::Format {
            path: path.clone(),
            message: e.to_string(),
        })?;
        if m.format != FORMAT {
            return Err(BundleError::Format {
                path,
                message: format!("format {:?}, expected {FORMAT:?}", m.format),
            });
        }
        Ok(m)
    }

    pub fn write(&self, bundle: &Path) -> Result<(), BundleError> {
        let path = bundle.join(MANIFEST);
        let text = serde_json::to_string_pretty(self).unwrap_or_default();
        std::fs::write(&path, text + "\n").map_err(io(&path))
    }

    /// The model `choice` scores a reference of `room` with, if the bundle has it.
    pub fn model_by<'a>(
        &'a self,
        config: &str,
        room: &str,
        choice: &ModelChoice,
    ) -> Option<&'a ModelEntry> {
        let c = self.configs.get(config)?;
        let held_out = match choice {
            ModelChoice::Loro => Some(room),
            ModelChoice::All => None,
            ModelChoice::Fold(r) => Some(r.as_str()),
        };
        c.models.iter().find(|m| m.held_out.as_deref() == held_out)
    }

    /// Which model scores `config` on data whose hash is `data_hash`, and why: on the bundle's
    /// own training set (same hash) each reference by the fold that never saw its room; on any
    /// other data the model trained on every room. A bundle without one falls back to the
    /// folds named after the data's rooms, and the reason says what that means.
    pub fn default_model(&self, config: &str, data_hash: &str) -> (ModelChoice, String) {
        let short = |h: &str| h.chars().take(16).collect::<String>();
        if data_hash == self.data.hash {
            return (
                ModelChoice::Loro,
                format!(
                    "the data is the bundle's own training set (same dataset hash {})",
                    short(data_hash)
                ),
            );
        }
        let other = format!(
            "the data is not the bundle's training set (dataset hash {}, the bundle's {})",
            short(data_hash),
            short(&self.data.hash)
        );
        let has_all = self
            .configs
            .get(config)
            .is_some_and(|c| c.models.iter().any(|m| m.held_out.is_none()));
        if has_all {
            return (ModelChoice::All, other);
        }
        (
            ModelChoice::Loro,
            format!(
                "{other} and the bundle has no model trained on every room (train with --folds all): each reference by the fold named after its room, which never saw it only if the data's rooms are the training set's (a room named alike in other data is another room; --model chooses)"
            ),
        )
    }

    /// The model to score a reference of `room` with: the fold that held that room out, else
    /// `fold` if given (a room id), else the model trained on every room.
    pub fn model_for<'a>(
        &'a self,
        config: &str,
        room: &str,
        fold: Option<&str>,
    ) -> Option<&'a ModelEntry> {
        let c = self.configs.get(config)?;
        let by_room = |r: &str| c.models.iter().find(|m| m.held_out.as_deref() == Some(r));
        by_room(room)
            .or_else(|| fold.and_then(by_room))
            .or_else(|| c.models.iter().find(|m| m.held_out.is_none()))
    }
}

/// Writes one model's parts into `dir` (created).
pub fn save_model(model: &PoseRefer, dir: &Path) -> Result<Vec<String>, BundleError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut parts = Vec::new();
    for part in ["pose", "text", "gate"] {
        let tensors = model.tensors(part);
        if tensors.is_empty() {
            continue;
        }
        let path = dir.join(format!("{part}.safetensors"));
        candle_core::safetensors::save(&tensors, &path).map_err(|source| BundleError::Tensor {
            path: path.clone(),
            source,
        })?;
        parts.push(part.to_string());
    }
    let mut buffers = HashMap::new();
    if let Some(p) = &model.pose
        && let super::net::Categories::Frozen(t) = &p.categories
    {
        buffers.insert("pose.category_vectors".to_string(), t.clone());
    }
    if let Some(t) = &model.text
        && let super::net::Categories::Frozen(b) = &t.categories
    {
        buffers.insert("text.category_vectors".to_string(), b.clone());
    }
    if !buffers.is_empty() {
        let path = dir.join("buffers.safetensors");
        candle_core::safetensors::save(&buffers, &path).map_err(|source| BundleError::Tensor {
            path: path.clone(),
            source,
        })?;
    }
    Ok(parts)
}

/// Loads one model of a bundle, frozen for scoring ([`super::net::PoseRefer::freeze`]). The frozen
/// category vectors come from the bundle's buffers, so a model scores as it was trained even
/// if MiniLM changed.
pub fn load_model(
    bundle: &Path,
    manifest: &Manifest,
    config: &ModelConfig,
    entry: &ModelEntry,
) -> Result<PoseRefer, BundleError> {
    let dir = bundle.join(&entry.dir);
    let load = |name: &str| -> Result<HashMap<String, Tensor>, BundleError> {
        let path = dir.join(name);
        if !path.exists() {
            return Ok(HashMap::new());
        }
        candle_core::safetensors::load(&path, &Device::Cpu)
            .map_err(|source| BundleError::Tensor { path, source })
    };
    let buffers = load("buffers.safetensors")?;
    let n = manifest.categories.len();
    let frozen = buffers
        .get("text.category_vectors")
        .or_else(|| buffers.get("pose.category_vectors"))
        .cloned()
        .map_or_else(
            || Tensor::zeros((n, TEXT_DIM), candle_core::DType::F32, &Device::Cpu),
            Ok,
        )
        .map_err(|source| BundleError::Tensor {
            path: dir.clone(),
            source,
        })?;
    let uses_frozen = |p: Option<super::config::PathwayConfig>| {
        p.is_some_and(|p| p.category == CategoryEmbedding::Minilm)
    };
    if (uses_frozen(config.pose) || uses_frozen(config.text)) && buffers.is_empty() {
        return Err(BundleError::Format {
            path: dir.join("buffers.safetensors"),
            message: "missing the frozen category vectors".into(),
        });
    }
    let mut model = PoseRefer::new(config, &manifest.training, &frozen, 0).map_err(|source| {
        BundleError::Tensor {
            path: dir.clone(),
            source,
        }
    })?;
    let mut tensors = HashMap::new();
    for part in &entry.parts {
        // A part the manifest lists must be there: a missing file is an error, never a model
        // left at its initial weights.
        let path = dir.join(format!("{part}.safetensors"));
        if !path.exists() {
            return Err(BundleError::Format {
                path,
                message: "listed in the manifest but missing".into(),
            });
        }
        tensors.extend(load(&format!("{part}.safetensors"))?);
    }
    model.load(&tensors).map_err(|source| BundleError::Tensor {
        path: dir.clone(),
        source,
    })?;
    // A bundle's model only scores: frozen, it does not redo per reference what is constant.
    model.freeze().map_err(|source| BundleError::Tensor {
        path: dir.clone(),
        source,
    })?;
    Ok(model)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::model::config::ModelConfig;

    fn manifest(categories: usize) -> Manifest {
        Manifest {
            format: FORMAT.into(),
            bundle_id: String::new(),
            seed: 0,
            training: TrainingConfig::shipped().unwrap(),
            data: DataInfo {
                dataset: "t".into(),
                root: ".".into(),
                hash: String::new(),
                rooms: vec![],
            },
            minilm_sha256: String::new(),
            code_version: String::new(),
            categories: (0..categories).map(|i| format!("c{i}")).collect(),
            configs: BTreeMap::new(),
        }
    }

    #[test]
    fn a_saved_model_loads_back_exactly_and_a_missing_part_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = ModelConfig::shipped("PT_minilm").unwrap().unwrap();
        let tc = TrainingConfig::shipped().unwrap();
        let frozen = Tensor::ones((3, TEXT_DIM), candle_core::DType::F32, &Device::Cpu).unwrap();
        let model = PoseRefer::new(&cfg, &tc, &frozen, 11).unwrap();
        let parts = save_model(&model, dir.path()).unwrap();
        assert_eq!(parts, ["pose", "text", "gate"]);
        let entry = ModelEntry {
            held_out: None,
            dir: ".".into(),
            parts,
        };
        let m = manifest(3);
        let loaded = load_model(dir.path(), &m, &cfg, &entry).unwrap();
        let flat = |p: &PoseRefer| -> Vec<Vec<f32>> {
            p.vars()
                .into_iter()
                .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
                .collect()
        };
        assert_eq!(flat(&model), flat(&loaded));
        std::fs::remove_file(dir.path().join("pose.safetensors")).unwrap();
        let e = load_model(dir.path(), &m, &cfg, &entry).unwrap_err();
        assert!(
            e.to_string().contains("pose.safetensors") && e.to_string().contains("missing"),
            "{e}"
        );
    }

    fn entry(held_out: Option<&str>) -> ModelEntry {
        ModelEntry {
            held_out: held_out.map(str::to_string),
            dir: held_out.map_or("T/all".into(), |r| format!("T/fold-{r}")),
            parts: vec!["text".into()],
        }
    }

    fn with_models(held_out: &[Option<&str>]) -> Manifest {
        let mut m = manifest(1);
        m.data.hash = "aaaa".into();
        m.configs.insert(
            "T".into(),
            ConfigEntry {
                config: ModelConfig::shipped("T_minilm").unwrap().unwrap(),
                models: held_out.iter().map(|h| entry(*h)).collect(),
            },
        );
        m
    }

    /// A stage refuses a selection its message cannot carry, naming the count and the range,
    /// before it loads any model file (there are none here).
    #[test]
    fn a_stage_serving_a_count_of_configurations_it_cannot_carry_is_refused() {
        use crate::model::serve::{Part, ServeError, load_parts};
        let dir = tempfile::tempdir().unwrap();
        with_models(&[None]).write(dir.path()).unwrap();
        let e = load_parts(dir.path(), "*", Part::Text, 2..=4).unwrap_err();
        assert!(
            matches!(
                e,
                ServeError::ConfigCount {
                    found: 1,
                    min: 2,
                    max: 4,
                    ..
                }
            ),
            "{e}"
        );
        assert!(
            e.to_string().contains("1 configurations with a text part"),
            "{e}"
        );
        // T_minilm has no pose part: none selected, and a pose stage may serve none.
        let e = load_parts(dir.path(), "*", Part::Pose, 1..=4).unwrap_err();
        assert!(matches!(e, ServeError::ConfigCount { found: 0, .. }), "{e}");
        let (_, served) = load_parts(dir.path(), "*", Part::Pose, 0..=4).unwrap();
        assert!(served.is_empty());
    }

    #[test]
    fn model_choices_parse_and_print() {
        for text in ["all", "loro", "fold:FloorPlan209"] {
            let c: ModelChoice = text.parse().unwrap();
            assert_eq!(c.to_string(), text);
        }
        assert_eq!(
            "fold:FloorPlan210".parse::<ModelChoice>().unwrap(),
            ModelChoice::Fold("FloorPlan210".into())
        );
        for bad in ["", "fold:", "folds", "ALL"] {
            let e = bad.parse::<ModelChoice>().unwrap_err();
            assert!(e.to_string().contains("all, loro or fold:ROOM"), "{e}");
        }
    }

    #[test]
    fn each_choice_picks_its_model() {
        let m = with_models(&[Some("A"), Some("B"), None]);
        let pick = |room: &str, c: &ModelChoice| m.model_by("T", room, c).map(|e| e.dir.clone());
        assert_eq!(pick("A", &ModelChoice::Loro).as_deref(), Some("T/fold-A"));
        assert_eq!(pick("C", &ModelChoice::Loro), None, "no fold for C");
        assert_eq!(pick("A", &ModelChoice::All).as_deref(), Some("T/all"));
        let b = ModelChoice::Fold("B".into());
        assert_eq!(pick("A", &b).as_deref(), Some("T/fold-B"));
        assert_eq!(pick("A", &ModelChoice::Fold("Z".into())), None);
        assert_eq!(m.model_by("Nope", "A", &ModelChoice::All), None);
    }

    #[test]
    fn the_default_is_loro_on_the_training_set_and_all_rooms_elsewhere() {
        let m = with_models(&[Some("A"), None]);
        let (c, why) = m.default_model("T", "aaaa");
        assert_eq!(c, ModelChoice::Loro);
        assert!(why.contains("own training set"), "{why}");
        let (c, why) = m.default_model("T", "bbbb");
        assert_eq!(c, ModelChoice::All);
        assert!(why.contains("not the bundle's training set"), "{why}");
        // Without an all-rooms model, other data falls back to the folds, and says so.
        let folds_only = with_models(&[Some("A")]);
        assert_eq!(folds_only.default_model("T", "aaaa").0, ModelChoice::Loro);
        let (c, why) = folds_only.default_model("T", "bbbb");
        assert_eq!(c, ModelChoice::Loro);
        assert!(
            why.contains("no model trained on every room")
                && why.contains("--folds all")
                && why.contains("--model"),
            "{why}"
        );
    }

    #[test]
    fn a_manifest_of_another_format_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = manifest(1);
        m.format = "something/v9".into();
        m.write(dir.path()).unwrap();
        let e = Manifest::read(dir.path()).unwrap_err();
        assert!(
            e.to_string().contains("manifest.json") && e.to_string().contains("something/v9"),
            "{e}"
        );
    }
}
