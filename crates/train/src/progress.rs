//! Progress lines with throughput and ETA.
//!
//! On a terminal the current line is redrawn in place; otherwise (CI, pipes,
//! log files) a plain line is printed every `every` steps and at the end of
//! each epoch. Everything goes to standard error, so standard output stays
//! free for results.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// Writes one line to standard error; a closed standard error drops it
/// (where `eprintln!` would panic).
pub(crate) fn note(line: std::fmt::Arguments<'_>) {
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

/// Prints training progress.
#[derive(Debug)]
pub struct Progress {
    terminal: bool,
    every: usize,
    quiet: bool,
    start: Instant,
    start_step: usize,
    total_steps: usize,
}

impl Progress {
    /// A reporter for a run of `total_steps` steps that starts at
    /// `start_step` (non-zero when resuming); `every` = steps between
    /// plain lines; `quiet` prints nothing.
    pub fn new(total_steps: usize, start_step: usize, every: usize, quiet: bool) -> Self {
        Self {
            terminal: std::io::stderr().is_terminal(),
            every: every.max(1),
            quiet,
            start: Instant::now(),
            start_step,
            total_steps,
        }
    }

    /// Seconds left at the current pace, if known.
    pub fn eta(&self, step: usize) -> Option<Duration> {
        let done = step.checked_sub(self.start_step)?;
        if done == 0 {
            return None;
        }
        let per = self.start.elapsed().as_secs_f64() / done as f64;
        Some(Duration::from_secs_f64(
            per * self.total_steps.saturating_sub(step) as f64,
        ))
    }

    /// Reports step `step` (global, from 1) of `epoch`.
    pub fn step(&self, epoch: usize, epochs: usize, step: usize, loss: Option<f64>, lr: f64) {
        if self.quiet || (!self.terminal && !step.is_multiple_of(self.every)) {
            return;
        }
        let done = step.saturating_sub(self.start_step).max(1);
        let rate = done as f64 / self.start.elapsed().as_secs_f64().max(1e-9);
        let loss = loss.map_or("non-finite (skipped)".to_string(), |l| format!("{l:.4}"));
        let line = format!(
            "epoch {epoch}/{epochs}  step {step}/{}  loss {loss}  lr {lr:.2e}  {rate:.2} step/s  ETA {}",
            self.total_steps,
            format_duration(self.eta(step))
        );
        let mut err = std::io::stderr().lock();
        if self.terminal {
            let _ = write!(err, "\r\x1b[2K{line}");
        } else {
            let _ = writeln!(err, "{line}");
        }
        let _ = err.flush();
    }

    /// Prints a line that stays (epoch summaries, warnings).
    pub fn line(&self, text: &str) {
        if self.quiet {
            return;
        }
        let mut err = std::io::stderr().lock();
        if self.terminal {
            let _ = write!(err, "\r\x1b[2K");
        }
        let _ = writeln!(err, "{text}");
    }
}

/// How a run reports progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Output {
    /// burn's terminal dashboard when both output streams are terminals
    /// (and `CI` is unset), plain lines otherwise.
    #[default]
    Auto,
    /// Plain lines only.
    Lines,
    /// Nothing (tests).
    Quiet,
}

/// Where the loop's progress goes: plain lines, or burn's terminal
/// dashboard (feature `dashboard`).
#[derive(Debug)]
pub enum Reporter {
    /// Progress lines on standard error.
    Lines(Progress),
    /// burn-train's TUI.
    #[cfg(feature = "dashboard")]
    Dashboard(Box<crate::dashboard::Dashboard>),
}

impl Reporter {
    /// The dashboard when `dashboard` is set (and compiled in), else `lines`.
    pub fn new(
        dashboard: bool,
        lines: Progress,
        epochs: usize,
        epochs_done: usize,
        label: &str,
    ) -> Self {
        #[cfg(feature = "dashboard")]
        if dashboard {
            return Reporter::Dashboard(Box::new(crate::dashboard::Dashboard::open(
                epochs,
                epochs_done,
                label,
            )));
        }
        let _ = (dashboard, epochs, epochs_done, label);
        Reporter::Lines(lines)
    }

    /// An epoch of `steps` steps of `batch_size` samples starts.
    pub fn start_epoch(&mut self, steps: usize, batch_size: usize) {
        match self {
            Reporter::Lines(_) => {}
            #[cfg(feature = "dashboard")]
            Reporter::Dashboard(d) => d.start_epoch(steps, batch_size),
        }
        let _ = (steps, batch_size);
    }

    /// Step `step` (global, from 1; `index` within the epoch, from 0).
    pub fn step(
        &mut self,
        epoch: usize,
        epochs: usize,
        step: usize,
        index: usize,
        loss: Option<f64>,
        lr: f64,
    ) {
        match self {
            Reporter::Lines(p) => p.step(epoch, epochs, step, loss, lr),
            #[cfg(feature = "dashboard")]
            Reporter::Dashboard(d) => d.step(index, loss, lr),
        }
        let _ = index;
    }

    /// The epoch ended with these validation metrics.
    pub fn end_epoch(
        &mut self,
        epoch: usize,
        valid: &std::collections::BTreeMap<String, f64>,
        selection: Option<(&str, bool)>,
    ) {
        match self {
            Reporter::Lines(_) => {}
            #[cfg(feature = "dashboard")]
            Reporter::Dashboard(d) => d.end_epoch(epoch, valid, selection),
        }
        let _ = (epoch, valid, selection);
    }

    /// A line that stays (epoch summaries, warnings).
    pub fn line(&mut self, text: &str) {
        match self {
            Reporter::Lines(p) => p.line(text),
            #[cfg(feature = "dashboard")]
            Reporter::Dashboard(d) => d.line(text),
        }
    }

    /// Whether the user asked to stop (the dashboard's quit key).
    pub fn should_stop(&self) -> bool {
        match self {
            Reporter::Lines(_) => false,
            #[cfg(feature = "dashboard")]
            Reporter::Dashboard(d) => d.should_stop(),
        }
    }

    /// Closes the dashboard and prints the lines it held back.
    pub fn finish(self) {
        match self {
            Reporter::Lines(_) => {}
            #[cfg(feature = "dashboard")]
            Reporter::Dashboard(d) => {
                let lines = d.finish();
                let mut err = std::io::stderr().lock();
                for l in lines {
                    let _ = writeln!(err, "{l}");
                }
            }
        }
    }
}

/// `1h02m`, `4m05s`, `12s`, or `?`.
pub fn format_duration(d: Option<Duration>) -> String {
    let Some(d) = d else {
        return "?".into();
    };
    let s = d.as_secs();
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_naturally() {
        assert_eq!(format_duration(None), "?");
        assert_eq!(format_duration(Some(Duration::from_secs(12))), "12s");
        assert_eq!(format_duration(Some(Duration::from_secs(245))), "4m05s");
        assert_eq!(format_duration(Some(Duration::from_secs(3720))), "1h02m");
    }

    #[test]
    fn eta_is_unknown_before_the_first_step() {
        let p = Progress::new(100, 10, 5, true);
        assert_eq!(p.eta(10), None);
        assert!(p.eta(20).is_some());
    }
}
