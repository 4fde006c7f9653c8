//! On-disk embedding cache, so training and evaluation do not recompute the embeddings of
//! category names and utterances.
//!
//! Layout: `<root>/<model-sha256>/<k[0..2]>/<k>.emb`, where `k` is the sha256 of the exact
//! text bytes. A file holds a magic, the token count, the truncation flag, the 384 floats
//! (little-endian) and the text itself, which is compared on read so a key can never return
//! another text's vector. A different model writes under a different directory, so a changed
//! model never sees old entries.
//!
//! Concurrency: each entry is written to a temporary file in its own directory and renamed
//! into place. Rename is atomic, so a reader sees no file or a whole one; two writers of the
//! same key write the same bytes, and whichever rename lands last wins. No lock is needed.

use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::model::{EMBEDDING_DIM, Embedding, MiniLm};

const MAGIC: &[u8; 8] = b"PRMLEMB1";
const HEADER: usize = 8 + 4 + 1 + 4; // magic, tokens, truncated, text length

/// Why the cache failed.
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("embedding cache {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("the embedding cache is for model {cache_sha} but the loaded model is {model_sha}")]
    ModelMismatch {
        cache_sha: String,
        model_sha: String,
    },
    #[error("cache key is not a sha256 hex string: {0:?}")]
    BadModelSha(String),
    #[error(transparent)]
    Embed(#[from] crate::model::Error),
}

/// A directory of cached embeddings for one model.
#[derive(Debug, Clone)]
pub struct EmbeddingCache {
    dir: PathBuf,
    model_sha: String,
}

impl EmbeddingCache {
    /// Opens (creating if needed) the cache for `model_sha` under `root`, e.g.
    /// `<POSEREFER_CACHE>/embeddings`.
    pub fn open(root: &Path, model_sha: &str) -> Result<Self, CacheError> {
        // The sha becomes a path component: only hex digits may get there.
        if model_sha.len() != 64 || !model_sha.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(CacheError::BadModelSha(model_sha.to_owned()));
        }
        let model_sha = model_sha.to_ascii_lowercase();
        let dir = root.join(&model_sha);
        fs::create_dir_all(&dir).map_err(|source| CacheError::Io {
            path: dir.clone(),
            source,
        })?;
        Ok(Self { dir, model_sha })
    }

    /// The default root: `<project cache>/embeddings`.
    pub fn default_root() -> Option<PathBuf> {
        crate::provision::default_cache_root().map(|r| r.join("embeddings"))
    }

    /// This model's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path_for(&self, text: &str) -> PathBuf {
        let key = hex::encode(Sha256::digest(text.as_bytes()));
        self.dir.join(&key[..2]).join(format!("{key}.emb"))
    }

    /// The cached embedding of `text`, if any. A truncated, foreign or unreadable file is a
    /// miss (it will be rewritten), never an error.
    pub fn get(&self, text: &str) -> Option<Embedding> {
        let bytes = fs::read(self.path_for(text)).ok()?;
        decode(&bytes, text)
    }

    /// Stores `embedding` for `text` (temp file + atomic rename).
    pub fn put(&self, text: &str, embedding: &Embedding) -> Result<(), CacheError> {
        let path = self.path_for(text);
        write_atomic(&path, &encode(text, embedding)).map_err(|source| CacheError::Io {
            path: path.clone(),
            source,
        })
    }

    /// Embeddings of `texts` in order: cached ones read, the others computed in one batch and
    /// stored.
    pub fn get_or_compute(
        &self,
        model: &MiniLm,
        texts: &[&str],
    ) -> Result<Vec<Embedding>, CacheError> {
        if !model.model_sha256().eq_ignore_ascii_case(&self.model_sha) {
            return Err(CacheError::ModelMismatch {
                cache_sha: self.model_sha.clone(),
                model_sha: model.model_sha256().to_owned(),
            });
        }
        let mut out: Vec<Option<Embedding>> = texts.iter().map(|t| self.get(t)).collect();
        let missing: Vec<usize> = (0..texts.len()).filter(|&i| out[i].is_none()).collect();
        if !missing.is_empty() {
            let todo: Vec<&str> = missing.iter().map(|&i| texts[i]).collect();
            let computed = model.embed_batch(&todo).map_err(|e| match e {
                // Report the index in the caller's list, not in the list of misses.
                crate::model::Error::EmptyText { index } => crate::model::Error::EmptyText {
                    index: missing[index],
                },
                other => other,
            })?;
            for (&i, emb) in missing.iter().zip(computed) {
                self.put(texts[i], &emb)?;
                out[i] = Some(emb);
            }
        }
        Ok(out.into_iter().flatten().collect())
    }
}

fn encode(text: &str, e: &Embedding) -> Vec<u8> {
    let mut buf = Vec::with_capacity(HEADER + text.len() + 4 * EMBEDDING_DIM);
    buf.extend_from_slice(MAGIC);
    buf.extend_from_slice(&(e.tokens as u32).to_le_bytes());
    buf.push(u8::from(e.truncated));
    buf.extend_from_slice(&(text.len() as u32).to_le_bytes());
    buf.extend_from_slice(text.as_bytes());
    for v in &e.vector {
        buf.extend_from_slice(&v.to_le_bytes());
    }
    buf
}

fn decode(bytes: &[u8], text: &str) -> Option<Embedding> {
    let rest = bytes.strip_prefix(MAGIC)?;
    let (tokens, rest) = rest.split_first_chunk::<4>()?;
    let (&truncated, rest) = rest.split_first()?;
    let (len, rest) = rest.split_first_chunk::<4>()?;
    let len = u32::from_le_bytes(*len) as usize;
    if rest.len() != len + 4 * EMBEDDING_DIM || rest.get(..len)? != text.as_bytes() {
        return None;
    }
    let vector: Vec<f32> = rest[len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if truncated > 1 || vector.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(Embedding {
        vector,
        tokens: u32::from_le_bytes(*tokens) as usize,
        truncated: truncated == 1,
    })
}

/// Writes a file whole or not at all: a temporary file beside it, then a rename, so a reader
/// or a killed writer never leaves half a file, and two writers of the same bytes both
/// succeed. The project's one atomic write (the cache here, the gesture tiers, the scorer).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    fs::create_dir_all(dir)?;
    let mut tmp = tempfile::Builder::new().prefix(".tmp-").tempfile_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn encode_decode_round_trip_and_foreign_text_misses() {
        let e = Embedding {
            vector: (0..EMBEDDING_DIM).map(|i| i as f32 * 0.5).collect(),
            tokens: 7,
            truncated: true,
        };
        let bytes = encode("hello", &e);
        assert_eq!(decode(&bytes, "hello"), Some(e));
        assert_eq!(decode(&bytes, "hellO"), None);
        assert_eq!(decode(&bytes[..bytes.len() - 1], "hello"), None);
    }
}
