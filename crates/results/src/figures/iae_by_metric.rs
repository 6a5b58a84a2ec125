//! Figure `iae_by_metric` (paper Figs. 5 and 7): the closed-loop IAE of NEMPC with the learned models, per loss
//! metric (study level), tuned and uniform hyperparameters side by side. A bar is the mean over the successful
//! trials (as `moldy query iae` reports it), the whisker its 95 % bootstrap interval over models, each dot one model
//! (the mean of its trials); a star marks a bar whose models differ from the best bar's (Mann–Whitney U on the
//! models' means, Holm's correction, α = 0.05: `moldy query compare`). PID and the analytical planners are
//! horizontal reference lines.
//!
//! A controller study (trials of more than one planner, NEMPC, MPPI or CEM, on the same models) has one group of
//! bars per (planner, level), named by the planner alone when every group has the same level.

use std::collections::{BTreeMap, BTreeSet};

use plotters::backend::DrawingBackend;
use plotters::chart::ChartBuilder;
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::Shift;
use plotters::drawing::DrawingArea;
use plotters::element::{Circle, PathElement, Rectangle, Text};
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::Color;

use super::canvas::{
    draw_axes_with, draw_label, draw_legend, draw_line, font, frame, legend_column, mean_std, with_chart, Chart, Dash,
    DrawResult, Figure, Layout, LegendEntry, Mark, PixelRect, YScale,
};
use super::error::FigureError;
use super::results::Results;
use super::signals::{common_unit, describe_states};
use super::style::{
    compare_levels, controller_label, fmt_number, level_colour, metric_key, planner_colour, tint, ANALYTICAL,
    ANALYTICAL_CEM, ANALYTICAL_MPPI, ANNOTATION_PX, NEUTRAL, PID, TEXT, WHITE, WIDTH,
};
use crate::stats::{self, Replicate, Statistic};
use crate::store::{ControllerKind, HparamSource};

pub(crate) const NAME: &str = super::kind::FigureKind::IaeByMetric.name();

/// Room right of the plot for the baselines' names (`PID`, `analytical`), and for the longer names of the
/// analytical MPPI and CEM baselines.
const MARGIN_RIGHT: u32 = 120;
const MARGIN_RIGHT_WIDE: u32 = 200;

/// The successful trials of one (level, hyperparameter source).
#[derive(Debug, Clone, PartialEq)]
struct Arm {
    source: HparamSource,
    /// Total IAE of each successful trial.
    trials: Vec<f64>,
    /// Mean total IAE of each model with a successful trial.
    models: Vec<f64>,
    failed: usize,
    /// The 95 % bootstrap interval of the mean over models (then their trials); None below two models.
    interval: Option<(f64, f64)>,
    /// Against the best arm (lowest median of its models' means): Some(true) when the test separates them, None
    /// for the best arm itself or an arm the test cannot judge.
    differs: Option<bool>,
    /// The arm the others are tested against.
    best: bool,
}

/// The significance level of the figure's stars.
const ALPHA: f64 = 0.05;

/// A group of bars: one planner's arms on the models of one level.
#[derive(Debug, Clone, PartialEq)]
struct Level {
    controller: ControllerKind,
    level: String,
    arms: Vec<Arm>,
}

