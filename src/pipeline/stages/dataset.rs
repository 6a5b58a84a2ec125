//! The dataset stage: builds the spec's dataset (or reuses the one its content key names) and records it.

use std::time::Instant;

use crate::data::Prepared;
use crate::pipeline::jobs::{Context, Outputs, Trouble};
use crate::pipeline::plan::StageKind;
use crate::pipeline::runner::StageOutcome;
use crate::store::{DatasetRecord, JobKind, Store};
use crate::util::hash::sha256_hex;

/// Builds or reuses the dataset; a dataset that cannot be built ends the run (every later stage needs it).
pub(in crate::pipeline) fn run(
    cx: &Context,
    store: &mut Store,
    out: &mut Outputs,
    _: &mut Trouble,
) -> Result<StageOutcome, crate::Error> {
    let started = Instant::now();
    let dataset_bar = cx.progress.job("dataset", 1, "");
    // The orchestrator read the data before it wrote anything (bad input is refused there); here it is saved.
    let pending = out.pending.take().ok_or(crate::pipeline::PipelineError::NoDataset)?;
    let prepared = pending.save()?;
    let dataset_job = crate::pipeline::keys::dataset_job(&prepared.dataset.meta.key);
    let reused = record_dataset(cx, store, &dataset_job, &prepared, started.elapsed().as_secs_f64())?;
    let m = &prepared.dataset.meta;
    let dataset_summary = format!(
        "{} {} samples ({} train / {} validation), {} at {}",
        if reused { "reused" } else { "built" },
        m.train_rows + m.validation_rows,
        m.train_rows,
        m.validation_rows,
        m.source,
        prepared.dir.display()
    );
    if reused {
        dataset_bar.reused();
    } else {
        dataset_bar.finish(&dataset_summary);
    }
    out.prepared = Some(prepared);
    Ok(StageOutcome::Done(dataset_summary))
}

/// Records the dataset job; true when it was already recorded.
fn record_dataset(
    cx: &Context,
    store: &mut Store,
    key: &str,
    p: &Prepared,
    seconds: f64,
) -> Result<bool, crate::Error> {
    if cx.reusable(store, key, StageKind::Dataset)? {
        return Ok(true);
    }
    store.begin_job(key, JobKind::Dataset, cx.run)?;
    let manifest = std::fs::read(p.dir.join("manifest.json")).unwrap_or_default();
    store.transaction(|tx| {
        tx.put_dataset(
            key,
            &DatasetRecord {
                key: p.dataset.meta.key.clone(),
                path: p.dir.display().to_string(),
                manifest_sha256: sha256_hex(&manifest),
                train_rows: p.dataset.meta.train_rows as i64,
                validation_rows: p.dataset.meta.validation_rows as i64,
                source: p.dataset.meta.source.clone(),
            },
        )?;
        tx.finish_job(key, seconds)
    })?;
    Ok(p.reused)
}
