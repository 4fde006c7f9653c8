//! `poserefer vocab`: how object ids and labels normalise to categories, one JSON line each
//! (`{"id", "category", "structure"}`), by the rules datasets are read with. To check a real
//! scene's ids before evaluating on it.

use std::io::{BufRead, BufWriter, Write};
use std::process::ExitCode;

use anyhow::Context;
use poserefer_method::vocab::Vocabulary;

/// Flags of `poserefer vocab`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Object ids or labels (`Floor_Lamp_9`, `HousePlant1Large`); one per line on stdin when
    /// none are given (blank lines are skipped).
    pub ids: Vec<String>,
}

#[derive(serde::Serialize)]
struct Line<'a> {
    id: &'a str,
    category: String,
    /// Room structure (wall, floor): never a candidate, references to it are filtered.
    structure: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let vocab = Vocabulary::default();
    let mut out = BufWriter::new(std::io::stdout().lock());
    let mut write = |id: &str| -> anyhow::Result<()> {
        let category = vocab.normalize(id);
        let line = Line {
            id,
            structure: vocab.is_structure(&category),
            category,
        };
        serde_json::to_writer(&mut out, &line)?;
        out.write_all(b"\n")?;
        Ok(())
    };
    if args.ids.is_empty() {
        for (i, line) in std::io::stdin().lock().lines().enumerate() {
            let line = line.with_context(|| format!("reading stdin line {}", i + 1))?;
            let id = line.trim();
            if !id.is_empty() {
                write(id)?;
            }
        }
    } else {
        for id in &args.ids {
            write(id)?;
        }
    }
    out.flush()?;
    Ok(ExitCode::SUCCESS)
}