/// A baseline controller's mean IAE over its successful trials.
#[derive(Debug, Clone, PartialEq)]
struct Baseline {
    controller: ControllerKind,
    mean: f64,
    trials: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct IaeByMetric {
    experiment: String,
    states: Vec<String>,
    levels: Vec<Level>,
    baselines: Vec<Baseline>,
}

/// Reads the figure's data; `None` (with a note) when the experiment has no trial of a planner with a learned
/// model.
pub(crate) fn load(results: &Results<'_>, notes: &mut Vec<String>) -> Result<Option<IaeByMetric>, FigureError> {
    let trials = results.trials()?;
    type Key = (ControllerKind, String, HparamSource);
    // Per arm: every successful trial's IAE, each model's, and the failed trials.
    type Collected = (Vec<f64>, BTreeMap<String, Vec<f64>>, usize);
    let mut arms: BTreeMap<Key, Collected> = BTreeMap::new();
    let mut baselines: BTreeMap<ControllerKind, (Vec<f64>, usize)> = BTreeMap::new();
    let mut state_lists: BTreeMap<Vec<String>, usize> = BTreeMap::new();
    for trial in trials {
        let iae = trial.ok_iae();
        match (trial.record.controller, &trial.model) {
            (planner, Some(model)) if planner.on_learned_model() => {
                let key = (planner, model.record.level.clone(), model.record.hparam_source);
                let arm = arms.entry(key).or_default();
                match iae {
                    Some(v) => {
                        arm.0.push(v);
                        arm.1.entry(model.job.clone()).or_default().push(v);
                    }
                    None => arm.2 += 1,
                }
                *state_lists.entry(trial.record.states.clone()).or_default() += 1;
            }
            (planner, None) if planner.on_learned_model() => {
                notes.push(format!("control trial `{}` has no model; left out", trial.job))
            }
            (baseline, _) => {
                let entry = baselines.entry(baseline).or_default();
                match iae {
                    Some(v) => entry.0.push(v),
                    None => entry.1 += 1,
                }
            }
        }
    }
    if arms.is_empty() {
        notes.push(
            "no NEMPC control trial with a learned model (nor MPPI or CEM) is recorded; nothing to compare".to_string(),
        );
        return Ok(None);
    }
    let states = state_lists.iter().max_by_key(|(_, n)| **n).map(|(s, _)| s.clone()).unwrap_or_default();
    if state_lists.len() > 1 {
        notes.push(format!(
            "the trials sum their IAE over different states; the title names the most common ({})",
            states.join(", ")
        ));
    }
    let planners: BTreeSet<ControllerKind> = arms.keys().map(|k| k.0).collect();
    let mut levels: BTreeMap<(ControllerKind, String), Vec<Arm>> = BTreeMap::new();
    let mut replicates: Vec<(Key, Vec<Replicate>)> = Vec::new();
    let mut rng = stats::bootstrap_rng();
    for ((planner, level, source), (values, models, failed)) in arms {
        if failed > 0 {
            // NEMPC's note as before a controller study; the other planners name themselves.
            let whose = if planner == ControllerKind::Nempc { String::new() } else { format!("{planner} ") };
            notes
                .push(format!("{whose}{level} ({source}): {failed} failed trial(s) counted but not in the statistics"));
        }
        let per_model: Vec<Vec<f64>> = models.values().cloned().collect();
        let interval = stats::bootstrap(&per_model, Statistic::Mean, 0.95, stats::RESAMPLES, &mut rng).ok();
        replicates.push((
            (planner, level.clone(), source),
            per_model.iter().map(|t| Replicate { seed: None, trials: t.clone() }).collect(),
        ));
        let models = models.values().filter_map(|v| mean_std(v).map(|(m, _)| m)).collect();
        let arm = Arm { source, trials: values, models, failed, interval, differs: None, best: false };
        levels.entry((planner, level)).or_default().push(arm);
    }
    // Every arm against the best one, with the baselines in the same family of tests, as `moldy query compare`
    // reports them (the baselines' trials are their replicates).
    let mut groups: Vec<Vec<Replicate>> = replicates.iter().map(|r| r.1.clone()).collect();
    for (values, _) in baselines.values() {
        groups.push(values.iter().map(|&v| Replicate { seed: None, trials: vec![v] }).collect());
    }
    let (best, compared) = stats::against(&groups, None, false);
    // The arm of group k (the groups past the arms are the baselines').
    fn arm<'a>(
        levels: &'a mut BTreeMap<(ControllerKind, String), Vec<Arm>>,
        group: Option<&(Key, Vec<Replicate>)>,
    ) -> Option<&'a mut Arm> {
        let ((planner, level, source), _) = group?;
        levels.get_mut(&(*planner, level.clone())).and_then(|a| a.iter_mut().find(|a| a.source == *source))
    }
    for p in &compared {
        if let Some(arm) = arm(&mut levels, replicates.get(p.a)) {
            arm.differs = p.p_holm.map(|q| q < ALPHA);
        }
    }
    if let Some(arm) = arm(&mut levels, replicates.get(best)) {
        arm.best = true;
    }
    let mut levels: Vec<Level> =
        levels.into_iter().map(|((controller, level), arms)| Level { controller, level, arms }).collect();
    // Grouped by planner (in `ControllerKind`'s order: NEMPC, MPPI, CEM), levels in the figures' order within.
    levels.sort_by(|a, b| a.controller.cmp(&b.controller).then_with(|| compare_levels(&a.level, &b.level)));
    for level in &mut levels {
        level.arms.sort_by_key(|arm| arm.source);
    }

    let mut kept = vec![];
    for controller in
        [ControllerKind::Pid, ControllerKind::Analytical, ControllerKind::AnalyticalMppi, ControllerKind::AnalyticalCem]
    {
        let what = match controller {
            ControllerKind::Pid => "PID",
            other => controller_label(other),
        };
        // An analytical planner's missing line is news only where its planner ran on the models.
        let expected = controller.planner().is_none_or(|planner| planners.contains(&planner));
        match baselines.get(&controller) {
            Some((values, _)) if !values.is_empty() => {
                let (mean, _) = mean_std(values).expect("not empty");
                kept.push(Baseline { controller, mean, trials: values.len() });
            }
            Some((_, failed)) => {
                notes.push(format!("all {failed} {what} baseline trial(s) failed; its line is left out"))
            }
            None if expected => notes.push(format!("no {what} baseline trial is recorded; its line is left out")),
            None => {}
        }
    }
    Ok(Some(IaeByMetric { experiment: results.experiment.clone(), states, levels, baselines: kept }))
}

