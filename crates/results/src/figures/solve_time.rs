//! Figure `solve_time`: the distribution of NEMPC's solve time per control step, per loss metric (pooled over the
//! trials of its models) and for analytical NEMPC, against the control period (a vertical line: a step whose solve
//! takes longer misses its deadline). In a controller study (more than one planner on the models) each planner is
//! one series, pooled over its models of every level, and so is each analytical planner. Reads `solve_seconds` of the `tracking` trajectory of each control job, and
//! the `lockstep_trials` of its settings: a lock-step solve serves all of a configuration's trials at once.

use std::collections::{BTreeMap, BTreeSet};

use plotters::backend::DrawingBackend;
use plotters::chart::ChartBuilder;
use plotters::coord::Shift;
use plotters::drawing::DrawingArea;
use plotters::element::Polygon;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{Color, RGBColor};

use super::canvas::{
    draw_axes, draw_label, draw_legend, draw_line, frame, legend_column, median_min_max, with_chart, Dash, DrawResult,
    Figure, Layout, LegendEntry, Mark, PixelRect, YScale,
};
use super::error::FigureError;
use super::results::{column, trajectory, Results};
use super::style::{
    compare_levels, controller_label, fmt_number, level_colour, metric_key, planner_colour, ANALYTICAL, ANALYTICAL_CEM,
    ANALYTICAL_MPPI, ANNOTATION_PX, DEADLINE, LINE_PX, WIDTH,
};
use crate::store::ControllerKind;

pub(crate) const NAME: &str = super::kind::FigureKind::SolveTime.name();

const BINS: usize = 40;
/// Histograms overlap: light fills, the outlines carry the colour.
const FILL_ALPHA: f64 = 0.1;

