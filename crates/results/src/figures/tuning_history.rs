//! Figure `tuning_history`: each level's hyperparameter study, one row of two panels per level. Left, the objective
//! (validation loss) of every trial by trial number with the best so far; right, every trial's learning curve, a
//! pruned trial's ending in a cross at the epoch after which the pruner stopped it.

use plotters::backend::DrawingBackend;
use plotters::chart::ChartBuilder;
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::drawing::DrawingArea;
use plotters::element::{Circle, Cross};
use plotters::style::{Color, RGBColor};

use super::canvas::{
    caption_font, draw_axes, draw_legend, draw_line, frame, legend_column, padded, with_chart, Chart, Dash, DrawResult,
    Figure, Layout, LegendEntry, Mark, PixelRect, YScale,
};
use super::error::FigureError;
use super::results::Results;
use super::style::{compare_levels, level_colour, metric_key, tint, NEUTRAL, TEXT, WIDTH};
use crate::store::TrialState;

pub(crate) const NAME: &str = super::kind::FigureKind::TuningHistory.name();

const ROW_HEIGHT: u32 = 340;

#[derive(Debug, Clone, PartialEq)]
struct Study {
    level: String,
    /// (number, state, objective, pruned at, validation curve (epoch, loss)).
    trials: Vec<TrialPoint>,
    failed: usize,
}

#[derive(Debug, Clone, PartialEq)]
struct TrialPoint {
    number: i64,
    pruned_at: Option<i64>,
    objective: f64,
    curve: Vec<(f64, f64)>,
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TuningHistory {
    experiment: String,
    studies: Vec<Study>,
}

pub(crate) fn load(results: &Results<'_>, notes: &mut Vec<String>) -> Result<Option<TuningHistory>, FigureError> {
    let mut levels = results.tuning_levels()?;
    if levels.is_empty() {
        notes.push("no hyperparameter tuning is recorded for this experiment; nothing to draw".to_string());
        return Ok(None);
    }
    levels.sort_by(|a, b| compare_levels(a, b));
    let mut studies = vec![];
    for level in levels {
        let trials = results.tuning_curves(&level)?;
        let (mut points, mut failed, mut running) = (vec![], 0, 0);
        for trial in trials {
            let objective = trial.objective.filter(|o| o.is_finite());
            match (trial.state, objective) {
                (TrialState::Running, _) => running += 1,
                (TrialState::Failed, _) | (_, None) => failed += 1,
                (state, Some(objective)) => {
                    let curve = trial.validation.iter().map(|&(epoch, v)| (epoch as f64, v)).collect();
                    let pruned_at =
                        if state == TrialState::Pruned { Some(trial.pruned_at.unwrap_or(trial.epochs)) } else { None };
                    points.push(TrialPoint { number: trial.number, pruned_at, objective, curve });
                }
            }
        }
        if failed > 0 {
            notes.push(format!("{level}: {failed} failed trial(s) (or without an objective) are not drawn"));
        }
        if running > 0 {
            notes.push(format!("{level}: {running} trial(s) still running are not drawn"));
        }
        studies.push(Study { level, trials: points, failed });
    }
    Ok(Some(TuningHistory { experiment: results.experiment.clone(), studies }))
}

impl Study {
    /// (number, best objective of the complete trials up to it).
    fn best_so_far(&self) -> Vec<(f64, f64)> {
        let mut best = f64::INFINITY;
        let mut line = vec![];
        let mut trials: Vec<&TrialPoint> = self.trials.iter().filter(|t| t.pruned_at.is_none()).collect();
        trials.sort_by_key(|t| t.number);
        for t in trials {
            if t.objective < best {
                if best.is_finite() {
                    line.push((t.number as f64, best));
                }
                best = t.objective;
            }
            line.push((t.number as f64, best));
        }
        if let (Some(&(_, b)), Some(last)) = (line.last(), self.trials.iter().map(|t| t.number).max()) {
            line.push((last as f64, b));
        }
        line
    }

    fn best_trial(&self) -> Option<&TrialPoint> {
        self.trials.iter().filter(|t| t.pruned_at.is_none()).min_by(|a, b| a.objective.total_cmp(&b.objective))
    }

