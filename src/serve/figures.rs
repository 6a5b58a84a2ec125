//! The figures `moldy figures` draws, as SVG for the pages. `figures::render_from_store` writes files, so they are
//! drawn into a private temporary directory (never the results directory), read back and the directory removed.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::figures::{render_from_store, FigureKind, FigureNote};
use crate::store::Store;

/// What drawing some figures gave: each drawn one's SVG document, the ones whose data is missing, and the notes on
/// what was left out.
pub(super) struct Drawn {
    pub svgs: Vec<(FigureKind, String)>,
    pub skipped: Vec<FigureKind>,
    pub notes: Vec<FigureNote>,
}

/// Draws figures `which` of `experiment` from `store`.
pub(super) fn draw(store: &Store, experiment: &str, which: &[FigureKind]) -> Result<Drawn, crate::Error> {
    let scratch = Scratch::new();
    let report = render_from_store(store, experiment, &scratch.0, which)?;
    let mut svgs = Vec::with_capacity(report.rendered.len());
    for figure in &report.rendered {
        let text = std::fs::read_to_string(&figure.svg).map_err(|source| crate::Error::Io {
            action: "read the drawn figure",
            path: figure.svg.clone(),
            source,
        })?;
        svgs.push((figure.kind, text));
    }
    Ok(Drawn { svgs, skipped: report.skipped, notes: report.notes })
}

/// A directory of this process's own under the system's temporary directory, removed when dropped: requests drawn
/// at the same time each have their own.
struct Scratch(PathBuf);

impl Scratch {
    fn new() -> Scratch {
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        Scratch(std::env::temp_dir().join(format!("moldy-serve-{}-{n}", std::process::id())))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        // Nothing to do when removal fails: the directory is under the temporary directory, the system's to clean.
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
