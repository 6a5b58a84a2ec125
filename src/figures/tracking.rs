//! Figure `tracking` (paper Figs. 6 and 9): commanded and achieved angles over time for the best model of each
//! loss metric (its NEMPC trial with the lowest total IAE) against the differential PID baseline, one panel per state
//! of interest, and a last panel with the commands (the four pressures) of the best model overall.
//!
//! Reads the trajectories `closed_loop`, `reference` and `command` of the chosen control and baseline jobs.

use std::collections::BTreeMap;

use plotters::backend::DrawingBackend;
use plotters::chart::ChartBuilder;
use plotters::coord::Shift;
use plotters::drawing::DrawingArea;
use plotters::style::{Color, RGBColor};

use super::canvas::{
    draw_axes, draw_legend, draw_line, font, frame, legend_column, padded, with_chart, Dash, DrawResult, Figure,
    Layout, LegendEntry, Mark, PixelRect, YScale,
};
use super::error::FigureError;
use super::results::{series, signal_columns, trajectory, Results, Trial};
use super::signals::{axis_label, describe_states, display};
use super::style::{
    compare_levels, fmt_number, level_colour, metric_key, CHANNELS, LINE_PX, PANEL_TITLE_PX, PID, REFERENCE, WIDTH,
};
use crate::store::Controller;

pub(crate) const NAME: &str = "tracking";

const PANEL_HEIGHT: u32 = 340;

/// One controller's achieved trajectory, per state of interest.
#[derive(Debug, Clone, PartialEq)]
struct Track {
    label: String,
    colour: RGBColor,
    width: u32,
    /// (t, value) per state; `None` where the trajectory lacks the state.
    states: Vec<Option<Vec<(f64, f64)>>>,
}

/// The commands of one trial, per input.
#[derive(Debug, Clone, PartialEq)]
struct Commands {
    owner: String,
    inputs: Vec<String>,
    series: Vec<Vec<(f64, f64)>>,
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Tracking {
    experiment: String,
    states: Vec<String>,
    reference: Vec<Option<Vec<(f64, f64)>>>,
    tracks: Vec<Track>,
    commands: Option<Commands>,
}

/// The lowest-IAE successful trial of `trials`.
fn best<'t>(trials: impl Iterator<Item = &'t Trial>) -> Option<&'t Trial> {
    trials.filter(|t| t.ok_iae().is_some()).min_by(|a, b| a.ok_iae().unwrap().total_cmp(&b.ok_iae().unwrap()))
}