    fn caption(&self) -> String {
        let pruned = self.trials.iter().filter(|t| t.pruned_at.is_some()).count();
        let complete = self.trials.len() - pruned;
        let mut text = format!("{}: {complete} complete, {pruned} pruned", metric_key(&self.level));
        if self.failed > 0 {
            text.push_str(&format!(", {} failed", self.failed));
        }
        text
    }
}

fn legend() -> Vec<LegendEntry> {
    vec![
        LegendEntry::new("Objective (left)", Mark::Heading),
        LegendEntry::new("complete trial", Mark::Dot { colour: NEUTRAL, filled: true }),
        LegendEntry::new("pruned trial (last reported value)", Mark::Cross { colour: NEUTRAL }),
        LegendEntry::new("best complete so far", Mark::Line { colour: TEXT, width: 2, dash: Dash::Solid }),
        LegendEntry::new("Learning curves (right)", Mark::Heading),
        LegendEntry::new("one trial", Mark::Line { colour: tint(NEUTRAL, 0.3), width: 1, dash: Dash::Solid }),
        LegendEntry::new("the best complete trial", Mark::Line { colour: TEXT, width: 3, dash: Dash::Solid }),
        LegendEntry::new("× where a pruned trial stopped", Mark::Cross { colour: NEUTRAL }),
        LegendEntry::new("Colours: the level's loss metric", Mark::Heading),
    ]
}

impl Figure for TuningHistory {
    fn name(&self) -> &'static str {
        NAME
    }

    fn size(&self) -> (u32, u32) {
        (WIDTH, 120 + ROW_HEIGHT * self.studies.len() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<Layout>
    where
        DB::ErrorType: 'static,
    {
        let subtitle =
            format!("experiment {} · objective: the study's validation loss, in its metric's unit", self.experiment);
        let body = frame(root, "Hyperparameter tuning: objective per trial and learning curves", Some(&subtitle))?;
        let (plots, legend_area) = legend_column(&body);
        let legend = draw_legend(&legend_area, &legend())?;
        let areas = plots.split_evenly((self.studies.len(), 2));
        let mut panels = vec![];
        for (i, study) in self.studies.iter().enumerate() {
            panels.push(draw_objectives(&areas[2 * i], study)?);
            panels.push(draw_curves(&areas[2 * i + 1], study)?);
        }
        Ok(Layout { panels, legend })
    }
}

fn builder<'a, 'b, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: &str,
) -> DrawResult<ChartBuilder<'a, 'b, DB>>
where
    DB::ErrorType: 'static,
{
    let style = caption_font(area, caption)?;
    let mut builder = ChartBuilder::on(area);
    builder.caption(caption, style).margin(8).margin_right(20).x_label_area_size(58).y_label_area_size(100);
    Ok(builder)
}

fn y_desc(study: &Study, scale: YScale) -> String {
    format!("validation loss ({}){}", metric_key(&study.level), if scale.is_log() { ", log" } else { "" })
}

fn draw_objectives<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, study: &Study) -> DrawResult<PixelRect>
where
    DB::ErrorType: 'static,
{
    let values: Vec<f64> = study.trials.iter().map(|t| t.objective).collect();
    let scale = YScale::fit(&values, false, Some(10.0));
    let (x0, x1) = padded(study.trials.iter().map(|t| t.number as f64));
    let mut builder = builder(area, &study.caption())?;
    let y_desc = y_desc(study, scale);
    Ok(with_chart!(builder, (x0 - 0.5)..(x1 + 0.5), scale, |chart| {
        draw_axes(&mut chart, "trial number", &y_desc)?;
        draw_objective_marks(&mut chart, study, scale)?;
        PixelRect::of(chart.plotting_area())
    }))
}

fn draw_objective_marks<DB, Y>(chart: &mut Chart<'_, DB, RangedCoordf64, Y>, study: &Study, scale: YScale) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let colour = level_colour(&study.level);
    let keep = |p: (f64, f64)| (p.0, scale.keep(p.1));
    let best: Vec<(f64, f64)> = study.best_so_far().into_iter().map(keep).collect();
    draw_line(chart, &best, TEXT.stroke_width(2), Dash::Solid)?;
    for t in &study.trials {
        let at = keep((t.number as f64, t.objective));
        if !at.1.is_finite() {
            continue;
        }
        if t.pruned_at.is_some() {
            chart.draw_series(std::iter::once(Cross::new(at, 7, colour.stroke_width(3))))?;
        } else {
            chart.draw_series(std::iter::once(Circle::new(at, 7, colour.filled())))?;
        }
    }
    Ok(())
}

