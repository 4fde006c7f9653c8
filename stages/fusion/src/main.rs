//! `poserefer-fusion`: see the library.
fn main() -> std::process::ExitCode {
    poserefer_runtime::stage::main_of(|a| poserefer_fusion::run(a).map_err(Into::into))
}
