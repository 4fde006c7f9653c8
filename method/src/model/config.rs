//! Model configurations (`configs/models/*.toml`) and the training recipe
//! (`configs/training.toml`).

use serde::{Deserialize, Serialize};

/// The training recipe shipped with the project.
pub const DEFAULT_TRAINING_TOML: &str = include_str!("../../../configs/training.toml");

/// The configurations shipped with the project, in the order of the paper's Table 1, then
/// those beyond the paper.
pub const SHIPPED_CONFIGS: [(&str, &str); 12] = [
    (
        "Random",
        include_str!("../../../configs/models/Random.toml"),
    ),
    ("P", include_str!("../../../configs/models/P.toml")),
    ("P_cat", include_str!("../../../configs/models/P_cat.toml")),
    ("T", include_str!("../../../configs/models/T.toml")),
    (
        "T_minilm",
        include_str!("../../../configs/models/T_minilm.toml"),
    ),
    (
        "PT_nocat",
        include_str!("../../../configs/models/PT_nocat.toml"),
    ),
    ("PT", include_str!("../../../configs/models/PT.toml")),
    (
        "PT_minilm",
        include_str!("../../../configs/models/PT_minilm.toml"),
    ),
    (
        "PT_minilm_both",
        include_str!("../../../configs/models/PT_minilm_both.toml"),
    ),
    (
        "PT_minilm_gated",
        include_str!("../../../configs/models/PT_minilm_gated.toml"),
    ),
    (
        "T_anchored",
        include_str!("../../../configs/models/T_anchored.toml"),
    ),
    (
        "PT_anchored",
        include_str!("../../../configs/models/PT_anchored.toml"),
    ),
];

/// What a pathway knows of each candidate's category.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CategoryEmbedding {
    None,
    /// A learned table of 16-D vectors, one per category, the pathway's own.
    Learned16,
    /// The frozen MiniLM embedding (384-D) of the category name: a constant buffer.
    Minilm,
}

