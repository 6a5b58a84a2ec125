//! The reports behind `moldy query`, as methods of `Store` that return `ReportTable`s: the paper's IAE comparison,
//! runs, models, tuning, job status, and free SQL on a read-only connection.

use rusqlite::types::ValueRef;
use rusqlite::{params, OptionalExtension};

use super::database::Store;
use super::error::{Sqlite, StoreError};
use super::table::{Cell, Digits, ReportTable};

/// Total IAE values are sums over hundreds of steps; four significant digits tell the levels apart.
const IAE: Digits = Digits::Significant(4);
const LOSS: Digits = Digits::Significant(4);

impl Store {
    /// The paper's comparison: closed-loop total IAE per (planner, factor level, hyperparameter source) of the
    /// planners on the learned models (`nempc/tuned`, `mppi/uniform`), and per baseline controller (`pid`,
    /// `analytical` for NEMPC on the plant's equations, `analytical_mppi`, `analytical_cem`), sorted by mean IAE (best first). `models` counts the distinct
    /// models with a successful trial, `n` the successful trials in the statistics; failed trials are only counted.
    /// The 95 % intervals of the mean and
    /// the median are percentile bootstraps over models (then each model's trials): models are the unit of
    /// replication.
    pub fn iae(&self, experiment: &str) -> Result<ReportTable, StoreError> {
        let configs = self.control_groups(experiment)?;
        // (mean, median) of the pooled successful trials; configurations without one sort last.
        let mut lines: Vec<(Option<(f64, f64)>, super::compare::ControlGroup)> = configs
            .into_iter()
            .map(|c| {
                let values: Vec<f64> = c.replicates.iter().flat_map(|r| r.trials.iter().copied()).collect();
                let stats = (!values.is_empty()).then(|| (crate::stats::mean(&values), crate::stats::median(&values)));
                (stats, c)
            })
            .collect();
        lines.sort_by(|a, b| {
            let mean = |s: &Option<(f64, f64)>| s.map_or(f64::INFINITY, |s| s.0);
            let key = |c: &super::compare::ControlGroup| (c.controller, c.level.clone(), c.source);
            mean(&a.0).total_cmp(&mean(&b.0)).then_with(|| key(&a.1).cmp(&key(&b.1)))
        });
        let mut table = ReportTable::new(
            format!(
                "Closed-loop total IAE, experiment `{experiment}` (lower is better; fail: failed trials, not in the stats; \
                 CI: 95% bootstrap over models, n < 2: fewer than two models)"
            ),
            &["method", "level", "models", "n", "fail", "mean", "mean CI", "median", "median CI"],
        );
        let mut rng = crate::stats::bootstrap_rng();
        for (stats, c) in lines {
            let method = match (c.controller, c.source) {
                (planner, Some(source)) if planner.on_learned_model() => format!("{planner}/{source}"),
                (controller, _) => controller.to_string(),
            };
            let method = if c.live { format!("live {method}") } else { method };
            let models = c.controller.on_learned_model().then_some(c.replicates.len() as i64);
            let n = c.replicates.iter().map(|r| r.trials.len()).sum::<usize>();
            let [mean_ci, median_ci] = super::compare::intervals(&c.replicates, &mut rng);
            table.push(vec![
                Cell::text(method),
                Cell::opt_text(c.level),
                Cell::opt_int(models),
                Cell::Int(n as i64),
                Cell::Int(c.failed as i64),
                Cell::float(stats.map(|s| s.0), IAE),
                mean_ci,
                Cell::float(stats.map(|s| s.1), IAE),
                median_ci,
            ]);
        }
        Ok(table)
    }