#[derive(Debug, Clone, PartialEq)]
struct Group {
    label: String,
    colour: RGBColor,
    /// Solve time of every step, s.
    seconds: Vec<f64>,
    /// Steps over their trial's control period.
    late: usize,
    /// The largest number of trials one of the group's solves served (None where no trial records it).
    lockstep: Option<u64>,
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SolveTime {
    experiment: String,
    groups: Vec<Group>,
    /// The distinct control periods of the trials, s.
    periods: Vec<f64>,
    /// A controller study: more than one planner on the models.
    study: bool,
}

/// Which series a trial's steps join: a planner on the models of a level (of every level in a controller study,
/// the level then empty), or an analytical planner.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
enum Series {
    Planner(ControllerKind, String),
    Analytical(ControllerKind),
}

pub(crate) fn load(results: &Results<'_>, notes: &mut Vec<String>) -> Result<Option<SolveTime>, FigureError> {
    let trials = results.trials()?;
    let planners: BTreeSet<ControllerKind> = trials
        .iter()
        .filter(|t| t.model.is_some() && t.record.controller.on_learned_model())
        .map(|t| t.record.controller)
        .collect();
    let study = planners.len() > 1;
    let mut groups: BTreeMap<Series, Group> = BTreeMap::new();
    let mut periods: Vec<f64> = vec![];
    let mut without = 0;
    for trial in trials {
        let controller = trial.record.controller;
        let (key, label, colour) = match &trial.model {
            // A controller study compares the planners: each pools its models of every level.
            Some(_) if controller.on_learned_model() && study => (
                Series::Planner(controller, String::new()),
                controller_label(controller).to_string(),
                planner_colour(controller),
            ),
            // One planner: its levels, as before a controller study.
            Some(model) if controller.on_learned_model() => {
                let level = model.record.level.clone();
                (Series::Planner(controller, level.clone()), metric_key(&level), level_colour(&level))
            }
            _ if controller.is_analytical() => {
                let colour = match controller {
                    ControllerKind::AnalyticalMppi => ANALYTICAL_MPPI,
                    ControllerKind::AnalyticalCem => ANALYTICAL_CEM,
                    _ => ANALYTICAL,
                };
                (Series::Analytical(controller), controller_label(controller).to_string(), colour)
            }
            _ => continue,
        };
        let Some(t) = results.trajectory(&trial.job, trajectory::TRACKING)? else {
            without += 1;
            continue;
        };
        // A step's solve time is positive; the last row of a trajectory has no step after it and records 0.
        let Some(values) = column(&t, trajectory::SOLVE_SECONDS) else {
            without += 1;
            continue;
        };
        let values: Vec<f64> = values.into_iter().filter(|v| v.is_finite() && *v > 0.0).collect();
        let dt = trial.record.dt;
        if dt.is_finite() && dt > 0.0 && !periods.iter().any(|p| (p - dt).abs() < 1e-12) {
            periods.push(dt);
        }
        let group =
            groups.entry(key).or_insert_with(|| Group { label, colour, seconds: vec![], late: 0, lockstep: None });
        group.late += values.iter().filter(|&&v| v > dt).count();
        if let Some(n) = trial.record.settings.get("lockstep_trials").and_then(serde_json::Value::as_u64) {
            group.lockstep = Some(group.lockstep.map_or(n, |m| m.max(n)));
        }
        group.seconds.extend(values);
    }
    if without > 0 {
        let whose = if study { "planner" } else { "NEMPC" };
        notes.push(format!(
            "{without} {whose} trial(s) have no `{}` trajectory with `{}` and are not counted",
            trajectory::TRACKING,
            trajectory::SOLVE_SECONDS
        ));
    }
    groups.retain(|_, g| !g.seconds.is_empty());
    if groups.is_empty() {
        notes.push(format!(
            "no NEMPC trial has a `{}` trajectory with per-step `{}`; nothing to draw",
            trajectory::TRACKING,
            trajectory::SOLVE_SECONDS
        ));
        return Ok(None);
    }
    periods.sort_by(f64::total_cmp);
    if periods.len() > 1 {
        notes.push(format!("the trials ran at {} control periods; each has its line", periods.len()));
    }
    let mut groups: Vec<(Series, Group)> = groups.into_iter().collect();
    // Planners in `ControllerKind`'s order, their levels in the figures' order, then the analytical planners.
    groups.sort_by(|a, b| match (&a.0, &b.0) {
        (Series::Planner(p, l), Series::Planner(q, m)) => p.cmp(q).then_with(|| compare_levels(l, m)),
        (x, y) => x.cmp(y),
    });
    Ok(Some(SolveTime {
        experiment: results.experiment.clone(),
        groups: groups.into_iter().map(|(_, g)| g).collect(),
        periods,
        study,
    }))
}

impl SolveTime {
    /// The histogram's upper edge, ms: the slowest step or the longest period, whichever is larger, plus 5 %.
    fn upper_ms(&self) -> f64 {
        let slowest = self.groups.iter().flat_map(|g| &g.seconds).copied().fold(0.0, f64::max);
        let period = self.periods.iter().copied().fold(0.0, f64::max);
        (slowest.max(period) * 1e3 * 1.05).max(1e-3)
    }

    /// Share of each group's steps (%) per bin.
    fn histograms(&self, upper_ms: f64) -> Vec<Vec<f64>> {
        let width = upper_ms / BINS as f64;
        self.groups
            .iter()
            .map(|g| {
                let mut counts = vec![0usize; BINS];
                for &s in &g.seconds {
                    let bin = ((s * 1e3 / width) as usize).min(BINS - 1);
                    counts[bin] += 1;
                }
                counts.iter().map(|&c| 100.0 * c as f64 / g.seconds.len() as f64).collect()
            })
            .collect()
    }

