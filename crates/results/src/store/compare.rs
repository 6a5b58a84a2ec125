//! The statistics of `moldy query iae` and `moldy query compare`: the configurations of an experiment (each planner
//! on learned models, NEMPC, MPPI or CEM, per level and hyperparameter source, and each baseline) with their models' trials, bootstrap intervals over models,
//! and rank tests between configurations with Holm's correction, Cliff's delta and the groups they cannot tell apart.

use std::collections::BTreeMap;

use super::database::Store;
use super::error::StoreError;
use super::records::{ControllerKind, HparamSource, OutcomeState};
use super::table::{Cell, Digits, ReportTable};
use crate::stats::{self, Replicate, Statistic};

const IAE: Digits = Digits::Significant(4);

/// One configuration of an experiment's control trials (a planner on learned models per level and source, or a
/// baseline).
#[derive(Debug, Clone, PartialEq)]
pub struct ControlGroup {
    pub controller: ControllerKind,
    pub level: Option<String>,
    pub source: Option<HparamSource>,
    /// Trials of `moldy live` on the robot, not the simulator.
    pub live: bool,
    /// Per model (a planner on learned models) or per trial (a baseline): the total IAE of its successful trials.
    pub replicates: Vec<Replicate>,
    pub trials: usize,
    pub failed: usize,
}

impl ControlGroup {
    /// `loss=mse/tuned` for NEMPC (the name scripts know), `mppi/loss=mse/tuned` for another planner on learned
    /// models, or the baseline's name; `live ` in front for trials on the robot. Unique per group, as the groups
    /// are (controller, level, source, live).
    pub fn name(&self) -> String {
        self.name_with(self.level.as_deref())
    }

    /// The name without the study factor (`mse/tuned`, `mppi/mse/tuned`), as the comparison table shows it; its
    /// title names the factor.
    fn short_name(&self) -> String {
        let level = self.level.as_deref().map(|l| l.split_once('=').map_or(l, |(_, value)| value));
        self.name_with(level)
    }

    /// Whether `asked` names this configuration: its name, or its name without the factor (`mse/tuned`).
    fn is_named(&self, asked: &str) -> bool {
        self.name() == asked || self.short_name() == asked
    }

    /// The name, with `level` standing for the group's level.
    fn name_with(&self, level: Option<&str>) -> String {
        let name = match (level, self.source) {
            (Some(level), Some(source)) if self.controller == ControllerKind::Nempc => format!("{level}/{source}"),
            (Some(level), Some(source)) => format!("{}/{level}/{source}", self.controller),
            _ => self.controller.to_string(),
        };
        if self.live {
            format!("live {name}")
        } else {
            name
        }
    }
}

/// Each replicate's trials.
fn trials(replicates: &[Replicate]) -> Vec<Vec<f64>> {
    replicates.iter().map(|r| r.trials.clone()).collect()
}

/// The seed index of a model job `<train job>/seed-NN`.
fn seed_index(job: &str) -> Option<usize> {
    job.rsplit_once("/seed-").and_then(|(_, n)| n.parse().ok())
}

/// A `lo–hi` interval cell, or why there is none.
fn interval(ci: Result<(f64, f64), stats::StatsError>) -> Cell {
    match ci {
        Ok((lo, hi)) => Cell::text(format!(
            "{}–{}",
            crate::util::numbers::significant(lo, 3),
            crate::util::numbers::significant(hi, 3)
        )),
        // Short, for the table's width; the titles say what it means.
        Err(stats::StatsError::TooFew { needed, .. }) => Cell::text(format!("n < {needed}")),
        Err(e) => Cell::text(e.to_string()),
    }
}

