//! The sentence encoder: tokenizer + BERT + mean pooling + L2 normalisation.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use tokenizers::{Tokenizer, TruncationDirection, TruncationParams, TruncationStrategy};

use crate::bert::{BertModel, Config};
use crate::provision::ModelFiles;

/// Width of an all-MiniLM-L6-v2 embedding.
pub const EMBEDDING_DIM: usize = 384;
/// sentence-transformers' `max_seq_length` for this model (its `sentence_bert_config.json`),
/// counting `[CLS]` and `[SEP]`. The shipped `tokenizer.json` says 128: that is not the model's
/// behaviour, so it is overridden.
pub const MAX_TOKENS: usize = 256;
/// Sequences per forward pass in [`MiniLm::embed_batch`]: enough rows that the dense kernel
/// reuses each weight panel many times, few enough that sorting by length keeps padding low and
/// that a batch splits into chunks for the threads.
const BATCH_CHUNK: usize = 32;

/// Why an embedding could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The text has no token besides `[CLS]` and `[SEP]` (empty or only whitespace/control
    /// characters): there is nothing to embed, and silently embedding the specials would hide
    /// a bug upstream.
    #[error("text {index} is empty (nothing to embed)")]
    EmptyText { index: usize },
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("invalid model config {path}")]
    Config {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("unsupported model config {path}: {reason}")]
    UnsupportedConfig { path: PathBuf, reason: String },
    #[error("tokenizer {what}")]
    Tokenizer {
        what: String,
        #[source]
        source: tokenizers::Error,
    },
    #[error("model computation failed")]
    Candle(#[from] candle_core::Error),
    /// A broken invariant of this crate (a bug), reported instead of panicking.
    #[error("internal error: {0}")]
    Internal(String),
}

/// A 384-D, L2-normalised sentence embedding, with what the tokenizer did to the text.
#[derive(Debug, Clone, PartialEq)]
pub struct Embedding {
    /// The unit vector, [`EMBEDDING_DIM`] long.
    pub vector: Vec<f32>,
    /// Tokens the model saw, `[CLS]` and `[SEP]` included (at most [`MAX_TOKENS`]).
    pub tokens: usize,
    /// The text was longer than [`MAX_TOKENS`] tokens and its tail was cut off.
    pub truncated: bool,
}

impl Embedding {
    /// Cosine similarity; both are unit vectors, but the norms are divided out all the same
    /// so the figure is right for any input.
    pub fn cosine(&self, other: &[f32]) -> f64 {
        cosine(&self.vector, other)
    }
}

/// Cosine similarity of two vectors, in f64.
pub fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let (mut dot, mut na, mut nb) = (0.0f64, 0.0f64, 0.0f64);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (f64::from(x), f64::from(y));
        dot += x * y;
        na += x * x;
        nb += y * y;
    }
    dot / (na.sqrt() * nb.sqrt()).max(f64::MIN_POSITIVE)
}

/// Frozen all-MiniLM-L6-v2 (sentence-transformers) on the CPU.
#[derive(Debug)]
pub struct MiniLm {
    bert: BertModel,
    tokenizer: Tokenizer,
    sha256: String,
    warn_on_truncation: bool,
    /// Threads for [`MiniLm::embed_batch`].
    threads: usize,
    /// Split one text's dense layers across cores ([`MiniLm::set_parallel_single`]).
    parallel_single: bool,
}

/// Embeddings of one chunk of a batch, in the chunk's order.
type ChunkResult = Result<Vec<Vec<f32>>, Error>;

/// One tokenized text.
struct Tokens {
    ids: Vec<u32>,
    truncated: bool,
}

impl MiniLm {
    /// Loads a provisioned model (see [`ModelFiles::provision`]).
    pub fn load(files: &ModelFiles) -> Result<Self, Error> {
        Self::load_from_dir(&files.dir, files.sha256.clone())
    }

