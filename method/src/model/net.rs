//! The PoseRefer networks in candle: the pose pathway, the text pathway and the gate. The two
//! pathways share no parameter; each keeps its own category table or its own copy of the
//! frozen category vectors.
//!
//! The first layer of each scorer is linear in a concatenation whose parts vary per sample (the
//! utterance) or per category (the category embedding), not per candidate. It is computed in
//! parts: the category part once per category of the vocabulary, then gathered for each
//! candidate; the utterance part once per sample, then broadcast. This is exactly the paper's
//! layer (a split matrix product), only cheaper. Dropout follows each hidden ReLU, never an
//! input, so the split stays exact. Initial weights and dropout masks come from the project's
//! own seeded generator (candle cannot seed its CPU generator).

use std::collections::HashMap;
use std::sync::Arc;

use candle_core::{D, DType, Device, Result, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::config::{Anchor, CategoryEmbedding, GateKind, ModelConfig, ModelKind, TrainingConfig};

pub mod fused;
use fused::{Epilogue, Linear, PairSum};

/// Affordance features per candidate.
pub const POSE_FEATURES: usize = crate::affordance::FEATURES;
/// MiniLM width.
pub const TEXT_DIM: usize = poserefer_minilm::EMBEDDING_DIM;

/// The project's seeded generator, for initial weights and dropout masks.
#[derive(Debug)]
pub struct Rng64(pub ChaCha8Rng);

impl Rng64 {
    pub fn new(seed: u64) -> Self {
        Self(ChaCha8Rng::seed_from_u64(seed))
    }

    fn uniform(&mut self, n: usize, bound: f32) -> Vec<f32> {
        (0..n)
            .map(|_| self.0.random_range(-bound..=bound))
            .collect()
    }

    fn normal(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| StandardNormal.sample(&mut self.0)).collect()
    }

    /// An inverted-dropout mask: 0 with probability `p`, else `1 / (1 - p)`. Each decision
    /// takes 16 random bits (drawn in bulk: a draw per element cost more than the layers), so
    /// the rate is `p` rounded to a multiple of 1/65536.
    pub fn dropout_mask(&mut self, shape: (usize, usize), p: f32) -> Result<Tensor> {
        let v = self.dropout_values(shape.0 * shape.1, p);
        Tensor::from_vec(v, shape, &Device::Cpu)
    }

    /// The factors of [`Rng64::dropout_mask`] as a vector (the same draws).
    pub fn dropout_values(&mut self, n: usize, p: f32) -> Vec<f32> {
        self.dropout_words(n, p).factors()
    }

    /// The same draws as random words and a threshold, as the fused layers read them.
    fn dropout_words(&mut self, n: usize, p: f32) -> fused::Mask {
        let threshold = (f64::from(p) * 65536.0).round() as u32;
        let keep = (65536.0 / (65536.0 - f64::from(threshold))) as f32;
        // Little-endian u16 words of the byte stream, as `fill_bytes` would give them.
        let mut words = vec![0u16; n];
        rand::Rng::fill(&mut self.0, &mut words[..]);
        fused::Mask {
            words,
            threshold,
            keep,
        }
    }
}

/// A dense layer with PyTorch's default initialisation (uniform in +-1/sqrt(fan_in)).
#[derive(Debug)]
pub struct Dense {
    pub weight: Var,
    pub bias: Option<Var>,
    /// `W^T`, kept by [`Dense::freeze`] for a model that only scores: the fused layer wants
    /// `W^T` and would transpose `W` on every call otherwise (at one reference per call, the
    /// transposes cost as much as the products).
    transposed: Option<Arc<Vec<f32>>>,
}

impl Dense {
    fn new(rng: &mut Rng64, inputs: usize, outputs: usize, bias: bool) -> Result<Self> {
        let bound = 1.0 / (inputs as f32).sqrt();
        let weight = Var::from_vec(
            rng.uniform(inputs * outputs, bound),
            (outputs, inputs),
            &Device::Cpu,
        )?;
        let bias = if bias {
            Some(Var::from_vec(
                rng.uniform(outputs, bound),
                outputs,
                &Device::Cpu,
            )?)
        } else {
            None
        };
        Ok(Self {
            weight,
            bias,
            transposed: None,
        })
    }

    /// A layer whose weights and bias start at zero: the anchored text pathway's last layer,
    /// so that its correction is zero until training moves it.
    fn zeros(inputs: usize, outputs: usize) -> Result<Self> {
        Ok(Self {
            weight: Var::zeros((outputs, inputs), DType::F32, &Device::Cpu)?,
            bias: Some(Var::zeros(outputs, DType::F32, &Device::Cpu)?),
            transposed: None,
        })
    }

    /// Keeps `W^T` for scoring (see the field); [`Dense::thaw`] drops it.
    fn freeze(&mut self) -> Result<()> {
        let (n, k) = self.weight.as_tensor().dims2()?;
        let w = self.weight.as_tensor().flatten_all()?.to_vec1::<f32>()?;
        self.transposed = Some(Arc::new(fused::transpose(&w, n, k)));
        Ok(())
    }

    fn thaw(&mut self) {
        self.transposed = None;
    }

    /// The fused layer `act(x W^T + b) * mask` (see [`fused`]); `addend` replaces the bias by a
    /// table of rows (`[A, out]`, the bias folded in) gathered by `idx`, one per row of `x`.
    fn fused(
        &self,
        x: &Tensor,
        addend: Option<(&Tensor, &Arc<Vec<u32>>)>,
        epi: Epilogue,
    ) -> Result<Tensor> {
        let w = self.weight.as_tensor();
        let (a, idx) = match addend {
            Some((a, idx)) => (a.clone(), Some(idx.clone())),
            None => (self.bias_row()?, None),
        };
        x.contiguous()?.apply_op3(
            w,
            &a.contiguous()?,
            Linear {
                idx,
                epi,
                transposed: self.transposed.clone(),
            },
        )
    }

