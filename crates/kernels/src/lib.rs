//! moldy's low-level CPU layer, free of libtorch so that it builds and tests alone and for other targets.
//!
//! Today it holds `isa`: which optional instruction sets this CPU may use, as tokens that only a runtime check can
//! create. A hand-written kernel takes such a token, so no code path can reach AVX-512 instructions on a CPU that
//! lacks them. The kernels themselves move here with the portable SIMD work (the issue "Fast on every CPU").

pub mod isa;
