//! Progress of a long command on stderr: one line per step with the time
//! since the command started, and within a step at most one line every
//! [`Progress::EVERY`] (on a terminal that line is rewritten in place
//! instead). stdout stays the command's result.
//!
//! ```text
//! perception-server replay: [   0.0 s] loading the pipeline
//! perception-server replay: [   2.3 s] replaying run.mcap
//! perception-server replay: [   4.3 s] 31 pairs, 1204 messages
//! ```

use std::fmt::Display;
use std::io::{IsTerminal as _, Write as _};
use std::time::{Duration, Instant};

/// Progress lines of one command.
#[derive(Debug)]
pub struct Progress {
    command: &'static str,
    start: Instant,
    last_tick: Option<Instant>,
    terminal: bool,
    /// A rewritten line is open (terminal only).
    open_line: bool,
}

impl Progress {
    /// Within a step, at most one line this often.
    pub const EVERY: Duration = Duration::from_secs(2);

    /// Starts the clock of `command` (`"replay"`, `"bench"`).
    pub fn new(command: &'static str) -> Self {
        Self {
            command,
            start: sf_shared::monotonic_now(),
            last_tick: None,
            terminal: std::io::stderr().is_terminal(),
            open_line: false,
        }
    }

    /// Time since the command started.
    pub fn elapsed(&self) -> Duration {
        self.start.elapsed()
    }

    fn line(&self, what: &dyn Display) -> String {
        format!(
            "perception-server {}: [{:>7.1} s] {what}",
            self.command,
            self.elapsed().as_secs_f64()
        )
    }

    /// A new step begins: always a line of its own.
    pub fn step(&mut self, what: impl Display) {
        let line = self.line(&what);
        let mut err = std::io::stderr().lock();
        if self.open_line {
            let _ = writeln!(err);
            self.open_line = false;
        }
        let _ = writeln!(err, "{line}");
        self.last_tick = Some(sf_shared::monotonic_now());
    }

    /// How far a step is; printed only when [`Self::EVERY`] has passed
    /// since the last line (`what` is not even formatted otherwise).
    pub fn tick<D: Display>(&mut self, what: impl FnOnce() -> D) {
        let now = sf_shared::monotonic_now();
        if self
            .last_tick
            .is_some_and(|t| now.duration_since(t) < Self::EVERY)
        {
            return;
        }
        self.last_tick = Some(now);
        let line = self.line(&what());
        let mut err = std::io::stderr().lock();
        if self.terminal {
            // Rewrite the line in place: carriage return, clear to the end.
            let _ = write!(err, "\r{line}\x1b[K");
            let _ = err.flush();
            self.open_line = true;
        } else {
            let _ = writeln!(err, "{line}");
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if self.open_line {
            let _ = writeln!(std::io::stderr());
        }
    }
}

#[cfg(test)]
#[allow(clippy::disallowed_methods, reason = "test code measures wall time")]
mod tests {
    use super::*;

    #[test]
    fn lines_name_the_command_and_the_elapsed_time() {
        let progress = Progress::new("replay");
        let line = progress.line(&"loading");
        assert!(line.starts_with("perception-server replay: ["), "{line}");
        assert!(line.ends_with(" s] loading"), "{line}");
    }

    #[test]
    fn ticks_are_limited_but_steps_are_not() {
        let mut progress = Progress::new("bench");
        progress.terminal = false;
        progress.step("first");
        let mut formatted = 0;
        for _ in 0..100 {
            progress.tick(|| {
                formatted += 1;
                "tick"
            });
        }
        assert_eq!(formatted, 0, "no tick within EVERY of a step");
        progress.last_tick = Some(Instant::now() - Progress::EVERY);
        progress.tick(|| {
            formatted += 1;
            "tick"
        });
        assert_eq!(formatted, 1);
    }
}
