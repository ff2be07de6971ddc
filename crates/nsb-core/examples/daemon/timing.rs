//! Loop-timing statistics, accumulated without allocation (running sums and maxima only).

/// Running mean / standard deviation / maximum of a series of durations (Welford).
#[derive(Debug, Clone, Copy, Default)]
pub struct Series {
    count: u64,
    mean: f64,
    m2: f64,
    max: f64,
    max_abs: f64,
}

impl Series {
    /// Adds a value, in µs.
    pub fn add(&mut self, value: f64) {
        self.count += 1;
        let delta = value - self.mean;
        self.mean += delta / self.count as f64;
        self.m2 += delta * (value - self.mean);
        if self.count == 1 || value > self.max {
            self.max = value;
        }
        self.max_abs = self.max_abs.max(value.abs());
    }
    pub fn count(&self) -> u64 {
        self.count
    }
    pub fn mean(&self) -> f64 {
        self.mean
    }
    pub fn std(&self) -> f64 {
        if self.count > 1 {
            (self.m2 / (self.count - 1) as f64).sqrt()
        } else {
            0.0
        }
    }
    pub fn max(&self) -> f64 {
        self.max
    }
    pub fn max_abs(&self) -> f64 {
        self.max_abs
    }
}

/// Everything the daemon measures about its loop.
#[derive(Debug, Clone, Copy, Default)]
pub struct LoopStats {
    /// Wake-to-wake period minus the nominal period, µs (jitter).
    pub period_error: Series,
    /// How late each wake-up was after its deadline, µs.
    pub wake_latency: Series,
    /// `read_state` + `Controller::step` + log push + `write_torque`, µs.
    pub cycle: Series,
    /// `Controller::step` alone, µs.
    pub step: Series,
    /// `LogProducer::push` alone, µs.
    pub push: Series,
    /// The backend's `write_torque` (for the simulation: its integration), µs.
    pub backend: Series,
    /// Cycles that ended after the next deadline.
    pub overruns: u64,
    /// Deadlines skipped to catch up after an overrun.
    pub skipped: u64,
    /// Cycles the robot's measured periods say were lost (a period of k nominal periods loses
    /// k − 1): the robot-paced backend's deadline misses.
    pub lost_cycles: u64,
}

impl LoopStats {
    /// Every deadline missed: cycles that overran (self-paced) or were lost (robot-paced).
    pub fn deadline_misses(&self) -> u64 {
        self.overruns + self.lost_cycles
    }

    pub fn print(&self, period_us: f64) {
        let line = |name: &str, s: &Series| {
            println!("  {name:<28} mean {:>8.2} µs  std {:>7.2} µs  max {:>8.2} µs", s.mean(), s.std(), s.max());
        };
        println!("timing over {} cycles (nominal period {period_us:.0} µs):", self.cycle.count());
        println!(
            "  {:<28} mean {:>+8.2} µs  std {:>7.2} µs  max |dev| {:>8.2} µs",
            "period jitter (T_k - T)",
            self.period_error.mean(),
            self.period_error.std(),
            self.period_error.max_abs()
        );
        line("wake-up latency", &self.wake_latency);
        line("cycle (read+step+push+write)", &self.cycle);
        line("controller step", &self.step);
        line("log push", &self.push);
        line("backend write_torque", &self.backend);
        println!(
            "  overruns (cycle past next deadline): {}   deadlines skipped: {}   cycles lost (robot periods > nominal): {}",
            self.overruns, self.skipped, self.lost_cycles
        );
    }
}