impl IaeByMetric {
    /// Bar centre and width of arm `k` of `n` in group `i`.
    fn slot(i: usize, k: usize, n: usize) -> (f64, f64) {
        if n <= 1 {
            return (i as f64, 0.5);
        }
        let width = 0.8 / n as f64;
        (i as f64 - 0.4 + width * (k as f64 + 0.5), width * 0.85)
    }

    fn all_values(&self) -> Vec<f64> {
        let mut values = vec![];
        for arm in self.levels.iter().flat_map(|l| &l.arms) {
            values.extend(&arm.trials);
            values.extend(&arm.models);
            if let Some((lo, hi)) = arm.interval {
                values.extend([lo, hi]);
            }
        }
        values.extend(self.baselines.iter().map(|b| b.mean));
        values
    }

    fn title(&self) -> String {
        let by = match self.grouping() {
            Grouping::Levels => "by loss metric",
            Grouping::Planners => "by controller",
            Grouping::PlannersAndLevels => "by controller and loss metric",
        };
        format!("Closed-loop IAE over {}, {}, {by}", describe_states(&self.states), self.unit())
    }

    /// What tells the groups of bars apart.
    fn grouping(&self) -> Grouping {
        let planners: BTreeSet<ControllerKind> = self.levels.iter().map(|l| l.controller).collect();
        let levels: BTreeSet<&str> = self.levels.iter().map(|l| l.level.as_str()).collect();
        match (planners.len() > 1, levels.len() > 1) {
            (false, _) => Grouping::Levels,
            (true, false) => Grouping::Planners,
            (true, true) => Grouping::PlannersAndLevels,
        }
    }

    /// The x-axis name of each group of bars: its metric (`mse`), its planner (`MPPI`), or both (`MPPI · mse`).
    fn group_names(&self) -> Vec<String> {
        let grouping = self.grouping();
        self.levels
            .iter()
            .map(|l| match grouping {
                Grouping::Levels => metric_key(&l.level),
                Grouping::Planners => controller_label(l.controller).to_string(),
                Grouping::PlannersAndLevels => format!("{} · {}", controller_label(l.controller), metric_key(&l.level)),
            })
            .collect()
    }