    /// The bias as one row `[1, out]` (zeros without a bias).
    fn bias_row(&self) -> Result<Tensor> {
        match &self.bias {
            Some(b) => b.as_tensor().reshape((1, b.as_tensor().dim(0)?)),
            None => Tensor::zeros(
                (1, self.weight.as_tensor().dim(0)?),
                DType::F32,
                &Device::Cpu,
            ),
        }
    }

    fn vars(&self, prefix: &str, out: &mut Vec<(String, Var)>) {
        out.push((format!("{prefix}.weight"), self.weight.clone()));
        if let Some(b) = &self.bias {
            out.push((format!("{prefix}.bias"), b.clone()));
        }
    }
}

/// A pathway's knowledge of categories: a learned table, a frozen buffer, or nothing.
#[derive(Debug)]
pub enum Categories {
    None,
    Learned(Var),
    Frozen(Tensor),
}

impl Categories {
    fn new(
        kind: CategoryEmbedding,
        n_categories: usize,
        learned_dim: usize,
        frozen: &Tensor,
        rng: &mut Rng64,
    ) -> Result<Self> {
        Ok(match kind {
            CategoryEmbedding::None => Categories::None,
            CategoryEmbedding::Learned16 => Categories::Learned(Var::from_vec(
                rng.normal(n_categories * learned_dim),
                (n_categories, learned_dim),
                &Device::Cpu,
            )?),
            // Each pathway holds its own copy: nothing is shared, not even a constant.
            CategoryEmbedding::Minilm => Categories::Frozen(frozen.copy()?),
        })
    }

    /// Appends rows for categories the pathway was not trained with (`vectors`: their frozen
    /// MiniLM vectors, `[k, 384]`). A frozen table takes those vectors, exactly what it would
    /// hold had the categories been in the training data. A learned table has nothing to go
    /// on: it takes the mean of its trained rows, the stated fallback that evaluation uses only
    /// when asked (`runner::Scoring::unseen_fallback`).
    pub fn extend(&mut self, vectors: &Tensor) -> Result<()> {
        let k = vectors.dim(0)?;
        if k == 0 {
            return Ok(());
        }
        match self {
            Categories::None => {}
            Categories::Frozen(t) => *t = Tensor::cat(&[&*t, vectors], 0)?,
            Categories::Learned(v) => {
                let table = v.as_tensor();
                let mean = table.mean_keepdim(0)?.repeat((k, 1))?;
                *v = Var::from_tensor(&Tensor::cat(&[table, &mean], 0)?)?;
            }
        }
        Ok(())
    }

    /// The kind of table, as configured.
    pub fn kind(&self) -> Option<CategoryEmbedding> {
        match self {
            Categories::None => None,
            Categories::Learned(_) => Some(CategoryEmbedding::Learned16),
            Categories::Frozen(_) => Some(CategoryEmbedding::Minilm),
        }
    }

    fn table(&self) -> Option<Tensor> {
        match self {
            Categories::None => None,
            Categories::Learned(v) => Some(v.as_tensor().clone()),
            Categories::Frozen(t) => Some(t.clone()),
        }
    }
}

/// One batch of references. Candidates are padded to the batch's largest room; `mask` says
/// which are real.
#[derive(Debug)]
pub struct Batch {
    /// `[B, n, 6]`.
    pub features: Tensor,
    /// `[B, 384]`.
    pub utterance: Tensor,
    /// `[B, 384]`: the phrase's embedding where the reference has one, else the utterance's
    /// (what the anchored text pathway reads besides the utterance).
    pub phrase: Tensor,
    /// `[B * n]` category index of each candidate (any valid index for padding).
    pub categories: Tensor,
    /// `[B, n]`: 1 for a real candidate, 0 for padding.
    pub mask: Tensor,
    /// `[B]` target index.
    pub targets: Tensor,
    /// `[B, 1]` gesture classifier score.
    pub gesture: Tensor,
    pub b: usize,
    pub n: usize,
}

/// Dropout during training: the generator and the rate.
#[derive(Debug)]
pub struct Dropout<'a> {
    pub rng: &'a mut Rng64,
    pub p: f32,
}

/// A hidden layer's epilogue: ReLU, then dropout when training (masks drawn in layer order).
fn hidden(rows: usize, cols: usize, dropout: &mut Option<Dropout<'_>>) -> Epilogue {
    let mask = match dropout {
        Some(d) if d.p > 0.0 => Some(Arc::new(d.rng.dropout_words(rows * cols, d.p))),
        _ => None,
    };
    Epilogue { relu: true, mask }
}

/// Each candidate's category index, for the fused layers' gathers.
fn category_indices(batch: &Batch) -> Result<Arc<Vec<u32>>> {
    Ok(Arc::new(batch.categories.to_vec1::<u32>()?))
}

/// The pose pathway: (6 + |E_pose|) -> 128 -> 128 encoder, 128 -> 128 -> 1 scorer.
#[derive(Debug)]
pub struct PosePathway {
    pub categories: Categories,
    l1_features: Dense,
    l1_category: Option<Dense>,
    l2: Dense,
    l3: Dense,
    l4: Dense,
    /// The category part of the first layer, kept while frozen (it depends on the weights and
    /// the table only, not on the reference).
    frozen_per_category: Option<Tensor>,
}

