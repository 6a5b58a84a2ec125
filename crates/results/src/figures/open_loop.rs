//! Figure `open_loop` (paper Fig. 8): the open-loop validation, truth against the model's own rollout for each
//! state. One model per loss metric is shown: the one with the lowest open-loop total IAE at the longest horizon.
//!
//! Reads `open_loop_truth` and `open_loop_prediction` (or `open_loop_prediction:<model job>`) from the validate job
//! that recorded the model's open-loop result, or else from the model's train job.

use std::collections::BTreeMap;

use plotters::backend::DrawingBackend;
use plotters::chart::ChartBuilder;
use plotters::coord::Shift;
use plotters::drawing::DrawingArea;
use plotters::style::{Color, RGBColor};

use super::canvas::{
    caption_font, draw_axes, draw_legend, draw_line, draw_message, frame, grid, legend_column, padded, with_chart,
    Dash, DrawResult, Figure, Layout, LegendEntry, Mark, PixelRect, YScale,
};
use super::error::FigureError;
use super::results::{series, signal_columns, trajectory, Model, Results};
use super::signals::{display, unit_of};
use super::style::{compare_levels, fmt_number, level_colour, LINE_PX, REFERENCE, WIDTH};

pub(crate) const NAME: &str = super::kind::FigureKind::OpenLoop.name();

const ROW_HEIGHT: u32 = 290;
const COLUMNS: usize = 2;

#[derive(Debug, Clone, PartialEq)]
struct Prediction {
    label: String,
    colour: RGBColor,
    /// (t, value) per state column of the truth; `None` where the rollout lacks it.
    states: Vec<Option<Vec<(f64, f64)>>>,
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct OpenLoopFigure {
    experiment: String,
    /// The truth is a held-out recording (a robot's session), not the simulator.
    recorded: bool,
    columns: Vec<String>,
    truth: Vec<Vec<(f64, f64)>>,
    predictions: Vec<Prediction>,
}

/// The open-loop time step is not recorded apart from the `t` column; rows without one are numbered.
const ROW_STEP: f64 = 1.0;

pub(crate) fn load(results: &Results<'_>, notes: &mut Vec<String>) -> Result<Option<OpenLoopFigure>, FigureError> {
    let models: BTreeMap<&str, &Model> = results.models()?.iter().map(|m| (m.job.as_str(), m)).collect();
    let mut validations: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (validate, model) in results.open_loop_jobs()? {
        validations.entry(model).or_default().push(validate);
    }
    if validations.is_empty() {
        notes.push("no open-loop validation result is recorded; nothing to draw".to_string());
        return Ok(None);
    }
    // The best model of each level: lowest total IAE at its longest horizon.
    let mut best: BTreeMap<String, (f64, i64, &Model)> = BTreeMap::new();
    for model_job in validations.keys() {
        let Some(model) = models.get(model_job.as_str()) else { continue };
        let Some(longest) = results.open_loop(model_job)?.into_iter().max_by_key(|r| r.horizon_steps) else {
            continue;
        };
        if !longest.total_iae.is_finite() {
            continue;
        }
        let entry = best.entry(model.record.level.clone()).or_insert((f64::INFINITY, 0, model));
        if longest.total_iae < entry.0 {
            *entry = (longest.total_iae, longest.horizon_steps, model);
        }
    }
    let mut levels: Vec<(String, (f64, i64, &Model))> = best.into_iter().collect();
    levels.sort_by(|a, b| compare_levels(&a.0, &b.0));

    let mut truth = None;
    let mut predictions = vec![];
    for (level, (iae, horizon, model)) in levels {
        let mut owners = validations.get(&model.job).cloned().unwrap_or_default();
        owners.push(model.job.clone());
        let mut found = None;
        'search: for owner in &owners {
            for name in [trajectory::open_loop_prediction_of(&model.job), trajectory::OPEN_LOOP_PREDICTION.to_string()]
            {
                if let Some(prediction) = results.trajectory(owner, &name)? {
                    found = Some((owner.clone(), prediction));
                    break 'search;
                }
            }
        }
        let Some((owner, prediction)) = found else {
            notes.push(format!(
                "the {level} model of job `{}` has no `{}` trajectory; left out",
                model.job,
                trajectory::OPEN_LOOP_PREDICTION
            ));
            continue;
        };
        if truth.is_none() {
            match results.trajectory(&owner, trajectory::OPEN_LOOP_TRUTH)? {
                Some(t) => truth = Some(t),
                None => notes.push(format!("job `{owner}` has a prediction but no `{}`", trajectory::OPEN_LOOP_TRUTH)),
            }
        }
        let label = format!("{}: IAE {} over {horizon} steps", results.member_label(model)?, fmt_number(iae));
        predictions.push((label, level_colour(&level), prediction));
    }
    let Some(truth) = truth else {
        notes.push(format!(
            "no `{}` and `{}` trajectories are recorded with the open-loop results; nothing to draw",
            trajectory::OPEN_LOOP_TRUTH,
            trajectory::OPEN_LOOP_PREDICTION
        ));
        return Ok(None);
    };
    let columns = signal_columns(&truth);
    let truth_series = columns.iter().map(|c| series(&truth, c, ROW_STEP).unwrap_or_default()).collect();
    let predictions = predictions
        .into_iter()
        .map(|(label, colour, p)| Prediction {
            label,
            colour,
            states: columns.iter().map(|c| series(&p, c, ROW_STEP)).collect(),
        })
        .collect();
    Ok(Some(OpenLoopFigure {
        experiment: results.experiment.clone(),
        recorded: results.recorded()?,
        columns,
        truth: truth_series,
        predictions,
    }))
}