    fn x_desc(&self) -> &'static str {
        match self.grouping() {
            Grouping::Levels => "loss metric of the trained models (study level)",
            Grouping::Planners => "controller, on the same trained models",
            Grouping::PlannersAndLevels => "controller · loss metric of the trained models",
        }
    }

    /// The colour of a group's bars: its metric's, or its planner's where the planners share one level.
    fn colour(&self, level: &Level) -> plotters::style::RGBColor {
        match self.grouping() {
            Grouping::Planners => planner_colour(level.controller),
            _ => level_colour(&level.level),
        }
    }

    /// The room right of the plot for the baselines' names.
    fn margin_right(&self) -> u32 {
        // `PID` and `analytical` fit the narrow margin; a tag that names an analytical planner needs the wide one.
        let long =
            self.baselines.iter().any(|b| baseline_tag(b.controller, &self.baselines).len() > "analytical".len());
        if long {
            MARGIN_RIGHT_WIDE
        } else {
            MARGIN_RIGHT
        }
    }

    fn unit(&self) -> String {
        common_unit(&self.states)
    }

    fn legend(&self) -> Vec<LegendEntry> {
        // The hyperparameter sources are told apart only when both are drawn (a controller study has one).
        let sources: std::collections::BTreeSet<HparamSource> =
            self.levels.iter().flat_map(|l| l.arms.iter().map(|a| a.source)).collect();
        let mut entries = Vec::new();
        if sources.len() > 1 {
            entries.extend([
                LegendEntry::new("Hyperparameters", Mark::Heading),
                LegendEntry::new("tuned per metric (left bar)", Mark::Swatch { fill: NEUTRAL, border: NEUTRAL }),
                LegendEntry::new(
                    "uniform, shared (right bar)",
                    Mark::Swatch { fill: tint(NEUTRAL, 0.6), border: NEUTRAL },
                ),
            ]);
        }
        entries.extend([
            LegendEntry::new("mean, 95% bootstrap CI over models", Mark::ErrorBar { colour: TEXT }),
            LegendEntry::new("one model (mean of its trials)", Mark::Dot { colour: TEXT, filled: false }),
            LegendEntry::new("* differs from the best bar:", Mark::Heading),
            LegendEntry::new("Mann–Whitney U on models, Holm, α = 0.05", Mark::Heading),
        ]);
        if !self.baselines.is_empty() {
            entries.push(LegendEntry::new("Baselines (mean IAE)", Mark::Heading));
        }
        for baseline in &self.baselines {
            let (label, mark) = baseline_style(baseline.controller);
            entries.push(LegendEntry::new(
                format!("{label}: {} over {} trial(s)", fmt_number(baseline.mean), baseline.trials),
                mark,
            ));
        }
        entries
    }

    fn draw_bars<DB, Y>(
        &self,
        chart: &mut Chart<'_, DB, plotters::coord::types::RangedCoordf64, Y>,
        scale: YScale,
    ) -> DrawResult
    where
        DB: DrawingBackend,
        DB::ErrorType: 'static,
        Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        let bottom = scale.bottom();
        for (i, level) in self.levels.iter().enumerate() {
            let colour = self.colour(level);
            for (k, arm) in level.arms.iter().enumerate() {
                let (x, width) = Self::slot(i, k, level.arms.len());
                let (fill, border) = match arm.source {
                    HparamSource::Tuned => (colour, colour),
                    HparamSource::Uniform => (tint(colour, 0.6), colour),
                };
                let mut top = bottom;
                if let Some((mean, _)) = mean_std(&arm.trials) {
                    let corners = [(x - width / 2.0, bottom), (x + width / 2.0, scale.keep(mean).max(bottom))];
                    chart.draw_series(std::iter::once(Rectangle::new(corners, fill.filled())))?;
                    chart.draw_series(std::iter::once(Rectangle::new(corners, border.stroke_width(2))))?;
                    top = top.max(mean);
                    if let Some((lo, hi)) = arm.interval {
                        let lo = lo.max(bottom);
                        let style = TEXT.stroke_width(2);
                        let cap = width / 5.0;
                        let lines = [
                            vec![(x, lo), (x, hi)],
                            vec![(x - cap, lo), (x + cap, lo)],
                            vec![(x - cap, hi), (x + cap, hi)],
                        ];
                        chart.draw_series(lines.into_iter().map(|l| PathElement::new(l, style)))?;
                        top = top.max(hi);
                    }
                }
                let n = arm.models.len();
                for (j, &v) in arm.models.iter().enumerate() {
                    let offset = if n > 1 { (j as f64 / (n - 1) as f64 - 0.5) * width * 0.6 } else { 0.0 };
                    let at = (x + offset, scale.keep(v));
                    if at.1.is_finite() {
                        chart.draw_series(std::iter::once(Circle::new(at, 6, WHITE.filled())))?;
                        chart.draw_series(std::iter::once(Circle::new(at, 6, TEXT.stroke_width(2))))?;
                    }
                    top = top.max(v);
                }
                let mut text = format!("n={}", arm.trials.len());
                if arm.failed > 0 {
                    text.push_str(&format!(" +{} failed", arm.failed));
                }
                if arm.differs == Some(true) {
                    text.push_str(" *");
                }
                if arm.best {
                    text.push_str(" best");
                }
                draw_label(chart, &text, (x, top), (0, -9), ANNOTATION_PX, Pos::new(HPos::Center, VPos::Bottom))?;
            }
        }
        // Over the bars, so that a bar never hides a reference line.
        let right = self.levels.len() as f64 - 0.5;
        for baseline in &self.baselines {
            let (_, mark) = baseline_style(baseline.controller);
            let Mark::Line { colour, width, dash } = mark else { unreachable!("baselines are lines") };
            draw_line(chart, &[(-0.5, baseline.mean), (right, baseline.mean)], colour.stroke_width(width), dash)?;
        }
        Ok(())
    }
}

/// What tells the groups of bars apart: the study's levels (one planner), the planners (one level), or both.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Grouping {
    Levels,
    Planners,
    PlannersAndLevels,
}

fn baseline_style(controller: ControllerKind) -> (&'static str, Mark) {
    let line = |colour, dash| Mark::Line { colour, width: 3, dash };
    let mark = match controller {
        ControllerKind::Pid => line(PID, Dash::Dashed),
        ControllerKind::AnalyticalMppi => line(ANALYTICAL_MPPI, Dash::LongDashed),
        ControllerKind::AnalyticalCem => line(ANALYTICAL_CEM, Dash::SparseDotted),
        _ => line(ANALYTICAL, Dash::Dotted),
    };
    (controller_label(controller), mark)
}

