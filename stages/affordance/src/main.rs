//! `poserefer-affordance`: see the library.
fn main() -> std::process::ExitCode {
    poserefer_runtime::stage::main_of(|a| poserefer_affordance::run(a).map_err(Into::into))
}
