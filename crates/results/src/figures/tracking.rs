//! Figure `tracking` (paper Figs. 6 and 9): commanded and achieved angles over time for the best model of each
//! loss metric (its NEMPC trial with the lowest total IAE) against the differential PID baseline, one panel per state
//! of interest, and a last panel with the commands (the four pressures) of the best model overall.
//!
//! In a controller study (more than one planner, NEMPC, MPPI or CEM, on the models) the tracks are instead the best
//! trial of each planner, over all its models. Reads the `tracking` trajectory of the chosen control and baseline
//! jobs.

use std::collections::{BTreeMap, BTreeSet};

use plotters::backend::DrawingBackend;
use plotters::chart::ChartBuilder;
use plotters::coord::Shift;
use plotters::drawing::DrawingArea;
use plotters::style::{Color, RGBColor};

use super::canvas::{
    caption_font, draw_axes, draw_legend, draw_line, frame, legend_column, padded, with_chart, Dash, DrawResult,
    Figure, Layout, LegendEntry, Mark, PixelRect, YScale,
};
use super::error::FigureError;
use super::results::{series, signal_columns, trajectory, ControlTrial, Results};
use super::signals::{axis_label, describe_states, display, parse_column};
use super::style::{
    compare_levels, controller_label, fmt_number, level_colour, planner_colour, CHANNELS, LINE_PX, PID, REFERENCE,
    WIDTH,
};
use crate::store::ControllerKind;

pub(crate) const NAME: &str = super::kind::FigureKind::Tracking.name();
/// The same figure of the live trials (`moldy live`) alone.
pub(crate) const LIVE_NAME: &str = super::kind::FigureKind::LiveTracking.name();

const PANEL_HEIGHT: u32 = 340;

/// A line of a panel: (t, value) points, colour, width and dash.
type Line = (Vec<(f64, f64)>, RGBColor, u32, Dash);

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
    /// Of the live trials on the robot, not the simulated ones.
    live: bool,
    /// A controller study: the tracks are the planners' best trials, not each level's.
    study: bool,
}

/// The lowest-IAE successful trial of `trials`.
fn best<'t>(trials: impl Iterator<Item = &'t ControlTrial>) -> Option<&'t ControlTrial> {
    trials.filter(|t| t.ok_iae().is_some()).min_by(|a, b| a.ok_iae().unwrap().total_cmp(&b.ok_iae().unwrap()))
}

pub(crate) fn load(results: &Results<'_>, notes: &mut Vec<String>) -> Result<Option<Tracking>, FigureError> {
    load_trials(results, notes, false)
}

/// The figure of the live trials: the best live NEMPC trial per level against the best live PID trial.
pub(crate) fn load_live(results: &Results<'_>, notes: &mut Vec<String>) -> Result<Option<Tracking>, FigureError> {
    load_trials(results, notes, true)
}