/// The short name written beside a baseline's line, in the plot's right margin; analytical NEMPC's names its
/// planner only beside another analytical planner's line.
fn baseline_tag(controller: ControllerKind, drawn: &[Baseline]) -> &'static str {
    let others = drawn.iter().any(|b| b.controller.is_analytical() && b.controller != ControllerKind::Analytical);
    match controller {
        ControllerKind::Pid => "PID",
        ControllerKind::Analytical if !others => "analytical",
        other => controller_label(other),
    }
}

impl Figure for IaeByMetric {
    fn name(&self) -> &'static str {
        NAME
    }

    fn size(&self) -> (u32, u32) {
        (WIDTH, 1000)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<Layout>
    where
        DB::ErrorType: 'static,
    {
        let subtitle = format!(
            "experiment {} · bar: mean over successful trials · Σ over control steps of |x − x_desired|, no dt",
            self.experiment
        );
        let body = frame(root, &self.title(), Some(&subtitle))?;
        let (plot, legend_area) = legend_column(&body);
        let legend = draw_legend(&legend_area, &self.legend())?;
        let names = self.group_names();
        let mut values = self.all_values();
        // Room above the tallest bar for its n= label.
        let top = values.iter().copied().filter(|v| v.is_finite()).fold(0.0, f64::max);
        values.push(top * 1.08);
        let scale = YScale::fit(&values, true, Some(40.0));
        let y_desc = format!("total IAE, {}{}", self.unit(), if scale.is_log() { " (log scale)" } else { "" });
        let panel = draw_panel(&plot, self.levels.len(), scale, &names, &y_desc, self)?;
        Ok(Layout { panels: vec![panel], legend })
    }
}

fn draw_panel<DB: DrawingBackend>(
    plot: &DrawingArea<DB, Shift>,
    n: usize,
    scale: YScale,
    names: &[String],
    y_desc: &str,
    figure: &IaeByMetric,
) -> DrawResult<PixelRect>
where
    DB::ErrorType: 'static,
{
    let label = |v: &f64| {
        let i = v.round();
        if (v - i).abs() < 1e-6 && i >= 0.0 {
            names.get(i as usize).cloned().unwrap_or_default()
        } else {
            String::new()
        }
    };
    let mut builder = ChartBuilder::on(plot);
    builder.margin(16).margin_right(figure.margin_right()).x_label_area_size(80).y_label_area_size(105);
    let (panel, tags) = with_chart!(builder, -0.5..n as f64 - 0.5, scale, |chart| {
        draw_axes_with(&mut chart, figure.x_desc(), y_desc, n.max(1), &label)?;
        figure.draw_bars(&mut chart, scale)?;
        let right = n as f64 - 0.5;
        let tags: Vec<(i32, ControllerKind)> =
            figure.baselines.iter().map(|b| (chart.backend_coord(&(right, b.mean)).1, b.controller)).collect();
        (PixelRect::of(chart.plotting_area()), tags)
    });
    // Each baseline line is named in the right margin, outside the data; names of lines closer than a line of
    // text move apart, so that four baselines of similar IAE stay readable.
    let mut tags = tags;
    spread(&mut tags, ANNOTATION_PX as i32 + 2);
    let origin = PixelRect::of(plot);
    for (y, controller) in tags {
        let at = (panel.x1 - origin.x0 + 8, y - origin.y0);
        plot.draw(&Text::new(
            baseline_tag(controller, &figure.baselines),
            at,
            font(ANNOTATION_PX).pos(Pos::new(HPos::Left, VPos::Center)),
        ))?;
    }
    Ok(panel)
}

