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

use candle_core::{Device, Module, Result, Tensor};
use candle_nn::VarBuilder;
use serde::Deserialize;

use crate::dense::PackedDense;
use crate::ops::{AttentionOp, LayerNormOp};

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

/// What one forward pass is over: `lens.len()` sequences padded to `seq` tokens, `lens[b]` of
/// them real.
#[derive(Debug)]
struct Pass<'a> {
    seq: usize,
    lens: &'a [usize],
    /// Split dense layers across threads.
    parallel: bool,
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

impl Dense {
    /// `x`: `(rows, in)` contiguous -> `(rows, out)`.
    fn forward(&self, x: &Tensor, pass: &Pass<'_>) -> Result<Tensor> {
        x.apply_op1_no_bwd(&self.packed.call(pass.parallel))
    }
}

/// Layer norm through the single-threaded fused op of [`crate::ops`].
#[derive(Debug, Clone)]
struct LayerNorm {
    op: LayerNormOp,
}

impl LayerNorm {
    fn load(vb: VarBuilder<'_>, size: usize, eps: f64) -> Result<Self> {
        let weight = vb.get(size, "weight")?.to_vec1::<f32>()?;
        let bias = vb.get(size, "bias")?.to_vec1::<f32>()?;
        Ok(Self {
            op: LayerNormOp::new(weight, bias, eps),
        })
    }

    /// `LayerNorm(x + residual)`, one pass.
    fn forward_add(&self, x: &Tensor, residual: &Tensor) -> Result<Tensor> {
        x.apply_op2_no_bwd(residual, &self.op)
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.apply_op1_no_bwd(&self.op)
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
}

impl BertSelfAttention {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        let h = cfg.hidden_size;
        let head_dim = h / cfg.num_attention_heads;
        Ok(Self {
            qkv: Dense::load_fused(&[vb.pp("query"), vb.pp("key"), vb.pp("value")], h, h)?,
            num_heads: cfg.num_attention_heads,
            head_dim,
        })
    }

    /// `x`: `(batch * seq, hidden)`; sequence `b` has `lens[b]` real tokens, the rest padding.
    fn forward(&self, x: &Tensor, pass: &Pass<'_>) -> Result<Tensor> {
        let qkv = self.qkv.forward(x, pass)?; // (b*s, 3*h)
        qkv.apply_op1_no_bwd(&AttentionOp {
            seq: pass.seq,
            heads: self.num_heads,
            head_dim: self.head_dim,
            lens: pass.lens,
        })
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

    fn forward(&self, x: &Tensor, residual: &Tensor, pass: &Pass<'_>) -> Result<Tensor> {
        let x = self.dense.forward(x, pass)?;
        self.layer_norm.forward_add(&x, residual)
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

    fn forward(&self, x: &Tensor, pass: &Pass<'_>) -> Result<Tensor> {
        let attn = self.self_attention.forward(x, pass)?;
        self.self_output.forward(&attn, x, pass)
    }
}

#[derive(Debug, Clone)]
struct BertIntermediate {
    dense: Dense,
}

impl BertIntermediate {
    fn load(vb: VarBuilder<'_>, cfg: &Config) -> Result<Self> {
        let weight = vb
            .pp("dense")
            .get((cfg.intermediate_size, cfg.hidden_size), "weight")?;
        let bias = vb.pp("dense").get(cfg.intermediate_size, "bias")?;
        // The GELU runs in the dense kernel's epilogue, on the block it just wrote.
        Ok(Self {
            dense: Dense {
                packed: PackedDense::new(&weight, &bias)?.with_gelu(),
            },
        })
    }
}

impl BertIntermediate {
    /// Dense + GELU. "gelu" in Hugging Face's BERT is the exact erf form, not the tanh one.
    fn forward(&self, x: &Tensor, pass: &Pass<'_>) -> Result<Tensor> {
        self.dense.forward(x, pass)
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

    fn forward(&self, x: &Tensor, residual: &Tensor, pass: &Pass<'_>) -> Result<Tensor> {
        let x = self.dense.forward(x, pass)?;
        self.layer_norm.forward_add(&x, residual)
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

    fn forward(&self, x: &Tensor, pass: &Pass<'_>) -> Result<Tensor> {
        let attn = self.attention.forward(x, pass)?;
        let inter = self.intermediate.forward(&attn, pass)?;
        self.output.forward(&inter, &attn, pass)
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

    fn forward(&self, x: &Tensor, pass: &Pass<'_>) -> Result<Tensor> {
        let mut x = x.clone();
        for layer in &self.layers {
            x = layer.forward(&x, pass)?;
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

    /// Sentence embeddings of a batch: `ids` is `(batch * seq)` row-major, padded with any id
    /// past `lens[b]`. Padding never reaches a real token (attention is limited to `lens[b]`
    /// keys) nor the pooled mean. A single sequence has no padding at all.
    ///
    /// `parallel` splits each dense layer across candle's thread pool (see [`crate::dense`]).
    pub fn embed(
        &self,
        ids: &[u32],
        seq: usize,
        lens: &[usize],
        parallel: bool,
    ) -> Result<Vec<Vec<f32>>> {
        let batch = lens.len();
        let ids = Tensor::from_slice(ids, batch * seq, &self.device)?;
        let x = self.embeddings.forward(&ids, batch, seq)?;
        let states = self.encoder.forward(
            &x,
            &Pass {
                seq,
                lens,
                parallel,
            },
        )?;
        let states = states.flatten_all()?.to_vec1::<f32>()?;
        Ok(lens
            .iter()
            .enumerate()
            .map(|(b, &len)| {
                let rows = &states[b * seq * self.hidden_size..];
                mean_pool_normalize(&rows[..len * self.hidden_size], self.hidden_size)
            })
            .collect())
    }
}

/// sentence-transformers' Pooling(mean over real tokens) + Normalize (`x / max(||x||, 1e-12)`).
fn mean_pool_normalize(rows: &[f32], hidden: usize) -> Vec<f32> {
    let mut sum = vec![0.0f64; hidden];
    let mut n = 0usize;
    for row in rows.chunks_exact(hidden) {
        for (s, &v) in sum.iter_mut().zip(row) {
            *s += f64::from(v);
        }
        n += 1;
    }
    let n = n.max(1) as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let norm = mean.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
    mean.iter().map(|v| (v / norm) as f32).collect()
}
