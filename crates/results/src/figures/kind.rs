//! The figures a spec (`figures:`) or `moldy figures --only` may name: the names alone, which the spec's check
//! (in the moldy crate) knows without the drawing code.

use std::fmt;
use std::str::FromStr;

/// The figures moldy draws, in the order `render_figures` draws them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum FigureKind {
    /// Closed-loop IAE per loss metric, tuned and uniform side by side, PID and analytical lines (Figs. 5, 7).
    IaeByMetric,
    /// Commanded and achieved angles of the best model per metric against PID, and its commands (Figs. 6, 9).
    Tracking,
    /// Open-loop validation: truth against the model's rollout per state (Fig. 8).
    OpenLoop,
    /// Each study's objective per trial with the best so far, and its trials' learning curves.
    TuningHistory,
    /// Validation loss per epoch: median and min–max over seeds per configuration.
    TrainingCurves,
    /// Distribution of NEMPC's solve time per step against the control period.
    SolveTime,
    /// `tracking` of the live trials on the robot (`moldy live`).
    LiveTracking,
}

impl FigureKind {
    pub const ALL: [FigureKind; 7] = [
        FigureKind::IaeByMetric,
        FigureKind::Tracking,
        FigureKind::OpenLoop,
        FigureKind::TuningHistory,
        FigureKind::TrainingCurves,
        FigureKind::SolveTime,
        FigureKind::LiveTracking,
    ];

    /// The figure's name: its files' stem and what `FromStr` accepts.
    pub const fn name(self) -> &'static str {
        match self {
            FigureKind::IaeByMetric => "iae_by_metric",
            FigureKind::Tracking => "tracking",
            FigureKind::OpenLoop => "open_loop",
            FigureKind::TuningHistory => "tuning_history",
            FigureKind::TrainingCurves => "training_curves",
            FigureKind::SolveTime => "solve_time",
            FigureKind::LiveTracking => "live_tracking",
        }
    }
}

impl fmt::Display for FigureKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.name())
    }
}

impl FromStr for FigureKind {
    type Err = UnknownFigure;

    fn from_str(s: &str) -> Result<Self, UnknownFigure> {
        let wanted = s.trim().replace('-', "_");
        FigureKind::ALL.into_iter().find(|k| k.name() == wanted).ok_or_else(|| UnknownFigure {
            name: s.to_string(),
            known: FigureKind::ALL.map(FigureKind::name).join(", "),
        })
    }
}

/// A figure name that names no figure.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("render figure `{name}`: no such figure (known: {known})")]
pub struct UnknownFigure {
    pub name: String,
    pub known: String,
}
