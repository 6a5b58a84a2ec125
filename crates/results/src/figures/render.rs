//! Rendering an experiment's figures: all of them or some by name, each as `<name>.png` and `<name>.svg` in the
//! output directory, or as SVG text in memory for the dashboard. A figure whose data is missing is skipped, and an element left out of a drawn figure (no PID
//! trial, no trajectory) is named; both end up in the report's notes, never as an error.

use std::fmt;
use std::path::{Path, PathBuf};

use super::canvas::{svg_text, write_png, write_svg, Figure};
use super::error::FigureError;
use super::kind::FigureKind;
use super::results::Results;
use super::{iae_by_metric, open_loop, solve_time, tracking, training_curves, tuning_history};
use crate::store::Store;

/// A figure that was drawn, and its two files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RenderedFigure {
    pub kind: FigureKind,
    pub png: PathBuf,
    pub svg: PathBuf,
}

/// Something left out: a whole figure (`skipped`) or an element of one, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FigureNote {
    pub figure: FigureKind,
    pub message: String,
}

/// What `render_figures` did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FigureReport {
    pub experiment: String,
    pub out_dir: PathBuf,
    pub rendered: Vec<RenderedFigure>,
    /// Figures asked for whose data is missing; their notes say what is.
    pub skipped: Vec<FigureKind>,
    pub notes: Vec<FigureNote>,
}

impl FigureReport {
    /// Every file written, PNG then SVG of each figure.
    pub fn files(&self) -> Vec<&Path> {
        self.rendered.iter().flat_map(|r| [r.png.as_path(), r.svg.as_path()]).collect()
    }
}

impl fmt::Display for FigureReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "figures of experiment `{}` in {}: {} drawn, {} skipped",
            self.experiment,
            self.out_dir.display(),
            self.rendered.len(),
            self.skipped.len()
        )?;
        for r in &self.rendered {
            writeln!(f, "  {:<16} {} (+ .svg)", r.kind.name(), r.png.display())?;
        }
        for kind in &self.skipped {
            writeln!(f, "  {:<16} not drawn", kind.name())?;
        }
        for note in &self.notes {
            writeln!(f, "  note: {}: {}", note.figure, note.message)?;
        }
        Ok(())
    }
}

/// Renders the figures `which` (`FigureKind::ALL` for every one) of `experiment` from the results database
/// `store_path`, opened read-only, into `out_dir` (created if needed).
pub fn render_figures(
    store_path: &Path,
    experiment: &str,
    out_dir: &Path,
    which: &[FigureKind],
) -> Result<FigureReport, FigureError> {
    let store = Store::open_read_only(store_path)?;
    render_from_store(&store, experiment, out_dir, which)
}

/// `render_figures` on an open store (a reader; nothing is written to the database).
pub fn render_from_store(
    store: &Store,
    experiment: &str,
    out_dir: &Path,
    which: &[FigureKind],
) -> Result<FigureReport, FigureError> {
    let results = Results::new(store, experiment)?;
    std::fs::create_dir_all(out_dir).map_err(|source| FigureError::CreateDir { dir: out_dir.to_path_buf(), source })?;
    let mut kinds = which.to_vec();
    kinds.sort();
    kinds.dedup();
    let mut report = FigureReport {
        experiment: experiment.to_string(),
        out_dir: out_dir.to_path_buf(),
        rendered: vec![],
        skipped: vec![],
        notes: vec![],
    };
    for kind in kinds {
        let mut notes = vec![];
        match load(&results, kind, &mut notes, &mut Files(out_dir))? {
            Some((png, svg)) => report.rendered.push(RenderedFigure { kind, png, svg }),
            None => report.skipped.push(kind),
        }
        report.notes.extend(notes.into_iter().map(|message| FigureNote { figure: kind, message }));
    }
    Ok(report)
}

/// Figures `which` of `experiment` drawn as SVG documents in memory (the dashboard's pages): nothing is written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SvgFigures {
    pub svgs: Vec<(FigureKind, String)>,
    /// Figures asked for whose data is missing; their notes say what is.
    pub skipped: Vec<FigureKind>,
    pub notes: Vec<FigureNote>,
}

/// `render_from_store`'s figures as SVG text, without files (and without the PNGs).
pub fn svg_from_store(store: &Store, experiment: &str, which: &[FigureKind]) -> Result<SvgFigures, FigureError> {
    let results = Results::new(store, experiment)?;
    let mut kinds = which.to_vec();
    kinds.sort();
    kinds.dedup();
    let mut out = SvgFigures { svgs: vec![], skipped: vec![], notes: vec![] };
    for kind in kinds {
        let mut notes = vec![];
        match load(&results, kind, &mut notes, &mut Texts)? {
            Some(svg) => out.svgs.push((kind, svg)),
            None => out.skipped.push(kind),
        }
        out.notes.extend(notes.into_iter().map(|message| FigureNote { figure: kind, message }));
    }
    Ok(out)
}

/// Where a loaded figure goes: files, or text in memory.
trait Sink {
    type Out;
    fn take<F: Figure>(&mut self, figure: F) -> Result<Self::Out, FigureError>;
}

/// Writes a figure's PNG and SVG into a directory.
struct Files<'a>(&'a Path);

impl Sink for Files<'_> {
    type Out = (PathBuf, PathBuf);
    fn take<F: Figure>(&mut self, figure: F) -> Result<(PathBuf, PathBuf), FigureError> {
        let png = self.0.join(format!("{}.png", figure.name()));
        let svg = self.0.join(format!("{}.svg", figure.name()));
        write_png(&figure, &png)?;
        write_svg(&figure, &svg)?;
        Ok((png, svg))
    }
}