impl Store {
    /// The configurations of `experiment`'s current control trials, sorted by controller, level and source.
    pub fn control_groups(&self, experiment: &str) -> Result<Vec<ControlGroup>, StoreError> {
        let id = self.experiment_id(experiment)?;
        let action = format!("read the control trials of experiment `{experiment}`");
        let mut stmt = self
            .conn()
            .prepare(
                "SELECT c.controller, m.level, m.hparam_source, j.kind = 'live', m.job_key, c.state, c.total_iae
                 FROM current_control_trials c LEFT JOIN models m ON m.id = c.model_id
                 JOIN jobs j ON j.key = c.job_key
                 WHERE c.experiment_id = ?1 ORDER BY c.job_key",
            )
            .map_err(StoreError::sql(self.file(), &action))?;
        type Key = (ControllerKind, Option<String>, Option<HparamSource>, bool);
        // Per configuration: each unit's successful IAEs, the trials, the failed trials.
        type Units = (BTreeMap<String, Vec<f64>>, usize, usize);
        let mut groups: BTreeMap<Key, Units> = BTreeMap::new();
        let rows = stmt
            .query_map([id], |row| {
                let key: Key = (row.get(0)?, row.get(1)?, row.get(2)?, row.get(3)?);
                let trial: (Option<String>, OutcomeState, Option<f64>) = (row.get(4)?, row.get(5)?, row.get(6)?);
                Ok((key, trial))
            })
            .map_err(StoreError::sql(self.file(), &action))?;
        for row in rows {
            let (key, (model, state, total)) = row.map_err(StoreError::sql(self.file(), &action))?;
            let live = key.3;
            let group = groups.entry(key).or_default();
            group.1 += 1;
            match (state, total) {
                (OutcomeState::Ok, Some(total)) => {
                    // A baseline's trials are its replicates, and so are live trials (each its own run on the robot);
                    // a model's simulated trials are pooled under the model.
                    let unit = match model {
                        Some(model) if !live => model,
                        _ => format!("trial {}", group.1),
                    };
                    group.0.entry(unit).or_default().push(total);
                }
                _ => group.2 += 1,
            }
        }
        Ok(groups
            .into_iter()
            .map(|((controller, level, source, live), (units, trials, failed))| ControlGroup {
                controller,
                level,
                source,
                live,
                replicates: units
                    .into_iter()
                    .map(|(unit, trials)| Replicate { seed: seed_index(&unit), trials })
                    .collect(),
                trials,
                failed,
            })
            .collect())
    }

