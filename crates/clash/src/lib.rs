//! The library behind the `clash` command line and the Python package: the built-in default
//! dataset (`dataset`), one evaluation run wired from typed settings (`job`), progress bars,
//! and the options of the large reasoner and the strategy (`rlmr_args`, with the checks of
//! `numeric`) that `clash eval` and the Python package's `Agent("clash")` both parse.

pub mod dataset;
pub mod job;
pub mod models;
pub mod numeric;
pub mod progress;
pub mod rlmr_args;
