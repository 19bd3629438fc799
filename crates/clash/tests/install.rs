//! `cargo install --path crates/clash --root T` gives a `clash` that runs the planner from an
//! empty folder (it reads the shipped models from the source tree it was built from), and
//! `clash models install` copies them to the user's data folder, where it then reads them.

mod common;

use common::ok;
use std::path::{Path, PathBuf};
use std::process::Command;

#[test]
fn an_installed_clash_runs_the_planner_from_an_empty_folder() {
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("install");
    let (root, here, xdg) = (tmp.join("root"), tmp.join("empty"), tmp.join("xdg"));
    for d in [&root, &here, &xdg] {
        if d.exists() {
            std::fs::remove_dir_all(d).expect("clean");
        }
        std::fs::create_dir_all(d).expect("mkdir");
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    // The tests' own profile and target folder: what `cargo test` built is reused (a fresh
    // folder would rebuild every dependency), and cargo holds no lock while tests run.
    let target = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("the target folder")
        .to_path_buf();
    ok(Command::new(cargo)
        .args([
            "install",
            "--quiet",
            "--locked",
            "--offline",
            "--profile",
            "test",
        ])
        .arg("--path")
        .arg(repo.join("crates/clash"))
        .arg("--root")
        .arg(&root)
        .arg("--target-dir")
        .arg(&target)
        .output()
        .expect("cargo install"));
    let clash = |args: &[&str]| {
        let out = Command::new(root.join("bin/clash"))
            .current_dir(&here)
            .env_remove("CLASH_MODELS_DIR")
            .env("XDG_DATA_HOME", &xdg)
            .env("CLASH_LOG", "warn")
            .args(args)
            .output()
            .expect("run the installed clash");
        ok(out)
    };
    clash(&[
        "eval",
        "--split",
        "val_unseen",
        "--agent",
        "rsmp",
        "--limit",
        "5",
        "--out",
        "run",
    ]);
    let summary = std::fs::read_to_string(here.join("run/summary.json")).expect("summary");
    assert!(summary.contains("\"episodes\": 5,"), "{summary}");
    // `models install` puts them where the installed binary then reads them first.
    let installed = clash(&["models", "install"]);
    assert!(installed.contains("rsmp-tiny"), "{installed}");
    let listed = clash(&["models", "list"]);
    let line = listed
        .lines()
        .find(|l| l.starts_with("rsmp-tiny "))
        .unwrap_or_else(|| panic!("{listed}"));
    let want = xdg.join("clash/models/rsmp-tiny");
    assert!(line.ends_with(&want.display().to_string()), "{line}");
    let size = |d: &Path| {
        std::fs::metadata(d.join("rsmp.safetensors"))
            .map(|m| m.len())
            .ok()
    };
    assert_eq!(size(&want), size(&repo.join("models/rsmp-tiny")));
}
