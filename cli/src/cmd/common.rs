//! What `train`, `eval` and `reproduce` share: reading a dataset into model inputs, and
//! progress bars.

use std::path::Path;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use poserefer_method::dataset::{Dataset, MotionNeed};
use poserefer_method::gesture::{self, TierConfig};
use poserefer_method::model::Prepared;
use poserefer_method::model::bundle::{DataInfo, data_hash};
use poserefer_method::model::embed::MiniLmEmbedder;

/// A dataset turned into model inputs.
pub struct Loaded {
    pub data: Dataset,
    pub filtered: poserefer_method::dataset::Filtered,
    pub prep: Prepared,
    pub info: DataInfo,
    pub minilm_sha256: String,
    /// The MiniLM behind its cache (eval embeds the names of categories a bundle never saw).
    pub embedder: MiniLmEmbedder,
}

/// Loads and validates a dataset, its gesture tiers (cached) and its MiniLM embeddings (cached).
pub fn load(dir: &Path, model_dir: Option<std::path::PathBuf>) -> anyhow::Result<Loaded> {
    load_with(dir, model_dir, MotionNeed::Required)
}

/// [`load`], with the validity filter for what will score: `MotionNeed::Optional` keeps the
/// references without motion (for configurations without a pose pathway). The gesture tiers
/// need motion: they are left out when a kept reference has none.
pub fn load_with(
    dir: &Path,
    model_dir: Option<std::path::PathBuf>,
    motion: MotionNeed,
) -> anyhow::Result<Loaded> {
    let data =
        Dataset::load(dir).with_context(|| format!("reading the dataset at {}", dir.display()))?;
    let filtered = data.filter_for(motion);
    let all_have_motion = filtered
        .references
        .iter()
        .all(|r| data.recordings[r.recording].motion.is_some());
    let tiers = if all_have_motion {
        gesture::tiers_cached(&data, &filtered, &TierConfig::shipped()?)
            .with_context(|| format!("computing the gesture tiers of {}", dir.display()))?
    } else {
        None
    };
    let embedder = MiniLmEmbedder::provision(model_dir).context("provisioning all-MiniLM-L6-v2")?;
    let bar = spinner("embedding utterances and categories (cached after the first time)");
    let prep = Prepared::new(&data, &filtered, tiers.as_ref(), &embedder)
        .context("preparing model inputs")?;
    bar.finish_and_clear();
    let info = data_info(dir, &data)?;
    Ok(Loaded {
        data,
        filtered,
        prep,
        info,
        minilm_sha256: embedder.model_sha256().to_string(),
        embedder,
    })
}

/// What a bundle records of the dataset it was trained on: its name, directory, rooms and the
/// hash of its metadata, scene and annotation files.
pub fn data_info(dir: &Path, data: &Dataset) -> anyhow::Result<DataInfo> {
    let mut files = vec![dir.join(poserefer_method::dataset::METADATA_FILE)];
    files.extend(data.metadata.rooms.iter().map(|r| dir.join(&r.scene)));
    files.extend(data.metadata.annotations.iter().map(|a| dir.join(&a.path)));
    Ok(DataInfo {
        dataset: data.metadata.dataset.clone(),
        root: dir.display().to_string(),
        hash: data_hash(dir, &files)?,
        rooms: data.rooms.iter().map(|r| r.room_id.clone()).collect(),
    })
}

pub fn spinner(msg: &str) -> ProgressBar {
    let bar = ProgressBar::new_spinner();
    bar.set_message(msg.to_string());
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    bar
}

pub fn bar(total: u64, msg: &str) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg} [{bar:40}] {pos}/{len} steps, {elapsed} elapsed, eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(msg.to_string());
    bar
}
