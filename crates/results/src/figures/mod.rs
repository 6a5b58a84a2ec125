//! The paper's figures, rendered with plotters from the results database alone.
//!
//! `render_figures` opens the database read-only and draws an experiment's figures, each as PNG and SVG:
//! `iae_by_metric` (Figs. 5, 7), `tracking` (Figs. 6, 9), `open_loop` (Fig. 8), `tuning_history`,
//! `training_curves` and `solve_time`. Text uses the bundled DejaVu Sans, never a system font. What a figure needs
//! from the pipeline beyond the tables is named in `trajectory`; a missing piece is left out with a note.

mod canvas;
mod error;
mod iae_by_metric;
mod kind;
mod open_loop;
mod render;
mod results;
mod signals;
mod solve_time;
mod style;
#[cfg(test)]
pub(crate) mod testkit;
mod tracking;
mod training_curves;
mod tuning_history;

pub use error::FigureError;
pub use kind::{FigureKind, UnknownFigure};
pub use render::{
    render_figures, render_from_store, svg_from_store, FigureNote, FigureReport, RenderedFigure, SvgFigures,
};
pub use results::trajectory;
