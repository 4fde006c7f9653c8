//! The method's source hash (`POSEREFER_METHOD_SOURCE_HASH`), a bundle's `code_version`: the
//! method and the text encoder it embeds with.
fn main() {
    poserefer_build_support::emit_source_hash(
        "POSEREFER_METHOD_SOURCE_HASH",
        &["src", "../minilm/src"],
    );
}
