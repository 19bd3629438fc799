//! Progress bars on standard error, and the library's [`clash_train::Progress`] shown as
//! them.

use indicatif::{ProgressBar, ProgressStyle};
use std::sync::Mutex;

pub fn bar(total: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(total as u64);
    pb.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} ({elapsed}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// One bar per stage; reports are printed on standard output above the bar.
#[derive(Default)]
pub struct Bars {
    current: Mutex<Option<ProgressBar>>,
}

impl Bars {
    fn with(&self, f: impl FnOnce(&ProgressBar)) {
        if let Ok(g) = self.current.lock() {
            if let Some(pb) = g.as_ref() {
                f(pb);
            }
        }
    }
}

impl clash_train::Progress for Bars {
    fn begin(&self, what: &str, total: usize) {
        if let Ok(mut g) = self.current.lock() {
            if let Some(old) = g.take() {
                old.finish_and_clear();
            }
            *g = Some(bar(total, what));
        }
    }
    fn advance(&self, n: usize) {
        self.with(|pb| pb.inc(n as u64));
    }
    fn status(&self, message: &str) {
        self.with(|pb| pb.set_message(message.to_string()));
    }
    fn end(&self) {
        if let Ok(mut g) = self.current.lock() {
            if let Some(pb) = g.take() {
                pb.finish_and_clear();
            }
        }
    }
    fn report(&self, line: &str) {
        let shown = self.current.lock().ok().and_then(|g| g.as_ref().cloned());
        match shown {
            Some(pb) => pb.suspend(|| println!("{line}")),
            None => println!("{line}"),
        }
    }
}