    /// The rows `sql` (bound to `params`) returns, each read by `row`; a failure at any step names `action`.
    pub(super) fn rows_of<T>(
        &self,
        action: &str,
        sql: &str,
        params: impl rusqlite::Params,
        row: impl FnMut(&rusqlite::Row<'_>) -> rusqlite::Result<T>,
    ) -> Result<Vec<T>, StoreError> {
        let mut stmt = self.conn().prepare(sql).map_err(StoreError::sql(self.file(), action))?;
        let rows = stmt.query_map(params, row).map_err(StoreError::sql(self.file(), action))?;
        rows.collect::<Result<_, _>>().map_err(StoreError::sql(self.file(), action))
    }

    /// Every recorded `moldy run` (of `experiment`, if given), oldest first.
    pub fn runs(&self, experiment: Option<&str>) -> Result<ReportTable, StoreError> {
        if let Some(name) = experiment {
            self.experiment_id(name)?;
        }
        let title = match experiment {
            Some(name) => format!("Runs of experiment `{name}`"),
            None => "Runs".to_string(),
        };
        let mut table = ReportTable::new(
            title,
            &["run", "experiment", "state", "started (UTC)", "seconds", "done", "failed", "device", "cpu", "kernels"],
        );
        let rows = self.rows_of(
            "read the runs",
            "SELECT r.id, e.name, r.state, replace(substr(r.started, 1, 16), 'T', ' '),
                     (julianday(r.finished) - julianday(r.started)) * 86400.0,
                     (SELECT count(*) FROM jobs j WHERE j.run_id = r.id AND j.state = 'done'),
                     (SELECT count(*) FROM jobs j WHERE j.run_id = r.id AND j.state = 'failed'),
                     r.device, r.cpu, r.kernels
                 FROM runs r JOIN experiments e ON e.id = r.experiment_id
                 WHERE ?1 IS NULL OR e.name = ?1
                 ORDER BY r.id",
            [experiment],
            |row| {
                Ok(vec![
                    Cell::Int(row.get(0)?),
                    Cell::text(row.get::<_, String>(1)?),
                    Cell::text(row.get::<_, String>(2)?),
                    Cell::text(row.get::<_, String>(3)?),
                    Cell::float(row.get(4)?, Digits::Decimals(0)),
                    Cell::Int(row.get(5)?),
                    Cell::Int(row.get(6)?),
                    Cell::text(row.get::<_, String>(7)?),
                    Cell::opt_text(row.get::<_, Option<String>>(8)?),
                    Cell::opt_text(row.get::<_, Option<String>>(9)?),
                ])
            },
        )?;
        for row in rows {
            table.push(row);
        }
        Ok(table)
    }

    /// The trained models of `experiment`, with their validation loss and mean closed-loop IAE.
    pub fn models(&self, experiment: &str) -> Result<ReportTable, StoreError> {
        let id = self.experiment_id(experiment)?;
        let action = format!("read the models of experiment `{experiment}`");
        let mut table = ReportTable::new(
            format!(
                "Models of experiment `{experiment}` (best@: epoch of the best validation loss; open-loop: total IAE \
                 of the latest open-loop validation; IAE: mean closed-loop IAE; trained on: moldy's kernel on its \
                 SIMD path, or libtorch)"
            ),
            &[
                "model",
                "level",
                "hparams",
                "seed",
                "state",
                "epochs",
                "best@",
                "val loss",
                "open-loop",
                "IAE",
                "trained on",
            ],
        );
        let rows = self.rows_of(
            &action,
            "SELECT m.id, m.level, m.hparam_source, m.seed, m.state, m.epochs, m.best_epoch,
                     m.best_validation_loss,
                     (SELECT o.total_iae FROM open_loop o WHERE o.model_id = m.id ORDER BY o.id DESC LIMIT 1),
                     (SELECT avg(c.total_iae) FROM current_control_trials c WHERE c.model_id = m.id AND c.state = 'ok'),
                     m.training_path
                 FROM models m WHERE m.experiment_id = ?1
                 ORDER BY m.level, m.hparam_source, m.seed, m.id",
            [id],
            |row| {
                Ok(vec![
                    Cell::Int(row.get(0)?),
                    Cell::text(row.get::<_, String>(1)?),
                    Cell::text(row.get::<_, String>(2)?),
                    Cell::Int(row.get(3)?),
                    Cell::text(row.get::<_, String>(4)?),
                    Cell::Int(row.get(5)?),
                    Cell::opt_int(row.get(6)?),
                    Cell::float(row.get(7)?, LOSS),
                    Cell::float(row.get(8)?, IAE),
                    Cell::float(row.get(9)?, IAE),
                    Cell::opt_text(row.get::<_, Option<String>>(10)?),
                ])
            },
        )?;
        for row in rows {
            table.push(row);
        }
        Ok(table)
    }

    /// Per study level: the three best complete trials (by objective) and any trial chosen for training, marked
    /// with the source it was chosen as (`tuned`, `uniform`). A level without a complete trial shows one empty row.
    pub fn tuning(&self, experiment: &str) -> Result<ReportTable, StoreError> {
        let id = self.experiment_id(experiment)?;
        let action = format!("read the tuning trials of experiment `{experiment}`");
        let mut table = ReportTable::new(
            format!("Tuning of experiment `{experiment}`: best trials per level (trials: run in the level)"),
            &["level", "trials", "rank", "trial", "epochs", "objective", "chosen", "params"],
        );
        let rows = self.rows_of(
            &action,
            "WITH counts AS (
                     SELECT level, count(*) AS n FROM tuning_trials WHERE experiment_id = ?1 GROUP BY level
                 ), ranked AS (
                     SELECT t.id, t.level, t.number, t.epochs, t.objective, t.params,
                         row_number() OVER (PARTITION BY t.level ORDER BY t.objective, t.number) AS rank,
                         (SELECT group_concat(source, '+')
                          FROM (SELECT DISTINCT source FROM tuning_choices c WHERE c.trial_id = t.id
                                ORDER BY source)) AS chosen
                     FROM tuning_trials t
                     WHERE t.experiment_id = ?1 AND t.state = 'complete' AND t.objective IS NOT NULL
                 )
                 SELECT c.level, c.n, r.rank, r.number, r.epochs, r.objective, r.chosen, r.params
                 FROM counts c LEFT JOIN ranked r ON r.level = c.level AND (r.rank <= 3 OR r.chosen IS NOT NULL)
                 ORDER BY c.level, r.rank",
            [id],
            |row| {
                Ok(vec![
                    Cell::text(row.get::<_, String>(0)?),
                    Cell::Int(row.get(1)?),
                    Cell::opt_int(row.get(2)?),
                    Cell::opt_int(row.get(3)?),
                    Cell::opt_int(row.get(4)?),
                    Cell::float(row.get(5)?, LOSS),
                    Cell::opt_text(row.get::<_, Option<String>>(6)?),
                    Cell::opt_text(row.get::<_, Option<String>>(7)?),
                ])
            },
        )?;
        for row in rows {
            table.push(row);
        }
        Ok(table)
    }