    fn legend(&self) -> Vec<LegendEntry> {
        let mut entries = vec![LegendEntry::new("Steps per group", Mark::Heading)];
        for g in &self.groups {
            let median = median_min_max(&g.seconds).map_or(f64::NAN, |m| m.0);
            let late = 100.0 * g.late as f64 / g.seconds.len() as f64;
            entries.push(LegendEntry::new(
                format!(
                    "{}: {} steps{}, median {} ms, {} % late",
                    g.label,
                    g.seconds.len(),
                    match g.lockstep {
                        Some(n) if n > 1 => format!(" ({n} trials per solve)"),
                        _ => String::new(),
                    },
                    fmt_number(median * 1e3),
                    fmt_number(late)
                ),
                Mark::Band { colour: g.colour, alpha: FILL_ALPHA, dash: Dash::Solid },
            ));
        }
        entries.push(LegendEntry::new(
            "control period (a slower step is late)",
            Mark::Line { colour: DEADLINE, width: 2, dash: Dash::Dashed },
        ));
        entries
    }
}

impl Figure for SolveTime {
    fn name(&self) -> &'static str {
        NAME
    }

    fn size(&self) -> (u32, u32) {
        (WIDTH, 900)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<Layout>
    where
        DB::ErrorType: 'static,
    {
        let pooled = if self.study {
            "every step's solve time, pooled per planner"
        } else {
            "each NEMPC step's solve time, pooled over the trials of each metric"
        };
        let subtitle = format!("experiment {} · {pooled}", self.experiment);
        let body = frame(root, "Controller solve time per step against the control period", Some(&subtitle))?;
        let (plot, legend_area) = legend_column(&body);
        let legend = draw_legend(&legend_area, &self.legend())?;
        let upper = self.upper_ms();
        let histograms = self.histograms(upper);
        let tallest = histograms.iter().flatten().copied().fold(0.0, f64::max);
        let width = upper / BINS as f64;
        let mut builder = ChartBuilder::on(&plot);
        builder.margin(16).margin_right(30).x_label_area_size(70).y_label_area_size(105);
        let panel = with_chart!(builder, 0.0..upper, YScale::Linear(0.0, (tallest * 1.12).max(1.0)), |chart| {
            draw_axes(&mut chart, "solve time per control step, ms", "share of the group's steps, %")?;
            for (g, shares) in self.groups.iter().zip(&histograms) {
                // The outline runs from the first to the last bin with steps, not along the whole axis.
                let first = shares.iter().position(|&s| s > 0.0).unwrap_or(0);
                let last = shares.iter().rposition(|&s| s > 0.0).unwrap_or(0);
                let mut outline = vec![(first as f64 * width, 0.0)];
                for (i, &share) in shares.iter().enumerate().take(last + 1).skip(first) {
                    outline.push((i as f64 * width, share));
                    outline.push(((i + 1) as f64 * width, share));
                }
                outline.push(((last + 1) as f64 * width, 0.0));
                chart.draw_series(std::iter::once(Polygon::new(outline.clone(), g.colour.mix(FILL_ALPHA).filled())))?;
                draw_line(&mut chart, &outline, g.colour.stroke_width(LINE_PX), Dash::Solid)?;
            }
            let top = (tallest * 1.12).max(1.0);
            for &period in &self.periods {
                let x = period * 1e3;
                draw_line(&mut chart, &[(x, 0.0), (x, top)], DEADLINE.stroke_width(2), Dash::Dashed)?;
                let text = format!("control period {} ms", fmt_number(x));
                draw_label(&mut chart, &text, (x, top), (6, 8), ANNOTATION_PX, Pos::new(HPos::Left, VPos::Top))?;
            }
            PixelRect::of(chart.plotting_area())
        });
        Ok(Layout { panels: vec![panel], legend })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::canvas::{render_rgb, svg_text};
    use crate::figures::testkit::{assert_svg_has, count_colour, Fixture};

    #[test]
    fn histograms_per_metric_and_the_period_line() {
        let (figure, notes) = Fixture::FULL.load("solve", load);
        let figure = figure.expect("data to draw");
        assert!(notes.is_empty(), "{notes:?}");
        let labels: Vec<&str> = figure.groups.iter().map(|g| g.label.as_str()).collect();
        assert_eq!(labels, ["cosine", "mse", "smooth_l1", "analytical NEMPC"]);
        // 6 models per metric, 200 steps each; the fixture makes every 50th step (from the 7th) late.
        assert_eq!(figure.groups[1].seconds.len(), 6 * Fixture::STEPS);
        assert_eq!(figure.groups[1].late, 6 * 4);
        assert_eq!(figure.periods, [Fixture::DT]);
        assert_eq!((figure.groups[1].lockstep, figure.groups[3].lockstep), (Some(3), Some(1)));
        for shares in figure.histograms(figure.upper_ms()) {
            assert!((shares.iter().sum::<f64>() - 100.0).abs() < 1e-9);
        }

        let (pixels, layout) = render_rgb(&figure);
        assert!(!layout.legend.unwrap().overlaps(&layout.panels[0]));
        for level in Fixture::LEVELS {
            let n = count_colour(&pixels, figure.size(), layout.panels[0], level_colour(level));
            assert!(n > 200, "{level}: {n} pixels of its colour");
        }
        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(
            &svg,
            &[
                "solve time per control step, ms",
                "share of the group",
                "control period 10 ms",
                "mse: 1200 steps (3 trials",
                "analytical NEMPC: 200",
                "steps, median",
            ],
        );
    }

    #[test]
    fn a_controller_study_has_one_series_per_planner_and_analytical_planner() {
        let (figure, notes) = Fixture::PLANNERS.load("solve-planners", load);
        let figure = figure.expect("data to draw");
        assert!(notes.is_empty(), "{notes:?}");
        let labels: Vec<&str> = figure.groups.iter().map(|g| g.label.as_str()).collect();
        assert_eq!(labels, ["NEMPC", "MPPI", "CEM", "analytical NEMPC", "analytical MPPI", "analytical CEM"]);
        // Each planner pools its 18 models (3 metrics, 2 sources, 3 seeds); each baseline is one trial.
        let models = Fixture::LEVELS.len() * 2 * Fixture::SEEDS;
        for g in &figure.groups[..3] {
            assert_eq!((g.seconds.len(), g.lockstep), (models * Fixture::STEPS, Some(3)));
            assert!(g.late >= models * 4, "every 50th step from the 7th is late: {}", g.late);
        }
        // NEMPC's series pools what the figure of NEMPC alone shows per metric.
        let (alone, _) = Fixture::FULL.load("solve-nempc-alone", load);
        let per_metric = &alone.unwrap().groups[..Fixture::LEVELS.len()];
        let pooled: Vec<f64> = per_metric.iter().flat_map(|g| g.seconds.iter().copied()).collect();
        let mut nempc = figure.groups[0].seconds.clone();
        let mut expected = pooled.clone();
        nempc.sort_by(f64::total_cmp);
        expected.sort_by(f64::total_cmp);
        assert_eq!(nempc, expected);
        assert_eq!(figure.groups[0].late, per_metric.iter().map(|g| g.late).sum::<usize>());
        for g in &figure.groups[3..] {
            assert_eq!((g.seconds.len(), g.lockstep), (Fixture::STEPS, Some(1)));
        }
        let colours: Vec<RGBColor> = figure.groups.iter().map(|g| g.colour).collect();
        for (i, c) in colours.iter().enumerate() {
            assert!(!colours[i + 1..].contains(c), "two series share {c:?}");
        }
        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(&svg, &["MPPI: 3600 steps (3 trials", "analytical CEM: 200 steps", "pooled per planner"]);
    }

    #[test]
    fn no_solve_time_trajectories_no_figure() {
        let (figure, notes) = (Fixture { trajectories: false, ..Fixture::FULL }).load("solve-bare", load);
        assert!(figure.is_none());
        assert!(notes.last().unwrap().contains("`tracking` trajectory"), "{notes:?}");
    }
}
