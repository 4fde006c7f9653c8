//! `poserefer-speech-replay`: see the library.
fn main() -> std::process::ExitCode {
    poserefer_runtime::stage::main_of(|a| poserefer_speech_replay::run(a).map_err(Into::into))
}