impl PosePathway {
    pub(crate) fn new(
        kind: CategoryEmbedding,
        tc: &TrainingConfig,
        n_categories: usize,
        frozen: &Tensor,
        rng: &mut Rng64,
    ) -> Result<Self> {
        let h = tc.hidden;
        let de = kind.dim(tc.learned_category_dim);
        let fan_in = POSE_FEATURES + de;
        // The first layer's columns are split by input part; both parts use the whole layer's
        // fan-in for their initial range, as the unsplit layer would.
        let mut l1_features = Dense::new(rng, POSE_FEATURES, h, true)?;
        let mut l1_category = if de > 0 {
            Some(Dense::new(rng, de, h, false)?)
        } else {
            None
        };
        rescale(&mut l1_features, rng, fan_in)?;
        if let Some(l) = l1_category.as_mut() {
            rescale(l, rng, fan_in)?;
        }
        Ok(Self {
            categories: Categories::new(kind, n_categories, tc.learned_category_dim, frozen, rng)?,
            l1_features,
            l1_category,
            l2: Dense::new(rng, h, h, true)?,
            l3: Dense::new(rng, h, h, true)?,
            l4: Dense::new(rng, h, 1, true)?,
            frozen_per_category: None,
        })
    }

    /// The category part once per category, the first layer's bias folded in (`None` without
    /// categories).
    fn per_category(&self) -> Result<Option<Tensor>> {
        let (Some(table), Some(l)) = (self.categories.table(), &self.l1_category) else {
            return Ok(None);
        };
        l.fused(
            &table,
            Some((
                &self.l1_features.bias_row()?,
                &Arc::new(vec![0; table.dim(0)?]),
            )),
            Epilogue::default(),
        )
        .map(Some)
    }

    /// Scores `[B, n]`.
    pub fn forward(&self, batch: &Batch, dropout: &mut Option<Dropout<'_>>) -> Result<Tensor> {
        let rows = batch.b * batch.n;
        let x = batch.features.reshape((rows, POSE_FEATURES))?;
        let h = self.l1_features.weight.as_tensor().dim(0)?;
        let per_category = match &self.frozen_per_category {
            Some(t) => Some(t.clone()),
            None => self.per_category()?,
        };
        let h = match per_category {
            // Gathered for each candidate inside the fused layer.
            Some(per_category) => {
                let idx = category_indices(batch)?;
                self.l1_features
                    .fused(&x, Some((&per_category, &idx)), hidden(rows, h, dropout))?
            }
            None => self.l1_features.fused(&x, None, hidden(rows, h, dropout))?,
        };
        let h = self.l2.fused(&h, None, hidden(rows, h.dim(1)?, dropout))?;
        let h = self.l3.fused(&h, None, hidden(rows, h.dim(1)?, dropout))?;
        self.l4
            .fused(&h, None, Epilogue::default())?
            .reshape((batch.b, batch.n))
    }

    fn layers(&mut self) -> impl Iterator<Item = &mut Dense> {
        [
            &mut self.l1_features,
            &mut self.l2,
            &mut self.l3,
            &mut self.l4,
        ]
        .into_iter()
        .chain(self.l1_category.as_mut())
    }

    /// Keeps what does not depend on the reference (see [`PoseRefer::freeze`]).
    fn freeze(&mut self) -> Result<()> {
        self.frozen_per_category = None;
        for l in self.layers() {
            l.freeze()?;
        }
        self.frozen_per_category = self.per_category()?;
        Ok(())
    }

    fn thaw(&mut self) {
        self.frozen_per_category = None;
        self.layers().for_each(Dense::thaw);
    }

    fn is_frozen(&self) -> bool {
        self.l1_features.transposed.is_some()
    }

    fn vars(&self, out: &mut Vec<(String, Var)>) {
        if let Categories::Learned(v) = &self.categories {
            out.push(("pose.category_table".into(), v.clone()));
        }
        self.l1_features.vars("pose.l1_features", out);
        if let Some(l) = &self.l1_category {
            l.vars("pose.l1_category", out);
        }
        self.l2.vars("pose.l2", out);
        self.l3.vars("pose.l3", out);
        self.l4.vars("pose.l4", out);
    }
}

/// The text pathway: 384 -> 128 projection, broadcast over candidates, concatenated with
/// E_text, 128 + |E_text| -> 128 -> 1.
///
/// Anchored (T_anchored, PT_anchored; beyond the paper): the score of candidate `i` is
/// `b * cos(phrase, name_i) + f(utterance, phrase, E_text_i)`, the zero-shot cosine of the
/// phrase (else the utterance) with the candidate's category name (the frozen MiniLM table)
/// times a learned scale `b = exp(log_b)`, plus the paper's MLP as a correction reading both
/// texts (768 -> 128 projection) and E_text, whose last layer starts at zero: at the start
/// the pathway ranks exactly as the zero-shot phrase baseline, and training moves it only as
/// far as lowering the stand-in's loss takes it.
#[derive(Debug)]
pub struct TextPathway {
    pub categories: Categories,
    projection: Dense,
    l1_utterance: Dense,
    l1_category: Option<Dense>,
    out: Dense,
    /// `log b`, the log of the anchored pathway's scale on the cosine (`None`: not anchored).
    anchor_log_scale: Option<Var>,
    /// The category part of the first layer, kept while frozen.
    frozen_per_category: Option<(Tensor, bool)>,
    /// The category table's values, kept while frozen (anchored pathways).
    frozen_table_values: Option<Arc<Vec<f32>>>,
}

/// Where the anchored text pathway's scale on the cosine starts: 20, the scale of the cosine
/// in the contrastive loss all-MiniLM-L6-v2 was trained with (sentence-transformers'
/// `MultipleNegativesRankingLoss`, scale 20), so that at the start its softmax over the
/// candidates is the one MiniLM's own training used.
pub const ANCHOR_SCALE_START: f32 = 20.0;

