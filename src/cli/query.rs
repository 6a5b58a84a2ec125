//! `moldy query` and `moldy status`: reports from the results database, on a read-only connection (they work while
//! a run is writing).

use super::args::{FiguresArgs, Query, QueryArgs, StatusArgs};
use crate::error::UsageError;
use crate::store::{Format, Store};

fn open(db: &std::path::Path) -> Result<Store, crate::Error> {
    Ok(Store::open_read_only(db)?)
}

/// Renders the asked report.
pub fn query(args: &QueryArgs) -> Result<String, crate::Error> {
    let store = open(&args.results.database())?;
    let experiment = || match &args.experiment {
        Some(e) => Ok(e.clone()),
        None => store.latest_experiment(),
    };
    let table = match &args.what {
        Query::Iae => store.iae(&experiment()?)?,
        Query::Compare { reference, all_pairs, paired, alpha } => {
            if !(*alpha > 0.0 && *alpha < 1.0) {
                return Err(UsageError::Alpha { alpha: *alpha }.into());
            }
            store.compare(&experiment()?, reference.as_deref(), *alpha, *paired, *all_pairs)?
        }
        Query::Runs => store.runs(args.experiment.as_deref())?,
        Query::Models => store.models(&experiment()?)?,
        Query::Tuning => store.tuning(&experiment()?)?,
        Query::Status => store.status(&experiment()?)?,
        Query::Sql { query } => store.sql(query)?,
    };
    Ok(table.render(args.format))
}

/// `moldy status [SPEC]`.
pub fn status(args: &StatusArgs) -> Result<String, crate::Error> {
    let store = open(&args.results.database())?;
    let experiment = match &args.spec {
        Some(path) => {
            let source = crate::spec::SpecSource::read(path).map_err(crate::spec::SpecErrors::from)?;
            source.load()?.name
        }
        None => store.latest_experiment()?,
    };
    let mut text = store.status(&experiment)?.render(Format::Table);
    for (stage, reason) in store.skipped_stages(&experiment)? {
        text += &format!("{stage} skipped by the latest run: {reason}\n");
    }
    text += &slurm_queue(&store.slurm_jobs(&experiment)?);
    Ok(text)
}

/// The Slurm jobs of an experiment's runs: the latest submission of each piece of work, with the queue's state now
/// for those not yet taken in (the recorded one when Slurm cannot be asked), and the earlier attempts' endings.
fn slurm_queue(rows: &[crate::store::SlurmJobRow]) -> String {
    use std::collections::BTreeMap;
    if rows.is_empty() {
        return String::new();
    }
    let mut latest: BTreeMap<&str, &crate::store::SlurmJobRow> = BTreeMap::new();
    for r in rows {
        let e = latest.entry(&r.work_key).or_insert(r);
        if r.attempt > e.attempt {
            *e = r;
        }
    }
    let open: Vec<&&crate::store::SlurmJobRow> = latest.values().filter(|r| !r.ingested).collect();
    let (queue, note) = match crate::cluster::Slurm::connect(crate::spec::SlurmSpec::default()) {
        Ok(slurm) => (Some(crate::cluster::Queue::new(slurm, std::time::Duration::from_secs(5))), String::new()),
        Err(e) if open.is_empty() => (None, format!(" ({e})")),
        Err(e) => (None, format!("; states as last recorded: {e}")),
    };
    let mut s = format!(
        "slurm: {} piece(s) of work, {} taken in, {} submission(s) in all{note}\n",
        latest.len(),
        latest.len() - open.len(),
        rows.len()
    );
    if !open.is_empty() {
        s += &format!("{:<10} {:<12} {:>7}  {:<14} {}\n", "kind", "slurm job", "attempt", "state", "reason");
    }
    for r in open {
        let (state, reason) = match queue.as_ref().map(|q| q.status(&crate::cluster::JobId(r.slurm_id.clone()))) {
            Some(Ok(now)) => (now.state.word(), now.reason),
            _ => (r.state.clone(), r.reason.clone().unwrap_or_default()),
        };
        s += &format!("{:<10} {:<12} {:>7}  {:<14} {reason}\n", r.kind, r.slurm_id, r.attempt, state);
    }
    let ended: Vec<String> = rows
        .iter()
        .filter(|r| !r.ingested && latest.get(r.work_key.as_str()).is_some_and(|l| l.attempt > r.attempt))
        .map(|r| {
            format!("{} {}{}", r.slurm_id, r.state, r.reason.as_ref().map_or(String::new(), |x| format!(" ({x})")))
        })
        .collect();
    if !ended.is_empty() {
        s += &format!("earlier attempts that left no result: {}\n", ended.join(", "));
    }
    s
}

/// `moldy figures`: renders from the database alone, never retraining or rerunning anything.
pub fn figures(args: &FiguresArgs) -> Result<String, crate::Error> {
    use crate::figures::{render_figures, FigureKind};
    let db = args.results.database();
    let experiment = match &args.experiment {
        Some(e) => e.clone(),
        None => open(&db)?.latest_experiment()?,
    };
    let which: Vec<FigureKind> = if args.which.is_empty() {
        FigureKind::ALL.to_vec()
    } else {
        args.which.iter().map(|w| w.parse().map_err(crate::figures::FigureError::from)).collect::<Result<_, _>>()?
    };
    let out = args.out.clone().unwrap_or_else(|| args.results.results.join("figures").join(&experiment));
    Ok(render_figures(&db, &experiment, &out, &which)?.to_string())
}