/// Draws a figure's SVG document into a string.
struct Texts;

impl Sink for Texts {
    type Out = String;
    fn take<F: Figure>(&mut self, figure: F) -> Result<String, FigureError> {
        let (text, _) = svg_text(&figure).map_err(|reason| FigureError::Draw {
            figure: figure.name(),
            file: PathBuf::from(format!("{}.svg", figure.name())),
            reason,
        })?;
        Ok(text)
    }
}

/// Loads figure `kind` from `results` and hands it to `sink`: `None` when its data is missing (`notes` say why).
fn load<S: Sink>(
    results: &Results<'_>,
    kind: FigureKind,
    notes: &mut Vec<String>,
    sink: &mut S,
) -> Result<Option<S::Out>, FigureError> {
    fn give<F: Figure, S: Sink>(figure: Option<F>, sink: &mut S) -> Result<Option<S::Out>, FigureError> {
        figure.map(|f| sink.take(f)).transpose()
    }
    match kind {
        FigureKind::IaeByMetric => give(iae_by_metric::load(results, notes)?, sink),
        FigureKind::Tracking => give(tracking::load(results, notes)?, sink),
        FigureKind::OpenLoop => give(open_loop::load(results, notes)?, sink),
        FigureKind::TuningHistory => give(tuning_history::load(results, notes)?, sink),
        FigureKind::TrainingCurves => give(training_curves::load(results, notes)?, sink),
        FigureKind::SolveTime => give(solve_time::load(results, notes)?, sink),
        FigureKind::LiveTracking => give(tracking::load_live(results, notes)?, sink),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::testkit::{png_size, Fixture, TempDir};

    #[test]
    fn every_figure_is_written_as_png_and_svg() {
        let fixture = Fixture::build("render", Fixture { live: true, ..Fixture::FULL });
        let out = TempDir::new("render-out");
        let dir = out.0.join("figures/study");
        let report = render_figures(&fixture.db, Fixture::EXPERIMENT, &dir, &FigureKind::ALL).unwrap();
        assert!(report.skipped.is_empty(), "{report}");
        assert!(report.notes.is_empty(), "{report}");
        assert_eq!(report.rendered.iter().map(|r| r.kind).collect::<Vec<_>>(), FigureKind::ALL);
        assert_eq!(report.files().len(), 14);
        for r in &report.rendered {
            assert_eq!(r.png, dir.join(format!("{}.png", r.kind)));
            let (w, h) = png_size(&r.png);
            assert_eq!(w, super::super::style::WIDTH, "{}", r.png.display());
            assert!(h >= 500, "{}: {h} px high", r.png.display());
            let svg = std::fs::read_to_string(&r.svg).unwrap();
            assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{}", r.svg.display());
            assert!(svg.contains(&format!(r#"height="{h}""#)), "{} and its PNG differ in size", r.svg.display());
            assert!(svg.contains("experiment study"));
        }
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("partial"))
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
        let text = report.to_string();
        assert!(text.starts_with("figures of experiment `study`"), "{text}");
    }

    #[test]
    fn some_figures_by_name_and_missing_pieces_as_notes() {
        let fixture = Fixture::build("render-some", Fixture { tuning: false, pid: false, ..Fixture::FULL });
        let out = TempDir::new("render-some-out");
        let which: Vec<FigureKind> =
            ["tuning_history", "iae-by-metric", "iae_by_metric"].iter().map(|s| s.parse().unwrap()).collect();
        let report = render_figures(&fixture.db, Fixture::EXPERIMENT, &out.0, &which).unwrap();
        assert_eq!(report.rendered.len(), 1);
        assert_eq!(report.rendered[0].kind, FigureKind::IaeByMetric);
        assert_eq!(report.skipped, [FigureKind::TuningHistory]);
        let notes: Vec<(FigureKind, &str)> = report.notes.iter().map(|n| (n.figure, n.message.as_str())).collect();
        assert!(notes.iter().any(|(k, m)| *k == FigureKind::IaeByMetric && m.contains("no PID")), "{notes:?}");
        assert!(notes.iter().any(|(k, m)| *k == FigureKind::TuningHistory && m.contains("no hyperparameter")));
        assert!(!out.0.join("tuning_history.png").exists());
        assert!(report.to_string().contains("tuning_history   not drawn"), "{report}");
    }

    #[test]
    fn bad_names_and_unknown_experiments_are_bad_input() {
        let err = crate::figures::FigureError::from("heatmap".parse::<FigureKind>().unwrap_err());
        assert!(err.is_bad_input());
        assert!(err.to_string().contains("known: iae_by_metric, tracking, open_loop"), "{err}");
        let fixture = Fixture::build("render-unknown", Fixture::EMPTY);
        let out = TempDir::new("render-unknown-out");
        let err = render_figures(&fixture.db, "nope", &out.0, &FigureKind::ALL).unwrap_err();
        assert!(err.is_bad_input(), "{err}");
        assert!(err.to_string().contains("no such experiment (recorded: other, study)"), "{err}");
        // An experiment with nothing recorded yet: every figure skipped, each with its note, no error.
        let report = render_figures(&fixture.db, Fixture::EXPERIMENT, &out.0, &FigureKind::ALL).unwrap();
        assert!(report.rendered.is_empty());
        assert_eq!(report.skipped, FigureKind::ALL);
        for kind in FigureKind::ALL {
            assert!(report.notes.iter().any(|n| n.figure == kind), "no note for {kind}");
        }
        let missing = render_figures(&out.0.join("none.sqlite"), "study", &out.0, &FigureKind::ALL).unwrap_err();
        assert!(missing.is_bad_input(), "{missing}");
    }
}
