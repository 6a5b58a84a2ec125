//! What the topic modules share: a scratch directory per test, the one way to run the real `moldy` executable
//! (and to check that it refused an input), the specs and studies the tests start from, reads of a results
//! database, and the loud skip of a check that cannot run here.

mod inputs;
mod results;
mod run;
mod scratch;
mod skip;

pub use inputs::*;
pub use results::*;
pub use run::*;
pub use scratch::*;
pub use skip::*;
