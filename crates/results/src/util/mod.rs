//! The bottom layer, which imports nothing else of the crate: named random streams (`rng`), content keys, sha256
//! and atomic writes (`hash`), number formatting (`numbers`), and an error's story told in one line (`chain`).

pub mod hash;
pub mod numbers;
pub mod rng;

/// `err` and its sources joined by ": ": what failed, then why. Each error's message says its own part only, so
/// this is the whole story, each part once: what a failed job records and a report shows.
pub fn chain(err: &dyn std::error::Error) -> String {
    let mut text = err.to_string();
    let mut cause = err.source();
    while let Some(e) = cause {
        text.push_str(": ");
        text.push_str(&e.to_string());
        cause = e.source();
    }
    text
}
