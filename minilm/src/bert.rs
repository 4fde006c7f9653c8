//! BERT encoder forward pass, shaped like candle-transformers' `bert.rs` (one struct per layer,
//! `load(vb, cfg)` and `forward`), written here so it can be tuned for CPU inference:
//!
//! - the query, key and value projections are one fused `(hidden, 3 * hidden)` matmul;
//! - the dense layers run a packed small-row kernel ([`crate::dense`]) instead of gemm;
//! - activations are kept 2-D (`(tokens, hidden)`) through the dense layers, so one gemm covers
//!   every token of every sequence of a batch;
//! - a single sequence carries no mask at all (no padding, no additive mask to build);
//! - the fused `layer_norm` and `softmax_last_dim` kernels of candle-nn are used.
//!
//! Dropout is absent: the model is frozen and only ever evaluated.

use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::VarBuilder;
use serde::Deserialize;

use crate::dense::PackedDense;

/// Mirrors the fields of the model's `config.json` that the forward pass needs.
#[derive(Debug, Clone, Deserialize)]
pub struct Config {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub hidden_act: String,
    pub max_position_embeddings: usize,
    pub type_vocab_size: usize,
    pub layer_norm_eps: f64,
    #[serde(default = "default_position_embedding_type")]
    pub position_embedding_type: String,
    #[serde(default)]
    pub pad_token_id: usize,
}

fn default_position_embedding_type() -> String {
    "absolute".to_owned()
}

impl Config {
    /// Refuses configurations this forward pass does not implement, instead of computing
    /// something else silently.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.hidden_act != "gelu" {
            return Err(format!(
                "hidden_act {:?} is not supported (only \"gelu\")",
                self.hidden_act
            ));
        }
        if self.position_embedding_type != "absolute" {
            return Err(format!(
                "position_embedding_type {:?} is not supported (only \"absolute\")",
                self.position_embedding_type
            ));
        }
        if self.num_attention_heads == 0
            || !self.hidden_size.is_multiple_of(self.num_attention_heads)
        {
            return Err(format!(
                "hidden_size {} is not a multiple of num_attention_heads {}",
                self.hidden_size, self.num_attention_heads
            ));
        }
        Ok(())
    }
}

/// A dense layer, run by the packed small-row kernel of [`crate::dense`].
#[derive(Debug, Clone)]
struct Dense {
    packed: PackedDense,
}

impl Dense {
    fn load(vb: VarBuilder<'_>, in_dim: usize, out_dim: usize) -> Result<Self> {
        let weight = vb.get((out_dim, in_dim), "weight")?;
        let bias = vb.get(out_dim, "bias")?;
        Ok(Self {
            packed: PackedDense::new(&weight, &bias)?,
        })
    }

    /// Several `(out_i, in)` layers sharing an input, as one layer: one pass instead of several.
    fn load_fused(vbs: &[VarBuilder<'_>], in_dim: usize, out_dim: usize) -> Result<Self> {
        let mut weights = Vec::with_capacity(vbs.len());
        let mut biases = Vec::with_capacity(vbs.len());
        for vb in vbs {
            weights.push(vb.get((out_dim, in_dim), "weight")?);
            biases.push(vb.get(out_dim, "bias")?);
        }
        Ok(Self {
            packed: PackedDense::new(&Tensor::cat(&weights, 0)?, &Tensor::cat(&biases, 0)?)?,
        })
    }
}

impl Module for Dense {
    /// `x`: `(rows, in)` contiguous -> `(rows, out)`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.apply_op1_no_bwd(&self.packed)
    }
}

#[derive(Debug, Clone)]
struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f32,
}

impl LayerNorm {
    fn load(vb: VarBuilder<'_>, size: usize, eps: f64) -> Result<Self> {
        Ok(Self {
            weight: vb.get(size, "weight")?,
            bias: vb.get(size, "bias")?,
            eps: eps as f32,
        })
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        candle_nn::ops::layer_norm(x, &self.weight, &self.bias, self.eps)
    }
}

#[derive(Debug, Clone)]
struct BertEmbeddings {
    word_embeddings: Tensor,
    position_embeddings: Tensor,
    token_type_embeddings: Tensor,
    layer_norm: LayerNorm,
}