/// Moves the pixel rows `y` of `tags` apart to at least `gap` each, keeping their order and their mean: tags that
/// are already `gap` apart stay where they are.
fn spread<T>(tags: &mut [(i32, T)], gap: i32) {
    tags.sort_by_key(|t| t.0);
    let mut start = 0;
    while start < tags.len() {
        // A cluster: tags each closer than `gap` to the one before; centred on its mean, `gap` apart.
        let mut end = start + 1;
        while end < tags.len() && tags[end].0 - tags[end - 1].0 < gap {
            end += 1;
        }
        let n = (end - start) as i32;
        if n > 1 {
            let mean = tags[start..end].iter().map(|t| t.0).sum::<i32>() / n;
            let first = mean - gap * (n - 1) / 2;
            for (k, tag) in tags[start..end].iter_mut().enumerate() {
                tag.0 = first + gap * k as i32;
            }
        }
        start = end;
    }
    // Spreading a cluster can close it onto the next one; then every tag is spread as one cluster (rare: it takes
    // baselines of nearly the same IAE in two places).
    if tags.windows(2).any(|w| w[1].0 - w[0].0 < gap) {
        let mean = tags.iter().map(|t| t.0).sum::<i32>() / tags.len() as i32;
        let first = mean - gap * (tags.len() as i32 - 1) / 2;
        for (k, tag) in tags.iter_mut().enumerate() {
            tag.0 = first + gap * k as i32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::canvas::{render_rgb, svg_text};
    use crate::figures::testkit::{assert_svg_has, count_colour, svg_texts, Fixture};

    #[test]
    fn bars_points_and_baselines_are_drawn_in_metric_colours() {
        let (figure, notes) = Fixture::FULL.load("iae", load);
        let figure = figure.expect("data to draw");
        assert!(notes.iter().all(|n| !n.contains("baseline")), "{notes:?}");
        assert_eq!(figure.levels.len(), 3);
        assert_eq!(figure.levels[0].level, "loss=cosine", "paper metrics in order");
        let mse = &figure.levels[1];
        assert_eq!(mse.arms.iter().map(|a| a.source).collect::<Vec<_>>(), [HparamSource::Tuned, HparamSource::Uniform]);
        assert_eq!(mse.arms[0].trials.len(), Fixture::SEEDS);
        assert_eq!(figure.baselines.len(), 2);
        // The intervals hold their means; with three models an arm cannot differ at 5 % after Holm's correction
        // (the smallest exact p of 3 against 3 is 0.1), and the best arm is not tested against itself.
        let arms: Vec<&Arm> = figure.levels.iter().flat_map(|l| &l.arms).collect();
        for arm in &arms {
            let (lo, hi) = arm.interval.expect("three models");
            let mean = arm.trials.iter().sum::<f64>() / arm.trials.len() as f64;
            assert!(lo <= mean && mean <= hi, "{lo} {mean} {hi}");
        }
        assert_eq!(arms.iter().filter(|a| a.differs.is_none()).count(), 1);
        assert!(arms.iter().filter(|a| a.best).all(|a| a.differs.is_none()));
        assert_eq!(arms.iter().filter(|a| a.best).count(), 1);
        assert!(arms.iter().all(|a| a.differs != Some(true)));

        let (pixels, layout) = render_rgb(&figure);
        assert_eq!(layout.panels.len(), 1);
        let legend = layout.legend.expect("a legend");
        assert!(!legend.overlaps(&layout.panels[0]), "legend {legend:?} over the plot {:?}", layout.panels[0]);
        for level in ["loss=cosine", "loss=mse", "loss=smooth_l1"] {
            let colour = level_colour(level);
            let inside = count_colour(&pixels, figure.size(), layout.panels[0], colour);
            assert!(inside > 500, "{level}: only {inside} pixels of its colour in the plot");
            let tinted = count_colour(&pixels, figure.size(), layout.panels[0], tint(colour, 0.6));
            assert!(tinted > 500, "{level}: uniform bar missing ({tinted} px)");
        }

        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(
            &svg,
            &[
                "Closed-loop IAE over θ and φ (u, v), rad, by loss metric",
                "total IAE, rad",
                "loss metric of the trained models (study level)",
                "differential PID",
                "analytical NEMPC",
                "tuned per metric",
                "uniform, shared",
                "mean, 95% bootstrap CI",
                "* differs from the best bar:",
                "Holm, α = 0.05",
            ],
        );
        assert!(!svg_texts(&svg).iter().any(|t| t.ends_with(" *")), "no star without a difference");
        assert_eq!(svg_texts(&svg).iter().filter(|t| t.ends_with(" best")).count(), 1, "the best bar is named");
        let texts = svg_texts(&svg);
        for metric in ["cosine", "mse", "smooth_l1"] {
            assert!(texts.iter().any(|t| t == metric), "no x label `{metric}`");
        }
        assert!(svg.contains(r#"width="1600""#) && svg.contains(r#"height="1000""#));
    }

    #[test]
    fn without_pid_trials_the_line_is_left_out_with_a_note() {
        let (figure, notes) = (Fixture { pid: false, ..Fixture::FULL }).load("iae-nopid", load);
        let figure = figure.expect("still drawn");
        assert!(notes.iter().any(|n| n.contains("no PID baseline trial")), "{notes:?}");
        assert_eq!(figure.baselines.iter().map(|b| b.controller).collect::<Vec<_>>(), [ControllerKind::Analytical]);
        let (svg, _) = svg_text(&figure).unwrap();
        assert!(!svg.contains("differential PID"), "a PID line was drawn");
        assert!(svg.contains("analytical NEMPC"));
    }

    #[test]
    fn values_spanning_decades_get_a_log_axis_and_other_metrics_a_palette_colour() {
        let arm = |source, trials: Vec<f64>| Arm {
            source,
            models: trials.clone(),
            trials,
            failed: 0,
            interval: None,
            differs: None,
            best: false,
        };
        let figure = IaeByMetric {
            experiment: "wide".into(),
            states: vec!["theta".into()],
            levels: vec![
                Level {
                    controller: ControllerKind::Nempc,
                    level: "loss=mse".into(),
                    arms: vec![arm(HparamSource::Tuned, vec![40.0, 55.0])],
                },
                Level {
                    controller: ControllerKind::Nempc,
                    level: "loss=huber".into(),
                    arms: vec![arm(HparamSource::Tuned, vec![30.0]), arm(HparamSource::Uniform, vec![33.0, 36.0])],
                },
            ],
            baselines: vec![Baseline { controller: ControllerKind::Pid, mean: 6905.0, trials: 4 }],
        };
        let mut starred = figure.clone();
        starred.levels[0].arms[0].differs = Some(true);
        starred.levels[0].arms[0].interval = Some((38.0, 58.0));
        let texts = svg_texts(&svg_text(&starred).unwrap().0);
        assert!(texts.iter().any(|t| t == "n=2 *"), "{texts:?}");
        let (pixels, layout) = render_rgb(&figure);
        for level in ["loss=mse", "loss=huber"] {
            let n = count_colour(&pixels, figure.size(), layout.panels[0], level_colour(level));
            assert!(n > 500, "{level}: {n} pixels");
        }
        assert_ne!(level_colour("loss=huber"), level_colour("loss=mse"));
        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(
            &svg,
            &["Closed-loop IAE over θ (theta), rad", "total IAE, rad (log scale)", "differential PID: 6905", "huber"],
        );
    }

    #[test]
    fn a_controller_study_groups_bars_by_planner_and_draws_every_analytical_baseline() {
        let (figure, notes) = Fixture::PLANNERS.load("iae-planners", load);
        let figure = figure.expect("data to draw");
        assert!(notes.iter().all(|n| !n.contains("baseline")), "{notes:?}");
        // Three planners on the same models of three metrics: nine groups, never merged, by planner then metric.
        assert_eq!(figure.grouping(), Grouping::PlannersAndLevels);
        let metrics = ["cosine", "mse", "smooth_l1"];
        let expected: Vec<String> =
            ["NEMPC", "MPPI", "CEM"].iter().flat_map(|p| metrics.iter().map(move |m| format!("{p} · {m}"))).collect();
        assert_eq!(figure.group_names(), expected);
        for level in &figure.levels {
            assert_eq!(level.arms.len(), 2, "tuned and uniform");
            assert!(level.arms.iter().all(|a| a.trials.len() == Fixture::SEEDS && a.models.len() == Fixture::SEEDS));
        }
        // Each planner's bars hold its own trials: MPPI's are 1.2 times NEMPC's on the same models.
        let mean = |i: usize| figure.levels[i].arms[0].trials.iter().sum::<f64>() / Fixture::SEEDS as f64;
        let (nempc_mse, mppi_mse) = (mean(1), mean(4));
        assert!((mppi_mse - 1.2 * nempc_mse).abs() < 1e-9, "{mppi_mse} against {nempc_mse}");
        assert_eq!(figure.levels.iter().flat_map(|l| &l.arms).filter(|a| a.best).count(), 1);
        let baselines: Vec<ControllerKind> = figure.baselines.iter().map(|b| b.controller).collect();
        use ControllerKind::{Analytical, AnalyticalCem, AnalyticalMppi, Pid};
        assert_eq!(baselines, [Pid, Analytical, AnalyticalMppi, AnalyticalCem]);
        let styles: Vec<Mark> = baselines.iter().map(|&b| baseline_style(b).1).collect();
        for (i, a) in styles.iter().enumerate() {
            assert!(!styles[i + 1..].contains(a), "two baselines drawn alike: {styles:?}");
        }
        assert_eq!(figure.margin_right(), MARGIN_RIGHT_WIDE);

        let (pixels, layout) = render_rgb(&figure);
        for colour in [ANALYTICAL_MPPI, ANALYTICAL_CEM] {
            let n = count_colour(&pixels, figure.size(), layout.panels[0], colour);
            assert!(n > 100, "{colour:?}: only {n} pixels of the baseline's line");
        }
        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(
            &svg,
            &[
                "by controller and loss metric",
                "controller · loss metric of the trained models",
                "analytical MPPI: 10 over 1",
                "analytical CEM: 12 over 1",
                "analytical NEMPC: 8 over 1",
            ],
        );
        let texts = svg_texts(&svg);
        for name in expected.iter().map(String::as_str).chain(["analytical MPPI", "analytical CEM", "analytical NEMPC"])
        {
            assert!(texts.iter().any(|t| t == name), "no text `{name}`");
        }
    }

    #[test]
    fn planners_on_one_level_are_named_and_coloured_by_planner() {
        let group = |controller, trials: Vec<f64>| Level {
            controller,
            level: "loss=mse".into(),
            arms: vec![Arm {
                source: HparamSource::Tuned,
                models: trials.clone(),
                trials,
                failed: 0,
                interval: None,
                differs: None,
                best: false,
            }],
        };
        let figure = IaeByMetric {
            experiment: "planners".into(),
            states: vec!["theta".into()],
            levels: vec![
                group(ControllerKind::Nempc, vec![10.0, 12.0]),
                group(ControllerKind::Mppi, vec![14.0, 15.0]),
                group(ControllerKind::Cem, vec![20.0, 18.0]),
            ],
            baselines: vec![Baseline { controller: ControllerKind::Analytical, mean: 8.0, trials: 1 }],
        };
        assert_eq!(figure.group_names(), ["NEMPC", "MPPI", "CEM"]);
        assert_eq!(figure.margin_right(), MARGIN_RIGHT, "analytical NEMPC alone keeps its short tag");
        let (pixels, layout) = render_rgb(&figure);
        for planner in [ControllerKind::Nempc, ControllerKind::Mppi, ControllerKind::Cem] {
            let n = count_colour(&pixels, figure.size(), layout.panels[0], planner_colour(planner));
            assert!(n > 500, "{planner}: {n} pixels of its colour");
        }
        let texts = svg_texts(&svg_text(&figure).unwrap().0);
        for name in ["NEMPC", "MPPI", "CEM", "analytical", "controller, on the same trained models"] {
            assert!(texts.iter().any(|t| t == name), "no text `{name}` in {texts:?}");
        }
        assert!(texts.iter().any(|t| t.ends_with("rad, by controller")), "{texts:?}");
        // One hyperparameter source: the legend does not explain left and right bars that are not there.
        assert!(!texts.iter().any(|t| t.contains("tuned per metric") || t.contains("right bar")), "{texts:?}");
        // One planner keeps the levels' names, whichever planner it is.
        let mppi_only = IaeByMetric { levels: vec![group(ControllerKind::Mppi, vec![1.0])], ..figure };
        assert_eq!(mppi_only.group_names(), ["mse"]);
    }

    #[test]
    fn a_planner_without_its_analytical_baseline_gets_a_note() {
        let (figure, notes) = (Fixture { analytical: false, ..Fixture::PLANNERS }).load("iae-planners-bare", load);
        assert_eq!(figure.unwrap().baselines.len(), 1, "PID alone");
        for what in ["analytical NEMPC", "analytical MPPI", "analytical CEM"] {
            assert!(notes.iter().any(|n| n == &format!("no {what} baseline trial is recorded; its line is left out")));
        }
    }

    #[test]
    fn baseline_names_closer_than_a_line_move_apart_and_the_others_stay() {
        let mut tags = vec![(300, "pid"), (100, "far"), (306, "nempc"), (302, "mppi")];
        spread(&mut tags, 23);
        assert_eq!(tags, [(100, "far"), (279, "pid"), (302, "mppi"), (325, "nempc")]);
        let mut apart = vec![(10, 'a'), (40, 'b')];
        spread(&mut apart, 23);
        assert_eq!(apart, [(10, 'a'), (40, 'b')]);
        // Two clusters that spreading joins become one.
        let mut joined = vec![(100, 0), (101, 1), (130, 2), (131, 3)];
        spread(&mut joined, 23);
        let rows: Vec<i32> = joined.iter().map(|t| t.0).collect();
        assert!(rows.windows(2).all(|w| w[1] - w[0] >= 23), "{rows:?}");
    }

    #[test]
    fn no_control_trials_means_no_figure_and_a_note() {
        let (figure, notes) = Fixture::EMPTY.load("iae-empty", load);
        assert!(figure.is_none());
        assert!(notes[0].contains("no NEMPC control trial"), "{notes:?}");
    }
}
