//! The generator's source hash (`POSEREFER_STANDIN_SOURCE_HASH`), part of its version.
fn main() {
    poserefer_build_support::emit_source_hash("POSEREFER_STANDIN_SOURCE_HASH", &["src"]);
}