impl OpenLoopFigure {
    fn legend(&self) -> Vec<LegendEntry> {
        let truth = if self.recorded { "recorded (held out)" } else { "truth" };
        let mut entries = vec![LegendEntry::new(truth, Mark::Line { colour: REFERENCE, width: 2, dash: Dash::Solid })];
        entries.push(LegendEntry::new("Model rollouts (best per metric)", Mark::Heading));
        for p in &self.predictions {
            entries.push(LegendEntry::new(
                p.label.clone(),
                Mark::Line { colour: p.colour, width: LINE_PX, dash: Dash::Dashed },
            ));
        }
        entries
    }
}

impl Figure for OpenLoopFigure {
    fn name(&self) -> &'static str {
        NAME
    }

    fn size(&self) -> (u32, u32) {
        let (rows, _) = grid(self.columns.len(), COLUMNS);
        (WIDTH, 120 + ROW_HEIGHT * rows as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<Layout>
    where
        DB::ErrorType: 'static,
    {
        let (title, subtitle) = if self.recorded {
            (
                "Open-loop prediction: a held-out recording against model rollout, per state",
                format!(
                    "experiment {} · each model rolls out from the recording's first state on its own predictions, \
                     under its recorded commands",
                    self.experiment
                ),
            )
        } else {
            (
                "Open-loop prediction: truth against model rollout, per state",
                format!(
                    "experiment {} · each model rolls out from the first true state on its own predictions, under the \
                     recorded commands",
                    self.experiment
                ),
            )
        };
        let body = frame(root, title, Some(&subtitle))?;
        let (plots, legend_area) = legend_column(&body);
        let legend = draw_legend(&legend_area, &self.legend())?;
        let (rows, columns) = grid(self.columns.len(), COLUMNS);
        let areas = plots.split_evenly((rows, columns));
        let mut panels = vec![];
        let times = self.truth.iter().flatten().map(|p| p.0);
        let (t0, t1) = padded(times);
        for (i, column) in self.columns.iter().enumerate() {
            let area = &areas[i];
            let truth = &self.truth[i];
            if truth.is_empty() {
                draw_message(area, &format!("{}: no values recorded", display(column)))?;
                continue;
            }
            let values =
                truth.iter().chain(self.predictions.iter().filter_map(|p| p.states[i].as_ref()).flatten()).map(|p| p.1);
            let (lo, hi) = padded(values);
            let unit = unit_of(column).unwrap_or_else(|| "unit not recorded".to_string());
            let mut builder = ChartBuilder::on(area);
            builder
                .caption(display(column), caption_font(area, &display(column))?)
                .margin(8)
                .margin_right(20)
                .x_label_area_size(58)
                .y_label_area_size(100);
            let panel = with_chart!(builder, t0.max(0.0)..t1, YScale::Linear(lo, hi), |chart| {
                draw_axes(&mut chart, "time, s", &unit)?;
                draw_line(&mut chart, truth, REFERENCE.stroke_width(2), Dash::Solid)?;
                for p in &self.predictions {
                    if let Some(points) = &p.states[i] {
                        draw_line(&mut chart, points, p.colour.stroke_width(LINE_PX), Dash::Dashed)?;
                    }
                }
                PixelRect::of(chart.plotting_area())
            });
            panels.push(panel);
        }
        Ok(Layout { panels, legend })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::canvas::{render_rgb, svg_text};
    use crate::figures::testkit::{assert_svg_has, count_colour, count_ink, Fixture};

    #[test]
    fn truth_and_the_best_rollout_of_each_metric_are_drawn_per_state() {
        let (figure, notes) = Fixture::FULL.load("open-loop", load);
        let figure = figure.expect("data to draw");
        assert!(notes.is_empty(), "{notes:?}");
        assert_eq!(figure.columns, Fixture::STATES);
        assert_eq!(figure.predictions.len(), 3);
        // Named by configuration and member, not by the 64-bit seed.
        assert_eq!(figure.predictions[1].label, "mse, tuned, seed-00 of 3: IAE 72 over 100 steps");

        let (pixels, layout) = render_rgb(&figure);
        assert_eq!(layout.panels.len(), 8);
        assert_eq!(figure.size(), (WIDTH, 120 + 4 * ROW_HEIGHT));
        for panel in &layout.panels {
            assert!(!layout.legend.unwrap().overlaps(panel));
            assert!(count_colour(&pixels, figure.size(), *panel, REFERENCE) > 100, "truth missing in {panel:?}");
            assert!(count_ink(&pixels, figure.size(), *panel) > 1000, "an empty panel {panel:?}");
        }
        // The drifting rollout of the worst metric (cosine) departs from the truth in the angle panel `u`.
        let u = layout.panels[6];
        assert!(count_colour(&pixels, figure.size(), u, level_colour("loss=cosine")) > 100);

        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(
            &svg,
            &[
                "Open-loop prediction",
                "θ (u)",
                "dφ/dt (v_dot)",
                "rad/s",
                "kPa",
                "time, s",
                "truth",
                "smooth_l1, tuned, seed-00",
            ],
        );
    }

    #[test]
    fn open_loop_results_without_trajectories_give_a_note() {
        let (figure, notes) = (Fixture { trajectories: false, ..Fixture::FULL }).load("open-loop-bare", load);
        assert!(figure.is_none());
        assert!(notes.iter().any(|n| n.contains("open_loop_truth")), "{notes:?}");
    }
}
