#![allow(clippy::unwrap_used)]
//! End-to-end: `poserefer embed` with the real MiniLM, provisioned by the project itself.

use std::io::Write;
use std::process::{Command, Stdio};
use std::time::Duration;

use poserefer_test_support::{Reaped, poserefer, run};

fn lines(out: &[u8]) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn norm(v: &serde_json::Value) -> f64 {
    v["embedding"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap().powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn embeds_arguments_in_order() {
    let mut cmd = poserefer();
    cmd.args(["embed", "put the cup on that one", "that lamp"]);
    let o = run(cmd, Duration::from_secs(300));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let l = lines(&o.stdout);
    assert_eq!(l.len(), 2);
    assert_eq!(l[0]["text"], "put the cup on that one");
    assert_eq!(l[1]["text"], "that lamp");
    for x in &l {
        assert_eq!(x["embedding"].as_array().unwrap().len(), 384);
        assert!((norm(x) - 1.0).abs() < 1e-4);
    }
}

/// Runs `poserefer embed` with `input` on stdin.
fn embed_stdin(input: &str) -> std::process::Output {
    let mut cmd: Command = poserefer();
    cmd.arg("embed")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = Reaped(cmd.spawn().unwrap());
    child
        .0
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let start = std::time::Instant::now();
    loop {
        if child.0.try_wait().unwrap().is_some() {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "poserefer embed timed out"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut c = child;
    let mut out = Vec::new();
    let mut err = Vec::new();
    std::io::Read::read_to_end(c.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    std::io::Read::read_to_end(c.0.stderr.as_mut().unwrap(), &mut err).unwrap();
    std::process::Output {
        status: c.0.wait().unwrap(),
        stdout: out,
        stderr: err,
    }
}

#[test]
fn an_empty_line_is_named_and_the_others_are_still_embedded() {
    let o = embed_stdin("hello there\n\nthe red vase\n");
    assert!(
        !o.status.success(),
        "an empty text makes the exit status non-zero"
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("line 2"), "{err}");
    let l = lines(&o.stdout);
    let texts: Vec<&str> = l.iter().map(|x| x["text"].as_str().unwrap()).collect();
    assert_eq!(texts, ["hello there", "the red vase"]);
}

#[test]
fn a_text_past_256_tokens_is_truncated_with_a_warning() {
    let long = "word ".repeat(400);
    let o = embed_stdin(&format!("{long}\n"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("256"), "{err}");
    assert_eq!(lines(&o.stdout).len(), 1);
}