impl BertEmbeddings {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        Ok(Self {
            word_embeddings: vb.get((cfg.vocab_size, cfg.hidden_size), "word_embeddings.weight")?,
            position_embeddings: vb.get(
                (cfg.max_position_embeddings, cfg.hidden_size),
                "position_embeddings.weight",
            )?,
            token_type_embeddings: vb.get(
                (cfg.type_vocab_size, cfg.hidden_size),
                "token_type_embeddings.weight",
            )?,
            layer_norm: LayerNorm::load(vb.pp("LayerNorm"), cfg.hidden_size, cfg.layer_norm_eps)?,
        })
    }

    /// `ids`: `(batch * seq,)` u32, row-major by sequence -> `(batch * seq, hidden)`.
    /// Token type is 0 everywhere (single sentences), as sentence-transformers passes it.
    fn forward(&self, ids: &Tensor, batch: usize, seq: usize) -> Result<Tensor> {
        let words = self.word_embeddings.index_select(ids, 0)?;
        let token_type = self.token_type_embeddings.narrow(0, 0, 1)?;
        // Same summation order as Hugging Face: (words + token type) + position.
        let x = words.broadcast_add(&token_type)?;
        let positions = self.position_embeddings.narrow(0, 0, seq)?;
        let x = if batch == 1 {
            (x + positions)?
        } else {
            let hidden = positions.dim(1)?;
            x.reshape((batch, seq, hidden))?
                .broadcast_add(&positions)?
                .reshape((batch * seq, hidden))?
        };
        self.layer_norm.forward(&x)
    }
}

#[derive(Debug, Clone)]
struct BertSelfAttention {
    qkv: Dense,
    num_heads: usize,
    head_dim: usize,
    scale: f64,
}

impl BertSelfAttention {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        let h = cfg.hidden_size;
        let head_dim = h / cfg.num_attention_heads;
        Ok(Self {
            qkv: Dense::load_fused(&[vb.pp("query"), vb.pp("key"), vb.pp("value")], h, h)?,
            num_heads: cfg.num_attention_heads,
            head_dim,
            scale: 1.0 / (head_dim as f64).sqrt(),
        })
    }

    /// `x`: `(batch * seq, hidden)`; `mask`: additive `(batch, 1, 1, seq)` or none.
    fn forward(
        &self,
        x: &Tensor,
        batch: usize,
        seq: usize,
        mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        let (nh, hd) = (self.num_heads, self.head_dim);
        let qkv = self.qkv.forward(x)?; // (b*s, 3*h)
        // (b, s, 3, nh, hd) -> (3, b, nh, s, hd): one copy yields q, k and v head-major.
        let qkv = qkv
            .reshape((batch, seq, 3, nh, hd))?
            .permute((2, 0, 3, 1, 4))?
            .contiguous()?;
        let q = qkv.get(0)?;
        let k = qkv.get(1)?;
        let v = qkv.get(2)?;
        // k.t() is a strided view; gemm reads it as a column-major operand, no copy.
        let scores = (q.matmul(&k.t()?)? * self.scale)?; // (b, nh, s, s)
        let scores = match mask {
            Some(m) => scores.broadcast_add(m)?,
            None => scores,
        };
        let probs = candle_nn::ops::softmax_last_dim(&scores)?;
        let ctx = probs.matmul(&v)?; // (b, nh, s, hd)
        ctx.transpose(1, 2)?.reshape((batch * seq, nh * hd))
    }
}

#[derive(Debug, Clone)]
struct BertSelfOutput {
    dense: Dense,
    layer_norm: LayerNorm,
}

impl BertSelfOutput {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        let h = cfg.hidden_size;
        Ok(Self {
            dense: Dense::load(vb.pp("dense"), h, h)?,
            layer_norm: LayerNorm::load(vb.pp("LayerNorm"), h, cfg.layer_norm_eps)?,
        })
    }

    fn forward(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        let x = self.dense.forward(x)?;
        self.layer_norm.forward(&(x + residual)?)
    }
}

#[derive(Debug, Clone)]
struct BertAttention {
    self_attention: BertSelfAttention,
    self_output: BertSelfOutput,
}

impl BertAttention {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        Ok(Self {
            self_attention: BertSelfAttention::load(vb.pp("self"), cfg)?,
            self_output: BertSelfOutput::load(vb.pp("output"), cfg)?,
        })
    }

    fn forward(
        &self,
        x: &Tensor,
        batch: usize,
        seq: usize,
        mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        let attn = self.self_attention.forward(x, batch, seq, mask)?;
        self.self_output.forward(&attn, x)
    }
}

#[derive(Debug, Clone)]
struct BertIntermediate {
    dense: Dense,
}

impl BertIntermediate {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        Ok(Self {
            dense: Dense::load(vb.pp("dense"), cfg.hidden_size, cfg.intermediate_size)?,
        })
    }
}

impl Module for BertIntermediate {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        // "gelu" in Hugging Face's BERT is the exact erf form, not the tanh approximation.
        self.dense.forward(x)?.gelu_erf()
    }
}

#[derive(Debug, Clone)]
struct BertOutput {
    dense: Dense,
    layer_norm: LayerNorm,
}

impl BertOutput {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        Ok(Self {
            dense: Dense::load(vb.pp("dense"), cfg.intermediate_size, cfg.hidden_size)?,
            layer_norm: LayerNorm::load(vb.pp("LayerNorm"), cfg.hidden_size, cfg.layer_norm_eps)?,
        })
    }

    fn forward(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        let x = self.dense.forward(x)?;
        self.layer_norm.forward(&(x + residual)?)
    }
}

