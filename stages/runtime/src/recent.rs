//! "Seen lately?" for a session of any length: the last `keep` keys, in bounded memory.
//!
//! Stages that must do something once per reference (fusion decides it, the scorer writes its
//! line) remember what they did, but a session can be hours long: they remember the latest,
//! far more than the topics' history can ever bring back.

use std::borrow::Borrow;
use std::hash::Hash;
use std::num::NonZeroUsize;

use lru::LruCache;

/// The last `keep` keys put (a put of a known key makes it the latest).
pub struct Recent<K: Hash + Eq> {
    lru: LruCache<K, ()>,
    keep: usize,
}

impl<K: Hash + Eq> std::fmt::Debug for Recent<K> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recent")
            .field("len", &self.lru.len())
            .field("keep", &self.keep)
            .finish()
    }
}

impl<K: Hash + Eq> Recent<K> {
    pub fn new(keep: usize) -> Self {
        // Room for twice as many: a hash table kept full while its keys turn over fills with
        // tombstones and one day doubles (a step of memory hours into a session, seen in the
        // soak benchmark); at half full it rehashes in place instead.
        let room = NonZeroUsize::new(keep.max(1).saturating_mul(2)).unwrap_or(NonZeroUsize::MIN);
        Self {
            lru: LruCache::new(room),
            keep: keep.max(1),
        }
    }

    pub fn put(&mut self, k: K) {
        self.lru.put(k, ());
        while self.lru.len() > self.keep {
            self.lru.pop_lru();
        }
    }

    pub fn contains<Q>(&self, k: &Q) -> bool
    where
        K: Borrow<Q>,
        Q: Hash + Eq + ?Sized,
    {
        self.lru.contains(k)
    }

    pub fn len(&self) -> usize {
        self.lru.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lru.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_latest_and_forgets_the_oldest() {
        let mut r = Recent::new(3);
        for k in ["a", "b", "c", "d"] {
            r.put(k.to_string());
        }
        assert_eq!(r.len(), 3);
        assert!(!r.contains("a"));
        assert!(r.contains("b") && r.contains("d"));
        // Put again, "b" is the latest: "c" goes next.
        r.put("b".to_string());
        r.put("e".to_string());
        assert!(r.contains("b") && !r.contains("c"));
    }
}
