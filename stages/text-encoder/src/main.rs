//! `poserefer-text-encoder`: see the library.
fn main() -> std::process::ExitCode {
    poserefer_runtime::stage::main_of(|a| poserefer_text_encoder::run(a).map_err(Into::into))
}
