//! The JSON endpoints: each is the table of a `moldy query` rendered as `--format json` renders it, so a notebook
//! reads the same bytes from `/api/iae?experiment=NAME` as from `moldy query iae --experiment NAME --format json`.
//! Without `experiment`, an endpoint answers for the most recently run experiment, as `moldy query` does.

use super::error::PageError;
use super::routes::Api;
use crate::store::{Cell, Digits, Format, ReportTable, Store, StoreError};

/// The experiments, as `/api/experiments` and the index page list them: `moldy query sql "$EXPERIMENTS"` prints the
/// same rows.
pub(super) const EXPERIMENTS: &str = "SELECT e.name AS experiment, e.description, \
     replace(substr(e.created, 1, 16), 'T', ' ') AS \"created (UTC)\", count(r.id) AS runs, \
     replace(substr(max(r.started), 1, 16), 'T', ' ') AS \"latest run (UTC)\" \
     FROM experiments e LEFT JOIN runs r ON r.experiment_id = e.id GROUP BY e.id ORDER BY e.id";

/// Where each run ran and with what: `/api/provenance` is `moldy query sql "$PROVENANCE"`.
pub(super) const PROVENANCE: &str =
    "SELECT r.id AS run, e.name AS experiment, r.host, r.pid, r.moldy_version AS moldy, \
     r.git_revision AS git, r.libtorch_version AS libtorch, r.device, r.spec_hash AS spec, r.error \
     FROM runs r JOIN experiments e ON e.id = r.experiment_id ORDER BY r.id";

/// Every tuning trial of `experiment` in the order they were asked, with its rung (the epoch it was pruned at) and
/// the best objective of its level so far: `/api/trials` is `moldy query sql "$(trials_sql NAME)"`. The name is
/// quoted as an SQL string, since `Store::sql` takes no parameters.
pub(super) fn trials_sql(experiment: &str) -> String {
    format!(
        "SELECT t.level, t.number AS trial, t.state, t.epochs, t.pruned_at AS \"pruned at epoch\", t.objective, \
         min(t.objective) OVER (PARTITION BY t.level ORDER BY t.number ROWS UNBOUNDED PRECEDING) AS \"best so far\", \
         t.seconds, t.params FROM tuning_trials t JOIN experiments e ON e.id = t.experiment_id \
         WHERE e.name = '{}' ORDER BY t.level, t.number",
        experiment.replace('\'', "''")
    )
}

/// The live trials of `experiment` (`moldy live`'s, jobs of kind `live`): controller, length, IAE, solve times,
/// the share of periods answered on time, and how each ended (a watchdog's stop is its error). `/api/live` is
/// `moldy query sql "$(live_sql NAME)"` with each trial's latency and misses (`with_timing`) after it.
pub(super) fn live_sql(experiment: &str) -> String {
    format!(
        "SELECT c.id AS trial, c.job_key AS job, c.controller, c.steps, c.dt, c.total_iae AS \"total IAE\", \
         c.solve_p50 AS \"solve p50\", c.solve_p99 AS \"solve p99\", c.solve_max AS \"solve max\", \
         c.on_time_fraction AS \"on time\", c.state, c.error, replace(substr(c.created, 1, 16), 'T', ' ') AS \
         \"recorded (UTC)\" FROM control_trials c JOIN jobs j ON j.key = c.job_key \
         JOIN experiments e ON e.id = c.experiment_id WHERE j.kind = 'live' AND e.name = '{}' ORDER BY c.id",
        experiment.replace('\'', "''")
    )
}

/// What changes whenever a run writes: runs begun and ended, jobs begun, ended or changing state, and the rows that
/// tuning, training and control add while their jobs run. Each part is an index lookup or a small table's scan, so
/// the pages can ask every few seconds.
const VERSION: &str = "SELECT (SELECT coalesce(max(id), 0) FROM runs) || ':' \
     || (SELECT count(*) FROM runs WHERE state = 'running') || ':' \
     || (SELECT coalesce(max(coalesce(finished, started)), '') FROM runs) || ':' \
     || (SELECT count(*) FROM jobs WHERE state = 'done') || ':' \
     || (SELECT count(*) FROM jobs WHERE state = 'running') || ':' \
     || (SELECT count(*) FROM jobs WHERE state IN ('failed', 'interrupted')) || ':' \
     || (SELECT coalesce(max(rowid), 0) FROM tuning_trials) || ':' \
     || (SELECT coalesce(max(rowid), 0) FROM tuning_epochs) || ':' \
     || (SELECT coalesce(max(rowid), 0) FROM training_epochs) || ':' \
     || (SELECT coalesce(max(rowid), 0) FROM control_trials) AS version";