    /// Jobs of `experiment` by kind (in pipeline order) and state, with the seconds the done ones took, and a total.
    pub fn status(&self, experiment: &str) -> Result<ReportTable, StoreError> {
        let id = self.experiment_id(experiment)?;
        let action = format!("read the jobs of experiment `{experiment}`");
        let mut table = ReportTable::new(
            format!("Jobs of experiment `{experiment}`"),
            &["kind", "jobs", "done", "running", "pending", "failed", "interrupted", "seconds"],
        );
        let rows = self.rows_of(
            &action,
            "SELECT kind, count(*),
                     sum(state = 'done'), sum(state = 'running'), sum(state = 'pending'), sum(state = 'failed'),
                     sum(state = 'interrupted'), sum(CASE WHEN state = 'done' THEN seconds END)
                 FROM jobs WHERE experiment_id = ?1
                 GROUP BY kind
                 ORDER BY CASE kind WHEN 'dataset' THEN 0 WHEN 'tune' THEN 1 WHEN 'train' THEN 2
                     WHEN 'validate' THEN 3 WHEN 'control' THEN 4 WHEN 'baseline' THEN 5 WHEN 'figures' THEN 6
                     ELSE 7 END, kind",
            [id],
            |row| {
                let counts: Vec<i64> = (1..=6).map(|i| row.get(i)).collect::<Result<_, _>>()?;
                Ok((row.get::<_, String>(0)?, counts, row.get::<_, Option<f64>>(7)?))
            },
        )?;
        let mut totals = [0i64; 6];
        let mut seconds = 0.0;
        for (kind, counts, secs) in rows {
            totals.iter_mut().zip(&counts).for_each(|(t, c)| *t += c);
            seconds += secs.unwrap_or(0.0);
            let mut cells = vec![Cell::text(kind)];
            cells.extend(counts.into_iter().map(Cell::Int));
            cells.push(Cell::float(secs, Digits::Decimals(1)));
            table.push(cells);
        }
        if table.rows.len() > 1 {
            let mut cells = vec![Cell::text("total")];
            cells.extend(totals.into_iter().map(Cell::Int));
            cells.push(Cell::Float(seconds, Digits::Decimals(1)));
            table.push(cells);
        }
        Ok(table)
    }

    /// The stages the latest run of `experiment` skipped, with their reasons.
    pub fn skipped_stages(&self, experiment: &str) -> Result<Vec<(String, String)>, StoreError> {
        let id = self.experiment_id(experiment)?;
        let action = format!("read the skipped stages of experiment `{experiment}`");
        self.rows_of(
            &action,
            "SELECT stage, reason FROM skipped_stages
             WHERE run_id = (SELECT max(id) FROM runs WHERE experiment_id = ?1) ORDER BY stage",
            [id],
            |row| Ok((row.get(0)?, row.get(1)?)),
        )
    }

    /// Runs one statement that only reads (SELECT, WITH, EXPLAIN, read-only PRAGMAs) and returns its rows; meant for
    /// a store from `open_read_only`, where SQLite itself refuses writes too. Statements that write, several
    /// statements, and parameters are refused before anything runs.
    pub fn sql(&self, text: &str) -> Result<ReportTable, StoreError> {
        let refuse = |reason: &str| StoreError::Query { file: self.file().to_path_buf(), reason: reason.to_string() };
        let text = text.trim();
        if text.trim_end_matches(';').trim().is_empty() {
            return Err(refuse("the query is empty"));
        }
        if attaches(text) {
            return Err(refuse("it attaches or detaches a database; `moldy query sql` reads only this one"));
        }
        let failed = |e| query_failed(self.file(), text, e);
        let mut stmt = self.conn().prepare(text).map_err(failed)?;
        if !stmt.readonly() {
            return Err(refuse("it would write, and `moldy query sql` only reads (use SELECT)"));
        }
        if stmt.parameter_count() > 0 {
            return Err(refuse("it has parameters (`?`), which `moldy query sql` cannot bind"));
        }
        // SQLite prepares only the first statement; refuse text after it rather than silently ignore it.
        let first = stmt.expanded_sql().unwrap_or_default();
        if !is_only_statement(text, &first) {
            return Err(refuse("it holds more than one statement; give one at a time"));
        }
        let headers: Vec<String> = stmt.column_names().into_iter().map(String::from).collect();
        let mut table = ReportTable { title: text.to_string(), headers, rows: vec![] };
        let columns = table.headers.len();
        let mut rows = stmt.query([]).map_err(failed)?;
        while let Some(row) = rows.next().map_err(failed)? {
            let mut cells = Vec::with_capacity(columns);
            for i in 0..columns {
                let value = row.get_ref(i).map_err(StoreError::sql(self.file(), "run query"))?;
                cells.push(match value {
                    ValueRef::Null => Cell::Null,
                    ValueRef::Integer(v) => Cell::Int(v),
                    ValueRef::Real(v) => Cell::Float(v, Digits::Shortest),
                    ValueRef::Text(t) => Cell::text(String::from_utf8_lossy(t)),
                    ValueRef::Blob(b) => Cell::text(format!("<blob, {} bytes>", b.len())),
                });
            }
            table.rows.push(cells);
        }
        Ok(table)
    }

    /// The id of experiment `name`, or `UnknownExperiment` listing those recorded.
    pub(super) fn experiment_id(&self, name: &str) -> Result<i64, StoreError> {
        let action = format!("read experiment `{name}`");
        let id = self
            .conn()
            .query_row("SELECT id FROM experiments WHERE name = ?1", params![name], |row| row.get(0))
            .optional()
            .map_err(StoreError::sql(self.file(), &action))?;
        if let Some(id) = id {
            return Ok(id);
        }
        let known: Vec<String> =
            self.rows_of(&action, "SELECT name FROM experiments ORDER BY name", [], |row| row.get(0))?;
        let known = if known.is_empty() { "none".to_string() } else { known.join(", ") };
        Err(StoreError::UnknownExperiment { file: self.file().to_path_buf(), name: name.to_string(), known })
    }
}

/// Whether `text` holds nothing beyond its first statement `first` (as SQLite kept it) but semicolons, blanks and
/// comments.
fn is_only_statement(text: &str, first: &str) -> bool {
    let Some(start) = text.find(first.trim()) else { return false };
    past_separators(&text[start + first.trim().len()..]).is_empty()
}