impl TextPathway {
    pub(crate) fn new(
        kind: CategoryEmbedding,
        anchor: Anchor,
        tc: &TrainingConfig,
        n_categories: usize,
        frozen: &Tensor,
        rng: &mut Rng64,
    ) -> Result<Self> {
        let h = tc.hidden;
        let de = kind.dim(tc.learned_category_dim);
        let anchored = anchor == Anchor::ZeroShot;
        let inputs = if anchored { 2 * TEXT_DIM } else { TEXT_DIM };
        let projection = Dense::new(rng, inputs, h, true)?;
        let mut l1_utterance = Dense::new(rng, h, h, true)?;
        let mut l1_category = if de > 0 {
            Some(Dense::new(rng, de, h, false)?)
        } else {
            None
        };
        rescale(&mut l1_utterance, rng, h + de)?;
        if let Some(l) = l1_category.as_mut() {
            rescale(l, rng, h + de)?;
        }
        let categories = Categories::new(kind, n_categories, tc.learned_category_dim, frozen, rng)?;
        let out = if anchored {
            Dense::zeros(h, 1)?
        } else {
            Dense::new(rng, h, 1, true)?
        };
        let anchor_log_scale = if anchored {
            Some(Var::from_vec(
                vec![ANCHOR_SCALE_START.ln()],
                1,
                &Device::Cpu,
            )?)
        } else {
            None
        };
        Ok(Self {
            categories,
            projection,
            l1_utterance,
            l1_category,
            out,
            anchor_log_scale,
            frozen_per_category: None,
            frozen_table_values: None,
        })
    }

    /// Whether the pathway is anchored to the zero-shot cosine.
    pub fn is_anchored(&self) -> bool {
        self.anchor_log_scale.is_some()
    }

    /// The scale `b` on the cosine of an anchored pathway.
    pub fn anchor_scale(&self) -> Option<f32> {
        let v = self.anchor_log_scale.as_ref()?;
        v.as_tensor()
            .to_vec1::<f32>()
            .ok()?
            .first()
            .map(|x| x.exp())
    }

    /// The category part once per category, and whether there are categories (zero rows
    /// without them).
    fn per_category(&self, width: usize) -> Result<(Tensor, bool)> {
        Ok(match (self.categories.table(), &self.l1_category) {
            (Some(table), Some(l)) => (l.fused(&table, None, Epilogue::default())?, true),
            _ => (Tensor::zeros((1, width), DType::F32, &Device::Cpu)?, false),
        })
    }

    /// The category table's values (`[C * 384]`).
    fn table_values(&self) -> Result<Arc<Vec<f32>>> {
        if let Some(t) = &self.frozen_table_values {
            return Ok(t.clone());
        }
        let Some(table) = self.categories.table() else {
            candle_core::bail!("an anchored text pathway needs its category vectors");
        };
        Ok(Arc::new(table.flatten_all()?.to_vec1::<f32>()?))
    }

    /// `[B, n]`: the zero-shot cosine of each sample's phrase with each candidate's category
    /// name (a constant: nothing learned reaches it). The same arithmetic as
    /// `eval::zero_shot_of(.., Phrase)` on the same vectors.
    fn anchor_cosines(&self, batch: &Batch) -> Result<Tensor> {
        let table = self.table_values()?;
        let phrase = batch.phrase.flatten_all()?.to_vec1::<f32>()?;
        let cats = batch.categories.to_vec1::<u32>()?;
        let rows = table.len() / TEXT_DIM;
        let mut out = Vec::with_capacity(batch.b * batch.n);
        for (r, &c) in cats.iter().enumerate() {
            let b = r / batch.n.max(1);
            let p = &phrase[b * TEXT_DIM..(b + 1) * TEXT_DIM];
            let c = c as usize;
            if c >= rows {
                candle_core::bail!("category index {c} out of range for {rows} rows");
            }
            out.push(super::eval::cosine(
                p,
                &table[c * TEXT_DIM..(c + 1) * TEXT_DIM],
            ));
        }
        Tensor::from_vec(out, (batch.b, batch.n), &Device::Cpu)
    }

    fn layers(&mut self) -> impl Iterator<Item = &mut Dense> {
        [&mut self.projection, &mut self.l1_utterance, &mut self.out]
            .into_iter()
            .chain(self.l1_category.as_mut())
    }

    /// Keeps what does not depend on the reference (see [`PoseRefer::freeze`]).
    fn freeze(&mut self) -> Result<()> {
        self.frozen_per_category = None;
        self.frozen_table_values = None;
        for l in self.layers() {
            l.freeze()?;
        }
        let width = self.l1_utterance.weight.as_tensor().dim(0)?;
        self.frozen_per_category = Some(self.per_category(width)?);
        if self.is_anchored() {
            self.frozen_table_values = Some(self.table_values()?);
        }
        Ok(())
    }

    fn thaw(&mut self) {
        self.frozen_per_category = None;
        self.frozen_table_values = None;
        self.layers().for_each(Dense::thaw);
    }

    fn is_frozen(&self) -> bool {
        self.projection.transposed.is_some()
    }

    /// Scores `[B, n]`.
    pub fn forward(&self, batch: &Batch, dropout: &mut Option<Dropout<'_>>) -> Result<Tensor> {
        let input = if self.is_anchored() {
            Tensor::cat(&[&batch.utterance, &batch.phrase], 1)?
        } else {
            batch.utterance.clone()
        };
        let p = self.projection.fused(&input, None, Epilogue::default())?;
        // The utterance part once per sample, `[B, H]` (with the layer's bias).
        let u = self.l1_utterance.fused(&p, None, Epilogue::default())?;
        let width = u.dim(1)?;
        let rows = batch.b * batch.n;
        // The category part once per category (zero without categories), then the two parts
        // summed for each candidate inside the fused layer.
        let (per_category, has_categories) = match &self.frozen_per_category {
            Some(kept) => kept.clone(),
            None => self.per_category(width)?,
        };
        let idx = if has_categories {
            Some(category_indices(batch)?)
        } else {
            None
        };
        let h = u.apply_op2(
            &per_category,
            PairSum {
                per: batch.n,
                idx,
                epi: hidden(rows, width, dropout),
            },
        )?;
        let f = self
            .out
            .fused(&h, None, Epilogue::default())?
            .reshape((batch.b, batch.n))?;
        match &self.anchor_log_scale {
            None => Ok(f),
            Some(log_b) => {
                let b = log_b.as_tensor().exp()?.reshape((1, 1))?;
                self.anchor_cosines(batch)?.broadcast_mul(&b)?.add(&f)
            }
        }
    }

