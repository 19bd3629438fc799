//! Helpers shared by the `clash` binary's test files: the binary, its outcome, a generated
//! dataset, folder copies.

#![allow(dead_code)] // each test file uses its own subset

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The binary under test, logging warnings only, with the source tree's shipped models (the
/// binary finds them beside itself only when the target folder is inside the tree; a
/// `CARGO_TARGET_DIR` elsewhere would hide them). A caller's own `CLASH_MODELS_DIR` wins.
pub fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_clash"));
    c.env("CLASH_LOG", "warn");
    if std::env::var_os("CLASH_MODELS_DIR").is_none() {
        c.env(
            "CLASH_MODELS_DIR",
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models"),
        );
    }
    c
}

/// Stdout of a command that must succeed (the failure shows both streams).
pub fn ok(out: Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "command failed: {}\nstdout: {stdout}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// `clash gen --seed SEED --config` with `config` (a dataset config as JSON) into `root/data`.
pub fn generate(root: &Path, config: &str, seed: u64) -> PathBuf {
    std::fs::write(root.join("small.json"), config).expect("config");
    let data = root.join("data");
    ok(bin()
        .args(["gen", "--seed", &seed.to_string(), "--config"])
        .arg(root.join("small.json"))
        .arg("--out")
        .arg(&data)
        .output()
        .expect("run"));
    data
}

/// Copy a folder tree (a checkpoint) to `dst`.
pub fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).expect("mkdir");
    for e in std::fs::read_dir(src).expect("read_dir").flatten() {
        let to = dst.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), &to).expect("copy");
        }
    }
}

/// Every tensor's values of a safetensors file by name (the file's order of tensors is a hash
/// map's, so two saves of the same weights compare equal only this way).
pub fn weights(path: &Path) -> std::collections::BTreeMap<String, Vec<f32>> {
    candle_core::safetensors::load(path, &candle_core::Device::Cpu)
        .expect("weights")
        .into_iter()
        .map(|(k, t)| {
            let v = t
                .flatten_all()
                .and_then(|t| t.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>())
                .expect("tensor");
            (k, v)
        })
        .collect()
}
