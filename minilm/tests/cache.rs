//! The on-disk embedding cache: hits, invalidation by model, concurrent writers.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

use poserefer_minilm::{
    CacheError, EMBEDDING_DIM, Embedding, EmbeddingCache, MiniLm, ModelFiles, ProvisionOptions,
};

const SHA_A: &str = "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa";
const SHA_B: &str = "bbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbb";
const CHILD_ENV: &str = "POSEREFER_CACHE_TEST_CHILD_DIR";

/// A deterministic stand-in embedding for key `k`.
fn fake(k: usize) -> Embedding {
    Embedding {
        vector: (0..EMBEDDING_DIM).map(|i| (k * 1000 + i) as f32).collect(),
        tokens: k % 250 + 3,
        truncated: k.is_multiple_of(7),
    }
}

fn text(k: usize) -> String {
    format!("utterance number {k}: put it there")
}

fn write_all_keys(cache: &EmbeddingCache, rounds: usize) {
    for _ in 0..rounds {
        for k in 0..40 {
            cache.put(&text(k), &fake(k)).unwrap();
            // A reader racing the writers sees nothing or the whole entry, never a torn one.
            if let Some(e) = cache.get(&text((k * 7) % 40)) {
                assert_eq!(e, fake((k * 7) % 40));
            }
        }
    }
}

fn assert_consistent(dir: &Path) {
    let cache = EmbeddingCache::open(dir, SHA_A).unwrap();
    for k in 0..40 {
        assert_eq!(cache.get(&text(k)), Some(fake(k)), "key {k}");
    }
    let mut files = 0;
    for sub in std::fs::read_dir(cache.dir()).unwrap() {
        for f in std::fs::read_dir(sub.unwrap().path()).unwrap() {
            let name = f.unwrap().file_name().into_string().unwrap();
            assert!(name.ends_with(".emb"), "leftover {name}");
            files += 1;
        }
    }
    assert_eq!(files, 40);
}

#[test]
fn concurrent_threads_writing_the_same_keys_leave_a_consistent_cache() {
    let tmp = tempfile::tempdir().unwrap();
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| write_all_keys(&EmbeddingCache::open(tmp.path(), SHA_A).unwrap(), 5));
        }
    });
    assert_consistent(tmp.path());
}

/// Writes every key ten times over. As a child of the next test, into the directory it names
/// (with three others at once); on its own, into a directory of its own, checked after.
#[test]
fn child_writer() {
    if let Some(dir) = std::env::var_os(CHILD_ENV) {
        write_all_keys(&EmbeddingCache::open(Path::new(&dir), SHA_A).unwrap(), 10);
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    write_all_keys(&EmbeddingCache::open(tmp.path(), SHA_A).unwrap(), 10);
    assert_consistent(tmp.path());
}

#[test]
fn concurrent_processes_writing_the_same_keys_leave_a_consistent_cache() {
    let tmp = tempfile::tempdir().unwrap();
    let exe = std::env::current_exe().unwrap();
    let children: Vec<_> = (0..3)
        .map(|_| {
            Command::new(&exe)
                .args(["--exact", "child_writer", "--quiet"])
                .env(CHILD_ENV, tmp.path())
                // The child's own test summary would read as this run's.
                .stdout(std::process::Stdio::null())
                .spawn()
                .unwrap()
        })
        .collect();
    for mut c in children {
        assert!(c.wait().unwrap().success());
    }
    assert_consistent(tmp.path());
}

#[test]
fn a_different_model_sha_misses() {
    let tmp = tempfile::tempdir().unwrap();
    let a = EmbeddingCache::open(tmp.path(), SHA_A).unwrap();
    a.put("the lamp", &fake(1)).unwrap();
    assert_eq!(a.get("the lamp"), Some(fake(1)));
    assert_eq!(a.get("the lamp "), None, "keys are the exact text");
    let b = EmbeddingCache::open(tmp.path(), SHA_B).unwrap();
    assert_eq!(b.get("the lamp"), None);
    assert_ne!(a.dir(), b.dir());
}

#[test]
fn a_corrupt_entry_is_a_miss() {
    let tmp = tempfile::tempdir().unwrap();
    let a = EmbeddingCache::open(tmp.path(), SHA_A).unwrap();
    a.put("the lamp", &fake(1)).unwrap();
    let sub = std::fs::read_dir(a.dir())
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let file = std::fs::read_dir(sub)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..bytes.len() / 2]).unwrap();
    assert_eq!(a.get("the lamp"), None);
}

#[test]
fn a_model_sha_that_is_not_hex_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    assert!(matches!(
        EmbeddingCache::open(tmp.path(), "../../etc"),
        Err(CacheError::BadModelSha(_))
    ));
}

fn real_model() -> MiniLm {
    let files = ModelFiles::provision(&test_options()).unwrap();
    MiniLm::load(&files).unwrap()
}

#[test]
fn get_or_compute_computes_stores_and_then_reads() {
    let model = real_model();
    let tmp = tempfile::tempdir().unwrap();
    let cache = EmbeddingCache::open(tmp.path(), model.model_sha256()).unwrap();
    let texts = ["the lamp", "put the cup on that one", "the lamp", "vase"];
    let first = cache.get_or_compute(&model, &texts).unwrap();
    let direct = model.embed_batch(&texts).unwrap();
    assert_eq!(first.len(), 4);
    for (a, b) in first.iter().zip(&direct) {
        assert!(a.cosine(&b.vector) > 0.999999);
    }
    assert_eq!(cache.get("vase").as_ref(), Some(&first[3]));
    // A stored entry is what a later call returns: plant one and see it come back.
    cache.put("vase", &fake(3)).unwrap();
    let second = cache.get_or_compute(&model, &texts).unwrap();
    assert_eq!(second[3], fake(3));
    assert_eq!(second[0], first[0]);

    let other = EmbeddingCache::open(tmp.path(), SHA_B).unwrap();
    assert!(matches!(
        other.get_or_compute(&model, &texts),
        Err(CacheError::ModelMismatch { .. })
    ));
    match cache.get_or_compute(&model, &["the lamp", "brand new", ""]) {
        Err(CacheError::Embed(poserefer_minilm::Error::EmptyText { index: 2 })) => {}
        other => panic!("{other:?}"),
    }
}

/// The standard search, with the tests' own cache (`target/test-cache`) in place of the
/// user's: the model is fetched there, never into `~/.cache/poserefer`.
fn test_options() -> ProvisionOptions {
    let [(_, cache), (_, hub)] = poserefer_test_support::paths::cache_env();
    ProvisionOptions {
        cache_root: Some(cache),
        hf_hub: Some(hub),
        ..ProvisionOptions::from_env()
    }
}
