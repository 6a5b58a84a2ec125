//! The paper's figures, rendered with plotters from the results database alone. Not built yet.
