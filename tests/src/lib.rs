//! End-to-end tests of the PoseRefer pipeline: the files in `tests/` start the real `poserefer`
//! program (its stages as `poserefer stage NAME`, the bench's echo as `poserefer bus-peer`)
//! with hard timeouts and reap every child. Their helpers are in `poserefer-test-support`.