fn draw_curves<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, study: &Study) -> DrawResult<PixelRect>
where
    DB::ErrorType: 'static,
{
    let values: Vec<f64> = study.trials.iter().flat_map(|t| t.curve.iter().map(|p| p.1)).collect();
    let scale = YScale::fit(&values, false, Some(10.0));
    let (x0, x1) = padded(study.trials.iter().flat_map(|t| t.curve.iter().map(|p| p.0)));
    let mut builder = builder(area, "learning curves of its trials")?;
    let y_desc = y_desc(study, scale);
    Ok(with_chart!(builder, x0.max(-0.5)..x1, scale, |chart| {
        draw_axes(&mut chart, "epoch", &y_desc)?;
        draw_curve_lines(&mut chart, study, scale)?;
        PixelRect::of(chart.plotting_area())
    }))
}

fn draw_curve_lines<DB, Y>(chart: &mut Chart<'_, DB, RangedCoordf64, Y>, study: &Study, scale: YScale) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let colour: RGBColor = level_colour(&study.level);
    let light = tint(colour, 0.45);
    let keep = |c: &[(f64, f64)]| c.iter().map(|&(x, y)| (x, scale.keep(y))).collect::<Vec<_>>();
    let best = study.best_trial().map(|t| t.number);
    for t in study.trials.iter().filter(|t| Some(t.number) != best) {
        draw_line(chart, &keep(&t.curve), light.stroke_width(1), Dash::Solid)?;
        if let Some(epoch) = t.pruned_at {
            let at = t.curve.iter().rev().find(|p| p.0 <= epoch as f64).or(t.curve.last()).copied();
            if let Some((x, y)) = at {
                let y = scale.keep(y);
                if y.is_finite() {
                    chart.draw_series(std::iter::once(Cross::new((x, y), 7, colour.stroke_width(3))))?;
                }
            }
        }
    }
    if let Some(t) = study.best_trial() {
        draw_line(chart, &keep(&t.curve), colour.stroke_width(3), Dash::Solid)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::canvas::{render_rgb, svg_text};
    use crate::figures::testkit::{assert_svg_has, count_colour, Fixture};

    #[test]
    fn each_level_gets_its_objectives_and_curves_with_pruned_trials_marked() {
        let (figure, notes) = Fixture::FULL.load("tuning", load);
        let figure = figure.expect("data to draw");
        assert!(notes.is_empty(), "{notes:?}");
        assert_eq!(figure.studies.len(), 3);
        let mse = &figure.studies[1];
        assert_eq!(mse.level, "loss=mse");
        assert_eq!(mse.trials.len(), 8);
        assert_eq!(mse.trials.iter().filter(|t| t.pruned_at == Some(3)).count(), 2);
        let best = mse.best_so_far();
        assert!(best.windows(2).all(|w| w[1].1 <= w[0].1), "best so far never rises: {best:?}");
        assert_eq!(best.last().unwrap().0, 7.0);

        let (pixels, layout) = render_rgb(&figure);
        assert_eq!(layout.panels.len(), 6);
        for (i, study) in figure.studies.iter().enumerate() {
            let colour = level_colour(&study.level);
            for panel in &layout.panels[2 * i..2 * i + 2] {
                assert!(!layout.legend.unwrap().overlaps(panel));
                let n = count_colour(&pixels, figure.size(), *panel, colour);
                assert!(n > 100, "{}: {n} pixels of its colour", study.level);
            }
        }
        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(
            &svg,
            &[
                "Hyperparameter tuning",
                "mse: 6 complete, 2 pruned",
                "trial number",
                "epoch",
                "validation loss (mse)",
                "pruned trial",
                "best complete so far",
            ],
        );
    }

    #[test]
    fn an_experiment_without_tuning_has_no_figure() {
        let (figure, notes) = (Fixture { tuning: false, ..Fixture::FULL }).load("tuning-none", load);
        assert!(figure.is_none());
        assert!(notes[0].contains("no hyperparameter tuning"), "{notes:?}");
    }
}