pub(crate) fn load(results: &Results<'_>, notes: &mut Vec<String>) -> Result<Option<Tracking>, FigureError> {
    let trials = results.trials()?;
    let mut by_level: BTreeMap<&str, Vec<&Trial>> = BTreeMap::new();
    for trial in trials.iter().filter(|t| t.record.controller == Controller::Nempc) {
        if let Some(model) = &trial.model {
            by_level.entry(model.record.level.as_str()).or_default().push(trial);
        }
    }
    let mut levels: Vec<(&str, &Trial)> =
        by_level.iter().filter_map(|(level, trials)| best(trials.iter().copied()).map(|t| (*level, t))).collect();
    levels.sort_by(|a, b| compare_levels(a.0, b.0));
    let pid = best(trials.iter().filter(|t| t.record.controller == Controller::Pid));
    if pid.is_none() {
        notes.push("no successful PID baseline trial is recorded; the PID line is left out".to_string());
    }
    let states = levels
        .first()
        .map(|(_, t)| t.record.states.clone())
        .or_else(|| pid.map(|t| t.record.states.clone()))
        .unwrap_or_default();
    if states.is_empty() {
        notes.push("no successful control trial names its states of interest; nothing to draw".to_string());
        return Ok(None);
    }

    let mut tracks = vec![];
    let mut reference = None;
    let mut candidates: Vec<(String, RGBColor, u32, &Trial)> = levels
        .iter()
        .map(|(level, trial)| {
            let model = trial.model.as_ref().expect("NEMPC trials here have models");
            let label = format!(
                "{}: best model (seed {}, {}, IAE {})",
                metric_key(level),
                model.record.seed,
                model.record.hparam_source,
                fmt_number(trial.ok_iae().unwrap_or(f64::NAN))
            );
            (label, level_colour(level), LINE_PX, *trial)
        })
        .collect();
    if let Some(pid) = pid {
        let label = format!("differential PID (IAE {})", fmt_number(pid.ok_iae().unwrap_or(f64::NAN)));
        candidates.push((label, PID, LINE_PX, pid));
    }
    for (label, colour, width, trial) in candidates {
        let dt = trial.record.dt;
        let Some(closed) = results.trajectory(&trial.job, trajectory::CLOSED_LOOP)? else {
            notes.push(format!("control job `{}` has no `{}` trajectory; left out", trial.job, trajectory::CLOSED_LOOP));
            continue;
        };
        let per_state: Vec<Option<Vec<(f64, f64)>>> = states.iter().map(|s| series(&closed, s, dt)).collect();
        for (state, values) in states.iter().zip(&per_state) {
            if values.is_none() {
                notes.push(format!("`{}` of job `{}` has no column `{state}`", trajectory::CLOSED_LOOP, trial.job));
            }
        }
        if reference.is_none() {
            if let Some(r) = results.trajectory(&trial.job, trajectory::REFERENCE)? {
                reference = Some(states.iter().map(|s| series(&r, s, dt)).collect::<Vec<_>>());
            }
        }
        tracks.push(Track { label, colour, width, states: per_state });
    }
    if tracks.is_empty() {
        notes.push(format!(
            "no control trial has a `{}` trajectory (with `{}` and `{}`); nothing to draw",
            trajectory::CLOSED_LOOP,
            trajectory::REFERENCE,
            trajectory::COMMAND
        ));
        return Ok(None);
    }
    if reference.is_none() {
        notes.push(format!("no `{}` trajectory is recorded; the commanded angles are left out", trajectory::REFERENCE));
    }

    let overall = levels.iter().map(|(_, t)| *t).min_by(|a, b| a.ok_iae().unwrap().total_cmp(&b.ok_iae().unwrap()));
    let mut commands = None;
    if let Some(trial) = overall {
        match results.trajectory(&trial.job, trajectory::COMMAND)? {
            Some(c) => {
                let inputs = signal_columns(&c);
                let series = inputs.iter().filter_map(|i| series(&c, i, trial.record.dt)).collect();
                let model = trial.model.as_ref().expect("NEMPC trials here have models");
                let owner = format!(
                    "{} model, seed {} ({})",
                    metric_key(&model.record.level),
                    model.record.seed,
                    model.record.hparam_source
                );
                commands = Some(Commands { owner, inputs, series });
            }
            None => notes.push(format!(
                "the best model's control job `{}` has no `{}` trajectory; the command panel is left out",
                trial.job,
                trajectory::COMMAND
            )),
        }
    }
    Ok(Some(Tracking {
        experiment: results.experiment.clone(),
        states,
        reference: reference.unwrap_or_default(),
        tracks,
        commands,
    }))
}

impl Tracking {
    fn panels(&self) -> usize {
        self.states.len() + usize::from(self.commands.is_some())
    }

    fn time_range(&self) -> (f64, f64) {
        let times = self
            .tracks
            .iter()
            .flat_map(|t| t.states.iter().flatten())
            .chain(self.reference.iter().flatten())
            .chain(self.commands.iter().flat_map(|c| &c.series))
            .flat_map(|s| s.iter().map(|p| p.0));
        let (lo, hi) = padded(times);
        (lo.max(0.0), hi)
    }

