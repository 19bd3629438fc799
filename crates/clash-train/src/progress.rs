//! How training reports progress without owning a terminal: the CLI implements [`Progress`]
//! with progress bars, tests and libraries use [`Silent`].

/// Receives the progress of long work. Stages do not nest: each `begin` follows the previous
/// stage's `end`. Methods may be called from worker threads.
pub trait Progress: Sync {
    /// A stage of `total` units starts (`what` names it: "round 0", "view cnn", …).
    fn begin(&self, _what: &str, _total: usize) {}
    /// `n` more units of the current stage are done.
    fn advance(&self, _n: usize) {}
    /// A short status of the current stage (a running loss).
    fn status(&self, _message: &str) {}
    /// The current stage is over.
    fn end(&self) {}
    /// A line for the user (a stage's result, a validation score).
    fn report(&self, _line: &str) {}
}

/// Reports nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {}
