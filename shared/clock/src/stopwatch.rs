//! Wall-time measurement for benchmarks and progress reports.

/// Measures elapsed wall time. For benchmarks and progress displays only:
/// nothing that decides behaviour may read it (use the mission clock).
#[derive(Clone, Copy, Debug)]
pub struct Stopwatch {
    start: std::time::Instant,
}

impl Stopwatch {
    /// Starts measuring.
    #[allow(clippy::disallowed_methods)]
    pub fn start() -> Self {
        Stopwatch { start: std::time::Instant::now() }
    }
    /// Wall time since start.
    pub fn elapsed(&self) -> std::time::Duration {
        self.start.elapsed()
    }
    /// Wall seconds since start.
    pub fn elapsed_s(&self) -> f64 {
        self.elapsed().as_secs_f64()
    }
}
