//! `poserefer-scorer`: see the library.
fn main() -> std::process::ExitCode {
    poserefer_runtime::stage::main_of(|a| poserefer_scorer::run(a).map_err(Into::into))
}
