//! The library behind the `clash` command line and the Python package: the built-in default
//! dataset (`dataset`), one evaluation run wired from typed settings (`job`), progress bars.

pub mod dataset;
pub mod job;
pub mod progress;
