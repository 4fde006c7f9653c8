//! Published numbers have one source: every block of the README and of the guide's chapters
//! that quote results (`DOCS`, the list `scripts/publish.py` fills) marked `<!-- published: FILE -->` ... `<!-- end published -->` is that file (written by the
//! command that measured it), and each such file is what its program makes of the raw report
//! beside it.

use std::time::Duration;

use poserefer_test_support::{poserefer, repo, run};

const DOCS: [&str; 4] = [
    "README.md",
    "docs/PERFORMANCE.md",
    "docs/MODEL.md",
    "docs/STANDIN.md",
];
const OPEN: &str = "<!-- published: ";
const CLOSE: &str = "<!-- end published -->";

/// (source file, text between the marks) of every published block of `doc`.
fn blocks(doc: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut rest = doc;
    while let Some(i) = rest.find(OPEN) {
        let after = &rest[i + OPEN.len()..];
        let end_name = after
            .find(" -->")
            .unwrap_or_else(|| panic!("an unclosed mark: {}", &after[..after.len().min(80)]));
        let name = after[..end_name].trim().to_string();
        let body_start = &after[end_name + " -->".len()..];
        let close = body_start
            .find(CLOSE)
            .unwrap_or_else(|| panic!("published: {name}: no {CLOSE}"));
        out.push((name, body_start[..close].trim().to_string()));
        rest = &body_start[close + CLOSE.len()..];
    }
    out
}

#[test]
fn every_published_block_is_its_source_file() {
    let root = repo();
    let mut seen = 0;
    for doc in DOCS {
        let text = std::fs::read_to_string(root.join(doc)).unwrap_or_else(|e| panic!("{doc}: {e}"));
        for (name, body) in blocks(&text) {
            let source = std::fs::read_to_string(root.join(&name))
                .unwrap_or_else(|e| panic!("{doc}: published {name}: {e}"));
            assert_eq!(
                body,
                source.trim(),
                "{doc}: the block published from {name} is not that file (copy it in again)"
            );
            seen += 1;
        }
    }
    assert!(
        seen >= 2,
        "the fault and soak tables are published ({seen} blocks)"
    );
}

#[test]
fn the_fault_tables_are_what_their_fault_reports_say() {
    // In real time (kills and hangs), and in a batch run (kills).
    for dir in [
        "docs/results/faults",
        "docs/results/faults-batch",
        "docs/results/faults-two-hosts",
        "docs/results/faults-two-hosts-batch",
    ] {
        let dir = repo().join(dir);
        let mut c = poserefer();
        c.arg("faults")
            .arg("--markdown-of")
            .arg(dir.join("faults.json"));
        let o = run(c, Duration::from_secs(60));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let md = std::fs::read_to_string(dir.join("faults.md")).unwrap();
        assert_eq!(String::from_utf8_lossy(&o.stdout), md, "{}", dir.display());
    }
}

#[test]
fn the_bench_reports_are_what_their_bench_json_says() {
    // The full benchmark, and the recorder's and live view's cost (`bench --observers`).
    for dir in ["docs/results/bench-full", "docs/results/bench-observers"] {
        let dir = repo().join(dir);
        let mut c = poserefer();
        c.arg("bench")
            .arg("--markdown-of")
            .arg(dir.join("bench.json"));
        let o = run(c, Duration::from_secs(60));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let md = std::fs::read_to_string(dir.join("bench.md"))
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        assert_eq!(String::from_utf8_lossy(&o.stdout), md, "{}", dir.display());
    }
}

#[test]
fn the_soak_table_is_what_the_soak_summary_says() {
    let dir = repo().join("docs/results/soak");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("soak.json")).unwrap()).unwrap();
    let md = std::fs::read_to_string(dir.join("soak.md")).unwrap();
    assert!(
        md.contains(&format!("{} decisions", summary["decisions"])),
        "{md}"
    );
    let stages = summary["stages"].as_object().unwrap();
    assert_eq!(stages.len(), 6);
    for (s, x) in stages {
        let row = md
            .lines()
            .find(|l| l.starts_with(&format!("| {s} |")))
            .unwrap_or_else(|| panic!("no row for {s}"));
        let growth = x["rss_growth_pct"].as_f64().unwrap();
        assert!(row.contains(&format!("{growth:+.2}%")), "{s}: {row}");
        // What the benchmark is for: flat after the warm-up.
        assert!(growth < 5.0, "{s}: resident memory grew {growth}%");
        assert!(
            x["fds_end"].as_u64() <= x["fds_after_warmup"].as_u64(),
            "{s}: {x}"
        );
    }
    assert!(summary["shm_end"].as_u64() <= summary["shm_after_warmup"].as_u64());
}

