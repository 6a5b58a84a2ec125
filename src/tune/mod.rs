//! Hyperparameter optimization: search spaces, TPE / random / grid samplers and the ASHA scheduler. Not built yet.