fn load_trials(results: &Results<'_>, notes: &mut Vec<String>, live: bool) -> Result<Option<Tracking>, FigureError> {
    // Live trials (jobs `live/…`) and simulated ones answer different questions: one figure each.
    let trials: Vec<ControlTrial> =
        results.trials()?.iter().filter(|t| t.job.starts_with("live/") == live).cloned().collect();
    let trials = trials.as_slice();
    let planned = || trials.iter().filter(|t| t.record.controller.on_learned_model() && t.model.is_some());
    let planners: BTreeSet<ControllerKind> = planned().map(|t| t.record.controller).collect();
    let study = planners.len() > 1;
    // (what the label calls the pick, its colour, its trial): each level's best trial, or each planner's.
    let mut picks: Vec<(String, RGBColor, &ControlTrial)> = vec![];
    if study {
        for &planner in &planners {
            if let Some(trial) = best(planned().filter(|t| t.record.controller == planner)) {
                picks.push((format!("best {}", controller_label(planner)), planner_colour(planner), trial));
            }
        }
    } else {
        let mut by_level: BTreeMap<&str, Vec<&ControlTrial>> = BTreeMap::new();
        for trial in planned() {
            if let Some(model) = &trial.model {
                by_level.entry(model.record.level.as_str()).or_default().push(trial);
            }
        }
        let mut levels: Vec<(&str, &ControlTrial)> =
            by_level.iter().filter_map(|(level, trials)| best(trials.iter().copied()).map(|t| (*level, t))).collect();
        levels.sort_by(|a, b| compare_levels(a.0, b.0));
        picks = levels.into_iter().map(|(level, t)| ("best model".to_string(), level_colour(level), t)).collect();
    }
    let pid = best(trials.iter().filter(|t| t.record.controller == ControllerKind::Pid));
    if pid.is_none() {
        notes.push("no successful PID baseline trial is recorded; the PID line is left out".to_string());
    }
    let states = picks
        .first()
        .map(|(_, _, t)| t.record.states.clone())
        .or_else(|| pid.map(|t| t.record.states.clone()))
        .unwrap_or_default();
    if states.is_empty() {
        notes.push("no successful control trial names its states of interest; nothing to draw".to_string());
        return Ok(None);
    }

    let mut tracks = vec![];
    let mut reference = None;
    // The best pick overall (lowest IAE), whose commands the last panel shows.
    let overall =
        (0..picks.len()).min_by(|&a, &b| picks[a].2.ok_iae().unwrap().total_cmp(&picks[b].2.ok_iae().unwrap()));
    let mut candidates: Vec<(String, RGBColor, u32, &ControlTrial)> = picks
        .iter()
        .map(|(what, colour, trial)| {
            let model = trial.model.as_ref().expect("planner trials here have models");
            let label = format!(
                "{what}: {}, IAE {}",
                results.member_label(model)?,
                fmt_number(trial.ok_iae().unwrap_or(f64::NAN))
            );
            Ok((label, *colour, LINE_PX, *trial))
        })
        .collect::<Result<_, FigureError>>()?;
    if let Some(pid) = pid {
        let label = format!("differential PID (IAE {})", fmt_number(pid.ok_iae().unwrap_or(f64::NAN)));
        candidates.push((label, PID, LINE_PX, pid));
    }
    let mut best_tracking = None;
    for (k, (label, colour, width, trial)) in candidates.into_iter().enumerate() {
        let dt = trial.record.dt;
        let Some(recorded) = results.trajectory(&trial.job, trajectory::TRACKING)? else {
            notes.push(format!("control job `{}` has no `{}` trajectory; left out", trial.job, trajectory::TRACKING));
            continue;
        };
        let per_state: Vec<Option<Vec<(f64, f64)>>> = states.iter().map(|s| series(&recorded, s, dt)).collect();
        for (state, values) in states.iter().zip(&per_state) {
            if values.is_none() {
                notes.push(format!("`{}` of job `{}` has no column `{state}`", trajectory::TRACKING, trial.job));
            }
        }
        if reference.is_none() {
            let desired: Vec<Option<Vec<(f64, f64)>>> =
                states.iter().map(|s| series(&recorded, &trajectory::reference_of(s), dt)).collect();
            if desired.iter().any(Option::is_some) {
                reference = Some(desired);
            }
        }
        if Some(k) == overall {
            best_tracking = Some((trial, recorded));
        }
        tracks.push(Track { label, colour, width, states: per_state });
    }
    if tracks.is_empty() {
        notes.push(format!(
            "no control trial has a `{}` trajectory (time, states, <state>_ref, inputs, solve_seconds); nothing to draw",
            trajectory::TRACKING
        ));
        return Ok(None);
    }
    if reference.is_none() {
        notes.push(format!(
            "no `{}` trajectory has `<state>_ref` columns; the commanded values are left out",
            trajectory::TRACKING
        ));
    }

    // The commands: every column of the best model's trajectory that is not time, a state, a reference or the
    // solve time.
    let mut commands = None;
    if let Some((trial, recorded)) = best_tracking {
        let inputs: Vec<String> = signal_columns(&recorded)
            .into_iter()
            .filter(|c| {
                let name = parse_column(c).0;
                name != trajectory::SOLVE_SECONDS
                    && !name.ends_with(trajectory::REFERENCE_SUFFIX)
                    && !states.iter().any(|s| parse_column(s).0 == name)
            })
            .collect();
        let model = trial.model.as_ref().expect("planner trials here have models");
        if inputs.is_empty() {
            notes.push(format!("the best model's `{}` trajectory records no commands", trajectory::TRACKING));
        } else {
            let series = inputs.iter().filter_map(|i| series(&recorded, i, trial.record.dt)).collect();
            // In a controller study every planner ran on the same models: the owner names its planner too.
            let owner = if study {
                format!("{} on {}", controller_label(trial.record.controller), results.member_label(model)?)
            } else {
                results.member_label(model)?
            };
            commands = Some(Commands { owner, inputs, series });
        }
    }
    Ok(Some(Tracking {
        experiment: results.experiment.clone(),
        live,
        study,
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
        let mut entries = vec![LegendEntry::new("Tracked states (upper panels)", Mark::Heading)];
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
            entries.push(LegendEntry::new(format!("Commands of {}", commands.owner), Mark::Heading));
            for (k, input) in commands.inputs.iter().enumerate() {
                let (colour, dash) = channel_style(k);
                entries.push(LegendEntry::new(display(input), Mark::Line { colour, width: 2, dash }));
            }
        }
        entries
    }
}

/// Colour and dash of command channel `k` (the styles repeat past the sixth).
fn channel_style(k: usize) -> (RGBColor, Dash) {
    let (colour, dotted) = CHANNELS[k % CHANNELS.len()];
    (colour, if dotted { Dash::Dotted } else { Dash::Solid })
}

impl Figure for Tracking {
    fn name(&self) -> &'static str {
        if self.live {
            LIVE_NAME
        } else {
            NAME
        }
    }

    fn size(&self) -> (u32, u32) {
        (WIDTH, 120 + PANEL_HEIGHT * self.panels() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<Layout>
    where
        DB::ErrorType: 'static,
    {
        let title = if self.live {
            format!("Live tracking of {} on the robot: NEMPC against differential PID", describe_states(&self.states))
        } else if self.study {
            format!(
                "Tracking of {}: best trial of each planner against differential PID",
                describe_states(&self.states)
            )
        } else {
            format!(
                "Tracking of {}: best model per loss metric against differential PID",
                describe_states(&self.states)
            )
        };
        let live = if self.live { "live " } else { "" };
        let subtitle = if self.study {
            format!("experiment {} · best = the planner's {live}trial with the lowest total IAE", self.experiment)
        } else {
            format!("experiment {} · best model = its {live}NEMPC trial with the lowest total IAE", self.experiment)
        };
        let body = frame(root, &title, Some(&subtitle))?;
        let (plots, legend_area) = legend_column(&body);
        let legend = draw_legend(&legend_area, &self.legend())?;
        let areas = plots.split_evenly((self.panels(), 1));
        let time = self.time_range();
        let mut panels = vec![];
        for (i, state) in self.states.iter().enumerate() {
            // PID (last of the tracks) first, under the models; the dashed command on top of everything.
            let mut lines: Vec<Line> = vec![];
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
            let lines: Vec<Line> = commands
                .series
                .iter()
                .enumerate()
                .map(|(k, s)| {
                    let (colour, dash) = channel_style(k);
                    (s.clone(), colour, 2, dash)
                })
                .collect();
            let y_desc = commands.inputs.first().map_or_else(
                || "command".to_string(),
                |i| {
                    let unit = super::signals::unit_of(i).unwrap_or_else(|| "unit not recorded".into());
                    format!("command, {unit}")
                },
            );
            let caption = format!("Commands of {}", commands.owner);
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
    lines: &[Line],
) -> DrawResult<PixelRect>
where
    DB::ErrorType: 'static,
{
    let values: Vec<f64> = lines.iter().flat_map(|(s, ..)| s.iter().map(|p| p.1)).collect();
    let (lo, hi) = padded(values);
    let pad = (hi - lo) * 0.04;
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(caption, caption_font(area, caption)?)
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
        let (figure, notes) = Fixture::FULL.load("tracking", load);
        let figure = figure.expect("data to draw");
        assert!(notes.is_empty(), "{notes:?}");
        assert_eq!(figure.states, ["u", "v"]);
        // Three metrics and PID; the best of each metric is its tuned seed 0.
        assert_eq!(figure.tracks.len(), 4);
        assert_eq!(figure.tracks[0].label, "best model: cosine, tuned, seed-00 of 3, IAE 60");
        let commands = figure.commands.as_ref().expect("commands of the best model");
        assert_eq!(commands.inputs, Fixture::INPUTS);
        assert_eq!(commands.owner, "smooth_l1, tuned, seed-00 of 3");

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
        assert_svg_has(
            &svg,
            &[
                "Tracking of θ and φ (u, v)",
                "θ (u), rad",
                "φ (v), rad",
                "time, s",
                "command, kPa",
                "commanded",
                "differential PID (IAE 90)",
                "p3_cmd",
                "best model: mse, tuned,",
            ],
        );
    }

    #[test]
    fn a_controller_study_tracks_the_best_trial_of_each_planner() {
        let (figure, notes) = Fixture::PLANNERS.load("tracking-planners", load);
        let figure = figure.expect("data to draw");
        assert!(notes.is_empty(), "{notes:?}");
        // The best model of every planner is smooth_l1's tuned seed 0 (NEMPC 15, MPPI 1.2 and CEM 1.5 times that).
        let labels: Vec<&str> = figure.tracks.iter().map(|t| t.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "best NEMPC: smooth_l1, tuned, seed-00 of 3, IAE 15",
                "best MPPI: smooth_l1, tuned, seed-00 of 3, IAE 18",
                "best CEM: smooth_l1, tuned, seed-00 of 3, IAE 22.5",
                "differential PID (IAE 90)",
            ]
        );
        assert_eq!(figure.commands.as_ref().expect("commands").owner, "NEMPC on smooth_l1, tuned, seed-00 of 3");
        let (pixels, layout) = render_rgb(&figure);
        for planner in [ControllerKind::Nempc, ControllerKind::Mppi, ControllerKind::Cem] {
            let n = count_colour(&pixels, figure.size(), layout.panels[0], planner_colour(planner));
            assert!(n > 200, "{planner}: {n} pixels of its colour");
        }
        let (svg, _) = svg_text(&figure).unwrap();
        assert_svg_has(&svg, &["best trial of each planner against differential PID", "best CEM: smooth_l1"]);
    }

    #[test]
    fn without_trajectories_there_is_no_figure_and_the_note_names_them() {
        let (figure, notes) = (Fixture { trajectories: false, ..Fixture::FULL }).load("tracking-bare", load);
        assert!(figure.is_none());
        assert!(notes.last().unwrap().contains("`tracking` trajectory"), "{notes:?}");
    }

    #[test]
    fn without_pid_the_models_are_still_drawn() {
        let (figure, notes) = (Fixture { pid: false, ..Fixture::FULL }).load("tracking-nopid", load);
        let figure = figure.unwrap();
        assert_eq!(figure.tracks.len(), 3);
        assert!(notes.iter().any(|n| n.contains("PID")), "{notes:?}");
        let (svg, _) = svg_text(&figure).unwrap();
        assert!(!svg.contains("differential PID ("));
    }
}
