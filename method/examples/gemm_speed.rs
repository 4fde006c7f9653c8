//! The training's product kernel on its shapes: `cargo run --release -p poserefer-method
//! --example gemm_speed [REPS]` prints microseconds per call and GFLOP/s.
fn main() {
    let reps = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200);
    for (name, us, gflops) in poserefer_method::model::net::fused::gemm_speed(reps) {
        println!("{name}: {us:.1} us, {gflops:.1} GFLOP/s");
    }
}