impl CategoryEmbedding {
    pub fn dim(self, learned: usize) -> usize {
        match self {
            CategoryEmbedding::None => 0,
            CategoryEmbedding::Learned16 => learned,
            CategoryEmbedding::Minilm => poserefer_minilm::EMBEDDING_DIM,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    Random,
    Pose,
    Text,
    Fused,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GateKind {
    /// `a = sigmoid(w)`, one learned scalar.
    #[default]
    Scalar,
    /// `a = sigmoid(w0 + w1 * g)`, g the gesture classifier's out-of-fold score.
    Gesture,
    /// `a = sigmoid(w0 + w . e)`, e how far each pathway's best candidate stands out on this
    /// reference ([`super::net::evidence`]): computable by fusion from the scores it receives,
    /// so the pipeline serves it.
    Evidence,
}

/// Where a text pathway's score starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Anchor {
    /// The paper's pathway: an MLP's score alone.
    #[default]
    None,
    /// `s = b * cos(phrase, category name) + f(...)`: the zero-shot cosine of the phrase (else
    /// the utterance) with each candidate's category name, times a learned scale `b`, plus a
    /// learned correction `f` whose last layer starts at zero (see `configs/models/T_anchored.toml`).
    ZeroShot,
}

impl Anchor {
    fn is_none(&self) -> bool {
        *self == Anchor::None
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathwayConfig {
    pub category: CategoryEmbedding,
    /// Text pathways only. Not written when `none`, so the paper's configurations (and their
    /// bundles' ids) are as before.
    #[serde(default, skip_serializing_if = "Anchor::is_none")]
    pub anchor: Anchor,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub name: String,
    pub kind: ModelKind,
    #[serde(default)]
    pub gate: GateKind,
    #[serde(default)]
    pub pose: Option<PathwayConfig>,
    #[serde(default)]
    pub text: Option<PathwayConfig>,
}

/// A configuration file that does not parse or does not make sense.
#[derive(Debug, thiserror::Error)]
#[error("model configuration {name}: {message}")]
pub struct ConfigError {
    pub name: String,
    pub message: String,
}

impl ModelConfig {
    pub fn from_toml(name: &str, text: &str) -> Result<Self, ConfigError> {
        let err = |m: String| ConfigError {
            name: name.to_string(),
            message: m,
        };
        let cfg: Self = toml::from_str(text).map_err(|e| err(e.to_string()))?;
        let need = |has: bool, what: &str| {
            if has {
                Ok(())
            } else {
                Err(err(format!("kind {:?} needs a [{what}] section", cfg.kind)))
            }
        };
        match cfg.kind {
            ModelKind::Random => {}
            ModelKind::Pose => need(cfg.pose.is_some(), "pose")?,
            ModelKind::Text => need(cfg.text.is_some(), "text")?,
            ModelKind::Fused => {
                need(cfg.pose.is_some(), "pose")?;
                need(cfg.text.is_some(), "text")?;
            }
        }
        if cfg.gate != GateKind::Scalar && cfg.kind != ModelKind::Fused {
            return Err(err(format!("a {:?} gate needs a fused model", cfg.gate)));
        }
        if cfg.pose.is_some_and(|p| p.anchor != Anchor::None) {
            return Err(err("only a text pathway has an anchor".into()));
        }
        if cfg.text.is_some_and(|t| {
            t.anchor == Anchor::ZeroShot && t.category != CategoryEmbedding::Minilm
        }) {
            return Err(err(
                "a zero-shot anchor needs the frozen MiniLM category vectors (category = \"minilm\")"
                    .into(),
            ));
        }
        Ok(cfg)
    }

    /// A shipped configuration by name.
    pub fn shipped(name: &str) -> Option<Result<Self, ConfigError>> {
        SHIPPED_CONFIGS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, t)| Self::from_toml(n, t))
    }

    pub fn uses_pose(&self) -> bool {
        self.pose.is_some() && matches!(self.kind, ModelKind::Pose | ModelKind::Fused)
    }

    pub fn uses_text(&self) -> bool {
        self.text.is_some() && matches!(self.kind, ModelKind::Text | ModelKind::Fused)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingConfig {
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub adam_eps: f64,
    pub dropout: f32,
    pub hidden: usize,
    pub learned_category_dim: usize,
    pub znorm_eps: f64,
    pub seeds: usize,
}

impl TrainingConfig {
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError {
            name: "training".into(),
            message: e.to_string(),
        })?;
        if cfg.batch == 0 || cfg.hidden == 0 || !(0.0..1.0).contains(&cfg.dropout) {
            return Err(ConfigError {
                name: "training".into(),
                message: "batch and hidden must be positive, dropout in [0, 1)".into(),
            });
        }
        Ok(cfg)
    }

    pub fn shipped() -> Result<Self, ConfigError> {
        Self::from_toml(DEFAULT_TRAINING_TOML)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn every_shipped_configuration_parses() {
        for (name, text) in SHIPPED_CONFIGS {
            let c = ModelConfig::from_toml(name, text).unwrap();
            assert_eq!(c.name, name);
        }
        let gated = ModelConfig::shipped("PT_minilm_gated").unwrap().unwrap();
        assert_eq!(gated.gate, GateKind::Gesture);
        assert!(TrainingConfig::shipped().unwrap().weight_decay == 1e-4);
    }

    #[test]
    fn anchored_configurations_parse_and_an_anchor_needs_minilm_vectors_on_the_text_side() {
        let t = ModelConfig::shipped("T_anchored").unwrap().unwrap();
        assert_eq!(t.text.unwrap().anchor, Anchor::ZeroShot);
        let pt = ModelConfig::shipped("PT_anchored").unwrap().unwrap();
        assert_eq!(pt.text.unwrap().anchor, Anchor::ZeroShot);
        assert_eq!(pt.pose.unwrap().anchor, Anchor::None);
        assert_eq!(pt.pose.unwrap().category, CategoryEmbedding::None);
        // The paper's configurations serialise as before (no anchor key).
        let m = ModelConfig::shipped("PT_minilm").unwrap().unwrap();
        assert!(!serde_json::to_string(&m).unwrap().contains("anchor"));
        let bad = |text: &str| ModelConfig::from_toml("x", text).unwrap_err().to_string();
        assert!(
            bad("name = \"x\"\nkind = \"text\"\n[text]\ncategory = \"learned16\"\nanchor = \"zero_shot\"\n")
                .contains("minilm")
        );
        assert!(
            bad("name = \"x\"\nkind = \"pose\"\n[pose]\ncategory = \"none\"\nanchor = \"zero_shot\"\n")
                .contains("only a text pathway")
        );
        assert!(
            bad("name = \"x\"\nkind = \"text\"\ngate = \"evidence\"\n[text]\ncategory = \"minilm\"\n")
                .contains("fused")
        );
    }

    #[test]
    fn a_fused_model_needs_both_pathways() {
        assert!(
            ModelConfig::from_toml(
                "x",
                "name = \"x\"\nkind = \"fused\"\n[pose]\ncategory = \"none\"\n"
            )
            .is_err()
        );
    }
}