#[derive(Debug, Clone)]
struct BertLayer {
    attention: BertAttention,
    intermediate: BertIntermediate,
    output: BertOutput,
}

impl BertLayer {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        Ok(Self {
            attention: BertAttention::load(vb.pp("attention"), cfg)?,
            intermediate: BertIntermediate::load(vb.pp("intermediate"), cfg)?,
            output: BertOutput::load(vb.pp("output"), cfg)?,
        })
    }

    fn forward(
        &self,
        x: &Tensor,
        batch: usize,
        seq: usize,
        mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        let attn = self.attention.forward(x, batch, seq, mask)?;
        let inter = self.intermediate.forward(&attn)?;
        self.output.forward(&inter, &attn)
    }
}

#[derive(Debug, Clone)]
struct BertEncoder {
    layers: Vec<BertLayer>,
}

impl BertEncoder {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        let layers = (0..cfg.num_hidden_layers)
            .map(|i| BertLayer::load(vb.pp(format!("layer.{i}")), cfg))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers })
    }

    fn forward(
        &self,
        x: &Tensor,
        batch: usize,
        seq: usize,
        mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        let mut x = x.clone();
        for layer in &self.layers {
            x = layer.forward(&x, batch, seq, mask)?;
        }
        Ok(x)
    }
}

/// The BERT encoder without its pooler (sentence-transformers pools the token states itself).
#[derive(Debug, Clone)]
pub struct BertModel {
    embeddings: BertEmbeddings,
    encoder: BertEncoder,
    hidden_size: usize,
    device: Device,
}

impl BertModel {
    /// Loads from tensors named as in the all-MiniLM-L6-v2 safetensors (no `bert.` prefix).
    pub fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        Ok(Self {
            embeddings: BertEmbeddings::load(vb.pp("embeddings"), cfg)?,
            encoder: BertEncoder::load(vb.pp("encoder"), cfg)?,
            hidden_size: cfg.hidden_size,
            device: vb.device().clone(),
        })
    }

    /// One unpadded sequence of token ids -> token states `(seq, hidden)`.
    pub fn forward_single(&self, ids: &[u32]) -> Result<Tensor> {
        let seq = ids.len();
        let ids = Tensor::from_slice(ids, seq, &self.device)?;
        let x = self.embeddings.forward(&ids, 1, seq)?;
        self.encoder.forward(&x, 1, seq, None)
    }

    /// A padded batch: `ids` and `mask` are `(batch * seq)` row-major, mask 1 for real tokens.
    /// Returns token states `(batch, seq, hidden)`.
    pub fn forward_batch(
        &self,
        ids: &[u32],
        mask: &[f32],
        batch: usize,
        seq: usize,
    ) -> Result<Tensor> {
        let ids = Tensor::from_slice(ids, batch * seq, &self.device)?;
        let mask = Tensor::from_slice(mask, (batch, 1, 1, seq), &self.device)?;
        // Hugging Face's extended mask: 0 where attended, the dtype's minimum where padded.
        let additive = ((mask.ones_like()? - &mask)? * f64::from(f32::MIN))?;
        let x = self.embeddings.forward(&ids, batch, seq)?;
        let x = self.encoder.forward(&x, batch, seq, Some(&additive))?;
        x.reshape((batch, seq, self.hidden_size))
    }
}

/// Mean over the sequence of `(seq, hidden)` states, then L2 normalisation, as
/// sentence-transformers' Pooling(mean) + Normalize.
pub fn mean_pool_normalize_single(states: &Tensor) -> Result<Tensor> {
    let pooled = states.mean(0)?;
    l2_normalize(&pooled)
}

/// Masked mean over `(batch, seq, hidden)` states with `mask` `(batch, seq)` f32 -> `(batch, hidden)`.
pub fn mean_pool_normalize_batch(states: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let mask3 = mask.unsqueeze(D::Minus1)?; // (b, s, 1)
    let summed = states.broadcast_mul(&mask3)?.sum(1)?; // (b, h)
    let counts = mask.sum_keepdim(1)?.clamp(1e-9f32, f32::MAX)?; // (b, 1)
    let pooled = summed.broadcast_div(&counts)?;
    l2_normalize(&pooled)
}

/// `x / max(||x||, 1e-12)` over the last dimension, as `torch.nn.functional.normalize`.
fn l2_normalize(x: &Tensor) -> Result<Tensor> {
    let norm = x
        .sqr()?
        .sum_keepdim(D::Minus1)?
        .sqrt()?
        .clamp(1e-12f32, f32::MAX)?;
    x.broadcast_div(&norm)?.to_dtype(DType::F32)
}
