//! Test support: a fresh directory per test, removed when the test ends (the results crate's, which its own tests
//! use too).

pub(crate) use moldy_results::test_dir::TempDir;
