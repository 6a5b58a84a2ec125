//! Datasets: generation from a plant, import of recorded data, normalization, split and caching. Not built yet.