/// Every document with a published block is one `DOCS` names, and one `scripts/publish.py`
/// fills: a block in any other is checked by nothing.
#[test]
fn every_document_with_a_published_block_is_checked_and_filled() {
    let root = repo();
    let publish = std::fs::read_to_string(root.join("scripts/publish.py")).unwrap();
    let mut docs = vec!["README.md".to_string()];
    for e in std::fs::read_dir(root.join("docs")).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        if name.ends_with(".md") {
            docs.push(format!("docs/{name}"));
        }
    }
    for doc in docs {
        let text = std::fs::read_to_string(root.join(&doc)).unwrap();
        if text.contains(OPEN) {
            assert!(
                DOCS.contains(&doc.as_str()),
                "{doc} publishes blocks but published.rs's DOCS does not name it"
            );
            assert!(
                publish.contains(&format!("\"{doc}\"")),
                "{doc} publishes blocks but scripts/publish.py's DOCS does not name it"
            );
        }
    }
    for doc in DOCS {
        assert!(
            publish.contains(&format!("\"{doc}\"")),
            "scripts/publish.py's DOCS does not name {doc}"
        );
    }
}

/// The reproduction the guide's tables come from (issue 14: the paper's recipe, whole):
/// `docs/MODEL.md` publishes its tables and findings, `docs/STANDIN.md` its check on real text.
const REPRODUCTION: &str = "docs/results/standin-seed3-epochs50";

#[test]
fn the_guide_publishes_the_reproductions_tables_and_findings() {
    for (doc, file) in [
        ("docs/MODEL.md", "recipe.md"),
        ("docs/MODEL.md", "table1.md"),
        ("docs/MODEL.md", "table2.md"),
        ("docs/MODEL.md", "table3.md"),
        ("docs/MODEL.md", "oracle.md"),
        ("docs/MODEL.md", "findings.md"),
        ("docs/STANDIN.md", "realism.md"),
    ] {
        let text = std::fs::read_to_string(repo().join(doc)).unwrap();
        let published: Vec<String> = blocks(&text).into_iter().map(|(name, _)| name).collect();
        let name = format!("{REPRODUCTION}/{file}");
        assert!(
            published.contains(&name),
            "{doc} does not publish {name}: its tables must be the reproduction's files"
        );
    }
}

#[test]
fn the_reproductions_markdown_is_what_its_json_says() {
    let dir = repo().join(REPRODUCTION);
    let tmp = tempfile::tempdir().unwrap();
    for file in [
        "table1.json",
        "table2.json",
        "table3.json",
        "oracle.json",
        "ttests.json",
        "realism.json",
    ] {
        std::fs::copy(dir.join(file), tmp.path().join(file))
            .unwrap_or_else(|e| panic!("{REPRODUCTION}/{file}: {e}"));
    }
    let mut c = poserefer();
    c.arg("reproduce").arg("--markdown-of").arg(tmp.path());
    let o = run(c, Duration::from_secs(60));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for file in [
        "recipe.md",
        "table1.md",
        "table2.md",
        "table3.md",
        "oracle.md",
        "findings.md",
        "findings.json",
        "realism.md",
    ] {
        let made = std::fs::read_to_string(tmp.path().join(file)).unwrap();
        let stored = std::fs::read_to_string(dir.join(file))
            .unwrap_or_else(|e| panic!("{REPRODUCTION}/{file}: {e}"));
        assert_eq!(
            made, stored,
            "{REPRODUCTION}/{file} is not what its JSON makes"
        );
    }
    // The recipe says what the issue asks: the paper's, whole.
    let t1: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("table1.json")).unwrap()).unwrap();
    let r = &t1["recipe"];
    assert_eq!(r["seeds"], 3, "{r}");
    assert_eq!(r["epochs"], 50, "{r}");
    for key in ["dataset_hash", "code_version", "generator", "command"] {
        assert!(r[key].as_str().is_some_and(|s| !s.is_empty()), "{key}: {r}");
    }
    assert!(r["wall_s"].as_f64().is_some_and(|w| w > 0.0), "{r}");
}

#[test]
fn the_reproduction_is_of_the_default_standin_as_it_is_generated_now() {
    let t1: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(repo().join(REPRODUCTION).join("table1.json")).unwrap(),
    )
    .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("standin");
    let mut c = poserefer();
    c.args(["synth", "--seed", "0", "--out"]).arg(&data);
    let o = run(c, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut c = poserefer();
    c.args(["data", "check"]).arg(&data);
    let o = run(c, Duration::from_secs(300));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let check: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        check["dataset_hash"], t1["recipe"]["dataset_hash"],
        "the default stand-in changed since {REPRODUCTION} was made: run the recipe again \
         (`poserefer reproduce --seeds 3 --epochs 50`) and publish it"
    );
}
