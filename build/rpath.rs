//! Build script shared by every package whose binaries or tests link MuJoCo: mujoco-rs links
//! `libmujoco.so` but sets no rpath, so without this the built binaries would need
//! LD_LIBRARY_PATH. `rustc-link-arg` does not propagate to dependents, hence one copy per package.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
