//! `moldy query` and `moldy status`: reports from the results database, on a read-only connection (they work while
//! a run is writing).

use super::args::{FiguresArgs, Query, QueryArgs, StatusArgs};
use crate::store::{Format, Store};

/// The most recently started experiment in the database.
fn latest_experiment(store: &Store) -> Result<String, crate::Error> {
    let table = store
        .sql("SELECT e.name FROM runs r JOIN experiments e ON e.id = r.experiment_id ORDER BY r.id DESC LIMIT 1")?;
    let csv = table.render(Format::Csv);
    csv.lines().nth(1).map(|l| l.trim().trim_matches('"').to_string()).filter(|n| !n.is_empty()).ok_or_else(|| {
        crate::Error::BadInput(format!("query {}: no experiment has been run yet", store.file().display()))
    })
}

fn open(db: &std::path::Path) -> Result<Store, crate::Error> {
    Ok(Store::open_read_only(db)?)
}

/// Renders the asked report.
pub fn query(args: &QueryArgs) -> Result<String, crate::Error> {
    let store = open(&args.results.database())?;
    let experiment = || match &args.experiment {
        Some(e) => Ok(e.clone()),
        None => latest_experiment(&store),
    };
    let table = match &args.what {
        Query::Iae => store.iae(&experiment()?)?,
        Query::Compare { reference, all_pairs, paired, alpha } => {
            if !(*alpha > 0.0 && *alpha < 1.0) {
                return Err(crate::Error::BadInput(format!("query compare --alpha {alpha}: must be between 0 and 1")));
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
        None => latest_experiment(&store)?,
    };
    let mut text = store.status(&experiment)?.render(Format::Table);
    for (stage, reason) in store.skipped_stages(&experiment)? {
        text += &format!("{stage} skipped by the latest run: {reason}\n");
    }
    Ok(text)
}

/// `moldy figures`: renders from the database alone, never retraining or rerunning anything.
pub fn figures(args: &FiguresArgs) -> Result<String, crate::Error> {
    use crate::figures::{render_figures, FigureKind};
    let db = args.results.database();
    let experiment = match &args.experiment {
        Some(e) => e.clone(),
        None => latest_experiment(&open(&db)?)?,
    };
    let which: Vec<FigureKind> = if args.which.is_empty() {
        FigureKind::ALL.to_vec()
    } else {
        args.which.iter().map(|w| w.parse()).collect::<Result<_, _>>()?
    };
    let out = args.out.clone().unwrap_or_else(|| args.results.results.join("figures").join(&experiment));
    Ok(render_figures(&db, &experiment, &out, &which)?.to_string())
}
