//! Figure `training_curves`: the validation loss per epoch of the seeds of each configuration (level and
//! hyperparameter source), as the median over seeds with a min–max band, on a log axis; one panel per level.
//! Diverged models are left out (and counted in a note).

use std::collections::BTreeMap;

use plotters::backend::DrawingBackend;
use plotters::chart::ChartBuilder;
use plotters::coord::Shift;
use plotters::drawing::DrawingArea;
use plotters::style::Color;

use super::canvas::{
    caption_font, draw_axes, draw_band, draw_legend, draw_line, draw_message, frame, grid, legend_column,
    median_min_max, padded, with_chart, Dash, DrawResult, Figure, Layout, LegendEntry, Mark, PixelRect, YScale,
};
use super::error::FigureError;
use super::results::Results;
use super::style::{compare_levels, level_colour, metric_key, LINE_PX, NEUTRAL, WIDTH};
use crate::store::{HparamSource, ModelState};

pub(crate) const NAME: &str = super::kind::FigureKind::TrainingCurves.name();

const ROW_HEIGHT: u32 = 420;
const COLUMNS: usize = 3;
const BAND_ALPHA: [f64; 2] = [0.28, 0.14];

/// The seeds of one configuration, summarised per epoch.
#[derive(Debug, Clone, PartialEq)]
struct Configuration {
    source: HparamSource,
    seeds: usize,
    /// (epoch, median, min, max) over the seeds that reached the epoch with a finite loss.
    epochs: Vec<(f64, f64, f64, f64)>,
}

#[derive(Debug, Clone, PartialEq)]
struct Level {
    level: String,
    configurations: Vec<Configuration>,
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TrainingCurves {
    experiment: String,
    levels: Vec<Level>,
}

pub(crate) fn load(results: &Results<'_>, notes: &mut Vec<String>) -> Result<Option<TrainingCurves>, FigureError> {
    let models = results.models()?;
    if models.is_empty() {
        notes.push("no trained model is recorded; nothing to draw".to_string());
        return Ok(None);
    }
    type Curves = BTreeMap<i64, Vec<f64>>;
    let mut groups: BTreeMap<(String, HparamSource), (usize, Curves)> = BTreeMap::new();
    let mut diverged = 0;
    for model in models {
        if model.record.state == ModelState::Diverged {
            diverged += 1;
            continue;
        }
        let epochs = results.training_epochs(&model.job)?;
        let group = groups.entry((model.record.level.clone(), model.record.hparam_source)).or_default();
        group.0 += 1;
        for e in epochs {
            if let Some(v) = e.validation_loss.filter(|v| v.is_finite()) {
                group.1.entry(e.epoch).or_default().push(v);
            }
        }
    }
    if diverged > 0 {
        notes.push(format!("{diverged} diverged model(s) are left out of the training curves"));
    }
    let mut levels: BTreeMap<String, Vec<Configuration>> = BTreeMap::new();
    for ((level, source), (seeds, curves)) in groups {
        let epochs: Vec<(f64, f64, f64, f64)> = curves
            .into_iter()
            .filter_map(|(epoch, values)| median_min_max(&values).map(|(m, lo, hi)| (epoch as f64, m, lo, hi)))
            .collect();
        if epochs.is_empty() {
            notes.push(format!("{level} ({source}): no validation loss is recorded for its {seeds} model(s)"));
            continue;
        }
        levels.entry(level).or_default().push(Configuration { source, seeds, epochs });
    }
    if levels.is_empty() {
        notes.push("no model has a recorded validation loss; nothing to draw".to_string());
        return Ok(None);
    }
    let mut levels: Vec<Level> =
        levels.into_iter().map(|(level, configurations)| Level { level, configurations }).collect();
    levels.sort_by(|a, b| compare_levels(&a.level, &b.level));
    Ok(Some(TrainingCurves { experiment: results.experiment.clone(), levels }))
}

fn style(source: HparamSource) -> (Dash, f64) {
    match source {
        HparamSource::Tuned => (Dash::Solid, BAND_ALPHA[0]),
        HparamSource::Uniform => (Dash::Dashed, BAND_ALPHA[1]),
    }
}

impl Figure for TrainingCurves {
    fn name(&self) -> &'static str {
        NAME
    }