    fn legend(&self) -> Vec<LegendEntry> {
        let mut entries = vec![LegendEntry::new("Angles (upper panels)", Mark::Heading)];
        if !self.reference.is_empty() {
            entries.push(LegendEntry::new("commanded", Mark::Line { colour: REFERENCE, width: 2, dash: Dash::Dashed }));
        }
        for track in &self.tracks {
            entries.push(LegendEntry::new(
                track.label.clone(),
                Mark::Line { colour: track.colour, width: track.width, dash: Dash::Solid },
            ));
        }
        if let Some(commands) = &self.commands {
            entries.push(LegendEntry::new(format!("Commands of the {}", commands.owner), Mark::Heading));
            for (k, input) in commands.inputs.iter().enumerate() {
                let (colour, dash) = channel_style(k);
                entries.push(LegendEntry::new(display(input), Mark::Line { colour, width: 2, dash }));
            }
        }
        entries
    }
}

/// Colour and dash of command channel `k` (past the sixth, the styles repeat dotted).
fn channel_style(k: usize) -> (RGBColor, Dash) {
    let (colour, dashed) = CHANNELS[k % CHANNELS.len()];
    let dash = match (k >= CHANNELS.len(), dashed) {
        (true, _) => Dash::Dotted,
        (false, true) => Dash::Dashed,
        (false, false) => Dash::Solid,
    };
    (colour, dash)
}