/// The body of endpoint `api`.
pub(super) fn json(store: &Store, api: &Api) -> Result<String, PageError> {
    Ok(table(store, api)?.render(Format::Json))
}

/// The body of `/api/version`: `{"version": TOKEN}`.
pub(super) fn version_json(store: &Store) -> Result<String, StoreError> {
    Ok(format!("{{\"version\": {}}}\n", serde_json::Value::from(version(store)?)))
}

/// The table behind endpoint `api`, the same call `moldy query` makes.
pub(super) fn table(store: &Store, api: &Api) -> Result<ReportTable, PageError> {
    let name = |experiment: &Option<String>| match experiment {
        Some(e) => Ok(e.clone()),
        None => store.latest_experiment(),
    };
    Ok(match api {
        Api::Experiments => titled(store.sql(EXPERIMENTS)?, "Experiments: each with its runs".into()),
        Api::Provenance => titled(
            store.sql(PROVENANCE)?,
            "Where each run ran: host, process, moldy and libtorch, git revision, device and spec hash".into(),
        ),
        Api::Runs { experiment } => store.runs(experiment.as_deref())?,
        Api::Iae { experiment } => store.iae(&name(experiment)?)?,
        Api::Compare { experiment, reference, alpha, paired, all_pairs } => {
            store.compare(&name(experiment)?, reference.as_deref(), *alpha, *paired, *all_pairs)?
        }
        Api::Models { experiment } => store.models(&name(experiment)?)?,
        Api::Tuning { experiment } => store.tuning(&name(experiment)?)?,
        Api::Trials { experiment } => {
            let name = name(experiment)?;
            // `runs` refuses an experiment that is not recorded, as the other queries do; the SQL alone would
            // answer no rows.
            store.runs(Some(&name))?;
            let title =
                format!("Every tuning trial of experiment `{name}`, with the best objective of its level so far");
            titled(store.sql(&trials_sql(&name))?, title)
        }
        Api::Live { experiment } => {
            let name = name(experiment)?;
            store.runs(Some(&name))?;
            let title = format!(
                "Live trials of experiment `{name}` (`moldy live`): timing (latency: a state's arrival to its command's \
                 publication; misses: periods whose solve was late), and how each ended"
            );
            with_timing(store, titled(store.sql(&live_sql(&name))?, title))?
        }
        Api::Status { experiment } => store.status(&name(experiment)?)?,
    })
}

/// `live`, the table of `live_sql`, with each trial's latency (median, 99th percentile, largest) and the periods it
/// missed, read from the timing table its job recorded (`live`: a row per period); a trial without one says none.
fn with_timing(store: &Store, mut live: ReportTable) -> Result<ReportTable, StoreError> {
    let job = live.headers.iter().position(|h| h == "job");
    live.headers.extend(["latency p50", "latency p99", "latency max", "misses"].map(String::from));
    for row in &mut live.rows {
        let timing = match job.and_then(|j| row.get(j)) {
            Some(Cell::Text(key)) => store.trajectory(key, "live")?,
            _ => None,
        };
        let column = |name: &str| -> Option<Vec<f64>> {
            let t = timing.as_ref()?;
            let c = t.columns.iter().position(|n| n == name)?;
            Some(t.data.chunks(t.columns.len()).map(|r| f64::from(r[c])).collect())
        };
        // The spread `moldy live` and its bench report of a session's latencies.
        let latency = crate::stats::Spread::of(column("latency").unwrap_or_default().into_iter());
        let shown = |v: f64| (latency.count > 0).then_some(v);
        let misses = column("on_time").map(|on| on.iter().filter(|&&v| v == 0.0).count() as i64);
        let seconds = Digits::Significant(3);
        row.extend([
            Cell::float(shown(latency.p50), seconds),
            Cell::float(shown(latency.p99), seconds),
            Cell::float(shown(latency.max), seconds),
            Cell::opt_int(misses),
        ]);
    }
    Ok(live)
}

/// `table` under `title` (an SQL query's table is titled with its text, which a page should not show).
fn titled(mut table: ReportTable, title: String) -> ReportTable {
    table.title = title;
    table
}

