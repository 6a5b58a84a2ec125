//! The bottom layer, which imports nothing else of the crate: named random streams (`rng`), content keys, sha256
//! and atomic writes (`hash`), number formatting (`numbers`), the process's malloc settings (`allocator`) and the
//! machine's description (`machine`), and whether a file can be read (`files`).

pub mod allocator;
pub mod files;
pub mod hash;
pub mod machine;
pub mod numbers;
pub mod rng;