    fn vars(&self, out: &mut Vec<(String, Var)>) {
        if let Categories::Learned(v) = &self.categories {
            out.push(("text.category_table".into(), v.clone()));
        }
        self.projection.vars("text.projection", out);
        self.l1_utterance.vars("text.l1_utterance", out);
        if let Some(l) = &self.l1_category {
            l.vars("text.l1_category", out);
        }
        self.out.vars("text.out", out);
        if let Some(v) = &self.anchor_log_scale {
            out.push(("text.anchor_log_scale".into(), v.clone()));
        }
    }
}

/// Redraws a split layer's weights with the whole layer's fan-in.
fn rescale(l: &mut Dense, rng: &mut Rng64, fan_in: usize) -> Result<()> {
    let bound = 1.0 / (fan_in as f32).sqrt();
    let (o, i) = l.weight.as_tensor().dims2()?;
    l.weight = Var::from_vec(rng.uniform(o * i, bound), (o, i), &Device::Cpu)?;
    if let Some(b) = &l.bias {
        let n = b.as_tensor().dim(0)?;
        l.bias = Some(Var::from_vec(rng.uniform(n, bound), n, &Device::Cpu)?);
    }
    Ok(())
}

/// The gate: `a = sigmoid(w)`, `sigmoid(w0 + w1 * g)` for the gesture gate, or
/// `sigmoid(w0 + w . e)` for the evidence gate ([`evidence`]); zero at start.
#[derive(Debug)]
pub struct Gate {
    pub kind: GateKind,
    pub w: Var,
}

/// How many numbers the evidence gate reads of a reference ([`evidence`]).
pub const EVIDENCE: usize = 2;

impl Gate {
    pub(crate) fn new(kind: GateKind) -> Result<Self> {
        let n = match kind {
            GateKind::Scalar => 1,
            GateKind::Gesture => 2,
            GateKind::Evidence => 1 + EVIDENCE,
        };
        Ok(Self {
            kind,
            w: Var::zeros(n, DType::F32, &Device::Cpu)?,
        })
    }

    /// `[B, 1]`. `evidence`: `[B, EVIDENCE]` ([`evidence`]), read by the evidence gate only.
    pub fn alpha(&self, batch: &Batch, evidence: Option<&Tensor>) -> Result<Tensor> {
        let w = self.w.as_tensor();
        let logit = match self.kind {
            GateKind::Scalar => w
                .reshape((1, 1))?
                .broadcast_as((batch.b, 1))?
                .contiguous()?,
            GateKind::Gesture => {
                let w0 = w.narrow(0, 0, 1)?.reshape((1, 1))?;
                let w1 = w.narrow(0, 1, 1)?.reshape((1, 1))?;
                batch.gesture.broadcast_mul(&w1)?.broadcast_add(&w0)?
            }
            GateKind::Evidence => {
                let Some(e) = evidence else {
                    candle_core::bail!("the evidence gate needs both pathways' scores");
                };
                return self.alpha_of_evidence(e);
            }
        };
        candle_nn::ops::sigmoid(&logit)
    }

    /// The evidence gate's `a`, `[B, 1]`, from `e: [B, EVIDENCE]` ([`evidence`]): what
    /// [`Gate::alpha`] computes for it, and what fusion calls online.
    pub fn alpha_of_evidence(&self, e: &Tensor) -> Result<Tensor> {
        candle_nn::ops::sigmoid(&evidence_logit(self.w.as_tensor(), e)?)
    }
}

/// `w0 + w[1..] . e` per row of `e: [B, EVIDENCE]`, `[B, 1]`.
fn evidence_logit(w: &Tensor, e: &Tensor) -> Result<Tensor> {
    let w0 = w.narrow(0, 0, 1)?.reshape((1, 1))?;
    let we = w.narrow(0, 1, EVIDENCE)?.reshape((EVIDENCE, 1))?;
    e.matmul(&we)?.broadcast_add(&w0)
}

/// What the evidence gate reads of one reference, `[B, EVIDENCE]`, from the two pathways' raw
/// scores `[B, n]` over the real candidates (`mask`): for the text pathway, then the pose
/// pathway, the largest of its z-normalised scores, how far its best candidate stands out
/// from the rest in units of their spread (about 2 when a pathway's scores are noise over
/// 45 candidates; about `sqrt(n - 1)` when one candidate stands alone; lower when it picks a
/// group, as the text pathway does on "the chair" among six). A z-score, so the scale of a
/// pathway's scores, free under z-normalised fusion, does not move it. The text pathway
/// anchored on the cosine of "that lamp" stands out; on "that one" or "one of those" it does
/// not, and there the paper's single gate let its z-normalised noise pull the fused ranking
/// away from the pose pathway. Fusion computes the same from the scores it receives: nothing
/// else is needed online. The evidence is an observation of the pathways, not a path for
/// their gradients (detached).
pub fn evidence(pose: &Tensor, text: &Tensor, mask: &Tensor, eps: f64) -> Result<Tensor> {
    let standout = |s: &Tensor| -> Result<Tensor> {
        let z = znorm(&s.detach(), mask, eps)?;
        masked(&z, mask)?.max_keepdim(1)
    };
    Tensor::cat(&[&standout(text)?, &standout(pose)?], 1)
}

