//! The Python package (`python/`, PyO3 + maturin) in a fresh virtual environment with
//! habitat-lab from PyPI: `pip install ./python`, then its tests (`python/tests/`, pytest)
//! against this binary's `clash eval`. Needs Python ≥ 3.9 with `venv` and the network to PyPI;
//! without `python3` it says so and passes, unless `CLASH_REQUIRE_PYTHON=1` (CI sets it).
//!
//! The venv and the extension's build folder (`python/target`) are kept between runs under
//! the target folder, so a rerun rebuilds only what changed.

use std::path::{Path, PathBuf};
use std::process::Command;

fn python() -> Option<String> {
    let p = std::env::var("CLASH_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&p)
        .args(["-c", "import sys, venv; assert sys.version_info >= (3, 9)"])
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then_some(p)
}

fn run(c: &mut Command, what: &str) {
    let out = c.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed: {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A venv with habitat-lab, pytest and the package built from `python/`.
fn venv(repo: &Path, python: &str) -> PathBuf {
    let target = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let venv = target.join("python-venv");
    let py = venv.join("bin/python");
    if !py.is_file() {
        run(
            Command::new(python).args(["-m", "venv"]).arg(&venv),
            "python -m venv",
        );
        run(
            Command::new(&py).args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "habitat-lab==0.3.320260507",
                "pytest",
            ]),
            "pip install habitat-lab pytest",
        );
    }
    // A local folder is always rebuilt and reinstalled (cargo rebuilds only what changed).
    run(
        Command::new(&py)
            .args(["-m", "pip", "install", "--quiet"])
            .arg(repo.join("python"))
            .env("CARGO_TARGET_DIR", target.join("python-build")),
        "pip install ./python",
    );
    py
}

#[test]
fn the_python_package_passes_its_tests_against_clash_eval() {
    let Some(python) = python() else {
        assert!(
            std::env::var("CLASH_REQUIRE_PYTHON").as_deref() != Ok("1"),
            "CLASH_REQUIRE_PYTHON=1 but python3 (≥ 3.9, with venv) is not installed"
        );
        eprintln!("skipped: python3 (≥ 3.9, with venv) is not installed");
        return;
    };
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let py = venv(&repo, &python);
    let mut c = Command::new(&py);
    c.args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
        .arg(repo.join("python/tests"))
        .env("CLASH_BIN", env!("CARGO_BIN_EXE_clash"))
        .env("CLASH_LOG", "warn");
    run(&mut c, "pytest python/tests");
}