/// `text` after its leading white space, semicolons and comments.
fn past_separators(mut rest: &str) -> &str {
    loop {
        rest = rest.trim_start_matches(|c: char| c == ';' || c.is_whitespace());
        if let Some(comment) = rest.strip_prefix("--") {
            rest = comment.split_once('\n').map_or("", |(_, after)| after);
        } else if let Some(comment) = rest.strip_prefix("/*") {
            rest = comment.split_once("*/").map_or("", |(_, after)| after);
        } else {
            return rest;
        }
    }
}

/// Whether the statement `text` begins with attaches or detaches a database: SQLite counts those as reading, but
/// they would open other files than the results database (and create them, on a writable connection).
fn attaches(text: &str) -> bool {
    let word: String = past_separators(text).chars().take_while(|c| c.is_ascii_alphabetic()).collect();
    word.eq_ignore_ascii_case("attach") || word.eq_ignore_ascii_case("detach")
}

/// The error of a query that SQLite refused or failed: its own wording (where it located the error, the column)
/// for a fault of the query's text (SQLite's generic error code: syntax, an unknown table or column, a misused
/// function), a failed statement for anything else (a damaged file, a lock held too long, an I/O error).
fn query_failed(file: &std::path::Path, text: &str, e: rusqlite::Error) -> StoreError {
    let refused = |reason: String| StoreError::Query { file: file.to_path_buf(), reason };
    match e {
        rusqlite::Error::SqlInputError { msg, offset, .. } => {
            let column = text.get(..offset.max(0) as usize).map_or(0, |before| before.chars().count()) + 1;
            refused(format!("{msg} (at character {column} of the query)"))
        }
        rusqlite::Error::SqliteFailure(f, msg) if f.code == rusqlite::ErrorCode::Unknown => {
            refused(msg.unwrap_or_else(|| f.to_string()))
        }
        e => StoreError::Sql { file: file.to_path_buf(), action: "run query".into(), source: Sqlite(e) },
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::super::database::tests::{plain_run, TempDir};
    use super::super::records::{
        ControlTrialRecord, ControllerKind, HparamSource, JobKind, ModelRecord, ModelState, OpenLoopRecord,
        OutcomeState, RunId, TrialState, TuningTrialRecord,
    };
    use super::*;

    fn new_run(store: &mut Store, experiment: &str) -> RunId {
        store.begin_run(&plain_run(experiment, "h")).unwrap()
    }

    fn control(controller: ControllerKind, model_job: Option<String>, total: Option<f64>) -> ControlTrialRecord {
        ControlTrialRecord {
            controller,
            model_job,
            steps: 100,
            dt: 0.02,
            states: vec![],
            iae_per_state: None,
            total_iae: total,
            iae_time_normalized: None,
            solve: None,
            on_time_fraction: None,
            state: if total.is_some() { OutcomeState::Ok } else { OutcomeState::Failed },
            error: None,
            settings: json!({}),
            seconds: None,
        }
    }

    /// Per (level, source): the total IAE of each model's trial, `None` for a failed trial.
    type Arm = (&'static str, HparamSource, &'static [Option<f64>]);
    const ARMS: &[Arm] = &[
        ("loss=mse", HparamSource::Tuned, &[Some(10.0), Some(12.0), Some(17.0), None]),
        ("loss=mse", HparamSource::Uniform, &[Some(20.0), Some(22.5)]),
        ("loss=huber", HparamSource::Tuned, &[Some(5.0)]),
        ("loss=huber", HparamSource::Uniform, &[None]),
    ];
    const PID: &[f64] = &[30.0, 31.0, 35.0, 40.0];
    const ANALYTICAL: &[f64] = &[3.0];

    /// An experiment `e` with the arms above (one model per trial) and both baselines, plus an unrelated
    /// experiment `other` whose trials must not leak into `e`'s report.
    fn fixture(dir: &TempDir) -> Store {
        let mut store = Store::open(dir.db()).unwrap();
        let run = new_run(&mut store, "e");
        let mut job = 0;
        let mut next = |prefix: &str| {
            job += 1;
            format!("{prefix}-{job}")
        };
        for &(level, source, totals) in ARMS {
            for (seed, &total) in totals.iter().enumerate() {
                let (train, ctl) = (next("train"), next("control"));
                store.begin_job(&train, JobKind::Train, run).unwrap();
                store.begin_job(&ctl, JobKind::Control, run).unwrap();
                let model = ModelRecord {
                    level: level.into(),
                    hparam_source: source,
                    hparams: json!({}),
                    seed: seed as i64,
                    dataset_key: None,
                    epochs: 10,
                    best_validation_loss: Some(0.01),
                    best_epoch: Some(9),
                    checkpoint_path: None,
                    checkpoint_sha256: None,
                    state: ModelState::Ok,
                    error: None,
                    seconds: None,
                    training_path: Some(if seed == 0 { "avx2 kernel" } else { "libtorch" }.into()),
                };
                store
                    .transaction(|tx| {
                        tx.put_model(&train, &model)?;
                        tx.finish_job(&train, 1.0)?;
                        tx.put_control_trial(&ctl, &control(ControllerKind::Nempc, Some(train.clone()), total))?;
                        tx.finish_job(&ctl, 1.0)
                    })
                    .unwrap();
            }
        }
        for (controller, totals) in [(ControllerKind::Pid, PID), (ControllerKind::Analytical, ANALYTICAL)] {
            for &total in totals {
                let key = next("baseline");
                store.begin_job(&key, JobKind::Baseline, run).unwrap();
                store
                    .transaction(|tx| {
                        tx.put_control_trial(&key, &control(controller, None, Some(total)))?;
                        tx.finish_job(&key, 1.0)
                    })
                    .unwrap();
            }
        }
        let other = new_run(&mut store, "other");
        store.begin_job("other-pid", JobKind::Baseline, other).unwrap();
        store
            .transaction(|tx| tx.put_control_trial("other-pid", &control(ControllerKind::Pid, None, Some(1000.0))))
            .unwrap();
        store
    }

    fn float(cell: &Cell) -> Option<f64> {
        match cell {
            Cell::Float(v, _) => Some(*v),
            Cell::Null => None,
            other => panic!("not a float: {other:?}"),
        }
    }

    /// Mean and median, computed the plain way.
    fn expected(values: &[f64]) -> (f64, f64) {
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let mut s = values.to_vec();
        s.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let median = if s.len() % 2 == 1 { s[s.len() / 2] } else { 0.5 * (s[s.len() / 2 - 1] + s[s.len() / 2]) };
        (mean, median)
    }

    #[test]
    fn iae_reports_each_arm_and_baseline_sorted_by_mean() {
        let dir = TempDir::new("iae");
        let store = fixture(&dir);
        let table = store.iae("e").unwrap();
        let headers = ["method", "level", "models", "n", "fail", "mean", "mean CI", "median", "median CI"];
        assert_eq!(table.headers, headers);
        let methods: Vec<(String, Option<String>)> = table
            .rows
            .iter()
            .map(|row| {
                let text = |c: &Cell| match c {
                    Cell::Text(s) => Some(s.clone()),
                    _ => None,
                };
                (text(&row[0]).unwrap(), text(&row[1]))
            })
            .collect();
        let named = |m: &str, l: Option<&str>| (m.to_string(), l.map(String::from));
        assert_eq!(
            methods,
            [
                named("analytical", None),
                named("nempc/tuned", Some("loss=huber")),
                named("nempc/tuned", Some("loss=mse")),
                named("nempc/uniform", Some("loss=mse")),
                named("pid", None),
                named("nempc/uniform", Some("loss=huber")),
            ]
        );
        let check = |row: &[Cell], values: &[f64], models: Option<i64>, failed: i64| {
            let (mean, median) = expected(values);
            assert_eq!(row[2], Cell::opt_int(models));
            assert_eq!(row[3], Cell::Int(values.len() as i64));
            assert_eq!(row[4], Cell::Int(failed));
            assert!((float(&row[5]).unwrap() - mean).abs() < 1e-12, "{row:?}");
            assert!((float(&row[7]).unwrap() - median).abs() < 1e-12, "{row:?}");
            let best = values.iter().copied().fold(f64::INFINITY, f64::min);
            // The intervals lie within the values (one trial per model: resampled values), or say why there are none.
            let worst = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            for ci in [&row[6], &row[8]] {
                let Cell::Text(text) = ci else { panic!("{ci:?}") };
                match text.split_once('–') {
                    Some((lo, hi)) => {
                        let (lo, hi): (f64, f64) = (lo.parse().unwrap(), hi.parse().unwrap());
                        assert!(best <= lo && lo <= hi && hi <= worst, "{text} for {values:?}");
                    }
                    None => assert_eq!(text, "n < 2"),
                }
            }
        };
        check(&table.rows[0], ANALYTICAL, None, 0);
        check(&table.rows[1], &[5.0], Some(1), 0);
        check(&table.rows[2], &[10.0, 12.0, 17.0], Some(3), 1);
        check(&table.rows[3], &[20.0, 22.5], Some(2), 0);
        check(&table.rows[4], PID, None, 0);
        // Only failures: counted, no statistics, sorted last.
        let none = || Cell::text("n < 2");
        assert_eq!(table.rows[5][3..], [Cell::Int(0), Cell::Int(1), Cell::Null, none(), Cell::Null, none()]);

        for line in table.to_text(80).lines() {
            assert!(line.chars().count() <= 80, "{line}");
        }
        let err = store.iae("nope").unwrap_err();
        assert_eq!(
            err.to_string(),
            format!(
                "query experiment `nope` in database {}: no such experiment (recorded: e, other)",
                dir.db().display()
            )
        );
    }

    #[test]
    fn compare_ranks_configurations_and_tests_each_against_the_best() {
        let dir = TempDir::new("compare");
        let store = fixture(&dir);
        let t = store.compare("e", None, 0.05, false, false).unwrap();
        let column = |name: &str| t.headers.iter().position(|h| h == name).unwrap();
        let names: Vec<Cell> = t.rows.iter().map(|r| r[0].clone()).collect();
        let expected = ["analytical", "huber/tuned", "mse/tuned", "mse/uniform", "pid", "huber/uniform"];
        assert_eq!(names, expected.map(Cell::text));
        // The reference is the best configuration of at least two models (mse/tuned: 10, 12, 17), not the analytical
        // baseline's single trial.
        assert_eq!(t.rows[2][column("δ")], Cell::text("ref"));
        // PID's four trials against mse/tuned's three, all higher: U = 12 of 12; exactly, 1 of the C(7, 3) = 35
        // orders, so p = 2 / 35.
        let pid = &t.rows[4];
        assert_eq!(pid[column("test")], Cell::text("U"));
        assert!((float(&pid[column("p")]).unwrap() - 2.0 / 35.0).abs() < 1e-12);
        assert_eq!(float(&pid[column("δ")]), Some(1.0));
        // Holm over the four testable pairs: no p-value goes down.
        for row in [&t.rows[0], &t.rows[1], &t.rows[3], &t.rows[4]] {
            assert!(float(&row[column("p Holm")]).unwrap() >= float(&row[column("p")]).unwrap());
        }
        // A configuration without a successful trial says why it has no test.
        let last = &t.rows[5];
        assert_eq!(last[column("p")], Cell::text("needs at least 1 values, got 0"));
        assert_eq!(last[column("median CI")], Cell::text("n < 2"));
        // Against a named reference, and every pair.
        let vs_pid = store.compare("e", Some("pid"), 0.05, false, false).unwrap();
        assert_eq!(vs_pid.rows.iter().filter(|r| r[column("δ")] == Cell::text("ref")).count(), 1);
        assert_eq!(vs_pid.rows[4][column("δ")], Cell::text("ref"));
        assert_eq!(store.compare("e", Some("mse/tuned"), 0.05, false, false).unwrap().rows.len(), 6);
        let pairs = store.compare("e", None, 0.05, false, true).unwrap();
        assert_eq!(pairs.rows.len(), 15);
        let err = store.compare("e", Some("cosine/tuned"), 0.05, false, false).unwrap_err().to_string();
        assert!(err.contains("no configuration `cosine/tuned`") && err.contains("loss=mse/uniform, pid"), "{err}");
    }

    /// The fixture, then a controller study's second run: MPPI and CEM on the models of `loss=mse`, each trial
    /// `MPPI_OFFSET` or `CEM_OFFSET` above the model's NEMPC trial (CEM's failed where NEMPC's did), and the analytical
    /// MPPI and CEM baselines.
    fn planners_fixture(dir: &TempDir) -> Store {
        let mut store = fixture(dir);
        let run = new_run(&mut store, "e");
        let mse: Vec<(String, HparamSource, Option<f64>)> = store
            .rows_of(
                "read the fixture's models",
                "SELECT m.job_key, m.hparam_source, c.total_iae FROM models m
                 JOIN control_trials c ON c.model_id = m.id WHERE m.level = 'loss=mse' ORDER BY m.id",
                [],
                |row| Ok((row.get(0)?, row.get(1)?, row.get(2)?)),
            )
            .unwrap();
        assert_eq!(mse.len(), 6);
        for (train, source, nempc) in mse {
            for (controller, offset) in [(ControllerKind::Mppi, MPPI_OFFSET), (ControllerKind::Cem, CEM_OFFSET)] {
                let key = format!("{controller}-{train}-{source}");
                store.begin_job(&key, JobKind::Control, run).unwrap();
                let total = nempc.map(|v| v + offset);
                store
                    .transaction(|tx| {
                        tx.put_control_trial(&key, &control(controller, Some(train.clone()), total))?;
                        tx.finish_job(&key, 1.0)
                    })
                    .unwrap();
            }
        }
        for (controller, total) in [(ControllerKind::AnalyticalMppi, 4.0), (ControllerKind::AnalyticalCem, 6.0)] {
            let key = format!("baseline-{controller}");
            store.begin_job(&key, JobKind::Baseline, run).unwrap();
            store
                .transaction(|tx| {
                    tx.put_control_trial(&key, &control(controller, None, Some(total)))?;
                    tx.finish_job(&key, 1.0)
                })
                .unwrap();
        }
        store
    }
    const MPPI_OFFSET: f64 = 100.0;
    const CEM_OFFSET: f64 = 200.0;

    #[test]
    fn a_controller_study_reports_each_planner_on_the_same_models_apart() {
        let dir = TempDir::new("iae-planners");
        let store = planners_fixture(&dir);
        let table = store.iae("e").unwrap();
        let text = |c: &Cell| match c {
            Cell::Text(s) => s.clone(),
            Cell::Null => String::new(),
            other => panic!("not text: {other:?}"),
        };
        let lines: Vec<(String, String, Cell, Cell, Cell)> =
            table.rows.iter().map(|r| (text(&r[0]), text(&r[1]), r[2].clone(), r[3].clone(), r[4].clone())).collect();
        let line = |method: &str, level: &str, models: Option<i64>, n: i64, failed: i64| {
            (method.to_string(), level.to_string(), Cell::opt_int(models), Cell::Int(n), Cell::Int(failed))
        };
        // NEMPC's lines as before, the new planners' beside them (models counted), the new baselines by their
        // words; the old run's NEMPC trials stay current since the new run controlled only with MPPI and CEM.
        assert_eq!(
            lines,
            [
                line("analytical", "", None, 1, 0),
                line("analytical_mppi", "", None, 1, 0),
                line("nempc/tuned", "loss=huber", Some(1), 1, 0),
                line("analytical_cem", "", None, 1, 0),
                line("nempc/tuned", "loss=mse", Some(3), 3, 1),
                line("nempc/uniform", "loss=mse", Some(2), 2, 0),
                line("pid", "", None, 4, 0),
                line("mppi/tuned", "loss=mse", Some(3), 3, 1),
                line("mppi/uniform", "loss=mse", Some(2), 2, 0),
                line("cem/tuned", "loss=mse", Some(3), 3, 1),
                line("cem/uniform", "loss=mse", Some(2), 2, 0),
                line("nempc/uniform", "loss=huber", Some(0), 0, 1),
            ]
        );
        let mean = |i: usize| float(&table.rows[i][5]).unwrap();
        assert!((mean(7) - (13.0 + MPPI_OFFSET)).abs() < 1e-12, "mean of 10, 12, 17 plus the offset");
        assert!((mean(10) - (21.25 + CEM_OFFSET)).abs() < 1e-12);

        // Groups of different planners on the same level are never merged, and each name is unique.
        let groups = store.control_groups("e").unwrap();
        let names: Vec<String> = groups.iter().map(super::super::compare::ControlGroup::name).collect();
        let mut unique = names.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), names.len(), "{names:?}");
        assert_eq!(groups.len(), 12);
        for wanted in ["loss=mse/tuned", "mppi/loss=mse/tuned", "cem/loss=mse/uniform", "analytical_cem"] {
            assert!(names.iter().any(|n| n == wanted), "no group `{wanted}` in {names:?}");
        }
        let compare = store.compare("e", None, 0.05, false, false).unwrap();
        let shown: Vec<String> = compare.rows.iter().map(|r| text(&r[0])).collect();
        assert!(shown.iter().any(|n| n == "mppi/mse/tuned") && shown.iter().any(|n| n == "mse/tuned"), "{shown:?}");
        let n_of = |asked: &str| {
            let t = store.compare("e", Some(asked), 0.05, false, false).unwrap();
            let reference = t.rows.iter().find(|r| r[5] == Cell::text("ref")).unwrap();
            (text(&reference[0]), reference[1].clone())
        };
        assert_eq!(n_of("mppi/mse/tuned"), ("mppi/mse/tuned".to_string(), Cell::Int(3)));
        assert_eq!(n_of("cem/loss=mse/uniform"), ("cem/mse/uniform".to_string(), Cell::Int(2)));
        assert_eq!(n_of("mse/tuned"), ("mse/tuned".to_string(), Cell::Int(3)));
        assert_eq!(n_of("analytical_mppi").0, "analytical_mppi");
        let err = store.compare("e", Some("mppi/huber/tuned"), 0.05, false, false).unwrap_err().to_string();
        assert!(err.contains("mppi/loss=mse/tuned"), "{err}");
    }

    #[test]
    fn status_runs_and_models_count_what_was_recorded() {
        let dir = TempDir::new("reports");
        let mut store = fixture(&dir);
        let run = new_run(&mut store, "e");
        store.plan_jobs(run, &[("later", JobKind::Figures)]).unwrap();
        store.begin_job("broken", JobKind::Train, run).unwrap();
        store.fail_job("broken", "nan loss").unwrap();

        let status = store.status("e").unwrap();
        let kinds: Vec<&Cell> = status.rows.iter().map(|row| &row[0]).collect();
        assert_eq!(
            kinds,
            [
                &Cell::text("train"),
                &Cell::text("control"),
                &Cell::text("baseline"),
                &Cell::text("figures"),
                &Cell::text("total")
            ]
        );
        // train: 8 done + 1 failed; columns: jobs, done, running, pending, failed, interrupted.
        assert_eq!(status.rows[0][1..7], [9, 8, 0, 0, 1, 0].map(Cell::Int));
        assert_eq!(status.rows[3][1..7], [1, 0, 0, 1, 0, 0].map(Cell::Int));
        assert_eq!(status.rows[4][1..7], [23, 21, 0, 1, 1, 0].map(Cell::Int));
        assert_eq!(float(&status.rows[0][7]), Some(8.0));

        let runs = store.runs(Some("e")).unwrap();
        assert_eq!(runs.rows.len(), 2);
        assert_eq!(runs.rows[0][5], Cell::Int(21), "done jobs of the first run");
        assert_eq!(runs.rows[1][6], Cell::Int(1), "failed jobs of the second run");
        assert_eq!(store.runs(None).unwrap().rows.len(), 3);
        assert!(matches!(store.runs(Some("nope")), Err(StoreError::UnknownExperiment { .. })));

        let models = store.models("e").unwrap();
        assert_eq!(models.rows.len(), 8);
        // Sorted by level, source, seed: the first is huber/tuned, whose one trial scored 5.
        assert_eq!(models.rows[0][1], Cell::text("loss=huber"));
        assert_eq!(float(&models.rows[0][9]), Some(5.0));
        assert_eq!(models.rows[1][9], Cell::Null, "the failed trial has no IAE");
        assert_eq!(models.rows[0][8], Cell::Null, "no open-loop validation yet");
        // Which path trained each model: the fixture's seed 0 on the kernel, its other seeds on libtorch.
        assert_eq!(models.headers[10], "trained on");
        assert_eq!(models.rows[0][10], Cell::text("avx2 kernel"));
        let libtorch = models.rows.iter().filter(|r| r[10] == Cell::text("libtorch")).count();
        assert_eq!(libtorch, 4, "seeds 1, 2 and 3 of mse/tuned and seed 1 of mse/uniform");
        // The latest open-loop validation of a model is its open-loop column.
        let model_job =
            store.sql("SELECT job_key FROM models ORDER BY level, hparam_source, seed, id LIMIT 1").unwrap();
        let Cell::Text(model_job) = model_job.rows[0][0].clone() else { panic!("no model") };
        store.begin_job("validate-x", JobKind::Validate, run).unwrap();
        store
            .transaction(|tx| {
                for (steps, total) in [(500, 7.5), (300, 2.5)] {
                    let iae_per_state = vec![total / 2.0, total / 2.0];
                    let record = OpenLoopRecord {
                        model_job: model_job.clone(),
                        horizon_steps: steps,
                        iae_per_state,
                        total_iae: total,
                    };
                    tx.put_open_loop("validate-x", &record)?;
                }
                tx.finish_job("validate-x", 1.0)
            })
            .unwrap();
        assert_eq!(float(&store.models("e").unwrap().rows[0][8]), Some(2.5));
    }

    #[test]
    fn tuning_shows_the_best_three_per_level_and_the_chosen_trial() {
        let dir = TempDir::new("tuning");
        let mut store = Store::open(dir.db()).unwrap();
        let run = new_run(&mut store, "e");
        store.begin_job("tune", JobKind::Tune, run).unwrap();
        let trial = |level: &str, number: i64, state: TrialState, objective: Option<f64>| TuningTrialRecord {
            level: level.into(),
            number,
            params: json!({"n": number}),
            state,
            epochs: 5,
            pruned_at: (state == TrialState::Pruned).then_some(2),
            objective,
            error: None,
            seconds: None,
            training_path: None,
        };
        store
            .transaction(|tx| {
                let objectives = [0.5, 0.1, 0.4, 0.3, 0.2, 0.9];
                let mut ids = vec![];
                for (n, &o) in objectives.iter().enumerate() {
                    ids.push(tx.put_tuning_trial("tune", &trial("a", n as i64, TrialState::Complete, Some(o)))?);
                }
                tx.put_tuning_trial("tune", &trial("a", 6, TrialState::Pruned, Some(0.01)))?;
                tx.put_tuning_trial("tune", &trial("b", 0, TrialState::Failed, None))?;
                // Trial 5 (the worst) was chosen as the uniform set for both levels.
                tx.choose_trial("tune", "a", HparamSource::Tuned, ids[1])?;
                tx.choose_trial("tune", "a", HparamSource::Uniform, ids[5])?;
                tx.choose_trial("tune", "b", HparamSource::Uniform, ids[5])
            })
            .unwrap();
        let table = store.tuning("e").unwrap();
        let summary: Vec<(Cell, Cell, Cell, Cell)> =
            table.rows.iter().map(|r| (r[0].clone(), r[1].clone(), r[3].clone(), r[6].clone())).collect();
        let row = |level: &str, trials: i64, number: Option<i64>, chosen: Option<&str>| {
            (Cell::text(level), Cell::Int(trials), Cell::opt_int(number), Cell::opt_text(chosen))
        };
        assert_eq!(
            summary,
            [
                row("a", 7, Some(1), Some("tuned")),
                row("a", 7, Some(4), None),
                row("a", 7, Some(3), None),
                row("a", 7, Some(5), Some("uniform")),
                row("b", 1, None, None),
            ]
        );
        assert_eq!(table.rows[3][2], Cell::Int(6), "rank of the chosen worst trial");
        assert_eq!(table.rows[0][7], Cell::text(r#"{"n":1}"#));
    }

    #[test]
    fn a_reader_reads_beside_an_open_write_transaction_and_cannot_write() {
        let dir = TempDir::new("reader");
        let mut writer = fixture(&dir);
        let run = new_run(&mut writer, "e");
        writer
            .transaction(|tx| {
                tx.begin_job("uncommitted", JobKind::Train, run)?;
                let reader = Store::open_read_only(dir.db())?;
                assert!(reader.is_read_only());
                // The reader is not blocked, sees the last commit, and not the open transaction's work.
                assert_eq!(reader.job_state("uncommitted")?, None);
                assert_eq!(reader.iae("e")?.rows.len(), 6);
                let err = reader.sql("INSERT INTO experiments (name) VALUES ('x')").unwrap_err();
                assert!(err.to_string().contains("it would write"), "{err}");
                // Even past `sql`'s own check, SQLite refuses to write through this connection.
                let raw = reader.conn().execute("INSERT INTO experiments (name) VALUES ('x')", []).unwrap_err();
                assert!(raw.to_string().contains("readonly"), "{raw}");
                Ok::<_, StoreError>(())
            })
            .unwrap();
        let reader = Store::open_read_only(dir.db()).unwrap();
        assert_eq!(reader.job_state("uncommitted").unwrap(), Some(super::super::records::JobState::Running));
    }

    #[test]
    fn sql_runs_one_reading_statement_and_types_its_cells() {
        let dir = TempDir::new("sql");
        let store = fixture(&dir);
        drop(store);
        let store = Store::open_read_only(dir.db()).unwrap();
        let table = store
            .sql("  SELECT 1 AS one, 2.5 AS half, 'x' AS text, NULL AS empty, x'0102' AS blob; -- done\n")
            .unwrap();
        assert_eq!(table.headers, ["one", "half", "text", "empty", "blob"]);
        assert_eq!(
            table.rows,
            [vec![
                Cell::Int(1),
                Cell::Float(2.5, Digits::Shortest),
                Cell::text("x"),
                Cell::Null,
                Cell::text("<blob, 2 bytes>")
            ]]
        );
        let n = store.sql("WITH t AS (SELECT * FROM control_trials) SELECT count(*) FROM t /* all */;").unwrap();
        assert_eq!(n.rows, [vec![Cell::Int(14)]]);

        let refused = |text: &str| match store.sql(text) {
            Err(StoreError::Query { reason, .. }) => reason,
            other => panic!("`{text}` was not refused: {other:?}"),
        };
        assert!(refused("DELETE FROM jobs").contains("would write"));
        assert!(refused("SELECT 1; DELETE FROM jobs").contains("more than one statement"));
        assert!(refused("SELECT * FROM jobs WHERE key = ?").contains("parameters"));
        assert!(refused(" ; ").contains("empty"));
        // Faults of the query's text are the user's input, located where SQLite locates them.
        let syntax = refused("SELECT 1 FORM jobs");
        assert!(syntax.contains("syntax error") && syntax.contains("at character 15"), "{syntax}");
        assert!(refused("SELECT * FROM no_such_table").contains("no such table: no_such_table"));
        assert!(refused("SELECT no_such_column FROM jobs").contains("no such column: no_such_column"));
        for attach in ["ATTACH 'other.sqlite' AS o", "/* c */ -- d\n attach database ':memory:' as m", "DETACH main"] {
            assert!(refused(attach).contains("attaches or detaches"), "{attach}");
        }
        assert!(store.sql("SELECT 'attach' AS word").is_ok(), "the word alone is no attach");
        let jobs: i64 = store.conn().query_row("SELECT count(*) FROM jobs", [], |row| row.get(0)).unwrap();
        assert_eq!(jobs, 22, "nothing was written");
    }
}