/// z-normalises scores over the real candidates of each sample: `(s - mean) / sqrt(var + eps)`,
/// padding set to 0. Constant scores give zeros, never NaN.
pub fn znorm(s: &Tensor, mask: &Tensor, eps: f64) -> Result<Tensor> {
    let count = mask.sum_keepdim(1)?;
    let mean = s.mul(mask)?.sum_keepdim(1)?.div(&count)?;
    let centred = s.broadcast_sub(&mean)?.mul(mask)?;
    let var = centred.sqr()?.sum_keepdim(1)?.div(&count)?;
    centred.broadcast_div(&(var + eps)?.sqrt()?)
}

/// The fused score of a fused configuration, in one place for training, offline evaluation
/// and the fusion stage (so online equals offline by construction): each pathway's raw scores
/// `[B, n]` z-normalised over the real candidates (`mask`); with both pathways
/// `a * z(pose) + (1 - a) * z(text)`, `a` (`[B, 1]`) from `gate`, which is called only then;
/// with one, its z-scores alone. The logits (padding not masked), the gate if used, and the mode; `None`
/// when neither pathway scored.
pub fn fuse(
    pose: Option<&Tensor>,
    text: Option<&Tensor>,
    mask: &Tensor,
    gate: impl FnOnce() -> Result<Tensor>,
    eps: f64,
) -> Result<Option<(Tensor, Option<Tensor>, Mode)>> {
    Ok(match (pose, text) {
        (Some(p), Some(t)) => {
            let (zp, zt) = (znorm(p, mask, eps)?, znorm(t, mask, eps)?);
            let a = gate()?;
            let logits = zp
                .broadcast_mul(&a)?
                .add(&zt.broadcast_mul(&a.affine(-1.0, 1.0)?)?)?;
            Some((logits, Some(a), Mode::Fused))
        }
        (Some(p), None) => Some((znorm(p, mask, eps)?, None, Mode::PoseOnly)),
        (None, Some(t)) => Some((znorm(t, mask, eps)?, None, Mode::TextOnly)),
        (None, None) => None,
    })
}

/// Logits with padding pushed far below any real candidate, for softmax and ranking.
pub fn masked(logits: &Tensor, mask: &Tensor) -> Result<Tensor> {
    logits.add(&((mask - 1.0)? * 1e4)?)
}

/// Mean cross-entropy over the real candidates.
pub fn cross_entropy(logits: &Tensor, mask: &Tensor, targets: &Tensor) -> Result<Tensor> {
    let logp = candle_nn::ops::log_softmax(&masked(logits, mask)?, D::Minus1)?;
    let picked = logp.gather(&targets.unsqueeze(1)?, 1)?;
    picked.neg()?.mean_all()
}

/// What the model says about a batch.
#[derive(Debug)]
pub struct Output {
    /// `[B, n]` (padding not yet masked).
    pub logits: Tensor,
    /// `[B, 1]` for fused models.
    pub alpha: Option<Tensor>,
}

/// Which pathways a fused model scores with: both, or one alone (the other is down).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Fused,
    PoseOnly,
    TextOnly,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Fused => "fused",
            Mode::PoseOnly => "pose_only",
            Mode::TextOnly => "text_only",
        }
    }
}

/// One trained (or to-be-trained) model of one configuration.
#[derive(Debug)]
pub struct PoseRefer {
    pub config: ModelConfig,
    pub znorm_eps: f64,
    pub pose: Option<PosePathway>,
    pub text: Option<TextPathway>,
    pub gate: Option<Gate>,
}

impl PoseRefer {
    /// A freshly initialised model. `category_vectors`: `[C, 384]` frozen MiniLM vectors.
    pub fn new(
        config: &ModelConfig,
        tc: &TrainingConfig,
        category_vectors: &Tensor,
        seed: u64,
    ) -> Result<Self> {
        let n_categories = category_vectors.dim(0)?;
        // Each pathway draws from its own stream, so adding one does not change the other's start.
        let mut pose_rng = Rng64::new(seed ^ 0x706f_7365);
        let mut text_rng = Rng64::new(seed ^ 0x7465_7874);
        let pose = match (config.uses_pose(), config.pose) {
            (true, Some(p)) => Some(PosePathway::new(
                p.category,
                tc,
                n_categories,
                category_vectors,
                &mut pose_rng,
            )?),
            _ => None,
        };
        let text = match (config.uses_text(), config.text) {
            (true, Some(p)) => Some(TextPathway::new(
                p.category,
                p.anchor,
                tc,
                n_categories,
                category_vectors,
                &mut text_rng,
            )?),
            _ => None,
        };
        let gate = if config.kind == ModelKind::Fused {
            Some(Gate::new(config.gate)?)
        } else {
            None
        };
        Ok(Self {
            config: config.clone(),
            znorm_eps: tc.znorm_eps,
            pose,
            text,
            gate,
        })
    }