/// The token that `/api/version` answers and each page carries: equal tokens, the same data.
pub(super) fn version(store: &Store) -> Result<String, StoreError> {
    let table = store.sql(VERSION)?;
    Ok(match table.rows.first().and_then(|r| r.first()) {
        Some(Cell::Text(v)) => v.clone(),
        _ => String::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_dir::TempDir;

    #[test]
    fn the_sql_endpoints_read_an_empty_database_and_quote_names() {
        let dir = TempDir::new("serve-api");
        let file = dir.0.join("moldy.sqlite");
        drop(Store::open(&file).unwrap());
        let store = Store::open_read_only(&file).unwrap();
        for sql in
            [EXPERIMENTS.to_string(), PROVENANCE.to_string(), trials_sql("it's; DROP TABLE runs; --"), live_sql("it's")]
        {
            let table = store.sql(&sql).unwrap_or_else(|e| panic!("{sql}: {e}"));
            assert!(table.rows.is_empty(), "{sql}");
        }
        assert_eq!(
            store.sql(EXPERIMENTS).unwrap().headers,
            ["experiment", "description", "created (UTC)", "runs", "latest run (UTC)"]
        );
        // Nothing recorded: every count and id is 0, every time empty.
        assert_eq!(version(&store).unwrap(), "0:0::0:0:0:0:0:0:0");
        assert_eq!(version_json(&store).unwrap(), "{\"version\": \"0:0::0:0:0:0:0:0:0\"}\n");
        let err = table(&store, &Api::Iae { experiment: None }).unwrap_err();
        assert!(matches!(err, PageError::Store(StoreError::NoExperiment { .. })), "{err}");
        let err = table(&store, &Api::Trials { experiment: Some("nope".into()) }).unwrap_err();
        assert!(matches!(err, PageError::Store(StoreError::UnknownExperiment { .. })), "{err}");
    }

    #[test]
    fn a_live_trial_shows_its_latency_and_misses_from_its_timing_table() {
        use crate::store::{ControlTrialRecord, ControllerKind, JobKind, OutcomeState, TrajectoryTable};
        let dir = TempDir::new("serve-live");
        let file = dir.0.join("moldy.sqlite");
        let mut writer = Store::open(&file).unwrap();
        let run = writer.begin_run(&crate::store::plain_run("hil", "h")).unwrap();
        // 101 periods with latencies 1..=101 ms, every tenth solve late; a second trial recorded no timing table.
        let columns = ["time", "latency", "on_time"].map(String::from).to_vec();
        let data: Vec<f32> =
            (0..101).flat_map(|k| [k as f32 * 0.04, (k + 1) as f32 * 1e-3, f32::from(k % 10 != 3)]).collect();
        let trial = ControlTrialRecord {
            controller: ControllerKind::Pid,
            model_job: None,
            steps: 101,
            dt: 0.04,
            states: vec!["u".into()],
            iae_per_state: Some(vec![1.0]),
            total_iae: Some(1.0),
            iae_time_normalized: Some(0.04),
            solve: None,
            on_time_fraction: Some(0.9),
            state: OutcomeState::Ok,
            error: None,
            settings: serde_json::json!({}),
            seconds: Some(4.0),
        };
        for (key, timing) in [("live/pid/1", true), ("live/pid/2", false)] {
            writer.begin_job(key, JobKind::Live, run).unwrap();
            writer
                .transaction(|tx| {
                    tx.put_control_trial(key, &trial)?;
                    if timing {
                        let live =
                            TrajectoryTable { name: "live".into(), columns: columns.clone(), data: data.clone() };
                        tx.put_trajectory(key, &live)?;
                    }
                    tx.finish_job(key, 4.0)
                })
                .unwrap();
        }
        let store = Store::open_read_only(&file).unwrap();
        let live = table(&store, &Api::Live { experiment: Some("hil".into()) }).unwrap();
        let at =
            |row: usize, header: &str| live.rows[row][live.headers.iter().position(|h| h == header).unwrap()].clone();
        assert_eq!(at(0, "job"), Cell::text("live/pid/1"));
        let seconds = |cell: Cell| match cell {
            Cell::Float(v, _) => v,
            other => panic!("{other:?}"),
        };
        // The middle of 101 values is the 51st; the 99th percentile the 100th; f32 seconds read back as f64.
        assert!((seconds(at(0, "latency p50")) - 0.051).abs() < 1e-6);
        assert!((seconds(at(0, "latency p99")) - 0.100).abs() < 1e-6);
        assert!((seconds(at(0, "latency max")) - 0.101).abs() < 1e-6);
        assert_eq!(at(0, "misses"), Cell::Int(10));
        for header in ["latency p50", "latency p99", "latency max", "misses"] {
            assert_eq!(at(1, header), Cell::Null, "{header} of a trial without a timing table");
        }
    }
}