    fn load_from_dir(dir: &Path, sha256: String) -> Result<Self, Error> {
        let config_path = dir.join("config.json");
        let text = std::fs::read_to_string(&config_path).map_err(|source| Error::Io {
            path: config_path.clone(),
            source,
        })?;
        let cfg: Config = serde_json::from_str(&text).map_err(|source| Error::Config {
            path: config_path.clone(),
            source,
        })?;
        cfg.check().map_err(|reason| Error::UnsupportedConfig {
            path: config_path.clone(),
            reason,
        })?;

        let tokenizer_path = dir.join("tokenizer.json");
        let mut tokenizer =
            Tokenizer::from_file(&tokenizer_path).map_err(|source| Error::Tokenizer {
                what: format!("cannot load {}", tokenizer_path.display()),
                source,
            })?;
        // The shipped tokenizer.json pads every input to 128 and truncates at 128: padding is
        // done here per batch (none for one text), and truncation at the model's 256.
        tokenizer.with_padding(None);
        tokenizer
            .with_truncation(Some(TruncationParams {
                max_length: MAX_TOKENS.min(cfg.max_position_embeddings),
                strategy: TruncationStrategy::LongestFirst,
                stride: 0,
                direction: TruncationDirection::Right,
            }))
            .map_err(|source| Error::Tokenizer {
                what: "rejected the truncation settings".to_owned(),
                source,
            })?;

        let device = Device::Cpu;
        let model_path = dir.join("model.safetensors");
        let tensors = candle_core::safetensors::load(&model_path, &device)?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &device);
        let bert = BertModel::load(vb, &cfg)?;
        Ok(Self {
            bert,
            tokenizer,
            sha256,
            warn_on_truncation: true,
            threads: std::thread::available_parallelism().map_or(1, usize::from),
            parallel_single: false,
        })
    }

    /// Whether a truncated text logs a `tracing` warning (on by default). A caller that reports
    /// [`Embedding::truncated`] itself, like the CLI naming the input line, turns it off.
    pub fn set_warn_on_truncation(&mut self, warn: bool) {
        self.warn_on_truncation = warn;
    }

    /// Threads that [`MiniLm::embed_batch`] may use (default: the available cores).
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// Whether [`MiniLm::embed`] splits each layer across cores (default off). On an idle
    /// 2-core machine this cuts a 12-token utterance from about 2.7 to 1.7 ms (p50), but when
    /// the other core is busy, as it is in a running pipeline, a layer waits for a descheduled
    /// worker and p90 rose to 24 ms here. Turn it on only where a core is reserved.
    pub fn set_parallel_single(&mut self, parallel: bool) {
        self.parallel_single = parallel;
    }

    /// sha256 of the weights (hex): the key under which embeddings may be cached.
    pub fn model_sha256(&self) -> &str {
        &self.sha256
    }

    fn tokenize(&self, text: &str, index: usize) -> Result<Tokens, Error> {
        let enc = self
            .tokenizer
            .encode_fast(text, true)
            .map_err(|source| Error::Tokenizer {
                what: format!("failed on text {index}"),
                source,
            })?;
        let ids = enc.get_ids().to_vec();
        if ids.len() <= 2 {
            return Err(Error::EmptyText { index });
        }
        let truncated = !enc.get_overflowing().is_empty();
        if truncated && self.warn_on_truncation {
            let preview: String = text.chars().take(40).collect();
            tracing::warn!(
                "text {preview:?}... is longer than {MAX_TOKENS} tokens; embedding its first \
                 {MAX_TOKENS} (sentence-transformers does the same)"
            );
        }
        Ok(Tokens { ids, truncated })
    }

    /// Embeds one text, unpadded.
    pub fn embed(&self, text: &str) -> Result<Embedding, Error> {
        let tokens = self.tokenize(text, 0)?;
        let n = tokens.ids.len();
        let vector = self
            .bert
            .embed(&tokens.ids, n, &[n], self.parallel_single)?
            .pop()
            .ok_or_else(|| Error::Internal("no embedding for one text".to_owned()))?;
        Ok(Embedding {
            vector,
            tokens: n,
            truncated: tokens.truncated,
        })
    }

    /// Embeds many texts, in order. Texts are grouped by length and each group padded to its
    /// longest member and masked, which gives the same vectors as one at a time. Any empty
    /// text fails the whole call with its index ([`Error::EmptyText`]).
    pub fn embed_batch(&self, texts: &[&str]) -> Result<Vec<Embedding>, Error> {
        let tokens = texts
            .iter()
            .enumerate()
            .map(|(i, t)| self.tokenize(t, i))
            .collect::<Result<Vec<_>, _>>()?;
        let refs: Vec<&Tokens> = tokens.iter().collect();
        self.embed_tokens(&refs)
    }

    /// Like [`MiniLm::embed_batch`], but one result per text: an empty text fails alone and
    /// the others are still embedded (what `poserefer embed` needs).
    pub fn embed_each(&self, texts: &[&str]) -> Vec<Result<Embedding, Error>> {
        let tokens: Vec<Result<Tokens, Error>> = texts
            .iter()
            .enumerate()
            .map(|(i, t)| self.tokenize(t, i))
            .collect();
        let good: Vec<&Tokens> = tokens.iter().filter_map(|t| t.as_ref().ok()).collect();
        let mut embedded = match self.embed_tokens(&good) {
            Ok(v) => v.into_iter(),
            Err(e) => {
                // The model itself failed: every text gets the message, none a vector.
                let msg = e.to_string();
                return tokens
                    .into_iter()
                    .map(|t| t.and_then(|_| Err(Error::Internal(format!("batch failed: {msg}")))))
                    .collect();
            }
        };
        tokens
            .into_iter()
            .map(|t| {
                t.and_then(|_| {
                    embedded
                        .next()
                        .ok_or_else(|| Error::Internal("embed_tokens lost a result".to_owned()))
                })
            })
            .collect()
    }

    /// Embeds tokenized texts, in order, in length-sorted chunks. Chunks are shared out to
    /// [`MiniLm::set_threads`] threads: whole forward passes per thread, so a busy core delays
    /// only its own chunk instead of stalling every layer of every chunk at a barrier.
    fn embed_tokens(&self, tokens: &[&Tokens]) -> Result<Vec<Embedding>, Error> {
        let mut order: Vec<usize> = (0..tokens.len()).collect();
        order.sort_by_key(|&i| tokens[i].ids.len());
        let chunks: Vec<&[usize]> = order.chunks(BATCH_CHUNK).collect();
        let run = |chunk: &[usize]| {
            let seqs: Vec<&[u32]> = chunk.iter().map(|&i| &tokens[i].ids[..]).collect();
            self.forward_chunk(&seqs)
        };
        let threads = self.threads.min(chunks.len()).max(1);
        let results: Vec<ChunkResult> = if threads == 1 {
            chunks.iter().map(|c| run(c)).collect()
        } else {
            let next = AtomicUsize::new(0);
            let mut done: Vec<(usize, ChunkResult)> = std::thread::scope(|s| {
                let workers: Vec<_> = (0..threads)
                    .map(|_| {
                        s.spawn(|| {
                            let mut mine = Vec::new();
                            loop {
                                let c = next.fetch_add(1, Ordering::Relaxed);
                                let Some(chunk) = chunks.get(c) else { break };
                                mine.push((c, run(chunk)));
                            }
                            mine
                        })
                    })
                    .collect();
                workers
                    .into_iter()
                    .flat_map(|w| {
                        w.join().unwrap_or_else(|_| {
                            vec![(
                                usize::MAX,
                                Err(Error::Internal("an embedding thread panicked".to_owned())),
                            )]
                        })
                    })
                    .collect()
            });
            done.sort_by_key(|(c, _)| *c);
            done.into_iter().map(|(_, r)| r).collect()
        };
        let mut out: Vec<Option<Embedding>> = vec![None; tokens.len()];
        for (chunk, vectors) in chunks.iter().zip(results) {
            for (&i, vector) in chunk.iter().zip(vectors?) {
                out[i] = Some(Embedding {
                    vector,
                    tokens: tokens[i].ids.len(),
                    truncated: tokens[i].truncated,
                });
            }
        }
        if out.iter().any(Option::is_none) {
            return Err(Error::Internal("a batch lost an embedding".to_owned()));
        }
        Ok(out.into_iter().flatten().collect())
    }

    /// One padded, masked forward pass over sequences of token ids.
    fn forward_chunk(&self, seqs: &[&[u32]]) -> ChunkResult {
        let seq = seqs.iter().map(|s| s.len()).max().unwrap_or(0);
        let lens: Vec<usize> = seqs.iter().map(|s| s.len()).collect();
        let mut ids = vec![0u32; seqs.len() * seq];
        for (row, s) in seqs.iter().enumerate() {
            ids[row * seq..row * seq + s.len()].copy_from_slice(s);
        }
        Ok(self.bert.embed(&ids, seq, &lens, false)?)
    }
}
