//! Generates the ROS 1 message types from the vendored `.msg` definitions in `msgs/`, so the
//! crate builds on machines without ROS (Debian ships the files without the `package.xml`
//! roslibrust's generator looks for; `msgs/*/package.xml` adds it).

fn main() {
    let dir = std::path::PathBuf::from(
        std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"),
    );
    let msgs = dir.join("msgs");
    println!("cargo:rerun-if-changed={}", msgs.display());
    let (tokens, files) =
        roslibrust_codegen::find_and_generate_ros_messages_without_ros_package_path(vec![msgs])
            .unwrap_or_else(|e| panic!("generating ROS message types from msgs/: {e}"));
    for f in files {
        println!("cargo:rerun-if-changed={}", f.display());
    }
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    std::fs::write(out.join("ros_msgs.rs"), tokens.to_string())
        .unwrap_or_else(|e| panic!("writing the generated ROS types: {e}"));
}
