//! `clash._clash`: the Rust core of the `clash` Python package.
//!
//! - [`vln_env`]: `VlnEnv` and `VectorVlnEnv`, the built-in world (or any dataset folder of
//!   the built-in world's scenes) as a gymnasium-style environment, scored by `clash eval`'s
//!   own recorder and measures;
//! - [`sim`]: `SimCore`, what `clash.habitat.ClashSim` (habitat-lab's `Simulator`) calls;
//! - [`bridge`]: `Agent`, any `clash eval --agent` agent driven one action per call (habitat's
//!   `Agent.act`), its episode loop on a thread of its own;
//! - [`convert`]: observations to and from NumPy arrays.
//!
//! Every error becomes a Python exception naming what and where; nothing here panics on
//! outside input.

mod bridge;
mod convert;
mod errors;
mod sim;
mod vln_env;

use pyo3::prelude::*;

#[pymodule]
fn _clash(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    m.add_class::<vln_env::VlnEnv>()?;
    m.add_class::<vln_env::VectorVlnEnv>()?;
    m.add_class::<sim::SimCore>()?;
    m.add_class::<bridge::Agent>()?;
    m.add_function(wrap_pyfunction!(vln_env::rust_steps_per_second, m)?)?;
    m.add_function(wrap_pyfunction!(vln_env::builtin_dir, m)?)?;
    m.add(
        "ACTION_NAMES",
        ["STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT"],
    )?;
    Ok(())
}
