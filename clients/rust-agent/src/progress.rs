//! How a long run (training, an experiment grid) reports where it is: a progress bar when
//! stderr is a terminal, and otherwise (a log file, `nohup`, a batch job) a compact line
//! every twentieth of the run, so a redirected log shows progress as well.
//!
//! Messages that are results rather than progress (a periodic evaluation) go through
//! [`Progress::println`], which prints above the bar on a terminal and as a plain line
//! otherwise: they reach the log whatever the mode.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

/// Progress lines per run when stderr is not a terminal.
const LINES_PER_RUN: u64 = 20;

/// The run's progress reporter.
#[derive(Debug)]
pub struct Progress {
    total: u64,
    unit: &'static str,
    target: Target,
    started: Instant,
    message: String,
    pos: u64,
    /// The next position at which a line is written (line mode).
    next_line: u64,
}

enum Target {
    Bar(ProgressBar),
    Lines(Mutex<Box<dyn Write + Send>>),
    /// No progress; [`Progress::println`] still writes to stderr.
    Quiet,
}

impl std::fmt::Debug for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Bar(_) => "Bar",
            Self::Lines(_) => "Lines",
            Self::Quiet => "Quiet",
        })
    }
}

impl Progress {
    /// A bar on a terminal, lines on any other stderr; nothing but [`Self::println`]'s
    /// messages when `show` is false (`--quiet`).
    pub fn new(total: u64, unit: &'static str, show: bool) -> Self {
        let target = if !show {
            Target::Quiet
        } else if std::io::stderr().is_terminal() {
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template(&format!(
                    "{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{per_sec}} {{msg}}"
                ))
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            Target::Bar(bar)
        } else {
            Target::Lines(Mutex::new(Box::new(std::io::stderr())))
        };
        Self::with_target(total, unit, target)
    }

    /// The line form into `out` whatever stderr is (what a redirected run writes).
    pub fn lines(total: u64, unit: &'static str, out: Box<dyn Write + Send>) -> Self {
        Self::with_target(total, unit, Target::Lines(Mutex::new(out)))
    }

    /// Nothing but [`Self::println`]'s messages.
    pub fn quiet() -> Self {
        Self::with_target(0, "", Target::Quiet)
    }

    fn with_target(total: u64, unit: &'static str, target: Target) -> Self {
        let step = (total / LINES_PER_RUN).max(1);
        Self {
            total,
            unit,
            target,
            started: Instant::now(),
            message: String::new(),
            pos: 0,
            next_line: step,
        }
    }

    /// The run has reached `pos` of its total.
    pub fn set_position(&mut self, pos: u64) {
        self.pos = pos;
        match &self.target {
            Target::Bar(bar) => bar.set_position(pos),
            Target::Lines(out) if pos >= self.next_line => {
                let step = (self.total / LINES_PER_RUN).max(1);
                self.next_line = (pos / step + 1) * step;
                let secs = self.started.elapsed().as_secs_f64();
                let pct = (100 * pos).checked_div(self.total).unwrap_or(100);
                let mut line = format!(
                    "progress {pos}/{} {} ({pct}%), {secs:.0} s, {:.0} {}/s",
                    self.total,
                    self.unit,
                    pos as f64 / secs.max(1e-9),
                    self.unit
                );
                if !self.message.is_empty() {
                    line.push_str(", ");
                    line.push_str(&self.message);
                }
                write_line(out, &line);
            }
            Target::Lines(_) | Target::Quiet => {}
        }
    }

    /// Advances the position by `n`.
    pub fn inc(&mut self, n: u64) {
        self.set_position(self.pos + n);
    }

    /// What the run is doing now (the bar's message; appended to the next line).
    pub fn set_message(&mut self, message: String) {
        if let Target::Bar(bar) = &self.target {
            bar.set_message(message.clone());
        }
        self.message = message;
    }

    /// A result line, printed in every mode (above the bar on a terminal).
    pub fn println(&self, line: &str) {
        match &self.target {
            Target::Bar(bar) => bar.println(line),
            Target::Lines(out) => write_line(out, line),
            Target::Quiet => eprintln!("{line}"),
        }
    }

    /// Removes the bar (a terminal keeps the lines printed above it).
    pub fn finish(&self) {
        if let Target::Bar(bar) = &self.target {
            bar.finish_and_clear();
        }
    }
}

fn write_line(out: &Mutex<Box<dyn Write + Send>>, line: &str) {
    let mut out = out.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    // A log that cannot be written must not stop the run it reports on.
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use super::*;

    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().write(buf)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn the_line_form_writes_a_twentieth_of_the_run_at_a_time_and_every_result() {
        let out = Shared::default();
        let mut p = Progress::lines(1_000, "steps", Box::new(out.clone()));
        p.set_message("episode 3 return 12.0".to_owned());
        for pos in (0..=1_000).step_by(10) {
            p.set_position(pos);
        }
        p.println("evaluation at 500 steps");
        let text = String::from_utf8(out.0.lock().unwrap().clone()).unwrap();
        let progress: Vec<&str> = text.lines().filter(|l| l.starts_with("progress ")).collect();
        assert_eq!(progress.len(), 20, "{text}");
        assert!(progress[0].starts_with("progress 50/1000 steps (5%)"), "{text}");
        assert!(progress[19].starts_with("progress 1000/1000 steps (100%)"), "{text}");
        assert!(progress[0].ends_with("episode 3 return 12.0"), "{text}");
        assert!(text.lines().any(|l| l == "evaluation at 500 steps"), "{text}");
    }

    #[test]
    fn a_jump_past_several_marks_writes_one_line() {
        let out = Shared::default();
        let mut p = Progress::lines(100, "steps", Box::new(out.clone()));
        p.set_position(37);
        p.set_position(38);
        p.set_position(40);
        let text = String::from_utf8(out.0.lock().unwrap().clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2, "{text}");
        assert!(lines[0].starts_with("progress 37/100"), "{text}");
        assert!(lines[1].starts_with("progress 40/100"), "{text}");
    }
}