    /// The pairwise comparison of `experiment`'s configurations by their models' mean IAE. Each configuration is
    /// tested against `reference` (a configuration's name; default: the best of at least two models, lowest median) by
    /// Mann–Whitney U, or by the Wilcoxon signed-rank test on shared seeds when `paired` and the seeds match;
    /// `all_pairs` tests every pair instead. Holm's correction over the tests shown; `group`: configurations sharing a letter are not
    /// told apart at `alpha` by the tests of all pairs.
    pub fn compare(
        &self,
        experiment: &str,
        reference: Option<&str>,
        alpha: f64,
        paired: bool,
        all_pairs: bool,
    ) -> Result<ReportTable, StoreError> {
        let configs = self.control_groups(experiment)?;
        if configs.is_empty() {
            return Err(StoreError::Query {
                file: self.file().to_path_buf(),
                reason: format!("experiment `{experiment}` has no control trials to compare"),
            });
        }
        let groups: Vec<Vec<Replicate>> = configs.iter().map(|c| c.replicates.clone()).collect();
        let (order, letters) = stats::ranking(&groups, alpha, paired);
        let letter_of = |k: usize| letters[order.iter().position(|&o| o == k).expect("ranked")].clone();
        let asked = match reference {
            Some(asked) => Some(configs.iter().position(|c| c.is_named(asked)).ok_or_else(|| StoreError::Query {
                file: self.file().to_path_buf(),
                reason: format!(
                    "no configuration `{asked}` in experiment `{experiment}` (configurations: {})",
                    configs.iter().map(ControlGroup::name).collect::<Vec<_>>().join(", ")
                ),
            })?),
            None => None,
        };
        let test_name = |p: &stats::Pair| if p.paired { "W" } else { "U" };
        let p_cell = |p: &stats::Pair| match &p.test {
            Ok(t) => Cell::Float(t.p, Digits::Significant(3)),
            Err(e) => Cell::text(e.to_string()),
        };
        let median = |k: usize| {
            let v = stats::model_means(&groups[k]);
            (!v.is_empty()).then(|| stats::median(&v))
        };
        if all_pairs {
            let pairs: Vec<(usize, usize)> =
                (0..order.len()).flat_map(|i| (i + 1..order.len()).map(move |j| (i, j))).collect();
            let pairs: Vec<(usize, usize)> = pairs.into_iter().map(|(i, j)| (order[i], order[j])).collect();
            let compared = stats::compare(&groups, &pairs, paired);
            let mut table = ReportTable::new(
                format!(
                    "Every pair of configurations of `{experiment}`, by models' mean total IAE (δ: Cliff's delta of a \
                     over b, negative = a lower; test U: Mann–Whitney, W: Wilcoxon signed-rank on shared seeds; Holm \
                     over all pairs; α = {alpha})"
                ),
                &["a", "b", "median a", "median b", "δ", "test", "p", "p Holm", "diff"],
            );
            for p in &compared {
                table.push(vec![
                    Cell::text(configs[p.a].short_name()),
                    Cell::text(configs[p.b].short_name()),
                    Cell::float(median(p.a), IAE),
                    Cell::float(median(p.b), IAE),
                    Cell::float(p.delta.as_ref().ok().copied(), Digits::Decimals(2)),
                    Cell::text(test_name(p)),
                    p_cell(p),
                    Cell::float(p.p_holm, Digits::Significant(3)),
                    Cell::text(if p.differs(alpha) { "yes" } else { "no" }),
                ]);
            }
            return Ok(table);
        }
        let (reference_index, compared) = stats::against(&groups, asked, paired);
        let mut table = ReportTable::new(
            format!(
                "Configurations of `{experiment}` by models' mean total IAE, best first, each against `{}` (n: models; \
                 CI: 95% bootstrap over models; δ: Cliff's delta against it, positive = worse; test U: Mann–Whitney, \
                 W: Wilcoxon signed-rank on shared seeds; Holm over the {} tests at α = {alpha}; group: a shared letter \
                 = not told apart by the tests of all pairs)",
                configs[reference_index].name(),
                compared.len()
            ),
            &["configuration", "n", "median", "median CI", "group", "δ", "test", "p", "p Holm", "diff"],
        );
        let mut rng = stats::bootstrap_rng();
        for &k in &order {
            let c = &configs[k];
            // The interval of the median column's statistic: the median of the models' means, over resampled models.
            let means: Vec<Vec<f64>> = stats::model_means(&c.replicates).into_iter().map(|m| vec![m]).collect();
            let ci = stats::bootstrap(&means, Statistic::Median, 0.95, stats::RESAMPLES, &mut rng);
            let mut cells = vec![
                Cell::text(c.short_name()),
                Cell::Int(stats::model_means(&c.replicates).len() as i64),
                Cell::float(median(k), IAE),
                interval(ci),
                Cell::text(letter_of(k)),
            ];
            match compared.iter().find(|p| p.a == k) {
                Some(p) => cells.extend([
                    Cell::float(p.delta.as_ref().ok().copied(), Digits::Decimals(2)),
                    Cell::text(test_name(p)),
                    p_cell(p),
                    Cell::float(p.p_holm, Digits::Significant(3)),
                    Cell::text(if p.differs(alpha) { "yes" } else { "no" }),
                ]),
                None => cells.extend([Cell::text("ref"), Cell::Null, Cell::Null, Cell::Null, Cell::Null]),
            }
            table.push(cells);
        }
        Ok(table)
    }
}

/// The bootstrap intervals of the mean and the median of a configuration (over models, then their trials), as
/// cells of `moldy query iae`.
pub(super) fn intervals(replicates: &[Replicate], rng: &mut crate::util::rng::Rng) -> [Cell; 2] {
    let replicates = trials(replicates);
    let replicates = replicates.as_slice();
    [Statistic::Mean, Statistic::Median].map(|s| interval(stats::bootstrap(replicates, s, 0.95, stats::RESAMPLES, rng)))
}
