//! Wall time of each stage of a render, in data-path order: what `moire render --timings`
//! prints and `cargo xtask bench` tabulates (`docs/performance.md`).

use std::time::Instant;

/// Stages and their wall time, seconds, in the order they ran. A stage whose name starts with
/// `·` is a detail of the stage after it (e.g. one of several encoders running side by side)
/// and is not added to the total.
#[derive(Debug, Clone, Default)]
pub struct Timings {
    /// `(stage, seconds)`.
    pub stages: Vec<(String, f64)>,
}

impl Timings {
    /// Runs `f` as stage `name` and records its wall time.
    pub fn time<T>(&mut self, name: &str, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let v = f();
        self.add(name, t.elapsed().as_secs_f64());
        v
    }

    /// Records `seconds` for stage `name` (stages measured elsewhere, e.g. inside a backend).
    pub fn add(&mut self, name: &str, seconds: f64) {
        self.stages.push((name.to_string(), seconds));
    }

    /// Sum of every stage but the details, seconds: the wall time of what was timed.
    pub fn total_s(&self) -> f64 {
        self.stages
            .iter()
            .filter(|s| !s.0.starts_with('·'))
            .map(|s| s.1)
            .sum()
    }

    /// Seconds of the stages whose name starts with `prefix`.
    pub fn sum_prefix(&self, prefix: &str) -> f64 {
        self.stages
            .iter()
            .filter(|s| s.0.starts_with(prefix))
            .map(|s| s.1)
            .sum()
    }

    /// A Markdown table: stage, ms, share of the total.
    pub fn table(&self) -> String {
        let total = self.total_s().max(1e-12);
        let mut out = String::from("| stage | ms | share |\n|---|---:|---:|\n");
        for (name, s) in &self.stages {
            if name.starts_with('·') {
                out += &format!("| {name} | {:.1} | |\n", s * 1e3);
            } else {
                out += &format!("| {name} | {:.1} | {:.1} % |\n", s * 1e3, 100.0 * s / total);
            }
        }
        out += &format!("| **total** | **{:.1}** | |\n", total * 1e3);
        out
    }
}
