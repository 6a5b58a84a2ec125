//! The command-line arguments moldy's commands share with the `moldy-dashboard` binary: where results live
//! (`ResultsArgs`), and `moldy serve`'s own (`ServeArgs`), so that both parse them alike.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser};

use crate::store::Store;

/// `moldy serve --help`'s examples and pages.
pub const SERVE_HELP: &str = "Examples:\n  moldy serve\n  moldy serve --results results --bind 127.0.0.1:9000\n  moldy serve --db other/moldy.sqlite --bind 127.0.0.1:0\n\nPages: / (experiments, runs), /experiment/NAME, /experiment/NAME/figures. JSON, as\n`moldy query … --format json` prints it: /api/experiments, /api/provenance, /api/runs, /api/iae, /api/compare,\n/api/models, /api/tuning, /api/trials, /api/live, /api/status (all but the first two take ?experiment=NAME;\nthe default is the latest). It listens on loopback unless --bind says otherwise: from another\nmachine, use an SSH tunnel (`ssh -L 8765:127.0.0.1:8765 HOST`, then http://127.0.0.1:8765/). Ctrl-C or SIGTERM stops it.";

/// Where results live.
#[derive(Debug, Args)]
pub struct ResultsArgs {
    /// Results directory (database, datasets, models, figures).
    #[arg(long, value_name = "DIR", default_value = "results", global = true)]
    pub results: PathBuf,
    /// The results database only (default: DIR/moldy.sqlite).
    #[arg(long, value_name = "FILE", global = true)]
    pub db: Option<PathBuf>,
}

impl ResultsArgs {
    pub fn database(&self) -> PathBuf {
        self.db.clone().unwrap_or_else(|| self.results.join(Store::FILE_NAME))
    }
}

/// `moldy serve`'s arguments.
#[derive(Debug, Args)]
pub struct ServeArgs {
    #[command(flatten)]
    pub results: ResultsArgs,
    /// Address to listen on (port 0: one the system picks, printed at start).
    #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:8765")]
    pub bind: SocketAddr,
}

/// The `moldy-dashboard` command: `moldy serve` in a process of its own, without libtorch.
#[derive(Debug, Parser)]
#[command(
    name = "moldy-dashboard",
    version,
    about = "Serve a read-only web dashboard of a moldy results database (what `moldy serve` runs)",
    after_help = SERVE_HELP
)]
pub struct DashboardCli {
    #[command(flatten)]
    pub serve: ServeArgs,
}
