//! The figures `moldy figures` draws, as SVG text for the pages, drawn in memory (nothing is written anywhere).
//! The figures of one page are drawn side by side, each on a reader of its own, so that a page of every figure
//! takes about as long as its slowest figure on a machine with the cores for it.

use super::error::PageError;
use super::parallel::each_with_reader;
use crate::figures::{svg_from_store, FigureKind, FigureNote};
use crate::store::Store;

/// What drawing some figures gave: each drawn one's SVG document, the ones whose data is missing, and the notes on
/// what was left out.
pub(super) struct Drawn {
    pub svgs: Vec<(FigureKind, String)>,
    pub skipped: Vec<FigureKind>,
    pub notes: Vec<FigureNote>,
}

/// Draws figures `which` of `experiment` from `store`, in `which`'s order.
pub(super) fn draw(store: &Store, experiment: &str, which: &[FigureKind]) -> Result<Drawn, PageError> {
    let parts = each_with_reader(store, which, |reader, &kind| Ok(svg_from_store(reader, experiment, &[kind])?));
    let mut drawn = Drawn { svgs: vec![], skipped: vec![], notes: vec![] };
    for part in parts {
        let part = part?;
        drawn.svgs.extend(part.svgs);
        drawn.skipped.extend(part.skipped);
        for note in part.notes {
            // A note on the whole experiment (no models yet) comes with every figure's part: say it once.
            if !drawn.notes.contains(&note) {
                drawn.notes.push(note);
            }
        }
    }
    Ok(drawn)
}
