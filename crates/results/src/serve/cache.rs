//! Answers kept while the database stays as it was: a page, endpoint or figure is worked out once per change of
//! the data (the version token `/api/version` answers), not once per load. A finished study's pages come from
//! memory; while a run writes, the token moves and each load works its answer out afresh.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

/// How many answers are kept at most; past it the cache starts over (a dashboard has a few dozen targets).
const KEPT: usize = 64;

/// Each request target's last good answer, with the token it was worked out at.
type Kept<A> = HashMap<String, (String, Arc<A>)>;

/// The answers shared by the server's threads.
pub(super) struct Answers<A> {
    kept: Mutex<Kept<A>>,
}

impl<A> Default for Answers<A> {
    fn default() -> Self {
        Answers { kept: Mutex::new(HashMap::new()) }
    }
}

impl<A> Answers<A> {
    /// The answer to `target` at database version `version`: the one kept for it, or `work`'s, kept when `good`
    /// says so (a failure is worked out again next time). The caller reads `version` before the data `work` reads,
    /// so an answer is never kept under a token newer than what it shows: at worst it is worked out once more.
    pub(super) fn answer(
        &self,
        target: &str,
        version: &str,
        work: impl FnOnce() -> A,
        good: impl Fn(&A) -> bool,
    ) -> Arc<A> {
        if let Some((at, answer)) = self.lock().get(target) {
            if at == version {
                return Arc::clone(answer);
            }
        }
        // Worked out without the lock held: other requests go on meanwhile.
        let answer = Arc::new(work());
        if good(&answer) {
            let mut kept = self.lock();
            if kept.len() >= KEPT && !kept.contains_key(target) {
                kept.clear();
            }
            kept.insert(target.to_string(), (version.to_string(), Arc::clone(&answer)));
        }
        answer
    }

    fn lock(&self) -> MutexGuard<'_, Kept<A>> {
        // A request that panicked while holding the lock left the map whole: each change is one insert or clear.
        self.kept.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An answer as the server's: a status and a body.
    type Answer = (u16, &'static str);

    fn ok(body: &'static str) -> Answer {
        (200, body)
    }

    fn good(a: &Answer) -> bool {
        a.0 == 200
    }

    #[test]
    fn an_answer_is_kept_until_the_version_moves_and_failures_are_not_kept() {
        let answers = Answers::<Answer>::default();
        let worked = std::cell::Cell::new(0);
        let work = |body: &'static str| {
            worked.set(worked.get() + 1);
            ok(body)
        };
        assert_eq!(answers.answer("/a", "v1", || work("first"), good).1, "first");
        assert_eq!(answers.answer("/a", "v1", || work("second"), good).1, "first");
        assert_eq!(worked.get(), 1, "worked out again with nothing changed");
        assert_eq!(answers.answer("/b", "v1", || work("other"), good).1, "other");
        assert_eq!(answers.answer("/a", "v2", || work("third"), good).1, "third");
        assert_eq!(worked.get(), 3);
        assert_eq!(answers.answer("/c", "v2", || (500, "broken"), good).0, 500);
        assert_eq!(answers.answer("/c", "v2", || work("mended"), good).1, "mended", "a failure was kept");
        // Past the bound the cache starts over instead of growing.
        for n in 0..(KEPT + 5) {
            answers.answer(&format!("/many/{n}"), "v2", || ok("x"), good);
        }
        assert!(answers.lock().len() <= KEPT);
    }
}
