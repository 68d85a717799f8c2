//! Progress on a terminal (indicatif), silent with `--json` or when stderr is not a terminal.

use std::io::IsTerminal;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};

/// A spinner with the current stage and, for iterative stages, a fraction.
pub struct Progress {
    bar: ProgressBar,
}

impl Progress {
    pub fn new(quiet: bool) -> Self {
        let bar = if quiet || !std::io::stderr().is_terminal() {
            ProgressBar::hidden()
        } else {
            let b = ProgressBar::new(1000);
            b.set_style(
                ProgressStyle::with_template(
                    "{spinner} {elapsed:>4} {msg} {wide_bar} {percent:>3}%",
                )
                .unwrap(),
            );
            b.enable_steady_tick(Duration::from_millis(120));
            b
        };
        Self { bar }
    }

    pub fn stage(&self, msg: &str) {
        self.bar.set_position(0);
        self.bar.set_message(msg.to_string());
    }

    pub fn fraction(&self, f: f64) {
        self.bar.set_position((f.clamp(0.0, 1.0) * 1000.0) as u64);
    }

    /// Replaces the message without moving the bar.
    pub fn message(&self, msg: &str) {
        self.bar.set_message(msg.to_string());
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl crate::pipeline::Observer for Progress {
    fn stage(&self, message: &str) {
        Progress::stage(self, message);
    }

    fn fraction(&self, done: f64) {
        Progress::fraction(self, done);
    }
}