    fn size(&self) -> (u32, u32) {
        let (rows, _) = grid(self.levels.len(), COLUMNS);
        (WIDTH, 120 + ROW_HEIGHT * rows as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<Layout>
    where
        DB::ErrorType: 'static,
    {
        let subtitle = format!(
            "experiment {} · line: median over seeds, band: min–max · loss in the unit of the level's metric",
            self.experiment
        );
        let body = frame(root, "Training: validation loss per epoch, by configuration", Some(&subtitle))?;
        let (plots, legend_area) = legend_column(&body);
        let (tuned, uniform) = (style(HparamSource::Tuned), style(HparamSource::Uniform));
        let entries = vec![
            LegendEntry::new("tuned hyperparameters", Mark::Band { colour: NEUTRAL, alpha: tuned.1, dash: tuned.0 }),
            LegendEntry::new(
                "uniform hyperparameters",
                Mark::Band { colour: NEUTRAL, alpha: uniform.1, dash: uniform.0 },
            ),
            LegendEntry::new("line: median over the seeds; band: their min–max", Mark::Heading),
            LegendEntry::new("Colours: the level's loss metric", Mark::Heading),
        ];
        let legend = draw_legend(&legend_area, &entries)?;
        let (rows, columns) = grid(self.levels.len(), COLUMNS);
        let areas = plots.split_evenly((rows, columns));
        let mut panels = vec![];
        for (level, area) in self.levels.iter().zip(&areas) {
            if let Some(panel) = draw_level(area, level)? {
                panels.push(panel);
            }
        }
        Ok(Layout { panels, legend })
    }
}

fn draw_level<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, level: &Level) -> DrawResult<Option<PixelRect>>
where
    DB::ErrorType: 'static,
{
    let values: Vec<f64> = level.configurations.iter().flat_map(|c| c.epochs.iter().flat_map(|e| [e.2, e.3])).collect();
    let (scale, log_note) = match YScale::log(&values) {
        Some(scale) if values.iter().all(|v| *v > 0.0) => (scale, ""),
        _ => (YScale::fit(&values, false, None), " (linear: losses ≤ 0)"),
    };
    let seeds: Vec<String> = level.configurations.iter().map(|c| format!("{} {}", c.seeds, c.source)).collect();
    let caption = format!("{}: {} seeds", metric_key(&level.level), seeds.join(" + "));
    let (x0, x1) = padded(level.configurations.iter().flat_map(|c| c.epochs.iter().map(|e| e.0)));
    if !x0.is_finite() {
        draw_message(area, &caption)?;
        return Ok(None);
    }
    let colour = level_colour(&level.level);
    let y_desc = format!(
        "validation loss ({}){}{log_note}",
        metric_key(&level.level),
        if scale.is_log() { ", log" } else { "" }
    );
    let mut builder = ChartBuilder::on(area);
    let caption_style = caption_font(area, &caption)?;
    builder.caption(caption, caption_style).margin(8).margin_right(20).x_label_area_size(58).y_label_area_size(100);
    Ok(Some(with_chart!(builder, x0.max(-0.5)..x1, scale, |chart| {
        draw_axes(&mut chart, "epoch", &y_desc)?;
        let keep = |v: f64| scale.keep(v);
        for c in &level.configurations {
            let (_, alpha) = style(c.source);
            let lower: Vec<(f64, f64)> = c.epochs.iter().map(|e| (e.0, keep(e.2))).collect();
            let upper: Vec<(f64, f64)> = c.epochs.iter().map(|e| (e.0, keep(e.3))).collect();
            draw_band(&mut chart, &lower, &upper, colour, alpha)?;
        }
        for c in &level.configurations {
            let (dash, _) = style(c.source);
            let median: Vec<(f64, f64)> = c.epochs.iter().map(|e| (e.0, keep(e.1))).collect();
            draw_line(&mut chart, &median, colour.stroke_width(LINE_PX), dash)?;
        }
        PixelRect::of(chart.plotting_area())
    })))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::canvas::{render_rgb, svg_text};
    use crate::figures::testkit::{assert_svg_has, count_colour, Fixture};

    #[test]
    fn median_and_band_per_configuration_on_a_log_axis() {
        let (figure, notes) = Fixture::FULL.load("training", load);
        let figure = figure.expect("data to draw");
        assert!(notes.is_empty(), "{notes:?}");
        assert_eq!(figure.levels.len(), 3);
        let mse = &figure.levels[1];
        assert_eq!(mse.configurations.len(), 2);
        let tuned = &mse.configurations[0];
        assert_eq!((tuned.source, tuned.seeds), (HparamSource::Tuned, Fixture::SEEDS));
        // Seeds train 12, 13 and 14 epochs: the last epochs have fewer seeds, and min ≤ median ≤ max throughout.
        assert_eq!(tuned.epochs.len(), 12 + Fixture::SEEDS - 1);
        assert!(tuned.epochs.iter().all(|e| e.2 <= e.1 && e.1 <= e.3));

        let (pixels, layout) = render_rgb(&figure);
        assert_eq!(layout.panels.len(), 3);
        for (level, panel) in figure.levels.iter().zip(&layout.panels) {
            assert!(!layout.legend.unwrap().overlaps(panel));
            let n = count_colour(&pixels, figure.size(), *panel, level_colour(&level.level));
            assert!(n > 200, "{}: {n} pixels of its colour", level.level);
        }
        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(
            &svg,
            &[
                "Training: validation loss per epoch",
                "validation loss (mse), log",
                "epoch",
                "mse: 3 tuned + 3 uniform seeds",
                "tuned hyperparameters",
                "uniform hyperparameters",
            ],
        );
    }

    #[test]
    fn no_models_no_figure() {
        let (figure, notes) = Fixture::EMPTY.load("training-none", load);
        assert!(figure.is_none());
        assert!(notes[0].contains("no trained model"), "{notes:?}");
    }
}
