//! What the topic modules share: a scratch directory per test, the one way to run the real `moldy` executable
//! (and to check that it refused an input), the specs and studies the tests start from, reads of a results
//! database, `moldy serve` with a plain HTTP client and a headless Chromium to ask it, and the loud skip of a check
//! that cannot run here.

mod browser;
mod dashboard;
mod http;
mod inputs;
mod results;
mod run;
mod scratch;
mod skip;

pub use browser::*;
pub use dashboard::*;
pub use http::*;
pub use inputs::*;
pub use results::*;
pub use run::*;
pub use scratch::*;
pub use skip::*;
