//! Speed of the text encoder (issue 3): p50 latency of one 12-token utterance, and batched
//! utterances per second (padded and masked, as when precomputing a dataset).
//!
//! `cargo run --release -p poserefer-minilm --example bench -- [--iters N] [--batch N] [--json]
//! [--parallel-single]`
//!
//! The utterances are `bench_utterances.txt` beside this file (12 tokens each, `[CLS]` and
//! `[SEP]` included); `scripts/bench_minilm_torch.py` times sentence-transformers on the same
//! file and runs this binary with `--json` to print the ratio.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use poserefer_minilm::{MiniLm, ModelFiles, ProvisionOptions};

const UTTERANCES: &str = include_str!("bench_utterances.txt");

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

fn main() {
    let mut iters = 400usize;
    let mut batch = 512usize;
    let mut json = false;
    let mut parallel_single = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--iters" => iters = args.next().and_then(|v| v.parse().ok()).expect("--iters N"),
            "--batch" => batch = args.next().and_then(|v| v.parse().ok()).expect("--batch N"),
            "--json" => json = true,
            "--parallel-single" => parallel_single = true,
            other => panic!("unknown argument {other}"),
        }
    }
    let texts: Vec<&str> = UTTERANCES.lines().filter(|l| !l.is_empty()).collect();
    let files = ModelFiles::provision(&ProvisionOptions::from_env()).expect("model");
    let mut model = MiniLm::load(&files).expect("load");
    model.set_parallel_single(parallel_single);
    let tokens = model.embed(texts[0]).unwrap().tokens;

    // Single utterances, one after the other, as the text-encoder stage serves them.
    for t in texts.iter().cycle().take(30) {
        model.embed(t).unwrap();
    }
    let mut ms = Vec::with_capacity(iters);
    for t in texts.iter().cycle().take(iters) {
        let start = Instant::now();
        let e = model.embed(t).unwrap();
        ms.push(start.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(e);
    }
    ms.sort_by(f64::total_cmp);
    let (p50, p90, p99) = (
        percentile(&ms, 0.5),
        percentile(&ms, 0.9),
        percentile(&ms, 0.99),
    );

    // A dataset's worth at once: varied lengths make the padding and masking real.
    let varied: Vec<String> = (0..batch)
        .map(|i| {
            let t = texts[i % texts.len()];
            let words: Vec<&str> = t.split(' ').collect();
            words[..words.len() - (i % 4)].join(" ")
        })
        .collect();
    let refs: Vec<&str> = varied.iter().map(String::as_str).collect();
    model.embed_batch(&refs[..64.min(refs.len())]).unwrap();
    // Median of several runs: the machine is shared, and one run can lose a core for a while.
    let mut rates: Vec<f64> = (0..5)
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(model.embed_batch(&refs).unwrap());
            batch as f64 / start.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    let per_s = rates[rates.len() / 2];

    if json {
        println!(
            "{{\"tokens\":{tokens},\"single_p50_ms\":{p50:.4},\"single_p90_ms\":{p90:.4},\
             \"single_p99_ms\":{p99:.4},\"batched_utt_per_s\":{per_s:.1},\"batch\":{batch}}}"
        );
    } else {
        println!(
            "single utterance ({tokens} tokens), {iters} runs: p50 {p50:.3} ms, p90 {p90:.3} ms, p99 {p99:.3} ms"
        );
        println!(
            "batched ({batch} utterances, 9-12 tokens, masked; median of 5 runs): {per_s:.0} utterances/s"
        );
    }
}