    /// Scores a batch. Single-pathway models give their raw scores; fused models give
    /// `a * z(pose) + (1 - a) * z(text)`, or one z-normalised pathway alone.
    pub fn forward(
        &self,
        batch: &Batch,
        mode: Mode,
        mut dropout: Option<Dropout<'_>>,
    ) -> Result<Output> {
        match (self.config.kind, &self.pose, &self.text) {
            (ModelKind::Pose, Some(p), _) if mode != Mode::TextOnly => Ok(Output {
                logits: p.forward(batch, &mut dropout)?,
                alpha: None,
            }),
            (ModelKind::Text, _, Some(t)) if mode != Mode::PoseOnly => Ok(Output {
                logits: t.forward(batch, &mut dropout)?,
                alpha: None,
            }),
            (ModelKind::Fused, Some(p), Some(t)) => {
                let zp = match mode {
                    Mode::TextOnly => None,
                    _ => Some(p.forward(batch, &mut dropout)?),
                };
                let zt = match mode {
                    Mode::PoseOnly => None,
                    _ => Some(t.forward(batch, &mut dropout)?),
                };
                let gate = || match &self.gate {
                    Some(g) => {
                        let e = match (g.kind, &zp, &zt) {
                            (GateKind::Evidence, Some(p), Some(t)) => {
                                Some(evidence(p, t, &batch.mask, self.znorm_eps)?)
                            }
                            _ => None,
                        };
                        g.alpha(batch, e.as_ref())
                    }
                    None => Tensor::full(0.5f32, (batch.b, 1), &Device::Cpu),
                };
                match fuse(zp.as_ref(), zt.as_ref(), &batch.mask, gate, self.znorm_eps)? {
                    Some((logits, alpha, _)) => Ok(Output { logits, alpha }),
                    None => candle_core::bail!("no pathway scored"),
                }
            }
            _ => candle_core::bail!(
                "configuration {} has no pathway to score with",
                self.config.name
            ),
        }
    }

    /// Appends rows for categories the model was not trained with to each pathway's table
    /// (see [`Categories::extend`]): `vectors` are their frozen MiniLM vectors, `[k, 384]`.
    pub fn extend_categories(&mut self, vectors: &Tensor) -> Result<()> {
        if let Some(p) = self.pose.as_mut() {
            p.categories.extend(vectors)?;
            if p.is_frozen() {
                p.freeze()?;
            }
        }
        if let Some(t) = self.text.as_mut() {
            t.categories.extend(vectors)?;
            if t.is_frozen() {
                t.freeze()?;
            }
        }
        Ok(())
    }

    /// Makes the model one that only scores, as the stages and `eval` use it: each layer keeps
    /// `W^T` and each pathway the category part of its first layer, which otherwise every
    /// forward computes again. The scores are the same bits (the same arithmetic on the same
    /// values). Loading parameters ([`PoseRefer::load`]) thaws it; training never freezes.
    pub fn freeze(&mut self) -> Result<()> {
        if let Some(p) = self.pose.as_mut() {
            p.freeze()?;
        }
        if let Some(t) = self.text.as_mut() {
            t.freeze()?;
        }
        Ok(())
    }

    fn thaw(&mut self) {
        if let Some(p) = self.pose.as_mut() {
            p.thaw();
        }
        if let Some(t) = self.text.as_mut() {
            t.thaw();
        }
    }