impl Figure for Tracking {
    fn name(&self) -> &'static str {
        NAME
    }

    fn size(&self) -> (u32, u32) {
        (WIDTH, 120 + PANEL_HEIGHT * self.panels() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<Layout>
    where
        DB::ErrorType: 'static,
    {
        let title = format!("Tracking of {}: best model per loss metric against differential PID", describe_states(&self.states));
        let subtitle = format!("experiment {} · best model = its NEMPC trial with the lowest total IAE", self.experiment);
        let body = frame(root, &title, Some(&subtitle))?;
        let (plots, legend_area) = legend_column(&body);
        let legend = draw_legend(&legend_area, &self.legend())?;
        let areas = plots.split_evenly((self.panels(), 1));
        let time = self.time_range();
        let mut panels = vec![];
        for (i, state) in self.states.iter().enumerate() {
            // PID (last of the tracks) first, under the models; the dashed command on top of everything.
            let mut lines: Vec<(Vec<(f64, f64)>, RGBColor, u32, Dash)> = vec![];
            for track in self.tracks.iter().rev() {
                if let Some(Some(s)) = track.states.get(i) {
                    lines.push((s.clone(), track.colour, track.width, Dash::Solid));
                }
            }
            if let Some(Some(r)) = self.reference.get(i) {
                lines.push((r.clone(), REFERENCE, 2, Dash::Dashed));
            }
            panels.push(draw_panel(&areas[i], &display(state), &axis_label(state), time, &lines)?);
        }
        if let Some(commands) = &self.commands {
            let lines: Vec<(Vec<(f64, f64)>, RGBColor, u32, Dash)> = commands
                .series
                .iter()
                .enumerate()
                .map(|(k, s)| {
                    let (colour, dash) = channel_style(k);
                    (s.clone(), colour, 2, dash)
                })
                .collect();
            let y_desc = commands.inputs.first().map_or_else(|| "command".to_string(), |i| {
                let unit = super::signals::unit_of(i).unwrap_or_else(|| "unit not recorded".into());
                format!("command, {unit}")
            });
            let caption = format!("Commands of the {}", commands.owner);
            panels.push(draw_panel(&areas[self.states.len()], &caption, &y_desc, time, &lines)?);
        }
        Ok(Layout { panels, legend })
    }
}

/// One time panel with `lines` drawn in order (later on top).
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    y_desc: &str,
    time: (f64, f64),
    lines: &[(Vec<(f64, f64)>, RGBColor, u32, Dash)],
) -> DrawResult<PixelRect>
where
    DB::ErrorType: 'static,
{
    let values: Vec<f64> = lines.iter().flat_map(|(s, ..)| s.iter().map(|p| p.1)).collect();
    let (lo, hi) = padded(values);
    let pad = (hi - lo) * 0.04;
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(caption, font(PANEL_TITLE_PX))
        .margin(10)
        .margin_right(24)
        .x_label_area_size(62)
        .y_label_area_size(105);
    with_chart!(builder, time.0..time.1, YScale::Linear(lo - pad, hi + pad), |chart| {
        draw_axes(&mut chart, "time, s", y_desc)?;
        for (points, colour, width, dash) in lines {
            draw_line(&mut chart, points, colour.stroke_width(*width), *dash)?;
        }
        Ok(PixelRect::of(chart.plotting_area()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::canvas::{render_rgb, svg_text};
    use crate::figures::testkit::{assert_svg_has, count_colour, Fixture};

    #[test]
    fn best_models_pid_and_commands_are_drawn() {
        let fixture = Fixture::build("tracking", Fixture::FULL);
        let store = fixture.reader();
        let results = Results::new(&store, Fixture::EXPERIMENT).unwrap();
        let mut notes = vec![];
        let figure = load(&results, &mut notes).unwrap().expect("data to draw");
        assert!(notes.is_empty(), "{notes:?}");
        assert_eq!(figure.states, ["u", "v"]);
        // Three metrics and PID; the best of each metric is its tuned seed 0.
        assert_eq!(figure.tracks.len(), 4);
        assert!(figure.tracks[0].label.starts_with("cosine: best model (seed 0, tuned"), "{}", figure.tracks[0].label);
        let commands = figure.commands.as_ref().expect("commands of the best model");
        assert_eq!(commands.inputs, Fixture::INPUTS);
        assert!(commands.owner.starts_with("smooth_l1 model, seed 0"), "{}", commands.owner);

        let (pixels, layout) = render_rgb(&figure);
        assert_eq!(layout.panels.len(), 3);
        assert_eq!(figure.size(), (WIDTH, 120 + 3 * PANEL_HEIGHT));
        let legend = layout.legend.unwrap();
        for (i, panel) in layout.panels.iter().enumerate() {
            assert!(!legend.overlaps(panel), "legend over panel {i}");
        }
        for level in Fixture::LEVELS {
            for panel in &layout.panels[..2] {
                let n = count_colour(&pixels, figure.size(), *panel, level_colour(level));
                assert!(n > 200, "{level}: {n} pixels of its colour in a state panel");
            }
        }
        assert!(count_colour(&pixels, figure.size(), layout.panels[0], PID) > 200, "no PID line");
        assert!(count_colour(&pixels, figure.size(), layout.panels[2], CHANNELS[2].0) > 200, "no p2_cmd line");

        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(&svg, &["Tracking of θ and φ (u, v)", "θ (u), rad", "φ (v), rad", "time, s", "command, kPa", "commanded",
            "differential PID (IAE 90)", "p3_cmd", "mse: best model"]);
    }

    #[test]
    fn without_trajectories_there_is_no_figure_and_the_note_names_them() {
        let fixture = Fixture::build("tracking-bare", Fixture { trajectories: false, ..Fixture::FULL });
        let store = fixture.reader();
        let results = Results::new(&store, Fixture::EXPERIMENT).unwrap();
        let mut notes = vec![];
        assert!(load(&results, &mut notes).unwrap().is_none());
        assert!(notes.last().unwrap().contains("`closed_loop` trajectory"), "{notes:?}");
    }

    #[test]
    fn without_pid_the_models_are_still_drawn() {
        let fixture = Fixture::build("tracking-nopid", Fixture { pid: false, ..Fixture::FULL });
        let store = fixture.reader();
        let results = Results::new(&store, Fixture::EXPERIMENT).unwrap();
        let mut notes = vec![];
        let figure = load(&results, &mut notes).unwrap().unwrap();
        assert_eq!(figure.tracks.len(), 3);
        assert!(notes.iter().any(|n| n.contains("PID")), "{notes:?}");
        let (svg, _) = svg_text(&figure).unwrap();
        assert!(!svg.contains("differential PID ("));
    }
}
