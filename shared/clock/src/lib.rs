//! The mission clock: one scaled clock shared by every process of a run.