    /// Every learned parameter, named.
    pub fn vars(&self) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        if let Some(p) = &self.pose {
            p.vars(&mut out);
        }
        if let Some(t) = &self.text {
            t.vars(&mut out);
        }
        if let Some(g) = &self.gate {
            out.push(("gate.w".into(), g.w.clone()));
        }
        out
    }

    /// The learned parameters of one part (`pose`, `text`, `gate`), for its own file.
    pub fn tensors(&self, part: &str) -> HashMap<String, Tensor> {
        self.vars()
            .into_iter()
            .filter(|(n, _)| n.split('.').next() == Some(part))
            .map(|(n, v)| (n, v.as_tensor().clone()))
            .collect()
    }

    /// Replaces parameters by loaded ones (same names and shapes).
    pub fn load(&mut self, tensors: &HashMap<String, Tensor>) -> Result<()> {
        self.thaw();
        for (name, var) in self.vars() {
            if let Some(t) = tensors.get(&name) {
                if t.dims() != var.as_tensor().dims() {
                    candle_core::bail!(
                        "{name}: shape {:?} in the file, {:?} in the model",
                        t.dims(),
                        var.as_tensor().dims()
                    );
                }
                var.set(t)?;
            } else if name
                .split('.')
                .next()
                .is_some_and(|p| tensors.keys().any(|k| k.starts_with(p)))
            {
                candle_core::bail!("{name}: missing from the file");
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn unseen_categories_extend_frozen_tables_with_their_vectors_and_learned_ones_with_the_mean() {
        let rows = |c: &Categories| -> Vec<Vec<f32>> { c.table().unwrap().to_vec2().unwrap() };
        let new = Tensor::new(&[[7f32, 8.0], [9.0, 10.0]], &Device::Cpu).unwrap();
        let mut frozen = Categories::Frozen(Tensor::new(&[[1f32, 2.0]], &Device::Cpu).unwrap());
        frozen.extend(&new).unwrap();
        assert_eq!(rows(&frozen), [[1.0, 2.0], [7.0, 8.0], [9.0, 10.0]]);
        let mut learned = Categories::Learned(
            Var::from_tensor(&Tensor::new(&[[1f32, 2.0], [3.0, 6.0]], &Device::Cpu).unwrap())
                .unwrap(),
        );
        learned.extend(&new).unwrap();
        assert_eq!(
            rows(&learned),
            [[1.0, 2.0], [3.0, 6.0], [2.0, 4.0], [2.0, 4.0]]
        );
        let mut none = Categories::None;
        none.extend(&new).unwrap();
        assert!(none.table().is_none());
    }

    /// A frozen model (what the stages and `eval` score with) gives the same bits as the
    /// model it was made from, for every shipped configuration with pathways, also after
    /// categories were added to its tables.
    #[test]
    fn a_frozen_model_scores_the_same_bits_also_after_new_categories() {
        use super::super::config::{ModelConfig, TrainingConfig};
        let tc = TrainingConfig::shipped().unwrap();
        let dev = Device::Cpu;
        let c = 5;
        let vectors = Tensor::randn(0f32, 1.0, (c, TEXT_DIM), &dev).unwrap();
        let n = 4;
        let batch = |cats: Vec<u32>| Batch {
            features: Tensor::randn(0f32, 1.0, (1, n, POSE_FEATURES), &dev).unwrap(),
            utterance: Tensor::randn(0f32, 1.0, (1, TEXT_DIM), &dev).unwrap(),
            phrase: Tensor::randn(0f32, 1.0, (1, TEXT_DIM), &dev).unwrap(),
            categories: Tensor::from_vec(cats, n, &dev).unwrap(),
            mask: Tensor::ones((1, n), DType::F32, &dev).unwrap(),
            targets: Tensor::zeros(1, DType::U32, &dev).unwrap(),
            gesture: Tensor::zeros((1, 1), DType::F32, &dev).unwrap(),
            b: 1,
            n,
        };
        for name in [
            "PT",
            "PT_minilm",
            "PT_nocat",
            "T_minilm",
            "P",
            "T_anchored",
            "PT_anchored",
        ] {
            let config = ModelConfig::shipped(name).unwrap().unwrap();
            let plain = PoseRefer::new(&config, &tc, &vectors, 3).unwrap();
            let mut frozen = PoseRefer::new(&config, &tc, &vectors, 3).unwrap();
            frozen.freeze().unwrap();
            let scores = |m: &PoseRefer, b: &Batch| -> Vec<Vec<u32>> {
                [
                    m.pose.as_ref().map(|p| p.forward(b, &mut None).unwrap()),
                    m.text.as_ref().map(|t| t.forward(b, &mut None).unwrap()),
                ]
                .into_iter()
                .flatten()
                .map(|t| {
                    t.flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap()
                        .iter()
                        .map(|v| v.to_bits())
                        .collect()
                })
                .collect()
            };
            let b = batch(vec![0, 4, 2, 4]);
            assert_eq!(scores(&frozen, &b), scores(&plain, &b), "{name}");
            assert!(!scores(&plain, &b).is_empty(), "{name}: no pathway scored");
            let more = Tensor::randn(0f32, 1.0, (2, TEXT_DIM), &dev).unwrap();
            let mut plain = plain;
            plain.extend_categories(&more).unwrap();
            frozen.extend_categories(&more).unwrap();
            let b = batch(vec![6, 5, 0, 1]);
            assert_eq!(
                scores(&frozen, &b),
                scores(&plain, &b),
                "{name} with new categories"
            );
        }
    }

    #[test]
    fn znorm_of_constant_scores_is_zero_not_nan() {
        let s = Tensor::new(&[[2.5f32, 2.5, 2.5, 9.0]], &Device::Cpu).unwrap();
        let mask = Tensor::new(&[[1f32, 1.0, 1.0, 0.0]], &Device::Cpu).unwrap();
        let z: Vec<f32> = znorm(&s, &mask, 1e-5)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(z.iter().all(|v| v.is_finite() && v.abs() < 1e-3), "{z:?}");
    }

    #[test]
    fn znorm_ignores_padding() {
        let s = Tensor::new(&[[1f32, 2.0, 3.0, 100.0]], &Device::Cpu).unwrap();
        let mask = Tensor::new(&[[1f32, 1.0, 1.0, 0.0]], &Device::Cpu).unwrap();
        let z: Vec<f32> = znorm(&s, &mask, 0.0)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let k = (1.5f32).sqrt().recip() * 1.5f32.sqrt();
        assert!(
            (z[0] + 1.2247449).abs() < 1e-5 && z[1].abs() < 1e-6 && (z[2] - 1.2247449).abs() < 1e-5,
            "{z:?} {k}"
        );
        assert_eq!(z[3], 0.0);
    }

    #[test]
    fn cross_entropy_ignores_padded_candidates() {
        let logits = Tensor::new(&[[0.0f32, 1.0, 50.0]], &Device::Cpu).unwrap();
        let mask = Tensor::new(&[[1f32, 1.0, 0.0]], &Device::Cpu).unwrap();
        let t = Tensor::new(&[1u32], &Device::Cpu).unwrap();
        let ce: f32 = cross_entropy(&logits, &mask, &t)
            .unwrap()
            .to_scalar()
            .unwrap();
        let want = -(1f32.exp() / (1.0 + 1f32.exp())).ln();
        assert!((ce - want).abs() < 1e-5, "{ce} {want}");
    }

    #[test]
    fn dropout_values_are_the_byte_stream_read_as_little_endian_words() {
        // The stream the masks were first drawn from: 2 bytes per decision.
        let mut bytes = vec![0u8; 2 * 1001];
        rand::RngCore::fill_bytes(&mut Rng64::new(11).0, &mut bytes);
        let threshold = (0.3f64 * 65536.0).round() as u32;
        let keep = (65536.0 / (65536.0 - f64::from(threshold))) as f32;
        let want: Vec<f32> = bytes
            .chunks_exact(2)
            .map(|b| {
                if u32::from(u16::from_le_bytes([b[0], b[1]])) < threshold {
                    0.0
                } else {
                    keep
                }
            })
            .collect();
        assert_eq!(Rng64::new(11).dropout_values(1001, 0.3), want);
    }

    #[test]
    fn dropout_masks_are_reproducible() {
        let a: Vec<f32> = Rng64::new(3)
            .dropout_mask((4, 8), 0.3)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let b: Vec<f32> = Rng64::new(3)
            .dropout_mask((4, 8), 0.3)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(a, b);
        assert!(a.iter().all(|&v| v == 0.0 || (v - 1.0 / 0.7).abs() < 1e-4));
        let big: Vec<f32> = Rng64::new(4)
            .dropout_mask((1000, 100), 0.3)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let dropped = big.iter().filter(|&&v| v == 0.0).count() as f64 / big.len() as f64;
        assert!((dropped - 0.3).abs() < 0.01, "{dropped}");
    }
}
