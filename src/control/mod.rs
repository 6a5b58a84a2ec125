//! Closed-loop control: batched NEMPC, the differential PID baseline, references, trials and IAE. Not built yet.
