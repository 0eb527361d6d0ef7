//! The build script of every crate whose binaries (tests and benches included) load a native engine: it
//! gives them an rpath to libtorch, the CUDA runtime libraries it loads, and MuJoCo, where
//! `scripts/setup.sh` unpacked them (`.cargo/config.toml` names the folders), so nothing needs
//! `LD_LIBRARY_PATH`. Each crate's `Cargo.toml` points at this one file (`build = "../build/rpath.rs"`).
fn main() {
    for var in ["LIBTORCH", "HIPPO_CUDA_LIB_DIR", "MUJOCO_DYNAMIC_LINK_DIR"] {
        println!("cargo::rerun-if-env-changed={var}");
    }
    let mut dirs = Vec::new();
    if let Ok(torch) = std::env::var("LIBTORCH") {
        dirs.push(format!("{torch}/lib"));
    }
    dirs.extend(std::env::var("HIPPO_CUDA_LIB_DIR"));
    dirs.extend(std::env::var("MUJOCO_DYNAMIC_LINK_DIR"));
    for dir in dirs {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
