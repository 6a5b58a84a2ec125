//! Why live control stops before its end: the watchdog's findings, a link or a solver that failed, a signal. Each
//! sends the safe command first; the trial's record says which, at which period.

/// Why the loop stopped before its end: each sends the safe command first.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// No fresh state for `periods` periods.
    Stale { seconds: f64, periods: usize },
    /// A state outside its declared bounds by more than the margin.
    OutOfBounds { state: String, value: f64, min: f64, max: f64 },
    /// A state message that does not fit the layout, or a link that went down.
    Link(String),
    /// The solver failed.
    Solver(String),
    /// Ctrl-C or SIGTERM.
    Interrupted,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::Stale { seconds, periods } => {
                write!(f, "stale state: none fresh for {:.0} ms (the watchdog allows {periods} periods)", seconds * 1e3)
            }
            StopReason::OutOfBounds { state, value, min, max } => {
                write!(f, "state `{state}` = {value} is out of its bounds [{min}, {max}] (with the margin)")
            }
            StopReason::Link(m) => write!(f, "link: {m}"),
            StopReason::Solver(m) => write!(f, "solver: {m}"),
            StopReason::Interrupted => write!(f, "interrupted (Ctrl-C or SIGTERM)"),
        }
    }
}
