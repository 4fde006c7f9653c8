//! `poserefer-pose-replay`: see the library.
fn main() -> std::process::ExitCode {
    poserefer_runtime::stage::main_of(|a| poserefer_pose_replay::run(a).map_err(Into::into))
}
